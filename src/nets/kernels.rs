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
    /// `[n, cout, oh, ow]` added after bias, then everything times the
    /// factor (a residual connection: `(conv + skip) · post`).
    pub residual: Option<(&'a [f32], f32)>,
}

thread_local! {
    // Reused unfold and GEMM buffers, one pair per thread: fresh allocations
    // of this size cost page faults on every call.
    static SCRATCH: RefCell<(Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// Target size of one unfolded tile, in floats (512 KiB): it stays in the
/// core's L2 cache between the unfold that writes it and the GEMM that reads it.
const TILE_FLOATS: usize = 128 << 10;

/// Multiply-adds below which a convolution is not split across threads.
const SEQUENTIAL_FLOPS: usize = 1 << 19;

/// A raw pointer to the output that tiles write disjoint parts of.
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
// SAFETY: every tile writes a disjoint set of output elements.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    // A method, so closures capture the whole (Sync) wrapper, not the field.
    fn at(self, offset: usize) -> *mut f32 {
        // SAFETY: callers pass offsets inside the allocation.
        unsafe { self.0.add(offset) }
    }
}

/// `x` `[n, cin, h, w]` convolved with `weight` `[cout, cin, k, k]`, with the
/// fused terms and activation; returns `[n, cout, oh, ow]`.
///
/// The output is cut into tiles of whole output rows of one sample, sized so
/// that a tile's unfolded input fits in L2; each thread unfolds, multiplies
/// and finishes its tiles on its own. With fewer tiles than threads, the
/// GEMM of each tile is itself parallel.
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
    let rows = (TILE_FLOATS / (kk * ow).max(1)).clamp(1, oh);
    let row_tiles = oh.div_ceil(rows);
    let tiles = n * row_tiles;
    let threads = rayon::current_num_threads();
    let inner = if tiles < threads && n * cout * kk * p >= SEQUENTIAL_FLOPS {
        parallelism(cout * kk * rows * ow)
    } else {
        gemm::Parallelism::None
    };
    let outp = OutPtr(out.as_mut_ptr());
    let run = |t: usize| {
        let (sample, rt) = (t / row_tiles, t % row_tiles);
        let oy0 = rt * rows;
        let oy1 = (oy0 + rows).min(oh);
        let tp = (oy1 - oy0) * ow;
        SCRATCH.with(|s| {
            let (col, dst) = &mut *s.borrow_mut();
            resize(col, kk * tp);
            resize(dst, cout * tp);
            unfold(
                x,
                sample,
                oy0,
                oy1,
                h,
                w,
                shape,
                fused.in_scale,
                &mut col[..kk * tp],
            );
            // dst[cout, tp] = weight[cout, kk] · col[kk, tp]
            // SAFETY: the pointers and strides describe the three buffers,
            // sized above; dst does not alias the inputs.
            unsafe {
                gemm::gemm(
                    cout,
                    tp,
                    kk,
                    dst.as_mut_ptr(),
                    1,
                    tp as isize,
                    false,
                    weight.as_ptr(),
                    1,
                    kk as isize,
                    col.as_ptr(),
                    1,
                    tp as isize,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    inner,
                );
            }
            for c in 0..cout {
                let src = &dst[c * tp..(c + 1) * tp];
                let at = (sample * cout + c) * p + oy0 * ow;
                // SAFETY: output rows oy0..oy1 of (sample, c) belong to this
                // tile alone, and lie inside `out`.
                let o = unsafe { std::slice::from_raw_parts_mut(outp.at(at), tp) };
                let scale = fused.out_scale.map_or(1.0, |d| d[sample * cout + c]);
                let bias = fused.bias.map_or(0.0, |b| b[c]);
                let res = fused.residual.map(|(r, post)| (&r[at..at + tp], post));
                let noise = fused.noise.map(|(nz, strength)| {
                    let base = if nz.len() == p { 0 } else { sample * p };
                    (&nz[base + oy0 * ow..base + oy0 * ow + tp], strength)
                });
                finish(o, src, scale, bias, noise, res, act);
            }
        });
    };
    // Small convolutions run on the calling thread: handing them to the
    // pool costs more than they take.
    if tiles == 1 || n * cout * kk * p < SEQUENTIAL_FLOPS {
        (0..tiles).for_each(run);
    } else {
        (0..tiles).into_par_iter().for_each(run);
    }
    out
}

/// `o = act(((v · scale + noise · strength + bias) + residual) · post)`.
#[inline]
fn finish(
    o: &mut [f32],
    src: &[f32],
    scale: f32,
    bias: f32,
    noise: Option<(&[f32], f32)>,
    res: Option<(&[f32], f32)>,
    act: Act,
) {
    match (noise, res) {
        (None, None) => {
            for (o, &v) in o.iter_mut().zip(src) {
                *o = act.apply(v * scale + bias);
            }
        }
        (Some((nz, st)), None) => {
            for ((o, &v), &z) in o.iter_mut().zip(src).zip(nz) {
                *o = act.apply(v * scale + z * st + bias);
            }
        }
        (None, Some((r, post))) => {
            for ((o, &v), &rv) in o.iter_mut().zip(src).zip(r) {
                *o = act.apply((v * scale + bias + rv) * post);
            }
        }
        (Some((nz, st)), Some((r, post))) => {
            for (((o, &v), &z), &rv) in o.iter_mut().zip(src).zip(nz).zip(r) {
                *o = act.apply((v * scale + z * st + bias + rv) * post);
            }
        }
    }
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

/// Unfolds output rows `oy0..oy1` of sample `sample` of `x` into
/// `col[cin·k·k, (oy1 − oy0)·ow]` (im2col), scaling channel `c` by
/// `in_scale[sample, c]`.
///
/// Every copy is contiguous: for stride s, each input row is first split into
/// its s phases (`phase[p][j] = row[j·s + p]`), and input column
/// `ox·s + kx − pad` is then `phase[p][ox + q]` with `kx − pad = q·s + p`.
#[allow(clippy::too_many_arguments)]
fn unfold(
    x: &[f32],
    sample: usize,
    oy0: usize,
    oy1: usize,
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
    let (_, ow) = shape.out_size(h, w);
    let tp = (oy1 - oy0) * ow;
    let plen = w.div_ceil(stride);
    let mut phases = vec![0.0f32; stride * plen];
    for c in 0..cin {
        let scale = in_scale.map_or(1.0, |sc| sc[sample * cin + c]);
        let plane = &x[(sample * cin + c) * h * w..(sample * cin + c + 1) * h * w];
        for ky in 0..k {
            let base = (c * k + ky) * k;
            for (i, oy) in (oy0..oy1).enumerate() {
                let iy = (oy * stride + ky) as isize - pad as isize;
                if iy < 0 || iy >= h as isize {
                    for kx in 0..k {
                        col[(base + kx) * tp + i * ow..(base + kx) * tp + (i + 1) * ow].fill(0.0);
                    }
                    continue;
                }
                let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                // The row's phases, scaled.
                let row: &[f32] = if stride == 1 && scale == 1.0 {
                    src
                } else if stride == 1 {
                    for (o, &v) in phases.iter_mut().zip(src) {
                        *o = v * scale;
                    }
                    &phases
                } else {
                    for (j, chunk) in src.chunks(stride).enumerate() {
                        for (p, &v) in chunk.iter().enumerate() {
                            phases[p * plen + j] = v * scale;
                        }
                    }
                    &phases
                };
                for kx in 0..k {
                    let off = kx as isize - pad as isize;
                    let (q, p) = (
                        off.div_euclid(stride as isize),
                        off.rem_euclid(stride as isize) as usize,
                    );
                    // Valid columns of this phase: j = ox + q in 0..len.
                    let len = if p < w { (w - p).div_ceil(stride) } else { 0 };
                    let lo = (-q).clamp(0, ow as isize) as usize;
                    let hi = (len as isize - q).clamp(lo as isize, ow as isize) as usize;
                    let d = &mut col[(base + kx) * tp + i * ow..(base + kx) * tp + (i + 1) * ow];
                    d[..lo].fill(0.0);
                    d[hi..].fill(0.0);
                    if hi > lo {
                        let s0 = p * plen + (lo as isize + q) as usize;
                        d[lo..hi].copy_from_slice(&row[s0..s0 + (hi - lo)]);
                    }
                }
            }
        }
    }
}

/// StyleGAN2's 2× upsampling of every plane of `x` (`planes` planes of
/// `h × w`): zero insertion, then the FIR filter [1, 3, 3, 1] with gain 4,
/// which per axis is `out[2m] = ¾·x[m] + ¼·x[m−1]`,
/// `out[2m+1] = ¾·x[m] + ¼·x[m+1]`, with zeros outside.
pub fn upsample2x(x: &[f32], planes: usize, h: usize, w: usize) -> Vec<f32> {
    let (oh, ow) = (2 * h, 2 * w);
    let mut out = vec![0.0f32; planes * oh * ow];
    let per_task = (1usize << 16).div_ceil(oh * ow).max(1);
    out.par_chunks_mut(oh * ow * per_task)
        .zip(x.par_chunks(h * w * per_task))
        .for_each(|(o, src)| {
            let mut tmp = vec![0.0f32; h * ow];
            for (o, src) in o.chunks_exact_mut(oh * ow).zip(src.chunks_exact(h * w)) {
                // Along x into tmp, then along y on whole rows.
                for y in 0..h {
                    up_line(&src[y * w..(y + 1) * w], &mut tmp[y * ow..(y + 1) * ow]);
                }
                for m in 0..h {
                    let cur = &tmp[m * ow..(m + 1) * ow];
                    let (even, odd) = o[2 * m * ow..(2 * m + 2) * ow].split_at_mut(ow);
                    // Rows outside the input are zero.
                    let zero = &[][..];
                    let prev = if m > 0 {
                        &tmp[(m - 1) * ow..m * ow]
                    } else {
                        zero
                    };
                    let next = if m + 1 < h {
                        &tmp[(m + 1) * ow..(m + 2) * ow]
                    } else {
                        zero
                    };
                    blend_rows(even, cur, prev);
                    blend_rows(odd, cur, next);
                }
            }
        });
    out
}

/// `out = ¾·cur + ¼·other` (other empty: zero).
fn blend_rows(out: &mut [f32], cur: &[f32], other: &[f32]) {
    if other.is_empty() {
        for (e, &c) in out.iter_mut().zip(cur) {
            *e = 0.75 * c;
        }
    } else {
        for ((e, &c), &v) in out.iter_mut().zip(cur).zip(other) {
            *e = 0.75 * c + 0.25 * v;
        }
    }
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
    fn conv_tiles_rows_and_samples_exactly() {
        // Large enough that the output is cut into several row tiles per sample.
        for &(stride, h) in &[(1usize, 48usize), (2, 47)] {
            let s = ConvShape {
                cin: 32,
                cout: 6,
                k: 3,
                stride,
                pad: 1,
            };
            let n = 3;
            let x = pseudo(n * 32 * h * h, 5);
            let wt = pseudo(6 * 32 * 9, 6);
            let (oh, ow) = s.out_size(h, h);
            let res = pseudo(n * 6 * oh * ow, 7);
            let fused = Fused {
                residual: Some((&res, 0.5)),
                ..Fused::default()
            };
            let got = conv2d(&x, n, h, h, &wt, s, fused, Act::None);
            let want = direct(&x, n, h, h, &wt, s);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                let b = (b + res[i]) * 0.5;
                assert!((a - b).abs() < 1e-4, "stride {stride} at {i}: {a} vs {b}");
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
            residual: None,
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
