//! The latent nodes: `Sample(model, seed, truncation, range)`,
//! `Encode(input, model, refine)`, `Generate(latent, model, noise_seed)` and
//! `StyleMix(structure, style, level)` (`Lerp` on latents is in [`super::blend`]).
//! Models come from the process-wide store ([`super::models`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, LATENT, RunContext, Ty, Value, input, latent_of, same};
use super::{heightfield, latent_value, models};
use crate::error::Result;
use crate::graph::node::FieldError;
use crate::nets::{Latent, Noise, Refine};

/// 2: the convolution kernels sum in a new order (row-tap GEMMs).
/// 3: Encode's refinement adds the slope, curvature and depression terms
/// and steps at learning rate 0.1.
/// 4: the refinement's learning rate ramps up and settles (peak 0.2).
/// 5: the refinement refines an encoder's feature correction with W+, and
/// runs of fewer than 100 steps peak at a rate in proportion.
const VERSION: u32 = 5;

/// Elevation range of a sampled latent when the graph gives none, in metres.
pub const DEFAULT_RANGE: (f32, f32) = (0.0, 1000.0);

pub fn default_truncation() -> f32 {
    0.7
}

/// A latent from a seed: z drawn from `seed`, mapped to w and truncated
/// towards the mean by `truncation` (ψ, 1 = none); the terrain generated
/// from it spans `range` metres (default 0 to 1000).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sample {
    pub model: String,
    pub seed: u64,
    #[serde(default = "default_truncation")]
    pub truncation: f32,
    #[serde(default)]
    pub range: Option<(f32, f32)>,
}

impl Kind for Sample {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        Vec::new()
    }

    fn output_type(&self, graph_dir: &Path, _: &[Ty]) -> std::result::Result<Ty, FieldError> {
        Ok(latent_of(graph_dir, &self.model))
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        models::files(&graph_dir.join(&self.model), false)
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        let (truncation, range) = (self.truncation, self.range);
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

    fn models_mut(&mut self) -> Vec<&mut String> {
        vec![&mut self.model]
    }

    fn run(&self, ctx: &RunContext<'_>, _: &[&Value]) -> Result<Value> {
        let m = models::get(&ctx.graph_dir.join(&self.model))?;
        m.sample(
            self.seed,
            self.truncation,
            self.range.unwrap_or(DEFAULT_RANGE),
        )
        .map(Value::Latent)
    }
}

/// The latent of a heightfield of the model's patch size, by the model's
/// encoder; it keeps the input's elevation range and georeferencing.
/// `refine: N` then takes N Adam steps on W+ through the generator towards
/// the input (a closer reconstruction that keeps the input's slope and
/// curvature distributions and its drainage; about 50 ms a step for the
/// shipped 128² model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Encode {
    pub input: String,
    pub model: String,
    #[serde(default)]
    pub refine: usize,
}

impl Kind for Encode {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn output_type(&self, graph_dir: &Path, _: &[Ty]) -> std::result::Result<Ty, FieldError> {
        Ok(latent_of(graph_dir, &self.model))
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        models::files(&graph_dir.join(&self.model), true)
    }

    fn models_mut(&mut self) -> Vec<&mut String> {
        vec![&mut self.model]
    }

    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        let m = models::get(&ctx.graph_dir.join(&self.model))?;
        let hf = heightfield(inputs[0])?;
        Ok(Value::Latent(
            m.encode(&[hf], Refine::steps(self.refine))?.remove(0),
        ))
    }
}

/// The terrain of a latent, in metres at the model's cell size. Noise maps
/// are the model's stored ones, or fresh ones from `noise_seed`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generate {
    pub latent: String,
    pub model: String,
    #[serde(default)]
    pub noise_seed: Option<u64>,
}

impl Kind for Generate {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("latent", &self.latent, LATENT)]
    }

    fn output_type(&self, graph_dir: &Path, inputs: &[Ty]) -> std::result::Result<Ty, FieldError> {
        same(
            "model",
            &latent_of(graph_dir, &self.model),
            &inputs[0],
            "the model and the latent's model",
        )
        .map(|_| Ty::plain(super::ValueType::Heightfield))
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        models::files(&graph_dir.join(&self.model), false)
    }

    fn models_mut(&mut self) -> Vec<&mut String> {
        vec![&mut self.model]
    }

    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        let m = models::get(&ctx.graph_dir.join(&self.model))?;
        let l = latent_value(inputs[0])?;
        Ok(Value::Heightfield(
            m.generate(&[l], whole_noise(self.noise_seed))?.remove(0),
        ))
    }
}

/// W+ layers 0..level from `structure` and level.. from `style`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StyleMix {
    pub structure: String,
    pub style: String,
    pub level: usize,
}

impl Kind for StyleMix {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![
            input("structure", &self.structure, LATENT),
            input("style", &self.style, LATENT),
        ]
    }

    fn output_type(&self, _: &Path, inputs: &[Ty]) -> std::result::Result<Ty, FieldError> {
        same("style", &inputs[0], &inputs[1], "structure and style")
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        Latent::style_mix(
            latent_value(inputs[0])?,
            latent_value(inputs[1])?,
            self.level,
        )
        .map(Value::Latent)
    }
}

/// The noise of one whole generated terrain: the model's stored maps, or
/// fresh maps from `noise_seed` when given.
pub(crate) fn whole_noise(noise_seed: Option<u64>) -> Noise {
    noise_seed.map_or(Noise::Const, Noise::Seeded)
}
