//! `Lerp(a, b, alpha)` on heightfields or on latents, and
//! `MaskBlend(a, b, strokes)` on heightfields.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{ANY, HF, Input, Kind, RunContext, Ty, Value, input, same};
use crate::error::{Error, Result};
use crate::graph::node::FieldError;
use crate::heightfield::Heightfield;
use crate::nets::Latent;
use crate::terrain::blend::{self, Stroke};

const VERSION: u32 = 2;

/// (1 − alpha)·a + alpha·b, of two heightfields or two latents of one model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lerp {
    pub a: String,
    pub b: String,
    pub alpha: f32,
}

impl Kind for Lerp {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("a", &self.a, ANY), input("b", &self.b, ANY)]
    }

    fn output_type(&self, _: &Path, inputs: &[Ty]) -> std::result::Result<Ty, FieldError> {
        same("b", &inputs[0], &inputs[1], "a and b")
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        if self.alpha.is_finite() {
            Ok(())
        } else {
            Err(("alpha", "alpha must be a number".into()))
        }
    }

    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        lerp(inputs[0], inputs[1], self.alpha)
    }
}

/// `a` where the brush strokes paint nothing, `b` where they paint fully (the
/// style brush); stroke coordinates are in cells of `a`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaskBlend {
    pub a: String,
    pub b: String,
    #[serde(default)]
    pub strokes: Vec<Stroke>,
    /// A grayscale PNG alpha mask (black: `a`, white: `b`), relative to the
    /// graph file; resampled to `a`'s size; strokes paint over it.
    #[serde(default)]
    pub mask: Option<String>,
    /// Feathering: the mask is box-blurred over this many cells.
    #[serde(default)]
    pub feather: usize,
}

impl Kind for MaskBlend {
    const VERSION: u32 = VERSION;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("a", &self.a, HF), input("b", &self.b, HF)]
    }

    fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        self.mask.iter().map(|m| graph_dir.join(m)).collect()
    }

    fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        mask_blend(
            ctx.graph_dir,
            inputs[0],
            inputs[1],
            &self.strokes,
            self.mask.as_deref(),
            self.feather,
        )
    }
}

fn lerp(a: &Value, b: &Value, alpha: f32) -> Result<Value> {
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
fn mask_blend(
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
