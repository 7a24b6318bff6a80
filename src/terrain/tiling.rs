//! Tiling for patch-wise processing, and stitching the patches back.
//!
//! [`tile`] cuts a heightfield into the paper's half-overlapping patches: a
//! k×k grid of s×s patches plus the intermediate ones at offsets (s/2)x,
//! (s/2)y and (s/2)(x+y) — patches at every multiple of s/2, (2k−1)² in all
//! (k per axis may differ). Inputs that are not a multiple of s are padded by
//! reflection; [`stitch`] crops back to the input's extent.
//!
//! [`stitch`] reassembles patches in raster order with the minimum-error
//! boundary cut (Efros & Freeman 2001): where a patch overlaps what is already
//! placed, dynamic programming finds the vertical cut (left overlap) and the
//! horizontal cut (top overlap) of least squared difference, the patch replaces
//! the canvas beyond both cuts, and the seam is blended over a few cells. When
//! the patches agree on their overlaps (untouched tiles), the result equals the
//! input exactly. [`stitch_feathered`] is a plain weighted blend, for comparison.

use crate::error::{Error, Result};
use crate::heightfield::{GeoRef, Heightfield};

/// How the patches lie on the padded grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Patch size s (even).
    pub patch: usize,
    /// Patches along x and y: 2k − 1 each.
    pub nx: usize,
    pub ny: usize,
    /// The input's size.
    pub width: usize,
    pub height: usize,
}

impl Layout {
    pub fn step(&self) -> usize {
        self.patch / 2
    }
    /// Top-left cell of patch (i, j) on the padded grid.
    pub fn origin(&self, i: usize, j: usize) -> (usize, usize) {
        (i * self.step(), j * self.step())
    }
    pub fn padded(&self) -> (usize, usize) {
        ((self.nx + 1) * self.step(), (self.ny + 1) * self.step())
    }
}

/// Patches in raster order (j major), with their layout and the input's
/// georeferencing (carried so the stitched result keeps it).
#[derive(Debug, Clone, PartialEq)]
pub struct Tiling {
    pub layout: Layout,
    pub patches: Vec<Heightfield>,
    /// The input's cell size and georeferencing, for the stitched result.
    pub cell_size: f64,
    pub georef: Option<GeoRef>,
}

impl Tiling {
    /// The same layout with other patches (of the same size), for per-tile
    /// operations.
    pub fn with_patches(&self, patches: Vec<Heightfield>) -> Result<Tiling> {
        let s = self.layout.patch;
        if patches.len() != self.patches.len()
            || patches.iter().any(|p| p.width() != s || p.height() != s)
        {
            return Err(Error::parameter(
                "per-tile results must keep the number and size of the tiles",
            ));
        }
        Ok(Tiling {
            patches,
            ..self.clone()
        })
    }

    pub fn len(&self) -> usize {
        self.patches.len()
    }
    pub fn is_empty(&self) -> bool {
        self.patches.is_empty()
    }
}

fn reflect(i: isize, n: usize) -> usize {
    // Symmetric reflection (… 2 1 0 | 0 1 2 … n−1 | n−1 n−2 …).
    let n = n as isize;
    let period = 2 * n;
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - 1 - m }) as usize
}

impl Layout {
    /// The layout of `patch`×`patch` tiles over a `width`×`height` grid.
    pub fn of(width: usize, height: usize, patch: usize) -> Result<Layout> {
        if patch < 2 || !patch.is_multiple_of(2) {
            return Err(Error::parameter(format!(
                "patch size {patch} must be even and at least 2"
            )));
        }
        let (kx, ky) = (width.div_ceil(patch), height.div_ceil(patch));
        // The padded grid and every patch are allocated: bound them before
        // anything is (a patch far larger than its input pads it to size²).
        let step = (patch / 2) as u64;
        let padded = (2 * kx as u64)
            .saturating_mul(step)
            .saturating_mul((2 * ky as u64).saturating_mul(step));
        let patch_cells = (patch as u64).saturating_mul(patch as u64);
        let budget = crate::heightfield::cell_budget();
        if padded.max(patch_cells) > budget {
            return Err(Error::parameter(format!(
                "patches of {patch}² over a {width}×{height} grid need {} cells, more than the \
                 limit of {budget}",
                padded.max(patch_cells),
            )));
        }
        Ok(Layout {
            patch,
            nx: 2 * kx - 1,
            ny: 2 * ky - 1,
            width,
            height,
        })
    }
}

/// Patch (i, j) of `layout` cut from `hf` (reflected beyond its edges), with
/// its own georeferencing.
pub fn cut_patch(hf: &Heightfield, layout: &Layout, i: usize, j: usize) -> Result<Heightfield> {
    let patch = layout.patch;
    let (x0, y0) = layout.origin(i, j);
    let mut data = Vec::with_capacity(patch * patch);
    for y in y0..y0 + patch {
        let sy = reflect(y as isize, hf.height());
        for x in x0..x0 + patch {
            data.push(hf.get(reflect(x as isize, hf.width()), sy));
        }
    }
    let geo = hf.georef().map(|g| g.offset(x0 as f64, y0 as f64));
    Ok(Heightfield::new(patch, patch, data, hf.cell_size())?.with_georef(geo))
}

/// Cuts `hf` into half-overlapping `patch`×`patch` tiles.
pub fn tile(hf: &Heightfield, patch: usize) -> Result<Tiling> {
    let layout = Layout::of(hf.width(), hf.height(), patch)?;
    if hf.void_count() > 0 {
        return Err(Error::parameter("fill voids before tiling"));
    }
    let mut patches = Vec::with_capacity(layout.nx * layout.ny);
    for j in 0..layout.ny {
        for i in 0..layout.nx {
            patches.push(cut_patch(hf, &layout, i, j)?);
        }
    }
    Ok(Tiling {
        layout,
        patches,
        cell_size: hf.cell_size(),
        georef: hf.georef().cloned(),
    })
}

/// The minimum-cost top-to-bottom path through a `w`×`h` cost surface, moving
/// at most one column per row: the column of the path in every row.
pub fn min_vertical_cut(cost: &[f64], w: usize, h: usize) -> Vec<usize> {
    let mut acc = cost[..w].to_vec();
    let mut from = vec![0usize; w * h];
    for y in 1..h {
        let mut next = vec![0.0; w];
        for x in 0..w {
            let mut best = (acc[x], x);
            if x > 0 && acc[x - 1] < best.0 {
                best = (acc[x - 1], x - 1);
            }
            if x + 1 < w && acc[x + 1] < best.0 {
                best = (acc[x + 1], x + 1);
            }
            next[x] = best.0 + cost[y * w + x];
            from[y * w + x] = best.1;
        }
        acc = next;
    }
    let mut x = (0..w).fold(0, |b, x| if acc[x] < acc[b] { x } else { b });
    let mut path = vec![0; h];
    for y in (0..h).rev() {
        path[y] = x;
        x = from[y * w + x];
    }
    path
}

/// Stitches with the minimum-error boundary cut, blending `blend` cells on
/// either side of each cut.
pub fn stitch(tiles: &Tiling, blend: usize) -> Result<Heightfield> {
    check(tiles)?;
    let mut st = Stitcher::new(
        tiles.layout.clone(),
        blend,
        tiles.cell_size,
        tiles.georef.clone(),
        false,
    );
    for p in &tiles.patches {
        st.place(p)?;
    }
    Ok(st.finish()?.0)
}

/// The minimum-error stitch, one patch at a time in raster order, so that a
/// large tiling need not be held at once: only the canvas is kept.
pub struct Stitcher {
    layout: Layout,
    blend: usize,
    cell_size: f64,
    georef: Option<GeoRef>,
    canvas: Vec<f32>,
    placed: Vec<bool>,
    seams: Option<Vec<bool>>,
    straight: bool,
    next: usize,
}

impl Stitcher {
    /// A stitch of `layout`'s patches into a grid of `cell_size` and
    /// `georef` (the tiled input's), blended over `blend` cells across each
    /// cut; `seams` also records the seam cells.
    pub fn new(
        layout: Layout,
        blend: usize,
        cell_size: f64,
        georef: Option<GeoRef>,
        seams: bool,
    ) -> Stitcher {
        let (pw, ph) = layout.padded();
        Stitcher {
            layout,
            blend,
            cell_size,
            georef,
            canvas: vec![0.0; pw * ph],
            placed: vec![false; pw * ph],
            seams: seams.then(|| vec![false; pw * ph]),
            straight: false,
            next: 0,
        }
    }

    /// The same stitch with every cut straight through its overlap's middle
    /// (a control for measuring what the minimum-error cuts do to the
    /// terrain they run through: its seams lie elsewhere).
    pub fn with_straight_cuts(mut self) -> Stitcher {
        self.straight = true;
        self
    }

    /// Places the next patch (raster order, j major).
    pub fn place(&mut self, patch: &Heightfield) -> Result<()> {
        let l = &self.layout;
        let s = l.patch;
        if self.next >= l.nx * l.ny {
            return Err(Error::parameter("more patches than the tiling holds"));
        }
        if patch.width() != s || patch.height() != s {
            return Err(Error::parameter(format!(
                "a {}×{} patch in a tiling of {s}×{s} patches",
                patch.width(),
                patch.height()
            )));
        }
        let (i, j) = (self.next % l.nx, self.next / l.nx);
        self.next += 1;
        let (pw, _) = l.padded();
        let half = l.step();
        let blend = self.blend;
        // Keep each cut far enough inside its overlap for the blends to fit
        // unclipped (a box blur's window of 2r + 1 cells around each cell of
        // the ramp, r on either side of the cut).
        let wide = low_band_radius(half, blend);
        let margin = wide
            .map_or(blend + 1, |r| 2 * r + 1)
            .min(half.saturating_sub(1) / 2);
        let edge = |t: usize| {
            if t < margin || t + margin >= half {
                1e30
            } else {
                0.0
            }
        };
        let p = patch.data();
        let canvas = &mut self.canvas;
        let (x0, y0) = l.origin(i, j);
        // 1 where the new patch wins, 0 where the canvas is kept.
        let mut mask = vec![1.0f32; s * s];
        // The cut through one overlap: across the left one (`top` false: a
        // column per row) or, transposed, the top one (a row per column).
        let straight = self.straight;
        let cut = |top: bool, canvas: &[f32]| {
            if straight {
                return vec![half / 2; s];
            }
            let cost: Vec<f64> = (0..s * half)
                .map(|k| {
                    let (across, along) = (k % half, k / half);
                    let (x, y) = if top {
                        (along, across)
                    } else {
                        (across, along)
                    };
                    let d = p[y * s + x] as f64 - canvas[(y0 + y) * pw + x0 + x] as f64;
                    d * d + edge(across)
                })
                .collect();
            min_vertical_cut(&cost, half, s)
        };
        if i > 0 {
            for (y, &c) in cut(false, canvas).iter().enumerate() {
                mask[y * s..y * s + c].iter_mut().for_each(|m| *m = 0.0);
            }
        }
        if j > 0 {
            for (x, &c) in cut(true, canvas).iter().enumerate() {
                for y in 0..c {
                    mask[y * s + x] = 0.0;
                }
            }
        }
        let wide = wide.filter(|_| i > 0 || j > 0);
        let alpha_lo = wide.map(|r| box_blur(&mask, s, r));
        let alpha = if (i > 0 || j > 0) && blend > 0 {
            box_blur(&mask, s, blend)
        } else {
            mask
        };
        // Both sides' low bands, over the cells already placed (the only
        // ones where both sides exist), so that sides that agree have equal
        // low bands.
        let bands = wide.map(|wide| {
            let mut old = vec![0.0f32; s * s];
            let mut new = vec![0.0f32; s * s];
            let mut w = vec![0.0f32; s * s];
            for y in 0..s {
                for x in 0..s {
                    let (k, at) = (y * s + x, (y0 + y) * pw + x0 + x);
                    if self.placed[at] {
                        (old[k], new[k], w[k]) = (canvas[at], p[k], 1.0);
                    }
                }
            }
            let bw = box_blur(&w, s, wide);
            let low = |v: &[f32]| -> Vec<f32> {
                box_blur(v, s, wide)
                    .iter()
                    .zip(&bw)
                    .map(|(a, b)| if *b > 0.0 { a / b } else { 0.0 })
                    .collect()
            };
            (low(&new), low(&old))
        });
        if let Some(seams) = self.seams.as_mut()
            && (i > 0 || j > 0)
        {
            for y in 0..s {
                for x in 0..s {
                    let a = alpha[y * s + x];
                    // A blended cell, or (no blend) a cell whose right or
                    // lower neighbour comes from the other side of a cut.
                    let on_cut = (x + 1 < s && alpha[y * s + x + 1] != a)
                        || (y + 1 < s && alpha[(y + 1) * s + x] != a);
                    if (a > 0.0 && a < 1.0) || (blend == 0 && on_cut) {
                        seams[(y0 + y) * pw + x0 + x] = true;
                    }
                }
            }
        }
        for y in 0..s {
            for x in 0..s {
                let at = (y0 + y) * pw + x0 + x;
                let v = p[y * s + x];
                // old + a·(new − old): exactly old or new where they agree;
                // cells nothing has covered yet take the new patch.
                let k = y * s + x;
                let old = canvas[at];
                canvas[at] = if !self.placed[at] {
                    v
                } else if let (Some(al), Some((lo_new, lo_old))) = (&alpha_lo, &bands) {
                    let (a, b) = (alpha[k], al[k]);
                    if a >= 1.0 && b >= 1.0 {
                        v
                    } else if a <= 0.0 && b <= 0.0 {
                        old
                    } else {
                        // The low bands across the wide blend (b), the rest
                        // across the narrow one (a); exactly old where the
                        // sides agree.
                        let (ln, lo) = (lo_new[k], lo_old[k]);
                        old + b * (ln - lo) + a * ((v - ln) - (old - lo))
                    }
                } else {
                    old + alpha[k] * (v - old)
                };
                self.placed[at] = true;
            }
        }
        Ok(())
    }

    /// The stitched grid, cropped to the tiled input's extent (and the seam
    /// cells, when recorded).
    pub fn finish(self) -> Result<(Heightfield, Option<Vec<bool>>)> {
        let l = &self.layout;
        if self.next != l.nx * l.ny {
            return Err(Error::parameter(format!(
                "{} of the tiling's {} patches were placed",
                self.next,
                l.nx * l.ny
            )));
        }
        let seams = self.seams.as_deref().map(|m| crop(l, m));
        let hf = Heightfield::new(l.width, l.height, crop(l, &self.canvas), self.cell_size)?
            .with_georef(self.georef);
        Ok((hf, seams))
    }
}

/// Plain feathered stitching: each patch weighted by a tent that falls to
/// zero at its border.
pub fn stitch_feathered(tiles: &Tiling) -> Result<Heightfield> {
    let l = &tiles.layout;
    let (pw, ph) = l.padded();
    let s = l.patch;
    check(tiles)?;
    let mut acc = vec![0.0f64; pw * ph];
    let mut wsum = vec![0.0f64; pw * ph];
    let tent = |t: usize| ((t as f64 + 0.5).min(s as f64 - t as f64 - 0.5)) / (s as f64 / 2.0);
    for j in 0..l.ny {
        for i in 0..l.nx {
            let p = tiles.patches[j * l.nx + i].data();
            let (x0, y0) = l.origin(i, j);
            for y in 0..s {
                for x in 0..s {
                    let w = tent(x) * tent(y);
                    acc[(y0 + y) * pw + x0 + x] += w * p[y * s + x] as f64;
                    wsum[(y0 + y) * pw + x0 + x] += w;
                }
            }
        }
    }
    let canvas = acc.iter().zip(&wsum).map(|(a, w)| (a / w) as f32).collect();
    finish(tiles, canvas)
}

fn check(tiles: &Tiling) -> Result<()> {
    let l = &tiles.layout;
    if tiles.patches.len() != l.nx * l.ny
        || tiles
            .patches
            .iter()
            .any(|p| p.width() != l.patch || p.height() != l.patch)
    {
        return Err(Error::parameter("tiles do not match their layout"));
    }
    Ok(())
}

fn finish(tiles: &Tiling, canvas: Vec<f32>) -> Result<Heightfield> {
    let l = &tiles.layout;
    let data = crop(l, &canvas);
    Ok(Heightfield::new(l.width, l.height, data, tiles.cell_size)?
        .with_georef(tiles.georef.clone()))
}

/// The input's extent of a grid of the padded size.
fn crop<T: Copy>(l: &Layout, padded: &[T]) -> Vec<T> {
    let (pw, _) = l.padded();
    let mut out = Vec::with_capacity(l.width * l.height);
    for y in 0..l.height {
        out.extend_from_slice(&padded[y * pw..y * pw + l.width]);
    }
    out
}

/// The radius over which a stitch blends the two sides' low bands (box
/// blurs of this radius): an eighth of the overlap, where that is more than
/// twice the narrow blend (otherwise one band, blended over `blend`).
/// Patches made independently disagree mostly in their broad shape; blended
/// over the narrow band only, that disagreement becomes a ramp steeper than
/// the ground around it, while blending the detail as widely would average
/// two unrelated textures into a smoother strip.
fn low_band_radius(half: usize, blend: usize) -> Option<usize> {
    let r = half / 8;
    (r > 2 * blend).then_some(r)
}

/// Box blur of radius `r` (clamped at the borders), separable.
fn box_blur(m: &[f32], s: usize, r: usize) -> Vec<f32> {
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        let mut out = vec![0.0f32; s * s];
        for a in 0..s {
            for b in 0..s {
                let (lo, hi) = (b.saturating_sub(r), (b + r).min(s - 1));
                let sum: f32 = (lo..=hi)
                    .map(|t| {
                        if horizontal {
                            src[a * s + t]
                        } else {
                            src[t * s + a]
                        }
                    })
                    .sum();
                let v = sum / (hi - lo + 1) as f32;
                if horizontal {
                    out[a * s + b] = v;
                } else {
                    out[b * s + a] = v;
                }
            }
        }
        out
    };
    pass(&pass(m, true), false)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn terrain(w: usize, h: usize) -> Heightfield {
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                (x * 0.21).sin() * 40.0 + (y * 0.13).cos() * 25.0 + x * 0.7
            })
            .collect();
        Heightfield::new(w, h, data, 90.0).unwrap()
    }

    #[test]
    fn a_patch_far_larger_than_its_grid_is_refused_before_allocating() {
        let e = Layout::of(64, 64, 1_000_000).unwrap_err().to_string();
        assert!(e.contains("more than the limit"), "{e}");
        assert!(Layout::of(64, 64, usize::MAX - 1).is_err());
        assert!(Layout::of(64, 64, 128).is_ok());
    }

    #[test]
    fn tile_gives_2k_minus_1_squared_patches_and_stitch_restores_the_input() {
        for (w, h, s) in [(64, 64, 16), (100, 70, 32), (33, 20, 8)] {
            let hf = terrain(w, h);
            let t = tile(&hf, s).unwrap();
            let (kx, ky) = (w.div_ceil(s), h.div_ceil(s));
            assert_eq!(t.len(), (2 * kx - 1) * (2 * ky - 1));
            let back = stitch(&t, 2).unwrap();
            assert_eq!(back.data(), hf.data(), "{w}×{h} / {s}");
        }
        assert_eq!(tile(&terrain(64, 64), 16).unwrap().len(), 7 * 7);
    }

    #[test]
    fn the_minimum_error_cut_follows_the_known_cheapest_path() {
        let (w, h) = (7, 9);
        let path = [3usize, 2, 1, 1, 2, 3, 4, 5, 5];
        let mut cost = vec![1.0; w * h];
        for (y, &x) in path.iter().enumerate() {
            cost[y * w + x] = 0.0;
        }
        assert_eq!(min_vertical_cut(&cost, w, h), path.to_vec());
    }

    #[test]
    fn patches_that_disagree_in_level_meet_across_the_wide_low_band() {
        // Flat ground; every patch raised or lowered by 5 (its neighbours
        // the other way): a disagreement of 10 in the broad shape alone.
        let hf = Heightfield::new(256, 256, vec![0.0; 256 * 256], 90.0).unwrap();
        let mut t = tile(&hf, 128).unwrap();
        let nx = t.layout.nx;
        for (k, p) in t.patches.iter_mut().enumerate() {
            let off = if (k % nx + k / nx).is_multiple_of(2) {
                5.0
            } else {
                -5.0
            };
            p.data_mut().iter_mut().for_each(|v| *v += off);
        }
        let g = stitch(&t, 2).unwrap();
        let worst = (0..g.height())
            .flat_map(|y| (1..g.width()).map(move |x| (x, y)))
            .flat_map(|(x, y)| {
                [
                    (g.get(x, y) - g.get(x - 1, y)).abs(),
                    (g.get(y, x) - g.get(y, x - 1)).abs(),
                ]
            })
            .fold(0.0f32, f32::max);
        // Over the 5 cells of the narrow blend the step would be 2 a cell;
        // over the low band's 17 (radius 128 / 2 / 8 = 8), about 0.6.
        assert!(worst < 0.9, "steepest step {worst}");
        assert!(worst > 0.0);
    }

    #[test]
    fn stitching_changed_patches_leaves_no_step_at_the_seams() {
        let hf = terrain(64, 64);
        let mut t = tile(&hf, 32).unwrap();
        // Offset every patch a little differently, as independently generated patches are.
        for (k, p) in t.patches.iter_mut().enumerate() {
            let off = (k as f32 * 1.7).sin() * 3.0;
            p.data_mut().iter_mut().for_each(|v| *v += off);
        }
        let cut = stitch(&t, 3).unwrap();
        let worst_step = |g: &Heightfield| {
            (0..g.height())
                .flat_map(|y| (1..g.width()).map(move |x| (x, y)))
                .map(|(x, y)| (g.get(x, y) - g.get(x - 1, y)).abs())
                .fold(0.0f32, f32::max)
        };
        // The input's own steepest step is about 9; a hard seam would add up to 6.
        assert!(
            worst_step(&cut) < worst_step(&hf) + 2.0,
            "{} vs {}",
            worst_step(&cut),
            worst_step(&hf)
        );
        let fe = stitch_feathered(&t).unwrap();
        assert!(worst_step(&fe) < worst_step(&hf) + 2.0);
    }
}
