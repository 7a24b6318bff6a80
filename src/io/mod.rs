//! Reading and writing heightfields. The format follows the file extension:
//!
//! | extension | format | read | write |
//! |---|---|---|---|
//! | `.tif`, `.tiff` | GeoTIFF | int8–32, uint8–32, float32/64 | float32, int16 |
//! | `.hgt` | SRTM tile (1201² or 3601², position from the name) | yes | yes |
//! | `.asc` | ESRI ASCII grid | yes | yes |
//! | `.png` | 16-bit grayscale PNG + JSON sidecar | yes | yes |
//! | `.r16`, `.raw` | RAW 16-bit little-endian + JSON sidecar | yes | yes |
//! | `.glb` | glTF 2.0 binary: a triangle mesh in metres, Y up | no | yes |
//!
//! Every write goes to a temporary file in the target directory that is then
//! renamed over the target, so a failed write never leaves a half-written file.

pub mod asc;
pub mod commit;
pub mod engine_tiles;
pub mod geotiff;
pub mod gltf;
pub mod hgt;
pub mod png16;
pub mod preview;
pub mod raw16;
pub mod sidecar;
pub mod store;
pub mod tiff_encode;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};
use crate::heightfield::{GeoRef, Heightfield};

const FORMATS_HINT: &str = "use .tif, .hgt, .asc, .png, .r16 or .raw (or .glb to write a mesh)";

/// A heightfield file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    GeoTiff,
    Hgt,
    Asc,
    Png16,
    Raw16,
    /// glTF 2.0 binary, written only.
    Glb,
}

impl Format {
    /// The format named by a path's extension.
    pub fn from_path(path: &Path) -> Result<Format> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .unwrap_or_default();
        Ok(match ext.as_str() {
            "tif" | "tiff" => Format::GeoTiff,
            "hgt" => Format::Hgt,
            "asc" => Format::Asc,
            "png" => Format::Png16,
            "r16" | "raw" => Format::Raw16,
            "glb" => Format::Glb,
            "" => {
                return Err(Error::unsupported_with_hint(
                    path,
                    "a file without an extension",
                    FORMATS_HINT,
                ));
            }
            other => {
                return Err(Error::unsupported_with_hint(
                    path,
                    format!("extension .{other}"),
                    FORMATS_HINT,
                ));
            }
        })
    }
}

/// Sample type for GeoTIFF output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SampleType {
    #[default]
    Float32,
    Int16,
}

/// Compression for GeoTIFF output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    None,
    #[default]
    Deflate,
    Lzw,
}

/// Options for [`fn@write`].
#[derive(Debug, Clone, Copy, Default)]
pub struct WriteOptions {
    pub sample_type: SampleType,
    pub compression: Compression,
    /// For a mesh (`.glb`): decimate to at most this many vertices.
    pub max_vertices: Option<usize>,
    /// For GeoTIFF: a Cloud-Optimized GeoTIFF, laid out as GDAL's COG driver
    /// lays one out (512² tiles, averaged overviews down to one tile, the
    /// IFDs before the data).
    pub cog: bool,
}

/// Reads a heightfield, choosing the format from the extension.
pub fn read(path: &Path) -> Result<Heightfield> {
    read_with(path, &sidecar::Stated::default())
}

/// [`read`], with what the user states about a 16-bit PNG or RAW heightmap
/// (its range and cell size: required without a sidecar, replacing the
/// sidecar's otherwise; other formats say it themselves and ignore it).
pub fn read_with(path: &Path, stated: &sidecar::Stated) -> Result<Heightfield> {
    let format = Format::from_path(path)?;
    if format == Format::Glb {
        return Err(glb_unreadable(path));
    }
    let bytes = read_file(path).map_err(|e| Error::io(path, e))?;
    let hf = match format {
        Format::GeoTiff => geotiff::read_bytes(&bytes, path),
        Format::Hgt => hgt::read_bytes(&bytes, path),
        Format::Asc => asc::read_bytes(&bytes, path),
        Format::Png16 => png16::read_bytes(&bytes, path, sidecar::read_optional(path)?, stated),
        Format::Raw16 => raw16::read_bytes(&bytes, path, sidecar::read_optional(path)?, stated),
        Format::Glb => Err(glb_unreadable(path)),
    }?;
    check_finite(&hf, path, Error::decode)?;
    north_up(hf)
}

/// A grid whose rows run south to north (a positive north–south step) or
/// whose columns run east to west, turned so that rows run north to south
/// and columns west to east, its georeferencing moved with it: every node
/// (crop windows, square cells, tiles, previews) takes row 0 as the north
/// edge. Rotated or sheared grids are left as they are.
fn north_up(hf: Heightfield) -> Result<Heightfield> {
    let Some(g) = hf.georef().cloned() else {
        return Ok(hf);
    };
    let mut t = g.transform;
    let (flip_rows, flip_cols) = (t[5] > 0.0, t[1] < 0.0);
    if !g.is_north_up() || !(flip_rows || flip_cols) {
        return Ok(hf);
    }
    let (w, h) = (hf.width(), hf.height());
    let source = |x: usize, y: usize| {
        let sx = if flip_cols { w - 1 - x } else { x };
        let sy = if flip_rows { h - 1 - y } else { y };
        sy * w + sx
    };
    let data: Vec<f32> = (0..w * h)
        .map(|i| hf.data()[source(i % w, i / w)])
        .collect();
    let voids: Option<Vec<bool>> = hf
        .voids()
        .map(|v| (0..w * h).map(|i| v[source(i % w, i / w)]).collect());
    if flip_rows {
        t[3] += h as f64 * t[5];
        t[5] = -t[5];
    }
    if flip_cols {
        t[0] += w as f64 * t[1];
        t[1] = -t[1];
    }
    let out = Heightfield::new(w, h, data, hf.cell_size())?
        .with_georef(Some(GeoRef { transform: t, ..g }));
    match voids {
        Some(v) => out.with_voids(v),
        None => Ok(out),
    }
}

/// Refuses infinite heights (voids are NaN, or the file's nodata value):
/// passed on as data they would poison every mean, slope and network they
/// reach. `error` is the direction's error, naming `path`.
fn check_finite(hf: &Heightfield, path: &Path, error: fn(&Path, String) -> Error) -> Result<()> {
    match hf.data().iter().position(|v| v.is_infinite()) {
        Some(i) => Err(error(
            path,
            format!(
                "{} cell(s) hold an infinite height, the first at column {}, row {} \
                 ({}); mark voids with NaN or the file's nodata value",
                hf.data().iter().filter(|v| v.is_infinite()).count(),
                i % hf.width(),
                i / hf.width(),
                hf.data()[i]
            ),
        )),
        None => Ok(()),
    }
}

/// The bytes of a regular file. Anything else (a FIFO, which would block
/// forever; a device such as `/dev/zero`, which never ends; a directory) is
/// refused before it is opened for reading.
pub fn read_file(path: &Path) -> std::io::Result<Vec<u8>> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (a FIFO, device or directory)",
        ));
    }
    std::fs::read(path)
}

/// Refuses, before anything is written, heights that 16-bit integer samples
/// cannot hold (they would be clipped to ±32,767 m without a word).
pub fn check_int16_range(hf: &Heightfield, path: &Path) -> Result<()> {
    let (lo, hi) = hf
        .data()
        .iter()
        .filter(|v| !v.is_nan())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if lo < -32767.5 || hi >= 32767.5 {
        return Err(Error::encode(
            path,
            format!(
                "heights from {lo} to {hi} m do not fit 16-bit integer samples \
                 (−32,767 to 32,767 m); write float32 instead"
            ),
        ));
    }
    Ok(())
}

fn glb_unreadable(path: &Path) -> Error {
    Error::unsupported_with_hint(
        path,
        "reading a glTF mesh",
        "styledem writes .glb; read a heightfield format",
    )
}

/// Writes a heightfield, choosing the format from the extension.
pub fn write(hf: &Heightfield, path: &Path, options: &WriteOptions) -> Result<()> {
    let format = Format::from_path(path)?;
    check_finite(hf, path, Error::encode)?;
    match format {
        Format::GeoTiff => geotiff::write(hf, path, options),
        Format::Hgt => hgt::write(hf, path),
        Format::Asc => asc::write(hf, path),
        Format::Png16 => png16::write(hf, path),
        Format::Raw16 => raw16::write(hf, path),
        Format::Glb => gltf::write(hf, path, options.max_vertices),
    }
}

/// Removes from `dir` the temporary files of atomic writes (named with
/// [`TEMP_MARK`], by this module and the cache) whose process is gone: a
/// killed build leaves them, and they would hold space (after a full disk,
/// the space later builds need). Temporaries of live processes (a build
/// running beside this one) stay. Returns how many were removed; errors are
/// ignored (a directory that cannot be listed has nothing to sweep).
pub fn remove_stale_temps(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(pid) = temp_owner(name) else {
            continue;
        };
        if pid != std::process::id()
            && !process_alive(pid, &e.path())
            && e.file_type().is_ok_and(|t| t.is_file())
            && std::fs::remove_file(e.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// What names a temporary file of an atomic write: `.NAME` + this +
/// `PID.N` (the cache's: `.` + this + `PID.N`).
pub const TEMP_MARK: &str = "styledem-tmp.";

/// The process id in a temporary file's name, if it is one.
fn temp_owner(name: &str) -> Option<u32> {
    let (_, tail) = name.strip_prefix('.')?.rsplit_once(TEMP_MARK)?;
    let (pid, n) = tail.split_once('.')?;
    n.parse::<u64>().ok()?;
    pid.parse().ok()
}

/// Whether process `pid` may still own `path`: on Linux, whether it runs;
/// elsewhere (no portable check without a dependency), whether the file
/// changed within the last day.
pub(crate) fn process_alive(pid: u32, path: &Path) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        std::fs::metadata(path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_none_or(|age| age < std::time::Duration::from_secs(24 * 3600))
    }
}

/// Writes a file atomically: `body` writes into a temporary file beside
/// `path`, which is flushed and renamed over `path` only when `body` succeeds.
pub fn write_atomic(
    path: &Path,
    body: impl FnOnce(&mut BufWriter<File>) -> Result<()>,
) -> Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::encode(path, "the output path has no file name"))?;
    // The first write into a directory sweeps what killed writers left there.
    static SWEPT: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());
    if let Ok(mut swept) = SWEPT.lock()
        && !swept.contains(&dir)
    {
        remove_stale_temps(&dir);
        swept.push(dir.clone());
    }
    let tmp = dir.join(format!(
        ".{}.{TEMP_MARK}{}.{}",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let file = File::create(&tmp).map_err(|e| Error::io(path, e))?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        body(&mut w)?;
        w.flush().map_err(|e| Error::io(path, e))?;
        let file = w
            .into_inner()
            .map_err(|e| Error::io(path, e.into_error()))?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Refuses to write a format that cannot hold voids when the heightfield has some.
pub(crate) fn require_no_voids(hf: &Heightfield, path: &Path, format: &str) -> Result<()> {
    match hf.void_count() {
        0 => Ok(()),
        n => Err(Error::encode(
            path,
            format!(
                "{format} cannot store the {n} void cells; fill them first (convert --fill-voids)"
            ),
        )),
    }
}
