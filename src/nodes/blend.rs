//! `Lerp(a, b, alpha)` and `MaskBlend(a, b, strokes)` on heightfields.

use crate::error::Result;
use crate::graph::Value;
use crate::terrain::blend::{self, Stroke};

pub const VERSION: u32 = 1;

pub fn lerp(a: &Value, b: &Value, alpha: f32) -> Result<Value> {
    let (Value::Heightfield(a), Value::Heightfield(b)) = (a, b);
    blend::lerp(a, b, alpha).map(Value::Heightfield)
}

pub fn mask_blend(a: &Value, b: &Value, strokes: &[Stroke]) -> Result<Value> {
    let (Value::Heightfield(a), Value::Heightfield(b)) = (a, b);
    let mask = blend::paint(strokes, a.width(), a.height());
    blend::mask_blend(a, b, &mask).map(Value::Heightfield)
}
