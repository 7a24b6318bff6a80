//! ESRI ASCII grids (`.asc`): a header (`ncols`, `nrows`, `xllcorner` or
//! `xllcenter`, `yllcorner` or `yllcenter`, `cellsize` or `dx`/`dy`, optional
//! `NODATA_value`) followed by rows from north to south.
//!
//! The format carries no CRS. A grid whose cell size is below 0.1 and whose
//! extent lies within ±180°/±90° is taken to be geographic (EPSG:4326), as SRTM
//! exports are; any other grid is taken to be in metres.

use std::path::Path;

use crate::error::{Error, Result};
use crate::heightfield::{Crs, GeoRef, Heightfield, check_size, metres_per_degree};

const NODATA_OUT: f32 = -9999.0;

/// Reads the bytes of an ASCII grid named `path`.
pub fn read_bytes(bytes: &[u8], path: &Path) -> Result<Heightfield> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| Error::decode(path, "an ASCII grid must be text (found non-UTF-8 bytes)"))?;
    let mut tokens = text.split_ascii_whitespace().peekable();
    let (mut ncols, mut nrows) = (None, None);
    let (mut xll, mut yll, mut centre) = (None, None, false);
    let (mut dx, mut dy) = (None, None);
    let mut nodata: Option<f64> = None;
    while let Some(&tok) = tokens.peek() {
        if !tok.starts_with(|c: char| c.is_ascii_alphabetic()) {
            break;
        }
        let key = tok.to_ascii_lowercase();
        tokens.next();
        let value = tokens
            .next()
            .ok_or_else(|| Error::decode(path, format!("header key {tok} has no value")))?;
        let num: f64 = value
            .parse()
            .map_err(|_| Error::decode(path, format!("header {tok}: {value:?} is not a number")))?;
        match key.as_str() {
            "ncols" => ncols = Some(num),
            "nrows" => nrows = Some(num),
            "xllcorner" => xll = Some(num),
            "yllcorner" => yll = Some(num),
            "xllcenter" => {
                xll = Some(num);
                centre = true
            }
            "yllcenter" => {
                yll = Some(num);
                centre = true
            }
            "cellsize" => {
                dx = Some(num);
                dy = Some(num)
            }
            "dx" | "xdim" => dx = Some(num),
            "dy" | "ydim" => dy = Some(num),
            "nodata_value" => nodata = Some(num),
            _ => return Err(Error::decode(path, format!("unknown header key {tok}"))),
        }
    }
    let need = |v: Option<f64>, name: &str| {
        v.ok_or_else(|| Error::decode(path, format!("the header has no {name}")))
    };
    let (ncols, nrows) = (need(ncols, "ncols")?, need(nrows, "nrows")?);
    let (dx, dy) = (need(dx, "cellsize")?, need(dy, "cellsize")?);
    let (xll, yll) = (need(xll, "xllcorner")?, need(yll, "yllcorner")?);
    if ncols.fract() != 0.0 || nrows.fract() != 0.0 || ncols < 1.0 || nrows < 1.0 {
        return Err(Error::decode(
            path,
            format!("grid size {ncols}×{nrows} is not valid"),
        ));
    }
    if !(dx > 0.0 && dy > 0.0 && dx.is_finite() && dy.is_finite()) {
        return Err(Error::decode(path, "cellsize must be positive"));
    }
    let cells = check_size(ncols as u64, nrows as u64).map_err(|r| Error::limits(path, r))?;
    let (w, h) = (ncols as usize, nrows as usize);
    // Never reserve more than the text could hold (each value takes ≥ 2 bytes).
    let mut data = Vec::with_capacity(cells.min(bytes.len() / 2 + 1));
    let mut voids = Vec::with_capacity(data.capacity());
    for tok in tokens {
        let v: f64 = tok
            .parse()
            .map_err(|_| Error::decode(path, format!("{tok:?} is not a number")))?;
        if data.len() == cells {
            return Err(Error::decode(path, format!("more than {w}×{h} values")));
        }
        let void = nodata.is_some_and(|n| v == n) || v.is_nan();
        voids.push(void);
        data.push(v as f32);
    }
    if data.len() != cells {
        return Err(Error::decode(
            path,
            format!("truncated: {} of {w}×{h} values", data.len()),
        ));
    }
    let (x0, ybottom) = if centre {
        (xll - dx / 2.0, yll - dy / 2.0)
    } else {
        (xll, yll)
    };
    let top = ybottom + h as f64 * dy;
    let geographic = dx < 0.1
        && dy < 0.1
        && x0 >= -180.5
        && x0 + w as f64 * dx <= 180.5
        && ybottom >= -90.5
        && top <= 90.5;
    let georef = GeoRef {
        crs: geographic.then(|| Crs::from_epsg(4326)),
        transform: [x0, dx, 0.0, top, 0.0, -dy],
        pixel_is_point: false,
        geokeys: None,
    };
    let cell = if geographic {
        dy * metres_per_degree((top + ybottom) / 2.0).0
    } else {
        dy
    };
    Heightfield::new(w, h, data, cell)?
        .with_georef(Some(georef))
        .with_voids(voids)
}

/// Writes an ASCII grid. Values are written in the shortest form that reads
/// back to the same `f32`, so the round trip is exact.
pub fn write(hf: &Heightfield, path: &Path) -> Result<()> {
    let (w, h) = (hf.width(), hf.height());
    let (x0, top, dx, dy) = match hf.georef() {
        Some(g) if g.is_north_up() && g.transform[5] < 0.0 && g.transform[1] > 0.0 => {
            let t = g.transform;
            (t[0], t[3], t[1], -t[5])
        }
        Some(_) => {
            return Err(Error::encode(
                path,
                "an ASCII grid cannot hold a rotated or south-up geotransform",
            ));
        }
        None => (
            0.0,
            hf.height() as f64 * hf.cell_size(),
            hf.cell_size(),
            hf.cell_size(),
        ),
    };
    let mut out = String::with_capacity(w * h * 8 + 256);
    use std::fmt::Write as _;
    let _ = writeln!(out, "ncols        {w}");
    let _ = writeln!(out, "nrows        {h}");
    let _ = writeln!(out, "xllcorner    {x0:?}");
    let _ = writeln!(out, "yllcorner    {:?}", top - h as f64 * dy);
    if dx == dy {
        let _ = writeln!(out, "cellsize     {dx:?}");
    } else {
        let _ = writeln!(out, "dx           {dx:?}");
        let _ = writeln!(out, "dy           {dy:?}");
    }
    if hf.void_count() > 0 {
        let _ = writeln!(out, "NODATA_value {NODATA_OUT}");
    }
    for y in 0..h {
        for (x, &v) in hf.row(y).iter().enumerate() {
            if x > 0 {
                out.push(' ');
            }
            let v = if v.is_nan() { NODATA_OUT } else { v };
            let _ = write!(out, "{v}");
        }
        out.push('\n');
    }
    super::write_atomic(path, |f| {
        use std::io::Write;
        f.write_all(out.as_bytes()).map_err(|e| Error::io(path, e))
    })
}
