//! `Load(path)`: reads a heightfield file (any format of [`crate::io`]).

use std::path::Path;

use crate::error::Result;
use crate::graph::Value;

pub const VERSION: u32 = 1;

/// Reads `path` into a value.
pub fn run(path: &Path) -> Result<Value> {
    crate::io::read(path).map(Value::Heightfield)
}
