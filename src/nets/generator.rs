//! The StyleGAN2 generator (Karras et al. 2020) for one-channel heightfields:
//! mapping network z → w, and W+ synthesis from a learned 4×4 constant with
//! modulated, demodulated 3×3 convolutions, per-layer noise, FIR 2×
//! upsampling and single-channel toRGB skip outputs. The same architecture as
//! `training/styledem_train/nets.py`, loading its exported tensors by name.

use std::sync::Arc;

use candle_core::{Device, Tensor};

use super::card::ModelCard;
use super::kernels::{self, Act};
use super::ops::{Backend, ModConv, lrelu, upsample2x};
use super::rng::{field_window, normal_vec};
use super::weights::Weights;
use crate::error::Result;

/// How the per-layer noise inputs are filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Noise {
    /// The noise maps stored with the model (deterministic; the trainer's
    /// `noise_mode="const"`).
    Const,
    /// Fresh Gaussian noise from an explicit seed, the same for every sample
    /// of a batch in a given layer only if the seeds are equal.
    Seeded(u64),
    /// A window of an unbounded noise field drawn from `seed`: at a layer of
    /// resolution r, the window starts at cell (x·r/2, y·r/2). A patch at
    /// (x, y) half-patches from the field's origin takes its noise from it,
    /// so overlapping patches see the same noise where they overlap and
    /// patches elsewhere see different noise. Every sample of a batch gets
    /// the same window.
    Field { seed: u64, x: u64, y: u64 },
    /// No noise.
    Off,
}

struct Block {
    res: usize,
    constant: Option<Tensor>,
    conv0: Option<Arc<ModConv>>,
    conv1: Arc<ModConv>,
    torgb: Arc<ModConv>,
}

/// The generator network.
pub struct Generator {
    pub resolution: usize,
    pub num_ws: usize,
    pub z_dim: usize,
    pub w_dim: usize,
    /// The mapping's layers; a conditioned model's first layer takes the
    /// conditioning input as one more column after z.
    mapping: Vec<(Tensor, Tensor)>,
    mapping_flat: Vec<(Vec<f32>, Vec<f32>)>,
    conditioned: bool,
    w_avg: Tensor,
    blocks: Vec<Block>,
    backend: Backend,
}

impl Generator {
    /// Loads `generator.safetensors` for the card's architecture; every tensor
    /// is checked by name and shape.
    pub(crate) fn load(card: &ModelCard, weights: &Weights) -> Result<Self> {
        let (z, wd) = (card.z_dim, card.w_dim);
        let mut mapping = Vec::new();
        let mut mapping_flat = Vec::new();
        let conditioned = card.log_relief_mean.is_some();
        for i in 0..card.mapping_depth {
            let cin = if i == 0 { z } else { wd };
            let mut w = weights.get(&format!("mapping.fc{i}.weight"), &[wd, cin])?;
            if i == 0 && conditioned {
                let v = weights.get("mapping.cond.weight", &[wd])?;
                w = v
                    .unsqueeze(1)
                    .and_then(|v| Tensor::cat(&[w, v], 1))
                    .map_err(|e| weights.error(format!("mapping.cond.weight: {e}")))?;
            }
            let b = weights.get(&format!("mapping.fc{i}.bias"), &[wd])?;
            mapping_flat.push((weights.flat(&w)?, weights.flat(&b)?));
            mapping.push((w, b));
        }
        let w_avg = weights.get("mapping.w_avg", &[wd])?;
        let mut blocks = Vec::new();
        let mut res = 4;
        let mut cin = card.channels[&4];
        while res <= card.resolution {
            let c = card.channels[&res];
            let p = format!("synthesis.b{res}.");
            let modconv = |name: &str, ci: usize, co: usize, k: usize, up, demod, act, noise| {
                let q = format!("{p}{name}.");
                let aw = weights.get(&format!("{q}affine.weight"), &[ci, wd])?;
                let ab = weights.get(&format!("{q}affine.bias"), &[ci])?;
                let wt = weights.get(&format!("{q}weight"), &[co, ci, k, k])?;
                let bias = weights.get(&format!("{q}bias"), &[co])?;
                let (strength, nc) = if noise {
                    let s = weights.get(&format!("{q}noise_strength"), &[1])?;
                    let s = weights.flat(&s)?[0];
                    (
                        s,
                        Some(weights.get(&format!("{q}noise_const"), &[res, res])?),
                    )
                } else {
                    (0.0, None)
                };
                ModConv::new(aw, ab, wt, bias, strength, nc, up, demod, act)
                    .map(Arc::new)
                    .map_err(|e| weights.error(format!("{q}*: {e}")))
            };
            let (constant, conv0) = if res == 4 {
                (Some(weights.get(&format!("{p}const"), &[c, 4, 4])?), None)
            } else {
                (
                    None,
                    Some(modconv("conv0", cin, c, 3, true, true, true, true)?),
                )
            };
            let conv1 = modconv("conv1", c, c, 3, false, true, true, true)?;
            let torgb = modconv("torgb", c, 1, 1, false, false, false, false)?;
            blocks.push(Block {
                res,
                constant,
                conv0,
                conv1,
                torgb,
            });
            cin = c;
            res *= 2;
        }
        Ok(Generator {
            resolution: card.resolution,
            num_ws: card.num_ws,
            z_dim: z,
            w_dim: wd,
            mapping,
            mapping_flat,
            conditioned,
            w_avg,
            blocks,
            backend: Backend::Fast,
        })
    }

    /// Runs the hot layers on `backend` from now on.
    pub fn set_backend(&mut self, backend: Backend) {
        self.backend = backend;
    }

    /// The backend the hot layers run on.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The tracked mean of w, the centre of truncation.
    pub fn w_avg(&self) -> &Tensor {
        &self.w_avg
    }

    /// Whether the mapping is conditioned on relief (it then takes one
    /// conditioning value per z, [`crate::nets::ModelCard::relief_condition`]).
    pub fn conditioned(&self) -> bool {
        self.conditioned
    }

    /// z `[n, z_dim]` → w `[n, w_dim]`; truncated towards `w_avg` by `psi`
    /// (1 = none). `c` holds a conditioned model's conditioning value per z
    /// (missing: 0, the training patches' mean log relief); an unconditioned
    /// model ignores it.
    pub fn mapping(&self, z: &Tensor, c: Option<&[f32]>, psi: f32) -> candle_core::Result<Tensor> {
        let (n, _) = z.dims2()?;
        let cond: Option<Vec<f32>> = self.conditioned.then(|| match c {
            Some(c) => c.to_vec(),
            None => vec![0.0; n],
        });
        if let Some(c) = &cond
            && c.len() != n
        {
            candle_core::bail!("{} conditioning values for {n} latents", c.len());
        }
        let w = match self.backend {
            Backend::Candle | Backend::Differentiable => {
                let ms = (z.sqr()?.mean_keepdim(1)? + 1e-8)?.sqrt()?.recip()?;
                let mut x = z.broadcast_mul(&ms)?;
                if let Some(c) = cond {
                    let c = Tensor::from_vec(c, (n, 1), z.device())?.to_dtype(x.dtype())?;
                    x = Tensor::cat(&[x, c], 1)?;
                }
                for (w, b) in &self.mapping {
                    x = lrelu(
                        &x.matmul(&w.t()?)?.broadcast_add(b)?,
                        kernels::LRELU_GAIN as f64,
                    )?;
                }
                x
            }
            Backend::Fast => {
                let mut x = z.flatten_all()?.to_vec1::<f32>()?;
                let d = self.z_dim;
                for row in x.chunks_mut(d) {
                    let ms = row.iter().map(|v| v * v).sum::<f32>() / d as f32;
                    let s = 1.0 / (ms + 1e-8).sqrt();
                    row.iter_mut().for_each(|v| *v *= s);
                }
                if let Some(c) = cond {
                    x = x
                        .chunks(d)
                        .zip(c)
                        .flat_map(|(row, c)| row.iter().copied().chain(std::iter::once(c)))
                        .collect();
                }
                let act = Act::LeakyRelu {
                    gain: kernels::LRELU_GAIN,
                };
                for (w, b) in &self.mapping_flat {
                    x = kernels::linear(&x, n, w, b, act);
                }
                Tensor::from_vec(x, (n, self.w_dim), &Device::Cpu)?
            }
        };
        if psi == 1.0 {
            Ok(w)
        } else {
            let avg = self.w_avg.unsqueeze(0)?;
            (w.broadcast_sub(&avg)? * psi as f64)?.broadcast_add(&avg)
        }
    }

    /// W+ `[n, num_ws, w_dim]` → heights `[n, 1, res, res]`, normalised as the
    /// training patches were (about −1..1).
    pub fn synthesis(&self, ws: &Tensor, noise: Noise) -> candle_core::Result<Tensor> {
        self.synthesis_on(ws, noise, self.backend)
    }

    /// [`Self::synthesis`] on an explicit backend (candle's autograd runs
    /// through [`Backend::Differentiable`] quickly and through
    /// [`Backend::Candle`] slowly).
    pub fn synthesis_on(
        &self,
        ws: &Tensor,
        noise: Noise,
        be: Backend,
    ) -> candle_core::Result<Tensor> {
        self.synthesis_with(ws, None, noise, be)
    }

    /// [`Self::synthesis_on`] with an encoder's feature correction: `(dx
    /// [n, C, R, R], dimg [n, 1, R, R])` added to the features and the skip
    /// image after the block at resolution R (see `Encoder::forward_full`).
    pub fn synthesis_with(
        &self,
        ws: &Tensor,
        feature: Option<(&Tensor, &Tensor)>,
        noise: Noise,
        be: Backend,
    ) -> candle_core::Result<Tensor> {
        let (n, l, d) = ws.dims3()?;
        if let Some((dx, dimg)) = feature {
            let (fr, fc) = (dx.dim(3)?, dx.dim(1)?);
            let fits = self
                .blocks
                .iter()
                .any(|b| b.res == fr && b.conv1.conv.shape.cout == fc);
            if !fits || dx.dims4()? != (n, fc, fr, fr) || dimg.dims4()? != (n, 1, fr, fr) {
                candle_core::bail!(
                    "a feature correction of shape {:?} (image {:?}) does not fit this generator",
                    dx.dims(),
                    dimg.dims()
                );
            }
        }
        if l != self.num_ws || d != self.w_dim {
            candle_core::bail!(
                "W+ of shape [{n}, {l}, {d}] does not fit a model with {} layers of {}",
                self.num_ws,
                self.w_dim
            );
        }
        let mut x: Option<Tensor> = None;
        let mut img: Option<Tensor> = None;
        let mut i = 0;
        let mut layer = 0u64;
        for blk in &self.blocks {
            let noise_for = |conv: &ModConv, layer: u64| -> candle_core::Result<Option<Tensor>> {
                let r = blk.res;
                match noise {
                    Noise::Off => Ok(None),
                    Noise::Const => Ok(conv.noise_const.clone()),
                    Noise::Seeded(seed) => {
                        let v = normal_vec(seed, layer, n * r * r);
                        Tensor::from_vec(v, (n, r * r), &Device::Cpu).map(Some)
                    }
                    Noise::Field { seed, x, y } => {
                        let v = field_window(seed, layer, x, y, r).repeat(n);
                        Tensor::from_vec(v, (n, r * r), &Device::Cpu).map(Some)
                    }
                }
            };
            let w = |k: usize| ws.narrow(1, k, 1)?.squeeze(1)?.contiguous();
            let mut h = match (&blk.constant, &blk.conv0) {
                (Some(c), _) => c.unsqueeze(0)?.repeat((n, 1, 1, 1))?,
                (None, Some(conv0)) => {
                    let prev = x
                        .take()
                        .ok_or_else(|| candle_core::Error::Msg("no input".into()))?;
                    let nz = noise_for(conv0, layer)?;
                    layer += 1;
                    let y = conv0.forward(&prev, &w(i)?, nz, be)?;
                    i += 1;
                    y
                }
                (None, None) => candle_core::bail!("block {} has no input", blk.res),
            };
            let nz = noise_for(&blk.conv1, layer)?;
            layer += 1;
            h = blk.conv1.forward(&h, &w(i)?, nz, be)?;
            i += 1;
            // toRGB shares its w with the next block's first convolution.
            let y = blk
                .torgb
                .forward(&h, &w(i.min(self.num_ws - 1))?, None, be)?;
            let mut out = match img {
                None => y,
                Some(prev) => (upsample2x(&prev, be)? + y)?,
            };
            if let Some((dx, dimg)) = feature.filter(|(dx, _)| dx.dim(3).ok() == Some(blk.res)) {
                h = (h + dx)?;
                out = (out + dimg)?;
            }
            img = Some(out);
            x = Some(h);
        }
        img.ok_or_else(|| candle_core::Error::Msg("the generator has no blocks".into()))
    }
}
