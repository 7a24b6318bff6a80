//! The heightfield: the value every terrain operation reads and writes.
//!
//! Elevations are `f32` metres, row-major, row 0 at the north edge. Cells are
//! square in metres once [`crate::terrain::to_square_cells`] has run; a
//! geographic grid straight from a file (SRTM in EPSG:4326) is the one case
//! where they are not, and [`Heightfield::ground_cell_size`] says by how much.

use crate::error::{Error, Result};

/// The largest grid (in cells) this tool allocates: 2^30 cells, 4 GiB of `f32`.
/// Readers check a header against it before allocating anything.
pub const MAX_CELLS: u64 = 1 << 30;

/// The default cell budget: 2^28 cells (1 GiB of `f32` a grid), so that a
/// parameter that multiplies a grid (a Resample to a tiny cell size, a huge
/// Sketch) is refused before it runs for minutes and gigabytes. The CLI's
/// `--max-cells` raises it up to [`MAX_CELLS`].
pub const DEFAULT_CELL_BUDGET: u64 = 1 << 28;

static CELL_BUDGET: std::sync::atomic::AtomicU64 =
    std::sync::atomic::AtomicU64::new(DEFAULT_CELL_BUDGET);

/// Sets the largest grid any reader or node will allocate (clamped to 1 …
/// [`MAX_CELLS`]); returns the budget in force.
pub fn set_cell_budget(cells: u64) -> u64 {
    let b = cells.clamp(1, MAX_CELLS);
    CELL_BUDGET.store(b, std::sync::atomic::Ordering::Relaxed);
    b
}

/// The cell budget in force (see [`set_cell_budget`]).
pub fn cell_budget() -> u64 {
    CELL_BUDGET.load(std::sync::atomic::Ordering::Relaxed)
}

/// Checks a claimed grid size against the cell budget before anything is
/// allocated; returns the cell count.
pub fn check_size(width: u64, height: u64) -> std::result::Result<usize, String> {
    if width == 0 || height == 0 {
        return Err(format!("grid size {width}×{height} is empty"));
    }
    let cells = width.saturating_mul(height);
    let budget = cell_budget();
    if cells > budget {
        let hint = if budget < MAX_CELLS {
            format!(" (--max-cells raises it, up to {MAX_CELLS})")
        } else {
            String::new()
        };
        return Err(format!(
            "grid size {width}×{height} ({cells} cells) exceeds the limit of {budget} cells{hint}"
        ));
    }
    Ok(cells as usize)
}

/// A coordinate reference system, carried through by its EPSG code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Crs {
    /// EPSG code, when the CRS has one.
    pub epsg: Option<u32>,
    /// Geographic (longitude/latitude in degrees) rather than projected (metres).
    pub geographic: bool,
}

impl Crs {
    /// A CRS from an EPSG code, telling geographic codes (the 4000–4999 block,
    /// for example 4326, 4258, 4269) from projected ones.
    pub fn from_epsg(epsg: u32) -> Crs {
        Crs {
            epsg: Some(epsg),
            geographic: (4000..5000).contains(&epsg),
        }
    }
}

/// Georeferencing: CRS and the affine geotransform in GDAL's convention
/// (`x = t[0] + col·t[1] + row·t[2]`, `y = t[3] + col·t[4] + row·t[5]`, for the
/// top-left *corner* of cell (col, row)).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeoRef {
    pub crs: Option<Crs>,
    pub transform: [f64; 6],
    /// The file declared PixelIsPoint; kept so it is written back the same way.
    /// The transform above is always corner-based.
    #[serde(default)]
    pub pixel_is_point: bool,
    /// A user-defined CRS (one without an EPSG code) as the GeoTIFF it came
    /// from defined it, written back unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geokeys: Option<GeoKeyDirectory>,
}

/// A GeoTIFF's GeoKey directory with the parameters it points to.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeoKeyDirectory {
    /// GeoKeyDirectoryTag (34735): the header and the keys, 4 shorts each.
    pub directory: Vec<u16>,
    /// GeoDoubleParamsTag (34736).
    #[serde(default)]
    pub doubles: Vec<f64>,
    /// GeoAsciiParamsTag (34737).
    #[serde(default)]
    pub ascii: String,
}

impl GeoRef {
    /// Whether the grid is geographic (degrees).
    pub fn is_geographic(&self) -> bool {
        self.crs.is_some_and(|c| c.geographic)
    }

    /// The transform has no rotation or shear terms.
    pub fn is_north_up(&self) -> bool {
        self.transform[2] == 0.0 && self.transform[4] == 0.0
    }

    /// Map coordinates of the centre of the grid.
    pub fn centre(&self, width: usize, height: usize) -> (f64, f64) {
        let t = &self.transform;
        let (c, r) = (width as f64 / 2.0, height as f64 / 2.0);
        (t[0] + c * t[1] + r * t[2], t[3] + c * t[4] + r * t[5])
    }

    /// The same georeferencing for a grid resampled so that one new cell spans
    /// `sx` × `sy` old cells, keeping the top-left corner.
    pub fn scaled(&self, sx: f64, sy: f64) -> GeoRef {
        let t = self.transform;
        GeoRef {
            transform: [t[0], t[1] * sx, t[2] * sy, t[3], t[4] * sx, t[5] * sy],
            ..self.clone()
        }
    }

    /// A local, north-up frame without a CRS: origin at the grid's top-left
    /// corner, `cell` metres per cell (for sketches and other grids without
    /// a place, so files still record their cell size).
    pub fn local(height: usize, cell: f64) -> GeoRef {
        GeoRef {
            crs: None,
            transform: [0.0, cell, 0.0, height as f64 * cell, 0.0, -cell],
            pixel_is_point: false,
            geokeys: None,
        }
    }

    /// The same georeferencing for the sub-grid whose top-left cell is (col, row).
    pub fn offset(&self, col: f64, row: f64) -> GeoRef {
        let t = self.transform;
        GeoRef {
            transform: [
                t[0] + col * t[1] + row * t[2],
                t[1],
                t[2],
                t[3] + col * t[4] + row * t[5],
                t[4],
                t[5],
            ],
            ..self.clone()
        }
    }
}

/// WGS84 metres per degree of latitude and of longitude at latitude `lat` (degrees).
pub fn metres_per_degree(lat: f64) -> (f64, f64) {
    let p = lat.to_radians();
    let per_lat = 111_132.954 - 559.822 * (2.0 * p).cos() + 1.175 * (4.0 * p).cos();
    let per_lon = 111_412.84 * p.cos() - 93.5 * (3.0 * p).cos() + 0.118 * (5.0 * p).cos();
    (per_lat, per_lon)
}

/// Summary statistics over the cells that are not void.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Stats {
    pub min: f32,
    pub max: f32,
    pub mean: f64,
    pub valid: usize,
    pub voids: usize,
}

/// A grid of elevations in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Heightfield {
    width: usize,
    height: usize,
    data: Vec<f32>,
    cell_size: f64,
    georef: Option<GeoRef>,
    /// `true` where the cell is void (nodata); `None` when there are no voids.
    voids: Option<Vec<bool>>,
}

impl Heightfield {
    /// A heightfield from row-major elevations; `data.len()` must be `width·height`.
    pub fn new(width: usize, height: usize, data: Vec<f32>, cell_size: f64) -> Result<Self> {
        check_size(width as u64, height as u64).map_err(Error::parameter)?;
        if data.len() != width * height {
            return Err(Error::parameter(format!(
                "{} elevations given for a {width}×{height} grid",
                data.len()
            )));
        }
        if !(cell_size.is_finite() && cell_size > 0.0) {
            return Err(Error::parameter(format!(
                "cell size {cell_size} m must be positive"
            )));
        }
        Ok(Heightfield {
            width,
            height,
            data,
            cell_size,
            georef: None,
            voids: None,
        })
    }

    /// A constant heightfield.
    pub fn filled(width: usize, height: usize, value: f32, cell_size: f64) -> Result<Self> {
        check_size(width as u64, height as u64).map_err(Error::parameter)?;
        Self::new(width, height, vec![value; width * height], cell_size)
    }

    /// Attaches georeferencing.
    pub fn with_georef(mut self, georef: Option<GeoRef>) -> Self {
        self.georef = georef;
        self
    }

    /// Marks void cells (`true` = void). Void cells hold NaN. A mask without any
    /// void is dropped.
    pub fn with_voids(mut self, mask: Vec<bool>) -> Result<Self> {
        if mask.len() != self.data.len() {
            return Err(Error::parameter("void mask size differs from the grid"));
        }
        if mask.iter().any(|&v| v) {
            for (h, &v) in self.data.iter_mut().zip(&mask) {
                if v {
                    *h = f32::NAN;
                }
            }
            self.voids = Some(mask);
        } else {
            self.voids = None;
        }
        Ok(self)
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn len(&self) -> usize {
        self.data.len()
    }
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    /// Elevations, row-major, north up. Void cells hold NaN.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }
    /// Nominal cell size in metres. For a geographic grid that has not been
    /// made square this is the north–south size; see [`Self::ground_cell_size`].
    pub fn cell_size(&self) -> f64 {
        self.cell_size
    }
    pub fn set_cell_size(&mut self, cell_size: f64) {
        self.cell_size = cell_size;
    }
    pub fn georef(&self) -> Option<&GeoRef> {
        self.georef.as_ref()
    }
    pub fn set_georef(&mut self, georef: Option<GeoRef>) {
        self.georef = georef;
    }
    /// The void mask, if any cell is void.
    pub fn voids(&self) -> Option<&[bool]> {
        self.voids.as_deref()
    }
    pub fn void_count(&self) -> usize {
        self.voids
            .as_ref()
            .map_or(0, |m| m.iter().filter(|&&v| v).count())
    }
    /// Removes the void mask (after the caller has given every void a value).
    pub(crate) fn clear_voids(&mut self) {
        self.voids = None;
    }
    pub fn is_void(&self, x: usize, y: usize) -> bool {
        self.voids.as_ref().is_some_and(|m| m[y * self.width + x])
    }

    /// Elevation at (x, y); x eastwards, y southwards.
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    pub fn set(&mut self, x: usize, y: usize, value: f32) {
        self.data[y * self.width + x] = value;
    }
    /// One row.
    pub fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Ground size of a cell in metres, east–west and north–south. For a
    /// geographic grid it is computed from the geotransform at the grid's centre
    /// latitude; otherwise both are [`Self::cell_size`].
    pub fn ground_cell_size(&self) -> (f64, f64) {
        match &self.georef {
            Some(g) if g.is_geographic() && g.is_north_up() => {
                let (_, lat) = g.centre(self.width, self.height);
                let (per_lat, per_lon) = metres_per_degree(lat);
                (
                    g.transform[1].abs() * per_lon,
                    g.transform[5].abs() * per_lat,
                )
            }
            _ => (self.cell_size, self.cell_size),
        }
    }

    /// Whether cells are square on the ground (within 0.1 %).
    pub fn has_square_cells(&self) -> bool {
        let (dx, dy) = self.ground_cell_size();
        (dx / dy - 1.0).abs() < 1e-3
    }

    /// Min, max and mean over non-void cells (NaN-free when any cell is valid).
    pub fn stats(&self) -> Stats {
        let mut min = f32::INFINITY;
        let mut max = f32::NEG_INFINITY;
        let mut sum = 0.0f64;
        let mut valid = 0usize;
        for &h in &self.data {
            if !h.is_nan() {
                min = min.min(h);
                max = max.max(h);
                sum += h as f64;
                valid += 1;
            }
        }
        if valid == 0 {
            min = f32::NAN;
            max = f32::NAN;
        }
        Stats {
            min,
            max,
            mean: if valid > 0 {
                sum / valid as f64
            } else {
                f64::NAN
            },
            valid,
            voids: self.data.len() - valid,
        }
    }

    /// A sub-grid of `w`×`h` cells whose top-left cell is (x0, y0).
    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> Result<Heightfield> {
        // Checked: offsets from a graph may be anything up to usize::MAX.
        let fits = |o: usize, n: usize, size: usize| o.checked_add(n).is_some_and(|e| e <= size);
        if !fits(x0, w, self.width) || !fits(y0, h, self.height) || w == 0 || h == 0 {
            return Err(Error::parameter(format!(
                "crop {w}×{h} at ({x0}, {y0}) is outside the {}×{} grid",
                self.width, self.height
            )));
        }
        let mut data = Vec::with_capacity(w * h);
        for y in y0..y0 + h {
            data.extend_from_slice(&self.data[y * self.width + x0..y * self.width + x0 + w]);
        }
        let voids = self.voids.as_ref().map(|m| {
            let mut out = Vec::with_capacity(w * h);
            for y in y0..y0 + h {
                out.extend_from_slice(&m[y * self.width + x0..y * self.width + x0 + w]);
            }
            out
        });
        let mut out = Heightfield::new(w, h, data, self.cell_size)?
            .with_georef(self.georef.as_ref().map(|g| g.offset(x0 as f64, y0 as f64)));
        if let Some(v) = voids {
            out = out.with_voids(v)?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_limit_refuses_absurd_headers() {
        assert!(check_size(1 << 16, 1 << 15).is_err());
        assert!(check_size(0, 10).is_err());
        assert_eq!(check_size(1201, 1201), Ok(1201 * 1201));
    }

    #[test]
    fn a_crop_whose_end_overflows_is_refused() {
        let hf = Heightfield::new(4, 4, vec![0.0; 16], 1.0).unwrap();
        let e = hf.crop(usize::MAX, 0, 2, 2).unwrap_err().to_string();
        assert!(e.contains("outside the 4×4 grid"), "{e}");
        assert!(hf.crop(0, usize::MAX - 1, 2, 2).is_err());
        assert_eq!(hf.crop(2, 2, 2, 2).unwrap().width(), 2);
    }

    #[test]
    fn stats_skip_voids() {
        let hf = Heightfield::new(2, 2, vec![1.0, 2.0, 3.0, 100.0], 1.0)
            .unwrap()
            .with_voids(vec![false, false, false, true])
            .unwrap();
        let s = hf.stats();
        assert_eq!((s.min, s.max, s.valid, s.voids), (1.0, 3.0, 3, 1));
        assert_eq!(s.mean, 2.0);
    }

    #[test]
    fn geographic_cells_shrink_east_west() {
        let g = GeoRef {
            crs: Some(Crs::from_epsg(4326)),
            transform: [-112.0, 1.0 / 1200.0, 0.0, 45.5, 0.0, -1.0 / 1200.0],
            pixel_is_point: false,
            geokeys: None,
        };
        let hf = Heightfield::filled(1200, 1200, 0.0, 92.6)
            .unwrap()
            .with_georef(Some(g));
        let (dx, dy) = hf.ground_cell_size();
        assert!((dy - 92.6).abs() < 0.3, "{dy}");
        assert!((dx / dy - 45f64.to_radians().cos()).abs() < 0.01, "{dx}");
        assert!(!hf.has_square_cells());
    }
}
