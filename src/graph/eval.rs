//! The evaluator: computes a validated graph level by level (nodes whose
//! inputs are ready run in parallel on rayon), through the cache, then writes
//! the exports that changed.
//!
//! Cache key = blake3 of: the key format version, node kind and implementation
//! version, the canonical parameters (floats by their bits), the digests of the
//! input *values*, and the bytes of every file the node reads. Because keys use
//! value digests, an upstream node that recomputes to the same value stops
//! recomputation downstream (early cutoff). Results do not depend on the thread
//! count: each node is a pure function of its key's contents.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::artifacts::{Artifacts, Outcome};
use super::cache::{Cache, Entry, Lookup};
use super::error::{GraphError, GraphErrorKind};
use super::format::{FORMAT_VERSION, Graph};
use super::hash::hash_params;
use super::node::{EngineValue, NodeKind, RunContext, Shard};
use super::shards::{ShardProgress, Share, progress_name, shard_share};
use super::validate::{check_export_paths, check_export_targets, validate_typed};
use crate::digest::{Digest, hex};

/// Bumped when the cache key's composition changes. 3: nodes serialise as
/// newtype variants of their kinds' structs (one file per kind).
pub const KEY_VERSION: u32 = 3;

/// How to build.
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// Export paths are relative to this directory.
    pub out_dir: PathBuf,
    /// Worker threads (default: rayon's, i.e. the cores).
    pub jobs: Option<usize>,
    /// Say why each computed node ran.
    pub explain: bool,
    /// Write nothing; report outputs that would change.
    pub locked: bool,
    pub allow_outside_out: bool,
    /// Build one shard's share of the patch-wise work into the cache, and
    /// write no output (the final build without it does).
    pub shard: Option<Shard>,
    /// Keep every node's value in the report (`BuildReport::values`, for
    /// viewers such as the live page); otherwise it holds the values the
    /// build needed, and a cached value no node needs is not read.
    pub values: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Computed,
    Cached,
    /// A sharded build: the node did its share of patches, and others are
    /// not in the cache yet.
    Deferred,
    /// A sharded build: the node is another shard's, or waits for an input
    /// that is not in the cache yet.
    Skipped,
}

#[derive(Debug, Clone, Serialize)]
pub struct NodeReport {
    pub id: String,
    pub kind: String,
    pub status: Status,
    pub ms: f64,
    pub digest: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// For nodes that work patch by patch: patches computed and taken from
    /// the cache.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub patches: Option<PatchCounts>,
    /// Something the user should know that did not stop the build.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

/// Per-patch work of one node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PatchCounts {
    pub computed: usize,
    pub cached: usize,
    /// A sharded build: patches of other shards not in the cache yet.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub deferred: usize,
    /// A sharded build: of the cached patches, those that are this shard's.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub cached_own: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum OutputStatus {
    Written,
    Unchanged,
    WouldChange,
    /// A stale file of the export, deleted.
    Removed,
}

#[derive(Debug, Clone, Serialize)]
pub struct OutputReport {
    pub node: String,
    pub path: String,
    /// blake3 of the file's bytes.
    pub digest: String,
    pub status: OutputStatus,
}

#[derive(Debug, Clone, Serialize)]
pub struct BuildReport<V> {
    /// The report's format: 2 since the per-node `tiles` became `patches`.
    pub format: u32,
    pub tool: String,
    pub graph: String,
    pub graph_digest: String,
    pub nodes: Vec<NodeReport>,
    pub outputs: Vec<OutputReport>,
    pub computed: usize,
    pub cached: usize,
    /// The shard this build was, if sharded.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// What this build moved to and from the cache's remote tier.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cache_traffic: Option<crate::io::store::Traffic>,
    pub ms: f64,
    /// Every node's value, by name, for viewers of the build (the live page).
    #[serde(skip)]
    pub values: BTreeMap<String, Arc<V>>,
}

impl<V> BuildReport<V> {
    /// Whether any output differs from what is on disk (`--locked`).
    pub fn would_change(&self) -> bool {
        self.outputs
            .iter()
            .any(|o| o.status == OutputStatus::WouldChange)
    }
}

/// The build report's format ([`BuildReport::format`]).
pub const REPORT_FORMAT: u32 = 2;

/// What the last build recorded about a node, for `--explain`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct NodeRecord {
    key: String,
    version: u32,
    params: serde_json::Value,
    inputs: BTreeMap<String, String>,
    files: BTreeMap<String, String>,
}

/// The digest of the whole graph (format, models and nodes, canonically).
pub fn graph_digest<N: NodeKind>(g: &Graph<N>) -> Digest {
    let mut h = blake3::Hasher::new();
    h.update(b"styledem-graph");
    h.update(&FORMAT_VERSION.to_le_bytes());
    hash_params(&g.models, &mut h);
    hash_params(&g.nodes, &mut h);
    *h.finalize().as_bytes()
}

fn records_name<N>(g: &Graph<N>) -> String {
    let abs = std::fs::canonicalize(&g.path).unwrap_or_else(|_| g.path.clone());
    format!(
        "explain-{}.json",
        &hex(blake3::hash(abs.to_string_lossy().as_bytes()).as_bytes())[..32]
    )
}

struct Done<V> {
    report: NodeReport,
    /// The value, once something needed it: a node found in the cache is
    /// known by its entry's digest, and its value is read only when a node
    /// that runs, an output or `BuildOptions::values` needs it.
    value: std::sync::OnceLock<Arc<V>>,
    digest: Digest,
    key: Digest,
    params_key: Digest,
    /// Computed again when its stored value was found bad after its entry.
    recomputed: std::sync::atomic::AtomicBool,
    record: NodeRecord,
}

/// What running a node gave: its value, or (a sharded build) its share of
/// patches, the rest left to other shards.
enum Ran<V> {
    Done(Box<Done<V>>),
    Deferred(NodeReport),
}

/// Builds the graph.
pub fn build<N: NodeKind>(
    g: &Graph<N>,
    cache: &Cache<N::Value>,
    opts: &BuildOptions,
    on_node: &(dyn Fn(&NodeReport) + Sync),
) -> Result<BuildReport<N::Value>, GraphError> {
    build_cancellable(g, cache, opts, on_node, None)
}

/// Builds the graph; when `cancel` becomes true the build stops between
/// levels (before any export is written) with a `Superseded` error.
pub fn build_cancellable<N: NodeKind>(
    g: &Graph<N>,
    cache: &Cache<N::Value>,
    opts: &BuildOptions,
    on_node: &(dyn Fn(&NodeReport) + Sync),
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Result<BuildReport<N::Value>, GraphError> {
    let t0 = Instant::now();
    let traffic0 = cache.traffic();
    let cancelled = || cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::SeqCst));
    let superseded = || {
        g.error(
            GraphErrorKind::Superseded,
            None,
            "superseded by a newer change",
        )
    };
    let (order, types) = validate_typed(g)?;
    check_export_paths(g, opts.allow_outside_out)?;
    check_export_targets(g, &opts.out_dir, opts.allow_outside_out)?;
    // A build replaces all its outputs or none, even when killed
    // (`io::commit`); beginning finishes what a killed build left. A shard
    // writes no output.
    let mut txn = opts
        .shard
        .is_none()
        .then(|| crate::io::commit::Transaction::begin(&opts.out_dir));
    let share = opts.shard.map(|s| shard_share(g, &order, &types, s));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.unwrap_or(0))
        .build()
        .map_err(|e| {
            g.error(
                GraphErrorKind::Io,
                None,
                format!("cannot start worker threads: {e}"),
            )
        })?;

    // Levels: a node runs once every input's level is done.
    let mut level: HashMap<&str, usize> = HashMap::new();
    for id in &order {
        let l = g.nodes[id]
            .inputs()
            .iter()
            .map(|i| level[i.node] + 1)
            .max()
            .unwrap_or(0);
        level.insert(id, l);
    }
    let depth = level.values().copied().max().map_or(0, |m| m + 1);
    let previous: HashMap<String, NodeRecord> = cache
        .read_record(&records_name(g))
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();

    let mut done: HashMap<String, Done<N::Value>> = HashMap::new();
    // Reports of the nodes a sharded build did not finish.
    let mut unfinished: HashMap<String, NodeReport> = HashMap::new();
    // Each file is read and hashed once per build, however many nodes use it
    // (every node of a model hashes the model's weights into its key).
    let file_digests = FileDigests::default();
    let run = Run {
        g,
        cache,
        opts,
        file_digests: &file_digests,
        share: share.as_ref(),
    };
    for l in 0..depth {
        if cancelled() {
            return Err(superseded());
        }
        let (ids, skipped): (Vec<&String>, Vec<&String>) = order
            .iter()
            .filter(|id| level[id.as_str()] == l)
            .partition(|id| {
                share.as_ref().is_none_or(|share| {
                    share.run.contains(id.as_str())
                        && g.nodes[id.as_str()]
                            .inputs()
                            .iter()
                            .all(|i| done.contains_key(i.node))
                })
            });
        for id in skipped {
            let r = NodeReport {
                id: id.clone(),
                kind: g.nodes[id].kind().to_string(),
                status: Status::Skipped,
                ms: 0.0,
                digest: String::new(),
                reason: None,
                patches: None,
                warning: None,
            };
            on_node(&r);
            unfinished.insert(id.clone(), r);
        }
        let results: Vec<Result<Ran<N::Value>, GraphError>> = pool.install(|| {
            ids.par_iter()
                .map(|id| run_node(&run, id, &done, previous.get(id.as_str())))
                .collect()
        });
        for r in results {
            match r? {
                Ran::Done(d) => {
                    on_node(&d.report);
                    done.insert(d.report.id.clone(), *d);
                }
                Ran::Deferred(r) => {
                    on_node(&r);
                    unfinished.insert(r.id.clone(), r);
                }
            }
        }
    }

    if cancelled() {
        return Err(superseded());
    }
    // The files nodes write, in name order, staged in one transaction.
    let mut outputs = Vec::new();
    for (id, node) in &g.nodes {
        let Some(txn) = txn.as_mut() else { break };
        if node.outputs().is_empty() {
            continue;
        }
        let mut out = Artifacts::new(&opts.out_dir, txn, opts.locked);
        let value = run.value(id, &done)?;
        let r = node.write(&value, &mut out);
        let field = out.field;
        let written = std::mem::take(&mut out.written);
        r.map_err(|e| {
            g.error(
                node_kind(&e),
                g.field_span(id, field),
                format!("node {id:?} ({}): {e}", node.kind()),
            )
        })?;
        for w in written {
            outputs.push(OutputReport {
                node: id.clone(),
                path: w.path.display().to_string(),
                digest: hex(&w.digest),
                status: match w.outcome {
                    Outcome::Written => OutputStatus::Written,
                    Outcome::Unchanged => OutputStatus::Unchanged,
                    Outcome::WouldChange => OutputStatus::WouldChange,
                    Outcome::Removed => OutputStatus::Removed,
                },
            });
        }
    }

    if let Some(txn) = txn {
        txn.commit().map_err(|e| {
            g.error(
                GraphErrorKind::Io,
                None,
                format!("cannot replace the outputs: {e}"),
            )
        })?;
    }

    let values: BTreeMap<String, Arc<N::Value>> = if opts.values {
        let mut v = BTreeMap::new();
        for id in done.keys() {
            v.insert(id.clone(), run.value(id, &done)?);
        }
        v
    } else {
        done.iter()
            .filter_map(|(k, d)| Some((k.clone(), d.value.get()?.clone())))
            .collect()
    };
    let records: BTreeMap<&str, &NodeRecord> =
        done.iter().map(|(k, d)| (k.as_str(), &d.record)).collect();
    // Shards leave the explain records to the final build (they would
    // race to write them).
    if !opts.locked
        && opts.shard.is_none()
        && let Ok(bytes) = serde_json::to_vec(&records)
    {
        let _ = cache.write_record(&records_name(g), &bytes);
    }
    let mut nodes: Vec<NodeReport> = order
        .iter()
        .filter_map(|id| {
            done.get(id)
                .map(|d| {
                    let mut r = d.report.clone();
                    if d.recomputed.load(std::sync::atomic::Ordering::Relaxed) {
                        r.status = Status::Computed;
                        r.reason = Some("its cached value was corrupt and was discarded".into());
                    }
                    r
                })
                .or_else(|| unfinished.get(id).cloned())
        })
        .collect();
    nodes.sort_by(|a, b| a.id.cmp(&b.id));
    let count = |s: Status| nodes.iter().filter(|n| n.status == s).count();
    let (computed, cached) = (count(Status::Computed), count(Status::Cached));
    // Every patch uploaded before the progress record says it is done.
    cache.flush();
    if let Some(shard) = opts.shard {
        let name = progress_name(g, shard);
        let before = cache
            .read_record(&name)
            .and_then(|b| serde_json::from_slice(&b).ok());
        let progress = ShardProgress::of(shard, &nodes, before);
        if let Ok(bytes) = serde_json::to_vec(&progress) {
            let _ = cache.write_record(&name, &bytes);
        }
    }
    Ok(BuildReport {
        format: REPORT_FORMAT,
        tool: concat!("styledem ", env!("CARGO_PKG_VERSION")).to_string(),
        graph: g.path.display().to_string(),
        graph_digest: hex(&graph_digest(g)),
        cached,
        computed,
        shard: opts.shard,
        cache_traffic: cache.traffic().zip(traffic0).map(|(a, b)| a.since(&b)),
        nodes,
        outputs,
        ms: t0.elapsed().as_secs_f64() * 1e3,
        values,
    })
}

/// The digests of the files one build reads, each computed once.
#[derive(Default)]
struct FileDigests(std::sync::Mutex<HashMap<std::path::PathBuf, blake3::Hash>>);

impl FileDigests {
    fn get(&self, path: &std::path::Path) -> std::io::Result<blake3::Hash> {
        if let Some(d) = self.0.lock().ok().and_then(|m| m.get(path).copied()) {
            return Ok(d);
        }
        let d = super::files::digest(path)?;
        if let Ok(mut m) = self.0.lock() {
            m.insert(path.to_path_buf(), d);
        }
        Ok(d)
    }
}

/// The per-patch cache of one node's run: a patch's result is cached under a
/// key of the node's kind, version and parameters and the digests of that
/// patch's inputs alone.
pub struct PatchMemo<'a, V> {
    cache: &'a Cache<V>,
    params_key: Digest,
    /// A sharded build's shard, and where this node's patches start in the
    /// round of shards (from its key, so that nodes with few patches do not
    /// all give their first to shard 0).
    shard: Option<(Shard, usize)>,
    /// Whether the node should make its whole value from its patches: not
    /// in a shard, unless later patch-wise work needs the value (the final
    /// build assembles it otherwise, and the shards stay even).
    assemble: bool,
    /// What became of each patch (by its key), so that a patch a pipeline
    /// asks for twice (a shard's own patches, then every patch to stitch)
    /// counts once, as the most that was done for it.
    outcomes: std::sync::Mutex<HashMap<Digest, PatchOutcome>>,
    /// Whether the cache held each of the shard's own patches looked up
    /// ahead ([`PatchMemo::prefetch`]), by key.
    known: std::sync::Mutex<HashMap<Digest, bool>>,
    /// Patch values read ahead ([`PatchMemo::prefetch`] of a `whole` row),
    /// by key, until they are asked for.
    fetched: std::sync::Mutex<HashMap<Digest, Arc<V>>>,
}

/// What became of one patch in one run, least first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum PatchOutcome {
    /// Another shard's, not in the cache yet.
    Deferred,
    /// Found in the cache (`own`: this shard's).
    Cached {
        own: bool,
    },
    Computed,
}

impl<'a, V: EngineValue> PatchMemo<'a, V> {
    fn new(cache: &'a Cache<V>, params_key: Digest, shard: Option<Shard>, assemble: bool) -> Self {
        let offset = u64::from_le_bytes(params_key[..8].try_into().unwrap_or([0; 8]));
        PatchMemo {
            cache,
            params_key,
            shard: shard.map(|s| (s, (offset % s.count as u64) as usize)),
            assemble: shard.is_none() || assemble,
            outcomes: Default::default(),
            known: Default::default(),
            fetched: Default::default(),
        }
    }

    /// Whether this is a shard's run, whose cache may lack other shards'
    /// patches.
    pub fn sharded(&self) -> bool {
        self.shard.is_some()
    }

    fn note(&self, key: Digest, o: PatchOutcome) {
        let mut m = self.outcomes.lock().unwrap_or_else(|e| e.into_inner());
        let e = m.entry(key).or_insert(o);
        *e = (*e).max(o);
    }

    /// Whether the node should make its whole value once it has every
    /// patch (else, in a shard, it makes its own patches and defers).
    pub fn assemble(&self) -> bool {
        self.assemble
    }

    fn counts(&self) -> Option<PatchCounts> {
        let m = self.outcomes.lock().unwrap_or_else(|e| e.into_inner());
        let mut c = PatchCounts::default();
        for o in m.values() {
            match o {
                PatchOutcome::Deferred => c.deferred += 1,
                PatchOutcome::Cached { own } => {
                    c.cached += 1;
                    c.cached_own += usize::from(*own);
                }
                PatchOutcome::Computed => c.computed += 1,
            }
        }
        (!m.is_empty()).then_some(c)
    }

    /// The cached result for patch `index` whose inputs have the digests
    /// `parts` (plus the digests `shared` of whole values every patch uses),
    /// or `f()`'s; `None` for another shard's patch that the cache does not
    /// hold yet. Unless the caller needs `whole` (every patch's value), a
    /// shard reads no patch: another shard's is not looked up (it is
    /// deferred), and one of its own found in the cache is only counted.
    pub fn get_or_compute(
        &self,
        index: usize,
        parts: &[Digest],
        shared: &[Digest],
        whole: bool,
        f: impl FnOnce() -> crate::error::Result<V>,
    ) -> crate::error::Result<Option<Arc<V>>> {
        let key = self.key(b"styledem-tile-key", parts, shared);
        let own = self.owns(index);
        let fetched = self
            .fetched
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&key);
        if let Some(v) = fetched {
            self.note(key, PatchOutcome::Cached { own });
            return Ok(Some(v));
        }
        // Looked up ahead: absent, it is made with no look-up of its own.
        let known = self
            .known
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&key);
        if self.shard.is_some() && !whole {
            if !own {
                self.note(key, PatchOutcome::Deferred);
                return Ok(None);
            }
            let found = known.unwrap_or_else(|| matches!(self.cache.entry(&key), Entry::Found(..)));
            if found {
                self.note(key, PatchOutcome::Cached { own });
                return Ok(None);
            }
        }
        if known != Some(false)
            && let Lookup::Hit(v, _) = self.cache.get(&key)
        {
            self.note(key, PatchOutcome::Cached { own });
            return Ok(Some(v));
        }
        if !own {
            self.note(key, PatchOutcome::Deferred);
            return Ok(None);
        }
        let v = Arc::new(f()?);
        self.note(key, PatchOutcome::Computed);
        // A patch that cannot be cached is still a correct result (but in a
        // sharded build, one the final build must compute again). Its
        // upload to a remote tier goes on while the next patch is made.
        let _ = self.cache.put_later(&key, v.clone());
        Ok(Some(v))
    }

    /// Whether this process makes patch `index` (every patch, unless this
    /// is a shard).
    fn owns(&self, index: usize) -> bool {
        self.shard.is_none_or(|(s, offset)| s.owns(index + offset))
    }

    /// Asks the cache at once about patches (by index, the digests of its
    /// inputs, and the digests of what every patch uses) that
    /// [`PatchMemo::get_or_compute`] is about to be asked for one by one,
    /// so that it need not ask for each: one wait for many on a remote
    /// cache. `whole`: their values are read (all of the patches); else
    /// only whether this shard's own are there (nothing outside a shard).
    pub fn prefetch(&self, patches: &[(usize, Vec<Digest>, Vec<Digest>)], whole: bool) {
        if !whole && self.shard.is_none() {
            return;
        }
        let keys: Vec<Digest> = patches
            .iter()
            .filter(|(index, ..)| whole || self.owns(*index))
            .map(|(_, parts, shared)| self.key(b"styledem-tile-key", parts, shared))
            .collect();
        let found: Vec<bool> = if whole {
            let mut fetched = Vec::new();
            let found = (self.cache.get_many(&keys).into_iter().zip(&keys))
                .map(|(lookup, key)| match lookup {
                    Lookup::Hit(v, _) => {
                        fetched.push((*key, v));
                        true
                    }
                    Lookup::Miss { .. } => false,
                })
                .collect();
            let mut f = self.fetched.lock().unwrap_or_else(|e| e.into_inner());
            f.extend(fetched);
            found
        } else {
            self.cache.entries(&keys)
        };
        let mut known = self.known.lock().unwrap_or_else(|e| e.into_inner());
        known.extend(keys.into_iter().zip(found).filter(|(_, f)| !whole || !f));
    }

    /// The whole value of one stage of the node's work (a cascade's coarse
    /// stage, stitched and drained) from the inputs with the digests
    /// `parts` and `shared`: from the cache, or `f()`'s, then stored, so
    /// that the shards of a later round and the final build take it whole
    /// instead of reading and stitching its patches again. Found, it counts
    /// as its `patches()` patches found (so that reports and shard progress
    /// count the same patches whichever way a stage came). `f`'s errors (a
    /// shard's [`crate::Error::Deferred`]) pass through.
    pub fn stage(
        &self,
        parts: &[Digest],
        shared: &[Digest],
        patches: &dyn Fn() -> crate::error::Result<usize>,
        f: impl FnOnce() -> crate::error::Result<V>,
    ) -> crate::error::Result<Arc<V>> {
        let key = self.key(b"styledem-stage-key", parts, shared);
        if let Lookup::Hit(v, _) = self.cache.get(&key) {
            for i in 0..patches()? {
                let own = self.owns(i);
                let id = self.key(b"styledem-stage-patch", &[key], &[blake3_index(i)]);
                self.note(id, PatchOutcome::Cached { own });
            }
            return Ok(v);
        }
        let v = Arc::new(f()?);
        let _ = self.cache.put(&key, v.clone());
        Ok(v)
    }

    fn key(&self, domain: &[u8], parts: &[Digest], shared: &[Digest]) -> Digest {
        let mut h = blake3::Hasher::new();
        h.update(domain);
        h.update(&self.params_key);
        for p in parts.iter().chain(shared) {
            h.update(p);
        }
        *h.finalize().as_bytes()
    }
}

/// A patch's index as a digest, to name it in [`PatchMemo`]'s counts.
fn blake3_index(i: usize) -> Digest {
    *blake3::hash(&(i as u64).to_le_bytes()).as_bytes()
}

/// What every node of one build runs with.
struct Run<'a, N: NodeKind> {
    g: &'a Graph<N>,
    cache: &'a Cache<N::Value>,
    opts: &'a BuildOptions,
    file_digests: &'a FileDigests,
    share: Option<&'a Share>,
}

fn run_node<N: NodeKind>(
    run: &Run<'_, N>,
    id: &str,
    done: &HashMap<String, Done<N::Value>>,
    previous: Option<&NodeRecord>,
) -> Result<Ran<N::Value>, GraphError> {
    let Run {
        g,
        cache,
        opts,
        file_digests,
        ..
    } = *run;
    let t = Instant::now();
    let node = &g.nodes[id];
    let node_err = |field: &str, kind: GraphErrorKind, e: String| {
        g.error(
            kind,
            g.field_span(id, field),
            format!("node {id:?} ({}): {e}", node.kind()),
        )
    };
    let mut h = blake3::Hasher::new();
    h.update(b"styledem-node-key");
    h.update(&KEY_VERSION.to_le_bytes());
    h.update(&<N::Value as EngineValue>::FORMAT.to_le_bytes());
    h.update(node.kind().as_bytes());
    h.update(&node.version().to_le_bytes());
    hash_params(node, &mut h);
    let mut files = BTreeMap::new();
    for f in node.files(&g.dir) {
        let fd = file_digests
            .get(&f)
            .map_err(|e| node_err("path", GraphErrorKind::Io, format!("{}: {e}", f.display())))?;
        h.update(f.to_string_lossy().as_bytes());
        h.update(fd.as_bytes());
        files.insert(f.display().to_string(), fd.to_hex().to_string());
    }
    // Per-patch keys cover the same kind, version, parameters and files (model
    // weights), but only the tile's own inputs (so one changed tile
    // recomputes alone).
    let params_key = *h.clone().finalize().as_bytes();
    let mut input_digests = BTreeMap::new();
    for input in node.inputs() {
        let d = &done[input.node];
        h.update(&d.digest);
        input_digests.insert(input.field.to_string(), hex(&d.digest));
    }
    let key = *h.finalize().as_bytes();
    let record = NodeRecord {
        key: hex(&key),
        version: node.version(),
        params: serde_json::to_value(node).unwrap_or_default(),
        inputs: input_digests,
        files,
    };
    let mut patch_counts = None;
    let mut warning = None;
    // A node found in the cache is known by its entry: its value is read
    // only if something needs it (`Run::value`).
    let (value, digest, status, corrupt) = match cache.entry(&key) {
        Entry::Found(d, v) => (v, d, Status::Cached, false),
        Entry::Missing { corrupt } => {
            let inputs = node
                .inputs()
                .iter()
                .map(|i| run.value(i.node, done))
                .collect::<Result<Vec<_>, _>>()?;
            match run.compute(id, &inputs, &key, &params_key)? {
                Computed::Value(v, d, counts, w) => {
                    patch_counts = counts;
                    warning = w;
                    (Some(v), d, Status::Computed, corrupt)
                }
                Computed::Deferred(counts) => {
                    return Ok(Ran::Deferred(NodeReport {
                        id: id.to_string(),
                        kind: node.kind().to_string(),
                        status: Status::Deferred,
                        ms: t.elapsed().as_secs_f64() * 1e3,
                        digest: String::new(),
                        reason: None,
                        patches: counts,
                        warning: None,
                    }));
                }
            }
        }
    };
    let reason =
        (opts.explain && status == Status::Computed).then(|| explain(&record, previous, corrupt));
    Ok(Ran::Done(Box::new(Done {
        report: NodeReport {
            id: id.to_string(),
            kind: node.kind().to_string(),
            status,
            ms: t.elapsed().as_secs_f64() * 1e3,
            digest: hex(&digest),
            reason,
            patches: patch_counts,
            warning,
        },
        value: value.map_or_else(std::sync::OnceLock::new, std::sync::OnceLock::from),
        digest,
        key,
        params_key,
        recomputed: Default::default(),
        record,
    })))
}

/// What computing a node gave.
enum Computed<V> {
    /// The value, its digest, its patch counts and a warning.
    Value(Arc<V>, Digest, Option<PatchCounts>, Option<String>),
    /// A sharded build's share of its patches, the rest left to others.
    Deferred(Option<PatchCounts>),
}

impl<N: NodeKind> Run<'_, N> {
    /// Runs node `id` on `inputs` and stores its value under `key`.
    fn compute(
        &self,
        id: &str,
        inputs: &[Arc<N::Value>],
        key: &Digest,
        params_key: &Digest,
    ) -> Result<Computed<N::Value>, GraphError> {
        let (g, cache) = (self.g, self.cache);
        let node = &g.nodes[id];
        let assemble = self.share.is_none_or(|s| s.feeds.contains(id));
        let refs: Vec<&N::Value> = inputs.iter().map(|v| v.as_ref()).collect();
        let memo = PatchMemo::new(cache, *params_key, self.opts.shard, assemble);
        let ctx = RunContext {
            graph_dir: &g.dir,
            patches: Some(&memo),
        };
        let v = match node.run(&ctx, &refs) {
            Ok(v) => Arc::new(v),
            Err(crate::error::Error::Deferred) => return Ok(Computed::Deferred(memo.counts())),
            Err(e) => {
                let field = match &e {
                    crate::error::Error::Input { field, .. } => field,
                    _ => "input",
                };
                return Err(g.error(
                    node_kind(&e),
                    g.field_span(id, field),
                    format!("node {id:?} ({}): {e}", node.kind()),
                ));
            }
        };
        // A cache that cannot be written (read-only, full) costs the next
        // build this value, not this build.
        let (d, warning) = match cache.put(key, v.clone()) {
            Ok(d) => (d, None),
            Err(e) => (
                cache.put_memory_only(key, v.clone()),
                Some(format!(
                    "cannot write the cache ({e}); the value is kept in memory only"
                )),
            ),
        };
        Ok(Computed::Value(v, d, memo.counts(), warning))
    }

    /// The value of the finished node `id`: read from the cache the first
    /// time it is needed; if its stored value has gone bad since its entry
    /// was read, computed again (from its inputs' values, read or computed
    /// the same way).
    fn value(
        &self,
        id: &str,
        done: &HashMap<String, Done<N::Value>>,
    ) -> Result<Arc<N::Value>, GraphError> {
        let d = &done[id];
        if let Some(v) = d.value.get() {
            return Ok(v.clone());
        }
        let v = match self.cache.get(&d.key) {
            Lookup::Hit(v, digest) if digest == d.digest => v,
            _ => {
                let node = &self.g.nodes[id];
                let inputs = node
                    .inputs()
                    .iter()
                    .map(|i| self.value(i.node, done))
                    .collect::<Result<Vec<_>, _>>()?;
                match self.compute(id, &inputs, &d.key, &d.params_key)? {
                    Computed::Value(v, ..) => {
                        d.recomputed
                            .store(true, std::sync::atomic::Ordering::Relaxed);
                        v
                    }
                    Computed::Deferred(_) => {
                        return Err(self.g.error(
                            GraphErrorKind::Incomplete,
                            self.g.node_span(id),
                            format!(
                                "node {id:?}: its cached value was corrupt, and some of the \
                                 patches it needs are another shard's; run the shards again"
                            ),
                        ));
                    }
                }
            }
        };
        Ok(d.value.get_or_init(|| v).clone())
    }
}

/// Why a node was computed, from the previous build's record.
fn explain(now: &NodeRecord, before: Option<&NodeRecord>, corrupt: bool) -> String {
    if corrupt {
        return "its cache entry was corrupt and was discarded".into();
    }
    let Some(before) = before else {
        return "first build of this node (no earlier record)".into();
    };
    if now.key == before.key {
        return "no cache entry for it (the cache was cleared or moved)".into();
    }
    let mut why = Vec::new();
    if now.version != before.version {
        why.push(format!(
            "implementation version {} → {}",
            before.version, now.version
        ));
    }
    let fields = |v: &serde_json::Value| -> BTreeMap<String, serde_json::Value> {
        v.as_object()
            .and_then(|o| o.values().next())
            .and_then(|f| f.as_object())
            .map(|f| f.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default()
    };
    let (a, b) = (fields(&before.params), fields(&now.params));
    if before.params.as_object().and_then(|o| o.keys().next())
        != now.params.as_object().and_then(|o| o.keys().next())
    {
        why.push("node kind changed".into());
    } else {
        for (k, v) in &b {
            let old = a.get(k).cloned().unwrap_or(serde_json::Value::Null);
            if &old != v {
                why.push(format!("parameter {k} changed ({old} → {v})"));
            }
        }
    }
    for (k, d) in &now.inputs {
        if before.inputs.get(k) != Some(d) {
            why.push(format!("input {k} changed"));
        }
    }
    for (f, d) in &now.files {
        if before.files.get(f) != Some(d) {
            why.push(format!("file {f} changed"));
        }
    }
    if why.is_empty() {
        "its cache key changed".into()
    } else {
        why.join("; ")
    }
}

/// The kind of a node's failure: I/O when the file system failed it.
fn node_kind(e: &crate::error::Error) -> GraphErrorKind {
    if e.is_io() {
        GraphErrorKind::Io
    } else {
        GraphErrorKind::Node
    }
}
