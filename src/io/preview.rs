//! The preview picture: a multi-directional hillshade blended with a
//! hypsometric colour ramp, written as an 8-bit RGB PNG.
//!
//! Slopes use Horn's 3×3 gradient with the ground cell size in metres, so
//! shading reads the same at every scale; lighting combines four azimuths
//! (225°, 270°, 315°, 360°) weighted by how directly each faces the slope's
//! aspect, as GDAL's `-multidirectional` does. Void cells are dark grey.

use rayon::prelude::*;

use std::path::Path;

use crate::error::{Error, Result};
use crate::heightfield::Heightfield;
use crate::terrain::{resample_to_size, to_square_cells};

/// Hypsometric ramp stops: (position in 0..1 of the elevation range, RGB).
const RAMP: [(f32, [f32; 3]); 6] = [
    (0.00, [52.0, 110.0, 70.0]),
    (0.20, [110.0, 150.0, 80.0]),
    (0.40, [200.0, 190.0, 120.0]),
    (0.60, [170.0, 125.0, 80.0]),
    (0.80, [135.0, 110.0, 95.0]),
    (1.00, [245.0, 245.0, 245.0]),
];
const VOID_RGB: [u8; 3] = [40, 40, 40];
const ALTITUDE_DEG: f32 = 45.0;

fn ramp(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    for pair in RAMP.windows(2) {
        let ((a, ca), (b, cb)) = (pair[0], pair[1]);
        if t <= b {
            let f = (t - a) / (b - a);
            return [
                ca[0] + (cb[0] - ca[0]) * f,
                ca[1] + (cb[1] - ca[1]) * f,
                ca[2] + (cb[2] - ca[2]) * f,
            ];
        }
    }
    RAMP[RAMP.len() - 1].1
}

/// Shade in 0..1 of every cell (multi-directional hillshade).
pub fn hillshade(hf: &Heightfield) -> Vec<f32> {
    let (w, h) = (hf.width(), hf.height());
    let (dx, dy) = hf.ground_cell_size();
    let zen = (90.0 - ALTITUDE_DEG).to_radians();
    let (cos_zen, sin_zen) = (zen.cos(), zen.sin());
    let at = |x: isize, y: isize| -> f32 {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        let v = hf.get(x, y);
        if v.is_nan() {
            valid_neighbour(hf, x, y)
        } else {
            v
        }
    };
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let y = y as isize;
        for (x, o) in row.iter_mut().enumerate() {
            let x = x as isize;
            let (a, b, c) = (at(x - 1, y - 1), at(x, y - 1), at(x + 1, y - 1));
            let (d, f) = (at(x - 1, y), at(x + 1, y));
            let (g, hh, i) = (at(x - 1, y + 1), at(x, y + 1), at(x + 1, y + 1));
            // East and north gradients (y grows southwards in the grid).
            let gx = ((c + 2.0 * f + i) - (a + 2.0 * d + g)) / (8.0 * dx as f32);
            let gy = ((a + 2.0 * b + c) - (g + 2.0 * hh + i)) / (8.0 * dy as f32);
            let slope = gx.hypot(gy).atan();
            // Aspect: direction the slope faces, clockwise from north.
            let aspect = (-gx).atan2(-gy);
            let mut sum = 0.0f32;
            let mut wsum = 0.0f32;
            for az in [225.0f32, 270.0, 315.0, 360.0] {
                let az = az.to_radians();
                let weight = (aspect - az).sin().powi(2) + 1e-3;
                let shade = cos_zen * slope.cos() + sin_zen * slope.sin() * (az - aspect).cos();
                sum += weight * shade.max(0.0);
                wsum += weight;
            }
            *o = sum / wsum;
        }
    });
    out
}

/// The first valid value among the 8 neighbours (for shading at voids).
fn valid_neighbour(hf: &Heightfield, x: usize, y: usize) -> f32 {
    for (ox, oy) in [
        (-1, 0),
        (1, 0),
        (0, -1),
        (0, 1),
        (-1, -1),
        (1, 1),
        (-1, 1),
        (1, -1),
    ] {
        let (nx, ny) = (x as isize + ox, y as isize + oy);
        if nx >= 0 && ny >= 0 && (nx as usize) < hf.width() && (ny as usize) < hf.height() {
            let v = hf.get(nx as usize, ny as usize);
            if !v.is_nan() {
                return v;
            }
        }
    }
    0.0
}

/// RGB pixels of the preview of `hf`.
pub fn render(hf: &Heightfield) -> Vec<u8> {
    let shade = hillshade(hf);
    let s = hf.stats();
    let (min, range) = (s.min, (s.max - s.min).max(1e-6));
    let mut rgb = vec![0u8; hf.len() * 3];
    rgb.par_chunks_mut(3)
        .zip(hf.data().par_iter().zip(shade.par_iter()))
        .for_each(|(px, (&v, &sh))| {
            if v.is_nan() {
                px.copy_from_slice(&VOID_RGB);
                return;
            }
            let c = ramp((v - min) / range);
            // Soft multiply: keep some colour in full shadow.
            let k = 0.25 + 0.85 * sh;
            for (p, c) in px.iter_mut().zip(c) {
                *p = (c * k).round().clamp(0.0, 255.0) as u8;
            }
        });
    rgb
}

/// Writes the preview PNG of `hf` (with square cells), shrunk (area-averaged) so that neither side
/// exceeds `max_size` pixels when given.
pub fn write(hf: &Heightfield, path: &Path, max_size: Option<usize>) -> Result<()> {
    // A geographic grid is shown with square ground cells, so the picture has
    // the terrain's true proportions.
    let squared;
    let hf = if hf.has_square_cells() {
        hf
    } else {
        squared = to_square_cells(hf, None)?;
        &squared
    };
    let small;
    let hf = match max_size {
        Some(m) if m > 0 && hf.width().max(hf.height()) > m => {
            let f = m as f64 / hf.width().max(hf.height()) as f64;
            let w = ((hf.width() as f64 * f).round() as usize).max(1);
            let h = ((hf.height() as f64 * f).round() as usize).max(1);
            small = resample_to_size(hf, w, h)?;
            &small
        }
        _ => hf,
    };
    let rgb = render(hf);
    super::write_atomic(path, |w| {
        let mut enc = png::Encoder::new(w, hf.width() as u32, hf.height() as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc
            .write_header()
            .map_err(|e| Error::encode(path, e.to_string()))?;
        writer
            .write_image_data(&rgb)
            .map_err(|e| Error::encode(path, e.to_string()))?;
        writer
            .finish()
            .map_err(|e| Error::encode(path, e.to_string()))
    })
}
