//! Node kinds, one file each, registered here in one place: the [`Node`] enum
//! is the graph format's vocabulary (RON's `Kind(field: …)` syntax), and the
//! methods below tell the engine each kind's inputs, output type and
//! implementation version. Only [`load`] and [`export`] touch files.

pub mod blend;
pub mod export;
pub mod fill_voids;
pub mod load;
pub mod resample;
pub mod retarget;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::graph::{Value, ValueType};

pub use export::{CompressionParam, SampleTypeParam};

/// A node of a graph file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Node {
    /// Reads a heightfield file (any format styledem reads), relative to the
    /// graph file's directory.
    Load { path: String },
    /// Resamples to square cells of `cell_size` metres, or to `width`×`height`
    /// cells over the same extent.
    Resample {
        input: String,
        #[serde(default)]
        cell_size: Option<f64>,
        #[serde(default)]
        width: Option<usize>,
        #[serde(default)]
        height: Option<usize>,
    },
    /// Fills void cells by multigrid membrane inpainting.
    FillVoids { input: String },
    /// Gives `input` the elevation distribution of `reference`: exact
    /// histogram matching, or (`mean_range: true`) only mean and range.
    Retarget {
        input: String,
        reference: String,
        #[serde(default)]
        mean_range: bool,
    },
    /// (1 − alpha)·a + alpha·b.
    Lerp { a: String, b: String, alpha: f32 },
    /// `a` where the brush strokes paint nothing, `b` where they paint fully
    /// (the style brush); stroke coordinates are in cells of `a`.
    MaskBlend {
        a: String,
        b: String,
        strokes: Vec<crate::terrain::blend::Stroke>,
    },
    /// Writes its input to `path` (relative to the output directory) when the
    /// content changed, and optionally a hillshade preview PNG.
    Export {
        input: String,
        path: String,
        #[serde(default)]
        preview: Option<String>,
        #[serde(default)]
        sample_type: Option<SampleTypeParam>,
        #[serde(default)]
        compression: Option<CompressionParam>,
    },
}

/// Every node kind's name, for "did you mean" suggestions.
pub const KINDS: &[&str] = &[
    "Load",
    "Resample",
    "FillVoids",
    "Retarget",
    "Lerp",
    "MaskBlend",
    "Export",
];

/// One input of a node: the field that names it, the node it names, and the
/// value type it accepts.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a> {
    pub field: &'static str,
    pub node: &'a str,
    pub accepts: ValueType,
}

/// What a node needs from the engine when it runs.
pub struct RunContext<'a> {
    /// The graph file's directory: `Load` paths are relative to it.
    pub graph_dir: &'a Path,
}

impl Node {
    pub fn kind(&self) -> &'static str {
        match self {
            Node::Load { .. } => "Load",
            Node::Resample { .. } => "Resample",
            Node::FillVoids { .. } => "FillVoids",
            Node::Retarget { .. } => "Retarget",
            Node::Lerp { .. } => "Lerp",
            Node::MaskBlend { .. } => "MaskBlend",
            Node::Export { .. } => "Export",
        }
    }

    /// Implementation version: bumped when a kind's output changes for the
    /// same inputs, so cached values of the old implementation are not reused.
    pub fn version(&self) -> u32 {
        match self {
            Node::Load { .. } => load::VERSION,
            Node::Resample { .. } => resample::VERSION,
            Node::FillVoids { .. } => fill_voids::VERSION,
            Node::Retarget { .. } => retarget::VERSION,
            Node::Lerp { .. } | Node::MaskBlend { .. } => blend::VERSION,
            Node::Export { .. } => export::VERSION,
        }
    }

    pub fn inputs(&self) -> Vec<Input<'_>> {
        fn hf<'a>(field: &'static str, node: &'a str) -> Input<'a> {
            Input {
                field,
                node,
                accepts: ValueType::Heightfield,
            }
        }
        match self {
            Node::Load { .. } => vec![],
            Node::Resample { input, .. }
            | Node::FillVoids { input }
            | Node::Export { input, .. } => {
                vec![hf("input", input)]
            }
            Node::Retarget {
                input, reference, ..
            } => vec![hf("input", input), hf("reference", reference)],
            Node::Lerp { a, b, .. } | Node::MaskBlend { a, b, .. } => vec![hf("a", a), hf("b", b)],
        }
    }

    pub fn output_type(&self) -> ValueType {
        ValueType::Heightfield
    }

    /// Files the node reads, whose bytes are part of its cache key.
    pub fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        match self {
            Node::Load { path } => vec![graph_dir.join(path)],
            _ => vec![],
        }
    }

    /// Checks parameters that the types alone do not constrain; returns the
    /// offending field and why.
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        match self {
            Node::Resample {
                cell_size,
                width,
                height,
                ..
            } => resample::check(*cell_size, *width, *height),
            Node::Lerp { alpha, .. } if !alpha.is_finite() => {
                Err(("alpha", "alpha must be a number".into()))
            }
            _ => Ok(()),
        }
    }

    /// Computes the node's value from its inputs' values (in [`Self::inputs`] order).
    pub fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        match self {
            Node::Load { path } => load::run(&ctx.graph_dir.join(path)),
            Node::Resample {
                cell_size,
                width,
                height,
                ..
            } => resample::run(inputs[0], *cell_size, *width, *height),
            Node::FillVoids { .. } => fill_voids::run(inputs[0]),
            Node::Retarget { mean_range, .. } => retarget::run(inputs[0], inputs[1], *mean_range),
            Node::Lerp { alpha, .. } => blend::lerp(inputs[0], inputs[1], *alpha),
            Node::MaskBlend { strokes, .. } => blend::mask_blend(inputs[0], inputs[1], strokes),
            // The engine writes exports; the node's value is its input's.
            Node::Export { .. } => Ok(inputs[0].clone()),
        }
    }
}
