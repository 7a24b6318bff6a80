//! Deterministic Gaussian numbers for latents and noise: SplitMix64 streams
//! keyed by an explicit seed and a stream index, Box–Muller in f64. The same
//! seed gives the same numbers on every run and thread count.

/// SplitMix64 (Steele, Lea and Flood 2014).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64, stream: u64) -> Self {
        SplitMix64(seed ^ stream.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED03))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    fn unit(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 / (1u64 << 53) as f64
    }
}

/// `len` standard normal numbers from stream `stream` of `seed`.
pub fn normal_vec(seed: u64, stream: u64, len: usize) -> Vec<f32> {
    let mut r = SplitMix64::new(seed, stream);
    let mut out = Vec::with_capacity(len + 1);
    while out.len() < len {
        let (u1, u2) = (r.unit(), r.unit());
        let rad = (-2.0 * u1.ln()).sqrt();
        let t = std::f64::consts::TAU * u2;
        out.push((rad * t.cos()) as f32);
        out.push((rad * t.sin()) as f32);
    }
    out.truncate(len);
    out
}

/// One standard normal number of an unbounded field: cell `(x, y)` of
/// stream `stream` of `seed`, the same whatever window of the field asks for
/// it (a counter-based draw: the cell's key hashed, then Box–Muller).
pub fn normal_at(seed: u64, stream: u64, x: u64, y: u64) -> f32 {
    let key = x.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ y.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    let mut r = SplitMix64::new(seed ^ SplitMix64::new(key, stream).next_u64(), stream);
    let (u1, u2) = (r.unit(), r.unit());
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// The `r`×`r` window (row-major) of stream `stream` of `seed`'s field that
/// a patch `(x, y)` half-patches from the field's origin sees at a layer of
/// resolution `r`: it starts at cell `(x·r/2, y·r/2)`, so patches that
/// overlap by half see the same numbers where they overlap.
pub fn field_window(seed: u64, stream: u64, x: u64, y: u64, r: usize) -> Vec<f32> {
    let (x0, y0) = (x * r as u64 / 2, y * r as u64 / 2);
    (0..r as u64)
        .flat_map(|j| (0..r as u64).map(move |i| normal_at(seed, stream, x0 + i, y0 + j)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_normals_are_standard_and_depend_on_the_cell_only() {
        let cells: Vec<f32> = (0..300u64)
            .flat_map(|y| (0..300u64).map(move |x| normal_at(3, 1, x, y)))
            .collect();
        let n = cells.len() as f64;
        let mean = cells.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = cells
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "{mean} {var}"
        );
        // Neighbouring cells are uncorrelated.
        let lag: f64 = (0..300 * 299)
            .map(|i| cells[i] as f64 * cells[i + 300] as f64)
            .sum::<f64>()
            / (300.0 * 299.0);
        assert!(lag.abs() < 0.01, "{lag}");
        assert_eq!(normal_at(3, 1, 17, 40), cells[40 * 300 + 17]);
        assert_ne!(normal_at(3, 1, 17, 40), normal_at(3, 2, 17, 40));
        assert_ne!(normal_at(3, 1, 17, 40), normal_at(4, 1, 17, 40));
        assert_ne!(normal_at(3, 1, 17, 40), normal_at(3, 1, 40, 17));
    }

    #[test]
    fn field_windows_of_overlapping_patches_agree_where_they_overlap() {
        let r = 16;
        let w = |x, y| field_window(9, 2, x, y, r);
        let (a, right, below, far) = (w(3, 5), w(4, 5), w(3, 6), w(5, 5));
        for j in 0..r {
            for i in 0..r / 2 {
                assert_eq!(a[j * r + r / 2 + i], right[j * r + i]);
            }
        }
        for j in 0..r / 2 {
            for i in 0..r {
                assert_eq!(a[(j + r / 2) * r + i], below[j * r + i]);
            }
        }
        // A patch that does not overlap sees other numbers everywhere.
        assert!(a.iter().zip(&far).all(|(p, q)| p != q));
    }

    #[test]
    fn normals_are_standard_and_reproducible() {
        let a = normal_vec(7, 0, 100_000);
        assert_eq!(a, normal_vec(7, 0, 100_000));
        assert_ne!(a[..8], normal_vec(7, 1, 8)[..]);
        assert_ne!(a[..8], normal_vec(8, 0, 8)[..]);
        let mean = a.iter().map(|&v| v as f64).sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / a.len() as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
    }
}
