//! SRTM `.hgt` tiles: 1201² (3″) or 3601² (1″) big-endian int16 samples, no
//! header, void −32768. The tile's position comes from its name (`N36W112.hgt`
//! is the tile whose south-west sample is at 36°N 112°W); samples are cell
//! centres on whole degrees, so the grid extends half a cell beyond the degree
//! lines, as GDAL reads it.

use std::path::Path;

use crate::error::{Error, Result};
use crate::heightfield::{Crs, GeoRef, Heightfield, metres_per_degree};

pub const VOID: i16 = -32768;

/// Latitude and longitude of the south-west corner from a name such as `N36W112`.
pub fn parse_name(path: &Path) -> Option<(i32, i32)> {
    let stem = path.file_stem()?.to_str()?.to_ascii_uppercase();
    let b = stem.as_bytes();
    if b.len() < 7 {
        return None;
    }
    let lat_sign = match b[0] {
        b'N' => 1,
        b'S' => -1,
        _ => return None,
    };
    let lon_sign = match b[3] {
        b'E' => 1,
        b'W' => -1,
        _ => return None,
    };
    let lat: i32 = stem.get(1..3)?.parse().ok()?;
    let lon: i32 = stem.get(4..7)?.parse().ok()?;
    if lat > 90 || lon > 180 {
        return None;
    }
    Some((lat_sign * lat, lon_sign * lon))
}

/// Reads the bytes of an `.hgt` file named `path`.
pub fn read_bytes(bytes: &[u8], path: &Path) -> Result<Heightfield> {
    let side = match bytes.len() {
        n if n == 1201 * 1201 * 2 => 1201,
        n if n == 3601 * 3601 * 2 => 3601,
        n => {
            return Err(Error::decode(
                path,
                format!(
                    "{n} bytes is neither an SRTM3 (1201², 2884802 bytes) nor an SRTM1 (3601², 25934402 bytes) tile"
                ),
            ));
        }
    };
    let (lat, lon) = parse_name(path).ok_or_else(|| {
        Error::decode(
            path,
            "cannot tell the tile's position from its name (expected, for example, N36W112.hgt)",
        )
    })?;
    let mut voids = Vec::with_capacity(side * side);
    let data: Vec<f32> = bytes
        .chunks_exact(2)
        .map(|c| {
            let v = i16::from_be_bytes([c[0], c[1]]);
            voids.push(v == VOID);
            v as f32
        })
        .collect();
    let step = 1.0 / (side - 1) as f64;
    let georef = GeoRef {
        crs: Some(Crs::from_epsg(4326)),
        transform: [
            lon as f64 - step / 2.0,
            step,
            0.0,
            lat as f64 + 1.0 + step / 2.0,
            0.0,
            -step,
        ],
        pixel_is_point: false,
        geokeys: None,
    };
    let cell = step * metres_per_degree(lat as f64 + 0.5).0;
    Heightfield::new(side, side, data, cell)?
        .with_georef(Some(georef))
        .with_voids(voids)
}

/// Writes an `.hgt` tile. The heightfield must be a 1201² or 3601² EPSG:4326
/// grid whose position matches the file name; heights are rounded to metres.
pub fn write(hf: &Heightfield, path: &Path) -> Result<()> {
    let side = hf.width();
    if hf.height() != side || (side != 1201 && side != 3601) {
        return Err(Error::encode(
            path,
            format!(
                "an .hgt tile is 1201×1201 or 3601×3601, not {}×{}",
                hf.width(),
                hf.height()
            ),
        ));
    }
    let (lat, lon) = parse_name(path).ok_or_else(|| {
        Error::encode(
            path,
            "the file name must give the tile's position, for example N36W112.hgt",
        )
    })?;
    let step = 1.0 / (side - 1) as f64;
    let ok = hf.georef().is_some_and(|g| {
        let t = g.transform;
        g.crs.and_then(|c| c.epsg) == Some(4326)
            && (t[0] - (lon as f64 - step / 2.0)).abs() < step * 1e-3
            && (t[3] - (lat as f64 + 1.0 + step / 2.0)).abs() < step * 1e-3
            && (t[1] - step).abs() < step * 1e-6
            && (t[5] + step).abs() < step * 1e-6
    });
    if !ok {
        return Err(Error::encode(
            path,
            "the heightfield is not the EPSG:4326 tile that this file name describes",
        ));
    }
    super::check_int16_range(hf, path)?;
    let mut bytes = Vec::with_capacity(side * side * 2);
    for &h in hf.data() {
        let v = if h.is_nan() {
            VOID
        } else {
            h.round().clamp(-32767.0, 32767.0) as i16
        };
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    super::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })
}
