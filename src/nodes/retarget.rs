//! `Retarget(input, reference, mean_range)`: histogram matching to a
//! reference, of a heightfield or of each tile to the matching reference tile
//! (cached patch by patch).

use rayon::prelude::*;

use serde::{Deserialize, Serialize};

use super::{HF_OR_TILES, Input, Kind, RunContext, Ty, Value, input, per_patch, same};
use crate::error::{Error, Result};
use crate::graph::node::FieldError;
use crate::heightfield::Heightfield;
use crate::terrain::retarget::{match_histogram, match_mean_range};

/// Gives `input` the elevation distribution of `reference`: exact histogram
/// matching, or (`mean_range: true`) only mean and range; of two
/// heightfields, or patch by patch of two tilings of one layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Retarget {
    pub input: String,
    pub reference: String,
    #[serde(default)]
    pub mean_range: bool,
}

impl Kind for Retarget {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![
            input("input", &self.input, HF_OR_TILES),
            input("reference", &self.reference, HF_OR_TILES),
        ]
    }

    fn output_type(
        &self,
        _: &std::path::Path,
        inputs: &[Ty],
    ) -> std::result::Result<Ty, FieldError> {
        same("reference", &inputs[0], &inputs[1], "input and reference")
    }

    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        run(ctx, inputs[0], inputs[1], self.mean_range)
    }

    /// Of two tilings, patch by patch; of heightfields, whole.
    fn patch_stages(&self, inputs: &[Ty]) -> usize {
        inputs
            .first()
            .is_some_and(|t| t.kind == super::ValueType::Tiling) as usize
    }
}

fn one(a: &Heightfield, r: &Heightfield, mean_range: bool) -> Result<Heightfield> {
    if mean_range {
        match_mean_range(a, r)
    } else {
        match_histogram(a, r)
    }
}

fn run(ctx: &RunContext<'_>, input: &Value, reference: &Value, mean_range: bool) -> Result<Value> {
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
                .enumerate()
                .map(|(k, (p, q))| {
                    per_patch(ctx, k, &[p, q], &[], ctx.assemble(), || {
                        one(p, q, mean_range)
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            // A shard's share: the other shards' patches are not here yet.
            let patches: Option<Vec<_>> = patches.into_iter().collect();
            let patches = patches.filter(|_| ctx.assemble()).ok_or(Error::Deferred)?;
            Ok(Value::Tiling(a.with_patches(patches)?))
        }
        (a, r) => Ok(Value::Heightfield(one(
            super::heightfield(a)?,
            super::heightfield(r)?,
            mean_range,
        )?)),
    }
}
