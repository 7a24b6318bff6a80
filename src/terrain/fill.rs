//! Void filling by membrane (Laplace) inpainting with a multigrid solver.
//!
//! Known cells are fixed; void cells solve ∇²h = 0 with natural (Neumann)
//! boundaries at the grid edge, so the filled surface meets its surroundings
//! without steps. A pyramid of 2× coarser grids (a coarse cell is known when any
//! of its children is, holding their mean) solves the large voids cheaply; each
//! finer level starts from the coarser solution and is relaxed by successive
//! over-relaxation on its void cells only. Deterministic: fixed sweep order.

use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

const SWEEPS_PER_LEVEL: usize = 40;
const SWEEPS_COARSEST: usize = 400;
const OMEGA: f32 = 1.7;

struct Level {
    w: usize,
    h: usize,
    v: Vec<f32>,
    known: Vec<bool>,
}

impl Level {
    fn coarsen(&self) -> Level {
        let (w, h) = (self.w.div_ceil(2), self.h.div_ceil(2));
        let mut v = vec![0.0f32; w * h];
        let mut known = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let (mut sum, mut n) = (0.0f64, 0u32);
                for (cx, cy) in [(2 * x, 2 * y), (2 * x + 1, 2 * y), (2 * x, 2 * y + 1)]
                    .into_iter()
                    .chain([(2 * x + 1, 2 * y + 1)])
                {
                    if cx < self.w && cy < self.h && self.known[cy * self.w + cx] {
                        sum += self.v[cy * self.w + cx] as f64;
                        n += 1;
                    }
                }
                if n > 0 {
                    v[y * w + x] = (sum / n as f64) as f32;
                    known[y * w + x] = true;
                }
            }
        }
        Level { w, h, v, known }
    }

    fn unknown_cells(&self) -> Vec<usize> {
        (0..self.v.len()).filter(|&i| !self.known[i]).collect()
    }

    /// Over-relaxed Gauss–Seidel sweeps of the 5-point Laplacian on void cells.
    fn relax(&mut self, cells: &[usize], sweeps: usize) {
        let (w, h) = (self.w, self.h);
        for _ in 0..sweeps {
            for &i in cells {
                let (x, y) = (i % w, i / w);
                let mut sum = 0.0f32;
                let mut n = 0.0f32;
                if x > 0 {
                    sum += self.v[i - 1];
                    n += 1.0;
                }
                if x + 1 < w {
                    sum += self.v[i + 1];
                    n += 1.0;
                }
                if y > 0 {
                    sum += self.v[i - w];
                    n += 1.0;
                }
                if y + 1 < h {
                    sum += self.v[i + w];
                    n += 1.0;
                }
                if n > 0.0 {
                    let target = sum / n;
                    self.v[i] += OMEGA * (target - self.v[i]);
                }
            }
        }
    }
}

/// Replaces every void cell of `hf` with a smooth membrane interpolation of its
/// surroundings and clears the void mask. Returns the number of cells filled.
pub fn fill_voids(hf: &mut Heightfield) -> Result<usize> {
    let Some(mask) = hf.voids() else {
        return Ok(0);
    };
    let filled = mask.iter().filter(|&&v| v).count();
    if filled == hf.len() {
        return Err(Error::parameter(
            "every cell is void: there is nothing to fill the voids from",
        ));
    }
    let known: Vec<bool> = mask.iter().map(|&v| !v).collect();
    let mut levels = vec![Level {
        w: hf.width(),
        h: hf.height(),
        v: hf
            .data()
            .iter()
            .map(|&h| if h.is_nan() { 0.0 } else { h })
            .collect(),
        known,
    }];
    while levels
        .last()
        .is_some_and(|l| l.w.max(l.h) > 8 && l.known.iter().any(|&k| !k))
    {
        let next = levels[levels.len() - 1].coarsen();
        levels.push(next);
    }

    // Coarsest level: start voids at the mean of the known cells, then relax.
    let coarsest = levels.len() - 1;
    {
        let l = &mut levels[coarsest];
        let (sum, n) =
            l.v.iter()
                .zip(&l.known)
                .filter(|(_, k)| **k)
                .fold((0.0f64, 0usize), |(s, n), (v, _)| (s + *v as f64, n + 1));
        let mean = (sum / n.max(1) as f64) as f32;
        let cells = l.unknown_cells();
        for &i in &cells {
            l.v[i] = mean;
        }
        l.relax(&cells, SWEEPS_COARSEST);
    }
    // Finer levels: bilinear prolongation of the coarser solution, then relax.
    for lvl in (0..coarsest).rev() {
        let (fine, coarse) = levels.split_at_mut(lvl + 1);
        let (f, c) = (&mut fine[lvl], &coarse[0]);
        let cells = f.unknown_cells();
        for &i in &cells {
            let (x, y) = (i % f.w, i / f.w);
            let cx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (c.w - 1) as f32);
            let cy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (c.h - 1) as f32);
            let (x0, y0) = (cx.floor() as usize, cy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(c.w - 1), (y0 + 1).min(c.h - 1));
            let (fx, fy) = (cx - x0 as f32, cy - y0 as f32);
            let at = |x: usize, y: usize| c.v[y * c.w + x];
            f.v[i] = (at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx) * (1.0 - fy)
                + (at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx) * fy;
        }
        f.relax(&cells, SWEEPS_PER_LEVEL);
    }

    let solved = std::mem::take(&mut levels[0].v);
    let mask: Vec<bool> = levels[0].known.iter().map(|&k| !k).collect();
    for (i, h) in hf.data_mut().iter_mut().enumerate() {
        if mask[i] {
            *h = solved[i];
        }
    }
    hf.clear_voids();
    Ok(filled)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_a_hole_in_a_plane_with_the_plane() {
        let (w, h) = (96, 80);
        let plane = |x: usize, y: usize| 100.0 + 0.5 * x as f32 - 0.25 * y as f32;
        let data = (0..w * h).map(|i| plane(i % w, i / w)).collect();
        let mut mask = vec![false; w * h];
        for y in 20..60 {
            for x in 30..70 {
                mask[y * w + x] = true;
            }
        }
        let mut hf = Heightfield::new(w, h, data, 1.0)
            .unwrap()
            .with_voids(mask)
            .unwrap();
        assert_eq!(fill_voids(&mut hf).unwrap(), 40 * 40);
        assert!(hf.voids().is_none());
        let worst = (0..w * h)
            .map(|i| (hf.data()[i] - plane(i % w, i / w)).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 0.05, "worst error {worst}");
    }

    #[test]
    fn fills_voids_touching_the_edge() {
        let mut mask = vec![false; 32 * 32];
        mask[..32 * 4].iter_mut().for_each(|m| *m = true);
        let mut hf = Heightfield::filled(32, 32, 7.0, 1.0)
            .unwrap()
            .with_voids(mask)
            .unwrap();
        assert_eq!(fill_voids(&mut hf).unwrap(), 128);
        assert!(hf.data().iter().all(|&v| (v - 7.0).abs() < 1e-3));
    }

    #[test]
    fn all_void_is_an_error() {
        let mut hf = Heightfield::filled(4, 4, 0.0, 1.0)
            .unwrap()
            .with_voids(vec![true; 16])
            .unwrap();
        assert!(fill_voids(&mut hf).is_err());
    }
}
