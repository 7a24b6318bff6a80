//! The CPU inference path for the networks' hot layers, on plain NCHW `f32`
//! slices: convolution as one GEMM per chunk of samples over an unfolded
//! (im2col) input, with StyleGAN2's modulation folded into the unfold (inputs
//! scaled per sample and channel, so all samples share one weight matrix and
//! one GEMM) and demodulation, noise, bias and the activation fused into one
//! pass that writes the output. FIR 2× upsampling is separable and exact.
//!
//! Everything here is deterministic whatever the thread count: work is split
//! by output element, never by a reduction.

use std::cell::Cell;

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
    // The reused unfold and product buffers, one pair per thread: fresh
    // allocations of this size cost page faults on every call.
    static SCRATCH: Cell<(Vec<f32>, Vec<f32>)> = const { Cell::new((Vec::new(), Vec::new())) };
}

/// Runs `f` with this thread's unfold and product buffers. They are taken
/// out for the duration, not borrowed: a worker waiting on its tile's
/// parallel GEMM may run another convolution's tile on this same thread
/// meanwhile, which then finds no buffers and allocates its own.
fn with_scratch<R>(f: impl FnOnce(&mut Vec<f32>, &mut Vec<f32>) -> R) -> R {
    let (mut col, mut dst) = SCRATCH.take();
    let r = f(&mut col, &mut dst);
    SCRATCH.set((col, dst));
    r
}

/// Target size of one unfolded tile, in floats (512 KiB): it stays in the
/// core's L2 cache between the unfold that writes it and the GEMM that reads it.
const TILE_FLOATS: usize = 128 << 10;

/// Multiply-adds below which a convolution is not split across threads.
const SEQUENTIAL_FLOPS: usize = 1 << 19;

/// Output planes of at most this many pixels are multiplied several samples
/// at a time: a GEMM a few pixels wide wastes most of its vector lanes.
const SMALL_PLANE: usize = 64;

/// Below this many `cin·k` the `k` GEMMs of a row tile are too thin: such
/// convolutions (the encoder's first) unfold whole kernels instead.
const FEW_CHANNELS: usize = 32;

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

/// A convolution's weights `[cout, cin, k, k]` in the two forms the kernel
/// multiplies: as they are (`[cout, cin·k·k]`, for whole-kernel unfolds) and
/// regrouped by kernel row (`taps[ky]` is the `[cout, cin·k]` matrix of row
/// `ky`, its columns ordered `(c, kx)`).
#[derive(Debug, Clone)]
pub struct PackedConv {
    pub shape: ConvShape,
    full: Vec<f32>,
    taps: Vec<f32>,
}

impl PackedConv {
    pub fn new(weight: &[f32], shape: ConvShape) -> Self {
        let ConvShape { cin, cout, k, .. } = shape;
        assert_eq!(
            weight.len(),
            cout * cin * k * k,
            "weights do not match the shape"
        );
        let mut taps = vec![0.0f32; weight.len()];
        for ky in 0..k {
            for o in 0..cout {
                for c in 0..cin {
                    for kx in 0..k {
                        taps[((ky * cout + o) * cin + c) * k + kx] =
                            weight[((o * cin + c) * k + ky) * k + kx];
                    }
                }
            }
        }
        PackedConv {
            shape,
            full: weight.to_vec(),
            taps,
        }
    }

    fn tap(&self, ky: usize) -> &[f32] {
        let m = self.shape.cout * self.shape.cin * self.shape.k;
        &self.taps[ky * m..(ky + 1) * m]
    }
}

/// `x` `[n, cin, h, w]` convolved with `weight` `[cout, cin, k, k]`, with the
/// fused terms and activation; returns `[n, cout, oh, ow]`. Packs the
/// weights on every call: layers keep a [`PackedConv`] and call
/// [`conv2d_packed`].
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
    conv2d_packed(x, n, h, w, &PackedConv::new(weight, shape), fused, act)
}

/// How a convolution's output is cut into tiles.
#[derive(Debug, Clone, Copy)]
enum Tiling {
    /// Rows of one sample at a time (`rows` per tile), unfolded once per
    /// kernel column: `k` GEMMs, one per kernel row, into the output.
    Rows { rows: usize },
    /// Whole planes of `samples` samples at a time, unfolded per kernel tap:
    /// one GEMM into a buffer, then copied out (one sample: straight into the
    /// output).
    Samples { samples: usize },
}

/// The convolution of [`conv2d`] with packed weights.
///
/// Large planes are cut into tiles of whole output rows of one sample. A
/// tile's input rows are unfolded once per kernel column only, channel and
/// `kx` making the rows of the unfolded matrix and (row, column) its columns,
/// split into the stride's row phases; kernel row `ky` is then a shift of
/// whole rows in that matrix, so the tile is `k` GEMMs over `cin·k` that
/// accumulate into the output, instead of one over `cin·k·k` on an unfold
/// `k` times larger. Small planes are unfolded whole (im2col), several
/// samples side by side, so that one GEMM is wide enough to fill the vector
/// lanes; so are the planes of convolutions with few input channels, whose
/// row-tap GEMMs would be too thin. Tiles are sized so that their unfold fits in L2; each thread
/// unfolds, multiplies and finishes its tiles on its own. With fewer tiles
/// than threads, the GEMMs of each tile are themselves parallel. The
/// summation order of every output is fixed by the shapes alone (kernel rows
/// in order, each GEMM's own), so results do not depend on the thread count.
pub fn conv2d_packed(
    x: &[f32],
    n: usize,
    h: usize,
    w: usize,
    packed: &PackedConv,
    fused: Fused<'_>,
    act: Act,
) -> Vec<f32> {
    let shape = packed.shape;
    let ConvShape {
        cin,
        cout,
        k,
        stride,
        ..
    } = shape;
    debug_assert_eq!(x.len(), n * cin * h * w);
    let (oh, ow) = shape.out_size(h, w);
    let p = oh * ow;
    let ck = cin * k;
    let mut out = vec![0.0f32; n * cout * p];
    if n == 0 || p == 0 {
        return out;
    }
    // A 1×1, stride-1 convolution without modulation multiplies the input itself.
    let direct = k == 1 && stride == 1 && fused.in_scale.is_none();
    // Whole-plane unfolds may fill half of L2.
    let samples = (2 * TILE_FLOATS / (ck * k * p)).min(n);
    let tiling = if direct {
        Tiling::Rows { rows: oh }
    } else if samples > 1 && p <= SMALL_PLANE || samples > 0 && ck < FEW_CHANNELS && k > 1 {
        Tiling::Samples { samples }
    } else {
        Tiling::Rows {
            rows: ((TILE_FLOATS / (ck * ow).max(1)).saturating_sub(k - 1) / stride).clamp(1, oh),
        }
    };
    let (tiles, tile_cols) = match tiling {
        Tiling::Rows { rows } => (n * oh.div_ceil(rows), rows * ow),
        Tiling::Samples { samples } => (n.div_ceil(samples), samples * p),
    };
    let threads = rayon::current_num_threads();
    let flops = n * cout * ck * k * p;
    let inner = if tiles < threads && flops >= SEQUENTIAL_FLOPS {
        parallelism(cout * ck * k * tile_cols)
    } else {
        gemm::Parallelism::None
    };
    let outp = OutPtr(out.as_mut_ptr());
    // Finishes rows oy0..oy1 of every channel of `sample`, in place.
    let finish_rows = |sample: usize, oy0: usize, oy1: usize| {
        let tp = (oy1 - oy0) * ow;
        for c in 0..cout {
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
            finish(o, scale, bias, noise, res, act);
        }
    };
    let run = |t: usize| match tiling {
        Tiling::Rows { rows } => {
            let row_tiles = oh.div_ceil(rows);
            let (sample, rt) = (t / row_tiles, t % row_tiles);
            let oy0 = rt * rows;
            let oy1 = (oy0 + rows).min(oh);
            let tr = oy1 - oy0;
            let at = sample * cout * p + oy0 * ow;
            let multiply = |col: &[f32], phases: &[Phase]| {
                for ky in 0..k {
                    let ph = &phases[ky % stride];
                    let (rhs, rhs_rs) = if direct {
                        (&x[sample * cin * p + oy0 * ow..], p)
                    } else {
                        (&col[ph.offset + (ky / stride) * ow..], ph.rows * ow)
                    };
                    // out[cout, tr·ow] (+)= taps[ky][cout, ck] · rhs[ck, tr·ow]
                    // SAFETY: the strides describe `taps[ky]`, the tile's
                    // unfold (or input) and output rows oy0..oy1 of every
                    // channel of this sample, which belong to this tile
                    // alone; the output does not alias the inputs.
                    unsafe {
                        gemm::gemm(
                            cout,
                            tr * ow,
                            ck,
                            outp.at(at),
                            1,
                            p as isize,
                            ky > 0,
                            packed.tap(ky).as_ptr(),
                            1,
                            ck as isize,
                            rhs.as_ptr(),
                            1,
                            rhs_rs as isize,
                            1.0,
                            1.0,
                            false,
                            false,
                            false,
                            inner,
                        );
                    }
                }
            };
            if direct {
                multiply(
                    &[],
                    &[Phase {
                        offset: 0,
                        rows: oh,
                    }],
                );
            } else {
                with_scratch(|col, _| {
                    let phases = phases(shape, tr, ow);
                    let len = phases.last().map_or(0, |ph| ph.offset + ck * ph.rows * ow);
                    resize(col, len);
                    unfold_rows(
                        x,
                        sample,
                        oy0,
                        h,
                        w,
                        shape,
                        fused.in_scale,
                        &phases,
                        &mut col[..len],
                    );
                    multiply(col, &phases);
                });
            }
            finish_rows(sample, oy0, oy1);
        }
        Tiling::Samples { samples } => {
            let s0 = t * samples;
            let s1 = (s0 + samples).min(n);
            let cols = (s1 - s0) * p;
            let kk = ck * k;
            with_scratch(|col, dst| {
                let one = s1 - s0 == 1;
                resize(col, kk * cols);
                if !one {
                    resize(dst, cout * cols);
                }
                let mut split = vec![0.0f32; w.div_ceil(stride) * stride];
                for sample in s0..s1 {
                    let first = (sample - s0) * p;
                    for c in 0..cin {
                        let scale = fused.in_scale.map_or(1.0, |sc| sc[sample * cin + c]);
                        let plane = &x[(sample * cin + c) * h * w..][..h * w];
                        for ky in 0..k {
                            for oy in 0..oh {
                                let iy = (oy * stride + ky) as isize - shape.pad as isize;
                                let row = (iy >= 0 && iy < h as isize).then(|| {
                                    let iy = iy as usize;
                                    split_row(
                                        &plane[iy * w..(iy + 1) * w],
                                        stride,
                                        scale,
                                        &mut split,
                                    )
                                });
                                let at =
                                    |kx: usize| ((c * k + ky) * k + kx) * cols + first + oy * ow;
                                row_taps(row, w, shape, ow, &mut col[..kk * cols], at);
                            }
                        }
                    }
                }
                // dst[cout, cols] = weight[cout, kk] · col[kk, cols]; one
                // sample's product goes straight to the output.
                let (dst_ptr, dst_rs) = if one {
                    (outp.at(s0 * cout * p), p)
                } else {
                    (dst.as_mut_ptr(), cols)
                };
                // SAFETY: the pointers and strides describe the three
                // buffers, sized above (or this sample's planes of the
                // output, which belong to this tile alone); dst does not
                // alias the inputs.
                unsafe {
                    gemm::gemm(
                        cout,
                        cols,
                        kk,
                        dst_ptr,
                        1,
                        dst_rs as isize,
                        false,
                        packed.full.as_ptr(),
                        1,
                        kk as isize,
                        col.as_ptr(),
                        1,
                        cols as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        inner,
                    );
                }
                for sample in s0..s1 {
                    for c in (0..cout).filter(|_| !one) {
                        let at = (sample * cout + c) * p;
                        // SAFETY: the planes of these samples belong to this
                        // tile alone, and lie inside `out`.
                        let o = unsafe { std::slice::from_raw_parts_mut(outp.at(at), p) };
                        let from = c * cols + (sample - s0) * p;
                        o.copy_from_slice(&dst[from..from + p]);
                    }
                    finish_rows(sample, 0, oh);
                }
            });
        }
    };
    // Small convolutions run on the calling thread: handing them to the
    // pool costs more than they take.
    if tiles == 1 || flops < SEQUENTIAL_FLOPS {
        (0..tiles).for_each(run);
    } else {
        (0..tiles).into_par_iter().for_each(run);
    }
    out
}

/// One row phase of a tile's unfold: the input rows `(oy0 + j)·stride + phase
/// − pad` for `j` in `0..rows`, stored from `offset` as `[cin·k, rows·ow]`.
#[derive(Debug, Clone, Copy)]
struct Phase {
    offset: usize,
    rows: usize,
}

/// The row phases of a tile of `tr` output rows: kernel row `ky` reads phase
/// `ky % stride` from its row `ky / stride` on, for `tr` rows.
fn phases(shape: ConvShape, tr: usize, ow: usize) -> Vec<Phase> {
    let ConvShape { cin, k, stride, .. } = shape;
    let mut offset = 0;
    (0..stride)
        .map(|ph| {
            // Phases no kernel row reads (stride > k) hold no rows.
            let rows = if ph < k {
                tr + (k - 1 - ph) / stride
            } else {
                0
            };
            let phase = Phase { offset, rows };
            offset += cin * k * rows * ow;
            phase
        })
        .collect()
}

/// `o = act(((o · scale + noise · strength + bias) + residual) · post)`.
#[inline]
fn finish(
    o: &mut [f32],
    scale: f32,
    bias: f32,
    noise: Option<(&[f32], f32)>,
    res: Option<(&[f32], f32)>,
    act: Act,
) {
    match (noise, res) {
        (None, None) => {
            for o in o.iter_mut() {
                *o = act.apply(*o * scale + bias);
            }
        }
        (Some((nz, st)), None) => {
            for (o, &z) in o.iter_mut().zip(nz) {
                *o = act.apply(*o * scale + z * st + bias);
            }
        }
        (None, Some((r, post))) => {
            for (o, &rv) in o.iter_mut().zip(r) {
                *o = act.apply((*o * scale + bias + rv) * post);
            }
        }
        (Some((nz, st)), Some((r, post))) => {
            for ((o, &z), &rv) in o.iter_mut().zip(nz).zip(r) {
                *o = act.apply((*o * scale + z * st + bias + rv) * post);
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

/// An input row split into its `stride` column phases and scaled:
/// `split[q·len + j] = row[j·stride + q] · scale` (the row itself when there
/// is nothing to do).
fn split_row<'a>(src: &'a [f32], stride: usize, scale: f32, split: &'a mut [f32]) -> &'a [f32] {
    let w = src.len();
    let plen = w.div_ceil(stride);
    if stride == 1 && scale == 1.0 {
        src
    } else if stride == 1 {
        for (o, &v) in split.iter_mut().zip(src) {
            *o = v * scale;
        }
        split
    } else if stride == 2 {
        let (even, odd) = split.split_at_mut(plen);
        for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(src.chunks_exact(2)) {
            *e = pair[0] * scale;
            *o = pair[1] * scale;
        }
        if w % 2 == 1 {
            even[plen - 1] = src[w - 1] * scale;
        }
        split
    } else {
        for (j, chunk) in src.chunks(stride).enumerate() {
            for (q, &v) in chunk.iter().enumerate() {
                split[q * plen + j] = v * scale;
            }
        }
        split
    }
}

/// Writes, for every kernel column `kx`, the `ow` inputs that output columns
/// `0..ow` read from one input row (`row`, split by [`split_row`]; `None`: a
/// row of padding) to `col[at(kx)..][..ow]`: input column `ox·s + kx − pad`
/// is `split[q][ox + r]` with `kx − pad = r·s + q`, so every copy is
/// contiguous.
fn row_taps(
    row: Option<&[f32]>,
    w: usize,
    shape: ConvShape,
    ow: usize,
    col: &mut [f32],
    at: impl Fn(usize) -> usize,
) {
    let ConvShape { k, stride, pad, .. } = shape;
    let plen = w.div_ceil(stride);
    for kx in 0..k {
        let d = &mut col[at(kx)..][..ow];
        let Some(row) = row else {
            d.fill(0.0);
            continue;
        };
        let off = kx as isize - pad as isize;
        let (r, q) = (
            off.div_euclid(stride as isize),
            off.rem_euclid(stride as isize) as usize,
        );
        // Valid columns of this phase: j = ox + r in 0..len.
        let len = if q < w { (w - q).div_ceil(stride) } else { 0 };
        let lo = (-r).clamp(0, ow as isize) as usize;
        let hi = (len as isize - r).clamp(lo as isize, ow as isize) as usize;
        d[..lo].fill(0.0);
        d[hi..].fill(0.0);
        if hi > lo {
            let s0 = q * plen + (lo as isize + r) as usize;
            d[lo..hi].copy_from_slice(&row[s0..s0 + (hi - lo)]);
        }
    }
}

/// Unfolds the input rows of a tile (from output row `oy0`) of sample
/// `sample` of `x` into its row phases: phase `ph`'s row `(c, kx)`, column
/// `(j, ox)` is input `(c, (oy0 + j)·stride + ph − pad, ox·stride + kx − pad)`
/// (zero outside), channel `c` scaled by `in_scale[sample, c]`. Every input
/// row is split once.
#[allow(clippy::too_many_arguments)]
fn unfold_rows(
    x: &[f32],
    sample: usize,
    oy0: usize,
    h: usize,
    w: usize,
    shape: ConvShape,
    in_scale: Option<&[f32]>,
    phases: &[Phase],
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
    let mut split = vec![0.0f32; w.div_ceil(stride) * stride];
    for (ph, phase) in phases.iter().enumerate() {
        let width = phase.rows * ow;
        for c in 0..cin {
            let scale = in_scale.map_or(1.0, |sc| sc[sample * cin + c]);
            let plane = &x[(sample * cin + c) * h * w..][..h * w];
            let base = phase.offset + c * k * width;
            for j in 0..phase.rows {
                let iy = ((oy0 + j) * stride + ph) as isize - pad as isize;
                let row = (iy >= 0 && iy < h as isize).then(|| {
                    let iy = iy as usize;
                    split_row(&plane[iy * w..(iy + 1) * w], stride, scale, &mut split)
                });
                row_taps(row, w, shape, ow, col, |kx| base + kx * width + j * ow);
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
    fn conv_matches_direct_for_strides_kernels_and_tilings() {
        // One sample of many channels: row tiles (k GEMMs over the row-phase
        // unfold); several samples of small planes, or few channels:
        // whole-plane unfolds.
        for &(k, stride, pad, h, w) in &[
            (3, 1, 1, 7, 5),
            (3, 2, 1, 8, 8),
            (3, 2, 1, 9, 7),
            (3, 3, 1, 10, 8),
            (1, 2, 0, 8, 6),
            (1, 1, 0, 4, 4),
            (3, 1, 1, 1, 1),
        ] {
            for cin in [3, 40] {
                let s = ConvShape {
                    cin,
                    cout: 5,
                    k,
                    stride,
                    pad,
                };
                for n in [1, 3] {
                    for modulated in [false, true] {
                        let x = pseudo(n * cin * h * w, 1);
                        let wt = pseudo(5 * cin * k * k, 2);
                        let scale = pseudo(n * cin, 4);
                        let fused = Fused {
                            in_scale: modulated.then_some(&scale[..]),
                            ..Fused::default()
                        };
                        let got = conv2d(&x, n, h, w, &wt, s, fused, Act::None);
                        let scaled: Vec<f32> = if modulated {
                            x.iter()
                                .enumerate()
                                .map(|(i, v)| v * scale[i / (h * w)])
                                .collect()
                        } else {
                            x.clone()
                        };
                        let want = direct(&scaled, n, h, w, &wt, s);
                        assert_eq!(got.len(), want.len());
                        for (a, b) in got.iter().zip(&want) {
                            assert!(
                                (a - b).abs() < 1e-5 * (1.0 + b.abs()),
                                "cin{cin} k{k} s{stride} {h}×{w} n{n} modulated {modulated}: {a} vs {b}"
                            );
                        }
                    }
                }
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

    /// Convolutions called from inside a parallel loop (the encoder's heads,
    /// super-resolution's patches) whose own GEMMs are parallel: a worker
    /// waiting on its GEMM's other half may start another iteration's
    /// convolution meanwhile, on the same thread, while its own is under way.
    #[test]
    fn nested_parallel_convolutions_match_the_sequential_ones() {
        // One sample of 32 channels, 24×24: a single row tile, so the
        // tile's GEMMs are split across the pool.
        let s = ConvShape {
            cin: 32,
            cout: 32,
            k: 3,
            stride: 1,
            pad: 1,
        };
        let (h, w) = (24, 24);
        let wt = pseudo(32 * 32 * 9, 3);
        let inputs: Vec<Vec<f32>> = (0..64).map(|i| pseudo(32 * h * w, 10 + i)).collect();
        let want: Vec<Vec<f32>> = inputs
            .iter()
            .map(|x| conv2d(x, 1, h, w, &wt, s, Fused::default(), Act::None))
            .collect();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .expect("a thread pool");
        for _ in 0..20 {
            let got: Vec<Vec<f32>> = pool.install(|| {
                inputs
                    .par_iter()
                    .map(|x| conv2d(x, 1, h, w, &wt, s, Fused::default(), Act::None))
                    .collect()
            });
            assert!(got == want, "a nested convolution differs");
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
