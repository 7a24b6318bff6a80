//! The latent nodes: `Sample(model, seed, truncation, range)`,
//! `Encode(input, model, refine)`, `Generate(latent, model, noise_seed)` and
//! `StyleMix(structure, style, level)` (`Lerp` on latents is in [`super::blend`]).
//! Models come from the process-wide store ([`super::models`]).

use std::path::Path;

use crate::error::Result;
use crate::graph::Value;
use crate::nets::{Latent, Noise, Refine};

use super::{heightfield, latent_value, models};

/// 2: the convolution kernels sum in a new order (row-tap GEMMs).
/// 3: Encode's refinement adds the slope, curvature and depression terms
/// and steps at learning rate 0.1.
/// 4: the refinement's learning rate ramps up and settles (peak 0.2).
/// 5: the refinement refines an encoder's feature correction with W+, and
/// runs of fewer than 100 steps peak at a rate in proportion.
pub const VERSION: u32 = 5;

/// Elevation range of a sampled latent when the graph gives none, in metres.
pub const DEFAULT_RANGE: (f32, f32) = (0.0, 1000.0);

pub fn default_truncation() -> f32 {
    0.7
}

pub fn check_sample(
    truncation: f32,
    range: Option<(f32, f32)>,
) -> std::result::Result<(), (&'static str, String)> {
    if !(truncation.is_finite() && (0.0..=2.0).contains(&truncation)) {
        return Err(("truncation", "truncation must be between 0 and 2".into()));
    }
    if let Some((lo, hi)) = range
        && !(lo.is_finite() && hi.is_finite() && hi > lo)
    {
        return Err((
            "range",
            format!("range ({lo}, {hi}) must be two numbers, low then high"),
        ));
    }
    Ok(())
}

pub fn sample(
    model: &Path,
    seed: u64,
    truncation: f32,
    range: Option<(f32, f32)>,
) -> Result<Value> {
    let m = models::get(model)?;
    m.sample(seed, truncation, range.unwrap_or(DEFAULT_RANGE))
        .map(Value::Latent)
}

pub fn encode(model: &Path, input: &Value, refine: usize) -> Result<Value> {
    let m = models::get(model)?;
    let hf = heightfield(input)?;
    Ok(Value::Latent(
        m.encode(&[hf], Refine::steps(refine))?.remove(0),
    ))
}

pub fn generate(model: &Path, latent: &Value, noise_seed: Option<u64>) -> Result<Value> {
    let m = models::get(model)?;
    let l = latent_value(latent)?;
    Ok(Value::Heightfield(
        m.generate(&[l], whole_noise(noise_seed))?.remove(0),
    ))
}

/// The noise of one whole generated terrain: the model's stored maps, or
/// fresh maps from `noise_seed` when given.
pub(crate) fn whole_noise(noise_seed: Option<u64>) -> Noise {
    noise_seed.map_or(Noise::Const, Noise::Seeded)
}

pub fn style_mix(structure: &Value, style: &Value, level: usize) -> Result<Value> {
    Latent::style_mix(latent_value(structure)?, latent_value(style)?, level).map(Value::Latent)
}
