//! `Tile(input, size)` and `Stitch(tiles, method, blend)`: the paper's
//! half-overlapping patches ((2k−1)² of `size`², the input padded by
//! reflection), and their reassembly with the minimum-error boundary cut
//! (or a feathered blend), cropped back to the input's extent. Across each
//! cut the detail is blended over `blend` cells and the two sides' low
//! bands over an eighth of the overlap (at least `blend`).

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, TILES, Ty, Value, ValueType, input};
use crate::error::{Error, Result};
use crate::graph::node::FieldError;
use crate::terrain::tiling::{stitch, stitch_feathered, tile};

/// 2: the low bands blended over an eighth of the overlap.
const VERSION: u32 = 2;

/// Cuts `input` into (2k−1)² half-overlapping `size`×`size` patches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tile {
    pub input: String,
    pub size: usize,
}

impl Kind for Tile {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn output_type(&self, _: &std::path::Path, _: &[Ty]) -> std::result::Result<Ty, FieldError> {
        Ok(Ty::plain(ValueType::Tiling))
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        let size = self.size;
        if size < 2 || !size.is_multiple_of(2) {
            return Err(("size", format!("size {size} must be even and at least 2")));
        }
        // Sizes no grid can have, refused before any input is read.
        crate::heightfield::check_size(size as u64, size as u64)
            .map(|_| ())
            .map_err(|e| ("size", format!("a {size}² patch: {e}")))
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        tile(super::heightfield(inputs[0])?, self.size).map(Value::Tiling)
    }
}

/// Reassembles patches into a heightfield of the tiled input's extent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stitch {
    pub tiles: String,
    #[serde(default)]
    pub method: StitchMethod,
    #[serde(default = "default_blend")]
    pub blend: usize,
}

impl Kind for Stitch {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("tiles", &self.tiles, TILES)]
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        let tiles = inputs[0];
        let t = tiles.as_tiles().ok_or_else(|| {
            Error::parameter(format!("a tiling was expected, not a {}", tiles.kind()))
        })?;
        match self.method {
            StitchMethod::Cut => stitch(t, self.blend),
            StitchMethod::Feather => stitch_feathered(t),
        }
        .map(Value::Heightfield)
    }
}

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
