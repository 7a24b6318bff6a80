//! The networks' layers as candle operations, in three implementations:
//! [`Backend::Fast`] runs our fused CPU kernels ([`super::kernels`]) as candle
//! custom ops; [`Backend::Candle`] is written with candle's built-in ops only
//! and serves as the reference the fast path is tested against;
//! [`Backend::Differentiable`] is the generator's synthesis in a form candle's
//! autograd runs through quickly (modulation and demodulation as scalings of
//! the input and output, around a convolution with fixed weights whose
//! backward pass is the same kernel on the flipped, transposed weights), for
//! refining latents ([`super::refine`]).

use std::sync::{Arc, OnceLock};

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};

use super::kernels::{self, Act, ConvShape, Fused};

/// Which implementation runs the hot layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// Our fused CPU kernels (the default).
    #[default]
    Fast,
    /// candle's built-in operations: the reference.
    Candle,
    /// Differentiable with respect to the layers' inputs and styles (not the
    /// weights); the generator's synthesis only.
    Differentiable,
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let v = match s {
        CpuStorage::F32(v) => v,
        _ => candle_core::bail!("the networks run in f32"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("a contiguous tensor was expected"),
    }
}

fn dims4(l: &Layout) -> candle_core::Result<(usize, usize, usize, usize)> {
    match l.shape().dims() {
        &[n, c, h, w] => Ok((n, c, h, w)),
        d => candle_core::bail!("an NCHW tensor was expected, got shape {d:?}"),
    }
}

/// Leaky ReLU (slope 0.2) times `gain`, in candle ops.
pub fn lrelu(x: &Tensor, gain: f64) -> candle_core::Result<Tensor> {
    let y = x.maximum(&(x * 0.2)?)?;
    if gain == 1.0 { Ok(y) } else { y * gain }
}

/// A convolution's weights in both forms: the tensor for the reference, the
/// weights packed for the fast kernel.
#[derive(Debug)]
pub struct ConvWeights {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    packed: kernels::PackedConv,
    /// The flipped, transposed kernel (`[cin, cout, k, k]`), packed when a
    /// backward pass first needs it.
    transposed: OnceLock<kernels::PackedConv>,
    flat_bias: Option<Vec<f32>>,
    pub shape: ConvShape,
}

impl ConvWeights {
    pub fn new(weight: Tensor, bias: Option<Tensor>, stride: usize) -> candle_core::Result<Self> {
        let (cout, cin, k, _) = weight.dims4()?;
        let flat = weight.flatten_all()?.to_vec1::<f32>()?;
        let shape = ConvShape {
            cin,
            cout,
            k,
            stride,
            pad: k / 2,
        };
        let flat_bias = bias.as_ref().map(|b| b.to_vec1::<f32>()).transpose()?;
        Ok(ConvWeights {
            weight,
            bias,
            packed: kernels::PackedConv::new(&flat, shape),
            transposed: OnceLock::new(),
            flat_bias,
            shape,
        })
    }

    /// The convolution (plus bias, then `act`).
    pub fn forward(
        self: &Arc<Self>,
        x: &Tensor,
        act: Act,
        backend: Backend,
    ) -> candle_core::Result<Tensor> {
        match backend {
            Backend::Fast => x.apply_op1_no_bwd(&ConvOp {
                w: self.clone(),
                act,
                post: 1.0,
            }),
            Backend::Candle | Backend::Differentiable => {
                let mut y = x.conv2d(&self.weight, self.shape.pad, self.shape.stride, 1, 1)?;
                if let Some(b) = &self.bias {
                    y = y.broadcast_add(&b.reshape((1, (), 1, 1))?)?;
                }
                match act {
                    Act::None => Ok(y),
                    Act::LeakyRelu { gain } => lrelu(&y, gain as f64),
                }
            }
        }
    }

    /// `act((conv(x) + bias + residual) · post)`: a residual connection
    /// fused into the convolution.
    pub fn forward_residual(
        self: &Arc<Self>,
        x: &Tensor,
        residual: &Tensor,
        post: f32,
        act: Act,
        backend: Backend,
    ) -> candle_core::Result<Tensor> {
        match backend {
            Backend::Fast => x.apply_op2_no_bwd(
                residual,
                &ConvOp {
                    w: self.clone(),
                    act,
                    post,
                },
            ),
            Backend::Candle | Backend::Differentiable => {
                let y = ((self.forward(x, Act::None, backend)? + residual)? * post as f64)?;
                match act {
                    Act::None => Ok(y),
                    Act::LeakyRelu { gain } => lrelu(&y, gain as f64),
                }
            }
        }
    }
}

struct ConvOp {
    w: Arc<ConvWeights>,
    act: Act,
    post: f32,
}

impl ConvOp {
    fn run(
        &self,
        s: &CpuStorage,
        l: &Layout,
        residual: Option<&[f32]>,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous(s, l)?;
        let (n, c, h, w) = dims4(l)?;
        let shape = self.w.shape;
        if c != shape.cin {
            candle_core::bail!("convolution expects {} channels, got {c}", shape.cin);
        }
        let (oh, ow) = shape.out_size(h, w);
        if let Some(r) = residual
            && r.len() != n * shape.cout * oh * ow
        {
            candle_core::bail!("residual has the wrong size");
        }
        let fused = Fused {
            bias: self.w.flat_bias.as_deref(),
            residual: residual.map(|r| (r, self.post)),
            ..Fused::default()
        };
        let y = kernels::conv2d_packed(x, n, h, w, &self.w.packed, fused, self.act);
        Ok((CpuStorage::F32(y), Shape::from((n, shape.cout, oh, ow))))
    }
}

impl CustomOp2 for ConvOp {
    fn name(&self) -> &'static str {
        "styledem-conv2d-residual"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let r = contiguous(s2, l2)?;
        self.run(s1, l1, Some(r))
    }
}

impl CustomOp1 for ConvOp {
    fn name(&self) -> &'static str {
        "styledem-conv2d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        self.run(s, l, None)
    }
}

/// StyleGAN2's 2× FIR upsampling of every channel.
pub fn upsample2x(x: &Tensor, backend: Backend) -> candle_core::Result<Tensor> {
    match backend {
        Backend::Fast => x.apply_op1_no_bwd(&UpsampleOp),
        Backend::Candle | Backend::Differentiable => upsample_1d(&upsample_1d(x, 2)?, 3),
    }
}

/// 2× FIR upsampling along `dim` in candle's differentiable ops: the
/// polyphase form of zero insertion and the [1, 3, 3, 1] filter,
/// `y[2i] = (x[i−1] + 3·x[i]) / 4` and `y[2i+1] = (3·x[i] + x[i+1]) / 4`,
/// zero beyond the edges.
fn upsample_1d(x: &Tensor, dim: usize) -> candle_core::Result<Tensor> {
    let len = x.dim(dim)?;
    let mut edge = x.dims().to_vec();
    edge[dim] = 1;
    let zero = Tensor::zeros(edge, x.dtype(), x.device())?;
    let prev = Tensor::cat(&[&zero, &x.narrow(dim, 0, len - 1)?], dim)?;
    let next = Tensor::cat(&[&x.narrow(dim, 1, len - 1)?, &zero], dim)?;
    let x3 = (x * 3.0)?;
    let even = ((prev + &x3)? * 0.25)?;
    let odd = ((x3 + next)? * 0.25)?;
    let mut dims = x.dims().to_vec();
    dims[dim] *= 2;
    Tensor::stack(&[even, odd], dim + 1)?.reshape(dims)
}

struct UpsampleOp;

impl CustomOp1 for UpsampleOp {
    fn name(&self) -> &'static str {
        "styledem-upsample2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous(s, l)?;
        let (n, c, h, w) = dims4(l)?;
        let y = kernels::upsample2x(x, n * c, h, w);
        Ok((CpuStorage::F32(y), Shape::from((n, c, 2 * h, 2 * w))))
    }
}

/// A StyleGAN2 modulated convolution layer: optional 2× upsampling, the
/// convolution with weights scaled per sample by the styles and (optionally)
/// demodulated, noise, bias, and leaky ReLU ×√2 (`act`).
#[derive(Debug)]
pub struct ModConv {
    pub affine_weight: Tensor,
    pub affine_bias: Tensor,
    pub conv: Arc<ConvWeights>,
    /// `[cout, cin]`: the sum of squared weights over the kernel, for demodulation.
    wsq: Tensor,
    wsq_flat: Vec<f32>,
    pub noise_strength: f32,
    pub noise_const: Option<Tensor>,
    pub up: bool,
    pub demod: bool,
    pub act: bool,
}

impl ModConv {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        affine_weight: Tensor,
        affine_bias: Tensor,
        weight: Tensor,
        bias: Tensor,
        noise_strength: f32,
        noise_const: Option<Tensor>,
        up: bool,
        demod: bool,
        act: bool,
    ) -> candle_core::Result<Self> {
        let wsq = weight.sqr()?.sum((2, 3))?;
        let wsq_flat = wsq.flatten_all()?.to_vec1::<f32>()?;
        Ok(ModConv {
            affine_weight,
            affine_bias,
            conv: Arc::new(ConvWeights::new(weight, Some(bias), 1)?),
            wsq,
            wsq_flat,
            noise_strength,
            noise_const,
            up,
            demod,
            act,
        })
    }

    /// Styles `[n, cin]` from w `[n, w_dim]`.
    pub fn styles(&self, w: &Tensor) -> candle_core::Result<Tensor> {
        w.matmul(&self.affine_weight.t()?)?
            .broadcast_add(&self.affine_bias)
    }

    /// `noise`: `[n or 1, oh·ow]` values (None: no noise).
    pub fn forward(
        self: &Arc<Self>,
        x: &Tensor,
        w: &Tensor,
        noise: Option<Tensor>,
        backend: Backend,
    ) -> candle_core::Result<Tensor> {
        let styles = self.styles(w)?;
        let up;
        let x = if self.up {
            up = upsample2x(x, backend)?;
            &up
        } else {
            x
        };
        match backend {
            Backend::Fast => {
                let noise = noise
                    .map(|t| t.flatten_all()?.to_vec1::<f32>())
                    .transpose()?;
                x.apply_op2_no_bwd(
                    &styles,
                    &ModConvOp {
                        layer: self.clone(),
                        noise,
                    },
                )
            }
            Backend::Candle => self.forward_reference(x, &styles, noise),
            Backend::Differentiable => self.forward_differentiable(x, &styles, noise),
        }
    }

    /// `demod · conv(x · styles, weight)`: the per-sample weights of the
    /// reference factored into scalings of the input and output channels, so
    /// that the convolution's weights are fixed and its gradient with respect
    /// to the input is one more convolution on the fast kernel. `x` is the
    /// layer's input after upsampling.
    fn forward_differentiable(
        &self,
        x: &Tensor,
        styles: &Tensor,
        noise: Option<Tensor>,
    ) -> candle_core::Result<Tensor> {
        let n = x.dim(0)?;
        let xs = x.broadcast_mul(&styles.reshape((n, (), 1, 1))?)?;
        let mut y = xs.apply_op1(FixedConvOp {
            w: self.conv.clone(),
            transposed: false,
        })?;
        if self.demod {
            y = y.broadcast_mul(&self.demodulation(styles)?.reshape((n, (), 1, 1))?)?;
        }
        self.finish_reference(y, noise)
    }

    /// One grouped convolution with per-sample weights, as the trainer's
    /// `modulated_conv2d_reference`, sample by sample. `x` is the layer's
    /// input after upsampling.
    fn forward_reference(
        &self,
        x: &Tensor,
        styles: &Tensor,
        noise: Option<Tensor>,
    ) -> candle_core::Result<Tensor> {
        let n = x.dim(0)?;
        let wt = &self.conv.weight;
        let mut outs = Vec::with_capacity(n);
        for i in 0..n {
            let s = styles.get(i)?.reshape((1, (), 1, 1))?;
            let mut wi = wt.broadcast_mul(&s)?;
            if self.demod {
                let d = (wi.sqr()?.sum_keepdim((1, 2, 3))? + 1e-8)?
                    .sqrt()?
                    .recip()?;
                wi = wi.broadcast_mul(&d)?;
            }
            outs.push(
                x.get(i)?
                    .unsqueeze(0)?
                    .conv2d(&wi, self.conv.shape.pad, 1, 1, 1)?,
            );
        }
        self.finish_reference(Tensor::cat(&outs, 0)?, noise)
    }

    /// Noise, bias and activation on a convolution's output, in candle ops.
    fn finish_reference(
        &self,
        mut y: Tensor,
        noise: Option<Tensor>,
    ) -> candle_core::Result<Tensor> {
        let (_, _, h, w) = y.dims4()?;
        if let Some(nz) = noise {
            let nz = nz.reshape(((), 1, h, w))?;
            y = y.broadcast_add(&(nz * self.noise_strength as f64)?)?;
        }
        if let Some(b) = &self.conv.bias {
            y = y.broadcast_add(&b.reshape((1, (), 1, 1))?)?;
        }
        if self.act {
            lrelu(&y, kernels::LRELU_GAIN as f64)
        } else {
            Ok(y)
        }
    }

    /// Demodulation coefficients `[n, cout]` (candle ops; for inspection).
    pub fn demodulation(&self, styles: &Tensor) -> candle_core::Result<Tensor> {
        (styles.sqr()?.matmul(&self.wsq.t()?)? + 1e-8)?
            .sqrt()?
            .recip()
    }
}

/// A stride-1 convolution with a layer's fixed weights and no bias on the
/// fast kernel, differentiable with respect to its input: the gradient of a
/// "same"-padded convolution is the convolution of the output's gradient with
/// the kernel flipped and its channel axes swapped.
struct FixedConvOp {
    w: Arc<ConvWeights>,
    transposed: bool,
}

impl FixedConvOp {
    fn packed(&self) -> candle_core::Result<&kernels::PackedConv> {
        if !self.transposed {
            return Ok(&self.w.packed);
        }
        if let Some(p) = self.w.transposed.get() {
            return Ok(p);
        }
        let ConvShape { cin, cout, k, .. } = self.w.shape;
        let w = self.w.weight.flatten_all()?.to_vec1::<f32>()?;
        let mut t = vec![0.0f32; w.len()];
        for o in 0..cout {
            for i in 0..cin {
                for ky in 0..k {
                    for kx in 0..k {
                        t[((i * cout + o) * k + (k - 1 - ky)) * k + (k - 1 - kx)] =
                            w[((o * cin + i) * k + ky) * k + kx];
                    }
                }
            }
        }
        let shape = ConvShape {
            cin: cout,
            cout: cin,
            ..self.w.shape
        };
        Ok(self
            .w
            .transposed
            .get_or_init(|| kernels::PackedConv::new(&t, shape)))
    }
}

impl CustomOp1 for FixedConvOp {
    fn name(&self) -> &'static str {
        "styledem-fixed-conv2d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous(s, l)?;
        let (n, c, h, w) = dims4(l)?;
        let packed = self.packed()?;
        let shape = packed.shape;
        if shape.stride != 1 || shape.pad * 2 + 1 != shape.k {
            candle_core::bail!("a differentiable convolution must keep its input's size");
        }
        if c != shape.cin {
            candle_core::bail!("convolution expects {} channels, got {c}", shape.cin);
        }
        let y = kernels::conv2d_packed(x, n, h, w, packed, Fused::default(), Act::None);
        Ok((CpuStorage::F32(y), Shape::from((n, shape.cout, h, w))))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let back = FixedConvOp {
            w: self.w.clone(),
            transposed: !self.transposed,
        };
        grad_res.contiguous()?.apply_op1(back).map(Some)
    }
}

struct ModConvOp {
    layer: Arc<ModConv>,
    noise: Option<Vec<f32>>,
}

impl CustomOp2 for ModConvOp {
    fn name(&self) -> &'static str {
        "styledem-modulated-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous(s1, l1)?;
        let styles = contiguous(s2, l2)?;
        let (n, c, h, w) = dims4(l1)?;
        let layer = &self.layer;
        let shape = layer.conv.shape;
        if c != shape.cin || styles.len() != n * c {
            candle_core::bail!("modulated convolution: input or styles do not match the weights");
        }
        let cout = shape.cout;
        let demod: Option<Vec<f32>> = layer.demod.then(|| {
            let mut d = vec![0.0f32; n * cout];
            for i in 0..n {
                let s = &styles[i * c..(i + 1) * c];
                for o in 0..cout {
                    let wsq = &layer.wsq_flat[o * c..(o + 1) * c];
                    let acc: f32 = s.iter().zip(wsq).map(|(&a, &b)| a * a * b).sum();
                    d[i * cout + o] = 1.0 / (acc + 1e-8).sqrt();
                }
            }
            d
        });
        let (oh, ow) = shape.out_size(h, w);
        if let Some(nz) = &self.noise
            && nz.len() != oh * ow
            && nz.len() != n * oh * ow
        {
            candle_core::bail!("modulated convolution: noise has the wrong size");
        }
        let fused = Fused {
            in_scale: Some(styles),
            out_scale: demod.as_deref(),
            noise: self.noise.as_deref().map(|z| (z, layer.noise_strength)),
            bias: layer.conv.flat_bias.as_deref(),
            residual: None,
        };
        let act = if layer.act {
            Act::LeakyRelu {
                gain: kernels::LRELU_GAIN,
            }
        } else {
            Act::None
        };
        let y = kernels::conv2d_packed(x, n, h, w, &layer.conv.packed, fused, act);
        Ok((CpuStorage::F32(y), Shape::from((n, cout, oh, ow))))
    }
}
