//! `Cascade(input, coarse, fine, style, level, noise_seed, drainage)`: the paper's
//! cascade (its 30 m → 5 m; ours 540 m → 90 m). The coarse model makes the
//! large-scale structure: from a latent of the coarse model it generates a
//! patch; from a heightfield (a sketch, a low-resolution DEM) it
//! super-resolves it at the coarse cell size, so that a rough input gets
//! realistic large forms. The fine model then super-resolves that to its own
//! cell size, optionally with detail style-mixed from `style` (a latent of
//! the fine model) from `level` on. Any pair of models works whose cell sizes
//! divide (coarse = n × fine). Both super-resolution stages end with the
//! drainage stage (`drainage`, as SuperResolve's): the coarse one so that
//! the fine model gets valleys that drain to build its detail on (without it
//! the fine stage's back-projection keeps the coarse stage's pits), the fine
//! one for its own detail. Both stages cache every patch on its own, so an
//! edit recomputes only the coarse patches it touches and the fine patches
//! whose input changed: with the drainage stage, those downstream of the
//! edit too (drainage is not local); with `drainage: 0.0`, only the ones
//! over the recomputed coarse patches.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::super_resolve::{Patches, check_drainage, options};
use super::{ANY, Input, Kind, LATENT, RunContext, Ty, Value, ValueType, input, latent_of, same};
use super::{latent_value, models};
use crate::error::{Error, Result};
use crate::graph::node::FieldError;
use crate::pipeline::{Structure, cascade};

/// The paper's cascade: the `coarse` model makes the large-scale structure
/// of `input` (generates a latent of it, or super-resolves a heightfield at
/// its cell size), then the `fine` model super-resolves that (optionally
/// style-mixed with `style`, a latent of `fine`, from `level` on). The
/// coarse cell size must be a whole multiple of the fine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cascade {
    pub input: String,
    pub coarse: String,
    pub fine: String,
    #[serde(default)]
    pub style: Option<String>,
    #[serde(default)]
    pub level: Option<usize>,
    #[serde(default)]
    pub noise_seed: Option<u64>,
    /// As SuperResolve's, at both stages.
    #[serde(default)]
    pub drainage: Option<f64>,
}

impl Kind for Cascade {
    /// 4: the drainage stage; 5: its last, shorter step; 6: SuperResolve's
    /// version 7 (25 steps, the diffusivity in proportion to the cell
    /// size); 7: SuperResolve's version 8 (the coarse stage spares the
    /// channels); 8: its version 9 (the drainage stage routes on the basin
    /// graph); 9: its version 10 (the stitch's wider low band).
    const VERSION: u32 = 9;

    fn inputs(&self) -> Vec<Input<'_>> {
        let mut v = vec![input("input", &self.input, ANY)];
        if let Some(s) = &self.style {
            v.push(input("style", s, LATENT));
        }
        v
    }

    fn output_type(&self, graph_dir: &Path, inputs: &[Ty]) -> std::result::Result<Ty, FieldError> {
        if inputs[0].kind == ValueType::Latent {
            same(
                "input",
                &latent_of(graph_dir, &self.coarse),
                &inputs[0],
                "the coarse model and the input's model",
            )?;
        }
        if let Some(style) = inputs.get(1) {
            same(
                "style",
                &latent_of(graph_dir, &self.fine),
                style,
                "the fine model and the style's model",
            )?;
        }
        Ok(Ty::plain(ValueType::Heightfield))
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        let mut f = models::files(&graph_dir.join(&self.coarse), true);
        f.extend(models::files(&graph_dir.join(&self.fine), true));
        f
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        check_drainage(self.drainage)
    }

    /// The coarse stage's patches, then (on the coarse stage stitched and drained) the fine stage's.
    /// Of a heightfield: the coarse patches, then the fine ones (on the
    /// coarse stage stitched); of a latent, the coarse stage is generated
    /// whole.
    fn patch_stages(&self, inputs: &[Ty]) -> usize {
        match inputs.first().map(|t| t.kind) {
            Some(super::ValueType::Latent) => 1,
            _ => 2,
        }
    }

    fn models_mut(&mut self) -> Vec<&mut String> {
        vec![&mut self.coarse, &mut self.fine]
    }

    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        run(
            ctx,
            &ctx.graph_dir.join(&self.coarse),
            &ctx.graph_dir.join(&self.fine),
            inputs[0],
            inputs.get(1).copied(),
            self.level,
            self.noise_seed,
            self.drainage,
        )
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    ctx: &RunContext<'_>,
    coarse: &Path,
    fine: &Path,
    input: &Value,
    style: Option<&Value>,
    level: Option<usize>,
    noise_seed: Option<u64>,
    drainage: Option<f64>,
) -> Result<Value> {
    // The networks load when a patch needs them: a round of shards whose
    // coarse patches are all in the cache reads only the coarse card.
    let (c, f) = (models::lazy(coarse)?, models::lazy(fine)?);
    use crate::pipeline::Networks;
    let ratio = c.card().cell_size_m / f.card().cell_size_m;
    if !(ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-6) {
        return Err(Error::parameter(format!(
            "the coarse model's cell size ({} m, {}) must be a whole multiple of the fine \
             model's ({} m, {})",
            c.card().cell_size_m,
            coarse.display(),
            f.card().cell_size_m,
            fine.display()
        )));
    }
    let style = style.map(latent_value).transpose()?;
    let structure = match input {
        Value::Latent(l) => Structure::Latent(l, noise_seed),
        Value::Heightfield(hf) => Structure::Heightfield(hf),
        other => {
            return Err(Error::parameter(format!(
                "a heightfield or a latent was expected, not a {}",
                other.kind()
            )));
        }
    };
    let opts = crate::pipeline::Options {
        assemble: ctx.assemble(),
        ..options(style, level, noise_seed, drainage)
    };
    cascade(&c, &f, structure, &opts, &Patches(ctx)).map(Value::Heightfield)
}
