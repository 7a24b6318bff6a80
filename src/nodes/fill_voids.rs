//! `FillVoids(input)`: replaces void cells by multigrid membrane inpainting.

use crate::error::Result;
use crate::graph::Value;

pub const VERSION: u32 = 1;

pub fn run(input: &Value) -> Result<Value> {
    let hf = super::heightfield(input)?;
    let mut hf = hf.clone();
    crate::terrain::fill_voids(&mut hf)?;
    Ok(Value::Heightfield(hf))
}
