//! `Sketch`: a heightfield from vector strokes written in the graph
//! (diffusion curves, [`crate::terrain::sketch`]) or from a painted grayscale
//! PNG (8 or 16 bits) mapped to an elevation range. The image, like `Load`'s
//! file, is read here and hashed into the node's cache key.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Input, Kind, RunContext, Value};
use crate::error::{Error, Result};
use crate::graph::node::FieldError;
use crate::terrain::sketch::{self, Edges, SketchStroke};

/// A heightfield from vector strokes (ridges, valleys, peaks, basins, level
/// sets; diffusion curves) on a `width`×`height` grid, or from a painted
/// grayscale PNG `image` mapped to `range`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sketch {
    #[serde(default)]
    pub width: Option<usize>,
    #[serde(default)]
    pub height: Option<usize>,
    pub cell_size: f64,
    #[serde(default)]
    pub base: f32,
    #[serde(default)]
    pub edges: Edges,
    #[serde(default)]
    pub strokes: Vec<SketchStroke>,
    #[serde(default)]
    pub image: Option<String>,
    #[serde(default)]
    pub range: Option<(f32, f32)>,
}

impl Kind for Sketch {
    /// 2: strokes drawn and solved 4× finer, then averaged onto the cells.
    const VERSION: u32 = 2;

    fn inputs(&self) -> Vec<Input<'_>> {
        Vec::new()
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        self.image.iter().map(|i| graph_dir.join(i)).collect()
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        if !(self.cell_size.is_finite() && self.cell_size > 0.0) {
            Err((
                "cell_size",
                "cell_size must be a positive number of metres".into(),
            ))
        } else if self.image.is_none() && (self.width.is_none() || self.height.is_none()) {
            Err(("width", "a vector sketch needs width and height".into()))
        } else if !self.base.is_finite() {
            Err(("base", "base must be a finite elevation".into()))
        } else if let Some(i) = self.strokes.iter().position(|s| !s.is_finite()) {
            Err((
                "strokes",
                format!(
                    "stroke {} has a coordinate, elevation or size that is not a finite number",
                    i + 1
                ),
            ))
        } else {
            Ok(())
        }
    }

    fn run(&self, ctx: &RunContext<'_>, _: &[&Value]) -> Result<Value> {
        run(
            ctx.graph_dir,
            self.width,
            self.height,
            self.cell_size,
            self.base,
            self.edges,
            &self.strokes,
            self.image.as_deref(),
            self.range,
        )
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    graph_dir: &Path,
    width: Option<usize>,
    height: Option<usize>,
    cell_size: f64,
    base: f32,
    edges: Edges,
    strokes: &[SketchStroke],
    image: Option<&str>,
    range: Option<(f32, f32)>,
) -> Result<Value> {
    let hf = match image {
        Some(img) => {
            let path = graph_dir.join(img);
            let bytes = crate::io::read_file(&path).map_err(|e| Error::io(&path, e))?;
            let (w, h, codes, depth) = crate::io::png16::decode_gray(&bytes, &path)?;
            let max = if depth == png::BitDepth::Sixteen {
                u16::MAX
            } else {
                255
            };
            let (lo, hi) = range.unwrap_or((0.0, 1000.0));
            let hf = sketch::from_image(&codes, w, h, max, lo, hi, cell_size)?;
            match (width, height) {
                (Some(tw), Some(th)) if (tw, th) != (w, h) => {
                    crate::terrain::resample_to_size(&hf, tw, th)?
                }
                _ => hf,
            }
        }
        None => {
            let (Some(w), Some(h)) = (width, height) else {
                return Err(Error::parameter("a vector sketch needs width and height"));
            };
            sketch::sketch(w, h, cell_size, base, edges, strokes)?
        }
    };
    Ok(Value::Heightfield(hf))
}
