//! Derived layers of a heightfield, the masks terrain tools export beside a
//! heightmap for texturing and scattering: slope, aspect, curvature, flow
//! accumulation, wetness, and height or slope bands.
//!
//! Gradients are Horn's 3×3 (as GDAL's `gdaldem slope` and `aspect`), on
//! ground cell sizes, the edge cells taking their missing neighbours from
//! the nearest cell inside (`gdaldem -compute_edges`). Flow is D8 steepest
//! descent on the breached surface ([`flow_surface`]: complete breaching,
//! Lindsay 2016, so that rivers cut through the barriers of depressions as
//! real ones do, then the flats it leaves resolved by priority flood + ε).

use serde::{Deserialize, Serialize};

use super::drainage::route;
use super::hydrology::breach_depressions;
use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

/// Which layer [`map`] derives.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Layer {
    /// Slope, degrees (0 flat … 90 vertical).
    Slope,
    /// Aspect: the compass direction the slope faces (downhill), degrees
    /// clockwise from north, 0 ≤ a < 360; flat cells 0.
    Aspect,
    /// Curvature: the Laplacian of the heights, 1/km; positive in hollows
    /// and valley floors (concave up), negative on ridges.
    Curvature,
    /// Flow accumulation: the area draining through each cell, itself
    /// included, m², D8 on the breached surface.
    FlowAccumulation,
    /// Topographic wetness index ln(a / tan β): a the area draining through
    /// the cell per metre of contour (m), β its slope (tan β at least
    /// 0.001). High in valley floors, low on ridges and steep slopes.
    Wetness,
    /// 1 for heights in [lo, hi] m, falling linearly to 0 over `feather`
    /// metres outside.
    HeightBand { lo: f64, hi: f64, feather: f64 },
    /// 1 for slopes in [lo, hi] degrees, falling linearly to 0 over
    /// `feather` degrees outside.
    SlopeBand { lo: f64, hi: f64, feather: f64 },
}

impl Layer {
    /// Refuses bands that select nothing or are not numbers.
    pub fn check(&self) -> std::result::Result<(), String> {
        match *self {
            Layer::HeightBand { lo, hi, feather } | Layer::SlopeBand { lo, hi, feather } => {
                if !(lo.is_finite() && hi.is_finite() && feather.is_finite()) {
                    Err(format!(
                        "the band ({lo}, {hi}, feather {feather}) must be finite numbers"
                    ))
                } else if hi < lo {
                    Err(format!("the band's hi ({hi}) is below its lo ({lo})"))
                } else if feather < 0.0 {
                    Err(format!("the band's feather must be ≥ 0, not {feather}"))
                } else {
                    Ok(())
                }
            }
            _ => Ok(()),
        }
    }
}

/// The `layer` of `hf` (no voids), on `hf`'s grid and georeferencing.
pub fn map(hf: &Heightfield, layer: Layer) -> Result<Heightfield> {
    layer.check().map_err(Error::parameter)?;
    if hf.void_count() > 0 {
        return Err(Error::parameter(
            "the input has voids; fill them first (FillVoids)",
        ));
    }
    let (w, h) = (hf.width(), hf.height());
    let values: Vec<f32> = match layer {
        Layer::Slope => gradients(hf)
            .into_iter()
            .map(|(gx, gy)| gx.hypot(gy).atan().to_degrees() as f32)
            .collect(),
        Layer::Aspect => gradients(hf).into_iter().map(aspect).collect(),
        Layer::Curvature => curvature(hf),
        Layer::FlowAccumulation => {
            let cell = cell_area(hf);
            route(&flow_surface(hf), w, h)
                .area
                .into_iter()
                .map(|a| (a * cell) as f32)
                .collect()
        }
        Layer::Wetness => {
            let (dx, dy) = hf.ground_cell_size();
            let contour = (dx * dy).sqrt();
            let cell = cell_area(hf);
            route(&flow_surface(hf), w, h)
                .area
                .into_iter()
                .zip(gradients(hf))
                .map(|(a, (gx, gy))| {
                    let tan = gx.hypot(gy).max(1e-3);
                    ((a * cell / contour) / tan).ln() as f32
                })
                .collect()
        }
        Layer::HeightBand { lo, hi, feather } => hf
            .data()
            .iter()
            .map(|&z| band(z as f64, lo, hi, feather))
            .collect(),
        Layer::SlopeBand { lo, hi, feather } => gradients(hf)
            .into_iter()
            .map(|(gx, gy)| band(gx.hypot(gy).atan().to_degrees(), lo, hi, feather))
            .collect(),
    };
    Ok(Heightfield::new(w, h, values, hf.cell_size())?.with_georef(hf.georef().cloned()))
}

/// The surface flow is routed on: `hf` (no voids) completely breached,
/// then its flats given the priority flood's ε gradients toward their
/// outlets, so that every cell has a strictly lower D8 neighbour or is on
/// the edge.
pub fn flow_surface(hf: &Heightfield) -> Vec<f32> {
    let (breached, _) = breach_depressions(hf);
    route(breached.data(), hf.width(), hf.height()).filled
}

fn cell_area(hf: &Heightfield) -> f64 {
    let (dx, dy) = hf.ground_cell_size();
    dx * dy
}

/// 1 inside [lo, hi], linear to 0 over `feather` outside.
fn band(v: f64, lo: f64, hi: f64, feather: f64) -> f32 {
    let out = if v < lo {
        lo - v
    } else if v > hi {
        v - hi
    } else {
        0.0
    };
    if out == 0.0 {
        1.0
    } else if feather > 0.0 {
        (1.0 - out / feather).max(0.0) as f32
    } else {
        0.0
    }
}

/// The compass direction, clockwise from north, that a surface with
/// gradient (∂z/∂east, ∂z/∂north) faces downhill.
fn aspect((gx, gy): (f64, f64)) -> f32 {
    if gx == 0.0 && gy == 0.0 {
        return 0.0;
    }
    // Downhill is −gradient: east component −gx, north component −gy.
    let a = (-gx).atan2(-gy).to_degrees();
    (if a < 0.0 { a + 360.0 } else { a }) as f32
}

/// Horn's gradient of every cell as (∂z/∂east, ∂z/∂north), the edge
/// repeating its nearest cells.
fn gradients(hf: &Heightfield) -> Vec<(f64, f64)> {
    use rayon::prelude::*;
    let (w, h) = (hf.width(), hf.height());
    let (dx, dy) = hf.ground_cell_size();
    let d = hf.data();
    let at = |x: isize, y: isize| {
        d[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize] as f64
    };
    (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w).map(move |x| {
                let (x, y) = (x as isize, y as isize);
                horn(&window(&at, x, y), dx, dy)
            })
        })
        .collect()
}

/// The 8 neighbours of (x, y) by `at`, in row-major order (NW, N, NE, W,
/// E, SW, S, SE), as [`horn`] takes them.
pub fn window(at: &impl Fn(isize, isize) -> f64, x: isize, y: isize) -> [f64; 8] {
    [
        at(x - 1, y - 1),
        at(x, y - 1),
        at(x + 1, y - 1),
        at(x - 1, y),
        at(x + 1, y),
        at(x - 1, y + 1),
        at(x, y + 1),
        at(x + 1, y + 1),
    ]
}

/// Horn's gradient (∂z/∂east, ∂z/∂north) from a cell's 8 neighbours in
/// row-major order (NW, N, NE, W, E, SW, S, SE; rows run south), on cells
/// of `dx` × `dy` metres.
pub fn horn(v: &[f64; 8], dx: f64, dy: f64) -> (f64, f64) {
    let east = ((v[2] + 2.0 * v[4] + v[7]) - (v[0] + 2.0 * v[3] + v[5])) / (8.0 * dx);
    let north = ((v[0] + 2.0 * v[1] + v[2]) - (v[5] + 2.0 * v[6] + v[7])) / (8.0 * dy);
    (east, north)
}

/// The five-point Laplacian in 1/km, the edge repeating its nearest cells.
fn curvature(hf: &Heightfield) -> Vec<f32> {
    let (w, h) = (hf.width(), hf.height());
    let (dx, dy) = hf.ground_cell_size();
    let d = hf.data();
    let at = |x: isize, y: isize| {
        d[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize] as f64
    };
    (0..h as isize)
        .flat_map(|y| (0..w as isize).map(move |x| (x, y)))
        .map(|(x, y)| {
            let c = at(x, y);
            let lap = (at(x - 1, y) + at(x + 1, y) - 2.0 * c) / (dx * dx)
                + (at(x, y - 1) + at(x, y + 1) - 2.0 * c) / (dy * dy);
            (lap * 1000.0) as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Heightfield {
        let d = (0..w * h)
            .map(|i| f((i % w) as f64, (i / w) as f64) as f32)
            .collect();
        Heightfield::new(w, h, d, 10.0).unwrap()
    }

    #[test]
    fn a_plane_rising_east_faces_west_at_its_slope() {
        // 1 m per 10 m cell eastward: 5.71°, facing west (270°).
        let hf = plane(20, 10, |x, _| x);
        let s = map(&hf, Layer::Slope).unwrap();
        assert!((s.get(10, 5) - 0.1f64.atan().to_degrees() as f32).abs() < 1e-4);
        let a = map(&hf, Layer::Aspect).unwrap();
        assert!((a.get(10, 5) - 270.0).abs() < 1e-3);
        // Rising southward (rows grow south): faces north, 0°.
        let a = map(&plane(20, 10, |_, y| y), Layer::Aspect).unwrap();
        assert!(a.get(10, 5).abs() < 1e-3 || (a.get(10, 5) - 360.0).abs() < 1e-3);
        let c = map(&hf, Layer::Curvature).unwrap();
        assert!(c.get(10, 5).abs() < 1e-6);
    }

    #[test]
    fn flow_gathers_down_a_valley_and_wetness_follows() {
        // A V valley draining south: its floor (x = 10) gathers the slopes.
        let hf = plane(21, 30, |x, y| (x - 10.0).abs() * 5.0 + (30.0 - y));
        let f = map(&hf, Layer::FlowAccumulation).unwrap();
        let cell = 100.0;
        assert!(f.get(10, 28) > 100.0 * cell, "{}", f.get(10, 28));
        assert_eq!(f.get(0, 5), cell);
        let t = map(&hf, Layer::Wetness).unwrap();
        assert!(t.get(10, 28) > t.get(3, 28) + 2.0);
    }

    #[test]
    fn bands_feather_and_refuse_what_selects_nothing() {
        let hf = plane(30, 2, |x, _| x * 10.0);
        let b = map(
            &hf,
            Layer::HeightBand {
                lo: 100.0,
                hi: 150.0,
                feather: 20.0,
            },
        )
        .unwrap();
        assert_eq!(b.get(12, 0), 1.0);
        assert_eq!(b.get(9, 0), 0.5);
        assert_eq!(b.get(5, 0), 0.0);
        assert_eq!(b.get(16, 0), 0.5);
        let bad = Layer::SlopeBand {
            lo: 30.0,
            hi: 10.0,
            feather: 0.0,
        };
        assert!(map(&hf, bad).is_err());
    }
}
