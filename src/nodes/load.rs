//! `Load(path, range, cell_size)`: reads a heightfield file (any format of
//! [`crate::io`]); `range` and `cell_size` say what a 16-bit PNG or RAW
//! heightmap's codes mean where no sidecar does.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Input, Kind, RunContext, Value};
use crate::error::Result;
use crate::graph::node::FieldError;
use crate::io::sidecar::Stated;

/// Reads a heightfield file (any format styledem reads), relative to the
/// graph file's directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Load {
    pub path: String,
    /// A 16-bit PNG or RAW heightmap's heights of code 0 and the top code,
    /// in metres (required without its sidecar; replaces the sidecar's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<(f64, f64)>,
    /// Its cell size in metres (likewise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cell_size: Option<f64>,
}

impl Load {
    fn stated(&self) -> Stated {
        Stated {
            range: self.range,
            cell_size: self.cell_size,
        }
    }
}

impl Kind for Load {
    /// 2: 16-bit heightmaps without a sidecar need their range and cell size
    /// stated; an 8-bit PNG's top code is the range's top.
    const VERSION: u32 = 2;

    fn inputs(&self) -> Vec<Input<'_>> {
        Vec::new()
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        let p = graph_dir.join(&self.path);
        // A 16-bit heightmap's sidecar decides its heights too.
        let sc = crate::io::sidecar::sidecar_path(&p);
        let heightmap = matches!(
            crate::io::Format::from_path(&p),
            Ok(crate::io::Format::Png16 | crate::io::Format::Raw16)
        );
        if heightmap && sc.is_file() {
            vec![p, sc]
        } else {
            vec![p]
        }
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        self.stated().check()
    }

    fn run(&self, ctx: &RunContext<'_>, _: &[&Value]) -> Result<Value> {
        crate::io::read_with(&ctx.graph_dir.join(&self.path), &self.stated())
            .map(Value::Heightfield)
    }
}
