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

use std::path::Path;

use super::latent::whole_noise;
use super::super_resolve::{DRAINAGE, patch_noise_seed, super_resolve};
use super::{RunContext, latent_value, models};
use crate::error::{Error, Result};
use crate::graph::{Digest, Value};

/// 4: the drainage stage; 5: its last, shorter step; 6: SuperResolve's
/// version 7 (25 steps, the diffusivity in proportion to the cell size);
/// 7: SuperResolve's version 8 (the coarse stage spares the channels);
/// 8: its version 9 (the drainage stage routes on the basin graph); 9: its
/// version 10 (the stitch's wider low band).
pub const VERSION: u32 = 9;

#[allow(clippy::too_many_arguments)]
pub fn run(
    ctx: &RunContext<'_>,
    coarse: &Path,
    fine: &Path,
    input: &Value,
    style: Option<&Value>,
    level: Option<usize>,
    noise_seed: Option<u64>,
    drainage: Option<f64>,
) -> Result<Value> {
    let (c, f) = (models::get(coarse)?, models::get(fine)?);
    let ratio = c.card.cell_size_m / f.card.cell_size_m;
    if !(ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-6) {
        return Err(Error::parameter(format!(
            "the coarse model's cell size ({} m, {}) must be a whole multiple of the fine \
             model's ({} m, {})",
            c.card.cell_size_m,
            coarse.display(),
            f.card.cell_size_m,
            fine.display()
        )));
    }
    let style = style.map(latent_value).transpose()?;
    let noise = patch_noise_seed(noise_seed);
    let drainage = drainage.unwrap_or(DRAINAGE);
    let structure = match input {
        Value::Latent(l) => {
            c.check_latent(l)?;
            // As the Generate node: the stored noise maps unless seeded.
            c.generate(&[l], whole_noise(noise_seed))?.remove(0)
        }
        Value::Heightfield(hf) => super_resolve(
            ctx,
            &c,
            hf,
            None,
            None,
            noise,
            drainage,
            &[stage(b"coarse")],
        )?,
        other => {
            return Err(Error::parameter(format!(
                "a heightfield or a latent was expected, not a {}",
                other.kind()
            )));
        }
    };
    super_resolve(
        ctx,
        &f,
        &structure,
        style,
        level,
        noise,
        drainage,
        &[stage(b"fine")],
    )
    .map(Value::Heightfield)
}

fn stage(name: &[u8]) -> Digest {
    let mut h = blake3::Hasher::new();
    h.update(b"styledem-cascade-stage");
    h.update(name);
    *h.finalize().as_bytes()
}
