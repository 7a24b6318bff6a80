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

/// A key that orders f32 totally (−0 before +0, as `f32::total_cmp`).
fn sort_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// Stable radix sort by a 32-bit key: one pass scatters the elements into
/// 2048 buckets by the key's top 11 bits, then each bucket, most of them small
/// enough to stay in cache, is sorted by the low 21 bits in two counting
/// passes, buckets in parallel. The grid is read and scattered once where an
/// LSD sort scatters it three or four times (`radsort`'s four byte passes took
/// 1.2–1.5× as long on 4096² here).
fn radix_sort<T: Copy + Default + Send + Sync>(v: Vec<T>, key: impl Fn(T) -> u32 + Sync) -> Vec<T> {
    const TOP: u32 = 21;
    let mut counts = vec![0usize; 1 << (32 - TOP)];
    for &x in &v {
        counts[(key(x) >> TOP) as usize] += 1;
    }
    let mut offset = Vec::with_capacity(counts.len());
    let mut sum = 0;
    for &c in &counts {
        offset.push(sum);
        sum += c;
    }
    let mut out = vec![T::default(); v.len()];
    for &x in &v {
        let b = (key(x) >> TOP) as usize;
        out[offset[b]] = x;
        offset[b] += 1;
    }
    drop(v);
    let mut buckets = Vec::with_capacity(counts.len());
    let mut rest = &mut out[..];
    for &c in &counts {
        let (bucket, tail) = rest.split_at_mut(c);
        buckets.push(bucket);
        rest = tail;
    }
    buckets
        .into_par_iter()
        .for_each_init(Vec::new, |scratch, bucket| {
            sort_low_bits(bucket, scratch, &key)
        });
    out
}

/// Stable sort of a bucket by the key's low 21 bits: two counting passes
/// (bits 0–10 into `scratch`, bits 11–20 back).
fn sort_low_bits<T: Copy + Default>(s: &mut [T], scratch: &mut Vec<T>, key: &impl Fn(T) -> u32) {
    if s.len() < 2 {
        return;
    }
    if s.len() <= 64 {
        s.sort_by_key(|&x| key(x) & 0x1F_FFFF);
        return;
    }
    scratch.clear();
    scratch.resize(s.len(), T::default());
    let mut c0 = [0usize; 2048];
    let mut c1 = [0usize; 1024];
    for &x in s.iter() {
        let k = key(x) as usize;
        c0[k & 2047] += 1;
        c1[(k >> 11) & 1023] += 1;
    }
    let prefix = |c: &mut [usize]| {
        let mut sum = 0;
        for v in c.iter_mut() {
            let n = *v;
            *v = sum;
            sum += n;
        }
    };
    prefix(&mut c0);
    prefix(&mut c1);
    for &x in s.iter() {
        let b = key(x) as usize & 2047;
        scratch[c0[b]] = x;
        c0[b] += 1;
    }
    for &x in scratch.iter() {
        let b = (key(x) as usize >> 11) & 1023;
        s[c1[b]] = x;
        c1[b] += 1;
    }
}

/// The valid cells as (key, index), sorted by elevation with ties in index
/// order (the radix sort is stable and the cells come in index order).
fn valid_sorted(hf: &Heightfield) -> Vec<(u32, u32)> {
    let mut keyed = Vec::with_capacity(hf.len());
    keyed.extend(
        hf.data()
            .iter()
            .enumerate()
            .filter(|(_, v)| !v.is_nan())
            .map(|(i, &v)| (sort_key(v), i as u32)),
    );
    radix_sort(keyed, |(k, _)| k)
}

/// The reference's valid values in ascending order (`f32::total_cmp`).
fn sorted_values(hf: &Heightfield) -> Vec<f32> {
    let mut keys = Vec::with_capacity(hf.len());
    keys.extend(
        hf.data()
            .iter()
            .filter(|v| !v.is_nan())
            .map(|&v| sort_key(v)),
    );
    radix_sort(keys, |k| k)
        .into_iter()
        .map(value_of_key)
        .collect()
}

/// The inverse of [`sort_key`].
fn value_of_key(k: u32) -> f32 {
    f32::from_bits(if k & 0x8000_0000 != 0 {
        k & 0x7FFF_FFFF
    } else {
        !k
    })
}

/// Exact histogram matching of `hf` to `reference` (any size).
pub fn match_histogram(hf: &Heightfield, reference: &Heightfield) -> Result<Heightfield> {
    // The two sorts are independent: one per core.
    let (src, refs) = rayon::join(|| valid_sorted(hf), || sorted_values(reference));
    if src.is_empty() || refs.is_empty() {
        return Err(Error::parameter("retarget needs valid cells in both grids"));
    }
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
    fn radix_sort_is_a_stable_total_order() {
        let vals: Vec<f32> = (0..5000u32)
            .map(|i| match i % 7 {
                0 => -0.0,
                1 => 0.0,
                2 => -(i.wrapping_mul(2_654_435_761) as f32) * 1e-3,
                _ => ((i.wrapping_mul(2_246_822_519) >> 8) % 3000) as f32 * 0.37,
            })
            .collect();
        let keyed: Vec<(u32, u32)> = vals
            .iter()
            .enumerate()
            .map(|(i, &v)| (sort_key(v), i as u32))
            .collect();
        let mut want = keyed.clone();
        want.sort_by_key(|&(k, _)| k);
        assert_eq!(radix_sort(keyed, |(k, _)| k), want);
        for &v in &vals {
            assert_eq!(value_of_key(sort_key(v)).to_bits(), v.to_bits());
        }
        let mut sorted = vals.clone();
        sorted.sort_by(f32::total_cmp);
        let hf = Heightfield::new(vals.len(), 1, vals, 1.0).unwrap();
        let got: Vec<u32> = sorted_values(&hf).iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, sorted.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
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
