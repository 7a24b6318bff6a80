//! `Crop(input, x, y, width, height)`: a window of the input, in cells from
//! its top-left corner, with georeferencing moved to the window's corner.

use crate::error::Result;
use crate::graph::Value;

pub const VERSION: u32 = 1;

pub fn run(input: &Value, x: usize, y: usize, width: usize, height: usize) -> Result<Value> {
    super::heightfield(input)?
        .crop(x, y, width, height)
        .map(Value::Heightfield)
}
