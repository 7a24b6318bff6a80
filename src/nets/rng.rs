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

#[cfg(test)]
mod tests {
    use super::*;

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
