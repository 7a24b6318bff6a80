//! `Export(input, path, preview, metrics, sample_type, compression,
//! max_vertices, cog, tiles)`: writes the input's value to `path` under the
//! output directory (in the format of its extension; `.glb` a glTF mesh,
//! decimated to at most `max_vertices`; with `cog`, a Cloud-Optimized
//! GeoTIFF), its hillshade preview when `preview` is given, and its realism
//! metrics (JSON) when `metrics` is given; with `tiles`, a directory of
//! game-engine tiles instead of one file. The engine writes them
//! ([`Artifacts`]): only when the bytes change, every file of a build
//! replaced together with the others when the build commits.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{HF, Input, Kind, RunContext, Value, input};
use crate::error::{Error, Result};
use crate::graph::artifacts::Artifacts;
use crate::graph::node::{FieldError, Output};
use crate::io::engine_tiles::TileSpec;
use crate::io::{Compression, Format, SampleType, WriteOptions};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SampleTypeParam {
    Float32,
    Int16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CompressionParam {
    Deflate,
    Lzw,
    None,
}

/// Writes its input to `path` (relative to the output directory) when the
/// content changed, and optionally a hillshade preview PNG.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Export {
    pub input: String,
    pub path: String,
    #[serde(default)]
    pub preview: Option<String>,
    /// Realism metrics of the input (breaching and filling volumes, slope
    /// histogram, spectrum slope) as JSON.
    #[serde(default)]
    pub metrics: Option<String>,
    #[serde(default)]
    pub sample_type: Option<SampleTypeParam>,
    #[serde(default)]
    pub compression: Option<CompressionParam>,
    /// Instead of one file, tiles for a game engine: `path` is then a
    /// directory of 16-bit tiles of one shared range, with `world.json`.
    #[serde(default)]
    pub tiles: Option<TileSpec>,
    /// For a `.glb` path: decimate the mesh to at most this many vertices.
    #[serde(default)]
    pub max_vertices: Option<usize>,
    /// For a `.tif` path: a Cloud-Optimized GeoTIFF.
    #[serde(default)]
    pub cog: bool,
}

impl Export {
    /// Write options from the node's parameters.
    fn options(&self) -> WriteOptions {
        WriteOptions {
            sample_type: match self.sample_type {
                Some(SampleTypeParam::Int16) => SampleType::Int16,
                _ => SampleType::Float32,
            },
            compression: match self.compression {
                Some(CompressionParam::Lzw) => Compression::Lzw,
                Some(CompressionParam::None) => Compression::None,
                _ => Compression::Deflate,
            },
            max_vertices: self.max_vertices,
            cog: self.cog,
        }
    }
}

impl Kind for Export {
    /// 2: glTF mesh output. 3: Unity tiles south row first, named `_X_Z`.
    const VERSION: u32 = 3;

    fn inputs(&self) -> Vec<Input<'_>> {
        vec![input("input", &self.input, HF)]
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        if let Some(spec) = &self.tiles {
            return spec.check();
        }
        let format = Format::from_path(Path::new(&self.path));
        if self.cog && !matches!(format, Ok(Format::GeoTiff)) {
            return Err(("cog", "cog applies to a GeoTIFF: give a .tif path".into()));
        }
        if let Some(m) = self.max_vertices {
            if !matches!(format, Ok(Format::Glb)) {
                return Err((
                    "max_vertices",
                    "max_vertices applies to a mesh: give a .glb path".into(),
                ));
            }
            if m < crate::io::gltf::MIN_VERTICES {
                return Err((
                    "max_vertices",
                    format!(
                        "max_vertices must be at least {}, not {m}",
                        crate::io::gltf::MIN_VERTICES
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The node's value is its input's; the engine writes it.
    fn run(&self, _: &RunContext<'_>, inputs: &[&Value]) -> Result<Value> {
        Ok(inputs[0].clone())
    }

    fn outputs(&self) -> Vec<Output<'_>> {
        fn out<'a>(field: &'static str, path: &'a str) -> Output<'a> {
            Output { field, path }
        }
        std::iter::once(out("path", &self.path))
            .chain(self.preview.iter().map(|p| out("preview", p)))
            .chain(self.metrics.iter().map(|p| out("metrics", p)))
            .collect()
    }

    fn write(&self, value: &Value, out: &mut Artifacts<'_>) -> Result<()> {
        let hf = super::heightfield(value)?;
        if let Some(spec) = &self.tiles {
            write_engine_tiles(hf, Path::new(&self.path), spec, out)?;
        } else {
            let options = self.options();
            let target = out.target(Path::new(&self.path));
            // Checked against the target's name before a temporary is written.
            let int16 = options.sample_type == SampleType::Int16
                || Format::from_path(&target).ok() == Some(Format::Hgt);
            if int16 {
                out.at("path");
                crate::io::check_int16_range(hf, &target)?;
            }
            out.write_with(
                "path",
                Path::new(&self.path),
                Some(crate::io::sidecar::sidecar_path),
                |tmp| crate::io::write(hf, tmp, &options),
            )?;
        }
        if let Some(p) = &self.preview {
            out.write_with("preview", Path::new(p), None, |tmp| {
                crate::io::preview::write(hf, tmp, None)
            })?;
        }
        if let Some(p) = &self.metrics {
            out.at("metrics");
            let m = crate::terrain::metrics::metrics(hf)?;
            let mut text = serde_json::to_vec_pretty(&m)
                .map_err(|e| Error::encode(&out.target(Path::new(p)), e.to_string()))?;
            text.push(b'\n');
            out.bytes("metrics", Path::new(p), &text)?;
        }
        Ok(())
    }
}

/// Writes the engine tiles of `hf` and their `world.json` into the
/// directory `dir`, each file only if it changed, and removes the tiles of
/// the export's last run there that this one no longer writes.
fn write_engine_tiles(
    hf: &crate::heightfield::Heightfield,
    dir: &Path,
    spec: &TileSpec,
    out: &mut Artifacts<'_>,
) -> Result<()> {
    out.at("tiles");
    let (files, world) = crate::io::engine_tiles::tiles(hf, spec)?;
    let mut json = serde_json::to_vec_pretty(&world)
        .map_err(|e| Error::encode(&out.target(&dir.join("world.json")), e.to_string()))?;
    json.push(b'\n');
    // The tiles the last export here wrote (its world.json's list), read
    // before this one replaces it: of those, the ones no longer written are
    // removed, so that an earlier, larger world's tiles are not imported
    // with the new ones. Files the list does not name are never touched.
    let previous: Vec<String> = out
        .existing(&dir.join("world.json"))
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .filter(|v| v["format"] == world.format)
        .and_then(|v| {
            v["files"].as_array().map(|a| {
                a.iter()
                    .filter_map(|n| n.as_str().map(str::to_string))
                    .collect()
            })
        })
        .unwrap_or_default();
    for (name, bytes) in files
        .iter()
        .map(|f| (f.name.as_str(), f.bytes.as_slice()))
        .chain(std::iter::once(("world.json", json.as_slice())))
    {
        out.bytes("tiles", &dir.join(name), bytes)?;
    }
    let keep: std::collections::HashSet<&str> = files.iter().map(|f| f.name.as_str()).collect();
    let mut stale: Vec<PathBuf> = previous
        .iter()
        // Only plain tile names: a list edited to name other files, or
        // paths, removes nothing.
        .filter(|n| is_tile_name(n, spec) && !keep.contains(n.as_str()))
        .map(|n| dir.join(n))
        .collect();
    stale.sort();
    stale.dedup();
    for p in stale {
        out.remove("tiles", &p);
    }
    Ok(())
}

/// Whether `name` is a tile file `spec` could have written, or (for Unity
/// heightmaps) one of the names of earlier versions,
/// `heightmap_x{X}_y{Y}.raw`, so that an export replacing them removes them.
fn is_tile_name(name: &str, spec: &TileSpec) -> bool {
    use crate::io::engine_tiles::{Engine, TileKind};
    if spec.is_file_name(name) {
        return true;
    }
    let legacy = TileSpec {
        engine: Engine::Unreal,
        name: Some(spec.name().to_string()),
        ..spec.clone()
    };
    spec.engine == Engine::Unity
        && spec.kind == TileKind::Heightmap
        && name
            .strip_suffix(".raw")
            .is_some_and(|stem| legacy.is_file_name(&format!("{stem}.png")))
}
