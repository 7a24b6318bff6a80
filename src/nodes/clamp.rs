//! `Clamp(input, min, max)`: heights limited to at least `min` and at most
//! `max` metres (either may be left out): a sea floor, a plateau's top, a
//! heightfield fitted into an engine's height range. Void cells stay void;
//! the grid, cell size and georeferencing are the input's.

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::Result;
use crate::graph::node::FieldError;

/// Heights limited to [`min`, `max`] metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Clamp {
    pub input: String,
    #[serde(default)]
    pub min: Option<f32>,
    #[serde(default)]
    pub max: Option<f32>,
}

impl Kind for Clamp {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        match (self.min, self.max) {
            (None, None) => Err(("min", "give min, max or both (metres)".into())),
            (Some(v), _) if !v.is_finite() => {
                Err(("min", format!("min must be a number, not {v}")))
            }
            (_, Some(v)) if !v.is_finite() => {
                Err(("max", format!("max must be a number, not {v}")))
            }
            (Some(lo), Some(hi)) if lo > hi => {
                Err(("max", format!("max ({hi}) must be at least min ({lo})")))
            }
            _ => Ok(()),
        }
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        let mut hf = super::heightfield(inputs[0])?.clone();
        let (lo, hi) = (
            self.min.unwrap_or(f32::NEG_INFINITY),
            self.max.unwrap_or(f32::INFINITY),
        );
        // Void cells hold a placeholder height; clamping it is harmless.
        for v in hf.data_mut() {
            *v = v.clamp(lo, hi);
        }
        Ok(Value::Heightfield(hf))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heightfield::Heightfield;

    #[test]
    fn clamps_to_the_bounds_given_and_refuses_crossed_ones() {
        let hf = Heightfield::new(3, 1, vec![-5.0, 10.0, 50.0], 30.0).unwrap();
        let node = |min, max| Clamp {
            input: "a".into(),
            min,
            max,
        };
        let ctx = RunContext::uncached(std::path::Path::new("."));
        let run = |n: Clamp| {
            let v = Value::Heightfield(hf.clone());
            n.run(&ctx, &[&v])
                .unwrap()
                .as_heightfield()
                .unwrap()
                .data()
                .to_vec()
        };
        assert_eq!(run(node(Some(0.0), Some(20.0))), [0.0, 10.0, 20.0]);
        assert_eq!(run(node(None, Some(20.0))), [-5.0, 10.0, 20.0]);
        assert_eq!(run(node(Some(0.0), None)), [0.0, 10.0, 50.0]);
        assert_eq!(node(Some(5.0), Some(1.0)).check().unwrap_err().0, "max");
        assert_eq!(node(None, None).check().unwrap_err().0, "min");
        assert_eq!(node(Some(f32::NAN), None).check().unwrap_err().0, "min");
    }
}
