//! Resampling: bicubic (Keys, a = −0.5) along an axis that is enlarged,
//! area-averaging along an axis that is shrunk, separable, so a geographic
//! grid whose cells are short east–west can be shrunk along x and kept along y.
//!
//! The top-left corner of the grid stays fixed; one new cell spans exactly
//! `scale` old cells along each axis, so the geotransform scales by the same
//! factors and the georeferencing stays consistent.

use rayon::prelude::*;

use super::fill::fill_voids;
use crate::error::{Error, Result};
use crate::heightfield::{Heightfield, check_size};

/// Sparse interpolation weights: for each output index, `(source index, weight)`.
struct AxisWeights {
    taps: Vec<Vec<(usize, f32)>>,
}

fn keys_cubic(t: f64) -> f64 {
    let a = -0.5;
    let t = t.abs();
    if t <= 1.0 {
        (a + 2.0) * t * t * t - (a + 3.0) * t * t + 1.0
    } else if t < 2.0 {
        a * t * t * t - 5.0 * a * t * t + 8.0 * a * t - 4.0 * a
    } else {
        0.0
    }
}

impl AxisWeights {
    /// Weights for `n_out` output cells over `n_in` input cells, where one output
    /// cell spans `scale` input cells.
    fn new(n_in: usize, n_out: usize, scale: f64) -> AxisWeights {
        let taps = (0..n_out)
            .map(|i| {
                if scale > 1.0 + 1e-12 {
                    // Area average over [i·s, (i+1)·s), clipped to the grid.
                    let a = i as f64 * scale;
                    let b = ((i + 1) as f64 * scale).min(n_in as f64);
                    let mut taps = Vec::new();
                    let mut j = a.floor() as usize;
                    while (j as f64) < b && j < n_in {
                        let lo = a.max(j as f64);
                        let hi = b.min((j + 1) as f64);
                        if hi > lo {
                            taps.push((j, (hi - lo) as f32));
                        }
                        j += 1;
                    }
                    if taps.is_empty() {
                        taps.push((n_in - 1, 1.0));
                    }
                    normalise(taps)
                } else {
                    // Bicubic at the output cell centre, clamped at the edges.
                    let c = (i as f64 + 0.5) * scale - 0.5;
                    let f = c.floor();
                    let frac = c - f;
                    if frac.abs() < 1e-9 && (0.0..n_in as f64).contains(&f) {
                        return vec![(f as usize, 1.0)];
                    }
                    let taps = (-1i64..=2)
                        .map(|k| {
                            let j = (f as i64 + k).clamp(0, n_in as i64 - 1) as usize;
                            (j, keys_cubic(frac - k as f64) as f32)
                        })
                        .collect();
                    normalise(taps)
                }
            })
            .collect();
        AxisWeights { taps }
    }
}

fn normalise(mut taps: Vec<(usize, f32)>) -> Vec<(usize, f32)> {
    let sum: f32 = taps.iter().map(|t| t.1).sum();
    for t in &mut taps {
        t.1 /= sum;
    }
    taps
}

/// Separable resampling of a row-major `f32` grid.
fn resample_grid(
    src: &[f32],
    (w, h): (usize, usize),
    (nw, nh): (usize, usize),
    wx: &AxisWeights,
    wy: &AxisWeights,
) -> Vec<f32> {
    // Along x: h rows of nw.
    let mut tmp = vec![0.0f32; h * nw];
    tmp.par_chunks_mut(nw).enumerate().for_each(|(y, out)| {
        let row = &src[y * w..(y + 1) * w];
        for (o, taps) in out.iter_mut().zip(&wx.taps) {
            *o = taps.iter().map(|&(j, k)| row[j] * k).sum();
        }
    });
    // Along y: nh rows of nw.
    let mut out = vec![0.0f32; nh * nw];
    out.par_chunks_mut(nw).enumerate().for_each(|(y, out)| {
        for &(j, k) in &wy.taps[y] {
            let row = &tmp[j * nw..(j + 1) * nw];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += v * k;
            }
        }
    });
    out
}

/// Resamples so that one output cell spans `sx` × `sy` input cells, giving a
/// `nw`×`nh` grid. Voids are filled for the interpolation and then marked
/// again where more than half of an output cell is void.
fn resample_scaled(
    hf: &Heightfield,
    nw: usize,
    nh: usize,
    sx: f64,
    sy: f64,
    cell_size: f64,
) -> Result<Heightfield> {
    check_size(nw as u64, nh as u64).map_err(Error::parameter)?;
    let (w, h) = (hf.width(), hf.height());
    let wx = AxisWeights::new(w, nw, sx);
    let wy = AxisWeights::new(h, nh, sy);
    let (data, mask) = if let Some(mask) = hf.voids() {
        let mut filled = hf.clone();
        fill_voids(&mut filled)?;
        let m: Vec<f32> = mask.iter().map(|&v| if v { 1.0 } else { 0.0 }).collect();
        let m = resample_grid(&m, (w, h), (nw, nh), &wx, &wy);
        (
            resample_grid(filled.data(), (w, h), (nw, nh), &wx, &wy),
            Some(m.into_iter().map(|f| f > 0.5).collect::<Vec<_>>()),
        )
    } else {
        (resample_grid(hf.data(), (w, h), (nw, nh), &wx, &wy), None)
    };
    let mut out = Heightfield::new(nw, nh, data, cell_size)?
        .with_georef(hf.georef().map(|g| g.scaled(sx, sy)));
    if let Some(m) = mask {
        out = out.with_voids(m)?;
    }
    Ok(out)
}

/// Resamples to `width`×`height` cells over the same extent.
pub fn resample_to_size(hf: &Heightfield, width: usize, height: usize) -> Result<Heightfield> {
    if width == 0 || height == 0 {
        return Err(Error::parameter("resample size must be at least 1×1"));
    }
    let sx = hf.width() as f64 / width as f64;
    let sy = hf.height() as f64 / height as f64;
    // Cells stay square when both axes scale alike; otherwise the nominal size
    // follows the north–south axis.
    resample_scaled(hf, width, height, sx, sy, hf.cell_size() * sy)
}

/// Resamples to square cells of `cell_size` metres on the ground. The grid
/// keeps its top-left corner and covers the input's extent to within half a
/// cell; the geotransform describes the new cells exactly.
pub fn resample_to_cell_size(hf: &Heightfield, cell_size: f64) -> Result<Heightfield> {
    if !(cell_size.is_finite() && cell_size > 0.0) {
        return Err(Error::parameter(format!(
            "cell size {cell_size} m must be positive"
        )));
    }
    let (dx, dy) = hf.ground_cell_size();
    let sx = cell_size / dx;
    let sy = cell_size / dy;
    let nw = ((hf.width() as f64 / sx).round() as usize).max(1);
    let nh = ((hf.height() as f64 / sy).round() as usize).max(1);
    resample_scaled(hf, nw, nh, sx, sy, cell_size)
}

/// Square metric cells: a geographic grid is resampled to square cells of
/// `cell_size` metres (default: its north–south cell size); a grid whose cells
/// are already square is resampled only when `cell_size` differs from its own.
pub fn to_square_cells(hf: &Heightfield, cell_size: Option<f64>) -> Result<Heightfield> {
    let target = cell_size.unwrap_or_else(|| hf.ground_cell_size().1);
    if hf.has_square_cells() && (target / hf.cell_size() - 1.0).abs() < 1e-9 {
        return Ok(hf.clone());
    }
    resample_to_cell_size(hf, target)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heightfield::{Crs, GeoRef};

    fn ramp(w: usize, h: usize) -> Heightfield {
        let data = (0..w * h)
            .map(|i| (i % w) as f32 * 2.0 + (i / w) as f32 * 3.0)
            .collect();
        Heightfield::new(w, h, data, 10.0).unwrap()
    }

    #[test]
    fn identity_when_same_size() {
        let hf = ramp(17, 9);
        let out = resample_to_size(&hf, 17, 9).unwrap();
        assert_eq!(out.data(), hf.data());
    }

    #[test]
    fn shrinking_averages_blocks_exactly() {
        let hf = ramp(8, 8);
        let out = resample_to_size(&hf, 4, 4).unwrap();
        // The mean of a 2×2 block of a linear ramp is the ramp at the block centre.
        for y in 0..4 {
            for x in 0..4 {
                let want = (2.0 * x as f32 + 0.5) * 2.0 + (2.0 * y as f32 + 0.5) * 3.0;
                assert!((out.get(x, y) - want).abs() < 1e-4);
            }
        }
        assert_eq!(out.cell_size(), 20.0);
    }

    #[test]
    fn enlarging_is_bicubic_and_keeps_linear_ramps_inside() {
        let hf = ramp(16, 16);
        let out = resample_to_size(&hf, 64, 64).unwrap();
        // Away from the clamped border, cubic convolution reproduces linear functions.
        for y in 8..56 {
            for x in 8..56 {
                let sx = (x as f32 + 0.5) / 4.0 - 0.5;
                let sy = (y as f32 + 0.5) / 4.0 - 0.5;
                let want = sx * 2.0 + sy * 3.0;
                assert!((out.get(x, y) - want).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn geographic_grid_becomes_square_and_keeps_extent() {
        let t = [10.0, 1.0 / 1200.0, 0.0, 46.0, 0.0, -1.0 / 1200.0];
        let hf = ramp(1201, 1201).with_georef(Some(GeoRef {
            crs: Some(Crs::from_epsg(4326)),
            transform: t,
            pixel_is_point: false,
            geokeys: None,
        }));
        let sq = to_square_cells(&hf, None).unwrap();
        assert!(sq.has_square_cells(), "{:?}", sq.ground_cell_size());
        assert_eq!(sq.height(), 1201);
        let ratio = 45.5f64.to_radians().cos();
        assert!((sq.width() as f64 / (1201.0 * ratio) - 1.0).abs() < 0.01);
        let g = sq.georef().unwrap();
        let extent_x = g.transform[1] * sq.width() as f64;
        assert!((extent_x - 1201.0 / 1200.0).abs() < g.transform[1]);
        assert_eq!(g.transform[0], 10.0);
        assert_eq!(g.transform[3], 46.0);
    }

    #[test]
    fn voids_survive_resampling() {
        let mut mask = vec![false; 64 * 64];
        for y in 0..32 {
            for x in 0..32 {
                mask[y * 64 + x] = true;
            }
        }
        let hf = ramp(64, 64).with_voids(mask).unwrap();
        let out = resample_to_size(&hf, 32, 32).unwrap();
        assert!(out.is_void(0, 0) && out.is_void(15, 15));
        assert!(!out.is_void(16, 16) && !out.is_void(31, 0));
        assert!(out.get(20, 20).is_finite());
    }
}
