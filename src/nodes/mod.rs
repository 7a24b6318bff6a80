//! The node kinds: the terrain vocabulary of the graph engine. Each kind is
//! one struct in one file that holds all of it (its fields, their checks,
//! its inputs, output type, version, the files it reads, its run and the
//! files it writes, through [`Kind`]); the registry below names every kind
//! once, and makes the [`Node`] enum the engine parses graph files into
//! (RON's `Kind(field: …)` syntax) and the [`NodeKind`] it evaluates.
//! A new kind is a new file and one registry line.
//!
//! Nodes read files only through `io` (`Load`, `Sketch`'s image,
//! `MaskBlend`'s mask) and the model store ([`models`]); they write files
//! only through the engine ([`Kind::write`]).

pub mod blend;
pub mod cascade;
pub mod clamp;
pub mod crop;
pub mod erode;
pub mod export;
pub mod fill_voids;
pub mod hydrology;
pub mod latent;
pub mod load;
pub mod maps;
pub mod models;
pub mod resample;
pub mod retarget;
pub mod sketch;
pub mod super_resolve;
pub mod tiles;
pub mod value;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::digest::Digest;
use crate::error::{Error, Result};
use crate::graph::artifacts::Artifacts;
use crate::graph::node::{FieldError, Output};
use crate::graph::{self, NodeKind};
use crate::heightfield::Heightfield;

pub use export::{CompressionParam, SampleTypeParam};
pub use value::{Value, ValueType, heightfield_digest};

/// One input of a node (the engine's [`graph::Input`] of terrain values).
pub type Input<'a> = graph::Input<'a, ValueType>;
/// The static type of a node's value.
pub type Ty = graph::Ty<ValueType>;
/// What a node gets from the engine when it runs.
pub type RunContext<'a> = graph::RunContext<'a, Value>;
/// A parsed graph file of terrain nodes.
pub type Graph = graph::Graph<Node>;
/// The cache of terrain values.
pub type Cache = graph::Cache<Value>;
/// A build's report, with its values.
pub type BuildReport = graph::BuildReport<Value>;
/// What watch mode reports.
pub type WatchEvent<'a> = graph::watch::WatchEvent<'a, Node>;

/// Reads and parses a graph file of terrain nodes.
pub fn load(path: &Path) -> std::result::Result<Graph, graph::GraphError> {
    graph::load(path)
}

/// Parses graph text; `path` names it in errors and anchors relative paths.
pub fn parse(path: &Path, source: &str) -> std::result::Result<Graph, graph::GraphError> {
    graph::parse(path, source)
}

/// One node kind: everything the engine needs of it but its name, which
/// the registry gives. Every method but [`Kind::inputs`] and [`Kind::run`]
/// has the most common answer as its default.
pub trait Kind {
    /// Implementation version: bumped when the kind's output changes for
    /// the same inputs, so cached values of the old implementation are not
    /// reused.
    const VERSION: u32;

    /// The nodes it reads, in the order [`Kind::run`] gets their values.
    fn inputs(&self) -> Vec<Input<'_>>;

    /// The output type from the inputs' types; a heightfield unless said.
    fn output_type(
        &self,
        _graph_dir: &Path,
        _inputs: &[Ty],
    ) -> std::result::Result<Ty, FieldError> {
        Ok(Ty::plain(ValueType::Heightfield))
    }

    /// Files it reads, whose bytes are part of its cache key.
    fn files(&self, _graph_dir: &Path) -> Vec<PathBuf> {
        Vec::new()
    }

    /// Checks parameters that the types alone do not constrain.
    fn check(&self) -> std::result::Result<(), FieldError> {
        Ok(())
    }

    /// Its fields naming model directories.
    fn models_mut(&mut self) -> Vec<&mut String> {
        Vec::new()
    }

    /// Computes the value from the inputs' values.
    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value>;

    /// The paths it writes under the output directory.
    fn outputs(&self) -> Vec<Output<'_>> {
        Vec::new()
    }

    /// Writes its files through the engine.
    fn write(&self, _value: &Value, _out: &mut Artifacts<'_>) -> Result<()> {
        Ok(())
    }

    /// Its rounds of patch-wise work ([`NodeKind::patch_stages`]).
    fn patch_stages(&self, _inputs: &[Ty]) -> usize {
        0
    }
}

/// The registry: `Name => struct` for every kind. It defines the [`Node`]
/// enum (one newtype variant per kind, named as in graph files), [`KINDS`],
/// and [`NodeKind`] for [`Node`] by dispatch to each kind's [`Kind`].
macro_rules! registry {
    ($($name:ident => $kind:ty,)*) => {
        /// A node of a graph file: one variant per kind.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        pub enum Node {
            $($name($kind),)*
        }

        /// Every node kind's name.
        pub const KINDS: &[&str] = &[$(stringify!($name),)*];

        impl NodeKind for Node {
            type Value = Value;

            fn kinds() -> &'static [&'static str] {
                KINDS
            }
            fn kind(&self) -> &'static str {
                match self {
                    $(Node::$name(_) => stringify!($name),)*
                }
            }
            fn version(&self) -> u32 {
                match self {
                    $(Node::$name(_) => <$kind as Kind>::VERSION,)*
                }
            }
            fn inputs(&self) -> Vec<Input<'_>> {
                match self {
                    $(Node::$name(n) => n.inputs(),)*
                }
            }
            fn output_type(
                &self,
                graph_dir: &Path,
                inputs: &[Ty],
            ) -> std::result::Result<Ty, FieldError> {
                match self {
                    $(Node::$name(n) => n.output_type(graph_dir, inputs),)*
                }
            }
            fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
                match self {
                    $(Node::$name(n) => n.files(graph_dir),)*
                }
            }
            fn check(&self) -> std::result::Result<(), FieldError> {
                match self {
                    $(Node::$name(n) => n.check(),)*
                }
            }
            fn models_mut(&mut self) -> Vec<&mut String> {
                match self {
                    $(Node::$name(n) => n.models_mut(),)*
                }
            }
            fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
                match self {
                    $(Node::$name(n) => n.run(ctx, inputs),)*
                }
            }
            fn outputs(&self) -> Vec<Output<'_>> {
                match self {
                    $(Node::$name(n) => n.outputs(),)*
                }
            }
            fn write(&self, value: &Value, out: &mut Artifacts<'_>) -> Result<()> {
                match self {
                    $(Node::$name(n) => n.write(value, out),)*
                }
            }
            fn patch_stages(&self, inputs: &[Ty]) -> usize {
                match self {
                    $(Node::$name(n) => n.patch_stages(inputs),)*
                }
            }
        }
    };
}

registry! {
    Load => load::Load,
    Resample => resample::Resample,
    Crop => crop::Crop,
    Sketch => sketch::Sketch,
    FillVoids => fill_voids::FillVoids,
    Retarget => retarget::Retarget,
    Lerp => blend::Lerp,
    Sample => latent::Sample,
    Encode => latent::Encode,
    Generate => latent::Generate,
    StyleMix => latent::StyleMix,
    SuperResolve => super_resolve::SuperResolve,
    Cascade => cascade::Cascade,
    MaskBlend => blend::MaskBlend,
    Breach => hydrology::Breach,
    FillDepressions => hydrology::FillDepressions,
    Erode => erode::Erode,
    Maps => maps::Maps,
    Tile => tiles::Tile,
    Stitch => tiles::Stitch,
    Export => export::Export,
    Clamp => clamp::Clamp,
}

/// Input types.
pub(crate) const HF: &[ValueType] = &[ValueType::Heightfield];
pub(crate) const LATENT: &[ValueType] = &[ValueType::Latent];
pub(crate) const ANY: &[ValueType] = &[ValueType::Heightfield, ValueType::Latent];
pub(crate) const TILES: &[ValueType] = &[ValueType::Tiling];
pub(crate) const HF_OR_TILES: &[ValueType] = &[ValueType::Heightfield, ValueType::Tiling];

/// An input of `field`, naming `node`, accepting `accepts`.
pub(crate) fn input<'a>(
    field: &'static str,
    node: &'a str,
    accepts: &'static [ValueType],
) -> Input<'a> {
    Input {
        field,
        node,
        accepts,
    }
}

/// The value as a heightfield (the graph's types were checked before it ran).
pub(crate) fn heightfield(v: &Value) -> Result<&Heightfield> {
    v.as_heightfield()
        .ok_or_else(|| Error::parameter(format!("a heightfield was expected, not a {}", v.kind())))
}

/// The value as a latent.
pub(crate) fn latent_value(v: &Value) -> Result<&crate::nets::Latent> {
    v.as_latent()
        .ok_or_else(|| Error::parameter(format!("a latent was expected, not a {}", v.kind())))
}

/// A model path as written in a graph, resolved against the graph's directory
/// and tidied, so two spellings of one directory compare equal.
pub fn model_dir(graph_dir: &Path, model: &str) -> PathBuf {
    let p = graph_dir.join(model);
    p.canonicalize().unwrap_or(p)
}

/// The type of a latent of `model`.
pub(crate) fn latent_of(graph_dir: &Path, model: &str) -> Ty {
    Ty {
        kind: ValueType::Latent,
        model: Some(model_dir(graph_dir, model)),
    }
}

/// `a` when `a` and `b` are one type (latents of one model); else an error
/// at `field` saying what `what` are.
pub(crate) fn same(
    field: &'static str,
    a: &Ty,
    b: &Ty,
    what: &str,
) -> std::result::Result<Ty, FieldError> {
    let show = |p: &Option<PathBuf>| {
        p.as_ref()
            .map_or("none".into(), |p| p.display().to_string())
    };
    if a.kind != b.kind {
        return Err((field, format!("{what} are a {} and a {}", a.kind, b.kind)));
    }
    if a.model != b.model {
        return Err((
            field,
            format!(
                "{what} are latents of different models ({} and {})",
                show(&a.model),
                show(&b.model)
            ),
        ));
    }
    Ok(a.clone())
}

/// Patch `index`'s heightfield through the per-patch cache: from the
/// cache when the patch's inputs `parts` (and the whole values of digests
/// `shared`) were seen with the same parameters and files, otherwise
/// `f()`'s; in a sharded build, `None` for another shard's patch that the
/// cache does not hold yet.
pub fn per_patch(
    ctx: &RunContext<'_>,
    index: usize,
    parts: &[&Heightfield],
    shared: &[Digest],
    whole: bool,
    f: impl FnOnce() -> Result<Heightfield>,
) -> Result<Option<Heightfield>> {
    let digests: Vec<Digest> = parts.iter().map(|p| heightfield_digest(p)).collect();
    let Some(v) = ctx.per_patch(index, &digests, shared, whole, || {
        f().map(Value::Heightfield)
    })?
    else {
        return Ok(None);
    };
    cached_heightfield(v, "patch").map(Some)
}

/// The heightfield a cache entry of one patch or stage (`what`) holds.
pub fn cached_heightfield(v: std::sync::Arc<Value>, what: &str) -> Result<Heightfield> {
    match std::sync::Arc::try_unwrap(v).unwrap_or_else(|v| (*v).clone()) {
        Value::Heightfield(hf) => Ok(hf),
        other => Err(Error::parameter(format!(
            "a {what}'s cache entry holds a {}, not a heightfield",
            other.kind()
        ))),
    }
}
