//! `SuperResolve(input, model, style, level, noise_seed)`: the paper's patch
//! pipeline. The input is enlarged to the model's cell size (bicubic), cut
//! into the (2k−1)² half-overlapping patches of the model's size, and each
//! patch is encoded, optionally style-mixed with `style` from `level` on,
//! generated, and retargeted to its input patch by histogram matching (which
//! restores its elevations); the patches are stitched with the minimum-error
//! boundary cut. The output has the input's extent and georeferencing at the
//! model's cell size. Each patch is cached on its own.

use std::path::Path;

use rayon::prelude::*;

use super::{RunContext, heightfield, latent_value, models};
use crate::error::{Error, Result};
use crate::graph::Value;
use crate::nets::{Latent, Noise};
use crate::terrain::retarget::match_histogram;
use crate::terrain::tiling::{stitch, tile};

pub const VERSION: u32 = 1;

/// Cells blended across each stitching cut.
const BLEND: usize = 2;

pub fn run(
    ctx: &RunContext<'_>,
    model: &Path,
    input: &Value,
    style: Option<&Value>,
    level: Option<usize>,
    noise_seed: Option<u64>,
) -> Result<Value> {
    let m = models::get(model)?;
    let hf = heightfield(input)?;
    if hf.void_count() > 0 {
        return Err(Error::parameter(
            "the input has voids; fill them first (FillVoids)",
        ));
    }
    let style = style.map(latent_value).transpose()?;
    if let Some(s) = style {
        m.check_latent(s)?;
    }
    let level = level.unwrap_or(m.card.num_ws / 2);
    if level > m.card.num_ws {
        return Err(Error::parameter(format!(
            "level {level} is beyond the model's {} W+ layers",
            m.card.num_ws
        )));
    }
    let noise = noise_seed.map_or(Noise::Const, Noise::Seeded);
    let enlarged = crate::terrain::to_square_cells(hf, Some(m.card.cell_size_m))?;
    let tiles = tile(&enlarged, m.card.resolution)?;
    let shared: Vec<crate::graph::Digest> = style
        .map(|s| Value::Latent(s.clone()).digest())
        .into_iter()
        .collect();
    let patches = tiles
        .patches
        .par_iter()
        .map(|patch| {
            ctx.per_tile(&[patch], &shared, || {
                let mut lat = m.encode(&[patch])?.remove(0);
                if let Some(s) = style {
                    lat = Latent::style_mix(&lat, s, level)?;
                }
                let generated = m.generate(&[&lat], noise)?.remove(0);
                let mut out = match_histogram(&generated, patch)?;
                out.set_georef(patch.georef().copied());
                Ok(out)
            })
        })
        .collect::<Result<Vec<_>>>()?;
    stitch(&tiles.with_patches(patches)?, BLEND).map(Value::Heightfield)
}
