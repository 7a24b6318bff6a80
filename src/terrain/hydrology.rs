//! Depression removal, the drainage-consistency measure of the paper (its last
//! table: SRTM 57, generator 117, encoder 97 m³/km² of breaching).
//!
//! - [`fill_depressions`]: priority-flood filling (Barnes et al. 2014).
//! - [`breach_depressions`]: complete breaching (Lindsay 2016), as RichDEM
//!   does it: a priority flood from the grid's edge (and voids) records for
//!   each cell the cell it was reached from; when a pit (a cell with no lower
//!   neighbour) is reached, the path back towards the outlet is carved down to
//!   the pit's elevation until it meets ground at or below it.
//!
//! D8 neighbourhood. Ties in the queue are broken by insertion order, so the
//! result is deterministic. Voids are outlets and stay void.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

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
fn key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// Volume removed or added, and how many cells changed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Change {
    pub cells: usize,
    pub volume_m3: f64,
    pub volume_m3_per_km2: f64,
}

fn neighbours(w: usize, h: usize, i: usize) -> impl Iterator<Item = usize> {
    let (x, y) = ((i % w) as isize, (i / w) as isize);
    NEIGHBOURS.iter().filter_map(move |&(dx, dy)| {
        let (nx, ny) = (x + dx, y + dy);
        (nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h)
            .then(|| ny as usize * w + nx as usize)
    })
}

/// Seeds: edge cells and cells next to voids; voids are marked visited.
fn seed(hf: &Heightfield, visited: &mut [bool], pq: &mut BinaryHeap<Reverse<(u32, u64, usize)>>) {
    let (w, h) = (hf.width(), hf.height());
    let d = hf.data();
    let mut order = 0u64;
    for i in 0..w * h {
        if d[i].is_nan() {
            visited[i] = true;
        }
    }
    for i in 0..w * h {
        if visited[i] {
            continue;
        }
        let (x, y) = (i % w, i / w);
        let edge = x == 0
            || y == 0
            || x + 1 == w
            || y + 1 == h
            || neighbours(w, h, i).any(|n| d[n].is_nan());
        if edge {
            visited[i] = true;
            pq.push(Reverse((key(d[i]), order, i)));
            order += 1;
        }
    }
}

fn change(before: &Heightfield, after: &Heightfield) -> Change {
    let (dx, dy) = before.ground_cell_size();
    let area = dx * dy;
    let (mut cells, mut vol) = (0usize, 0.0f64);
    for (a, b) in before.data().iter().zip(after.data()) {
        if a != b && !a.is_nan() {
            cells += 1;
            vol += (*a as f64 - *b as f64).abs() * area;
        }
    }
    let valid = before.stats().valid as f64 * area / 1e6;
    Change {
        cells,
        volume_m3: vol,
        volume_m3_per_km2: if valid > 0.0 { vol / valid } else { 0.0 },
    }
}

/// Priority-flood depression filling; returns the filled DEM and the volume added.
pub fn fill_depressions(hf: &Heightfield) -> (Heightfield, Change) {
    let (w, h) = (hf.width(), hf.height());
    let mut out = hf.clone();
    let mut visited = vec![false; w * h];
    let mut pq = BinaryHeap::new();
    seed(hf, &mut visited, &mut pq);
    let mut order = (w * h) as u64;
    let d = out.data_mut();
    while let Some(Reverse((_, _, c))) = pq.pop() {
        for n in neighbours(w, h, c) {
            if visited[n] {
                continue;
            }
            visited[n] = true;
            if d[n] < d[c] {
                d[n] = d[c];
            }
            pq.push(Reverse((key(d[n]), order, n)));
            order += 1;
        }
    }
    let ch = change(hf, &out);
    (out, ch)
}

/// Complete breaching (Lindsay 2016); returns the breached DEM and the volume removed.
pub fn breach_depressions(hf: &Heightfield) -> (Heightfield, Change) {
    let (w, h) = (hf.width(), hf.height());
    let src = hf.data();
    // Pits: valid interior cells without a lower neighbour.
    let pit: Vec<bool> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let interior = x > 0 && y > 0 && x + 1 < w && y + 1 < h;
            interior
                && !src[i].is_nan()
                && neighbours(w, h, i).all(|n| src[n].is_nan() || src[n] >= src[i])
        })
        .collect();
    let mut out = hf.clone();
    let mut visited = vec![false; w * h];
    let mut back = vec![usize::MAX; w * h];
    let mut pq = BinaryHeap::new();
    seed(hf, &mut visited, &mut pq);
    let mut order = (w * h) as u64;
    let d = out.data_mut();
    while let Some(Reverse((_, _, c))) = pq.pop() {
        if pit[c] {
            let target = d[c];
            let mut cc = back[c];
            while cc != usize::MAX {
                if d[cc] <= target {
                    break;
                }
                d[cc] = target;
                cc = back[cc];
            }
        }
        for n in neighbours(w, h, c) {
            if visited[n] {
                continue;
            }
            visited[n] = true;
            back[n] = c;
            pq.push(Reverse((key(d[n]), order, n)));
            order += 1;
        }
    }
    let ch = change(hf, &out);
    (out, ch)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 9×5 grid of walls (100 m) with a one-cell corridor on row 2: an outlet
    /// at the west edge (0 m), corridor cells x = 1..6 at 50 m, a pit at x = 7
    /// at 10 m. 30 m cells.
    fn corridor() -> Heightfield {
        let (w, h) = (9, 5);
        let data = (0..w * h)
            .map(|i| match (i % w, i / w) {
                (0, 2) => 0.0,
                (1..=6, 2) => 50.0,
                (7, 2) => 10.0,
                _ => 100.0,
            })
            .collect();
        Heightfield::new(w, h, data, 30.0).unwrap()
    }

    #[test]
    fn breaching_carves_the_known_channel() {
        let (b, ch) = breach_depressions(&corridor());
        for x in 1..=6 {
            assert_eq!(b.get(x, 2), 10.0, "x = {x}");
        }
        assert_eq!(b.get(0, 2), 0.0);
        assert_eq!(ch.cells, 6);
        assert!((ch.volume_m3 - 6.0 * 40.0 * 900.0).abs() < 1e-6, "{ch:?}");
        let km2 = 45.0 * 900.0 / 1e6;
        assert!((ch.volume_m3_per_km2 - 6.0 * 40.0 * 900.0 / km2).abs() < 1e-3);
    }

    #[test]
    fn filling_raises_the_pit_to_its_spill_level() {
        let (f, ch) = fill_depressions(&corridor());
        assert_eq!(f.get(7, 2), 50.0);
        assert_eq!(ch.cells, 1);
        assert!((ch.volume_m3 - 40.0 * 900.0).abs() < 1e-6);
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
        assert!(
            b.data().iter().zip(hf.data()).all(|(a, o)| a <= o),
            "breaching only lowers"
        );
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
