//! `Crop(input, x, y, width, height)`: a window of the input, in cells from
//! its top-left corner, with georeferencing moved to the window's corner.

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::Result;
use crate::graph::node::FieldError;

/// A `width`×`height` window whose top-left cell is (`x`, `y`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crop {
    pub input: String,
    pub x: usize,
    pub y: usize,
    pub width: usize,
    pub height: usize,
}

impl Kind for Crop {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        let Crop {
            x,
            y,
            width,
            height,
            ..
        } = *self;
        if x.checked_add(width).is_none() || y.checked_add(height).is_none() {
            return Err((
                "x",
                format!("the window {width}×{height} at ({x}, {y}) lies beyond any grid"),
            ));
        }
        if width == 0 || height == 0 {
            return Err(("width", "the window must be at least 1×1".into()));
        }
        crate::heightfield::check_size(width as u64, height as u64)
            .map(|_| ())
            .map_err(|e| ("width", format!("the window: {e}")))
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        super::heightfield(inputs[0])?
            .crop(self.x, self.y, self.width, self.height)
            .map(Value::Heightfield)
    }
}
