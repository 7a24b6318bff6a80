//! The JSON sidecar written beside 16-bit PNG and RAW heightmaps (`FILE.json`,
//! for example `terrain.png.json`). It records how 0..65535 maps to metres, the
//! cell size and the georeferencing, so heights come back as they were written,
//! to within one quantisation step ((max − min) / 65535).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::heightfield::{GeoRef, Heightfield};

pub const SIDECAR_FORMAT: &str = "styledem-heightmap";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// Always `"styledem-heightmap"`.
    pub format: String,
    pub version: u32,
    pub width: usize,
    pub height: usize,
    /// Metres of the code 0.
    pub min_m: f64,
    /// Metres of the code 65535.
    pub max_m: f64,
    pub cell_size_m: f64,
    #[serde(default)]
    pub georef: Option<GeoRef>,
}

/// The sidecar path of a heightmap: the file name with `.json` appended.
pub fn sidecar_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(".json");
    PathBuf::from(s)
}

/// Reads the sidecar of `path` if there is one.
pub fn read_optional(path: &Path) -> Result<Option<Sidecar>> {
    let sp = sidecar_path(path);
    let bytes = match super::read_file(&sp) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(&sp, e)),
    };
    let text = String::from_utf8(bytes)
        .map_err(|_| Error::decode(&sp, "invalid sidecar: not UTF-8 text"))?;
    let sc: Sidecar = serde_json::from_str(&text)
        .map_err(|e| Error::decode(&sp, format!("invalid sidecar: {e}")))?;
    if sc.format != SIDECAR_FORMAT || sc.version != 1 {
        return Err(Error::unsupported(
            &sp,
            format!("sidecar format {:?} version {}", sc.format, sc.version),
        ));
    }
    if !(sc.min_m.is_finite() && sc.max_m.is_finite() && sc.max_m >= sc.min_m) {
        return Err(Error::decode(
            &sp,
            "min_m and max_m must be finite with max_m ≥ min_m",
        ));
    }
    if !(sc.cell_size_m.is_finite() && sc.cell_size_m > 0.0) {
        return Err(Error::decode(&sp, "cell_size_m must be positive"));
    }
    Ok(Some(sc))
}

/// Writes the sidecar of `path` atomically.
pub fn write(path: &Path, sc: &Sidecar) -> Result<()> {
    let sp = sidecar_path(path);
    let text = serde_json::to_string_pretty(sc).map_err(|e| Error::encode(&sp, e.to_string()))?;
    super::write_atomic(&sp, |w| {
        use std::io::Write;
        w.write_all(text.as_bytes())
            .and_then(|_| w.write_all(b"\n"))
            .map_err(|e| Error::io(&sp, e))
    })
}

/// Quantises a heightfield to 0..65535 over its own range.
pub fn quantise(hf: &Heightfield) -> (Vec<u16>, Sidecar) {
    let s = hf.stats();
    let (min, max) = (s.min as f64, s.max as f64);
    let range = max - min;
    let codes = hf
        .data()
        .iter()
        .map(|&h| {
            if range > 0.0 {
                (((h as f64 - min) / range) * 65535.0)
                    .round()
                    .clamp(0.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    let sc = Sidecar {
        format: SIDECAR_FORMAT.to_string(),
        version: 1,
        width: hf.width(),
        height: hf.height(),
        min_m: min,
        max_m: max,
        cell_size_m: hf.cell_size(),
        georef: hf.georef().cloned(),
    };
    (codes, sc)
}

/// Heights in metres from codes and a sidecar.
pub fn dequantise(codes: &[u16], sc: &Sidecar) -> Vec<f32> {
    let step = (sc.max_m - sc.min_m) / 65535.0;
    codes
        .iter()
        .map(|&c| (sc.min_m + c as f64 * step) as f32)
        .collect()
}

/// What the reader of a 16-bit heightmap is told about it where no sidecar
/// says (or to override the sidecar): the metres of its lowest and highest
/// codes, and its cell size.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stated {
    pub range: Option<(f64, f64)>,
    pub cell_size: Option<f64>,
}

impl Stated {
    /// Refuses a range that is not finite and increasing, or a cell size that
    /// is not finite and positive.
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        if let Some((lo, hi)) = self.range
            && !(lo.is_finite() && hi.is_finite() && hi > lo)
        {
            return Err((
                "range",
                format!("range must be two finite heights, the first lower, not ({lo}, {hi})"),
            ));
        }
        if let Some(c) = self.cell_size
            && !(c.is_finite() && c > 0.0)
        {
            return Err((
                "cell_size",
                format!("cell_size must be a finite number of metres > 0, not {c}"),
            ));
        }
        Ok(())
    }
}

/// The sidecar of a `width`×`height` heightmap of `path`: its own (`sc`),
/// with what the user stated replacing its fields; without one, built from
/// what the user stated, which must then give both the range and the cell
/// size (a 16-bit file alone does not say what its codes mean: read as
/// metres on 1 m cells, they would be silently wrong).
pub fn resolve(
    sc: Option<Sidecar>,
    stated: &Stated,
    width: usize,
    height: usize,
    path: &Path,
) -> Result<Sidecar> {
    stated
        .check()
        .map_err(|(_, why)| Error::parameter(format!("{}: {why}", path.display())))?;
    let mut sc = match (sc, stated.range, stated.cell_size) {
        (Some(sc), _, _) => sc,
        (None, Some((min_m, max_m)), Some(cell_size_m)) => Sidecar {
            format: SIDECAR_FORMAT.to_string(),
            version: 1,
            width,
            height,
            min_m,
            max_m,
            cell_size_m,
            georef: None,
        },
        (None, range, cell) => {
            let missing = match (range, cell) {
                (None, None) => "the heights of its lowest and highest codes and its cell size",
                (None, Some(_)) => "the heights of its lowest and highest codes",
                _ => "its cell size",
            };
            return Err(Error::decode(
                path,
                format!(
                    "no sidecar {} says {missing}: state them (Load's `range: (lo, hi)` and \
                     `cell_size`, or the command's --range and --input-cell-size), or write the \
                     sidecar",
                    sidecar_path(path).display()
                ),
            ));
        }
    };
    if let Some((lo, hi)) = stated.range {
        (sc.min_m, sc.max_m) = (lo, hi);
    }
    if let Some(c) = stated.cell_size {
        sc.cell_size_m = c;
    }
    Ok(sc)
}
