//! Sharded builds: which nodes one shard runs (`Share`), how many rounds
//! of shards a graph needs ([`shard_rounds`]), and the progress records the
//! shards leave in the cache ([`ShardProgress`], read by `styledem status`).
//! The patches themselves are shared out by `eval::PatchMemo`.

use std::collections::{BTreeMap, HashMap, HashSet};

use serde::{Deserialize, Serialize};

use super::cache::Cache;
use super::error::GraphError;
use super::eval::{NodeReport, Status, graph_digest};
use super::format::Graph;
use super::node::{NodeKind, Shard};
use super::validate::{InputTypes, validate_typed};
use crate::digest::hex;

/// What one shard runs: every patch-wise node (for its share of the
/// patches) and every node whose value patch-wise work needs (`feeds`), so
/// that each shard has its inputs without waiting for another; of the other
/// nodes, one shard in `count`, chosen by the node's name. Nodes that write
/// files are left to the final build.
pub(super) struct Share {
    pub(super) run: HashSet<String>,
    pub(super) feeds: HashSet<String>,
}

pub(super) fn shard_share<N: NodeKind>(
    g: &Graph<N>,
    order: &[String],
    types: &InputTypes<N>,
    shard: Shard,
) -> Share {
    let stages = |id: &str| g.nodes[id].patch_stages(&types[id]);
    let mut feeds: HashSet<String> = Default::default();
    for id in order.iter().rev() {
        let n = &g.nodes[id];
        if stages(id) > 0 || feeds.contains(id.as_str()) {
            feeds.extend(n.inputs().iter().map(|i| i.node.to_string()));
        }
    }
    let run = order
        .iter()
        .filter(|id| {
            let n = &g.nodes[id.as_str()];
            let owner = u64::from_le_bytes(
                blake3::hash(id.as_bytes()).as_bytes()[..8]
                    .try_into()
                    .unwrap_or([0; 8]),
            );
            stages(id) > 0
                || feeds.contains(id.as_str())
                || (n.outputs().is_empty() && shard.owns((owner % shard.count as u64) as usize))
        })
        .cloned()
        .collect();
    Share { run, feeds }
}

/// How many rounds of shards a graph needs: along its longest chain, the
/// patch-wise rounds of its nodes added up (a shard round can start a
/// node's patches only once the node's inputs are whole). 0 for a graph
/// without patch-wise work.
pub fn shard_rounds<N: NodeKind>(g: &Graph<N>) -> Result<usize, GraphError> {
    let (order, types) = validate_typed(g)?;
    let mut depth: HashMap<&str, usize> = HashMap::new();
    for id in &order {
        let n = &g.nodes[id];
        let d = n.inputs().iter().map(|i| depth[i.node]).max().unwrap_or(0)
            + n.patch_stages(&types[id]);
        depth.insert(id, d);
    }
    Ok(depth.values().copied().max().unwrap_or(0))
}

/// What one shard has done, as it leaves it in the cache for `styledem
/// status`: over all its runs (a node's patches found whole by a later run
/// keep what the earlier run did).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ShardProgress {
    pub index: usize,
    pub count: usize,
    /// Unix time of the shard's last run's end, in seconds.
    pub finished_at: u64,
    /// Patches of this shard's share in the cache (computed or found).
    pub done: usize,
    /// Patches of the patch-wise nodes this shard reached, of every shard.
    pub seen: usize,
    /// Nodes whose value is whole (computed or cached), and those left,
    /// at the last run.
    pub nodes_done: usize,
    pub nodes_left: usize,
    /// By patch-wise node: (done, seen).
    pub patches: BTreeMap<String, (usize, usize)>,
}

impl ShardProgress {
    pub(super) fn of(
        shard: Shard,
        nodes: &[NodeReport],
        before: Option<ShardProgress>,
    ) -> ShardProgress {
        let mut patches = before.map(|b| b.patches).unwrap_or_default();
        for n in nodes {
            if let Some(p) = n.patches {
                let e = patches.entry(n.id.clone()).or_default();
                e.0 = e.0.max(p.computed + p.cached_own);
                e.1 = e.1.max(p.computed + p.cached + p.deferred);
            }
        }
        let whole = |n: &&NodeReport| matches!(n.status, Status::Computed | Status::Cached);
        ShardProgress {
            index: shard.index,
            count: shard.count,
            finished_at: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            done: patches.values().map(|p| p.0).sum(),
            seen: patches.values().map(|p| p.1).sum(),
            nodes_done: nodes.iter().filter(whole).count(),
            nodes_left: nodes.iter().filter(|n| !whole(n)).count(),
            patches,
        }
    }
}

/// The record name of a shard's progress for graph `g`.
pub(super) fn progress_name<N: NodeKind>(g: &Graph<N>, shard: Shard) -> String {
    format!(
        "progress-{}-{}-of-{}.json",
        &hex(&graph_digest(g))[..32],
        shard.index,
        shard.count
    )
}

/// The progress the shards of graph `g` left in `cache`, by shard count
/// and index (shards that have not run yet are missing).
pub fn shard_progress<N: NodeKind>(g: &Graph<N>, cache: &Cache<N::Value>) -> Vec<ShardProgress> {
    let prefix = format!("progress-{}-", &hex(&graph_digest(g))[..32]);
    let mut all: Vec<ShardProgress> = cache
        .records(&prefix)
        .iter()
        .filter_map(|b| serde_json::from_slice(b).ok())
        .collect();
    all.sort_by_key(|p: &ShardProgress| (p.count, p.index));
    all
}
