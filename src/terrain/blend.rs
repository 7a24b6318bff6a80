//! Blending heightfields: [`lerp`] with one weight, and [`mask_blend`] with an
//! alpha mask painted by brush strokes (the paper's style brush).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

fn same_grid(a: &Heightfield, b: &Heightfield) -> Result<()> {
    if (a.width(), a.height()) != (b.width(), b.height()) {
        return Err(Error::parameter(format!(
            "the heightfields differ in size ({}×{} and {}×{})",
            a.width(),
            a.height(),
            b.width(),
            b.height()
        )));
    }
    Ok(())
}

/// (1 − α)·a + α·b, cell by cell (α = 0 gives `a` exactly, α = 1 gives `b`).
pub fn lerp(a: &Heightfield, b: &Heightfield, alpha: f32) -> Result<Heightfield> {
    same_grid(a, b)?;
    let mut out = a.clone();
    for (o, &v) in out.data_mut().iter_mut().zip(b.data()) {
        *o += alpha * (v - *o);
    }
    Ok(out)
}

/// A brush stroke, in cell coordinates (x east, y south, from the top-left
/// corner of the grid): full strength within `radius` cells, falling smoothly
/// to zero over `falloff` more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Stroke {
    Circle {
        x: f64,
        y: f64,
        radius: f64,
        #[serde(default)]
        falloff: f64,
    },
    Polyline {
        points: Vec<(f64, f64)>,
        radius: f64,
        #[serde(default)]
        falloff: f64,
    },
}

/// The nearest point of segment a→b to p: (distance, t in 0..1 along a→b).
pub(crate) fn nearest_on_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (
        ((p.0 - a.0 - t * dx).powi(2) + (p.1 - a.1 - t * dy).powi(2)).sqrt(),
        t,
    )
}

fn dist_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    nearest_on_segment(p, a, b).0
}

impl Stroke {
    fn strength(&self, p: (f64, f64)) -> f64 {
        let (d, r, f) = match self {
            Stroke::Circle {
                x,
                y,
                radius,
                falloff,
            } => (
                ((p.0 - x).powi(2) + (p.1 - y).powi(2)).sqrt(),
                *radius,
                *falloff,
            ),
            Stroke::Polyline {
                points,
                radius,
                falloff,
            } => {
                let d = match points.len() {
                    0 => f64::INFINITY,
                    1 => dist_to_segment(p, points[0], points[0]),
                    _ => points
                        .windows(2)
                        .map(|s| dist_to_segment(p, s[0], s[1]))
                        .fold(f64::INFINITY, f64::min),
                };
                (d, *radius, *falloff)
            }
        };
        if d <= r {
            1.0
        } else if f > 0.0 && d < r + f {
            let t = 1.0 - (d - r) / f;
            t * t * (3.0 - 2.0 * t)
        } else {
            0.0
        }
    }
}

/// The mask box-blurred over `r` cells (separable, edges clamped), so its
/// edges fall off smoothly; `r = 0` returns it unchanged.
pub fn feather(mask: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 || w == 0 || h == 0 {
        return mask.to_vec();
    }
    let pass = |src: &[f32], len: usize, stride: usize, lines: usize, step: usize| {
        let mut out = vec![0.0f32; src.len()];
        for l in 0..lines {
            for i in 0..len {
                let lo = i.saturating_sub(r);
                let hi = (i + r).min(len - 1);
                let sum: f32 = (lo..=hi).map(|k| src[l * step + k * stride]).sum();
                out[l * step + i * stride] = sum / (hi - lo + 1) as f32;
            }
        }
        out
    };
    let rows = pass(mask, w, 1, h, w);
    pass(&rows, h, w, w, 1)
}

/// The alpha mask (0..1) the strokes paint on a `w`×`h` grid (cell centres).
pub fn paint(strokes: &[Stroke], w: usize, h: usize) -> Vec<f32> {
    (0..w * h)
        .map(|i| {
            let p = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            strokes.iter().map(|s| s.strength(p)).fold(0.0, f64::max) as f32
        })
        .collect()
}

/// `a` where the mask is 0, `b` where it is 1, blended between.
pub fn mask_blend(a: &Heightfield, b: &Heightfield, mask: &[f32]) -> Result<Heightfield> {
    same_grid(a, b)?;
    if mask.len() != a.len() {
        return Err(Error::parameter(
            "the mask differs in size from the heightfields",
        ));
    }
    let mut out = a.clone();
    for ((o, &v), &m) in out.data_mut().iter_mut().zip(b.data()).zip(mask) {
        *o += m.clamp(0.0, 1.0) * (v - *o);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feathering_keeps_mass_and_smooths_edges() {
        let mut m = vec![0.0f32; 10 * 4];
        for y in 0..4 {
            for x in 5..10 {
                m[y * 10 + x] = 1.0;
            }
        }
        let f = feather(&m, 10, 4, 1);
        assert_eq!(feather(&m, 10, 4, 0), m);
        assert!((f[4] - 1.0 / 3.0).abs() < 1e-6 && (f[5] - 2.0 / 3.0).abs() < 1e-6);
        assert_eq!((f[0], f[9]), (0.0, 1.0));
    }

    #[test]
    fn lerp_ends_are_exact() {
        let a = Heightfield::new(3, 1, vec![1.0, 2.5, -7.0], 1.0).unwrap();
        let b = Heightfield::new(3, 1, vec![10.0, 0.1, 3.0], 1.0).unwrap();
        assert_eq!(lerp(&a, &b, 0.0).unwrap().data(), a.data());
        assert_eq!(lerp(&a, &b, 0.5).unwrap().data(), &[5.5, 1.3, -2.0]);
        assert!(lerp(&a, &Heightfield::filled(2, 1, 0.0, 1.0).unwrap(), 0.5).is_err());
    }

    #[test]
    fn brush_strokes_paint_full_inside_and_fall_off_smoothly() {
        let strokes = vec![
            Stroke::Circle {
                x: 10.0,
                y: 10.0,
                radius: 3.0,
                falloff: 4.0,
            },
            Stroke::Polyline {
                points: vec![(0.0, 30.0), (40.0, 30.0)],
                radius: 1.0,
                falloff: 0.0,
            },
        ];
        let m = paint(&strokes, 40, 40);
        let at = |x: usize, y: usize| m[y * 40 + x];
        assert_eq!(at(10, 10), 1.0);
        assert_eq!(at(30, 10), 0.0);
        let mid = at(14, 10); // 4.5 cells from the centre: inside the falloff
        assert!(mid > 0.0 && mid < 1.0, "{mid}");
        assert_eq!(at(5, 30), 1.0);
        assert_eq!(at(5, 32), 0.0);
        let a = Heightfield::filled(40, 40, 0.0, 1.0).unwrap();
        let b = Heightfield::filled(40, 40, 100.0, 1.0).unwrap();
        let out = mask_blend(&a, &b, &m).unwrap();
        assert_eq!((out.get(10, 10), out.get(30, 10)), (100.0, 0.0));
    }
}
