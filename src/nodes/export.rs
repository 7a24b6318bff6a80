//! `Export(input, path, preview, sample_type, compression, max_vertices,
//! cog, tiles)`: the engine writes the input's value to `path` under the
//! output directory (in the format of its extension; `.glb` a glTF mesh,
//! decimated to at most `max_vertices`; with `cog`, a Cloud-Optimized
//! GeoTIFF) only when the bytes change, its hillshade preview when
//! `preview` is given, and its realism metrics (JSON) when `metrics` is
//! given. Every file of a build is staged in one [`Transaction`] and replaced
//! together with the others when the build commits.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::graph::Value;
use crate::io::commit::Transaction;
use crate::io::{Compression, SampleType, WriteOptions};

/// 2: glTF mesh output. 3: Unity tiles south row first, named `_X_Z`.
pub const VERSION: u32 = 3;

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

/// Write options from the node's parameters.
pub fn options(
    sample_type: Option<SampleTypeParam>,
    compression: Option<CompressionParam>,
    max_vertices: Option<usize>,
    cog: bool,
) -> WriteOptions {
    WriteOptions {
        sample_type: match sample_type {
            Some(SampleTypeParam::Int16) => SampleType::Int16,
            _ => SampleType::Float32,
        },
        compression: match compression {
            Some(CompressionParam::Lzw) => Compression::Lzw,
            Some(CompressionParam::None) => Compression::None,
            _ => Compression::Deflate,
        },
        max_vertices,
        cog,
    }
}

/// Which file of an Export is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Artifact {
    /// The heightfield, in the format of the path's extension.
    Heightfield,
    /// The hillshade preview (PNG).
    Preview,
    /// The realism metrics of [`crate::terrain::metrics`], as JSON.
    Metrics,
}

/// What happened to one output file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Written,
    Unchanged,
    /// `--locked`: the file would change (nothing was written).
    WouldChange,
    /// A file this export wrote before and no longer does (a stale engine
    /// tile), deleted.
    Removed,
}

/// Stages `value` for `target` (and its sidecar, for 16-bit heightmaps) in
/// `txn`: written to a temporary and, if the bytes differ from what is
/// there, renamed over it when the transaction commits. With `dry_run`,
/// only says whether they would change. Returns the outcome and the blake3
/// digest of the new bytes.
pub fn write_if_changed(
    value: &Value,
    target: &Path,
    options: &WriteOptions,
    artifact: Artifact,
    txn: &mut Transaction,
    dry_run: bool,
) -> Result<(Outcome, [u8; 32])> {
    let hf = super::heightfield(value)?;
    // Checked against the target's name before a temporary is written.
    let int16 = options.sample_type == crate::io::SampleType::Int16
        || crate::io::Format::from_path(target).ok() == Some(crate::io::Format::Hgt);
    if artifact == Artifact::Heightfield && int16 {
        crate::io::check_int16_range(hf, target)?;
    }
    let tmp = txn.temp(target)?;
    match artifact {
        Artifact::Preview => crate::io::preview::write(hf, &tmp, None)?,
        Artifact::Heightfield => crate::io::write(hf, &tmp, options)?,
        Artifact::Metrics => {
            let m = crate::terrain::metrics::metrics(hf)?;
            let mut text =
                serde_json::to_vec_pretty(&m).map_err(|e| Error::encode(&tmp, e.to_string()))?;
            text.push(b'\n');
            std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
        }
    }
    let sidecar = crate::io::sidecar::sidecar_path(&tmp);
    let pairs: Vec<(PathBuf, PathBuf)> = std::iter::once((tmp.clone(), target.to_path_buf()))
        .chain(
            sidecar
                .exists()
                .then(|| (sidecar.clone(), crate::io::sidecar::sidecar_path(target))),
        )
        .collect();
    let new = std::fs::read(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let digest = *blake3::hash(&new).as_bytes();
    let changed = pairs.iter().any(|(t, real)| {
        let a = std::fs::read(t).ok();
        let b = std::fs::read(real).ok();
        a.is_none() || a != b
    });
    let outcome = match (changed, dry_run) {
        (false, _) => Outcome::Unchanged,
        (true, true) => Outcome::WouldChange,
        (true, false) => {
            for (t, real) in pairs {
                txn.rename(t, real);
            }
            Outcome::Written
        }
    };
    Ok((outcome, digest))
}

/// Stages `bytes` for `target` in `txn` if they differ from what is there;
/// with `dry_run`, only says whether they would change.
pub fn write_bytes_if_changed(
    bytes: &[u8],
    target: &Path,
    txn: &mut Transaction,
    dry_run: bool,
) -> Result<(Outcome, [u8; 32])> {
    let digest = *blake3::hash(bytes).as_bytes();
    if std::fs::read(target).ok().as_deref() == Some(bytes) {
        return Ok((Outcome::Unchanged, digest));
    }
    if dry_run {
        return Ok((Outcome::WouldChange, digest));
    }
    let tmp = txn.temp(target)?;
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    txn.rename(tmp, target.to_path_buf());
    Ok((Outcome::Written, digest))
}

/// Writes the engine tiles of `value` and their `world.json` into `dir`,
/// each file only if it changed. Returns each file's path, outcome and digest.
pub fn write_engine_tiles(
    value: &Value,
    dir: &Path,
    spec: &crate::io::engine_tiles::TileSpec,
    txn: &mut Transaction,
    dry_run: bool,
) -> Result<Vec<(PathBuf, Outcome, [u8; 32])>> {
    let hf = super::heightfield(value)?;
    let (files, world) = crate::io::engine_tiles::tiles(hf, spec)?;
    let mut json = serde_json::to_vec_pretty(&world)
        .map_err(|e| Error::encode(&dir.join("world.json"), e.to_string()))?;
    json.push(b'\n');
    // The tiles the last export here wrote (its world.json's list), read
    // before this one replaces it: of those, the ones no longer written are
    // removed, so that an earlier, larger world's tiles are not imported
    // with the new ones. Files the list does not name are never touched.
    let manifest = dir.join("world.json");
    let previous: Vec<String> = crate::io::read_file(&manifest)
        .ok()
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
    let mut out = Vec::with_capacity(files.len() + 1);
    for (name, bytes) in files
        .iter()
        .map(|f| (f.name.as_str(), f.bytes.as_slice()))
        .chain(std::iter::once(("world.json", json.as_slice())))
    {
        let target = dir.join(name);
        let (outcome, digest) = write_bytes_if_changed(bytes, &target, txn, dry_run)?;
        out.push((target, outcome, digest));
    }
    let keep: std::collections::HashSet<&str> = files.iter().map(|f| f.name.as_str()).collect();
    let mut stale: Vec<PathBuf> = previous
        .iter()
        // Only plain tile names: a list edited to name other files, or
        // paths, removes nothing.
        .filter(|n| is_tile_name(n, spec) && !keep.contains(n.as_str()))
        .map(|n| dir.join(n))
        .filter(|p| p.symlink_metadata().is_ok_and(|m| m.is_file()))
        .collect();
    stale.sort();
    stale.dedup();
    for p in stale {
        let digest = *blake3::hash(&std::fs::read(&p).unwrap_or_default()).as_bytes();
        let outcome = if dry_run {
            Outcome::WouldChange
        } else {
            txn.remove(p.clone());
            Outcome::Removed
        };
        out.push((p, outcome, digest));
    }
    Ok(out)
}

/// Whether `name` is a tile file `spec` could have written, or (for Unity
/// heightmaps) one of the names of earlier versions,
/// `heightmap_x{X}_y{Y}.raw`, so that an export replacing them removes them.
fn is_tile_name(name: &str, spec: &crate::io::engine_tiles::TileSpec) -> bool {
    use crate::io::engine_tiles::{Engine, TileKind, TileSpec};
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
