//! The CPU inference path for the networks' hot layers, on plain NCHW `f32`
//! slices: convolution as one GEMM per chunk of samples over an unfolded
//! (im2col) input, with StyleGAN2's modulation folded into the unfold (inputs
//! scaled per sample and channel, so all samples share one weight matrix and
//! one GEMM) and demodulation, noise, bias and the activation fused into one
//! pass that writes the output. FIR 2× upsampling is separable and exact.
//!
//! Everything here is deterministic whatever the thread count: work is split
//! by output element, never by a reduction.

use std::cell::RefCell;

use rayon::prelude::*;

/// StyleGAN2's leaky ReLU gain.
pub const LRELU_GAIN: f32 = std::f32::consts::SQRT_2;

/// The activation applied after bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Act {
    None,
    /// Leaky ReLU with slope 0.2, times `gain` (√2 in the generator, 1 in the encoder).
    LeakyRelu {
        gain: f32,
    },
}

impl Act {
    #[inline]
    fn apply(self, v: f32) -> f32 {
        match self {
            Act::None => v,
            Act::LeakyRelu { gain } => {
                if v >= 0.0 {
                    v * gain
                } else {
                    v * (0.2 * gain)
                }
            }
        }
    }
}

/// Shape of a convolution: `cout × cin × k × k` weights, stride, zero padding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvShape {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
}

impl ConvShape {
    pub fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.pad - self.k) / self.stride + 1,
            (w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }
}

/// Per-sample and per-channel terms fused into the convolution.
#[derive(Debug, Clone, Copy, Default)]
pub struct Fused<'a> {
    /// `[n, cin]`: inputs scaled per sample and channel (modulation).
    pub in_scale: Option<&'a [f32]>,
    /// `[n, cout]`: outputs scaled per sample and channel (demodulation).
    pub out_scale: Option<&'a [f32]>,
    /// `[n or 1, oh·ow]` noise and its strength, added after scaling.
    pub noise: Option<(&'a [f32], f32)>,
    /// `[cout]`, added after noise.
    pub bias: Option<&'a [f32]>,
}

thread_local! {
    // Reused unfold and GEMM buffers: fresh allocations of this size cost page
    // faults on every call.
    static SCRATCH: RefCell<(Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// Largest unfolded chunk, in floats (16 MiB): big enough for one GEMM to use
/// every core, small enough to stay near the cache.
const CHUNK_FLOATS: usize = 4 << 20;

/// `x` `[n, cin, h, w]` convolved with `weight` `[cout, cin, k, k]`, with the
/// fused terms and activation; returns `[n, cout, oh, ow]`.
#[allow(clippy::too_many_arguments)]
pub fn conv2d(
    x: &[f32],
    n: usize,
    h: usize,
    w: usize,
    weight: &[f32],
    shape: ConvShape,
    fused: Fused<'_>,
    act: Act,
) -> Vec<f32> {
    let ConvShape { cin, cout, k, .. } = shape;
    debug_assert_eq!(x.len(), n * cin * h * w);
    debug_assert_eq!(weight.len(), cout * cin * k * k);
    let (oh, ow) = shape.out_size(h, w);
    let p = oh * ow;
    let kk = cin * k * k;
    let mut out = vec![0.0f32; n * cout * p];
    if n == 0 || p == 0 {
        return out;
    }
    let per_sample = kk * p;
    let chunk = (CHUNK_FLOATS / per_sample.max(1)).clamp(1, n);
    SCRATCH.with(|s| {
        let (col, dst) = &mut *s.borrow_mut();
        for n0 in (0..n).step_by(chunk) {
            let cn = chunk.min(n - n0);
            let np = cn * p;
            resize(col, kk * np);
            resize(dst, cout * np);
            unfold(x, n0, cn, h, w, shape, fused.in_scale, col);
            // dst[cout, np] = weight[cout, kk] · col[kk, np]
            // SAFETY: the pointers and strides describe the three buffers,
            // sized above; dst does not alias the inputs.
            unsafe {
                gemm::gemm(
                    cout,
                    np,
                    kk,
                    dst.as_mut_ptr(),
                    1,
                    np as isize,
                    false,
                    weight.as_ptr(),
                    1,
                    kk as isize,
                    col.as_ptr(),
                    1,
                    np as isize,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    parallelism(cout * np * kk),
                );
            }
            let dst = &dst[..cout * np];
            out[n0 * cout * p..(n0 + cn) * cout * p]
                .par_chunks_mut(p)
                .enumerate()
                .for_each(|(row, o)| {
                    let (s, c) = (row / cout, row % cout);
                    let sample = n0 + s;
                    let src = &dst[c * np + s * p..c * np + (s + 1) * p];
                    let scale = fused.out_scale.map_or(1.0, |d| d[sample * cout + c]);
                    let bias = fused.bias.map_or(0.0, |b| b[c]);
                    match fused.noise {
                        Some((noise, strength)) => {
                            let nz = if noise.len() == p {
                                noise
                            } else {
                                &noise[sample * p..(sample + 1) * p]
                            };
                            for ((o, &v), &z) in o.iter_mut().zip(src).zip(nz) {
                                *o = act.apply(v * scale + z * strength + bias);
                            }
                        }
                        None => {
                            for (o, &v) in o.iter_mut().zip(src) {
                                *o = act.apply(v * scale + bias);
                            }
                        }
                    }
                });
        }
    });
    out
}

fn resize(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

fn parallelism(flops: usize) -> gemm::Parallelism {
    let threads = rayon::current_num_threads();
    if threads > 1 && flops >= 1 << 18 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    }
}

/// Unfolds samples `n0..n0 + cn` of `x` into `col[cin·k·k, cn·p]` (im2col),
/// scaling channel `c` of sample `s` by `in_scale[s, c]`.
#[allow(clippy::too_many_arguments)]
fn unfold(
    x: &[f32],
    n0: usize,
    cn: usize,
    h: usize,
    w: usize,
    shape: ConvShape,
    in_scale: Option<&[f32]>,
    col: &mut [f32],
) {
    let ConvShape {
        cin,
        k,
        stride,
        pad,
        ..
    } = shape;
    let (oh, ow) = shape.out_size(h, w);
    let p = oh * ow;
    let np = cn * p;
    col[..cin * k * k * np]
        .par_chunks_mut(np)
        .enumerate()
        .for_each(|(r, row)| {
            let (c, ky, kx) = (r / (k * k), (r / k) % k, r % k);
            for s in 0..cn {
                let sample = n0 + s;
                let scale = in_scale.map_or(1.0, |sc| sc[sample * cin + c]);
                let plane = &x[(sample * cin + c) * h * w..(sample * cin + c + 1) * h * w];
                let dst = &mut row[s * p..(s + 1) * p];
                for oy in 0..oh {
                    let d = &mut dst[oy * ow..(oy + 1) * ow];
                    let iy = (oy * stride + ky) as isize - pad as isize;
                    if iy < 0 || iy >= h as isize {
                        d.fill(0.0);
                        continue;
                    }
                    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                    if stride == 1 {
                        // ix = ox + kx - pad: a shifted copy with zero borders.
                        let shift = kx as isize - pad as isize;
                        let lo = (-shift).clamp(0, ow as isize) as usize;
                        let hi = (w as isize - shift).clamp(lo as isize, ow as isize) as usize;
                        d[..lo].fill(0.0);
                        d[hi..].fill(0.0);
                        let s0 = (lo as isize + shift) as usize;
                        for (o, &v) in d[lo..hi].iter_mut().zip(&src[s0..s0 + (hi - lo)]) {
                            *o = v * scale;
                        }
                    } else {
                        for (ox, o) in d.iter_mut().enumerate() {
                            let ix = (ox * stride + kx) as isize - pad as isize;
                            *o = if ix < 0 || ix >= w as isize {
                                0.0
                            } else {
                                src[ix as usize] * scale
                            };
                        }
                    }
                }
            }
        });
}

/// StyleGAN2's 2× upsampling of every plane of `x` (`planes` planes of
/// `h × w`): zero insertion, then the FIR filter [1, 3, 3, 1] with gain 4,
/// which per axis is `out[2m] = ¾·x[m] + ¼·x[m−1]`,
/// `out[2m+1] = ¾·x[m] + ¼·x[m+1]`, with zeros outside.
pub fn upsample2x(x: &[f32], planes: usize, h: usize, w: usize) -> Vec<f32> {
    let (oh, ow) = (2 * h, 2 * w);
    let mut out = vec![0.0f32; planes * oh * ow];
    out.par_chunks_mut(oh * ow)
        .zip(x.par_chunks(h * w))
        .for_each(|(o, src)| {
            // Rows first (along x), into the even output rows, then columns.
            let mut tmp = vec![0.0f32; h * ow];
            for y in 0..h {
                up_line(&src[y * w..(y + 1) * w], &mut tmp[y * ow..(y + 1) * ow]);
            }
            let mut colbuf = vec![0.0f32; h];
            let mut outcol = vec![0.0f32; oh];
            for x in 0..ow {
                for y in 0..h {
                    colbuf[y] = tmp[y * ow + x];
                }
                up_line(&colbuf, &mut outcol);
                for y in 0..oh {
                    o[y * ow + x] = outcol[y];
                }
            }
        });
    out
}

fn up_line(src: &[f32], dst: &mut [f32]) {
    let n = src.len();
    for m in 0..n {
        let prev = if m > 0 { src[m - 1] } else { 0.0 };
        let next = if m + 1 < n { src[m + 1] } else { 0.0 };
        dst[2 * m] = 0.75 * src[m] + 0.25 * prev;
        dst[2 * m + 1] = 0.75 * src[m] + 0.25 * next;
    }
}

/// `y[n, out] = x[n, in] · weight[out, in]ᵀ + bias`, then the activation.
pub fn linear(x: &[f32], n: usize, weight: &[f32], bias: &[f32], act: Act) -> Vec<f32> {
    let out_dim = bias.len();
    let in_dim = weight.len() / out_dim.max(1);
    let mut y = vec![0.0f32; n * out_dim];
    // SAFETY: y is [n, out], x is [n, in], weight is [out, in] (read transposed).
    unsafe {
        gemm::gemm(
            n,
            out_dim,
            in_dim,
            y.as_mut_ptr(),
            1,
            out_dim as isize,
            false,
            x.as_ptr(),
            1,
            in_dim as isize,
            weight.as_ptr(),
            in_dim as isize,
            1,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
    for row in y.chunks_mut(out_dim.max(1)) {
        for (v, &b) in row.iter_mut().zip(bias) {
            *v = act.apply(*v + b);
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct convolution, for checking the unfold + GEMM path.
    fn direct(x: &[f32], n: usize, h: usize, w: usize, wt: &[f32], s: ConvShape) -> Vec<f32> {
        let (oh, ow) = s.out_size(h, w);
        let mut out = vec![0.0; n * s.cout * oh * ow];
        for b in 0..n {
            for o in 0..s.cout {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut acc = 0.0f64;
                        for c in 0..s.cin {
                            for ky in 0..s.k {
                                for kx in 0..s.k {
                                    let iy = (oy * s.stride + ky) as isize - s.pad as isize;
                                    let ix = (ox * s.stride + kx) as isize - s.pad as isize;
                                    if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                        continue;
                                    }
                                    let xv =
                                        x[((b * s.cin + c) * h + iy as usize) * w + ix as usize];
                                    let wv = wt[((o * s.cin + c) * s.k + ky) * s.k + kx];
                                    acc += (xv * wv) as f64;
                                }
                            }
                        }
                        out[((b * s.cout + o) * oh + oy) * ow + ox] = acc as f32;
                    }
                }
            }
        }
        out
    }

    fn pseudo(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn conv_matches_direct_for_strides_and_kernels() {
        for &(k, stride, pad, h, w) in &[
            (3, 1, 1, 7, 5),
            (3, 2, 1, 8, 8),
            (1, 2, 0, 8, 6),
            (1, 1, 0, 4, 4),
            (3, 1, 1, 1, 1),
        ] {
            let s = ConvShape {
                cin: 3,
                cout: 5,
                k,
                stride,
                pad,
            };
            let n = 2;
            let x = pseudo(n * 3 * h * w, 1);
            let wt = pseudo(5 * 3 * k * k, 2);
            let got = conv2d(&x, n, h, w, &wt, s, Fused::default(), Act::None);
            let want = direct(&x, n, h, w, &wt, s);
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-5, "k{k} s{stride}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn fused_terms_are_applied_in_order() {
        let s = ConvShape {
            cin: 2,
            cout: 2,
            k: 1,
            stride: 1,
            pad: 0,
        };
        // Identity weights: out = act((x · in_scale) · out_scale + noise · str + bias).
        let x = vec![1.0, -2.0, 3.0, -4.0]; // n=1, cin=2, 1×2
        let wt = vec![1.0, 0.0, 0.0, 1.0];
        let fused = Fused {
            in_scale: Some(&[2.0, 0.5]),
            out_scale: Some(&[1.0, 3.0]),
            noise: Some((&[1.0, -1.0], 0.5)),
            bias: Some(&[0.25, 0.0]),
        };
        let got = conv2d(&x, 1, 1, 2, &wt, s, fused, Act::LeakyRelu { gain: 1.0 });
        let want = [
            2.0 + 0.5 + 0.25,
            0.2 * (-4.0 - 0.5 + 0.25),
            1.5 * 3.0 + 0.5,
            0.2 * (-6.0 - 0.5),
        ];
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn upsample_matches_zero_insertion_and_fir() {
        let (h, w) = (3, 4);
        let x = pseudo(h * w, 3);
        let got = upsample2x(&x, 1, h, w);
        // Zero insertion, pad (2, 1), 4×4 FIR outer([1,3,3,1])/64 · 4.
        let f = [1.0f32, 3.0, 3.0, 1.0];
        let (oh, ow) = (2 * h, 2 * w);
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = 0.0;
                for ty in 0..4 {
                    for tx in 0..4 {
                        // upsampled (zero-inserted) coordinates
                        let uy = oy as isize + ty as isize - 2;
                        let ux = ox as isize + tx as isize - 2;
                        if uy < 0 || ux < 0 || uy % 2 != 0 || ux % 2 != 0 {
                            continue;
                        }
                        let (iy, ix) = ((uy / 2) as usize, (ux / 2) as usize);
                        if iy >= h || ix >= w {
                            continue;
                        }
                        acc += x[iy * w + ix] * f[ty] * f[tx] / 64.0 * 4.0;
                    }
                }
                let g = got[oy * ow + ox];
                assert!((g - acc).abs() < 1e-6, "({oy},{ox}): {g} vs {acc}");
            }
        }
    }

    #[test]
    fn linear_matches_definition() {
        let x = [1.0, 2.0, -1.0, 0.5];
        let wt = [1.0, 0.0, 2.0, 1.0, 1.0, 1.0]; // [3, 2]
        let b = [0.0, 1.0, -1.0];
        let y = linear(&x, 2, &wt, &b, Act::None);
        assert_eq!(y, vec![1.0, 5.0, 2.0, -1.0, -0.5, -1.5]);
    }
}
