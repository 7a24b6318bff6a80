//! `Maps(input, layer)`: a derived layer of a heightfield
//! ([`crate::terrain::maps`]): slope or aspect (degrees), curvature (1/km),
//! flow accumulation (m²), the topographic wetness index, or a height or
//! slope band (0…1). Takes a heightfield without voids; returns the layer on
//! the same grid and georeferencing, to export as a texture mask (`Export`
//! with `tiles: (kind: Mask, …)`), a GeoTIFF, or to blend with.

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::Result;
use crate::graph::node::FieldError;
use crate::terrain::maps::{Layer, map};

/// A derived layer (slope, aspect, curvature, flow accumulation, wetness, a
/// height or slope band).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Maps {
    pub input: String,
    pub layer: Layer,
}

impl Kind for Maps {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        self.layer.check().map_err(|e| ("layer", e))
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        Ok(Value::Heightfield(map(
            super::heightfield(inputs[0])?,
            self.layer,
        )?))
    }
}
