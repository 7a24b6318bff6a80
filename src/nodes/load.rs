//! `Load(path, range, cell_size)`: reads a heightfield file (any format of
//! [`crate::io`]); `range` and `cell_size` say what a 16-bit PNG or RAW
//! heightmap's codes mean where no sidecar does.

use std::path::Path;

use crate::error::Result;
use crate::graph::Value;

/// 2: 16-bit heightmaps without a sidecar need their range and cell size
/// stated; an 8-bit PNG's top code is the range's top.
pub const VERSION: u32 = 2;

/// Reads `path` into a value.
pub fn run(path: &Path, stated: &crate::io::sidecar::Stated) -> Result<Value> {
    crate::io::read_with(path, stated).map(Value::Heightfield)
}
