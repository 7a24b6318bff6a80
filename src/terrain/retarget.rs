//! Retargeting: give a heightfield the elevation distribution of a reference.
//!
//! - [`match_histogram`]: exact CDF matching. Cells are ranked by elevation
//!   (ties broken by position, so the result is deterministic) and the k-th
//!   ranked cell takes the reference's value at the same quantile. When both
//!   grids have as many cells, the output is a permutation of the reference's
//!   values: its histogram *equals* the reference's.
//! - [`match_mean_range`]: only mean and range: an affine map of the heights.
//!
//! Voids are left void and take no part in either distribution.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

/// A key that orders f32 totally (−0 before +0, NaN last) and ties by index.
fn sort_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

fn valid_sorted(hf: &Heightfield) -> Vec<(u32, u32)> {
    let mut keyed: Vec<(u32, u32)> = hf
        .data()
        .par_iter()
        .enumerate()
        .filter(|(_, v)| !v.is_nan())
        .map(|(i, &v)| (sort_key(v), i as u32))
        .collect();
    keyed.par_sort_unstable();
    keyed
}

/// Exact histogram matching of `hf` to `reference` (any size).
pub fn match_histogram(hf: &Heightfield, reference: &Heightfield) -> Result<Heightfield> {
    let src = valid_sorted(hf);
    let mut refs: Vec<f32> = reference
        .data()
        .par_iter()
        .copied()
        .filter(|v| !v.is_nan())
        .collect();
    if src.is_empty() || refs.is_empty() {
        return Err(Error::parameter("retarget needs valid cells in both grids"));
    }
    refs.par_sort_unstable_by_key(|&v| sort_key(v));
    let (n, m) = (src.len(), refs.len());
    let mut out = hf.clone();
    let data = out.data_mut();
    if n == m {
        for (k, &(_, i)) in src.iter().enumerate() {
            data[i as usize] = refs[k];
        }
    } else {
        // The reference's quantile function at the cell's mid-rank.
        for (k, &(_, i)) in src.iter().enumerate() {
            let q = (k as f64 + 0.5) / n as f64 * m as f64 - 0.5;
            let lo = q.floor().clamp(0.0, (m - 1) as f64);
            let hi = (lo + 1.0).min((m - 1) as f64);
            let t = (q - lo).clamp(0.0, 1.0) as f32;
            data[i as usize] = refs[lo as usize] * (1.0 - t) + refs[hi as usize] * t;
        }
    }
    Ok(out)
}

/// Affine retargeting: the output has the reference's mean and range.
pub fn match_mean_range(hf: &Heightfield, reference: &Heightfield) -> Result<Heightfield> {
    let (s, r) = (hf.stats(), reference.stats());
    if s.valid == 0 || r.valid == 0 {
        return Err(Error::parameter("retarget needs valid cells in both grids"));
    }
    let (rs, rr) = ((s.max - s.min) as f64, (r.max - r.min) as f64);
    let k = if rs > 0.0 { rr / rs } else { 0.0 };
    let mut out = hf.clone();
    out.data_mut().par_iter_mut().for_each(|v| {
        if !v.is_nan() {
            *v = ((*v as f64 - s.mean) * k + r.mean) as f32;
        }
    });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Heightfield {
        Heightfield::new(w, h, (0..w * h).map(|i| f(i % w, i / w)).collect(), 1.0).unwrap()
    }

    #[test]
    fn equal_sizes_give_exactly_the_reference_histogram() {
        let a = grid(37, 23, |x, y| {
            ((x * 7 + y * 13) % 17) as f32 + (x as f32 * 0.1).sin()
        });
        let b = grid(23, 37, |x, y| {
            (x as f32 - 11.0).powi(2) * 3.0 + y as f32 * 100.0
        });
        let out = match_histogram(&a, &b).unwrap();
        let mut got: Vec<u32> = out.data().iter().map(|v| v.to_bits()).collect();
        let mut want: Vec<u32> = b.data().iter().map(|v| v.to_bits()).collect();
        got.sort_unstable();
        want.sort_unstable();
        assert_eq!(got, want);
        // The order of cells is kept: a higher input cell never gets a lower value.
        for i in 0..a.len() {
            for j in 0..a.len() {
                if a.data()[i] < a.data()[j] {
                    assert!(out.data()[i] <= out.data()[j]);
                }
            }
        }
    }

    #[test]
    fn other_sizes_follow_the_quantiles_and_voids_stay() {
        let a = grid(100, 1, |x, _| x as f32)
            .with_voids((0..100).map(|i| i == 5).collect())
            .unwrap();
        let b = grid(10, 1, |x, _| 1000.0 + x as f32 * 10.0);
        let out = match_histogram(&a, &b).unwrap();
        assert!(out.data()[5].is_nan() && out.is_void(5, 0));
        let s = out.stats();
        assert!(s.min >= 1000.0 && s.max <= 1090.0);
        assert!((s.mean - 1045.0).abs() < 1.0, "{}", s.mean);
    }

    #[test]
    fn mean_and_range_mode() {
        let a = grid(10, 10, |x, y| (x * y) as f32);
        let b = grid(5, 5, |x, y| 500.0 + (x + y) as f32 * 2.0);
        let out = match_mean_range(&a, &b).unwrap();
        let (so, sb) = (out.stats(), b.stats());
        assert!((so.mean - sb.mean).abs() < 1e-3);
        assert!(((so.max - so.min) - (sb.max - sb.min)).abs() < 1e-3);
    }
}
