//! `SuperResolve(input, model, style, level, noise_seed, drainage)`: the
//! paper's super-resolution, [`crate::pipeline::super_resolve()`] on the
//! model, each patch cached on its own by the engine.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, LATENT, RunContext, Ty, Value, input, latent_of, same};
use super::{heightfield, latent_value, models};
use crate::digest::Digest;
use crate::error::Result;
use crate::graph::node::FieldError;
use crate::heightfield::Heightfield;
use crate::pipeline::{DRAINAGE, Options, PatchCache, patch_noise_seed};

/// The paper's super-resolution: `input` enlarged to the model's cell size,
/// tiled into half-overlapping patches, each encoded (optionally style-mixed
/// with `style` from `level` on), generated and retargeted to its input
/// patch, then stitched with the minimum-error cut. Each patch takes its
/// window of one noise field drawn from `noise_seed` (0 unless given).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuperResolve {
    pub input: String,
    pub model: String,
    #[serde(default)]
    pub style: Option<String>,
    #[serde(default)]
    pub level: Option<usize>,
    #[serde(default)]
    pub noise_seed: Option<u64>,
    /// The drainage stage's strength (see [`crate::pipeline::drain`]): 0
    /// leaves it out; 1
    /// unless given.
    #[serde(default)]
    pub drainage: Option<f64>,
}

/// Refuses a drainage strength that is not a number ≥ 0.
pub(crate) fn check_drainage(drainage: Option<f64>) -> std::result::Result<(), FieldError> {
    match drainage {
        Some(d) if !(d.is_finite() && d >= 0.0) => Err((
            "drainage",
            format!("drainage must be a number ≥ 0 (0: no drainage stage), not {d}"),
        )),
        _ => Ok(()),
    }
}

impl Kind for SuperResolve {
    /// 5: the drainage stage; 6: its last, shorter step; 7: 25 steps, the
    /// diffusivity in proportion to the cell size; 8: on coarse cells, the
    /// stage's back-projection spares the channels; 9: the stage routes
    /// flow on the basin graph; 10: the patches' low bands blended over an
    /// eighth of the overlap.
    const VERSION: u32 = 10;

    fn inputs(&self) -> Vec<Input<'_>> {
        let mut v = vec![input("input", &self.input, HF)];
        if let Some(s) = &self.style {
            v.push(input("style", s, LATENT));
        }
        v
    }

    fn output_type(&self, graph_dir: &Path, inputs: &[Ty]) -> std::result::Result<Ty, FieldError> {
        if let Some(style) = inputs.get(1) {
            same(
                "style",
                &latent_of(graph_dir, &self.model),
                style,
                "the model and the style's model",
            )?;
        }
        Ok(Ty::plain(super::ValueType::Heightfield))
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        models::files(&graph_dir.join(&self.model), true)
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        check_drainage(self.drainage)
    }

    /// One round of patches.
    fn patch_stages(&self, _: &[Ty]) -> usize {
        1
    }

    fn models_mut(&mut self) -> Vec<&mut String> {
        vec![&mut self.model]
    }

    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        let m = models::lazy(&ctx.graph_dir.join(&self.model))?;
        let style = inputs.get(1).map(|v| latent_value(v)).transpose()?;
        let opts = Options {
            assemble: ctx.assemble(),
            ..options(style, self.level, self.noise_seed, self.drainage)
        };
        crate::pipeline::super_resolve(&m, heightfield(inputs[0])?, &opts, &Patches(ctx))
            .map(Value::Heightfield)
    }
}

/// The pipeline's options from a node's fields: the style's digest keys
/// every patch.
pub(crate) fn options<'a>(
    style: Option<&'a crate::nets::Latent>,
    level: Option<usize>,
    noise_seed: Option<u64>,
    drainage: Option<f64>,
) -> Options<'a> {
    Options {
        style,
        level,
        noise: patch_noise_seed(noise_seed),
        drainage: drainage.unwrap_or(DRAINAGE),
        key: style
            .map(|s| Value::Latent(s.clone()).digest())
            .into_iter()
            .collect(),
        assemble: true,
    }
}

/// The engine's per-patch cache, as the pipelines take it.
pub(crate) struct Patches<'a, 'b>(pub &'a RunContext<'b>);

impl PatchCache for Patches<'_, '_> {
    fn patch(
        &self,
        index: usize,
        parts: &[&Heightfield],
        key: &[Digest],
        whole: bool,
        make: &dyn Fn() -> Result<Heightfield>,
    ) -> Result<Option<Heightfield>> {
        super::per_patch(self.0, index, parts, key, whole, make)
    }

    fn prefetch(&self, patches: &[(usize, Vec<&Heightfield>, Vec<Digest>)], whole: bool) {
        let patches: Vec<_> = patches
            .iter()
            .map(|(index, parts, key)| {
                let digests = parts.iter().map(|p| super::heightfield_digest(p)).collect();
                (*index, digests, key.clone())
            })
            .collect();
        self.0.prefetch(&patches, whole);
    }

    fn sharded(&self) -> bool {
        self.0.sharded()
    }

    fn stage(
        &self,
        parts: &[&Heightfield],
        key: &[Digest],
        patches: &dyn Fn() -> Result<usize>,
        make: &dyn Fn() -> Result<Heightfield>,
    ) -> Result<Heightfield> {
        let digests: Vec<Digest> = parts.iter().map(|p| super::heightfield_digest(p)).collect();
        let v = self
            .0
            .stage(&digests, key, patches, || make().map(Value::Heightfield))?;
        super::cached_heightfield(v, "stage")
    }
}
