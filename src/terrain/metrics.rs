//! Realism metrics of a heightfield: the drainage measure (volume removed by
//! complete breaching, and added by filling), the slope distribution, and the
//! radially averaged power spectrum with its log-log slope.

use rustfft::FftPlanner;
use rustfft::num_complex::Complex;
use serde::Serialize;

use super::fill::fill_voids;
use super::hydrology::{breach_depressions, fill_depressions};
use crate::error::Result;
use crate::heightfield::Heightfield;

/// The metrics, with units in their names.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    pub width: usize,
    pub height: usize,
    pub cell_size_m: f64,
    pub relief_m: f64,
    pub breach_volume_m3: f64,
    pub breach_volume_m3_per_km2: f64,
    pub breach_cells: usize,
    pub fill_volume_m3: f64,
    pub fill_volume_m3_per_km2: f64,
    pub slope_mean_deg: f64,
    /// Share of cells per whole degree of slope, 0..90.
    pub slope_histogram_per_deg: Vec<f64>,
    /// Log-log slope of the radially averaged power spectrum.
    pub spectrum_slope: f64,
}

/// Slope of every valid cell in degrees (Horn's 3×3 gradient, ground cell sizes).
pub fn slopes_deg(hf: &Heightfield) -> Vec<f64> {
    let (w, h) = (hf.width(), hf.height());
    let (dx, dy) = hf.ground_cell_size();
    let at = |x: isize, y: isize| {
        hf.get(
            x.clamp(0, w as isize - 1) as usize,
            y.clamp(0, h as isize - 1) as usize,
        ) as f64
    };
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h as isize {
        for x in 0..w as isize {
            if hf.get(x as usize, y as usize).is_nan() {
                continue;
            }
            let v = super::maps::window(&at, x, y);
            if v.iter().any(|v| v.is_nan()) {
                continue;
            }
            let (gx, gy) = super::maps::horn(&v, dx, dy);
            out.push(gx.hypot(gy).atan().to_degrees());
        }
    }
    out
}

/// Curvature of every interior valid cell in 1/km: the Laplacian of the
/// heights (five-point, ground cell sizes), positive where the surface is
/// concave up (valley floors), negative on ridges. Its tails show features
/// sharper than real terrain has, such as notches one cell wide, that the
/// slope distribution and the spectrum barely register.
pub fn curvatures_per_km(hf: &Heightfield) -> Vec<f64> {
    let (w, h) = (hf.width(), hf.height());
    let (dx, dy) = hf.ground_cell_size();
    let mut out = Vec::with_capacity(w.saturating_sub(2) * h.saturating_sub(2));
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let at = |x: usize, y: usize| hf.get(x, y) as f64;
            let (c, l, r, u, d) = (
                at(x, y),
                at(x - 1, y),
                at(x + 1, y),
                at(x, y - 1),
                at(x, y + 1),
            );
            let lap = (l + r - 2.0 * c) / (dx * dx) + (u + d - 2.0 * c) / (dy * dy);
            if lap.is_finite() {
                out.push(lap * 1000.0);
            }
        }
    }
    out
}

/// Log-log slope of the radially averaged power spectrum (mean removed, Hann
/// window), over the frequencies from 1 cycle per grid to the Nyquist limit.
pub fn spectrum_slope(hf: &Heightfield) -> Result<f64> {
    let mut g = hf.clone();
    fill_voids(&mut g)?;
    let (w, h) = (g.width(), g.height());
    let mean = g.data().iter().map(|&v| v as f64).sum::<f64>() / g.len() as f64;
    let hann = |i: usize, n: usize| {
        0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / (n as f64 - 1.0).max(1.0)).cos()
    };
    let mut buf: Vec<Complex<f64>> = (0..w * h)
        .map(|i| {
            Complex::new(
                (g.data()[i] as f64 - mean) * hann(i % w, w) * hann(i / w, h),
                0.0,
            )
        })
        .collect();
    let mut planner = FftPlanner::new();
    let fw = planner.plan_fft_forward(w);
    for row in buf.chunks_mut(w) {
        fw.process(row);
    }
    let fh = planner.plan_fft_forward(h);
    let mut col = vec![Complex::new(0.0, 0.0); h];
    for x in 0..w {
        for y in 0..h {
            col[y] = buf[y * w + x];
        }
        fh.process(&mut col);
        for y in 0..h {
            buf[y * w + x] = col[y];
        }
    }
    // Radial bins in cycles per cell, width 1 / min(w, h).
    let n = w.min(h);
    let mut sum = vec![0.0f64; n / 2 + 1];
    let mut cnt = vec![0usize; n / 2 + 1];
    for y in 0..h {
        let fy = if y <= h / 2 {
            y as f64
        } else {
            y as f64 - h as f64
        } / h as f64;
        for x in 0..w {
            let fx = if x <= w / 2 {
                x as f64
            } else {
                x as f64 - w as f64
            } / w as f64;
            let k = ((fx * fx + fy * fy).sqrt() * n as f64).round() as usize;
            if k >= 1 && k <= n / 2 {
                sum[k] += buf[y * w + x].norm_sqr();
                cnt[k] += 1;
            }
        }
    }
    let pts: Vec<(f64, f64)> = (1..=n / 2)
        .filter(|&k| cnt[k] > 0 && sum[k] > 0.0)
        .map(|k| ((k as f64 / n as f64).ln(), (sum[k] / cnt[k] as f64).ln()))
        .collect();
    let m = pts.len() as f64;
    if m < 2.0 {
        return Ok(f64::NAN);
    }
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / m, sy / m);
    let (num, den) = pts.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx).powi(2))
    });
    Ok(num / den)
}

/// All metrics of a heightfield.
pub fn metrics(hf: &Heightfield) -> Result<Metrics> {
    let (_, breach) = breach_depressions(hf);
    let (_, fill) = fill_depressions(hf);
    let slopes = slopes_deg(hf);
    let mut hist = vec![0.0f64; 90];
    for s in &slopes {
        hist[(s.floor() as usize).min(89)] += 1.0;
    }
    let n = slopes.len().max(1) as f64;
    hist.iter_mut().for_each(|v| *v /= n);
    let st = hf.stats();
    Ok(Metrics {
        width: hf.width(),
        height: hf.height(),
        cell_size_m: hf.ground_cell_size().1,
        relief_m: (st.max - st.min) as f64,
        breach_volume_m3: breach.volume_m3,
        breach_volume_m3_per_km2: breach.volume_m3_per_km2,
        breach_cells: breach.cells,
        fill_volume_m3: fill.volume_m3,
        fill_volume_m3_per_km2: fill.volume_m3_per_km2,
        slope_mean_deg: slopes.iter().sum::<f64>() / n,
        slope_histogram_per_deg: hist,
        spectrum_slope: spectrum_slope(hf)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_has_its_known_slope_and_no_depressions() {
        // Rises 1 m per 1 m cell eastwards: 45°.
        let hf =
            Heightfield::new(20, 10, (0..200).map(|i| (i % 20) as f32).collect(), 1.0).unwrap();
        let m = metrics(&hf).unwrap();
        assert!(m.breach_volume_m3 == 0.0 && m.fill_volume_m3 == 0.0);
        let interior: Vec<f64> = slopes_deg(&hf);
        assert!(
            interior
                .iter()
                .filter(|s| (**s - 45.0).abs() < 1e-9)
                .count()
                >= 8 * 18
        );
    }

    #[test]
    fn curvature_is_the_laplacian_in_per_km() {
        // z = x² on 10 m cells: ∇²z = 2 per metre everywhere, 2000 per km;
        // a bowl z = x² + y² has twice that.
        let (n, c) = (8, 10.0);
        let field = |f: &dyn Fn(f64, f64) -> f64| {
            let data = (0..n * n)
                .map(|i| f((i % n) as f64 * c, (i / n) as f64 * c) as f32)
                .collect();
            Heightfield::new(n, n, data, c).unwrap()
        };
        let k = curvatures_per_km(&field(&|x, _| x * x));
        assert_eq!(k.len(), (n - 2) * (n - 2));
        assert!(k.iter().all(|v| (v - 2000.0).abs() < 1e-6), "{k:?}");
        let k = curvatures_per_km(&field(&|x, y| x * x + y * y));
        assert!(k.iter().all(|v| (v - 4000.0).abs() < 1e-6));
        // A plane has none; a ridge line is negative on its crest.
        assert!(
            curvatures_per_km(&field(&|x, y| 3.0 * x - y))
                .iter()
                .all(|v| v.abs() < 1e-9)
        );
        let ridge = curvatures_per_km(&field(&|x, _| -(x - 40.0).abs()));
        assert!(ridge.iter().any(|&v| v < -1.0) && ridge.iter().all(|&v| v <= 1e-9));
    }

    #[test]
    fn spectrum_slope_of_brownian_like_terrain_is_steep() {
        // Sum of sines with amplitude ∝ 1/f: power ∝ f^-2 (and the window).
        let n = 128;
        let data = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64, (i / n) as f64);
                (1..32)
                    .map(|k| {
                        let f = k as f64 / n as f64;
                        ((2.0 * std::f64::consts::PI * f * (x + 0.7 * y)) + k as f64).sin()
                            / k as f64
                            + ((2.0 * std::f64::consts::PI * f * (y - 0.3 * x)) + 2.0 * k as f64)
                                .cos()
                                / k as f64
                    })
                    .sum::<f64>() as f32
            })
            .collect();
        let hf = Heightfield::new(n, n, data, 1.0).unwrap();
        let s = spectrum_slope(&hf).unwrap();
        assert!(s < -1.5, "{s}");
    }
}
