//! Depression removal, the drainage-consistency measure of the paper (its last
//! table: SRTM 57, generator 117, encoder 97 m³/km² of breaching).
//!
//! - [`fill_depressions`]: priority-flood filling (Barnes et al. 2014).
//! - [`spill_cells`]: for every cell, the cell whose height sets its filled
//!   level (what makes the depression depth differentiable in refinement).
//! - [`breach_depressions`]: complete breaching (Lindsay 2016), as RichDEM
//!   does it: a priority flood from the grid's edge (and voids) records for
//!   each cell the cell it was reached from; when a pit is reached, the path
//!   back towards the outlet is carved down to the pit's elevation until it
//!   meets lower ground.
//!
//! D8 neighbourhood. Ties in the queue are broken by insertion order, so the
//! result is deterministic. Voids are outlets and stay void.

use std::cmp::Reverse;
// A 4-ary heap: four 16-byte children share a cache line, and the tree is
// half as deep as a binary one; the flood front of a large grid outgrows the
// caches (breaching 3601² took 4.9 s with `std::collections::BinaryHeap`,
// 4.1 s with this, before the prefetch below).
use dary_heap::QuaternaryHeap as BinaryHeap;

use crate::heightfield::Heightfield;

const NEIGHBOURS: [(isize, isize); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// Total order on f32 for the queue (NaN never enters it).
pub(super) fn key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// The height whose [`key`] is `k`, to the bit.
pub(super) fn key_value(k: u32) -> f32 {
    f32::from_bits(if k & 0x8000_0000 != 0 {
        k & 0x7fff_ffff
    } else {
        !k
    })
}

/// The height of a queue entry (see [`entry`]).
pub(super) fn entry_value(e: &Entry) -> f32 {
    key_value((e.0.0 >> 32) as u32)
}

/// A queue entry: elevation key and insertion order packed in one u64 (grids
/// hold fewer than 2^32 cells, see `MAX_CELLS`), then the cell.
pub(super) type Entry = Reverse<(u64, u32)>;

pub(super) fn entry(v: f32, order: &mut u32, i: usize) -> Entry {
    let e = Reverse((((key(v) as u64) << 32) | *order as u64, i as u32));
    *order = order.wrapping_add(1);
    e
}

/// How a DEM changed: cells and volume lowered (removed) and raised (added).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Change {
    /// Cells that changed.
    pub cells: usize,
    /// Volume removed (breaching) or added (filling), in m³: the operation's
    /// main effect.
    pub volume_m3: f64,
    pub volume_m3_per_km2: f64,
    /// Volume moved the other way (breaching raises single-cell pits to
    /// their lowest neighbour), in m³.
    pub other_volume_m3: f64,
}

/// The D8 neighbours of cell `i`, in a fixed order. Interior cells (all but
/// the border) take a fast path without bounds checks per neighbour.
pub fn neighbours(w: usize, h: usize, i: usize) -> Neighbours {
    let (x, y) = (i % w, i / w);
    let mut n = Neighbours {
        cells: [0; 8],
        len: 0,
        at: 0,
    };
    if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
        n.cells = [
            i - w - 1,
            i - w,
            i - w + 1,
            i - 1,
            i + 1,
            i + w - 1,
            i + w,
            i + w + 1,
        ];
        n.len = 8;
    } else {
        for &(dx, dy) in &NEIGHBOURS {
            let (nx, ny) = (x as isize + dx, y as isize + dy);
            if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                n.cells[n.len] = ny as usize * w + nx as usize;
                n.len += 1;
            }
        }
    }
    n
}

/// Whether cell `i` of a `w`×`h` grid lies on its edge.
pub fn is_edge(w: usize, h: usize, i: usize) -> bool {
    let (x, y) = (i % w, i / w);
    x == 0 || y == 0 || x + 1 == w || y + 1 == h
}

pub struct Neighbours {
    cells: [usize; 8],
    len: usize,
    at: usize,
}

impl Iterator for Neighbours {
    type Item = usize;
    fn next(&mut self) -> Option<usize> {
        (self.at < self.len).then(|| {
            self.at += 1;
            self.cells[self.at - 1]
        })
    }
}

/// Seeds: edge cells and cells next to voids; voids are marked visited.
/// Returns the next insertion order.
fn seed(hf: &Heightfield, visited: &mut [bool], pq: &mut BinaryHeap<Entry>) -> u32 {
    let (w, h) = (hf.width(), hf.height());
    let d = hf.data();
    let mut order = 0u32;
    for i in 0..w * h {
        if d[i].is_nan() {
            visited[i] = true;
        }
    }
    for i in 0..w * h {
        if visited[i] {
            continue;
        }
        let edge = is_edge(w, h, i) || neighbours(w, h, i).any(|n| d[n].is_nan());
        if edge {
            visited[i] = true;
            pq.push(entry(d[i], &mut order, i));
        }
    }
    order
}

fn change(before: &Heightfield, after: &Heightfield) -> Change {
    let (dx, dy) = before.ground_cell_size();
    let area = dx * dy;
    let (mut cells, mut down, mut up) = (0usize, 0.0f64, 0.0f64);
    for (a, b) in before.data().iter().zip(after.data()) {
        if a != b && !a.is_nan() {
            cells += 1;
            let d = (*a as f64 - *b as f64) * area;
            if d > 0.0 {
                down += d;
            } else {
                up -= d;
            }
        }
    }
    // Filling adds volume; breaching removes it.
    let (main, other) = if up >= down { (up, down) } else { (down, up) };
    let valid = before.stats().valid as f64 * area / 1e6;
    Change {
        cells,
        volume_m3: main,
        volume_m3_per_km2: if valid > 0.0 { main / valid } else { 0.0 },
        other_volume_m3: other,
    }
}

/// A hint to load the cache line holding `v[i]` (no effect elsewhere than
/// x86-64).
#[inline(always)]
fn prefetch<T>(v: &[T], i: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(p) = v.get(i) {
        // SAFETY: a prefetch has no side effect; the pointer is valid.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                (p as *const T).cast::<i8>(),
            )
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (v, i);
}

/// Priority-flood depression filling, in the variant of Zhou, Sun and Fu
/// (2016) that RichDEM uses: returns the filled DEM and the volume added.
///
/// Cells are claimed from the lowest point of the flood front, as in
/// Barnes et al. (2014), but most never enter the priority queue:
/// - a cell no higher than the cell that claims it is part of a depression,
///   raised to that level and flooded through a plain stack;
/// - a cell higher than the cell that claims it drains through it, keeps its
///   elevation, and is traced upslope through a second stack, which claims
///   only higher neighbours. A traced cell enters the queue only when it
///   borders an unclaimed cell no higher than itself that no lower claimed
///   cell is still waiting to claim (every claimed cell claims its higher
///   neighbours sooner or later), so the queue holds the front's spill
///   points instead of every cell.
///
/// The result is the unique filled surface, equal to the plain
/// priority-flood's (tested below).
pub fn fill_depressions(hf: &Heightfield) -> (Heightfield, Change) {
    let (w, h) = (hf.width(), hf.height());
    let mut out = hf.clone();
    let mut visited = vec![false; w * h];
    let mut pq = BinaryHeap::new();
    let mut order = seed(hf, &mut visited, &mut pq);
    let mut pit: Vec<u32> = Vec::new();
    let mut trace = std::collections::VecDeque::<u32>::new();
    let d = out.data_mut();
    while let Some(Reverse((_, c))) = pq.pop() {
        // `c` and every pit cell claim all their unclaimed neighbours.
        pit.push(c);
        loop {
            if let Some(c) = pit.pop() {
                let c = c as usize;
                let level = d[c];
                for n in neighbours(w, h, c) {
                    if visited[n] {
                        continue;
                    }
                    visited[n] = true;
                    if d[n] <= level {
                        if d[n] < level {
                            d[n] = level;
                        }
                        pit.push(n as u32);
                    } else {
                        trace.push_back(n as u32);
                    }
                }
            } else if let Some(t) = trace.pop_front() {
                let t = t as usize;
                let z = d[t];
                let mut queued = false;
                for n in neighbours(w, h, t) {
                    if visited[n] {
                        continue;
                    }
                    let zn = d[n];
                    if zn > z {
                        visited[n] = true;
                        trace.push_back(n as u32);
                    } else if !queued && !neighbours(w, h, n).any(|m| visited[m] && d[m] < zn) {
                        // `n` may spill into `t`: no claimed cell below it
                        // is still waiting to claim it, so `t` must.
                        pq.push(entry(z, &mut order, t));
                        queued = true;
                    }
                }
            } else {
                break;
            }
        }
    }
    let ch = change(hf, &out);
    (out, ch)
}

/// For each cell of a `w`×`h` grid of heights `d` (no voids), the cell whose
/// height is its level once every closed depression is filled to its spill
/// level (D8, draining over the grid's edge): itself where it drains, the
/// depression's spill cell where it lies under water. So
/// `d[spill[i]] − d[i]` is the filled surface's depth at `i`, equal to
/// [`fill_depressions`]' (tested), and a function of the heights that
/// gradients can flow through: refinement penalises it (`nets::refine`).
/// A plain priority flood, ties broken by insertion order.
pub fn spill_cells(d: &[f32], w: usize, h: usize) -> Vec<u32> {
    assert_eq!(
        d.len(),
        w * h,
        "spill_cells: {} heights for {w}×{h}",
        d.len()
    );
    let mut spill: Vec<u32> = (0..(w * h) as u32).collect();
    let mut level = d.to_vec();
    let mut visited = vec![false; w * h];
    let mut pq = BinaryHeap::new();
    let mut order = 0u32;
    for i in 0..w * h {
        if is_edge(w, h, i) {
            visited[i] = true;
            pq.push(entry(d[i], &mut order, i));
        }
    }
    while let Some(Reverse((_, c))) = pq.pop() {
        let c = c as usize;
        for n in neighbours(w, h, c) {
            if visited[n] {
                continue;
            }
            visited[n] = true;
            if d[n] <= level[c] {
                level[n] = level[c];
                spill[n] = spill[c];
            }
            pq.push(entry(level[n], &mut order, n));
        }
    }
    spill
}

/// Complete breaching (Lindsay 2016), as RichDEM's `BreachDepressions`:
/// returns the breached DEM and the volume removed (cells lowered).
///
/// A pit (a cell lower than all its neighbours) is first raised to its lowest
/// neighbour, and every cell no higher than its lowest neighbour (flats
/// included) is treated as a pit, scanning in raster order as RichDEM does; the
/// flood then carves from each pit back along the path it was reached by,
/// until it meets ground lower than the pit.
pub fn breach_depressions(hf: &Heightfield) -> (Heightfield, Change) {
    // Each cell's elevation and link side by side: the flood reaches cells in
    // elevation order, all over the grid, so every visit is a cache miss; one
    // line holds all a visit reads and writes (RichDEM keeps four arrays).
    // The link is the cell the flood came from, `UNVISITED`, or `ROOT` (edge
    // cells, cells next to voids, voids: where carving stops); its top bit
    // marks pits.
    const UNVISITED: u32 = 0x7FFF_FFFF;
    const ROOT: u32 = 0x7FFF_FFFE;
    const PIT: u32 = 0x8000_0000;
    const _: () = assert!(crate::heightfield::MAX_CELLS < ROOT as u64);
    let (w, h) = (hf.width(), hf.height());
    let mut cell: Vec<(f32, u32)> = hf
        .data()
        .iter()
        .map(|&z| (z, if z.is_nan() { ROOT } else { UNVISITED }))
        .collect();
    let mut pq = BinaryHeap::new();
    let mut order = 0u32;
    // Seeds, in raster order.
    for i in 0..w * h {
        if cell[i].1 == ROOT {
            continue;
        }
        let edge = is_edge(w, h, i) || neighbours(w, h, i).any(|n| cell[n].0.is_nan());
        if edge {
            cell[i].1 = ROOT;
            pq.push(entry(cell[i].0, &mut order, i));
        }
    }
    // Pits, in raster order, raising single-cell pits as they are found.
    for i in 0..w * h {
        if cell[i].1 != UNVISITED {
            continue;
        }
        let lowest = neighbours(w, h, i)
            .map(|n| cell[n].0)
            .fold(f32::INFINITY, f32::min);
        let z = &mut cell[i];
        if z.0 < lowest {
            z.0 = lowest;
        }
        if z.0 <= lowest {
            z.1 |= PIT;
        }
    }
    while let Some(Reverse((_, c))) = pq.pop() {
        let c = c as usize;
        // The queue's next cell is most often the next one popped: start
        // loading its three rows while this one is handled.
        if let Some(Reverse((_, next))) = pq.peek() {
            let next = *next as usize;
            prefetch(&cell, next.saturating_sub(w));
            prefetch(&cell, next);
            prefetch(&cell, (next + w).min(cell.len() - 1));
        }
        let (target, link) = cell[c];
        if link & PIT != 0 {
            // Carve back towards the outlet until lower ground.
            let mut cc = c;
            loop {
                let (z, l) = &mut cell[cc];
                if *z < target {
                    break;
                }
                *z = target;
                let back = *l & !PIT;
                if back >= ROOT {
                    break;
                }
                cc = back as usize;
            }
        }
        for n in neighbours(w, h, c) {
            let (z, l) = &mut cell[n];
            if *l & !PIT != UNVISITED {
                continue;
            }
            *l = (*l & PIT) | c as u32;
            let z = *z;
            pq.push(entry(z, &mut order, n));
        }
    }
    let mut out = hf.clone();
    for (o, (z, _)) in out.data_mut().iter_mut().zip(&cell) {
        *o = *z;
    }
    let ch = change(hf, &out);
    (out, ch)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 9×5 grid of walls (100 m) with a one-cell corridor on row 2: an outlet
    /// at the west edge (0 m), corridor cells x = 1..5 at 50 m, then a
    /// depression of two cells, x = 6 at 20 m and x = 7 at 10 m. 30 m cells.
    fn corridor() -> Heightfield {
        let (w, h) = (9, 5);
        let data = (0..w * h)
            .map(|i| match (i % w, i / w) {
                (0, 2) => 0.0,
                (1..=5, 2) => 50.0,
                (6, 2) => 20.0,
                (7, 2) => 10.0,
                _ => 100.0,
            })
            .collect();
        Heightfield::new(w, h, data, 30.0).unwrap()
    }

    #[test]
    fn breaching_carves_the_known_channel() {
        let (b, ch) = breach_depressions(&corridor());
        // The pit is raised to its lowest neighbour (20 m), then the path to
        // the outlet is carved down to it.
        for x in 1..=7 {
            assert_eq!(b.get(x, 2), 20.0, "x = {x}");
        }
        assert_eq!(b.get(0, 2), 0.0);
        assert_eq!(ch.cells, 6);
        assert!((ch.volume_m3 - 5.0 * 30.0 * 900.0).abs() < 1e-6, "{ch:?}");
        assert!((ch.other_volume_m3 - 10.0 * 900.0).abs() < 1e-6, "{ch:?}");
        let km2 = 45.0 * 900.0 / 1e6;
        assert!((ch.volume_m3_per_km2 - 5.0 * 30.0 * 900.0 / km2).abs() < 1e-3);
    }

    /// Plain priority-flood filling (Barnes et al. 2014), every claimed cell
    /// through the queue: the reference for the fast variant.
    fn fill_reference(hf: &Heightfield) -> Heightfield {
        let (w, h) = (hf.width(), hf.height());
        let mut out = hf.clone();
        let mut visited = vec![false; w * h];
        let mut pq = BinaryHeap::new();
        let mut order = seed(hf, &mut visited, &mut pq);
        let d = out.data_mut();
        while let Some(Reverse((_, c))) = pq.pop() {
            let c = c as usize;
            for n in neighbours(w, h, c) {
                if !visited[n] {
                    visited[n] = true;
                    if d[n] < d[c] {
                        d[n] = d[c];
                    }
                    pq.push(entry(d[n], &mut order, n));
                }
            }
        }
        out
    }

    /// A `w`×`h` grid of crossing waves (`sin(fx·x)·30 + cos(fy·y)·25 +
    /// sin(fxy·x·y)·a`) quantised to multiples of `step`: pits, saddles and
    /// plateaus.
    fn wavy_grid(w: usize, h: usize, [fx, fy, fxy]: [f32; 3], a: f32, step: f32) -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let z = (x * fx).sin() * 30.0 + (y * fy).cos() * 25.0 + (x * y * fxy).sin() * a;
                (z / step).round() * step
            })
            .collect()
    }

    #[test]
    fn fast_filling_equals_the_plain_priority_flood() {
        // Pits, plateaus (quantised heights), voids and a real tile's corner.
        let (w, h) = (97, 61);
        let mut data = wavy_grid(w, h, [0.37, 0.23, 0.01], 12.0, 4.0);
        for i in (0..w * h).step_by(53) {
            data[i] = f32::NAN;
        }
        let hf = Heightfield::new(w, h, data, 30.0).unwrap();
        let (fast, _) = fill_depressions(&hf);
        let slow = fill_reference(&hf);
        let bits = |g: &Heightfield| g.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let diff: Vec<(usize, f32, f32, f32)> = (0..w * h)
            .filter(|&i| fast.data()[i].to_bits() != slow.data()[i].to_bits())
            .map(|i| (i, hf.data()[i], fast.data()[i], slow.data()[i]))
            .take(5)
            .collect();
        assert!(diff.is_empty(), "{diff:?}");
        let tile = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/dem/srtm3/N28E083.tif");
        if let Ok(real) = crate::io::read(&tile) {
            let real = real.crop(0, 0, 400, 300).unwrap();
            assert_eq!(
                bits(&fill_depressions(&real).0),
                bits(&fill_reference(&real))
            );
        }
    }

    /// The spill cells give the filled surface: every cell's level is its
    /// spill cell's height, and that is exactly `fill_depressions`' result,
    /// on pits, plateaus and a real tile's corner.
    #[test]
    fn spill_cells_give_the_filled_surface() {
        let (w, h) = (83, 59);
        let synthetic = wavy_grid(w, h, [0.41, 0.29, 0.013], 9.0, 3.0);
        let mut grids = vec![Heightfield::new(w, h, synthetic, 30.0).unwrap()];
        let tile = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/dem/srtm3/N28E083.tif");
        if let Ok(real) = crate::io::read(&tile) {
            grids.push(real.crop(600, 400, 128, 128).unwrap());
        }
        for hf in &grids {
            let (w, h) = (hf.width(), hf.height());
            let spill = spill_cells(hf.data(), w, h);
            let filled = fill_depressions(hf).0;
            // Equal values (−0 and 0 are the same level).
            let diff: Vec<(usize, f32, f32)> = (0..w * h)
                .map(|i| (i, hf.data()[spill[i] as usize], filled.data()[i]))
                .filter(|(_, a, b)| a != b)
                .take(5)
                .collect();
            assert!(diff.is_empty(), "spill level, filled level: {diff:?}");
            let under = (0..w * h).filter(|&i| spill[i] as usize != i).count();
            assert!(under > 0, "the test grid has depressions");
        }
        // The corridor's depression (20 and 10 m) lies under its 50 m spill
        // level; a level run takes the source of the cell it was reached
        // from (here the corridor's first cell); the outlet drains.
        let c = corridor();
        let spill = spill_cells(c.data(), c.width(), c.height());
        let row = |x: usize| spill[2 * 9 + x] as usize;
        assert_eq!((c.data()[row(6)], c.data()[row(7)]), (50.0, 50.0));
        assert_eq!((row(0), row(1), row(6)), (2 * 9, 2 * 9 + 1, 2 * 9 + 1));
    }

    #[test]
    fn filling_raises_the_depression_to_its_spill_level() {
        let (f, ch) = fill_depressions(&corridor());
        assert_eq!((f.get(6, 2), f.get(7, 2)), (50.0, 50.0));
        assert_eq!(ch.cells, 2);
        assert!((ch.volume_m3 - (30.0 + 40.0) * 900.0).abs() < 1e-6);
    }

    #[test]
    fn breached_terrain_drains_everywhere() {
        // A bumpy surface with many pits.
        let (w, h) = (40, 30);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                (x * 0.9).sin() * 10.0 + (y * 1.3).cos() * 8.0 + x * 0.5
            })
            .collect();
        let hf = Heightfield::new(w, h, data, 10.0).unwrap();
        let (b, ch) = breach_depressions(&hf);
        assert!(ch.volume_m3 > 0.0);
        // Every cell reaches the edge by a path that never climbs.
        let d = b.data();
        let mut reach = vec![false; w * h];
        let mut stack: Vec<usize> = (0..w * h)
            .filter(|&i| i % w == 0 || i / w == 0 || i % w == w - 1 || i / w == h - 1)
            .collect();
        for &i in &stack {
            reach[i] = true;
        }
        while let Some(c) = stack.pop() {
            for n in neighbours(w, h, c) {
                if !reach[n] && d[n] >= d[c] {
                    reach[n] = true;
                    stack.push(n);
                }
            }
        }
        assert!(reach.iter().all(|&r| r));
    }
}
