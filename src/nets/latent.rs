//! W+ latents and the exact operations on them: style mixing and
//! interpolation. A latent names its model by digest, so operations on
//! latents of different models are refused.

use crate::error::{Error, Result};
use crate::graph::Digest;
use crate::heightfield::GeoRef;

/// A W+ latent: one w per synthesis layer.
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
}

impl Latent {
    fn check_same_model(&self, other: &Latent, op: &str) -> Result<()> {
        if self.model != other.model || self.num_ws != other.num_ws || self.w_dim != other.w_dim {
            return Err(Error::parameter(format!(
                "{op}: the latents come from different models ({}… and {}…)",
                &crate::graph::value::hex(&self.model)[..12],
                &crate::graph::value::hex(&other.model)[..12]
            )));
        }
        Ok(())
    }

    /// Layers `0..level` from `structure`, `level..num_ws` from `style` (the
    /// paper's u₀…u_{i−1} with v_i…v_{n−1}); range and georeferencing follow
    /// `structure`.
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
        Ok(Latent {
            ws,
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
        Ok(Latent {
            ws: a.ws.iter().zip(&b.ws).map(|(&u, &v)| mix(u, v)).collect(),
            range: (mix(a.range.0, b.range.0), mix(a.range.1, b.range.1)),
            ..a.clone()
        })
    }
}
