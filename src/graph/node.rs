//! What the engine knows of nodes and values: two traits. The engine parses,
//! validates, caches, evaluates and writes through them and names no node
//! kind and no value type of its own; the terrain vocabulary implements them
//! in `crate::nodes`.

use std::fmt::{Debug, Display};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::artifacts::Artifacts;
use super::eval::PatchMemo;
use crate::digest::Digest;
use crate::error::Result;

/// A value nodes produce: a type tag, a canonical byte serialisation (the
/// on-disk cache entry) and, from it, a content digest.
pub trait EngineValue: Debug + Send + Sync + Sized + 'static {
    /// The runtime type of a value, as inputs declare what they accept.
    type Type: Copy + Eq + Debug + Display + Send + Sync + 'static;

    /// The serialisation's version, part of every cache key: bumped when
    /// the bytes (and so every digest) change.
    const FORMAT: u32;

    fn value_type(&self) -> Self::Type;

    /// The canonical serialisation: equal values, equal bytes.
    fn to_bytes(&self) -> Vec<u8>;

    /// Reads a value back from [`Self::to_bytes`]; refuses anything else.
    fn from_bytes(bytes: &[u8]) -> Result<Self>;

    /// Approximate size in memory, for the memory cache's byte bound.
    fn size_bytes(&self) -> usize;

    /// The content digest: blake3 of the canonical serialisation.
    fn digest(&self) -> Digest {
        *blake3::hash(&self.to_bytes()).as_bytes()
    }
}

/// One input of a node: the field that names it, the node it names, and the
/// value types it accepts.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a, T: 'static> {
    pub field: &'static str,
    pub node: &'a str,
    pub accepts: &'static [T],
}

/// The static type of a node's value: its type and, for values that live in
/// a model's space (latents), the model directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ty<T> {
    pub kind: T,
    pub model: Option<PathBuf>,
}

impl<T> Ty<T> {
    /// A type of no model.
    pub fn plain(kind: T) -> Self {
        Ty { kind, model: None }
    }
}

/// A path (a file, or a directory of files) a node writes under the output
/// directory, given by one of its fields: validated before the build runs.
#[derive(Debug, Clone, Copy)]
pub struct Output<'a> {
    pub field: &'static str,
    pub path: &'a str,
}

/// A parameter error: the offending field and why.
pub type FieldError = (&'static str, String);

/// A node kind, as the engine sees it. A graph file's nodes deserialise to
/// a type implementing this (RON's `Kind(field: …)` syntax); the cache key
/// of a node is its kind, version, canonical parameters (its `Serialize`
/// form), its inputs' digests and the bytes of the files it reads.
pub trait NodeKind: Serialize + DeserializeOwned + Debug + Clone + PartialEq + Send + Sync {
    type Value: EngineValue;

    /// Every kind's name, for "did you mean" suggestions.
    fn kinds() -> &'static [&'static str]
    where
        Self: Sized;

    fn kind(&self) -> &'static str;

    /// Implementation version: bumped when a kind's output changes for the
    /// same inputs, so cached values of the old implementation are not reused.
    fn version(&self) -> u32;

    /// The nodes this one reads, in the order [`Self::run`] gets their values.
    fn inputs(&self) -> Vec<Input<'_, <Self::Value as EngineValue>::Type>>;

    /// The output type from the inputs' types (in [`Self::inputs`] order,
    /// each one the input accepts); an error names the field at fault.
    fn output_type(
        &self,
        graph_dir: &Path,
        inputs: &[Ty<<Self::Value as EngineValue>::Type>],
    ) -> std::result::Result<Ty<<Self::Value as EngineValue>::Type>, FieldError>;

    /// Files the node reads, whose bytes are part of its cache key.
    fn files(&self, _graph_dir: &Path) -> Vec<PathBuf> {
        Vec::new()
    }

    /// Checks parameters that the types alone do not constrain.
    fn check(&self) -> std::result::Result<(), FieldError> {
        Ok(())
    }

    /// Fields naming model directories, which the graph's `models:` aliases
    /// may replace.
    fn models_mut(&mut self) -> Vec<&mut String> {
        Vec::new()
    }

    /// Computes the value from the inputs' values (in [`Self::inputs`] order).
    fn run(
        &self,
        ctx: &RunContext<'_, Self::Value>,
        inputs: &[&Self::Value],
    ) -> Result<Self::Value>;

    /// The files the node writes under the output directory (none for most).
    fn outputs(&self) -> Vec<Output<'_>> {
        Vec::new()
    }

    /// Writes the node's files through the engine, which stages them in the
    /// build's transaction, only when their bytes change, and not at all
    /// under `--locked`.
    fn write(&self, _value: &Self::Value, _out: &mut Artifacts<'_>) -> Result<()> {
        Ok(())
    }

    /// How many rounds of patch-wise work the node does one after the other
    /// (0: none; a pipeline whose second stage's patches need the first
    /// stage stitched: 2). A sharded build shares out the patches of each
    /// round; the node's whole value needs all of them. `inputs`: the
    /// inputs' types, as for [`Self::output_type`] (a node may work patch
    /// by patch on some types only).
    fn patch_stages(&self, _inputs: &[Ty<<Self::Value as EngineValue>::Type>]) -> usize {
        0
    }
}

/// One shard of a sharded build: shard `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// `I/N`, as `--shard` takes it (0 ≤ I < N).
    pub fn parse(s: &str) -> std::result::Result<Shard, String> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("{s:?}: give the shard as I/N, such as 0/4"))?;
        let num = |v: &str| {
            v.trim()
                .parse::<usize>()
                .map_err(|e| format!("{s:?}: {v:?} is not a count ({e})"))
        };
        let (index, count) = (num(i)?, num(n)?);
        if count == 0 || index >= count {
            return Err(format!(
                "{s:?}: shard I of N needs 0 ≤ I < N (shards are counted from 0)"
            ));
        }
        Ok(Shard { index, count })
    }

    /// Whether work item `n` (counted in a fixed order) is this shard's:
    /// items go round the shards in turn, so every shard gets the same
    /// number of each node's patches, give or take one.
    pub fn owns(&self, n: usize) -> bool {
        n % self.count == self.index
    }
}

/// What a node gets from the engine when it runs.
pub struct RunContext<'a, V> {
    /// The graph file's directory: paths in the graph are relative to it.
    pub graph_dir: &'a Path,
    /// The per-patch cache, for nodes that work patch by patch (none:
    /// compute every patch), which in a sharded build also says which
    /// patches are this shard's.
    pub patches: Option<&'a PatchMemo<'a, V>>,
}

impl<V: EngineValue> RunContext<'_, V> {
    /// A context with no per-patch cache (library callers).
    pub fn uncached(graph_dir: &Path) -> RunContext<'_, V> {
        RunContext {
            graph_dir,
            patches: None,
        }
    }

    /// Whether the node should make its whole value once it has every
    /// patch: always, except in a shard whose node no later patch-wise work
    /// needs (the final build assembles it; the shards' work stays even).
    pub fn assemble(&self) -> bool {
        self.patches.is_none_or(|m| m.assemble())
    }

    /// Whether this is a shard's run (its cache may lack other shards'
    /// patches: a pipeline then makes its own patches before it looks for
    /// the rest).
    pub fn sharded(&self) -> bool {
        self.patches.is_some_and(|m| m.sharded())
    }

    /// The whole value of one stage of the node's work, from the inputs
    /// with the digests `parts` and `shared` (see [`PatchMemo::stage`]):
    /// cached (its `patches()` patches then count as found), or `f()`'s.
    pub fn stage(
        &self,
        parts: &[Digest],
        shared: &[Digest],
        patches: &dyn Fn() -> Result<usize>,
        f: impl FnOnce() -> Result<V>,
    ) -> Result<std::sync::Arc<V>> {
        match self.patches {
            Some(m) => m.stage(parts, shared, patches, f),
            None => f().map(std::sync::Arc::new),
        }
    }

    /// Asks the cache at once about the patches (index, the digests of its
    /// inputs and of the whole values every patch uses) about to be asked
    /// for with [`RunContext::per_patch`] and the same `whole` (see
    /// [`PatchMemo::prefetch`]).
    pub fn prefetch(&self, patches: &[(usize, Vec<Digest>, Vec<Digest>)], whole: bool) {
        if let Some(m) = self.patches {
            m.prefetch(patches, whole);
        }
    }

    /// Patch `index`'s result (patches counted in a fixed order): from the
    /// per-patch cache when its inputs (the digests `parts`, and the digests
    /// `shared` of whole values every patch uses) were seen with the same
    /// parameters and files, otherwise `f()`'s; in a sharded build, `None`
    /// for a patch of another shard that the cache does not hold yet, or
    /// (unless `whole`: the caller needs every patch) that it does not look
    /// up.
    pub fn per_patch(
        &self,
        index: usize,
        parts: &[Digest],
        shared: &[Digest],
        whole: bool,
        f: impl FnOnce() -> Result<V>,
    ) -> Result<Option<std::sync::Arc<V>>> {
        match self.patches {
            Some(m) => m.get_or_compute(index, parts, shared, whole, f),
            None => f().map(|v| Some(std::sync::Arc::new(v))),
        }
    }
}
