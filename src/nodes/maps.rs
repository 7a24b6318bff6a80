//! `Maps(input, layer)`: a derived layer of a heightfield
//! ([`crate::terrain::maps`]): slope or aspect (degrees), curvature (1/km),
//! flow accumulation (m²), the topographic wetness index, or a height or
//! slope band (0…1). Takes a heightfield without voids; returns the layer on
//! the same grid and georeferencing, to export as a texture mask (`Export`
//! with `tiles: (kind: Mask, …)`), a GeoTIFF, or to blend with.

use crate::error::Result;
use crate::graph::Value;
use crate::terrain::maps::{Layer, map};

pub const VERSION: u32 = 1;

pub fn run(input: &Value, layer: Layer) -> Result<Value> {
    Ok(Value::Heightfield(map(super::heightfield(input)?, layer)?))
}
