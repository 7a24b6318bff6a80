//! `Tile(input, size)` and `Stitch(tiles, method, blend)`: the paper's
//! half-overlapping patches ((2k−1)² of `size`², the input padded by
//! reflection), and their reassembly with the minimum-error boundary cut
//! (or a feathered blend), cropped back to the input's extent. Across each
//! cut the detail is blended over `blend` cells and the two sides' low
//! bands over an eighth of the overlap (at least `blend`).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::graph::Value;
use crate::terrain::tiling::{stitch, stitch_feathered, tile};

/// 2: the low bands blended over an eighth of the overlap.
pub const VERSION: u32 = 2;

/// How Stitch joins overlapping patches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum StitchMethod {
    /// Minimum-error boundary cut (Efros & Freeman 2001), blended across the cut.
    #[default]
    Cut,
    /// Weighted (tent) blend of all overlapping patches.
    Feather,
}

pub fn default_blend() -> usize {
    2
}

pub fn run_tile(input: &Value, size: usize) -> Result<Value> {
    tile(super::heightfield(input)?, size).map(Value::Tiling)
}

pub fn run_stitch(tiles: &Value, method: StitchMethod, blend: usize) -> Result<Value> {
    let t = tiles.as_tiles().ok_or_else(|| {
        Error::parameter(format!("a tiling was expected, not a {}", tiles.kind()))
    })?;
    match method {
        StitchMethod::Cut => stitch(t, blend),
        StitchMethod::Feather => stitch_feathered(t),
    }
    .map(Value::Heightfield)
}
