//! `Resample(input, cell_size | width + height)`: bicubic when enlarging,
//! area-averaging when shrinking, georeferencing kept consistent.

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::Result;
use crate::graph::node::FieldError;
use crate::terrain::{resample_to_cell_size, resample_to_size};

/// Resamples to square cells of `cell_size` metres, or to `width`×`height`
/// cells over the same extent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resample {
    pub input: String,
    #[serde(default)]
    pub cell_size: Option<f64>,
    #[serde(default)]
    pub width: Option<usize>,
    #[serde(default)]
    pub height: Option<usize>,
}

impl Kind for Resample {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        check(self.cell_size, self.width, self.height)
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        run(inputs[0], self.cell_size, self.width, self.height)
    }
}

fn check(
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

fn run(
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
