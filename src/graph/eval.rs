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

use super::cache::{Cache, Lookup};
use super::error::{GraphError, GraphErrorKind};
use super::format::{FORMAT_VERSION, Graph};
use super::hash::hash_params;
use super::validate::{check_export_paths, check_export_targets, validate};
use super::value::{Digest, VALUE_FORMAT_VERSION, Value, hex};
use crate::heightfield::Heightfield;
use crate::nodes::export::{
    Artifact, Outcome, options as export_options, write_engine_tiles, write_if_changed,
};
use crate::nodes::{Node, RunContext};

/// Bumped when the cache key's composition changes.
pub const KEY_VERSION: u32 = 2;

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
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Computed,
    Cached,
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PatchCounts {
    pub computed: usize,
    pub cached: usize,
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
pub struct BuildReport {
    /// The report's format: 2 since the per-node `tiles` became `patches`.
    pub format: u32,
    pub tool: String,
    pub graph: String,
    pub graph_digest: String,
    pub nodes: Vec<NodeReport>,
    pub outputs: Vec<OutputReport>,
    pub computed: usize,
    pub cached: usize,
    pub ms: f64,
    /// Every node's value, by name, for viewers of the build (the live page).
    #[serde(skip)]
    pub values: BTreeMap<String, Arc<Value>>,
}

impl BuildReport {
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
pub fn graph_digest(g: &Graph) -> Digest {
    let mut h = blake3::Hasher::new();
    h.update(b"styledem-graph");
    h.update(&FORMAT_VERSION.to_le_bytes());
    hash_params(&g.models, &mut h);
    hash_params(&g.nodes, &mut h);
    *h.finalize().as_bytes()
}

fn records_name(g: &Graph) -> String {
    let abs = std::fs::canonicalize(&g.path).unwrap_or_else(|_| g.path.clone());
    format!(
        "explain-{}.json",
        &hex(blake3::hash(abs.to_string_lossy().as_bytes()).as_bytes())[..32]
    )
}

struct Done {
    report: NodeReport,
    value: Arc<Value>,
    digest: Digest,
    record: NodeRecord,
}

/// Builds the graph.
pub fn build(
    g: &Graph,
    cache: &Cache,
    opts: &BuildOptions,
    on_node: &(dyn Fn(&NodeReport) + Sync),
) -> Result<BuildReport, GraphError> {
    build_cancellable(g, cache, opts, on_node, None)
}

/// Builds the graph; when `cancel` becomes true the build stops between
/// levels (before any export is written) with a `Superseded` error.
pub fn build_cancellable(
    g: &Graph,
    cache: &Cache,
    opts: &BuildOptions,
    on_node: &(dyn Fn(&NodeReport) + Sync),
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Result<BuildReport, GraphError> {
    let t0 = Instant::now();
    let cancelled = || cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::SeqCst));
    let superseded = || {
        g.error(
            GraphErrorKind::Superseded,
            None,
            "superseded by a newer change",
        )
    };
    let order = validate(g)?;
    check_export_paths(g, opts.allow_outside_out)?;
    check_export_targets(g, &opts.out_dir, opts.allow_outside_out)?;
    // A build replaces all its outputs or none, even when killed
    // (`io::commit`); beginning finishes what a killed build left.
    let mut txn = crate::io::commit::Transaction::begin(&opts.out_dir);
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

    let mut done: HashMap<String, Done> = HashMap::new();
    // Each file is read and hashed once per build, however many nodes use it
    // (every node of a model hashes the model's weights into its key).
    let file_digests = FileDigests::default();
    for l in 0..depth {
        if cancelled() {
            return Err(superseded());
        }
        let ids: Vec<&String> = order.iter().filter(|id| level[id.as_str()] == l).collect();
        let results: Vec<Result<Done, GraphError>> = pool.install(|| {
            ids.par_iter()
                .map(|id| {
                    let prev = previous.get(id.as_str());
                    run_node(g, id, &done, cache, opts, prev, &file_digests)
                })
                .collect()
        });
        for r in results {
            let d = r?;
            on_node(&d.report);
            done.insert(d.report.id.clone(), d);
        }
    }

    if cancelled() {
        return Err(superseded());
    }
    // Exports, in name order, staged in one transaction.
    let mut outputs = Vec::new();
    for (id, node) in &g.nodes {
        let Node::Export {
            path,
            preview,
            metrics,
            sample_type,
            compression,
            tiles,
            max_vertices,
            cog,
            ..
        } = node
        else {
            continue;
        };
        let value = &done[id].value;
        let wopts = export_options(*sample_type, *compression, *max_vertices, *cog);
        let status = |o: Outcome| match o {
            Outcome::Written => OutputStatus::Written,
            Outcome::Unchanged => OutputStatus::Unchanged,
            Outcome::WouldChange => OutputStatus::WouldChange,
            Outcome::Removed => OutputStatus::Removed,
        };
        if let Some(spec) = tiles {
            let dir = opts.out_dir.join(path);
            let written =
                write_engine_tiles(value, &dir, spec, &mut txn, opts.locked).map_err(|e| {
                    g.error(
                        node_kind(&e),
                        g.field_span(id, "tiles"),
                        format!("node {id:?} (Export): {e}"),
                    )
                })?;
            for (target, outcome, digest) in written {
                outputs.push(OutputReport {
                    node: id.clone(),
                    path: target.display().to_string(),
                    digest: hex(&digest),
                    status: status(outcome),
                });
            }
        }
        let main = (tiles.is_none()).then_some((path, Artifact::Heightfield, "path"));
        let files = main
            .into_iter()
            .chain(preview.iter().map(|p| (p, Artifact::Preview, "preview")))
            .chain(metrics.iter().map(|p| (p, Artifact::Metrics, "metrics")));
        for (p, artifact, field) in files {
            let target = opts.out_dir.join(p);
            let (outcome, digest) =
                write_if_changed(value, &target, &wopts, artifact, &mut txn, opts.locked).map_err(
                    |e| {
                        g.error(
                            node_kind(&e),
                            g.field_span(id, field),
                            format!("node {id:?} (Export): {e}"),
                        )
                    },
                )?;
            outputs.push(OutputReport {
                node: id.clone(),
                path: target.display().to_string(),
                digest: hex(&digest),
                status: status(outcome),
            });
        }
    }

    txn.commit().map_err(|e| {
        g.error(
            GraphErrorKind::Io,
            None,
            format!("cannot replace the outputs: {e}"),
        )
    })?;

    let records: BTreeMap<&str, &NodeRecord> =
        done.iter().map(|(k, d)| (k.as_str(), &d.record)).collect();
    if !opts.locked
        && let Ok(bytes) = serde_json::to_vec(&records)
    {
        let _ = cache.write_record(&records_name(g), &bytes);
    }
    let mut nodes: Vec<NodeReport> = order.iter().map(|id| done[id].report.clone()).collect();
    nodes.sort_by(|a, b| a.id.cmp(&b.id));
    let computed = nodes
        .iter()
        .filter(|n| n.status == Status::Computed)
        .count();
    Ok(BuildReport {
        format: REPORT_FORMAT,
        tool: concat!("styledem ", env!("CARGO_PKG_VERSION")).to_string(),
        graph: g.path.display().to_string(),
        graph_digest: hex(&graph_digest(g)),
        cached: nodes.len() - computed,
        computed,
        nodes,
        outputs,
        ms: t0.elapsed().as_secs_f64() * 1e3,
        values: done.into_iter().map(|(k, d)| (k, d.value)).collect(),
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

/// The per-patch cache of one node's run: a patch's result is cached under a key
/// of the node's kind, version and parameters and the digests of that patch's
/// inputs alone.
pub struct PatchMemo<'a> {
    cache: &'a Cache,
    params_key: Digest,
    computed: std::sync::atomic::AtomicUsize,
    cached: std::sync::atomic::AtomicUsize,
}

impl<'a> PatchMemo<'a> {
    fn new(cache: &'a Cache, params_key: Digest) -> Self {
        PatchMemo {
            cache,
            params_key,
            computed: Default::default(),
            cached: Default::default(),
        }
    }

    fn counts(&self) -> Option<PatchCounts> {
        use std::sync::atomic::Ordering::Relaxed;
        let (computed, cached) = (self.computed.load(Relaxed), self.cached.load(Relaxed));
        (computed + cached > 0).then_some(PatchCounts { computed, cached })
    }

    /// The cached result for a tile whose inputs are `parts` (plus the
    /// digests `shared` of whole values every tile uses), or `f()`'s.
    pub fn get_or_compute(
        &self,
        parts: &[&Heightfield],
        shared: &[Digest],
        f: impl FnOnce() -> crate::error::Result<Heightfield>,
    ) -> crate::error::Result<Heightfield> {
        use std::sync::atomic::Ordering::Relaxed;
        let mut h = blake3::Hasher::new();
        h.update(b"styledem-tile-key");
        h.update(&self.params_key);
        for p in parts {
            h.update(&crate::graph::value::heightfield_digest(p));
        }
        for d in shared {
            h.update(d);
        }
        let key = *h.finalize().as_bytes();
        if let Lookup::Hit(v, _) = self.cache.get(&key)
            && let Value::Heightfield(hf) = v.as_ref()
        {
            self.cached.fetch_add(1, Relaxed);
            return Ok(hf.clone());
        }
        let hf = f()?;
        self.computed.fetch_add(1, Relaxed);
        // A tile that cannot be cached is still a correct result.
        let _ = self
            .cache
            .put(&key, Arc::new(Value::Heightfield(hf.clone())));
        Ok(hf)
    }
}

fn run_node(
    g: &Graph,
    id: &str,
    done: &HashMap<String, Done>,
    cache: &Cache,
    opts: &BuildOptions,
    previous: Option<&NodeRecord>,
    file_digests: &FileDigests,
) -> Result<Done, GraphError> {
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
    h.update(&VALUE_FORMAT_VERSION.to_le_bytes());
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
    let mut inputs = Vec::new();
    let mut input_digests = BTreeMap::new();
    for input in node.inputs() {
        let d = &done[input.node];
        h.update(&d.digest);
        inputs.push(d.value.clone());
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
    let (value, digest, status, corrupt) = match cache.get(&key) {
        Lookup::Hit(v, d) => (v, d, Status::Cached, false),
        Lookup::Miss { corrupt } => {
            let refs: Vec<&Value> = inputs.iter().map(|v| v.as_ref()).collect();
            let memo = PatchMemo::new(cache, params_key);
            let ctx = RunContext {
                graph_dir: &g.dir,
                patches: Some(&memo),
            };
            let v = Arc::new(node.run(&ctx, &refs).map_err(|e| {
                let field = match &e {
                    crate::error::Error::Input { field, .. } => field,
                    _ => "input",
                };
                node_err(field, node_kind(&e), e.to_string())
            })?);
            patch_counts = memo.counts();
            // A cache that cannot be written (read-only, full) costs the
            // next build this value, not this build.
            let d = match cache.put(&key, v.clone()) {
                Ok(d) => d,
                Err(e) => {
                    warning = Some(format!(
                        "cannot write the cache ({e}); the value is kept in memory only"
                    ));
                    cache.put_memory_only(&key, v.clone())
                }
            };
            (v, d, Status::Computed, corrupt)
        }
    };
    let reason =
        (opts.explain && status == Status::Computed).then(|| explain(&record, previous, corrupt));
    Ok(Done {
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
        value,
        digest,
        record,
    })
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
