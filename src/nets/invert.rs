//! Refining an encoder's W+ by gradient descent through the generator (the
//! hybrid inversion of Zhu et al. 2020 and Abdal et al. 2019): starting from
//! the encoder's latent, Adam lowers the squared difference between the
//! generated patch and the (normalised) input. The encoder gives the start in
//! one pass; a few dozen steps close most of the gap it leaves.
//!
//! The generator runs on [`Backend::Differentiable`], through which candle's
//! autograd runs on our fast kernels; only W+ is a variable. Each sample's
//! loss is its own mean squared error and the losses are summed, so the steps
//! of a sample's W+ follow from its own error alone.

use candle_core::{Device, Tensor, Var};

use super::generator::{Generator, Noise};
use super::ops::Backend;

/// How an encoded latent is refined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refine {
    /// Adam steps (0: the encoder's latent as it is).
    pub steps: usize,
    /// Adam's learning rate, in units of w.
    pub lr: f32,
}

impl Refine {
    pub const DEFAULT_LR: f32 = 0.03;

    /// No refinement.
    pub const NONE: Refine = Refine {
        steps: 0,
        lr: Self::DEFAULT_LR,
    };

    /// `steps` Adam steps at the default learning rate.
    pub fn steps(steps: usize) -> Refine {
        Refine {
            steps,
            lr: Self::DEFAULT_LR,
        }
    }
}

/// W+ `ws` (`[n, num_ws, w_dim]`, flat) refined towards `targets`
/// (`[n, 1, res, res]`, flat, normalised as the generator's output), with the
/// generator's `noise`.
pub fn refine(
    g: &Generator,
    ws: &[f32],
    targets: &[f32],
    n: usize,
    noise: Noise,
    opts: Refine,
) -> candle_core::Result<Vec<f32>> {
    refine_on(g, ws, targets, n, noise, opts, Backend::Differentiable)
}

/// [`refine`] with the generator on `backend` ([`Backend::Differentiable`],
/// or [`Backend::Candle`], the much slower reference, for comparison).
pub fn refine_on(
    g: &Generator,
    ws: &[f32],
    targets: &[f32],
    n: usize,
    noise: Noise,
    opts: Refine,
    backend: Backend,
) -> candle_core::Result<Vec<f32>> {
    if backend == Backend::Fast {
        candle_core::bail!("the fast backend is not differentiable");
    }
    if opts.steps == 0 {
        return Ok(ws.to_vec());
    }
    let dev = Device::Cpu;
    let r = g.resolution;
    let w = Var::from_tensor(&Tensor::from_vec(
        ws.to_vec(),
        (n, g.num_ws, g.w_dim),
        &dev,
    )?)?;
    let target = Tensor::from_vec(targets.to_vec(), (n, 1, r, r), &dev)?;
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
    let mut m = w.as_tensor().zeros_like()?;
    let mut v = w.as_tensor().zeros_like()?;
    let per_sample = 1.0 / (r * r) as f64;
    let lr = opts.lr as f64;
    for t in 1..=opts.steps {
        let y = g.synthesis_on(w.as_tensor(), noise, backend)?;
        let loss = ((y - &target)?.sqr()?.sum_all()? * per_sample)?;
        let grads = loss.backward()?;
        let grad = grads
            .get(w.as_tensor())
            .ok_or_else(|| candle_core::Error::Msg("W+ received no gradient".into()))?;
        m = ((m * b1)? + (grad * (1.0 - b1))?)?;
        v = ((v * b2)? + (grad.sqr()? * (1.0 - b2))?)?;
        let m_hat = (&m / (1.0 - b1.powi(t as i32)))?;
        let v_hat = (&v / (1.0 - b2.powi(t as i32)))?;
        let step = ((m_hat / (v_hat.sqrt()? + eps)?)? * lr)?;
        w.set(&(w.as_tensor() - step)?)?;
    }
    w.as_tensor().flatten_all()?.to_vec1::<f32>()
}
