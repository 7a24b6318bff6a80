//! `FillVoids(input)`: replaces void cells by multigrid membrane inpainting.

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::Result;

/// Fills void cells by multigrid membrane inpainting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FillVoids {
    pub input: String,
}

impl Kind for FillVoids {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        let mut hf = super::heightfield(inputs[0])?.clone();
        crate::terrain::fill_voids(&mut hf)?;
        Ok(Value::Heightfield(hf))
    }
}
