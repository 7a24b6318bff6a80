//! Node kinds, one file each, registered here in one place: the [`Node`] enum
//! is the graph format's vocabulary (RON's `Kind(field: …)` syntax), and the
//! methods below tell the engine each kind's inputs, output type and
//! implementation version. Only [`load`] and [`export`] touch files.

pub mod blend;
pub mod cascade;
pub mod crop;
pub mod erode;
pub mod export;
pub mod fill_voids;
pub mod hydrology;
pub mod latent;
pub mod load;
pub mod maps;
pub mod models;
pub mod resample;
pub mod retarget;
pub mod sketch;
pub mod super_resolve;
pub mod tiles;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::graph::{Value, ValueType};
use crate::heightfield::Heightfield;

pub use export::{CompressionParam, SampleTypeParam};

/// A node of a graph file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Node {
    /// Reads a heightfield file (any format styledem reads), relative to the
    /// graph file's directory.
    Load {
        path: String,
        /// A 16-bit PNG or RAW heightmap's heights of code 0 and the top
        /// code, in metres (required without its sidecar; replaces the
        /// sidecar's).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        range: Option<(f64, f64)>,
        /// Its cell size in metres (likewise).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        cell_size: Option<f64>,
    },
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
    /// A `width`×`height` window whose top-left cell is (`x`, `y`).
    Crop {
        input: String,
        x: usize,
        y: usize,
        width: usize,
        height: usize,
    },
    /// A heightfield from vector strokes (ridges, valleys, peaks, basins,
    /// level sets; diffusion curves) on a `width`×`height` grid, or from a
    /// painted grayscale PNG `image` mapped to `range`.
    Sketch {
        #[serde(default)]
        width: Option<usize>,
        #[serde(default)]
        height: Option<usize>,
        cell_size: f64,
        #[serde(default)]
        base: f32,
        #[serde(default)]
        edges: crate::terrain::sketch::Edges,
        #[serde(default)]
        strokes: Vec<crate::terrain::sketch::SketchStroke>,
        #[serde(default)]
        image: Option<String>,
        #[serde(default)]
        range: Option<(f32, f32)>,
    },
    /// Fills void cells by multigrid membrane inpainting.
    FillVoids { input: String },
    /// Gives `input` the elevation distribution of `reference`: exact
    /// histogram matching, or (`mean_range: true`) only mean and range; of
    /// two heightfields, or patch by patch of two tilings of one layout.
    Retarget {
        input: String,
        reference: String,
        #[serde(default)]
        mean_range: bool,
    },
    /// (1 − alpha)·a + alpha·b, of two heightfields or two latents of one model.
    Lerp { a: String, b: String, alpha: f32 },
    /// A latent from a seed: z drawn from `seed`, mapped to w and truncated
    /// towards the mean by `truncation` (ψ, 1 = none); the terrain generated
    /// from it spans `range` metres (default 0 to 1000).
    Sample {
        model: String,
        seed: u64,
        #[serde(default = "latent::default_truncation")]
        truncation: f32,
        #[serde(default)]
        range: Option<(f32, f32)>,
    },
    /// The latent of a heightfield of the model's patch size, by the model's
    /// encoder; it keeps the input's elevation range and georeferencing.
    /// `refine: N` then takes N Adam steps on W+ through the generator
    /// towards the input (a closer reconstruction that keeps the input's
    /// slope and curvature distributions and its drainage; about 50 ms a
    /// step for the shipped 128² model).
    Encode {
        input: String,
        model: String,
        #[serde(default)]
        refine: usize,
    },
    /// The terrain of a latent, in metres at the model's cell size. Noise
    /// maps are the model's stored ones, or fresh ones from `noise_seed`.
    Generate {
        latent: String,
        model: String,
        #[serde(default)]
        noise_seed: Option<u64>,
    },
    /// The paper's super-resolution: `input` enlarged to the model's cell
    /// size, tiled into half-overlapping patches, each encoded (optionally
    /// style-mixed with `style` from `level` on), generated and retargeted to
    /// its input patch, then stitched with the minimum-error cut. Each patch
    /// takes its window of one noise field drawn from `noise_seed` (0 unless
    /// given).
    SuperResolve {
        input: String,
        model: String,
        #[serde(default)]
        style: Option<String>,
        #[serde(default)]
        level: Option<usize>,
        #[serde(default)]
        noise_seed: Option<u64>,
        /// The drainage stage's strength (see `super_resolve::drain`): 0
        /// leaves it out; 1 unless given.
        #[serde(default)]
        drainage: Option<f64>,
    },
    /// The paper's cascade: the `coarse` model makes the large-scale
    /// structure of `input` (generates a latent of it, or super-resolves a
    /// heightfield at its cell size), then the `fine` model super-resolves
    /// that (optionally style-mixed with `style`, a latent of `fine`, from
    /// `level` on). The coarse cell size must be a whole multiple of the fine.
    Cascade {
        input: String,
        coarse: String,
        fine: String,
        #[serde(default)]
        style: Option<String>,
        #[serde(default)]
        level: Option<usize>,
        #[serde(default)]
        noise_seed: Option<u64>,
        /// As SuperResolve's, at both stages.
        #[serde(default)]
        drainage: Option<f64>,
    },
    /// W+ layers 0..level from `structure` and level.. from `style`.
    StyleMix {
        structure: String,
        style: String,
        level: usize,
    },
    /// `a` where the brush strokes paint nothing, `b` where they paint fully
    /// (the style brush); stroke coordinates are in cells of `a`.
    MaskBlend {
        a: String,
        b: String,
        #[serde(default)]
        strokes: Vec<crate::terrain::blend::Stroke>,
        /// A grayscale PNG alpha mask (black: `a`, white: `b`), relative to
        /// the graph file; resampled to `a`'s size; strokes paint over it.
        #[serde(default)]
        mask: Option<String>,
        /// Feathering: the mask is box-blurred over this many cells.
        #[serde(default)]
        feather: usize,
    },
    /// Complete breaching (Lindsay 2016): every depression drained by
    /// lowering a path to its outlet.
    Breach { input: String },
    /// Priority-flood depression filling (Barnes et al. 2014).
    FillDepressions { input: String },
    /// Landscape evolution (stream-power incision and hillslope diffusion)
    /// over `steps` steps of `dt` years; see [`erode`].
    Erode {
        input: String,
        /// Relative precipitation rates (a heightfield of the input's size).
        #[serde(default)]
        precipitation: Option<String>,
        #[serde(default = "erode::default_k")]
        k: f64,
        #[serde(default = "erode::default_m")]
        m: f64,
        #[serde(default = "erode::default_n")]
        n: f64,
        #[serde(default = "erode::default_diffusion")]
        diffusion: f64,
        #[serde(default)]
        uplift: f64,
        #[serde(default = "erode::default_dt")]
        dt: f64,
        #[serde(default = "erode::default_steps")]
        steps: usize,
        /// Sediment deposition G (Yuan et al. 2019; 0: none).
        #[serde(default)]
        deposition: f64,
        /// Threshold slope for thermal collapse, m/m (0: none).
        #[serde(default)]
        threshold_slope: f64,
        #[serde(default)]
        output: erode::Layer,
    },
    /// A derived layer (slope, aspect, curvature, flow accumulation,
    /// wetness, a height or slope band); see [`maps`].
    Maps {
        input: String,
        layer: crate::terrain::maps::Layer,
    },
    /// Cuts `input` into (2k−1)² half-overlapping `size`×`size` patches.
    Tile { input: String, size: usize },
    /// Reassembles tiles into a heightfield of the tiled input's extent.
    Stitch {
        tiles: String,
        #[serde(default)]
        method: tiles::StitchMethod,
        #[serde(default = "tiles::default_blend")]
        blend: usize,
    },
    /// Writes its input to `path` (relative to the output directory) when the
    /// content changed, and optionally a hillshade preview PNG.
    Export {
        input: String,
        path: String,
        #[serde(default)]
        preview: Option<String>,
        /// Realism metrics of the input (breaching and filling volumes, slope
        /// histogram, spectrum slope) as JSON.
        #[serde(default)]
        metrics: Option<String>,
        #[serde(default)]
        sample_type: Option<SampleTypeParam>,
        #[serde(default)]
        compression: Option<CompressionParam>,
        /// Instead of one file, tiles for a game engine: `path` is then a
        /// directory of 16-bit tiles of one shared range, with `world.json`.
        #[serde(default)]
        tiles: Option<crate::io::engine_tiles::TileSpec>,
        /// For a `.glb` path: decimate the mesh to at most this many
        /// vertices.
        #[serde(default)]
        max_vertices: Option<usize>,
        /// For a `.tif` path: a Cloud-Optimized GeoTIFF.
        #[serde(default)]
        cog: bool,
    },
}

/// Every node kind's name, for "did you mean" suggestions.
pub const KINDS: &[&str] = &[
    "Load",
    "Resample",
    "Crop",
    "Sketch",
    "FillVoids",
    "Retarget",
    "Lerp",
    "Sample",
    "Encode",
    "Generate",
    "StyleMix",
    "SuperResolve",
    "Cascade",
    "MaskBlend",
    "Breach",
    "FillDepressions",
    "Erode",
    "Maps",
    "Tile",
    "Stitch",
    "Export",
];

/// One input of a node: the field that names it, the node it names, and the
/// value types it accepts.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a> {
    pub field: &'static str,
    pub node: &'a str,
    pub accepts: &'static [ValueType],
}

/// The static type of a node's value: its kind and, for latents, the model
/// directory whose W space it lives in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ty {
    pub kind: ValueType,
    pub model: Option<PathBuf>,
}

/// The value as a heightfield (the graph's types were checked before it ran).
pub(crate) fn heightfield(v: &Value) -> Result<&Heightfield> {
    v.as_heightfield()
        .ok_or_else(|| Error::parameter(format!("a heightfield was expected, not a {}", v.kind())))
}

/// The value as a latent.
pub(crate) fn latent_value(v: &Value) -> Result<&crate::nets::Latent> {
    v.as_latent()
        .ok_or_else(|| Error::parameter(format!("a latent was expected, not a {}", v.kind())))
}

/// A model path as written in a graph, resolved against the graph's directory
/// and tidied, so two spellings of one directory compare equal.
pub fn model_dir(graph_dir: &Path, model: &str) -> PathBuf {
    let p = graph_dir.join(model);
    p.canonicalize().unwrap_or(p)
}

/// What a node needs from the engine when it runs.
pub struct RunContext<'a> {
    /// The graph file's directory: `Load` paths are relative to it.
    pub graph_dir: &'a Path,
    /// The per-patch cache, for nodes that work patch by patch (none:
    /// compute).
    pub patches: Option<&'a crate::graph::eval::PatchMemo<'a>>,
}

impl RunContext<'_> {
    /// A patch's result: from the per-patch cache when its inputs `parts` (and
    /// the whole values of digests `shared`) were seen with the same
    /// parameters and files, otherwise `f()`'s.
    pub fn per_patch(
        &self,
        parts: &[&Heightfield],
        shared: &[crate::graph::Digest],
        f: impl FnOnce() -> Result<Heightfield>,
    ) -> Result<Heightfield> {
        match self.patches {
            Some(m) => m.get_or_compute(parts, shared, f),
            None => f(),
        }
    }
}

fn show(p: &Option<PathBuf>) -> String {
    p.as_ref()
        .map_or("none".into(), |p| p.display().to_string())
}

impl Node {
    /// An Erode node's parameters.
    fn erode_params(&self) -> Option<crate::terrain::erosion::StreamPower> {
        match *self {
            Node::Erode {
                k,
                m,
                n,
                diffusion,
                uplift,
                dt,
                steps,
                deposition,
                threshold_slope,
                ..
            } => Some(crate::terrain::erosion::StreamPower {
                k,
                m,
                n,
                diffusion,
                uplift,
                dt,
                steps,
                deposition,
                threshold_slope,
            }),
            _ => None,
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Node::Load { .. } => "Load",
            Node::Resample { .. } => "Resample",
            Node::Crop { .. } => "Crop",
            Node::Sketch { .. } => "Sketch",
            Node::FillVoids { .. } => "FillVoids",
            Node::Retarget { .. } => "Retarget",
            Node::Lerp { .. } => "Lerp",
            Node::Sample { .. } => "Sample",
            Node::Encode { .. } => "Encode",
            Node::Generate { .. } => "Generate",
            Node::StyleMix { .. } => "StyleMix",
            Node::SuperResolve { .. } => "SuperResolve",
            Node::Cascade { .. } => "Cascade",
            Node::MaskBlend { .. } => "MaskBlend",
            Node::Breach { .. } => "Breach",
            Node::FillDepressions { .. } => "FillDepressions",
            Node::Erode { .. } => "Erode",
            Node::Maps { .. } => "Maps",
            Node::Tile { .. } => "Tile",
            Node::Stitch { .. } => "Stitch",
            Node::Export { .. } => "Export",
        }
    }

    /// Implementation version: bumped when a kind's output changes for the
    /// same inputs, so cached values of the old implementation are not reused.
    pub fn version(&self) -> u32 {
        match self {
            Node::Load { .. } => load::VERSION,
            Node::Resample { .. } => resample::VERSION,
            Node::Crop { .. } => crop::VERSION,
            Node::Sketch { .. } => sketch::VERSION,
            Node::FillVoids { .. } => fill_voids::VERSION,
            Node::Retarget { .. } => retarget::VERSION,
            Node::Lerp { .. } | Node::MaskBlend { .. } => blend::VERSION,
            Node::Sample { .. }
            | Node::Encode { .. }
            | Node::Generate { .. }
            | Node::StyleMix { .. } => latent::VERSION,
            Node::SuperResolve { .. } => super_resolve::VERSION,
            Node::Cascade { .. } => cascade::VERSION,
            Node::Tile { .. } | Node::Stitch { .. } => tiles::VERSION,
            Node::Breach { .. } | Node::FillDepressions { .. } => hydrology::VERSION,
            Node::Erode { .. } => erode::VERSION,
            Node::Maps { .. } => maps::VERSION,
            Node::Export { .. } => export::VERSION,
        }
    }

    pub fn inputs(&self) -> Vec<Input<'_>> {
        const HF: &[ValueType] = &[ValueType::Heightfield];
        const LATENT: &[ValueType] = &[ValueType::Latent];
        const ANY: &[ValueType] = &[ValueType::Heightfield, ValueType::Latent];
        const TILES: &[ValueType] = &[ValueType::Tiling];
        const HF_OR_TILES: &[ValueType] = &[ValueType::Heightfield, ValueType::Tiling];
        let input = |field, node, accepts| Input {
            field,
            node,
            accepts,
        };
        match self {
            Node::Load { .. } | Node::Sample { .. } | Node::Sketch { .. } => vec![],
            Node::Resample { input: i, .. }
            | Node::Crop { input: i, .. }
            | Node::FillVoids { input: i }
            | Node::Export { input: i, .. }
            | Node::Encode { input: i, .. }
            | Node::Tile { input: i, .. }
            | Node::Breach { input: i }
            | Node::Maps { input: i, .. }
            | Node::FillDepressions { input: i } => vec![input("input", i, HF)],
            Node::Retarget {
                input: i,
                reference,
                ..
            } => vec![
                input("input", i, HF_OR_TILES),
                input("reference", reference, HF_OR_TILES),
            ],
            Node::Stitch { tiles: t, .. } => vec![input("tiles", t, TILES)],
            Node::SuperResolve {
                input: i, style, ..
            } => {
                let mut v = vec![input("input", i, HF)];
                if let Some(s) = style {
                    v.push(input("style", s, LATENT));
                }
                v
            }
            Node::Cascade {
                input: i, style, ..
            } => {
                let mut v = vec![input("input", i, ANY)];
                if let Some(s) = style {
                    v.push(input("style", s, LATENT));
                }
                v
            }
            Node::MaskBlend { a, b, .. } => vec![input("a", a, HF), input("b", b, HF)],
            Node::Erode {
                input: i,
                precipitation,
                ..
            } => {
                let mut v = vec![input("input", i, HF)];
                if let Some(p) = precipitation {
                    v.push(input("precipitation", p, HF));
                }
                v
            }
            Node::Lerp { a, b, .. } => vec![input("a", a, ANY), input("b", b, ANY)],
            Node::Generate { latent, .. } => vec![input("latent", latent, LATENT)],
            Node::StyleMix {
                structure, style, ..
            } => vec![
                input("structure", structure, LATENT),
                input("style", style, LATENT),
            ],
        }
    }

    /// The node's output type from its inputs' types (in [`Self::inputs`]
    /// order, each already one the input accepts); an error names the field
    /// at fault. Latents must all come from one model.
    pub fn output_type(
        &self,
        graph_dir: &Path,
        inputs: &[Ty],
    ) -> std::result::Result<Ty, (&'static str, String)> {
        let hf = Ty {
            kind: ValueType::Heightfield,
            model: None,
        };
        let latent_of = |model: &str| Ty {
            kind: ValueType::Latent,
            model: Some(model_dir(graph_dir, model)),
        };
        let same = |field: &'static str, a: &Ty, b: &Ty, what: &str| {
            if a.kind != b.kind {
                return Err((field, format!("{what} are a {} and a {}", a.kind, b.kind)));
            }
            if a.model != b.model {
                return Err((
                    field,
                    format!(
                        "{what} are latents of different models ({} and {})",
                        show(&a.model),
                        show(&b.model)
                    ),
                ));
            }
            Ok(a.clone())
        };
        match self {
            Node::Sample { model, .. } | Node::Encode { model, .. } => Ok(latent_of(model)),
            Node::Generate { model, .. } => same(
                "model",
                &latent_of(model),
                &inputs[0],
                "the model and the latent's model",
            )
            .map(|_| hf),
            Node::StyleMix { .. } => same("style", &inputs[0], &inputs[1], "structure and style"),
            Node::SuperResolve { model, .. } => match inputs.get(1) {
                Some(style) => same(
                    "style",
                    &latent_of(model),
                    style,
                    "the model and the style's model",
                )
                .map(|_| hf),
                None => Ok(hf),
            },
            Node::Cascade { coarse, fine, .. } => {
                if inputs[0].kind == ValueType::Latent {
                    same(
                        "input",
                        &latent_of(coarse),
                        &inputs[0],
                        "the coarse model and the input's model",
                    )?;
                }
                if let Some(style) = inputs.get(1) {
                    same(
                        "style",
                        &latent_of(fine),
                        style,
                        "the fine model and the style's model",
                    )?;
                }
                Ok(hf)
            }
            Node::Lerp { .. } => same("b", &inputs[0], &inputs[1], "a and b"),
            Node::Retarget { .. } => {
                same("reference", &inputs[0], &inputs[1], "input and reference")
            }
            Node::Tile { .. } => Ok(Ty {
                kind: ValueType::Tiling,
                model: None,
            }),
            _ => Ok(hf),
        }
    }

    /// The node's model fields, for nodes that use models.
    pub fn models_mut(&mut self) -> Vec<&mut String> {
        match self {
            Node::Sample { model, .. }
            | Node::Encode { model, .. }
            | Node::Generate { model, .. }
            | Node::SuperResolve { model, .. } => vec![model],
            Node::Cascade { coarse, fine, .. } => vec![coarse, fine],
            _ => vec![],
        }
    }

    /// Files the node reads, whose bytes are part of its cache key.
    pub fn files(&self, graph_dir: &Path) -> Vec<PathBuf> {
        match self {
            Node::Load { path, .. } => {
                let p = graph_dir.join(path);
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
            Node::Sketch {
                image: Some(img), ..
            }
            | Node::MaskBlend {
                mask: Some(img), ..
            } => vec![graph_dir.join(img)],
            Node::Sample { model, .. } | Node::Generate { model, .. } => {
                models::files(&graph_dir.join(model), false)
            }
            Node::Encode { model, .. } | Node::SuperResolve { model, .. } => {
                models::files(&graph_dir.join(model), true)
            }
            Node::Cascade { coarse, fine, .. } => {
                let mut f = models::files(&graph_dir.join(coarse), true);
                f.extend(models::files(&graph_dir.join(fine), true));
                f
            }
            _ => vec![],
        }
    }

    /// Checks parameters that the types alone do not constrain; returns the
    /// offending field and why.
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        match self {
            Node::Load {
                range, cell_size, ..
            } => crate::io::sidecar::Stated {
                range: *range,
                cell_size: *cell_size,
            }
            .check(),
            Node::Resample {
                cell_size,
                width,
                height,
                ..
            } => resample::check(*cell_size, *width, *height),
            Node::Lerp { alpha, .. } if !alpha.is_finite() => {
                Err(("alpha", "alpha must be a number".into()))
            }
            Node::Sample {
                truncation, range, ..
            } => latent::check_sample(*truncation, *range),
            Node::SuperResolve {
                drainage: Some(d), ..
            }
            | Node::Cascade {
                drainage: Some(d), ..
            } if !(d.is_finite() && *d >= 0.0) => Err((
                "drainage",
                format!("drainage must be a number ≥ 0 (0: no drainage stage), not {d}"),
            )),
            Node::Erode { .. } => self.erode_params().map_or(Ok(()), |p| erode::check(&p)),
            Node::Maps { layer, .. } => layer.check().map_err(|e| ("layer", e)),
            Node::Tile { size, .. } if *size < 2 || !size.is_multiple_of(2) => {
                Err(("size", format!("size {size} must be even and at least 2")))
            }
            // Sizes no grid can have, refused before any input is read.
            Node::Tile { size, .. } => crate::heightfield::check_size(*size as u64, *size as u64)
                .map(|_| ())
                .map_err(|e| ("size", format!("a {size}² patch: {e}"))),
            Node::Crop {
                x,
                y,
                width,
                height,
                ..
            } if x.checked_add(*width).is_none() || y.checked_add(*height).is_none() => Err((
                "x",
                format!("the window {width}×{height} at ({x}, {y}) lies beyond any grid"),
            )),
            Node::Crop { width, height, .. } if *width > 0 && *height > 0 => {
                crate::heightfield::check_size(*width as u64, *height as u64)
                    .map(|_| ())
                    .map_err(|e| ("width", format!("the window: {e}")))
            }
            Node::Export {
                tiles: Some(spec), ..
            } => spec.check(),
            Node::Export {
                path, cog: true, ..
            } if !matches!(
                crate::io::Format::from_path(std::path::Path::new(path)),
                Ok(crate::io::Format::GeoTiff)
            ) =>
            {
                Err(("cog", "cog applies to a GeoTIFF: give a .tif path".into()))
            }
            Node::Export {
                path,
                max_vertices: Some(m),
                ..
            } => {
                let format = crate::io::Format::from_path(std::path::Path::new(path));
                if !matches!(format, Ok(crate::io::Format::Glb)) {
                    Err((
                        "max_vertices",
                        "max_vertices applies to a mesh: give a .glb path".into(),
                    ))
                } else if *m < crate::io::gltf::MIN_VERTICES {
                    Err((
                        "max_vertices",
                        format!(
                            "max_vertices must be at least {}, not {m}",
                            crate::io::gltf::MIN_VERTICES
                        ),
                    ))
                } else {
                    Ok(())
                }
            }
            Node::Crop { width, height, .. } if *width == 0 || *height == 0 => {
                Err(("width", "the window must be at least 1×1".into()))
            }
            Node::Sketch {
                cell_size,
                width,
                height,
                image,
                base,
                strokes,
                ..
            } => {
                if !(cell_size.is_finite() && *cell_size > 0.0) {
                    Err((
                        "cell_size",
                        "cell_size must be a positive number of metres".into(),
                    ))
                } else if image.is_none() && (width.is_none() || height.is_none()) {
                    Err(("width", "a vector sketch needs width and height".into()))
                } else if !base.is_finite() {
                    Err(("base", "base must be a finite elevation".into()))
                } else if let Some(i) = strokes.iter().position(|s| !s.is_finite()) {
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
            _ => Ok(()),
        }
    }

    /// Computes the node's value from its inputs' values (in [`Self::inputs`] order).
    pub fn run(&self, ctx: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        match self {
            Node::Load {
                path,
                range,
                cell_size,
            } => load::run(
                &ctx.graph_dir.join(path),
                &crate::io::sidecar::Stated {
                    range: *range,
                    cell_size: *cell_size,
                },
            ),
            Node::Resample {
                cell_size,
                width,
                height,
                ..
            } => resample::run(inputs[0], *cell_size, *width, *height),
            Node::FillVoids { .. } => fill_voids::run(inputs[0]),
            Node::Sketch {
                width,
                height,
                cell_size,
                base,
                edges,
                strokes,
                image,
                range,
            } => sketch::run(
                ctx.graph_dir,
                *width,
                *height,
                *cell_size,
                *base,
                *edges,
                strokes,
                image.as_deref(),
                *range,
            ),
            Node::Crop {
                x,
                y,
                width,
                height,
                ..
            } => crop::run(inputs[0], *x, *y, *width, *height),
            Node::Retarget { mean_range, .. } => {
                retarget::run(ctx, inputs[0], inputs[1], *mean_range)
            }
            Node::Tile { size, .. } => tiles::run_tile(inputs[0], *size),
            Node::Breach { .. } => hydrology::breach(inputs[0]),
            Node::Maps { layer, .. } => maps::run(inputs[0], *layer),
            Node::FillDepressions { .. } => hydrology::fill(inputs[0]),
            Node::Erode { output, .. } => {
                let p = self
                    .erode_params()
                    .ok_or_else(|| Error::parameter("not an Erode node"))?;
                erode::run(inputs[0], inputs.get(1).copied(), &p, *output)
            }
            Node::Stitch { method, blend, .. } => tiles::run_stitch(inputs[0], *method, *blend),
            Node::Lerp { alpha, .. } => blend::lerp(inputs[0], inputs[1], *alpha),
            Node::Sample {
                model,
                seed,
                truncation,
                range,
            } => latent::sample(&ctx.graph_dir.join(model), *seed, *truncation, *range),
            Node::Encode { model, refine, .. } => {
                latent::encode(&ctx.graph_dir.join(model), inputs[0], *refine)
            }
            Node::Generate {
                model, noise_seed, ..
            } => latent::generate(&ctx.graph_dir.join(model), inputs[0], *noise_seed),
            Node::StyleMix { level, .. } => latent::style_mix(inputs[0], inputs[1], *level),
            Node::SuperResolve {
                model,
                level,
                noise_seed,
                drainage,
                ..
            } => super_resolve::run(
                ctx,
                &ctx.graph_dir.join(model),
                inputs[0],
                inputs.get(1).copied(),
                *level,
                *noise_seed,
                *drainage,
            ),
            Node::Cascade {
                coarse,
                fine,
                level,
                noise_seed,
                drainage,
                ..
            } => cascade::run(
                ctx,
                &ctx.graph_dir.join(coarse),
                &ctx.graph_dir.join(fine),
                inputs[0],
                inputs.get(1).copied(),
                *level,
                *noise_seed,
                *drainage,
            ),
            Node::MaskBlend {
                strokes,
                mask,
                feather,
                ..
            } => blend::mask_blend(
                ctx.graph_dir,
                inputs[0],
                inputs[1],
                strokes,
                mask.as_deref(),
                *feather,
            ),
            // The engine writes exports; the node's value is its input's.
            Node::Export { .. } => Ok(inputs[0].clone()),
        }
    }
}
