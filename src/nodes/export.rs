//! `Export(input, path, preview, sample_type, compression, max_vertices)`: the
//! engine writes the input's value to `path` under the output directory
//! (in the format of its extension; `.glb` a glTF mesh, decimated to at most
//! `max_vertices`), atomically and only when the bytes change, its hillshade
//! preview when `preview` is given, and its realism metrics (JSON) when
//! `metrics` is given.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::graph::Value;
use crate::io::{Compression, SampleType, WriteOptions};

/// 2: glTF mesh output.
pub const VERSION: u32 = 2;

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

static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Writes `value` to `target` (and its sidecar, for 16-bit heightmaps) only if
/// the bytes differ from what is there. With `dry_run`, only says whether they
/// would. Returns the outcome and the blake3 digest of the target's bytes.
pub fn write_if_changed(
    value: &Value,
    target: &Path,
    options: &WriteOptions,
    artifact: Artifact,
    dry_run: bool,
) -> Result<(Outcome, [u8; 32])> {
    let hf = super::heightfield(value)?;
    // Checked against the target's name before a temporary is written.
    let int16 = options.sample_type == crate::io::SampleType::Int16
        || crate::io::Format::from_path(target).ok() == Some(crate::io::Format::Hgt);
    if artifact == Artifact::Heightfield && int16 {
        crate::io::check_int16_range(hf, target)?;
    }
    let dir = target.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    // The temporary keeps the extension, so the format is the same.
    let tmp = dir.join(format!(
        ".styledem-{}-{}-{name}",
        std::process::id(),
        COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let result = (|| {
        match artifact {
            Artifact::Preview => crate::io::preview::write(hf, &tmp, None)?,
            Artifact::Heightfield => crate::io::write(hf, &tmp, options)?,
            Artifact::Metrics => {
                let m = crate::terrain::metrics::metrics(hf)?;
                let mut text = serde_json::to_vec_pretty(&m)
                    .map_err(|e| Error::encode(&tmp, e.to_string()))?;
                text.push(b'\n');
                std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
            }
        }
        let pairs: Vec<(PathBuf, PathBuf)> = std::iter::once((tmp.clone(), target.to_path_buf()))
            .chain(
                [&tmp]
                    .into_iter()
                    .map(|t| crate::io::sidecar::sidecar_path(t))
                    .filter(|s| s.exists())
                    .map(|s| (s, crate::io::sidecar::sidecar_path(target))),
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
                for (t, real) in &pairs {
                    std::fs::rename(t, real).map_err(|e| Error::io(real, e))?;
                }
                Outcome::Written
            }
        };
        for (t, _) in &pairs {
            let _ = std::fs::remove_file(t);
        }
        Ok((outcome, digest))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        let _ = std::fs::remove_file(crate::io::sidecar::sidecar_path(&tmp));
    }
    result
}

/// Writes `bytes` to `target` only if they differ from what is there (via a
/// temporary and a rename); with `dry_run`, only says whether they would.
pub fn write_bytes_if_changed(
    bytes: &[u8],
    target: &Path,
    dry_run: bool,
) -> Result<(Outcome, [u8; 32])> {
    let digest = *blake3::hash(bytes).as_bytes();
    if std::fs::read(target).ok().as_deref() == Some(bytes) {
        return Ok((Outcome::Unchanged, digest));
    }
    if dry_run {
        return Ok((Outcome::WouldChange, digest));
    }
    let dir = target.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    crate::io::write_atomic(target, |w| {
        std::io::Write::write_all(w, bytes).map_err(|e| Error::io(target, e))
    })?;
    Ok((Outcome::Written, digest))
}

/// Writes the engine tiles of `value` and their `world.json` into `dir`,
/// each file only if it changed. Returns each file's path, outcome and digest.
pub fn write_engine_tiles(
    value: &Value,
    dir: &Path,
    spec: &crate::io::engine_tiles::TileSpec,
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
        let (outcome, digest) = write_bytes_if_changed(bytes, &target, dry_run)?;
        out.push((target, outcome, digest));
    }
    let keep: std::collections::HashSet<&str> = files.iter().map(|f| f.name.as_str()).collect();
    let mut stale: Vec<PathBuf> = previous
        .iter()
        // Only plain tile names: a list edited to name other files, or
        // paths, removes nothing.
        .filter(|n| is_tile_name(n) && !keep.contains(n.as_str()))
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
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
            Outcome::Removed
        };
        out.push((p, outcome, digest));
    }
    Ok(out)
}

/// `heightmap_x{X}_y{Y}.png` or `.raw`: the names engine tiles are written under.
fn is_tile_name(name: &str) -> bool {
    let Some(rest) = name.strip_prefix("heightmap_x") else {
        return false;
    };
    let Some(stem) = rest
        .strip_suffix(".png")
        .or_else(|| rest.strip_suffix(".raw"))
    else {
        return false;
    };
    let mut parts = stem.split("_y");
    let num =
        |s: Option<&str>| s.is_some_and(|s| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()));
    num(parts.next()) && num(parts.next()) && parts.next().is_none()
}
