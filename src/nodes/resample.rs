//! `Resample(input, cell_size | width + height)`: bicubic when enlarging,
//! area-averaging when shrinking, georeferencing kept consistent.

use crate::error::Result;
use crate::graph::Value;
use crate::terrain::{resample_to_cell_size, resample_to_size};

pub const VERSION: u32 = 1;

pub fn check(
    cell_size: Option<f64>,
    width: Option<usize>,
    height: Option<usize>,
) -> std::result::Result<(), (&'static str, String)> {
    match (cell_size, width, height) {
        (Some(c), None, None) if c.is_finite() && c > 0.0 => Ok(()),
        (Some(c), None, None) => Err(("cell_size", format!("cell_size must be positive, not {c}"))),
        (None, Some(w), Some(h)) if w > 0 && h > 0 => Ok(()),
        (None, Some(_), Some(_)) => Err(("width", "width and height must be at least 1".into())),
        (Some(_), _, _) => Err((
            "cell_size",
            "give either cell_size or width and height, not both".into(),
        )),
        (None, Some(_), None) => Err(("width", "width needs height too".into())),
        (None, None, Some(_)) => Err(("height", "height needs width too".into())),
        (None, None, None) => Err(("input", "give cell_size, or width and height".into())),
    }
}

pub fn run(
    input: &Value,
    cell_size: Option<f64>,
    width: Option<usize>,
    height: Option<usize>,
) -> Result<Value> {
    let hf = super::heightfield(input)?;
    let out = match (cell_size, width, height) {
        (Some(c), _, _) => resample_to_cell_size(hf, c)?,
        (None, Some(w), Some(h)) => resample_to_size(hf, w, h)?,
        _ => {
            return Err(crate::Error::Parameter(
                "Resample needs cell_size, or width and height".into(),
            ));
        }
    };
    Ok(Value::Heightfield(out))
}
