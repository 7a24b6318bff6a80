//! `Lerp(a, b, alpha)` on heightfields or on latents, and
//! `MaskBlend(a, b, strokes)` on heightfields.

use std::path::Path;

use crate::error::{Error, Result};
use crate::graph::Value;
use crate::heightfield::Heightfield;
use crate::nets::Latent;
use crate::terrain::blend::{self, Stroke};

pub const VERSION: u32 = 2;

pub fn lerp(a: &Value, b: &Value, alpha: f32) -> Result<Value> {
    match (a, b) {
        (Value::Heightfield(a), Value::Heightfield(b)) => {
            blend::lerp(a, b, alpha).map(Value::Heightfield)
        }
        (Value::Latent(a), Value::Latent(b)) => Latent::lerp(a, b, alpha).map(Value::Latent),
        (a, b) => Err(Error::parameter(format!(
            "a is a {} but b is a {}",
            a.kind(),
            b.kind()
        ))),
    }
}

/// `a` blended towards `b` by a mask: the image `mask` (grayscale PNG,
/// resampled to `a`'s size; black keeps `a`, white takes `b`) with the brush
/// `strokes` painted over it, feathered over `feather` cells.
pub fn mask_blend(
    graph_dir: &Path,
    a: &Value,
    b: &Value,
    strokes: &[Stroke],
    mask: Option<&str>,
    feather: usize,
) -> Result<Value> {
    let (a, b) = (super::heightfield(a)?, super::heightfield(b)?);
    let (w, h) = (a.width(), a.height());
    let mut alpha = match mask {
        Some(m) => {
            let path = graph_dir.join(m);
            let bytes = crate::io::read_file(&path).map_err(|e| Error::io(&path, e))?;
            let (mw, mh, codes, depth) = crate::io::png16::decode_gray(&bytes, &path)?;
            let max = if depth == png::BitDepth::Sixteen {
                65535.0
            } else {
                255.0
            };
            let img =
                Heightfield::new(mw, mh, codes.iter().map(|&c| c as f32 / max).collect(), 1.0)?;
            let img = if (mw, mh) == (w, h) {
                img
            } else {
                crate::terrain::resample_to_size(&img, w, h)?
            };
            img.into_data()
        }
        None => vec![0.0; w * h],
    };
    if !strokes.is_empty() {
        for (m, s) in alpha.iter_mut().zip(blend::paint(strokes, w, h)) {
            *m = m.max(s);
        }
    }
    let alpha = blend::feather(&alpha, w, h, feather);
    blend::mask_blend(a, b, &alpha).map(Value::Heightfield)
}
