//! `Sketch`: a heightfield from vector strokes written in the graph
//! (diffusion curves, [`crate::terrain::sketch`]) or from a painted grayscale
//! PNG (8 or 16 bits) mapped to an elevation range. The image, like `Load`'s
//! file, is read here and hashed into the node's cache key.

use std::path::Path;

use crate::error::{Error, Result};
use crate::graph::Value;
use crate::terrain::sketch::{self, Edges, SketchStroke};

/// 2: strokes drawn and solved 4× finer, then averaged onto the cells.
pub const VERSION: u32 = 2;

#[allow(clippy::too_many_arguments)]
pub fn run(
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
