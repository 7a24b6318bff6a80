//! W+ latents and the exact operations on them: style mixing and
//! interpolation. A latent names its model by digest, so operations on
//! latents of different models are refused.

use crate::digest::Digest;
use crate::error::{Error, Result};
use crate::heightfield::GeoRef;

/// The feature correction that an encoder with a feature head predicts: added
/// to the generator's features and skip image after its block at `res` (a
/// residual head's skip-image part holds the input's pooled residual against
/// the W+ path's output, in the generator's raw units, plus what it learnt).
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    pub res: usize,
    pub channels: usize,
    /// `[channels, res, res]`, row-major.
    pub x: Vec<f32>,
    /// `[res, res]`.
    pub img: Vec<f32>,
}

impl Feature {
    /// No correction, of the given shape.
    pub fn zeros(res: usize, channels: usize) -> Feature {
        Feature {
            res,
            channels,
            x: vec![0.0; channels * res * res],
            img: vec![0.0; res * res],
        }
    }
}

/// A W+ latent: one w per synthesis layer, and from an encoder with a feature
/// head, its feature correction.
#[derive(Debug, Clone, PartialEq)]
pub struct Latent {
    /// The digest of the model whose W space this is.
    pub model: Digest,
    pub num_ws: usize,
    pub w_dim: usize,
    /// `[num_ws, w_dim]`, row-major.
    pub ws: Vec<f32>,
    /// Elevation range in metres that −1..1 maps to when generated.
    pub range: (f32, f32),
    /// Georeferencing of what was encoded, kept for the generated terrain.
    pub georef: Option<GeoRef>,
    /// The encoder's feature correction (`None` for a sampled latent, or
    /// a model whose encoder has no feature head).
    pub feature: Option<Feature>,
}

impl Latent {
    fn check_same_model(&self, other: &Latent, op: &str) -> Result<()> {
        if self.model != other.model || self.num_ws != other.num_ws || self.w_dim != other.w_dim {
            return Err(Error::parameter(format!(
                "{op}: the latents come from different models ({}… and {}…)",
                &crate::digest::hex(&self.model)[..12],
                &crate::digest::hex(&other.model)[..12]
            )));
        }
        Ok(())
    }

    /// Layers `0..level` from `structure`, `level..num_ws` from `style` (the
    /// paper's u₀…u_{i−1} with v_i…v_{n−1}); range and georeferencing follow
    /// `structure`. A feature correction follows the latent that gives the
    /// layers it was predicted with (those through its block): `structure`'s
    /// when `level` covers them all, `style`'s otherwise.
    pub fn style_mix(structure: &Latent, style: &Latent, level: usize) -> Result<Latent> {
        structure.check_same_model(style, "StyleMix")?;
        if level > structure.num_ws {
            return Err(Error::parameter(format!(
                "level {level} is beyond the model's {} W+ layers",
                structure.num_ws
            )));
        }
        let cut = level * structure.w_dim;
        let mut ws = structure.ws.clone();
        ws[cut..].copy_from_slice(&style.ws[cut..]);
        let feature = match structure.feature.as_ref().or(style.feature.as_ref()) {
            Some(f) if level >= super::card::ModelCard::layers_through(f.res) => {
                structure.feature.clone()
            }
            Some(_) => style.feature.clone(),
            None => None,
        };
        Ok(Latent {
            ws,
            feature,
            ..structure.clone()
        })
    }

    /// (1 − α)·a + α·b, layer by layer; the range is interpolated too, and
    /// georeferencing follows `a`.
    pub fn lerp(a: &Latent, b: &Latent, alpha: f32) -> Result<Latent> {
        a.check_same_model(b, "Lerp")?;
        let mix = |u: f32, v: f32| {
            if alpha == 0.0 {
                u
            } else if alpha == 1.0 {
                v
            } else {
                (1.0 - alpha) * u + alpha * v
            }
        };
        let lerp = |u: &[f32], v: &[f32]| -> Vec<f32> {
            u.iter().zip(v).map(|(&u, &v)| mix(u, v)).collect()
        };
        // A latent without a feature correction has none: zeros.
        let feature = match (&a.feature, &b.feature) {
            _ if alpha == 0.0 => a.feature.clone(),
            _ if alpha == 1.0 => b.feature.clone(),
            (None, None) => None,
            (fa, fb) => {
                let shape = fa.as_ref().or(fb.as_ref()).map(|f| (f.res, f.channels));
                let (res, channels) = shape.unwrap_or_default();
                let zeros = Feature::zeros(res, channels);
                let (fa, fb) = (fa.as_ref().unwrap_or(&zeros), fb.as_ref().unwrap_or(&zeros));
                if (fa.res, fa.channels) != (fb.res, fb.channels) {
                    return Err(Error::parameter(
                        "Lerp: the latents' feature corrections differ in shape".to_string(),
                    ));
                }
                Some(Feature {
                    res,
                    channels,
                    x: lerp(&fa.x, &fb.x),
                    img: lerp(&fa.img, &fb.img),
                })
            }
        };
        Ok(Latent {
            ws: lerp(&a.ws, &b.ws),
            range: (mix(a.range.0, b.range.0), mix(a.range.1, b.range.1)),
            feature,
            ..a.clone()
        })
    }
}
