//! The pSp encoder (Richardson et al. 2021) for heightfields: a residual
//! feature pyramid down to res/16 with coarse (res/16), medium (res/8) and
//! fine (res/4) maps joined by nearest upsampling and 1×1 laterals, and one
//! map-to-style head per W+ layer (stride-2 convolutions to 1×1, then a linear
//! layer), predicting offsets from w_avg. The same architecture as
//! `training/styledem_train/encoder.py`, loading its exported tensors by name.

use std::sync::Arc;

use candle_core::Tensor;
use rayon::prelude::*;

use super::card::ModelCard;
use super::kernels::Act;
use super::ops::{Backend, ConvWeights};
use super::weights::Weights;
use crate::error::Result;

/// Layers `0..COARSE_END` read the coarse map, `..MEDIUM_END` the medium one,
/// the rest the fine one (as in the trainer).
const COARSE_END: usize = 3;
const MEDIUM_END: usize = 7;

struct Stage {
    conv0: Arc<ConvWeights>,
    conv1: Arc<ConvWeights>,
    skip: Arc<ConvWeights>,
}

struct Head {
    convs: Vec<Arc<ConvWeights>>,
    linear_w: Tensor,
    linear_b: Tensor,
}

/// The feature head (see the trainer's `FeatureHead`): from the pyramid map
/// at `res` and the input box-averaged to `res`², the generator's feature
/// correction there. A `residual` head also reads the input minus the
/// generator's normalised output for the predicted W+, box-averaged alike,
/// and adds that residual, in the generator's raw units, to its skip-image
/// correction: the skip path is linear, so this puts the input's shape at
/// scales of res/`res` cells and more into the output, and the learnt part
/// changes it where the input's own shape is not the terrain's (sketches).
struct FeatureHead {
    res: usize,
    residual: bool,
    conv0: Arc<ConvWeights>,
    conv1: Arc<ConvWeights>,
    to_x: Arc<ConvWeights>,
    to_img: Arc<ConvWeights>,
}

/// An encoder's output for a batch: W+ `[n, num_ws, w_dim]` and, with a
/// feature head, the correction `(dx [n, C, R, R], dimg [n, 1, R, R])`.
pub type Encoded = (Tensor, Option<(Tensor, Tensor)>);

/// W+ `[n, num_ws, w_dim]` → the generator's raw output `[n, 1, res, res]`
/// (const noise): what a residual feature head compares the input with.
pub type Synthesize<'a> = dyn Fn(&Tensor) -> candle_core::Result<Tensor> + Sync + 'a;

/// Whether and how a forward pass runs the feature head.
#[derive(Clone, Copy)]
enum HeadMode<'a> {
    Skip,
    Plain,
    Residual(&'a Synthesize<'a>),
}

/// The encoder network.
pub struct Encoder {
    pub resolution: usize,
    pub num_ws: usize,
    input: Arc<ConvWeights>,
    stages: Vec<Stage>,
    lat1: Arc<ConvWeights>,
    lat2: Arc<ConvWeights>,
    heads: Vec<Head>,
    feature: Option<FeatureHead>,
    w_avg: Tensor,
    backend: Backend,
}

const LRELU: Act = Act::LeakyRelu { gain: 1.0 };

impl Encoder {
    pub(crate) fn load(card: &ModelCard, weights: &Weights) -> Result<Self> {
        let ch = &card.encoder_channels;
        let conv = |name: &str, cin: usize, cout: usize, k: usize, stride: usize, bias: bool| {
            let w = weights.get(&format!("{name}.weight"), &[cout, cin, k, k])?;
            let b = if bias {
                Some(weights.get(&format!("{name}.bias"), &[cout])?)
            } else {
                None
            };
            ConvWeights::new(w, b, stride)
                .map(Arc::new)
                .map_err(|e| weights.error(format!("{name}: {e}")))
        };
        let input = conv("input", 1, ch[0], 3, 1, true)?;
        let mut stages = Vec::new();
        for i in 0..4 {
            let (ci, co) = (ch[i], ch[i + 1]);
            stages.push(Stage {
                conv0: conv(&format!("body{i}.conv0"), ci, co, 3, 1, true)?,
                conv1: conv(&format!("body{i}.conv1"), co, co, 3, 2, true)?,
                skip: conv(&format!("body{i}.skip"), ci, co, 1, 2, false)?,
            });
        }
        let (c1, c2, c3) = (ch[2], ch[3], ch[4]);
        let lat1 = conv("lat1", c1, c3, 1, 1, true)?;
        let lat2 = conv("lat2", c2, c3, 1, 1, true)?;
        let res = card.resolution;
        let mut heads = Vec::new();
        for k in 0..card.num_ws {
            let size = if k < COARSE_END {
                res / 16
            } else if k < MEDIUM_END {
                res / 8
            } else {
                res / 4
            };
            let n = size.trailing_zeros() as usize;
            let mut convs = Vec::new();
            for j in 0..n {
                convs.push(conv(&format!("style{k}.conv{j}"), c3, c3, 3, 2, true)?);
            }
            heads.push(Head {
                convs,
                linear_w: weights.get(&format!("style{k}.linear.weight"), &[card.w_dim, c3])?,
                linear_b: weights.get(&format!("style{k}.linear.bias"), &[card.w_dim])?,
            });
        }
        let feature = match card.feature_shape() {
            None => None,
            Some((fr, fc)) => {
                let hidden = weights
                    .shape_of("feature.conv0.weight")
                    .map(|s| s[0])
                    .ok_or_else(|| weights.error("tensor feature.conv0.weight is missing"))?;
                let residual = card.encoder_feature_residual;
                Some(FeatureHead {
                    res: fr,
                    residual,
                    conv0: conv(
                        "feature.conv0",
                        c3 + 1 + usize::from(residual),
                        hidden,
                        3,
                        1,
                        true,
                    )?,
                    conv1: conv("feature.conv1", hidden, hidden, 3, 1, true)?,
                    to_x: conv("feature.to_x", hidden, fc, 1, 1, true)?,
                    to_img: conv("feature.to_img", hidden, 1, 1, 1, true)?,
                })
            }
        };
        Ok(Encoder {
            resolution: res,
            feature,
            num_ws: card.num_ws,
            input,
            stages,
            lat1,
            lat2,
            heads,
            w_avg: weights.get("w_avg", &[card.w_dim])?,
            backend: Backend::Fast,
        })
    }

    pub fn set_backend(&mut self, backend: Backend) {
        self.backend = backend;
    }

    /// Heights `[n, 1, res, res]`, each normalised to −1..1 → W+ `[n, num_ws,
    /// w_dim]`, without the feature correction (the head is not run: see
    /// [`Self::forward_full`]).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        Ok(self.forward_with(x, HeadMode::Skip)?.0)
    }

    /// W+ and, with a feature head, the feature correction. A residual head
    /// needs the generator: see [`Self::forward_full_with`].
    pub fn forward_full(&self, x: &Tensor) -> candle_core::Result<Encoded> {
        self.forward_with(x, HeadMode::Plain)
    }

    /// As [`Self::forward_full`], with `synthesize` (W+ → the generator's raw
    /// output `[n, 1, res, res]`, const noise) for a residual head, which
    /// reads the input minus what the W+ path alone gives.
    pub fn forward_full_with(
        &self,
        x: &Tensor,
        synthesize: &Synthesize<'_>,
    ) -> candle_core::Result<Encoded> {
        self.forward_with(x, HeadMode::Residual(synthesize))
    }

    /// Whether the feature head reads the W+ path's residual.
    pub fn residual_head(&self) -> bool {
        self.feature.as_ref().is_some_and(|f| f.residual)
    }

    fn forward_with(&self, x: &Tensor, mode: HeadMode<'_>) -> candle_core::Result<Encoded> {
        let (_, c, h, w) = x.dims4()?;
        if c != 1 || h != self.resolution || w != self.resolution {
            candle_core::bail!(
                "the encoder takes [n, 1, {r}, {r}] inputs, got [_, {c}, {h}, {w}]",
                r = self.resolution
            );
        }
        let head = match (&self.feature, mode) {
            (None, _) | (_, HeadMode::Skip) => None,
            (Some(f), HeadMode::Plain) if f.residual => candle_core::bail!(
                "this encoder's feature head reads the generator's output (forward_full_with)"
            ),
            (Some(f), mode) => Some((f, mode)),
        };
        let (n, threads) = (x.dim(0)?, rayon::current_num_threads());
        // A large batch runs as one part per thread: the layers' own
        // parallel splits cost more than they gain at this size.
        let part = if self.backend == Backend::Fast && threads > 1 && n >= 2 * threads {
            n.div_ceil(threads)
        } else {
            n
        };
        let slices: Vec<(usize, usize)> = (0..n.div_ceil(part))
            .map(|i| (i * part, part.min(n - i * part)))
            .collect();
        let parts = slices
            .par_iter()
            .map(|&(at, len)| self.pyramid(&x.narrow(0, at, len)?, head.map(|h| h.0.res)))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let ws = if parts.len() == 1 {
            parts[0].0.clone()
        } else {
            Tensor::cat(&parts.iter().map(|p| &p.0).collect::<Vec<_>>(), 0)?
        };
        let Some((f, mode)) = head else {
            return Ok((ws, None));
        };
        // The residual of the whole batch (the generator runs on the batch
        // the caller gave, whatever the thread count), then the head part by
        // part, as the pyramid ran.
        let raw = match mode {
            HeadMode::Residual(synthesize) if f.residual => Some(synthesize(&ws)?),
            _ => None,
        };
        let outs = slices
            .par_iter()
            .zip(&parts)
            .map(|(&(at, len), p)| {
                let src = p.1.as_ref().ok_or_else(|| {
                    candle_core::Error::Msg("no pyramid map at the feature resolution".into())
                })?;
                let r = raw.as_ref().map(|r| r.narrow(0, at, len)).transpose()?;
                self.feature_head(f, &x.narrow(0, at, len)?, src, r.as_ref())
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let feature = if outs.len() == 1 {
            outs.into_iter().next()
        } else {
            Some((
                Tensor::cat(&outs.iter().map(|p| &p.0).collect::<Vec<_>>(), 0)?,
                Tensor::cat(&outs.iter().map(|p| &p.1).collect::<Vec<_>>(), 0)?,
            ))
        };
        Ok((ws, feature))
    }

    fn feature_head(
        &self,
        f: &FeatureHead,
        input: &Tensor,
        src: &Tensor,
        raw: Option<&Tensor>,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let be = self.backend;
        let k = self.resolution / f.res;
        let mut parts = vec![src.clone(), input.avg_pool2d(k)?];
        // The residual, normalised as the input is, and its half-span (the
        // factor to the generator's raw units), per sample.
        let residual = match raw {
            None => None,
            Some(raw) => {
                let flat = raw.flatten_from(1)?;
                let lo = flat.min_keepdim(1)?;
                let span = (flat.max_keepdim(1)? - &lo)?.maximum(1e-6)?;
                let norm = ((flat.broadcast_sub(&lo)?.broadcast_div(&span)? * 2.0)? - 1.0)?;
                let e = (input - norm.reshape(raw.shape())?)?.avg_pool2d(k)?;
                parts.push(e.clone());
                Some((e, (span * 0.5)?.reshape(((), 1, 1, 1))?))
            }
        };
        let h = Tensor::cat(&parts, 1)?;
        let h = f.conv0.forward(&h, LRELU, be)?;
        let h = f.conv1.forward(&h, LRELU, be)?;
        let mut dimg = f.to_img.forward(&h, Act::None, be)?;
        if let Some((e, half_span)) = residual {
            dimg = (dimg + e.broadcast_mul(&half_span)?)?;
        }
        Ok((f.to_x.forward(&h, Act::None, be)?, dimg))
    }

    /// W+ of a part of the batch and, for `feature_res`, the pyramid map
    /// at that resolution (the feature head's input).
    fn pyramid(
        &self,
        input: &Tensor,
        feature_res: Option<usize>,
    ) -> candle_core::Result<(Tensor, Option<Tensor>)> {
        let be = self.backend;
        let mut x = self.input.forward(input, LRELU, be)?;
        let mut feats = Vec::with_capacity(4);
        for s in &self.stages {
            // lrelu((skip(x) + conv1(lrelu(conv0(x)))) · √½)
            let skip = s.skip.forward(&x, Act::None, be)?;
            let b = s.conv0.forward(&x, LRELU, be)?;
            x = s
                .conv1
                .forward_residual(&b, &skip, std::f32::consts::FRAC_1_SQRT_2, LRELU, be)?;
            feats.push(x.clone());
        }
        let up = |t: &Tensor| {
            let (_, _, h, w) = t.dims4()?;
            t.upsample_nearest2d(2 * h, 2 * w)
        };
        let p3 = feats[3].clone();
        let p2 = (up(&p3)? + self.lat2.forward(&feats[2], Act::None, be)?)?;
        let p1 = (up(&p2)? + self.lat1.forward(&feats[1], Act::None, be)?)?;
        // The heads are independent and small: run them side by side.
        let ws = self
            .heads
            .par_iter()
            .enumerate()
            .map(|(k, head)| {
                let mut t = if k < COARSE_END {
                    p3.clone()
                } else if k < MEDIUM_END {
                    p2.clone()
                } else {
                    p1.clone()
                };
                for c in &head.convs {
                    t = c.forward(&t, LRELU, be)?;
                }
                t.flatten_from(1)?
                    .matmul(&head.linear_w.t()?)?
                    .broadcast_add(&head.linear_b)
            })
            .collect::<candle_core::Result<Vec<Tensor>>>()?;
        let ws = Tensor::stack(&ws, 1)?.broadcast_add(&self.w_avg.reshape((1, 1, ()))?)?;
        let src = match feature_res {
            None => None,
            Some(res) => Some(
                [p1, p2, p3]
                    .into_iter()
                    .find(|p| p.dim(3).ok() == Some(res))
                    .ok_or_else(|| {
                        candle_core::Error::Msg("no pyramid map at the feature resolution".into())
                    })?,
            ),
        };
        Ok((ws, src))
    }
}
