//! Sketches: a heightfield from vector strokes, interpolated as diffusion
//! curves (Hnaidi et al. 2010), or from a painted grayscale image.
//!
//! Ridges, valleys and level-set curves fix the cells they cover (a ridge or
//! valley over its width, at the elevation interpolated along its points; a
//! level set along its closed curve); with `edges: Base` the grid's border is
//! fixed at the base elevation. Every other cell solves Laplace's equation
//! with the multigrid membrane solver of [`super::fill`], so the surface meets
//! every stroke and is smooth between them. Strokes are drawn and solved on a
//! grid up to 4× finer and averaged onto the sketch's cells (antialiased): a
//! cell a stroke crosses takes its mean over the cell. Peaks and basins are then
//! raised or lowered onto the solved surface with a smooth bump of their
//! radius, reaching their elevation exactly at their centre.

use serde::{Deserialize, Serialize};

use super::blend::nearest_on_segment as nearest;
use crate::error::{Error, Result};
use crate::heightfield::{GeoRef, Heightfield, check_size};

/// One vector stroke, in cell coordinates (x east, y south, from the grid's
/// top-left corner; a cell's centre is at +0.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum SketchStroke {
    /// A ridge line through `(x, y, elevation)` points, `width` cells wide.
    Ridge {
        points: Vec<(f64, f64, f32)>,
        #[serde(default = "one")]
        width: f64,
    },
    /// A valley line, as a ridge.
    Valley {
        points: Vec<(f64, f64, f32)>,
        #[serde(default = "one")]
        width: f64,
    },
    /// A summit at `elevation`, blending into the surface over `radius` cells.
    Peak {
        x: f64,
        y: f64,
        elevation: f32,
        radius: f64,
    },
    /// A low point at `elevation`, blending into the surface over `radius` cells.
    Basin {
        x: f64,
        y: f64,
        elevation: f32,
        radius: f64,
    },
    /// A closed level-set curve (contour line) at `elevation`.
    LevelSet {
        points: Vec<(f64, f64)>,
        elevation: f32,
    },
}

fn one() -> f64 {
    1.0
}

impl SketchStroke {
    /// The stroke on a grid `k` times finer (coordinates and widths times
    /// `k`; peaks and basins, applied on the sketch's own grid, unchanged).
    fn scaled(&self, k: f64) -> SketchStroke {
        let line = |points: &[(f64, f64, f32)]| -> Vec<(f64, f64, f32)> {
            points.iter().map(|&(x, y, e)| (x * k, y * k, e)).collect()
        };
        match self {
            SketchStroke::Ridge { points, width } => SketchStroke::Ridge {
                points: line(points),
                width: width * k,
            },
            SketchStroke::Valley { points, width } => SketchStroke::Valley {
                points: line(points),
                width: width * k,
            },
            SketchStroke::LevelSet { points, elevation } => SketchStroke::LevelSet {
                points: points.iter().map(|&(x, y)| (x * k, y * k)).collect(),
                elevation: *elevation,
            },
            other => other.clone(),
        }
    }

    /// A peak's or basin's centre, elevation and radius; none for a line.
    fn bump(&self) -> Option<(f64, f64, f32, f64)> {
        match self {
            SketchStroke::Peak {
                x,
                y,
                elevation,
                radius,
            }
            | SketchStroke::Basin {
                x,
                y,
                elevation,
                radius,
            } => Some((*x, *y, *elevation, *radius)),
            _ => None,
        }
    }

    /// Every coordinate, elevation and size is a finite number (a NaN
    /// elevation would otherwise become void cells).
    pub fn is_finite(&self) -> bool {
        let f = |v: f64| v.is_finite();
        match self {
            SketchStroke::Ridge { points, width } | SketchStroke::Valley { points, width } => {
                f(*width)
                    && points
                        .iter()
                        .all(|&(x, y, e)| f(x) && f(y) && e.is_finite())
            }
            SketchStroke::Peak { .. } | SketchStroke::Basin { .. } => self
                .bump()
                .is_some_and(|(x, y, e, r)| f(x) && f(y) && e.is_finite() && f(r)),
            SketchStroke::LevelSet { points, elevation } => {
                elevation.is_finite() && points.iter().all(|&(x, y)| f(x) && f(y))
            }
        }
    }
}

/// What the grid's border does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Edges {
    /// Fixed at the base elevation (the terrain falls to it at the edges).
    #[default]
    Base,
    /// Free (zero slope across the border).
    Free,
}

/// Fixes the cells within `half` of the polyline, at the elevation
/// interpolated along it (the nearest segment's).
fn rasterise_line(
    points: &[(f64, f64, f32)],
    half: f64,
    w: usize,
    h: usize,
    fixed: &mut [Option<f32>],
) {
    // Every cell whose centre is within half a cell diagonal stays covered,
    // so thin lines leave no gaps.
    let half = half.max(std::f64::consts::FRAC_1_SQRT_2);
    let segs: Vec<_> = if points.len() == 1 {
        vec![(points[0], points[0])]
    } else {
        points.windows(2).map(|s| (s[0], s[1])).collect()
    };
    for (a, b) in segs {
        let x0 = (a.0.min(b.0) - half).floor().max(0.0) as usize;
        let x1 = ((a.0.max(b.0) + half).ceil().max(0.0) as usize).min(w);
        let y0 = (a.1.min(b.1) - half).floor().max(0.0) as usize;
        let y1 = ((a.1.max(b.1) + half).ceil().max(0.0) as usize).min(h);
        for y in y0..y1 {
            for x in x0..x1 {
                let p = (x as f64 + 0.5, y as f64 + 0.5);
                let (d, t) = nearest(p, (a.0, a.1), (b.0, b.1));
                if d <= half {
                    let z = a.2 + (b.2 - a.2) * t as f32;
                    fixed[y * w + x] = Some(z);
                }
            }
        }
    }
}

/// The heightfield of a vector sketch on a `width`×`height` grid of
/// `cell_size` metres.
pub fn sketch(
    width: usize,
    height: usize,
    cell_size: f64,
    base: f32,
    edges: Edges,
    strokes: &[SketchStroke],
) -> Result<Heightfield> {
    check_size(width as u64, height as u64).map_err(Error::parameter)?;
    if !(cell_size.is_finite() && cell_size > 0.0) {
        return Err(Error::parameter(
            "cell_size must be a positive number of metres",
        ));
    }
    let (cw, ch) = (width, height);
    // Drawn and solved on a grid `k` times finer, then averaged onto the
    // sketch's cells (antialiased): the cells a stroke covers only partly
    // take a partial share of it, so a diagonal ridge is a smooth crest, not
    // a staircase of cells whose corners the solved surface (and then
    // SuperResolve, which keeps every cell's mean) would carry as bumps and
    // saddles at the cell spacing, each draining its own parallel gully.
    let k = SUPERSAMPLE
        .into_iter()
        .find(|k| (cw * k) as u64 * (ch * k) as u64 <= SUPERSAMPLED_CELLS)
        .unwrap_or(1);
    let (w, h) = (cw * k, ch * k);
    let scaled: Vec<SketchStroke> = strokes.iter().map(|s| s.scaled(k as f64)).collect();
    let mut fixed: Vec<Option<f32>> = vec![None; w * h];
    if edges == Edges::Base {
        // The border cells of the sketch, all k fine rows and columns of them.
        for b in 0..k {
            for x in 0..w {
                fixed[b * w + x] = Some(base);
                fixed[(h - 1 - b) * w + x] = Some(base);
            }
            for y in 0..h {
                fixed[y * w + b] = Some(base);
                fixed[y * w + w - 1 - b] = Some(base);
            }
        }
    }
    for s in &scaled {
        match s {
            SketchStroke::Ridge { points, width } | SketchStroke::Valley { points, width } => {
                if points.is_empty() {
                    return Err(Error::parameter(
                        "a ridge or valley needs at least one point",
                    ));
                }
                rasterise_line(points, width / 2.0, w, h, &mut fixed);
            }
            SketchStroke::LevelSet { points, elevation } => {
                if points.len() < 2 {
                    return Err(Error::parameter("a level set needs at least two points"));
                }
                let mut closed: Vec<(f64, f64, f32)> =
                    points.iter().map(|&(x, y)| (x, y, *elevation)).collect();
                closed.push(closed[0]);
                rasterise_line(&closed, 0.5 * k as f64, w, h, &mut fixed);
            }
            SketchStroke::Peak { .. } | SketchStroke::Basin { .. } => {}
        }
    }
    let any_fixed = fixed.iter().any(Option::is_some);
    let data: Vec<f32> = fixed.iter().map(|v| v.unwrap_or(f32::NAN)).collect();
    let voids: Vec<bool> = fixed.iter().map(Option::is_none).collect();
    let mut fine = Heightfield::new(w, h, data, cell_size / k as f64)?;
    if any_fixed {
        if voids.iter().any(|&v| v) {
            fine = fine.with_voids(voids)?;
            super::fill_voids(&mut fine)?;
        }
    } else {
        fine.data_mut().fill(base);
    }
    let mut hf = block_mean(&fine, k, cw, ch, cell_size)?;
    let (w, h) = (cw, ch);
    // Peaks and basins: a smooth bump onto the solved surface.
    for s in strokes {
        let Some((x, y, elevation, radius)) = s.bump() else {
            continue;
        };
        if radius.is_nan() || radius <= 0.0 {
            return Err(Error::parameter("a peak or basin needs a positive radius"));
        }
        let (cx, cy) = (x - 0.5, y - 0.5);
        let surface = bilinear(&hf, cx, cy);
        let lift = elevation - surface;
        let x0 = (cx - radius).floor().max(0.0) as usize;
        let x1 = ((cx + radius).ceil().max(0.0) as usize + 1).min(w);
        let y0 = (cy - radius).floor().max(0.0) as usize;
        let y1 = ((cy + radius).ceil().max(0.0) as usize + 1).min(h);
        let data = hf.data_mut();
        for yy in y0..y1 {
            for xx in x0..x1 {
                let d = ((xx as f64 - cx).powi(2) + (yy as f64 - cy).powi(2)).sqrt() / radius;
                if d < 1.0 {
                    let t = 1.0 - d;
                    let k = (t * t * (3.0 - 2.0 * t)) as f32;
                    data[yy * w + xx] += lift * k;
                }
            }
        }
    }
    Ok(hf.with_georef(Some(GeoRef::local(h, cell_size))))
}

/// How many times finer than the sketch its strokes are drawn and solved:
/// the first of these whose grid stays within [`SUPERSAMPLED_CELLS`].
const SUPERSAMPLE: [usize; 2] = [4, 2];

/// The largest supersampled grid (cells; the solve takes about 0.8 s on
/// two cores at this size): sketches up to 256² are drawn 4× finer, up to
/// 512² 2×, larger ones at their own resolution, where a staircase of cells
/// is too fine to matter.
const SUPERSAMPLED_CELLS: u64 = 1 << 20;

/// The mean of each `k`×`k` block of `fine`: a `w`×`h` grid of `cell` metres.
fn block_mean(fine: &Heightfield, k: usize, w: usize, h: usize, cell: f64) -> Result<Heightfield> {
    if k == 1 {
        return Heightfield::new(w, h, fine.data().to_vec(), cell);
    }
    let fw = fine.width();
    let d = fine.data();
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let mut sum = 0.0f64;
            for yy in y * k..(y + 1) * k {
                for v in &d[yy * fw + x * k..yy * fw + (x + 1) * k] {
                    sum += *v as f64;
                }
            }
            (sum / (k * k) as f64) as f32
        })
        .collect();
    Heightfield::new(w, h, data, cell)
}

fn bilinear(hf: &Heightfield, x: f64, y: f64) -> f32 {
    let (w, h) = (hf.width(), hf.height());
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let a = hf.get(x0, y0) * (1.0 - fx) + hf.get(x1, y0) * fx;
    let b = hf.get(x0, y1) * (1.0 - fx) + hf.get(x1, y1) * fx;
    a * (1.0 - fy) + b * fy
}

/// A painted grayscale image as a heightfield: code 0 is `low` metres, the
/// largest code of the image's bit depth `high`.
pub fn from_image(
    codes: &[u16],
    width: usize,
    height: usize,
    max_code: u16,
    low: f32,
    high: f32,
    cell_size: f64,
) -> Result<Heightfield> {
    if !(low.is_finite() && high.is_finite() && high > low) {
        return Err(Error::parameter("range must be two numbers, low then high"));
    }
    let scale = (high - low) / max_code.max(1) as f32;
    let data = codes.iter().map(|&c| low + c as f32 * scale).collect();
    let georef = GeoRef {
        crs: None,
        transform: [
            0.0,
            cell_size,
            0.0,
            height as f64 * cell_size,
            0.0,
            -cell_size,
        ],
        pixel_is_point: false,
        geokeys: None,
    };
    Ok(Heightfield::new(width, height, data, cell_size)?.with_georef(Some(georef)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_surface_meets_its_strokes() {
        let strokes = vec![
            SketchStroke::Ridge {
                points: vec![(10.5, 20.5, 800.0), (50.5, 30.5, 1200.0)],
                width: 3.0,
            },
            SketchStroke::Valley {
                points: vec![(5.5, 55.5, 100.0), (58.5, 50.5, 50.0)],
                width: 1.0,
            },
            SketchStroke::LevelSet {
                points: vec![(20.0, 40.0), (30.0, 40.0), (30.0, 48.0), (20.0, 48.0)],
                elevation: 400.0,
            },
            SketchStroke::Peak {
                x: 40.5,
                y: 10.5,
                elevation: 1500.0,
                radius: 6.0,
            },
        ];
        let hf = sketch(64, 64, 90.0, 0.0, Edges::Base, &strokes).unwrap();
        let at = |x: usize, y: usize| hf.get(x, y);
        // On the ridge: its endpoints and its midpoint (interpolated
        // elevation), to within the stroke's own change across the cell
        // (each cell is the mean of its supersamples).
        assert!((at(10, 20) - 800.0).abs() < 1.5, "{}", at(10, 20));
        assert!((at(50, 30) - 1200.0).abs() < 1.5, "{}", at(50, 30));
        assert!((at(30, 25) - 1000.0).abs() < 1.0);
        // On the valley and the level set.
        assert!((at(5, 55) - 100.0).abs() < 1.5, "{}", at(5, 55));
        assert!((at(25, 40) - 400.0).abs() < 1e-3);
        // The peak reaches its elevation at its centre.
        assert!((at(40, 10) - 1500.0).abs() < 1e-2, "{}", at(40, 10));
        // Edges at the base; between strokes, values stay within the strokes' range.
        assert_eq!(at(0, 0), 0.0);
        assert_eq!(at(63, 33), 0.0);
        assert!(hf.data().iter().all(|v| (-1e-3..=1500.01).contains(v)));
        // Smooth: no cell differs from its neighbours' mean by much away from strokes.
        let lap = at(45, 50) - 0.25 * (at(44, 50) + at(46, 50) + at(45, 49) + at(45, 51));
        assert!(lap.abs() < 5.0, "laplacian {lap}");
        assert_eq!(hf.cell_size(), 90.0);
    }

    /// A straight ridge drawn diagonally: its flank, averaged from the
    /// supersamples, falls away evenly along it, without the bump and
    /// saddle at every cell that a staircase of whole covered cells makes
    /// (which SuperResolve, keeping every cell's mean, would carry down as
    /// parallel gullies at the cell spacing).
    #[test]
    fn a_diagonal_ridge_has_even_flanks() {
        let ridge = [SketchStroke::Ridge {
            points: vec![(0.0, 30.0, 1000.0), (48.0, 6.0, 1000.0)],
            width: 1.5,
        }];
        let hf = sketch(48, 48, 3240.0, 0.0, Edges::Base, &ridge).unwrap();
        // The flank 2 cells south of the ridge, interpolated between rows,
        // along the ridge: a smooth profile, its second differences small
        // (1.4 m) next to the staircase's (6.3 m drawn on whole cells),
        // which repeats every 2 cells.
        let flank: Vec<f64> = (10..38)
            .map(|x| {
                let y = 30.0 - 0.5 * (x as f64 + 0.5) + 2.0 - 0.5;
                let (y0, t) = (y.floor() as usize, y - y.floor());
                hf.get(x, y0) as f64 * (1.0 - t) + hf.get(x, y0 + 1) as f64 * t
            })
            .collect();
        let bumps = flank
            .windows(3)
            .map(|v| (v[0] - 2.0 * v[1] + v[2]).abs())
            .fold(0.0, f64::max);
        assert!(bumps < 3.0, "the flank bumps by {bumps} m: {flank:?}");
    }

    #[test]
    fn free_edges_and_no_strokes() {
        let hf = sketch(8, 8, 30.0, 250.0, Edges::Free, &[]).unwrap();
        assert!(hf.data().iter().all(|&v| v == 250.0));
        let ridge = [SketchStroke::Ridge {
            points: vec![(4.5, 0.0, 100.0), (4.5, 8.0, 100.0)],
            width: 1.0,
        }];
        // With free edges, a single constant ridge makes a flat surface.
        let hf = sketch(9, 8, 30.0, 0.0, Edges::Free, &ridge).unwrap();
        assert!(hf.data().iter().all(|&v| (v - 100.0).abs() < 1e-2));
        assert!(sketch(0, 8, 30.0, 0.0, Edges::Free, &[]).is_err());
    }

    #[test]
    fn images_map_codes_to_the_range() {
        let hf = from_image(&[0, 128, 255, 64], 2, 2, 255, 100.0, 355.0, 10.0).unwrap();
        assert_eq!(hf.data(), &[100.0, 228.0, 355.0, 164.0]);
    }
}
