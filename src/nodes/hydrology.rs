//! `Breach(input)` and `FillDepressions(input)`: the drainage-consistent DEMs
//! of complete breaching (Lindsay 2016) and priority-flood filling (Barnes et
//! al. 2014). The volumes they move are in `Export(metrics: …)`.

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::Result;
use crate::terrain::hydrology::{breach_depressions, fill_depressions};

/// Complete breaching (Lindsay 2016): every depression drained by lowering a
/// path to its outlet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Breach {
    pub input: String,
}

impl Kind for Breach {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        Ok(Value::Heightfield(
            breach_depressions(super::heightfield(inputs[0])?).0,
        ))
    }
}

/// Priority-flood depression filling (Barnes et al. 2014).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FillDepressions {
    pub input: String,
}

impl Kind for FillDepressions {
    const VERSION: u32 = 1;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        Ok(Value::Heightfield(
            fill_depressions(super::heightfield(inputs[0])?).0,
        ))
    }
}
