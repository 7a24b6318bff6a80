//! Flow routing and the measures of a drainage network.
//!
//! - [`route`]: D8 steepest-descent receivers on the depression-resolved
//!   surface (priority flood + ε, Barnes et al. 2014), the cells in an order
//!   where every receiver comes before its donors, and drainage areas. Every
//!   cell drains to the grid's edge; a depression's cells drain through its
//!   spill point. This is the flow graph that erosion ([`super::erosion`])
//!   solves along and that RichDEM's `FillDepressions(epsilon=True)` +
//!   `FlowAccumulation(method="D8")` computes (`tests/richdem.rs`).
//! - [`drainage`]: what a drainage network looks like in figures, for
//!   comparing generated terrain with real terrain of the same window and
//!   resolution (`styledem eval-sr`, `eval-cascade`).

use dary_heap::QuaternaryHeap as BinaryHeap;
use serde::Serialize;

use super::hydrology::{breach_depressions, entry, entry_value, fill_depressions, neighbours};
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
    /// depression filled to its spill level plus the smallest increments
    /// that make each cell strictly higher than its receiver.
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
        let (x, y) = (i % w, i / w);
        if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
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
    let mut area = vec![1.0f64; n];
    for &c in order.iter().rev() {
        let c = c as usize;
        let r = receiver[c] as usize;
        if r != c {
            area[r] += area[c];
        }
    }
    Routing {
        receiver,
        order,
        filled,
        area,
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
    use rayon::prelude::*;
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

#[cfg(test)]
mod tests {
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
