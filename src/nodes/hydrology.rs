//! `Breach(input)` and `FillDepressions(input)`: the drainage-consistent DEMs
//! of complete breaching (Lindsay 2016) and priority-flood filling (Barnes et
//! al. 2014). The volumes they move are in `Export(metrics: …)`.

use crate::error::Result;
use crate::graph::Value;
use crate::terrain::hydrology::{breach_depressions, fill_depressions};

pub const VERSION: u32 = 1;

pub fn breach(input: &Value) -> Result<Value> {
    Ok(Value::Heightfield(
        breach_depressions(super::heightfield(input)?).0,
    ))
}

pub fn fill(input: &Value) -> Result<Value> {
    Ok(Value::Heightfield(
        fill_depressions(super::heightfield(input)?).0,
    ))
}
