//! `Lerp(a, b, alpha)` on heightfields or on latents, and
//! `MaskBlend(a, b, strokes)` on heightfields.

use crate::error::{Error, Result};
use crate::graph::Value;
use crate::nets::Latent;
use crate::terrain::blend::{self, Stroke};

pub const VERSION: u32 = 1;

pub fn lerp(a: &Value, b: &Value, alpha: f32) -> Result<Value> {
    match (a, b) {
        (Value::Heightfield(a), Value::Heightfield(b)) => {
            blend::lerp(a, b, alpha).map(Value::Heightfield)
        }
        (Value::Latent(a), Value::Latent(b)) => Latent::lerp(a, b, alpha).map(Value::Latent),
        (a, b) => Err(Error::parameter(format!(
            "a is a {} but b is a {}",
            a.kind(),
            b.kind()
        ))),
    }
}

pub fn mask_blend(a: &Value, b: &Value, strokes: &[Stroke]) -> Result<Value> {
    let (a, b) = (super::heightfield(a)?, super::heightfield(b)?);
    let mask = blend::paint(strokes, a.width(), a.height());
    blend::mask_blend(a, b, &mask).map(Value::Heightfield)
}
