//! The paper's patch pipeline (the `SuperResolve` node's, and each stage of
//! `Cascade`'s). The input is enlarged to the model's cell size (bicubic), cut
//! into the (2k−1)² half-overlapping patches of the model's size, and each
//! patch is encoded, optionally style-mixed with `style` from `level` on,
//! generated, and retargeted to its input patch by histogram matching (which
//! restores its elevations). Where the input was enlarged (by a ratio r ≥ 2),
//! each patch's large-scale shape is then put back: the difference between
//! the input patch and the generated one, low-passed at the scale the input
//! resolves (two box blurs of radius r/2), is added to the generated patch,
//! which keeps its detail. The patches are stitched with the minimum-error
//! boundary cut. The output has the input's extent and georeferencing at the
//! model's cell size. Each patch is cached on its own (through the caller's
//! [`PatchCache`]). The generator's noise
//! is one field over the whole layout, drawn from `noise_seed` (0 unless
//! given), of which each patch sees its own window: overlapping patches
//! agree where they overlap, and smooth inputs do not repeat the same small
//! features at the patch spacing. Patches are encoded to W+ alone, by the
//! model's encoder of W+ alone where it ships one (`encoder-wplus.safetensors`):
//! an encoder's feature correction (see `nets::Feature`) would reproduce the
//! large-scale shape that the pipeline restores from the input itself, and
//! on an enlarged input its smoothness too, and the W+ path of an encoder
//! trained with a residual head leaves the detail to the projection and is
//! smoother alone.
//!
//! The stitched, back-projected terrain then goes through the drainage stage
//! (`drain`): generated detail laid on the input's large-scale shape dams
//! every valley that runs against it, and the stage cuts that detail into
//! valley networks that drain, keeping the scales the input resolves.

use rayon::prelude::*;

use super::{Networks, Options, PatchCache};
use crate::digest::Digest;
use crate::error::{Error, Result};
use crate::heightfield::Heightfield;
use crate::nets::{Latent, Noise};
use crate::terrain::blend::feather;
use crate::terrain::erosion::{self, StreamPower};
use crate::terrain::hydrology::{is_edge, neighbours};
use crate::terrain::resample_to_size;
use crate::terrain::retarget::match_histogram;
use crate::terrain::tiling::{Layout, Stitcher, cut_patch};

/// Cells blended across each stitching cut.
pub const BLEND: usize = 2;

/// The noise of the patch pipeline: one noise field over the whole layout,
/// drawn from `noise_seed` (0 by default), of which each patch takes its
/// window; the model's stored maps, the same in every patch, would repeat
/// the same small features at the patch spacing where the input is smooth
/// (a sketch, a plain).
pub fn patch_noise_seed(noise_seed: Option<u64>) -> Noise {
    Noise::Seeded(noise_seed.unwrap_or(0))
}

/// The pipeline on one model: `hf` enlarged, cut into patches, each made
/// (or taken from `cache`), stitched, back-projected onto `hf`, and through
/// the drainage stage.
pub fn super_resolve(
    m: &dyn Networks,
    hf: &Heightfield,
    opts: &Options<'_>,
    cache: &dyn PatchCache,
) -> Result<Heightfield> {
    let (out, _) = stitched(m, hf, opts, cache, false)?;
    drain(back_project(out, hf)?, hf, opts.drainage)
}

/// How many patches [`super_resolve`] cuts `hf` into on `m`.
pub fn patch_count(m: &dyn Networks, hf: &Heightfield) -> Result<usize> {
    let card = m.card();
    let enlarged = crate::terrain::to_square_cells(hf, Some(card.cell_size_m))?;
    let layout = Layout::of(enlarged.width(), enlarged.height(), card.resolution)?;
    Ok(layout.nx * layout.ny)
}

/// The drainage stage's strength where a node gives none.
pub const DRAINAGE: f64 = 1.0;

/// The scale, in cells, from which the drainage stage keeps a same-size
/// input's shape.
const SAME_SIZE_LOWPASS: usize = 4;

/// Steps of the drainage stage, each back-projected: 25 on cells finer than
/// 200 m, where more change nothing that `eval-sr` measures, and 40 on
/// coarser ones, whose stage gives a cascade's fine stage its valleys.
fn drainage_steps(cell: f64) -> usize {
    if cell < 200.0 { 25 } else { 40 }
}

/// The length of the drainage stage's last step, which is not
/// back-projected, as a share of the others'.
const LAST_STEP: f64 = 0.3;

/// The stream-power parameters of one drainage step at `strength` (chosen on
/// `eval-sr`'s and `eval-cascade`'s held-out tiles: the lowest breaching that
/// keeps the slope, spectrum and curvature goals). Erodibility and
/// diffusivity both scale with it, so a stronger stage cuts deeper valleys of
/// the same width.
pub fn drainage_step(strength: f64, cell: f64) -> StreamPower {
    StreamPower {
        k: 2.1e-4 * strength,
        m: 0.45,
        n: 1.0,
        // 2.5 m²/yr at 90 m, in proportion to the cell size: a step smooths
        // 0.31 of a cell's area at 90 m and 90/cell of that on coarser
        // cells, which already average the hillslopes that diffusion
        // shapes (smoothing the same share of a cell at every size rounds a
        // coarse stage's large forms into blobs cut by parallel rills).
        diffusion: 2.5 * strength * (cell / 90.0),
        uplift: 0.0,
        dt: 1000.0,
        steps: 1,
        deposition: 0.0,
        threshold_slope: 0.0,
    }
}

/// The drainage stage: a short stream-power relaxation (see
/// [`crate::terrain::erosion`]) that keeps the input's low-pass. Each of its
/// steps routes flow over the terrain, incises along the flow graph (lakes
/// drain by their outlets cutting back) and back-projects onto `input`, so
/// valleys cut where the generated detail drains while the scales the input
/// resolves stay the input's; on coarse cells, back-projection restores
/// them on the hillslopes and spares the channels (`spared_area`), so
/// that outlets the input is too coarse to hold are cut and stay cut.
/// `strength` (≥ 0) scales the erodibility and
/// the diffusivity; 0 leaves `out` as it is.
pub fn drain(out: Heightfield, input: &Heightfield, strength: f64) -> Result<Heightfield> {
    let spared = spared_area(out.cell_size(), input.cell_size());
    drain_sparing(out, input, strength, spared)
}

/// [`drain`], its back-projection sparing channels by `spared` (see
/// [`channel_sparing`]) or not.
fn drain_sparing(
    mut out: Heightfield,
    input: &Heightfield,
    strength: f64,
    spared: Option<f64>,
) -> Result<Heightfield> {
    if !(strength.is_finite() && strength >= 0.0) {
        return Err(Error::parameter(format!(
            "drainage must be a number ≥ 0 (0: no drainage stage), not {strength}"
        )));
    }
    if strength == 0.0 {
        return Ok(out);
    }
    let (w, h, cell) = (out.width(), out.height(), out.cell_size());
    let p = drainage_step(strength, cell);
    p.check()?;
    // An input at the output's own resolution resolves every scale; the
    // stage then keeps its shape at scales of SAME_SIZE_LOWPASS cells and
    // more, and cuts the finer ones.
    let reduced;
    let input = if input.cell_size() / cell >= 2.0 {
        input
    } else {
        reduced = resample_to_size(
            input,
            input.width().div_ceil(SAME_SIZE_LOWPASS),
            input.height().div_ceil(SAME_SIZE_LOWPASS),
        )?;
        &reduced
    };
    // The grid's edge is the base level: incision does not lower it, and
    // back-projection, which spreads each coarse cell's lost height over all
    // its fine cells, must not raise it step after step into a rim that dams
    // the valleys (without a fixed base level, valleys would deepen at every
    // step while back-projection raised the hillslopes to keep the means).
    // Where a valley leaves the grid, though, the edge cell sinks to the
    // valley floor beside it, as the valley would go on beyond the window.
    let interior = |i: usize| !is_edge(w, h, i);
    let edge: Vec<usize> = (0..w * h).filter(|&i| !interior(i)).collect();
    let mut base: Vec<f32> = edge.iter().map(|&i| out.data()[i]).collect();
    for _ in 0..drainage_steps(cell) {
        let d = out.data_mut();
        for (&i, b) in edge.iter().zip(&mut base) {
            for m in neighbours(w, h, i) {
                if interior(m) {
                    *b = b.min(d[m]);
                }
            }
            d[i] = *b;
        }
        let routing = erosion::step(out.data_mut(), w, h, cell, &p);
        let weight = spared.map(|a0| channel_sparing(&routing.area, a0));
        out = back_project_weighted(out, input, weight.as_deref())?;
        let d = out.data_mut();
        for (&i, &b) in edge.iter().zip(&base) {
            d[i] = b;
        }
    }
    // Back-projection's smooth corrections raise some channel floors above
    // the cells they drain to; a last, shorter incision step cuts those new
    // dams and is not back-projected (the low-pass stays as close to the
    // input as without the stage: eval-sr's 0.23 of bicubic's error).
    let last = StreamPower {
        dt: p.dt * LAST_STEP,
        ..p
    };
    erosion::step(out.data_mut(), w, h, cell, &last);
    Ok(out)
}

/// Iterations of [`back_project`].
const BACK_PROJECTIONS: usize = 2;

/// Makes the super-resolved terrain agree with its input where the input
/// resolves it (iterative back-projection): when `out` is at least 2× finer
/// than `input`, `out` averaged down to the input's grid is compared with the
/// input, and the difference, enlarged bicubically, is added back; twice.
/// Only scales the input holds change; a same-size input is left alone.
pub fn back_project(out: Heightfield, input: &Heightfield) -> Result<Heightfield> {
    back_project_weighted(out, input, None)
}

/// The drainage area, in output cells, at which the drainage stage's
/// back-projection spares a channel half of its share of the correction
/// (see [`channel_sparing`]): 64 input cells' area on cells of 200 m and
/// more (a cascade's coarse stage, a sketch's first stage), whose inputs
/// (3240 m cells, a sketch's strokes) are too coarse to hold the gorges by
/// which real basins drain; none on finer cells, where the input resolves
/// the valleys and spared channels come out too deep and sharp (chosen on
/// `eval-cascade`'s and `eval-sr`'s held-out tiles).
fn spared_area(cell: f64, input_cell: f64) -> Option<f64> {
    let ratio = input_cell / cell;
    (cell >= 200.0 && ratio >= 2.0).then_some(64.0 * ratio * ratio)
}

/// Back-projection's weight of each cell: a⁰/(a⁰ + A) for a drainage area
/// of A cells, so 1 on hillslopes and falling along the large channels. The
/// input's low-pass is then restored by raising or lowering the hillslopes,
/// not by refilling the valleys the incision cut: a channel through a rim
/// that the input cannot resolve (a gorge narrower than its cells) stays
/// cut, and the basin behind it drains.
fn channel_sparing(area: &[f64], a0: f64) -> Vec<f32> {
    area.iter().map(|&a| (a0 / (a0 + a)) as f32).collect()
}

/// [`back_project`], with `weight` (> 0 per cell) each cell's share of the
/// correction in proportion to it: the correction of each input cell,
/// divided by the input cell's mean weight, is enlarged bicubically and
/// added times the fine cell's weight, so that each input cell's mean still
/// moves by its correction where the weights vary slowly across it.
fn back_project_weighted(
    mut out: Heightfield,
    input: &Heightfield,
    weight: Option<&[f32]>,
) -> Result<Heightfield> {
    if input.cell_size() / out.cell_size() < 2.0 {
        return Ok(out);
    }
    let (iw, ih) = (input.width(), input.height());
    let wmean = match weight {
        Some(w) => {
            let wf = Heightfield::new(out.width(), out.height(), w.to_vec(), out.cell_size())?;
            Some(resample_to_size(&wf, iw, ih)?)
        }
        None => None,
    };
    for _ in 0..BACK_PROJECTIONS {
        let down = resample_to_size(&out, iw, ih)?;
        let diff: Vec<f32> = match &wmean {
            Some(m) => input
                .data()
                .iter()
                .zip(down.data())
                .zip(m.data())
                .map(|((a, b), m)| (a - b) / m.max(1e-3))
                .collect(),
            None => input
                .data()
                .iter()
                .zip(down.data())
                .map(|(a, b)| a - b)
                .collect(),
        };
        let diff = Heightfield::new(iw, ih, diff, input.cell_size())?;
        let up = resample_to_size(&diff, out.width(), out.height())?;
        match weight {
            Some(w) => {
                for ((v, d), k) in out.data_mut().iter_mut().zip(up.data()).zip(w) {
                    *v += d * k;
                }
            }
            None => {
                for (v, d) in out.data_mut().iter_mut().zip(up.data()) {
                    *v += d;
                }
            }
        }
    }
    Ok(out)
}

/// What `eval-sr` needs to see the seams: which cells lie on a seam, and the
/// same patches stitched with straight cuts (whose seams lie elsewhere) with
/// its own seam cells.
pub struct SeamProbe {
    pub seams: Vec<bool>,
    pub control: Heightfield,
    pub control_seams: Vec<bool>,
}

/// The pipeline up to back-projection: the stitched patches (and, with
/// `seams`, the [`SeamProbe`]). Patches are made and stitched row by
/// row, the patches of a row in parallel, so that only the input, the canvas
/// and one row of patches are held: memory stays bounded for large worlds.
pub fn stitched(
    m: &dyn Networks,
    hf: &Heightfield,
    opts: &Options<'_>,
    cache: &dyn PatchCache,
    seams: bool,
) -> Result<(Heightfield, Option<SeamProbe>)> {
    let (style, noise) = (opts.style, opts.noise);
    if hf.void_count() > 0 {
        return Err(Error::parameter(
            "the input has voids; fill them first (FillVoids)",
        ));
    }
    if let Some(s) = style {
        m.model()?.check_latent(s)?;
    }
    let card = m.card();
    let level = opts.level.unwrap_or(card.num_ws / 2);
    if level > card.num_ws {
        return Err(Error::parameter(format!(
            "level {level} is beyond the model's {} W+ layers",
            card.num_ws
        )));
    }
    let ratio = hf.cell_size() / card.cell_size_m;
    let shape_radius = (ratio >= 2.0).then(|| ((ratio / 3.0).round() as usize).max(1));
    let enlarged = crate::terrain::to_square_cells(hf, Some(card.cell_size_m))?;
    let layout = Layout::of(enlarged.width(), enlarged.height(), card.resolution)?;
    let shared: Vec<Digest> = opts.key.clone();
    let stitcher = |seams| {
        Stitcher::new(
            layout.clone(),
            BLEND,
            enlarged.cell_size(),
            enlarged.georef().cloned(),
            seams,
        )
    };
    let mut main = stitcher(seams);
    let mut control = seams.then(|| stitcher(true).with_straight_cuts());
    // Patch (i, j)'s input and the digests of what it shares with others
    // (the options, its place in the noise field).
    let cut_at = |i: usize, j: usize| -> Result<(Heightfield, Vec<Digest>)> {
        let patch = cut_patch(&enlarged, &layout, i, j)?;
        let mut shared = shared.clone();
        shared.extend(patch_noise(noise, i, j).1);
        Ok((patch, shared))
    };
    // Patch (i, j) (cut from the input) from the cache or made; `whole`:
    // every patch is needed (else another shard's is `None`, not even
    // looked up).
    let patch_of = |i: usize, j: usize, cut: &(Heightfield, Vec<Digest>), whole: bool| {
        let (patch, shared) = cut;
        let noise = patch_noise(noise, i, j).0;
        cache.patch(j * layout.nx + i, &[patch], shared, whole, &|| {
            let m = m.model()?;
            let mut lat = m
                .encode_w_plus(&[patch], crate::nets::Refine::NONE)?
                .remove(0);
            if let Some(s) = style {
                lat = Latent::style_mix(&lat, s, level)?;
                // Nor the style's correction: it would place the
                // style terrain's large-scale shape in every patch.
                lat.feature = None;
            }
            let generated = m.generate(&[&lat], noise)?.remove(0);
            let mut out = match_histogram(&generated, patch)?;
            if let Some(r) = shape_radius {
                keep_shape(&mut out, patch, r);
            }
            out.set_georef(patch.georef().cloned());
            Ok(out)
        })
    };
    // A shard makes its own patches first, then (where it must assemble)
    // looks for the others', so that the shard whose patches are written
    // last finds every patch. Before each row, the cache is told which
    // patches are about to be asked for, so that it asks a remote store
    // about them at once.
    let cut_row = |j: usize, whole: bool| -> Result<Vec<(Heightfield, Vec<Digest>)>> {
        let row = (0..layout.nx)
            .map(|i| cut_at(i, j))
            .collect::<Result<Vec<_>>>()?;
        let ahead: Vec<_> = row
            .iter()
            .enumerate()
            .map(|(i, (patch, shared))| (j * layout.nx + i, vec![patch], shared.clone()))
            .collect();
        cache.prefetch(&ahead, whole);
        Ok(row)
    };
    if cache.sharded() || !opts.assemble {
        for j in 0..layout.ny {
            cut_row(j, false)?
                .par_iter()
                .enumerate()
                .try_for_each(|(i, cut)| patch_of(i, j, cut, false).map(drop))?;
        }
        if !opts.assemble {
            return Err(Error::Deferred);
        }
    }
    for j in 0..layout.ny {
        let row = cut_row(j, true)?
            .par_iter()
            .enumerate()
            .map(|(i, cut)| patch_of(i, j, cut, true))
            .collect::<Result<Vec<_>>>()?;
        // Another shard's patch is not in the cache yet: it assembles.
        if !row.iter().all(Option::is_some) {
            return Err(Error::Deferred);
        }
        for p in row.iter().flatten() {
            main.place(p)?;
            if let Some(c) = control.as_mut() {
                c.place(p)?;
            }
        }
    }
    let (out, seams) = main.finish()?;
    let probe = match (seams, control) {
        (Some(seams), Some(c)) => {
            let (control, control_seams) = c.finish()?;
            Some(SeamProbe {
                seams,
                control,
                control_seams: control_seams.unwrap_or_default(),
            })
        }
        _ => None,
    };
    Ok((out, probe))
}

/// Patch `(i, j)`'s noise: a window of one noise field over the whole
/// layout (from the seed), so that overlapping patches agree where they
/// overlap and no two places repeat the same detail. The patch's place then
/// joins its cache key.
fn patch_noise(noise: Noise, i: usize, j: usize) -> (Noise, Option<Digest>) {
    match noise {
        Noise::Seeded(seed) => {
            let mut h = blake3::Hasher::new();
            h.update(b"styledem-patch-noise");
            for v in [seed, i as u64, j as u64] {
                h.update(&v.to_le_bytes());
            }
            let (x, y) = (i as u64, j as u64);
            (Noise::Field { seed, x, y }, Some(*h.finalize().as_bytes()))
        }
        other => (other, None),
    }
}

/// Adds to `out` the low-passed difference between `input` and `out`: the
/// large-scale shape becomes `input`'s, the detail stays `out`'s.
fn keep_shape(out: &mut Heightfield, input: &Heightfield, radius: usize) {
    let (w, h) = (out.width(), out.height());
    let diff: Vec<f32> = input
        .data()
        .iter()
        .zip(out.data())
        .map(|(a, b)| a - b)
        .collect();
    let low = feather(&feather(&diff, w, h, radius), w, h, radius);
    for (v, d) in out.data_mut().iter_mut().zip(low) {
        *v += d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_shape_takes_the_large_scale_from_the_input_and_detail_from_the_output() {
        let n = 64;
        let grid = |f: &dyn Fn(f32, f32) -> f32| {
            let data = (0..n * n)
                .map(|i| f((i % n) as f32, (i / n) as f32))
                .collect();
            Heightfield::new(n, n, data, 90.0).unwrap()
        };
        // Input: a broad slope. Output: another broad shape plus fine ripples.
        let input = grid(&|x, _| 10.0 * x);
        let ripples = |x: f32, y: f32| 5.0 * ((x * 2.5).sin() * (y * 2.5).cos());
        let mut out = grid(&|x, y| 300.0 - 4.0 * y + ripples(x, y));
        keep_shape(&mut out, &input, 6);
        // Away from the borders the result is the input's slope plus the ripples.
        let mut worst = 0.0f32;
        for y in 16..48 {
            for x in 16..48 {
                let want = input.get(x, y) + ripples(x as f32, y as f32);
                worst = worst.max((out.get(x, y) - want).abs());
            }
        }
        assert!(worst < 2.0, "{worst}");
    }

    /// The drainage stage cuts the dams of detail that runs against the
    /// input's slope (so far fewer closed depressions remain) and keeps the
    /// input's large-scale shape; 0 leaves the terrain as it is.
    #[test]
    fn the_drainage_stage_drains_detail_and_keeps_the_input() {
        use crate::terrain::drainage::drainage;
        use crate::terrain::resample_to_size;
        // A valley at 540 m, and at 90 m that valley with ridges across it
        // (each a dam) and a hummocky surface.
        let (n, f) = (96usize, 6usize);
        let fine = |x: f32, y: f32| {
            let valley = 1000.0 + 4.0 * x + 0.2 * (y - 48.0).powi(2);
            let ridges = 12.0 * ((x * 0.7).sin().max(0.0)) + 3.0 * (x * 1.3 + y * 0.9).sin();
            valley + ridges
        };
        let data = (0..n * n)
            .map(|i| fine((i % n) as f32, (i / n) as f32))
            .collect();
        let out = Heightfield::new(n, n, data, 90.0).unwrap();
        let input = resample_to_size(&out, n / f, n / f).unwrap();
        let out = back_project(out, &input).unwrap();
        assert_eq!(drain(out.clone(), &input, 0.0).unwrap(), out);
        assert!(drain(out.clone(), &input, -1.0).is_err());
        let drained = drain(out.clone(), &input, DRAINAGE).unwrap();
        let (before, after) = (drainage(&out), drainage(&drained));
        assert!(
            after.breaching_m3_per_km2 < 0.2 * before.breaching_m3_per_km2,
            "{before:?} → {after:?}"
        );
        let low = resample_to_size(&drained, n / f, n / f).unwrap();
        let rms = (low
            .data()
            .iter()
            .zip(input.data())
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / low.len() as f64)
            .sqrt();
        assert!(rms < 2.0, "low-pass RMSE {rms} m");
    }

    /// A basin behind a rim that a real gorge cuts, but that the input's
    /// 3240 m cells hold closed: the coarse stage's channel-sparing
    /// back-projection cuts the outlet and keeps it cut; plain
    /// back-projection refills it.
    #[test]
    fn the_coarse_drainage_stage_cuts_the_outlet_the_input_cannot_hold() {
        use crate::terrain::drainage::drainage;
        use crate::terrain::resample_to_size;
        let (n, f) = (120usize, 6usize);
        let real = |x: f32, y: f32| {
            let r = ((x - 60.0).powi(2) + (y - 60.0).powi(2)).sqrt();
            let rim = 500.0 * (-((r - 30.0) / 10.0).powi(2)).exp();
            // The gorge: 1.5 cells wide through the eastern rim.
            let gorge = if x > 60.0 && (y - 60.0).abs() < 1.5 {
                rim + 20.0
            } else {
                0.0
            };
            1000.0 - 4.0 * x + rim - gorge
        };
        let data = (0..n * n)
            .map(|i| real((i % n) as f32, (i / n) as f32))
            .collect();
        let real = Heightfield::new(n, n, data, 540.0).unwrap();
        let input = resample_to_size(&real, n / f, n / f).unwrap();
        // The stitched super-resolution: the input enlarged, with detail.
        let mut out = resample_to_size(&input, n, n).unwrap();
        for (i, v) in out.data_mut().iter_mut().enumerate() {
            let (x, y) = ((i % n) as f32, (i / n) as f32);
            *v += 6.0 * (x * 0.9).sin() * (y * 1.1).cos();
        }
        let out = back_project(out, &input).unwrap();
        let before = drainage(&out).breaching_m3_per_km2;
        assert_eq!(spared_area(540.0, 3240.0), Some(64.0 * 36.0));
        assert_eq!(spared_area(90.0, 540.0), None);
        let spared = drain(out.clone(), &input, DRAINAGE).unwrap();
        let plain = drain_sparing(out, &input, DRAINAGE, None).unwrap();
        let (spared_b, plain_b) = (
            drainage(&spared).breaching_m3_per_km2,
            drainage(&plain).breaching_m3_per_km2,
        );
        assert!(
            spared_b < 0.01 * before && spared_b < 0.1 * plain_b,
            "breaching {before} → spared {spared_b}, plain {plain_b}"
        );
        // The low-pass stays the input's.
        let low = resample_to_size(&spared, n / f, n / f).unwrap();
        let worst = low
            .data()
            .iter()
            .zip(input.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 15.0, "low-pass off by {worst} m");
    }

    /// On a plain slope every patch's input is the same once normalised, so
    /// with the same noise in every patch they would all carry the same
    /// detail; the patches' windows of one noise field make them differ.
    #[test]
    fn patches_of_a_uniform_slope_do_not_repeat_the_same_detail() {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny");
        let m = crate::nets::Model::load(&dir).unwrap();
        let (w, h) = (24, 8);
        let data = (0..w * h).map(|i| 20.0 * (i % w) as f32).collect();
        let ramp = Heightfield::new(w, h, data, 1620.0).unwrap();
        let detail = |noise| {
            let opts = Options {
                noise,
                drainage: 0.0,
                ..Options::default()
            };
            let out = super_resolve(&m, &ramp, &opts, &crate::pipeline::NoCache).unwrap();
            let plane = resample_to_size(&ramp, out.width(), out.height()).unwrap();
            let d: Vec<f32> = out
                .data()
                .iter()
                .zip(plane.data())
                .map(|(a, b)| a - b)
                .collect();
            (out.width(), d)
        };
        // Two interior windows one patch (16 cells) apart along the slope.
        let windows = |(ow, d): (usize, Vec<f32>)| {
            let cut = |x0: usize| -> Vec<f32> {
                (8..16)
                    .flat_map(|y| (x0..x0 + 8).map(move |x| (x, y)))
                    .map(|(x, y)| d[y * ow + x])
                    .collect()
            };
            let (a, b) = (cut(20), cut(36));
            let rms = |v: &[f32]| (v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32).sqrt();
            let diff: Vec<f32> = a.iter().zip(&b).map(|(p, q)| p - q).collect();
            rms(&diff) / rms(&a).max(1e-6)
        };
        let same = windows(detail(Noise::Const));
        let field = windows(detail(patch_noise_seed(None)));
        assert!(
            field > 0.7 && field > 2.0 * same,
            "stored noise {same}, field {field}"
        );
    }
}
