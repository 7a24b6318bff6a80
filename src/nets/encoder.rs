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
/// correction there.
struct FeatureHead {
    res: usize,
    conv0: Arc<ConvWeights>,
    conv1: Arc<ConvWeights>,
    to_x: Arc<ConvWeights>,
    to_img: Arc<ConvWeights>,
}

/// An encoder's output for a batch: W+ `[n, num_ws, w_dim]` and, with a
/// feature head, the correction `(dx [n, C, R, R], dimg [n, 1, R, R])`.
pub type Encoded = (Tensor, Option<(Tensor, Tensor)>);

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
                Some(FeatureHead {
                    res: fr,
                    conv0: conv("feature.conv0", c3 + 1, hidden, 3, 1, true)?,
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
        Ok(self.forward_with(x, false)?.0)
    }

    /// W+ and, with a feature head, the feature correction.
    pub fn forward_full(&self, x: &Tensor) -> candle_core::Result<Encoded> {
        self.forward_with(x, true)
    }

    /// W+ and, where `head` is set and the encoder has a feature head, the
    /// feature correction.
    fn forward_with(&self, x: &Tensor, head: bool) -> candle_core::Result<Encoded> {
        let (_, c, h, w) = x.dims4()?;
        if c != 1 || h != self.resolution || w != self.resolution {
            candle_core::bail!(
                "the encoder takes [n, 1, {r}, {r}] inputs, got [_, {c}, {h}, {w}]",
                r = self.resolution
            );
        }
        let (n, threads) = (x.dim(0)?, rayon::current_num_threads());
        if self.backend == Backend::Fast && threads > 1 && n >= 2 * threads {
            // A large batch runs as one part per thread: the layers' own
            // parallel splits cost more than they gain at this size.
            let part = n.div_ceil(threads);
            let parts = (0..n.div_ceil(part))
                .into_par_iter()
                .map(|i| self.forward_part(&x.narrow(0, i * part, part.min(n - i * part))?, head))
                .collect::<candle_core::Result<Vec<_>>>()?;
            let ws = Tensor::cat(&parts.iter().map(|p| &p.0).collect::<Vec<_>>(), 0)?;
            let feature = match parts
                .iter()
                .map(|p| p.1.as_ref())
                .collect::<Option<Vec<_>>>()
            {
                Some(f) if !f.is_empty() => Some((
                    Tensor::cat(&f.iter().map(|p| &p.0).collect::<Vec<_>>(), 0)?,
                    Tensor::cat(&f.iter().map(|p| &p.1).collect::<Vec<_>>(), 0)?,
                )),
                _ => None,
            };
            return Ok((ws, feature));
        }
        self.forward_part(x, head)
    }

    fn forward_part(&self, input: &Tensor, head: bool) -> candle_core::Result<Encoded> {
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
        let feature = match self.feature.as_ref().filter(|_| head) {
            None => None,
            Some(f) => {
                let src = [&p1, &p2, &p3]
                    .into_iter()
                    .find(|p| p.dim(3).ok() == Some(f.res))
                    .ok_or_else(|| {
                        candle_core::Error::Msg("no pyramid map at the feature resolution".into())
                    })?;
                let pooled = input.avg_pool2d(self.resolution / f.res)?;
                let h = Tensor::cat(&[src, &pooled], 1)?;
                let h = f.conv0.forward(&h, LRELU, be)?;
                let h = f.conv1.forward(&h, LRELU, be)?;
                Some((
                    f.to_x.forward(&h, Act::None, be)?,
                    f.to_img.forward(&h, Act::None, be)?,
                ))
            }
        };
        Ok((ws, feature))
    }
}
