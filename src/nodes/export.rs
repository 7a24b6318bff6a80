//! `Export(input, path)`: writes a value to a file (format from the
//! extension), atomically, optionally with a preview PNG beside it.

use std::path::Path;

use crate::error::Result;
use crate::graph::Value;
use crate::io::WriteOptions;

/// Writes `value` to `path`, and its preview to `preview` when given.
pub fn run(
    value: &Value,
    path: &Path,
    options: &WriteOptions,
    preview: Option<&Path>,
) -> Result<()> {
    match value {
        Value::Heightfield(hf) => {
            crate::io::write(hf, path, options)?;
            if let Some(p) = preview {
                crate::io::preview::write(hf, p, None)?;
            }
            Ok(())
        }
    }
}
