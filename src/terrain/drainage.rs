//! Flow routing and the measures of a drainage network.
//!
//! - [`route`]: D8 steepest-descent receivers on the depression-resolved
//!   surface (priority flood + ε, Barnes et al. 2014), the cells in an order
//!   where every receiver comes before its donors, and drainage areas. Every
//!   cell drains to the grid's edge; a depression's cells drain through its
//!   spill point. This is the flow graph that erosion ([`super::erosion`])
//!   solves along and that RichDEM's `FillDepressions(epsilon=True)` +
//!   `FlowAccumulation(method="D8")` computes (`tests/integration/richdem.rs`).
//! - [`route_basins`]: a flow graph with the same spill points, found in
//!   linear time on the basin graph (Cordonnier et al. 2019), each closed
//!   basin's pit draining back up through its lowest pass: the router of
//!   the erosion steps, run dozens of times per SuperResolve.
//! - [`route_basins_fastscape`]: the same flow graph with every choice
//!   among equals made as fastscapelib makes it: the router of `Erode`.
//! - [`drainage`]: what a drainage network looks like in figures, for
//!   comparing generated terrain with real terrain of the same window and
//!   resolution (`styledem eval-sr`, `eval-cascade`).

use dary_heap::QuaternaryHeap as BinaryHeap;
use rayon::prelude::*;
use serde::Serialize;

use super::hydrology::{
    breach_depressions, entry, entry_value, fill_depressions, is_edge, key, neighbours,
};
use crate::heightfield::Heightfield;

/// The flow graph of a grid (see [`route`]).
#[derive(Debug, Clone)]
pub struct Routing {
    /// Each cell's receiver: its steepest-descent neighbour on the
    /// depression-resolved surface; itself on the grid's edge (outlets).
    pub receiver: Vec<u32>,
    /// Every cell once, each receiver before its donors (outlets first).
    pub order: Vec<u32>,
    /// The depression-resolved surface: the heights with every closed
    /// depression filled to its spill level ([`route`]: plus the smallest
    /// increments that make each cell strictly higher than its receiver;
    /// [`route_basins`]: without them).
    pub filled: Vec<f32>,
    /// Drainage area of each cell, in cells (itself included).
    pub area: Vec<f64>,
}

/// Routes flow over the `w`×`h` heights `d` (no NaN): priority flood from
/// the edge, where a cell reached from a higher or equal one is raised just
/// above it (`f32::next_up`), then each cell's receiver is its steepest
/// strictly lower neighbour on that surface (diagonals at √2 the distance;
/// ties to the first clockwise from north, as pysheds breaks them). The flood's
/// order is non-decreasing in the raised heights, so it lists receivers
/// before donors.
pub fn route(d: &[f32], w: usize, h: usize) -> Routing {
    assert_eq!(d.len(), w * h, "route: {} heights for {w}×{h}", d.len());
    let n = w * h;
    let mut filled = d.to_vec();
    let mut visited = vec![false; n];
    let mut pq = BinaryHeap::new();
    let mut seq = 0u32;
    for i in 0..n {
        if is_edge(w, h, i) {
            visited[i] = true;
            pq.push(entry(d[i], &mut seq, i));
        }
    }
    let mut order = Vec::with_capacity(n);
    while let Some(e) = pq.pop() {
        // The height from the entry, not from `filled`: on large grids the
        // popped cell is far from the last one, and that read was a third
        // of the flood's time.
        let level = entry_value(&e);
        let c = e.0.1 as usize;
        order.push(c as u32);
        for m in neighbours(w, h, c) {
            if visited[m] {
                continue;
            }
            visited[m] = true;
            if filled[m] <= level {
                filled[m] = level.next_up();
            }
            pq.push(entry(filled[m], &mut seq, m));
        }
    }
    let receiver = receivers(&filled, w, h);
    let area = drainage_areas(&receiver, &order);
    Routing {
        receiver,
        order,
        filled,
        area,
    }
}

/// Routes flow over the `w`×`h` heights `d` (no NaN) as [`route`] does, on
/// the basin graph instead of a priority flood (Cordonnier, Bovy & Braun
/// 2019, the router of fastscapelib): each cell's receiver is its steepest
/// strictly lower neighbour on the heights themselves; the cells that drain
/// to the same pit form a basin; the lowest pass between each pair of
/// adjacent basins (the higher of its two cells) weighs the edge between
/// them, every basin that reaches the grid's edge being one node; the
/// minimum spanning tree of that graph, rooted at the edge, gives each
/// closed basin the pass it spills through, and the path from that pass to
/// the basin's pit is reversed so that the pit drains through it
/// ("carving"). Linear in the cells but for sorting the passes, against
/// the flood's heap of every cell. On terrain without closed depressions
/// the receivers are [`route`]'s; where there are some, flow leaves each
/// through the same spill point by another path (down to the pit, then
/// back up), and no cell's path to the edge rises above its spill level.
///
/// `filled` is the heights with every closed depression filled to its
/// spill level (exactly [`super::hydrology::fill_depressions`]'s, without
/// increments): a cell under it lies in a lake.
pub fn route_basins(d: &[f32], w: usize, h: usize) -> Routing {
    use petgraph::unionfind::UnionFind;
    assert_eq!(
        d.len(),
        w * h,
        "route_basins: {} heights for {w}×{h}",
        d.len()
    );
    let n = w * h;
    let mut receiver = receivers(d, w, h);
    // Basins: node 0 is every basin rooted on the grid's edge, pits 1…, each
    // cell labelled by walking its receivers to a labelled cell or a root.
    let mut node = vec![u32::MAX; n];
    let mut pits = 1u32;
    let mut walk = Vec::new();
    for s in 0..n {
        let mut x = s;
        while node[x] == u32::MAX {
            let r = receiver[x] as usize;
            if r == x {
                node[x] = if is_edge(w, h, x) {
                    0
                } else {
                    pits += 1;
                    pits - 1
                };
                break;
            }
            walk.push(x);
            x = r;
        }
        let label = node[x];
        for c in walk.drain(..) {
            node[c] = label;
        }
    }
    let basins = pits as usize;
    let mut level = vec![f32::NEG_INFINITY; basins];
    if basins > 1 {
        // The lowest pass between each pair of adjacent nodes, over every
        // pair of 8-neighbours in different nodes (each cell pair once: the
        // first cell's east, south-west, south and south-east neighbours),
        // packed as the pass height's key, the first cell (< 2^30, see
        // MAX_CELLS) and which of the four neighbours: one u64, least first.
        // Kept under the pair's higher node, a pit, which borders few.
        let offsets = [1, w - 1, w, w + 1];
        let mut lowest: Vec<Vec<(u32, u64)>> = vec![Vec::new(); basins];
        for y in 0..h {
            for x in 0..w {
                let c = y * w + x;
                let forward = [
                    x + 1 < w,
                    x > 0 && y + 1 < h,
                    y + 1 < h,
                    x + 1 < w && y + 1 < h,
                ];
                for (k, _) in forward.iter().enumerate().filter(|(_, f)| **f) {
                    let m = c + offsets[k];
                    let (a, b) = (node[c].min(node[m]), node[c].max(node[m]));
                    if a == b {
                        continue;
                    }
                    let pass = d[c].max(d[m]);
                    let p = ((key(pass) as u64) << 32) | ((c as u64) << 2) | k as u64;
                    let list = &mut lowest[b as usize];
                    match list.iter_mut().find(|(o, _)| *o == a) {
                        Some((_, q)) => *q = (*q).min(p),
                        None => list.push((a, p)),
                    }
                }
            }
        }
        let mut passes: Vec<u64> = lowest.into_iter().flatten().map(|(_, p)| p).collect();
        passes.sort_unstable();
        // Kruskal: the passes that join two parts of the basin graph.
        let mut sets = UnionFind::<u32>::new(basins);
        let mut tree: Vec<Vec<(u32, u32, u32)>> = vec![Vec::new(); basins];
        let mut joined = 1;
        for &p in &passes {
            let c = ((p & 0xffff_ffff) >> 2) as usize;
            let m = c + offsets[(p & 3) as usize];
            let (a, b) = (node[c], node[m]);
            let (c, m) = (c as u32, m as u32);
            if sets.union(a, b) {
                // (the other node, the cell on this side, the cell on that)
                tree[a as usize].push((b, c, m));
                tree[b as usize].push((a, m, c));
                joined += 1;
                if joined == basins {
                    break;
                }
            }
        }
        // From the edge inwards: each basin spills through the pass that
        // joins it to its parent, and its lake stands at the highest pass
        // on the way to the edge.
        let mut seen = vec![false; basins];
        seen[0] = true;
        let mut queue = std::collections::VecDeque::from([0u32]);
        let mut path = Vec::new();
        while let Some(p) = queue.pop_front() {
            for &(b, outer, inner) in &tree[p as usize] {
                if seen[b as usize] {
                    continue;
                }
                seen[b as usize] = true;
                queue.push_back(b);
                // `outer` lies in the parent `p`, `inner` in the child `b`.
                let pass = d[inner as usize].max(d[outer as usize]);
                level[b as usize] = pass.max(level[p as usize]);
                path.clear();
                let mut x = inner as usize;
                while receiver[x] as usize != x {
                    path.push(x);
                    x = receiver[x] as usize;
                }
                path.push(x);
                for k in (1..path.len()).rev() {
                    receiver[path[k]] = path[k - 1] as u32;
                }
                receiver[inner as usize] = outer;
            }
        }
    }
    let order = flow_order(&receiver);
    let area = drainage_areas(&receiver, &order);
    let filled = d
        .iter()
        .zip(&node)
        .map(|(&v, &b)| v.max(level[b as usize]))
        .collect();
    Routing {
        receiver,
        order,
        filled,
        area,
    }
}

/// Drainage area of each cell, in cells (itself included), accumulated
/// donors first along `order` (receivers before donors).
fn drainage_areas(receiver: &[u32], order: &[u32]) -> Vec<f64> {
    let mut area = vec![1.0f64; receiver.len()];
    for &c in order.iter().rev() {
        let c = c as usize;
        let r = receiver[c] as usize;
        if r != c {
            area[r] += area[c];
        }
    }
    area
}

/// Every cell of a flow forest once, each receiver before its donors: the
/// roots (cells that are their own receivers) in index order, then their
/// donors breadth-first.
fn flow_order(receiver: &[u32]) -> Vec<u32> {
    let n = receiver.len();
    // Donors of each cell, grouped by receiver (counting sort): cell c's
    // are donors[start[c]..start[c + 1]].
    let mut start = vec![0u32; n + 1];
    for (c, &r) in receiver.iter().enumerate() {
        if r as usize != c {
            start[r as usize] += 1;
        }
    }
    for i in 1..=n {
        start[i] += start[i - 1];
    }
    let mut donors = vec![0u32; start[n] as usize];
    for (c, &r) in receiver.iter().enumerate().rev() {
        if r as usize != c {
            start[r as usize] -= 1;
            donors[start[r as usize] as usize] = c as u32;
        }
    }
    let mut order: Vec<u32> = (0..n as u32)
        .filter(|&c| receiver[c as usize] == c)
        .collect();
    order.reserve(n - order.len());
    let mut at = 0;
    while at < order.len() {
        let c = order[at] as usize;
        order.extend_from_slice(&donors[start[c] as usize..start[c + 1] as usize]);
        at += 1;
    }
    order
}

/// A flow forest split into its trees (one per outlet): the cells of each
/// tree contiguous, in the order of [`Routing::order`] (receivers before
/// donors). Trees share no cell, so they can be solved side by side, each
/// on its own slice of values laid out in this order ([`Trees::gather`]):
/// the order within a tree, and so every result, is that of the sequential
/// sweep along `order`, whatever the thread count.
#[derive(Debug, Clone)]
pub struct Trees {
    /// Every cell once, tree by tree.
    pub cells: Vec<u32>,
    /// For each position in `cells`, the position of that cell's receiver
    /// (its own for an outlet).
    pub receiver: Vec<u32>,
    /// Tree t is `cells[start[t]..start[t + 1]]`.
    pub start: Vec<usize>,
}

impl Trees {
    /// The trees of `r`'s flow forest, in the order of their outlets in
    /// `r.order`.
    pub fn of(r: &Routing) -> Trees {
        let n = r.order.len();
        // Tree of each cell, numbered as its outlet appears in the order.
        let mut tree = vec![0u32; n];
        let mut count: Vec<usize> = Vec::new();
        for &c in &r.order {
            let c = c as usize;
            let rc = r.receiver[c] as usize;
            let t = if rc == c {
                count.push(0);
                (count.len() - 1) as u32
            } else {
                tree[rc]
            };
            tree[c] = t;
            count[t as usize] += 1;
        }
        let mut start = Vec::with_capacity(count.len() + 1);
        start.push(0);
        for k in &count {
            start.push(start.last().copied().unwrap_or(0) + k);
        }
        let mut fill = start.clone();
        let mut cells = vec![0u32; n];
        let mut pos = vec![0u32; n];
        for &c in &r.order {
            let t = tree[c as usize] as usize;
            cells[fill[t]] = c;
            pos[c as usize] = fill[t] as u32;
            fill[t] += 1;
        }
        let receiver = cells
            .iter()
            .map(|&c| pos[r.receiver[c as usize] as usize])
            .collect();
        Trees {
            cells,
            receiver,
            start,
        }
    }

    /// `v` (one value per cell) laid out tree by tree.
    pub fn gather<T: Copy>(&self, v: &[T]) -> Vec<T> {
        self.cells.iter().map(|&c| v[c as usize]).collect()
    }

    /// Writes `laid` (laid out tree by tree) back to one value per cell.
    pub fn scatter<T: Copy>(&self, laid: &[T], v: &mut [T]) {
        for (&c, &x) in self.cells.iter().zip(laid) {
            v[c as usize] = x;
        }
    }

    /// `laid` (laid out tree by tree) cut into the slices of the trees, each
    /// with the position of its first cell.
    pub fn split_mut<'a, T>(&self, mut laid: &'a mut [T]) -> Vec<(usize, &'a mut [T])> {
        let mut out = Vec::with_capacity(self.start.len().saturating_sub(1));
        for t in self.start.windows(2) {
            let (head, rest) = laid.split_at_mut(t[1] - t[0]);
            out.push((t[0], head));
            laid = rest;
        }
        out
    }
}

/// The D8 neighbours clockwise from north, the order in which ties of
/// slope go to the first (as in pysheds and the ESRI direction codes).
const CLOCKWISE: [(isize, isize); 8] = [
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
];

/// The distance to each of [`CLOCKWISE`], in cells.
const CLOCKWISE_DISTANCE: [f64; 8] = {
    let d = std::f64::consts::SQRT_2;
    [1.0, d, 1.0, d, 1.0, d, 1.0, d]
};

/// Steepest strictly lower D8 neighbour of every cell of `f`; edge cells
/// and cells with no lower neighbour are their own receivers.
fn receivers(f: &[f32], w: usize, h: usize) -> Vec<u32> {
    let mut rec: Vec<u32> = (0..(w * h) as u32).collect();
    rec.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        if y == 0 || y + 1 == h {
            return;
        }
        for (x, r) in row.iter_mut().enumerate().take(w - 1).skip(1) {
            let i = y * w + x;
            let mut best = (0.0f64, i);
            for ((dx, dy), dist) in CLOCKWISE.into_iter().zip(CLOCKWISE_DISTANCE) {
                let m = (y as isize + dy) as usize * w + (x as isize + dx) as usize;
                let s = (f[i] as f64 - f[m] as f64) / dist;
                if s > best.0 {
                    best = (s, m);
                }
            }
            *r = best.1 as u32;
        }
    });
    rec
}

/// The distance from cell `i` to its receiver `r`, in cells.
pub fn receiver_distance(w: usize, i: usize, r: usize) -> f64 {
    let (dx, dy) = ((i % w).abs_diff(r % w), (i / w).abs_diff(r / w));
    if dx == 1 && dy == 1 {
        std::f64::consts::SQRT_2
    } else {
        (dx + dy) as f64
    }
}

/// A closed depression counts when it is at least this deep, in metres:
/// shallower ones are within SRTM's 1 m quantisation.
pub const DEPRESSION_DEPTH_M: f32 = 1.0;

/// The drainage figures of a terrain (see [`drainage`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Drainage {
    /// Volume that complete breaching removes (RichDEM's), m³ per km².
    pub breaching_m3_per_km2: f64,
    /// Volume that filling every depression adds, m³ per km².
    pub filling_m3_per_km2: f64,
    /// Closed depressions at least [`DEPRESSION_DEPTH_M`] deep, per km².
    pub depressions_per_km2: f64,
    /// The exponent τ of the drainage areas' distribution, P(A ≥ a) ∝ a^−τ,
    /// fitted from 10 cells to 1 % of the window (real terrain: 0.4–0.5;
    /// parallel, unbranched flow gives more, one trunk river less).
    pub area_exponent: f64,
    /// Share of the cells whose D8 flow reaches the window's edge without
    /// passing through a closed depression at least [`DEPRESSION_DEPTH_M`]
    /// deep.
    pub edge_reaching_share: f64,
}

/// Measures the drainage of `hf` (square cells, no voids).
pub fn drainage(hf: &Heightfield) -> Drainage {
    let (w, h) = (hf.width(), hf.height());
    let (_, breach) = breach_depressions(hf);
    let (full, fill) = fill_depressions(hf);
    let depth: Vec<f32> = full
        .data()
        .iter()
        .zip(hf.data())
        .map(|(a, b)| a - b)
        .collect();
    let deep_basins = deep_depressions(&depth, w, h);
    let (dx, dy) = hf.ground_cell_size();
    let km2 = (w * h) as f64 * dx * dy / 1e6;
    let r = route(hf.data(), w, h);
    // Whether each cell's flow passes through a deep depression, outlets
    // first so that each receiver is known before its donors.
    let mut blocked = vec![false; w * h];
    for &c in &r.order {
        let c = c as usize;
        let rc = r.receiver[c] as usize;
        blocked[c] = deep_basins[c] || (rc != c && blocked[rc]);
    }
    let reaching = blocked.iter().filter(|b| !**b).count();
    Drainage {
        breaching_m3_per_km2: breach.volume_m3_per_km2,
        filling_m3_per_km2: fill.volume_m3_per_km2,
        depressions_per_km2: count_components(&deep_basins, w, h) as f64 / km2.max(1e-12),
        area_exponent: area_exponent(&r.area, 10.0, (w * h) as f64 / 100.0),
        edge_reaching_share: reaching as f64 / (w * h).max(1) as f64,
    }
}

/// Cells of depressions (8-connected cells under water once filled) whose
/// deepest cell is at least [`DEPRESSION_DEPTH_M`] deep.
fn deep_depressions(depth: &[f32], w: usize, h: usize) -> Vec<bool> {
    let wet: Vec<bool> = depth.iter().map(|d| *d > 0.0).collect();
    let mut label = vec![u32::MAX; w * h];
    let mut deep = Vec::new();
    let mut stack = Vec::new();
    for s in 0..w * h {
        if !wet[s] || label[s] != u32::MAX {
            continue;
        }
        let id = deep.len() as u32;
        let mut max = 0.0f32;
        label[s] = id;
        stack.push(s);
        while let Some(c) = stack.pop() {
            max = max.max(depth[c]);
            for m in neighbours(w, h, c) {
                if wet[m] && label[m] == u32::MAX {
                    label[m] = id;
                    stack.push(m);
                }
            }
        }
        deep.push(max >= DEPRESSION_DEPTH_M);
    }
    label
        .iter()
        .map(|&l| l != u32::MAX && deep[l as usize])
        .collect()
}

/// 8-connected components of the set cells.
fn count_components(set: &[bool], w: usize, h: usize) -> usize {
    let mut seen = vec![false; w * h];
    let mut stack = Vec::new();
    let mut count = 0;
    for s in 0..w * h {
        if !set[s] || seen[s] {
            continue;
        }
        count += 1;
        seen[s] = true;
        stack.push(s);
        while let Some(c) = stack.pop() {
            for m in neighbours(w, h, c) {
                if set[m] && !seen[m] {
                    seen[m] = true;
                    stack.push(m);
                }
            }
        }
    }
    count
}

/// The least-squares slope of log P(A ≥ a) against log a, negated, over 16
/// log-spaced thresholds from `lo` to `hi` cells. 0 when the range is empty.
pub fn area_exponent(area: &[f64], lo: f64, hi: f64) -> f64 {
    if hi.is_nan() || lo.is_nan() || hi <= lo || area.is_empty() {
        return 0.0;
    }
    let mut sorted = area.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    let points: Vec<(f64, f64)> = (0..16)
        .filter_map(|k| {
            let a = lo * (hi / lo).powf(k as f64 / 15.0);
            let below = sorted.partition_point(|v| *v < a);
            let p = (sorted.len() - below) as f64 / n;
            (p > 0.0).then(|| (a.ln(), p.ln()))
        })
        .collect();
    if points.len() < 2 {
        return 0.0;
    }
    let m = points.len() as f64;
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (mx, my) = (sx / m, sy / m);
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (x, y) in &points {
        sxy += (x - mx) * (y - my);
        sxx += (x - mx) * (x - mx);
    }
    -sxy / sxx
}

/// A height type the routers and the erosion solver work on: f32 in the
/// drainage stage, f64 over an `Erode` run (as fastscapelib keeps them).
pub trait Elevation: Copy + Send + Sync {
    fn to_f64(self) -> f64;
    fn from_f64(v: f64) -> Self;
}

impl Elevation for f32 {
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

impl Elevation for f64 {
    fn to_f64(self) -> f64 {
        self
    }
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// Routes flow over the `w`×`h` heights `d` as fastscapelib's
/// `FlowGraph(grid, [SingleFlowRouter(), MSTSinkResolver()])` does on a
/// raster grid whose edge is a fixed base level, making every choice it
/// makes among equals (the `Erode` node's router; [`route_basins`] is the
/// same flow graph with other choices, and faster):
/// - receivers: the steepest strictly lower of the 8 neighbours, the first
///   in row-major order (NW, N, NE, W, E, SW, S, SE) on equal slopes;
/// - basins numbered in the depth-first order of the flow graph (roots in
///   cell order, donors in cell order, last pushed first visited);
/// - between two basins, the pass (the higher of two adjacent cells, one
///   in each) found first in that order among the lowest, each inner
///   basin's cells looking at their neighbours in row-major order;
/// - the minimum spanning tree by Kruskal over the passes sorted as
///   libstdc++'s `std::sort` sorts them ([`super::introsort`]): among passes
///   of equal height, the one it puts first;
/// - each closed basin drains through its pass: the path from the pass down
///   to its pit reversed ("carving").
///
/// Equal passes are common (a cell higher than neighbours in two basins is
/// the pass to both), and which one drains a basin decides where its river
/// runs; making fastscapelib's choices lets `Erode` be checked against it
/// cell for cell.
pub fn route_basins_fastscape<E: Elevation>(d: &[E], w: usize, h: usize) -> Routing {
    use petgraph::unionfind::UnionFind;
    const OFF: [(isize, isize); 8] = [
        (-1, -1),
        (-1, 0),
        (-1, 1),
        (0, -1),
        (0, 1),
        (1, -1),
        (1, 0),
        (1, 1),
    ];
    let n = w * h;
    let at = |i: usize, k: usize| -> usize {
        let (dy, dx) = OFF[k];
        ((i / w) as isize + dy) as usize * w + ((i % w) as isize + dx) as usize
    };
    let dist = |k: usize| {
        if OFF[k].0 != 0 && OFF[k].1 != 0 {
            std::f64::consts::SQRT_2
        } else {
            1.0
        }
    };
    let mut receiver: Vec<u32> = (0..n as u32).collect();
    receiver
        .par_chunks_mut(w.max(1))
        .enumerate()
        .filter(|(y, _)| *y > 0 && *y + 1 < h)
        .for_each(|(y, row)| {
            let inner = w.saturating_sub(1);
            for (x, r) in row.iter_mut().enumerate().take(inner).skip(1) {
                let i = y * w + x;
                let mut best = f64::MIN_POSITIVE;
                for k in 0..8 {
                    let m = at(i, k);
                    let s = (d[i].to_f64() - d[m].to_f64()) / dist(k);
                    if s > best {
                        best = s;
                        *r = m as u32;
                    }
                }
            }
        });
    // Donors in index order.
    let donors_of = |receiver: &[u32]| {
        let mut start = vec![0u32; n + 1];
        for (c, &r) in receiver.iter().enumerate() {
            if r as usize != c {
                start[r as usize + 1] += 1;
            }
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut donors = vec![0u32; start[n] as usize];
        for (c, &r) in receiver.iter().enumerate() {
            if r as usize != c {
                donors[fill[r as usize] as usize] = c as u32;
                fill[r as usize] += 1;
            }
        }
        (start, donors)
    };
    let (start, donors) = donors_of(&receiver);
    let mut dfs = Vec::with_capacity(n);
    let mut stack = Vec::new();
    for (i, &r) in receiver.iter().enumerate() {
        if r as usize == i {
            stack.push(i);
            dfs.push(i);
        }
        while let Some(s) = stack.pop() {
            for &dn in &donors[start[s] as usize..start[s + 1] as usize] {
                dfs.push(dn as usize);
                stack.push(dn as usize);
            }
        }
    }
    let mut basin = vec![0u32; n];
    let mut outlets: Vec<usize> = Vec::new();
    for &i in &dfs {
        if receiver[i] as usize == i {
            outlets.push(i);
        }
        basin[i] = (outlets.len() - 1) as u32;
    }
    let nb = outlets.len();
    let is_base = |i: usize| is_edge(w, h, i);
    // Edges: link, pass, elevation.
    struct Edge {
        link: [u32; 2],
        pass: [u32; 2],
        elev: f64,
    }
    let mut edges: Vec<Edge> = Vec::new();
    let mut root = u32::MAX;
    let mut pos = vec![u32::MAX; nb];
    let mut touched: Vec<u32> = Vec::new();
    let mut current = u32::MAX;
    let mut inner = false;
    let mut ib = 0u32;
    for &i in &dfs {
        if receiver[i] as usize == i {
            ib = basin[i];
            inner = !is_base(i);
            if !inner {
                if root == u32::MAX {
                    root = ib;
                } else {
                    edges.push(Edge {
                        link: [root, ib],
                        pass: [u32::MAX, u32::MAX],
                        elev: f64::MIN,
                    });
                }
            }
        }
        if inner {
            for k in 0..8 {
                let m = at(i, k);
                let nbs = basin[m];
                let skip = ib >= nbs;
                let nb_inner = !is_base(outlets[nbs as usize]);
                if skip && nb_inner {
                    continue;
                }
                let pe = d[i].to_f64().max(d[m].to_f64());
                if current != ib {
                    for &t in &touched {
                        pos[t as usize] = u32::MAX;
                    }
                    touched.clear();
                    current = ib;
                }
                let e = pos[nbs as usize];
                if e == u32::MAX {
                    pos[nbs as usize] = edges.len() as u32;
                    touched.push(nbs);
                    edges.push(Edge {
                        link: [ib, nbs],
                        pass: [i as u32, m as u32],
                        elev: pe,
                    });
                } else if pe < edges[e as usize].elev {
                    edges[e as usize] = Edge {
                        link: [ib, nbs],
                        pass: [i as u32, m as u32],
                        elev: pe,
                    };
                }
            }
        }
    }
    let mut idx: Vec<usize> = (0..edges.len()).collect();
    super::introsort::sort(&mut idx, &|&a: &usize, &b: &usize| {
        edges[a].elev < edges[b].elev
    });
    let mut uf = UnionFind::<u32>::new(nb);
    let mut tree = Vec::new();
    for e in idx {
        if uf.union(edges[e].link[0], edges[e].link[1]) {
            tree.push(e);
        }
    }
    // Orient from the root.
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); nb];
    for &e in &tree {
        adj[edges[e].link[0] as usize].push(e);
        adj[edges[e].link[1] as usize].push(e);
    }
    let mut level = vec![f64::NEG_INFINITY; nb];
    let mut st = vec![(root, root, f64::MIN)];
    while let Some((node, parent, pel)) = st.pop() {
        level[node as usize] = pel;
        for &e in &adj[node as usize] {
            let edg = &mut edges[e];
            if edg.link[0] == parent && node != parent {
                continue;
            }
            if node != edg.link[0] {
                edg.link.swap(0, 1);
                edg.pass.swap(0, 1);
            }
            st.push((edg.link[1], node, edg.elev.max(pel)));
        }
    }
    for &e in &tree {
        let edg = &edges[e];
        if edg.pass[0] == u32::MAX {
            continue;
        }
        let pit = outlets[edg.link[1] as usize];
        let mut cur = edg.pass[1] as usize;
        let mut next = receiver[cur] as usize;
        receiver[cur] = edg.pass[0];
        while cur != pit {
            let rn = receiver[next] as usize;
            receiver[next] = cur as u32;
            cur = next;
            next = rn;
        }
    }
    let order = flow_order(&receiver);
    let area = drainage_areas(&receiver, &order);
    let filled = d
        .iter()
        .zip(&basin)
        .map(|(&v, &b)| v.to_f64().max(level[b as usize]) as f32)
        .collect();
    Routing {
        receiver,
        order,
        filled,
        area,
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn trees_hold_every_cell_once_each_receiver_before_its_donors() {
        let (w, h) = (37, 29);
        let d: Vec<f64> = (0..w * h)
            .map(|i| ((i * 7919) % 211) as f64 + (i % w) as f64)
            .collect();
        let r = route_basins_fastscape(&d, w, h);
        let t = Trees::of(&r);
        let mut seen = vec![false; w * h];
        for &c in &t.cells {
            assert!(!seen[c as usize]);
            seen[c as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
        for win in t.start.windows(2) {
            let (s, e) = (win[0], win[1]);
            // One outlet, first.
            assert_eq!(t.receiver[s] as usize, s);
            for p in s + 1..e {
                let rp = t.receiver[p] as usize;
                assert!(rp >= s && rp < p, "position {p}: receiver at {rp}");
                assert_eq!(t.cells[rp], r.receiver[t.cells[p] as usize]);
            }
        }
        let v: Vec<u32> = (0..(w * h) as u32).map(|c| c * 3).collect();
        let mut back = vec![0; w * h];
        t.scatter(&t.gather(&v), &mut back);
        assert_eq!(back, v);
    }

    use super::*;

    fn grid(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Vec<f32> {
        (0..w * h).map(|i| f(i % w, i / w)).collect()
    }

    #[test]
    fn a_tilted_plane_drains_down_its_slope() {
        let (w, h) = (20, 10);
        let d = grid(w, h, |x, _| 10.0 * x as f32);
        let r = route(&d, w, h);
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                assert_eq!(r.receiver[y * w + x] as usize, y * w + x - 1, "({x}, {y})");
            }
        }
        // Each interior row drains x cells into its west edge cell.
        assert_eq!(r.area[5 * w + 1], (w - 2) as f64);
        // Receivers come before donors.
        let mut pos = vec![0; w * h];
        for (k, &c) in r.order.iter().enumerate() {
            pos[c as usize] = k;
        }
        for i in 0..w * h {
            assert!(pos[r.receiver[i] as usize] <= pos[i]);
        }
    }

    #[test]
    fn a_pit_drains_through_its_spill_point() {
        // A bowl on a slope: the centre cell is 5 m below its rim.
        let (w, h) = (9, 9);
        let mut d = grid(w, h, |x, _| 100.0 + 10.0 * x as f32);
        d[4 * w + 4] -= 25.0;
        let r = route(&d, w, h);
        // Every cell reaches an edge cell by following receivers.
        for s in 0..w * h {
            let mut c = s;
            for _ in 0..w * h {
                let rc = r.receiver[c] as usize;
                if rc == c {
                    break;
                }
                assert!(r.filled[rc] < r.filled[c]);
                c = rc;
            }
            let (x, y) = (c % w, c / w);
            assert!(x == 0 || y == 0 || x + 1 == w || y + 1 == h);
        }
        let hf = Heightfield::new(w, h, d, 90.0).unwrap();
        let dr = drainage(&hf);
        assert!(dr.depressions_per_km2 > 0.0);
        assert!(dr.breaching_m3_per_km2 > 0.0);
        // The pit's donors (itself and the cells east of it that flow into
        // it) do not reach the edge.
        assert!(dr.edge_reaching_share < 1.0 && dr.edge_reaching_share > 0.8);
    }

    /// Pits, plateaus (quantised heights) and ridges; and a real tile's corner.
    fn rough_grids() -> Vec<Heightfield> {
        let (w, h) = (89, 67);
        let d = grid(w, h, |x, y| {
            let (x, y) = (x as f32, y as f32);
            let z = (x * 0.37).sin() * 30.0 + (y * 0.23).cos() * 25.0 + (x * y * 0.011).sin() * 9.0;
            (z / 3.0).round() * 3.0 + 0.4 * x
        });
        let mut grids = vec![Heightfield::new(w, h, d, 90.0).unwrap()];
        let tile = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/dem/srtm3/N28E083.tif");
        if let Ok(real) = crate::io::read(&tile) {
            grids.push(real.crop(100, 200, 300, 200).unwrap());
        }
        grids
    }

    /// The basin router gives a flow forest rooted on the edge whose every
    /// path to the edge rises no higher than the cell's spill level (the
    /// filled surface, exactly the priority flood's), with areas that add
    /// up.
    /// Both basin routers (fastscapelib's choices among equals too).
    #[test]
    fn basin_routing_drains_every_cell_over_its_lowest_pass() {
        for (hf, fastscape) in rough_grids()
            .into_iter()
            .flat_map(|hf| [(hf.clone(), false), (hf, true)])
        {
            let (w, h) = (hf.width(), hf.height());
            let d = hf.data();
            let r = if fastscape {
                route_basins_fastscape(d, w, h)
            } else {
                route_basins(d, w, h)
            };
            let (fill, _) = fill_depressions(&hf);
            assert_eq!(r.filled, fill.data(), "filled surface");
            assert!(r.filled.iter().zip(d).filter(|(f, v)| f > v).count() > 10);
            let mut pos = vec![usize::MAX; w * h];
            for (k, &c) in r.order.iter().enumerate() {
                assert_eq!(pos[c as usize], usize::MAX, "cell {c} twice in the order");
                pos[c as usize] = k;
            }
            let mut outlets = 0.0;
            for c in 0..w * h {
                let rc = r.receiver[c] as usize;
                if rc == c {
                    assert!(is_edge(w, h, c), "an interior root {c}");
                    outlets += r.area[c];
                    continue;
                }
                assert!(pos[rc] < pos[c], "receiver after donor at {c}");
                assert!(
                    receiver_distance(w, c, rc) < 1.5,
                    "{c} → {rc} is no neighbour"
                );
                // The highest cell on the way out is the spill level.
                let (mut x, mut top) = (c, d[c]);
                while r.receiver[x] as usize != x {
                    x = r.receiver[x] as usize;
                    top = top.max(d[x]);
                }
                assert_eq!(
                    top, r.filled[c],
                    "path from {c} rises above its spill level"
                );
            }
            assert_eq!(outlets, (w * h) as f64);
        }
    }

    /// Where nothing is closed, the basin router is the flood's.
    #[test]
    fn basin_routing_is_the_floods_on_open_terrain() {
        let (w, h) = (40, 30);
        let d = grid(w, h, |x, y| {
            3.0 * x as f32 + 2.0 * y as f32 + ((x * 7 + y * 13) % 5) as f32 * 0.3
        });
        let (a, b) = (route(&d, w, h), route_basins(&d, w, h));
        assert_eq!(a.filled, d);
        assert_eq!(a.receiver, b.receiver);
        assert_eq!(a.area, b.area);
    }

    #[test]
    fn the_area_exponent_of_a_power_law_is_found() {
        // Areas drawn so that P(A ≥ a) = a^−0.45 exactly at the thresholds.
        let n = 200_000usize;
        let area: Vec<f64> = (0..n)
            .map(|k| ((k as f64 + 0.5) / n as f64).powf(-1.0 / 0.45))
            .collect();
        let t = area_exponent(&area, 10.0, 1000.0);
        assert!((t - 0.45).abs() < 0.01, "{t}");
    }
}
