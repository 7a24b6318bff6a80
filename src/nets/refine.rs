//! Refining an encoder's W+ by gradient descent through the generator (the
//! hybrid inversion of Zhu et al. 2020 and Abdal et al. 2019): starting from
//! the encoder's latent, Adam lowers the squared difference between the
//! generated patch and the (normalised) input. The encoder gives the start in
//! one pass; a few dozen steps close most of the gap it leaves.
//!
//! The squared error alone is lowered most by smoothing away the fine relief
//! that the generator cannot place cell for cell. Two placement-free terms keep the reconstruction as
//! rough as its input: the Wasserstein-1 distances between their slope
//! distributions and between their curvature distributions, as the
//! encoder's training uses. A third keeps it draining like the input: the
//! mean depth of its closed depressions beyond the input's, gathered at the
//! spill cells of a priority flood (`terrain::hydrology::spill_cells`).
//! The learning rate ramps up over the first steps and settles along a half
//! cosine over the last ones, as StyleGAN2's projector's does.
//!
//! Where the encoder has a feature head, its correction of the synthesis's
//! features and skip image is refined with W+ (in steps scaled to the
//! correction's own size). W+ places relief only through per-channel
//! modulation; the correction places it cell by cell at its resolution, so
//! refining it is what closes most of the gap.
//!
//! The generator runs on [`Backend::Differentiable`], through which candle's
//! autograd runs on our fast kernels; only W+ (and the correction, where it
//! is refined) are variables. Each sample's
//! loss is its own (mean squared error plus its own distribution terms) and
//! the losses are summed, so the steps of a sample's W+ follow from its own
//! error alone.

use candle_core::{Device, Tensor, Var};

use super::generator::{Generator, Noise};
use super::ops::Backend;
use crate::terrain::hydrology::spill_cells;

/// How an encoded latent is refined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refine {
    /// Adam steps (0: the encoder's latent as it is).
    pub steps: usize,
    /// Adam's peak learning rate, in units of w (see `rampup`, `rampdown`).
    pub lr: f32,
    /// Weight of the slope-distribution term: the Wasserstein-1 distance
    /// between the per-cell gradient magnitudes of the reconstruction and of
    /// the input (normalised heights), sorted and compared. The squared error
    /// alone is lowered most by smoothing away the fine relief the generator
    /// cannot place cell for cell; this term keeps it as steep as the input.
    pub slope_weight: f32,
    /// Weight of the curvature-distribution term: the same distance between
    /// the Laplacians, over the input's mean |Laplacian| (against creases and
    /// against smoothing, as the encoder's training term).
    pub curvature_weight: f32,
    /// Weight of the depression term: each reconstruction's mean depth of
    /// closed depressions (filled to their spill level) beyond its input's,
    /// in normalised heights. The roughness the two terms above restore
    /// otherwise comes with pits that real terrain drains.
    pub depression_weight: f32,
    /// Fraction of the steps at the start over which the learning rate
    /// rises linearly from 0 (StyleGAN2's projector: 0.05).
    pub rampup: f32,
    /// Fraction of the steps at the end over which it falls towards 0 along
    /// a half cosine (StyleGAN2's projector: 0.25), so that the last steps
    /// settle instead of jittering at the full rate.
    pub rampdown: f32,
    /// Learning rate of an encoder's feature correction, in units of its
    /// own root mean square (per sample and per part, features and skip
    /// image), on the same ramps (0: the correction stays as the encoder
    /// predicted it and only W+ moves).
    pub feature_lr: f32,
}

impl Refine {
    // Chosen on 32 held-out patches with the shipped 90 m model, 100 steps
    // (training/README.md): the terms at these weights keep the slope,
    // curvature and spectrum of the input and its drainage (breaching ratio
    // 1.38 against 3.52 for the squared error alone) for 0.2 points of RMSE
    // (5.09 % of relief against 4.89 %, at a constant lr 0.1). StyleGAN2's
    // projector's ramps then took the RMSE to 4.81 % at lr 0.1 and 4.79 % at
    // lr 0.2 (breaching ratio 1.26, spectrum −4.04 against the input's −4.03).
    pub const DEFAULT_LR: f32 = 0.2;
    pub const DEFAULT_SLOPE_WEIGHT: f32 = 0.25;
    pub const DEFAULT_CURVATURE_WEIGHT: f32 = 0.01;
    pub const DEFAULT_DEPRESSION_WEIGHT: f32 = 3.0;
    pub const DEFAULT_RAMPUP: f32 = 0.05;
    pub const DEFAULT_RAMPDOWN: f32 = 0.25;
    // Chosen on the 64 held-out patches with the 1,000 k fine generator and
    // its residual encoder (4.16 % of relief alone), 100 steps: holding the
    // correction (0) gave 4.02 % (breaching ratio 1.59, slope EMD 1.02°);
    // refining it at 0.01 / 0.02 / 0.05 / 0.1 gave 2.79 / 2.47 / 2.18 / 2.03 %
    // (ratio 0.98 / 0.96 / 0.90 / 0.83, slope EMD 0.20 / 0.06 / 0.10 / 0.09°,
    // spectrum −3.95 / −4.03 / −4.06 / −4.05 against the input's −3.97).
    pub const DEFAULT_FEATURE_LR: f32 = 0.05;

    /// The learning rate of step `t` (1-based) of `self.steps`, taken at
    /// the step's midpoint (so that neither the first nor the last step is
    /// lost to a zero rate, and a single step takes the full rate).
    pub fn lr_at(&self, t: usize) -> f32 {
        let frac = (t as f32 - 0.5) / self.steps.max(1) as f32;
        let down = if self.rampdown > 0.0 {
            let x = ((1.0 - frac) / self.rampdown).min(1.0);
            0.5 - 0.5 * (x * std::f32::consts::PI).cos()
        } else {
            1.0
        };
        let up = if self.rampup > 0.0 {
            (frac / self.rampup).min(1.0)
        } else {
            1.0
        };
        self.lr * down * up
    }

    /// A constant learning rate (no ramps).
    pub fn constant_lr(self) -> Refine {
        Refine {
            rampup: 0.0,
            rampdown: 0.0,
            ..self
        }
    }

    /// No refinement.
    pub const NONE: Refine = Refine {
        steps: 0,
        lr: Self::DEFAULT_LR,
        slope_weight: Self::DEFAULT_SLOPE_WEIGHT,
        curvature_weight: Self::DEFAULT_CURVATURE_WEIGHT,
        depression_weight: Self::DEFAULT_DEPRESSION_WEIGHT,
        rampup: Self::DEFAULT_RAMPUP,
        rampdown: Self::DEFAULT_RAMPDOWN,
        feature_lr: Self::DEFAULT_FEATURE_LR,
    };

    /// Runs of at least this many steps take W+'s full default rate;
    /// shorter ones a rate in proportion (see [`Self::steps`]).
    pub const FULL_RATE_STEPS: usize = 100;

    /// `steps` Adam steps with the default terms and learning rates, W+'s
    /// peak scaled down for runs shorter than [`Self::FULL_RATE_STEPS`]: at
    /// the full rate a short run has no steps left to settle the large first
    /// ones (the measurements are in training/LOG.md).
    pub fn steps(steps: usize) -> Refine {
        let scale = (steps as f32 / Self::FULL_RATE_STEPS as f32).min(1.0);
        Refine {
            steps,
            lr: Self::DEFAULT_LR * scale,
            ..Self::NONE
        }
    }

    /// The squared error alone (no distribution or depression terms): the
    /// closest fit, but smoother than the input.
    pub fn mse_only(self) -> Refine {
        Refine {
            slope_weight: 0.0,
            curvature_weight: 0.0,
            depression_weight: 0.0,
            ..self
        }
    }
}

/// The central-difference gradient magnitudes of `y` (`[n, 1, r, r]`) at
/// its interior cells, `[n, (r−2)²]`.
fn slope_magnitudes(y: &Tensor, r: usize) -> candle_core::Result<Tensor> {
    let rows = y.narrow(2, 1, r - 2)?;
    let cols = y.narrow(3, 1, r - 2)?;
    let gx = ((rows.narrow(3, 2, r - 2)? - rows.narrow(3, 0, r - 2)?)? * 0.5)?;
    let gy = ((cols.narrow(2, 2, r - 2)? - cols.narrow(2, 0, r - 2)?)? * 0.5)?;
    ((gx.sqr()? + gy.sqr()?)? + 1e-12)?
        .sqrt()?
        .flatten_from(1)?
        .contiguous()
}

/// The five-point Laplacian of `y` (`[n, 1, r, r]`) at its interior cells,
/// `[n, (r−2)²]`.
fn laplacian(y: &Tensor, r: usize) -> candle_core::Result<Tensor> {
    let rows = y.narrow(2, 1, r - 2)?;
    let cols = y.narrow(3, 1, r - 2)?;
    let sum = (((rows.narrow(3, 0, r - 2)? + rows.narrow(3, 2, r - 2)?)?
        + cols.narrow(2, 0, r - 2)?)?
        + cols.narrow(2, 2, r - 2)?)?;
    (sum - (rows.narrow(3, 1, r - 2)? * 4.0)?)?
        .flatten_from(1)?
        .contiguous()
}

/// The mean depth of closed depressions of each row of `flat` (`[n, r²]`),
/// `[n]`: gathered from the spill cells, so differentiable (a penalty raises
/// pit floors and lowers the spill cells on their rims).
fn mean_depression_depth(flat: &Tensor, r: usize) -> candle_core::Result<Tensor> {
    let rows = flat.to_vec2::<f32>()?;
    let n = rows.len();
    let spill: Vec<u32> = rows.iter().flat_map(|v| spill_cells(v, r, r)).collect();
    let spill = Tensor::from_vec(spill, (n, r * r), flat.device())?;
    (flat.gather(&spill, 1)? - flat)?.mean(1)
}

/// Each row of `x` sorted ascending (differentiable: a gather).
fn sorted(x: &Tensor) -> candle_core::Result<Tensor> {
    Ok(x.sort_last_dim(true)?.0)
}

/// Adam's moments for one variable.
struct Adam {
    m: Tensor,
    v: Tensor,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    fn new(x: &Tensor) -> candle_core::Result<Adam> {
        Ok(Adam {
            m: x.zeros_like()?,
            v: x.zeros_like()?,
        })
    }

    /// The step of iteration `t` (1-based) for `grad`, at rate `lr` (a
    /// scalar, or a tensor broadcast against the variable).
    fn step(&mut self, grad: &Tensor, t: usize, lr: &Tensor) -> candle_core::Result<Tensor> {
        self.m = ((&self.m * Self::B1)? + (grad * (1.0 - Self::B1))?)?;
        self.v = ((&self.v * Self::B2)? + (grad.sqr()? * (1.0 - Self::B2))?)?;
        let m_hat = (&self.m / (1.0 - Self::B1.powi(t as i32)))?;
        let v_hat = (&self.v / (1.0 - Self::B2.powi(t as i32)))?;
        (m_hat / (v_hat.sqrt()? + Self::EPS)?)?.broadcast_mul(lr)
    }
}

/// The root mean square of each sample of `x` (`[n, ...]`), shaped to
/// broadcast against it, `[n, 1, 1, 1]`.
fn rms_per_sample(x: &Tensor) -> candle_core::Result<Tensor> {
    let n = x.dim(0)?;
    (x.flatten_from(1)?.sqr()?.mean_keepdim(1)? + 1e-12)?
        .sqrt()?
        .reshape((n, 1, 1, 1))
}

/// What [`refine`] returns: the refined W+ (flat, as given) and, where the
/// feature correction was refined too (`Refine::feature_lr` > 0), the
/// refined correction `(dx, dimg)`.
pub struct Refined {
    pub ws: Vec<f32>,
    pub feature: Option<(Tensor, Tensor)>,
}

/// W+ `ws` (`[n, num_ws, w_dim]`, flat) refined towards `targets`
/// (`[n, 1, res, res]`, flat, normalised as the generator's output), with the
/// generator's `noise`; with `feature` (an encoder's correction) and
/// `opts.feature_lr` > 0, the correction is refined with it.
pub fn refine(
    g: &Generator,
    ws: &[f32],
    targets: &[f32],
    n: usize,
    feature: Option<(&Tensor, &Tensor)>,
    noise: Noise,
    opts: Refine,
) -> candle_core::Result<Refined> {
    refine_on(
        g,
        ws,
        targets,
        n,
        feature,
        noise,
        opts,
        Backend::Differentiable,
    )
}

/// [`refine`] with the generator on `backend` ([`Backend::Differentiable`],
/// or [`Backend::Candle`], the much slower reference, for comparison).
#[allow(clippy::too_many_arguments)]
pub fn refine_on(
    g: &Generator,
    ws: &[f32],
    targets: &[f32],
    n: usize,
    feature: Option<(&Tensor, &Tensor)>,
    noise: Noise,
    opts: Refine,
    backend: Backend,
) -> candle_core::Result<Refined> {
    if backend == Backend::Fast {
        candle_core::bail!("the fast backend is not differentiable");
    }
    if opts.steps == 0 {
        return Ok(Refined {
            ws: ws.to_vec(),
            feature: None,
        });
    }
    let dev = Device::Cpu;
    let r = g.resolution;
    let w = Var::from_tensor(&Tensor::from_vec(
        ws.to_vec(),
        (n, g.num_ws, g.w_dim),
        &dev,
    )?)?;
    let mut w_adam = Adam::new(w.as_tensor())?;
    // The correction's variables, each with its step scale (its own RMS).
    let mut feature_vars = match feature {
        Some((dx, dimg)) if opts.feature_lr > 0.0 => {
            let vars = (Var::from_tensor(dx)?, Var::from_tensor(dimg)?);
            let scales = (rms_per_sample(dx)?, rms_per_sample(dimg)?);
            let adams = (Adam::new(dx)?, Adam::new(dimg)?);
            Some((vars, scales, adams))
        }
        _ => None,
    };
    let target = Tensor::from_vec(targets.to_vec(), (n, 1, r, r), &dev)?;
    let per_sample = 1.0 / (r * r) as f64;
    // The distribution terms, against the input's sorted values (fixed).
    let cells = (r.saturating_sub(2) * r.saturating_sub(2)).max(1) as f64;
    let slope_target = if opts.slope_weight != 0.0 && r > 2 {
        Some(sorted(&slope_magnitudes(&target, r)?)?)
    } else {
        None
    };
    let curvature_target = if opts.curvature_weight != 0.0 && r > 2 {
        let lap = laplacian(&target, r)?;
        let mean = lap.abs()?.mean_keepdim(1)?;
        let scale = ((mean + 1e-8)?.recip()? * (opts.curvature_weight as f64 / cells))?;
        Some((sorted(&lap)?, scale))
    } else {
        None
    };
    let depth_target = if opts.depression_weight != 0.0 {
        Some(mean_depression_depth(&target.flatten_from(1)?, r)?)
    } else {
        None
    };
    for t in 1..=opts.steps {
        let current = match &feature_vars {
            Some(((dx, dimg), _, _)) => Some((dx.as_tensor().clone(), dimg.as_tensor().clone())),
            None => feature.map(|(dx, dimg)| (dx.clone(), dimg.clone())),
        };
        let y = g.synthesis_with(
            w.as_tensor(),
            current.as_ref().map(|(dx, dimg)| (dx, dimg)),
            noise,
            backend,
        )?;
        let mut loss = ((&y - &target)?.sqr()?.sum_all()? * per_sample)?;
        if let Some(want) = &slope_target {
            let have = sorted(&slope_magnitudes(&y, r)?)?;
            let w1 = ((have - want)?.abs()?.sum_all()? * (opts.slope_weight as f64 / cells))?;
            loss = (loss + w1)?;
        }
        if let Some((want, scale)) = &curvature_target {
            let have = sorted(&laplacian(&y, r)?)?;
            loss = (loss + (have - want)?.abs()?.broadcast_mul(scale)?.sum_all()?)?;
        }
        if let Some(want) = &depth_target {
            let excess = (mean_depression_depth(&y.flatten_from(1)?.contiguous()?, r)? - want)?;
            loss = (loss + (excess.relu()?.sum_all()? * opts.depression_weight as f64)?)?;
        }
        let grads = loss.backward()?;
        let grad = grads
            .get(w.as_tensor())
            .ok_or_else(|| candle_core::Error::Msg("W+ received no gradient".into()))?;
        let lr = opts.lr_at(t);
        let step = w_adam.step(grad, t, &Tensor::new(lr, &dev)?)?;
        w.set(&(w.as_tensor() - step)?)?;
        if let Some(((dx, dimg), (sx, simg), (adx, aimg))) = &mut feature_vars {
            // The correction's rate follows W+'s ramps, scaled to its own size.
            let ramp = if opts.lr > 0.0 { lr / opts.lr } else { 0.0 };
            let rate = (opts.feature_lr * ramp) as f64;
            for (var, scale, adam) in [(&*dx, &*sx, adx), (&*dimg, &*simg, aimg)] {
                let grad = grads.get(var.as_tensor()).ok_or_else(|| {
                    candle_core::Error::Msg("the feature correction received no gradient".into())
                })?;
                let step = adam.step(grad, t, &(scale * rate)?)?;
                var.set(&(var.as_tensor() - step)?)?;
            }
        }
    }
    Ok(Refined {
        ws: w.as_tensor().flatten_all()?.to_vec1::<f32>()?,
        feature: feature_vars
            .map(|((dx, dimg), _, _)| (dx.as_tensor().clone(), dimg.as_tensor().clone())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(r: usize, f: impl Fn(f32, f32) -> f32) -> Tensor {
        let v: Vec<f32> = (0..r * r)
            .map(|i| f((i % r) as f32, (i / r) as f32))
            .collect();
        Tensor::from_vec(v, (1, 1, r, r), &Device::Cpu).unwrap()
    }

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    /// The learning rate rises over the first 5 % of the steps, holds, and
    /// falls along a half cosine over the last 25 % to near 0.
    #[test]
    fn learning_rate_ramps_up_holds_and_settles() {
        let r = Refine::steps(100);
        let lr: Vec<f32> = (1..=100).map(|t| r.lr_at(t)).collect();
        let full = Refine::DEFAULT_LR;
        assert!((lr[0] - 0.1 * full).abs() < 1e-6);
        assert!(lr[..6].windows(2).all(|p| p[0] < p[1]));
        assert!(lr[5..75].iter().all(|&v| v == full));
        assert!(lr[74..].windows(2).all(|p| p[0] > p[1]));
        assert!((lr[87] - 0.5 * full).abs() < 1e-6);
        assert!(lr[99] > 0.0 && lr[99] < 0.01 * full);
        let flat = r.constant_lr();
        assert!((1..=100).all(|t| flat.lr_at(t) == full));
        assert_eq!(Refine::steps(1).lr_at(1), Refine::steps(1).lr);
        // Shorter runs peak lower, in proportion; longer ones at the full rate.
        assert_eq!(Refine::steps(10).lr, 0.1 * full);
        assert_eq!(Refine::steps(50).lr, 0.5 * full);
        assert_eq!(Refine::steps(300).lr, full);
    }

    /// A plane 0.3 x + 0.4 y has slope 0.5 at every interior cell and no
    /// curvature; the bowl x² + y² has Laplacian 4 everywhere.
    #[test]
    fn slope_magnitudes_and_laplacian_of_known_surfaces() {
        let r = 7;
        let plane = grid(r, |x, y| 0.3 * x + 0.4 * y);
        let s = slope_magnitudes(&plane, r).unwrap();
        assert_eq!(s.dims(), &[1, (r - 2) * (r - 2)]);
        assert!(values(&s).iter().all(|v| (v - 0.5).abs() < 1e-5));
        assert!(
            values(&laplacian(&plane, r).unwrap())
                .iter()
                .all(|v| v.abs() < 1e-5)
        );
        let bowl = grid(r, |x, y| x * x + y * y);
        assert!(
            values(&laplacian(&bowl, r).unwrap())
                .iter()
                .all(|v| (v - 4.0).abs() < 1e-4)
        );
    }

    /// A 5×5 slope with a one-cell pit: its mean depth is the pit's depth
    /// over the cells, and the gradient raises the pit floor and lowers the
    /// cell it spills over, nothing else.
    #[test]
    fn depression_depth_and_its_gradient() {
        let r = 5;
        let mut v: Vec<f32> = (0..r * r).map(|i| (i / r) as f32).collect();
        let pit = 2 * r + 2;
        v[pit] = 0.5; // its row is at 2; the lowest rim cell is (·, 1) at 1
        let h = Var::from_tensor(&Tensor::from_vec(v, (1, r * r), &Device::Cpu).unwrap()).unwrap();
        let depth = mean_depression_depth(h.as_tensor(), r).unwrap();
        let d = depth.to_vec1::<f32>().unwrap()[0];
        assert!((d - 0.5 / 25.0).abs() < 1e-6, "{d}");
        let grads = depth.sum_all().unwrap().backward().unwrap();
        let g = values(grads.get(h.as_tensor()).unwrap());
        assert!((g[pit] + 1.0 / 25.0).abs() < 1e-6, "{g:?}");
        let spill: Vec<usize> = (0..r * r).filter(|&i| g[i] > 0.0).collect();
        assert_eq!(spill.len(), 1, "{g:?}");
        assert_eq!(spill[0] / r, 1, "the spill cell is on the row at 1");
        assert_eq!(g.iter().filter(|x| **x != 0.0).count(), 2);
    }

    /// Sorting keeps the gradient: the W1 of a row against itself is 0 and
    /// its gradient reaches every element.
    #[test]
    fn sorted_is_differentiable() {
        let x = Var::from_tensor(
            &Tensor::from_vec(vec![3.0f32, -1.0, 2.0, 0.5], (1, 4), &Device::Cpu).unwrap(),
        )
        .unwrap();
        let s = sorted(x.as_tensor()).unwrap();
        assert_eq!(values(&s), vec![-1.0, 0.5, 2.0, 3.0]);
        let weights = Tensor::from_vec(vec![1.0f32, 2.0, 3.0, 4.0], (1, 4), &Device::Cpu).unwrap();
        let grads = (s * weights)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        // Element k's gradient is the weight of the rank it sorts to.
        assert_eq!(
            values(grads.get(x.as_tensor()).unwrap()),
            vec![4.0, 1.0, 3.0, 2.0]
        );
    }
}
