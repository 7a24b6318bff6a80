//! `Retarget(input, reference, mean_range)`: histogram matching to a
//! reference, of a heightfield or of each tile to the matching reference tile
//! (cached patch by patch).

use rayon::prelude::*;

use super::RunContext;
use crate::error::{Error, Result};
use crate::graph::Value;
use crate::heightfield::Heightfield;
use crate::terrain::retarget::{match_histogram, match_mean_range};

pub const VERSION: u32 = 1;

fn one(a: &Heightfield, r: &Heightfield, mean_range: bool) -> Result<Heightfield> {
    if mean_range {
        match_mean_range(a, r)
    } else {
        match_histogram(a, r)
    }
}

pub fn run(
    ctx: &RunContext<'_>,
    input: &Value,
    reference: &Value,
    mean_range: bool,
) -> Result<Value> {
    match (input, reference) {
        (Value::Tiling(a), Value::Tiling(r)) => {
            if a.layout != r.layout {
                return Err(Error::parameter(
                    "input and reference are tiled differently (patch size or extent)",
                ));
            }
            let patches = a
                .patches
                .par_iter()
                .zip(&r.patches)
                .map(|(p, q)| ctx.per_patch(&[p, q], &[], || one(p, q, mean_range)))
                .collect::<Result<Vec<_>>>()?;
            Ok(Value::Tiling(a.with_patches(patches)?))
        }
        (a, r) => Ok(Value::Heightfield(one(
            super::heightfield(a)?,
            super::heightfield(r)?,
            mean_range,
        )?)),
    }
}
