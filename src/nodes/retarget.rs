//! `Retarget(input, reference, mean_range)`: histogram matching to a reference.

use crate::error::Result;
use crate::graph::Value;
use crate::terrain::retarget::{match_histogram, match_mean_range};

pub const VERSION: u32 = 1;

pub fn run(input: &Value, reference: &Value, mean_range: bool) -> Result<Value> {
    let (a, r) = (super::heightfield(input)?, super::heightfield(reference)?);
    let out = if mean_range {
        match_mean_range(a, r)?
    } else {
        match_histogram(a, r)?
    };
    Ok(Value::Heightfield(out))
}
