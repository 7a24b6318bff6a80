//! Training datasets cut from real DEM tiles (`styledem dataset`).
//!
//! Each SRTM tile is mosaicked with its eight neighbours (where the inputs have
//! them), cropped to the tile plus half a patch on every side, resampled to
//! square cells of the requested size, void-filled, and cut into patches on a
//! regular grid; a patch belongs to the tile that holds its centre, so no patch
//! is cut twice. Patches that are mostly void, mostly sea (|h| ≤ 0.5 m) or
//! nearly flat are dropped. Each kept patch is normalised to [−1, 1] by its own
//! range, which is kept, so heights can be put back in metres; the same
//! normalisation is used at inference. Excluded tiles contribute no cell, not
//! even as context, so they stay unseen for evaluation.
//!
//! Inputs that are not SRTM tiles (any other georeferenced grid) are cut on
//! their own after being made square.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::heightfield::{Crs, GeoRef, Heightfield, metres_per_degree};
use crate::terrain::{fill_voids, resample_to_cell_size, to_square_cells};

/// Relief class boundaries in metres: class k holds reliefs in `[B[k-1], B[k])`.
pub const RELIEF_BOUNDS_M: [f32; 7] = [50.0, 100.0, 200.0, 400.0, 800.0, 1600.0, 3200.0];

/// The relief class (0..=7) of a patch whose max − min is `relief` metres.
pub fn relief_class(relief: f32) -> u8 {
    RELIEF_BOUNDS_M.iter().take_while(|&&b| relief >= b).count() as u8
}

/// How to cut a dataset.
#[derive(Debug, Clone)]
pub struct DatasetOptions {
    pub cell_size: f64,
    pub size: usize,
    pub stride: usize,
    /// Drop patches with more void cells than this share (before filling).
    pub max_void_fraction: f64,
    /// Drop patches with more sea cells (|h| ≤ 0.5 m) than this share.
    pub max_sea_fraction: f64,
    /// Drop patches whose relief is below this many metres.
    pub min_relief_m: f32,
    /// Tile names (file stems, case-insensitive) to leave out entirely.
    pub exclude: Vec<String>,
    /// Where to report progress (stage `tiles`: tiles cut).
    pub progress: crate::progress::Progress,
}

/// One normalised patch.
#[derive(Debug, Clone)]
pub struct Patch {
    /// `size²` values in [−1, 1], row-major, north up.
    pub values: Vec<f32>,
    pub min_m: f32,
    pub max_m: f32,
    pub class: u8,
    /// Index into [`Dataset::tiles`].
    pub tile: u32,
    /// Map coordinates of the patch's top-left corner.
    pub origin: [f64; 2],
}

/// Why patches were dropped, and how many were kept.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counts {
    pub kept: usize,
    pub void: usize,
    pub sea: usize,
    pub flat: usize,
    pub per_class: [usize; 8],
}

/// A cut dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub options: DatasetOptions,
    pub tiles: Vec<String>,
    pub patches: Vec<Patch>,
    pub counts: Counts,
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// Reads the inputs and cuts the dataset.
pub fn build(inputs: &[PathBuf], options: &DatasetOptions) -> Result<Dataset> {
    if options.size < 8 || options.stride == 0 {
        return Err(Error::parameter("patch size must be ≥ 8 and stride ≥ 1"));
    }
    let excluded = |p: &Path| {
        options
            .exclude
            .iter()
            .any(|e| e.eq_ignore_ascii_case(&stem(p)))
    };
    let mut paths: Vec<&PathBuf> = inputs.iter().filter(|p| !excluded(p)).collect();
    paths.sort_by_key(|p| stem(p));
    paths.dedup_by_key(|p| stem(p));
    let grids: Vec<Heightfield> = paths
        .par_iter()
        .map(|p| crate::io::read(p))
        .collect::<Result<_>>()?;

    // SRTM tiles by their south-west corner; everything else on its own.
    let mut srtm: HashMap<(i32, i32), usize> = HashMap::new();
    for (i, (p, g)) in paths.iter().zip(&grids).enumerate() {
        if let Some(pos) = srtm_position(p, g) {
            srtm.insert(pos, i);
        }
    }
    let tiles: Vec<String> = paths.iter().map(|p| stem(p)).collect();
    let cut_so_far = std::sync::atomic::AtomicU64::new(0);
    let total = paths.len() as u64;
    options.progress.report("tiles", 0, total);
    let per_patch: Vec<(Vec<Patch>, Counts)> = (0..paths.len())
        .into_par_iter()
        .map(|i| {
            let region = match srtm_position(paths[i], &grids[i]) {
                Some(pos) => srtm_region(pos, &grids, &srtm, options)?,
                None => Region {
                    grid: to_square_cells(&grids[i], Some(options.cell_size))?,
                    bounds: None,
                },
            };
            let out = cut(region, i as u32, options);
            let done = cut_so_far.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            options.progress.report("tiles", done, total);
            out
        })
        .collect::<Result<_>>()?;
    let mut counts = Counts::default();
    let mut patches = Vec::new();
    for (p, c) in per_patch {
        patches.extend(p);
        counts.kept += c.kept;
        counts.void += c.void;
        counts.sea += c.sea;
        counts.flat += c.flat;
        for k in 0..8 {
            counts.per_class[k] += c.per_class[k];
        }
    }
    Ok(Dataset {
        options: options.clone(),
        tiles,
        patches,
        counts,
    })
}

/// The tile's south-west corner when it is a whole-degree SRTM tile in EPSG:4326.
fn srtm_position(path: &Path, g: &Heightfield) -> Option<(i32, i32)> {
    let pos = crate::io::hgt::parse_name(path)?;
    let side = g.width();
    let geo = g.georef()?;
    let ok = g.height() == side
        && (side == 1201 || side == 3601)
        && geo.crs.and_then(|c| c.epsg) == Some(4326)
        && geo.is_north_up();
    ok.then_some(pos)
}

/// A square-celled grid to cut, and the map bounds (x0, x1, y0, y1) that a
/// patch centre must fall in.
struct Region {
    grid: Heightfield,
    bounds: Option<[f64; 4]>,
}

/// The tile at `pos` with half a patch of context from its neighbours, made square.
fn srtm_region(
    (lat, lon): (i32, i32),
    grids: &[Heightfield],
    srtm: &HashMap<(i32, i32), usize>,
    options: &DatasetOptions,
) -> Result<Region> {
    let centre = &grids[srtm[&(lat, lon)]];
    let side = centre.width();
    let n = side - 1; // samples per degree
    let step = 1.0 / n as f64;
    let (per_lat, per_lon) = metres_per_degree(lat as f64 + 0.5);
    let half_m = options.size as f64 * options.cell_size / 2.0;
    let my = ((half_m / (per_lat * step)).ceil() as usize + 2).min(n);
    let mx = ((half_m / (per_lon * step)).ceil() as usize + 2).min(n);
    // Mosaic rows/cols: the centre tile spans [my, my + side) × [mx, mx + side).
    let (w, h) = (side + 2 * mx, side + 2 * my);
    let mut data = vec![f32::NAN; w * h];
    let mut voids = vec![true; w * h];
    for dy in -1i32..=1 {
        for dx in -1i32..=1 {
            let Some(&gi) = srtm.get(&(lat + dy, lon + dx)) else {
                continue;
            };
            let g = &grids[gi];
            if g.width() != side {
                continue;
            }
            // Row 0 of the mosaic is `my` samples north of the centre tile's row 0.
            let row0 = my as i64 - dy as i64 * n as i64;
            let col0 = mx as i64 + dx as i64 * n as i64;
            for r in 0..side {
                let y = row0 + r as i64;
                if y < 0 || y >= h as i64 {
                    continue;
                }
                for c in 0..side {
                    let x = col0 + c as i64;
                    if x < 0 || x >= w as i64 {
                        continue;
                    }
                    let i = y as usize * w + x as usize;
                    if voids[i] && !g.is_void(c, r) {
                        data[i] = g.get(c, r);
                        voids[i] = false;
                    }
                }
            }
        }
    }
    let t = centre.georef().map(|g| g.transform).unwrap_or_default();
    let georef = GeoRef {
        crs: Some(Crs::from_epsg(4326)),
        transform: [
            t[0] - mx as f64 * step,
            step,
            0.0,
            t[3] + my as f64 * step,
            0.0,
            -step,
        ],
        pixel_is_point: false,
        geokeys: None,
    };
    let mosaic = Heightfield::new(w, h, data, per_lat * step)?
        .with_georef(Some(georef))
        .with_voids(voids)?;
    let grid = resample_to_cell_size(&mosaic, options.cell_size)?;
    Ok(Region {
        grid,
        bounds: Some([lon as f64, lon as f64 + 1.0, lat as f64, lat as f64 + 1.0]),
    })
}

/// Cuts the patches of one region.
fn cut(region: Region, tile: u32, o: &DatasetOptions) -> Result<(Vec<Patch>, Counts)> {
    let mut grid = region.grid;
    let mask: Option<Vec<bool>> = grid.voids().map(|m| m.to_vec());
    let mut counts = Counts::default();
    let mut patches = Vec::new();
    if grid.width() < o.size || grid.height() < o.size {
        return Ok((patches, counts));
    }
    if mask.is_some() {
        if grid.void_count() == grid.len() {
            return Ok((patches, counts));
        }
        fill_voids(&mut grid)?;
    }
    let t = grid.georef().map(|g| g.transform);
    let s = o.size;
    let mut y = 0;
    while y + s <= grid.height() {
        let mut x = 0;
        while x + s <= grid.width() {
            let (cx, cy) = (x as f64 + s as f64 / 2.0, y as f64 + s as f64 / 2.0);
            let origin = t.map_or([x as f64, y as f64], |t| {
                [t[0] + x as f64 * t[1], t[3] + y as f64 * t[5]]
            });
            let inside = match (region.bounds, t) {
                (Some([x0, x1, y0, y1]), Some(t)) => {
                    let (mx, my) = (t[0] + cx * t[1], t[3] + cy * t[5]);
                    mx >= x0 && mx < x1 && my >= y0 && my < y1
                }
                _ => true,
            };
            if inside {
                match make_patch(&grid, mask.as_deref(), x, y, o) {
                    Ok((values, min_m, max_m)) => {
                        let class = relief_class(max_m - min_m);
                        counts.kept += 1;
                        counts.per_class[class as usize] += 1;
                        patches.push(Patch {
                            values,
                            min_m,
                            max_m,
                            class,
                            tile,
                            origin,
                        });
                    }
                    Err(Drop::Void) => counts.void += 1,
                    Err(Drop::Sea) => counts.sea += 1,
                    Err(Drop::Flat) => counts.flat += 1,
                }
            }
            x += o.stride;
        }
        y += o.stride;
    }
    Ok((patches, counts))
}

enum Drop {
    Void,
    Sea,
    Flat,
}

fn make_patch(
    grid: &Heightfield,
    mask: Option<&[bool]>,
    x0: usize,
    y0: usize,
    o: &DatasetOptions,
) -> std::result::Result<(Vec<f32>, f32, f32), Drop> {
    let s = o.size;
    let w = grid.width();
    let mut values = Vec::with_capacity(s * s);
    let (mut voids, mut sea) = (0usize, 0usize);
    for y in y0..y0 + s {
        let row = &grid.row(y)[x0..x0 + s];
        values.extend_from_slice(row);
        if let Some(m) = mask {
            voids += m[y * w + x0..y * w + x0 + s].iter().filter(|&&v| v).count();
        }
        sea += row.iter().filter(|h| h.abs() <= 0.5).count();
    }
    let n = (s * s) as f64;
    if voids as f64 / n > o.max_void_fraction {
        return Err(Drop::Void);
    }
    if sea as f64 / n > o.max_sea_fraction {
        return Err(Drop::Sea);
    }
    let (min, max) = values
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if max - min < o.min_relief_m {
        return Err(Drop::Flat);
    }
    let k = 2.0 / (max - min);
    for v in &mut values {
        *v = (*v - min) * k - 1.0;
    }
    Ok((values, min, max))
}

/// Writes the dataset as one safetensors file (atomically):
///
/// - `patches`: F16 (or F32) `[n, 1, size, size]`, values in [−1, 1];
/// - `range_m`: F32 `[n, 2]`, each patch's (min, max) in metres;
/// - `relief_class`: U8 `[n]` (see [`RELIEF_BOUNDS_M`]);
/// - `tile`: I32 `[n]`, index into the `tiles` metadata list;
/// - `origin`: F64 `[n, 2]`, map coordinates of each patch's top-left corner;
///
/// and metadata: format, version, cell size, size, stride, tiles, excluded,
/// counts, tool version.
pub fn write(ds: &Dataset, path: &Path, f32_values: bool) -> Result<()> {
    let n = ds.patches.len();
    let s = ds.options.size;
    let values: Vec<u8> = if f32_values {
        ds.patches
            .iter()
            .flat_map(|p| p.values.iter().flat_map(|v| v.to_le_bytes()))
            .collect()
    } else {
        ds.patches
            .iter()
            .flat_map(|p| {
                p.values
                    .iter()
                    .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
            })
            .collect()
    };
    let range: Vec<u8> = ds
        .patches
        .iter()
        .flat_map(|p| [p.min_m, p.max_m])
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let class: Vec<u8> = ds.patches.iter().map(|p| p.class).collect();
    let tile: Vec<u8> = ds
        .patches
        .iter()
        .flat_map(|p| (p.tile as i32).to_le_bytes())
        .collect();
    let origin: Vec<u8> = ds
        .patches
        .iter()
        .flat_map(|p| p.origin)
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let tensors = [
        (
            "patches",
            if f32_values { "F32" } else { "F16" },
            vec![n, 1, s, s],
            &values,
        ),
        ("range_m", "F32", vec![n, 2], &range),
        ("relief_class", "U8", vec![n], &class),
        ("tile", "I32", vec![n], &tile),
        ("origin", "F64", vec![n, 2], &origin),
    ];
    let meta: BTreeMap<&str, String> = [
        ("format", "styledem-dataset".to_string()),
        ("version", "1".to_string()),
        ("cell_size_m", ds.options.cell_size.to_string()),
        ("size", s.to_string()),
        ("stride", ds.options.stride.to_string()),
        ("tiles", to_json(&ds.tiles)),
        ("excluded", to_json(&ds.options.exclude)),
        ("counts", to_json(&ds.counts)),
        ("relief_bounds_m", to_json(&RELIEF_BOUNDS_M)),
        (
            "tool",
            concat!("styledem ", env!("CARGO_PKG_VERSION")).to_string(),
        ),
    ]
    .into_iter()
    .collect();
    let bytes = crate::safetensors_file::serialize(&tensors, &meta);
    crate::io::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })
}

/// A metadata value as JSON.
fn to_json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relief_classes_follow_their_bounds() {
        assert_eq!(relief_class(0.0), 0);
        assert_eq!(relief_class(49.9), 0);
        assert_eq!(relief_class(50.0), 1);
        assert_eq!(relief_class(799.0), 4);
        assert_eq!(relief_class(5000.0), 7);
    }

    #[test]
    fn patches_are_normalised_and_filtered() {
        let (w, h) = (64, 32);
        let data: Vec<f32> = (0..w * h)
            .map(|i| {
                if i % w < 32 {
                    0.0
                } else {
                    100.0 + (i % w) as f32 * 10.0
                }
            })
            .collect();
        let grid = Heightfield::new(w, h, data, 100.0).unwrap();
        let o = DatasetOptions {
            cell_size: 100.0,
            size: 32,
            stride: 32,
            max_void_fraction: 0.05,
            max_sea_fraction: 0.5,
            min_relief_m: 10.0,
            exclude: vec![],
            progress: Default::default(),
        };
        let (patches, counts) = cut(Region { grid, bounds: None }, 0, &o).unwrap();
        assert_eq!((counts.kept, counts.sea), (1, 1));
        let p = &patches[0];
        assert_eq!((p.min_m, p.max_m), (420.0, 730.0));
        let (lo, hi) = p
            .values
            .iter()
            .fold((1f32, -1f32), |(a, b), &v| (a.min(v), b.max(v)));
        assert_eq!((lo, hi), (-1.0, 1.0));
        assert_eq!(p.class, relief_class(310.0));
    }
}
