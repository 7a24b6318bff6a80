//! `styledem eval`: how real a model's terrains are. Real patches are cut from
//! reference tiles exactly as the training set was (same cell size, size and
//! filters; typically the held-out tiles), and compared with terrains the
//! generator samples (given the elevation ranges of real patches, in turn) and
//! with the encoder's reconstructions of the real patches:
//!
//! - complete-breaching volume per km² (Lindsay 2016), the paper's
//!   drainage-consistency measure, as means and as ratios to real;
//! - the slope distribution: its distance to the real one (the earth mover's
//!   distance between the pooled slope histograms, in degrees) and the means;
//! - the curvature distribution (the Laplacian of the heights, in 1/km): its
//!   Wasserstein-1 distance to the real one and the 99th percentile of its
//!   magnitude, where features sharper than real terrain's show;
//! - the log-log slope of the radially averaged power spectrum;
//! - for the encoder, the reconstruction RMSE as a share of each patch's relief,
//!   after retargeting the reconstruction to the patch's histogram (as the
//!   super-resolution pipeline does, and as the paper measures it), and before.

mod tables;

use std::path::PathBuf;

use serde::Serialize;

use crate::dataset::{self, DatasetOptions};
use crate::error::{Error, Result};
use crate::heightfield::Heightfield;
use crate::nets::{Model, Noise, Refine};
use crate::pipeline::{
    NoCache, Options, SeamProbe, back_project, drain, patch_noise_seed, stitched,
};
use crate::terrain::drainage::Drainage;
use crate::terrain::metrics::{curvatures_per_km, metrics, slopes_deg};
use crate::terrain::retarget::match_histogram;

/// What to compare.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Generated samples (seeds `seed..seed + samples`).
    pub samples: usize,
    pub seed: u64,
    /// Truncation ψ of the samples (1 = none).
    pub truncation: f32,
    /// At most this many real patches (evenly spread over those cut).
    pub max_real: usize,
    /// Adam steps refining each encoded latent through the generator
    /// (Encode's `refine`; 0: the encoder alone).
    pub refine: usize,
    /// Refine by the squared error alone, without the slope, curvature and
    /// depression terms Encode uses (for comparison).
    pub refine_mse_only: bool,
    /// The refinement's rate for the encoder's feature correction
    /// (`Refine::feature_lr`; Encode's default, or 0 to hold it).
    pub refine_feature_lr: f32,
    /// Where to report progress (stages `samples`, `encodings`).
    pub progress: crate::progress::Progress,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            samples: 64,
            seed: 0,
            truncation: 1.0,
            max_real: 64,
            refine: 0,
            refine_mse_only: false,
            refine_feature_lr: Refine::DEFAULT_FEATURE_LR,
            progress: Default::default(),
        }
    }
}

/// One set of terrains' statistics.
#[derive(Debug, Clone, Serialize)]
pub struct SetStats {
    pub patches: usize,
    pub breach_volume_m3_per_km2: f64,
    /// Volume added by filling every closed depression to its spill level.
    /// Beside the breaching volume it tells where excess breaching comes
    /// from: filling counts a depression's area times its depth, breaching
    /// the rim its outlet is carved through.
    pub fill_volume_m3_per_km2: f64,
    pub slope_mean_deg: f64,
    /// Earth mover's distance between this set's pooled slope histogram and
    /// the real one, in degrees (0 for the real set).
    pub slope_emd_deg: f64,
    /// Wasserstein-1 distance between this set's pooled curvatures and the
    /// real ones, in 1/km (0 for the real set).
    pub curvature_emd_per_km: f64,
    /// The 99th percentile of the curvature's magnitude, in 1/km.
    pub curvature_p99_per_km: f64,
    pub spectrum_slope: f64,
}

/// The evaluation's result.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub model: String,
    pub cell_size_m: f64,
    pub resolution: usize,
    pub reference_tiles: Vec<String>,
    pub real: SetStats,
    pub generated: SetStats,
    pub encoded: Option<SetStats>,
    pub breach_ratio_generated: f64,
    pub breach_ratio_encoded: Option<f64>,
    /// Mean RMSE of the encoder's reconstructions, retargeted to each real
    /// patch's histogram, as a share of the patch's relief.
    pub encoder_rmse_of_relief: Option<f64>,
    /// The same before retargeting: the generator's heights as they come.
    pub encoder_rmse_of_relief_raw: Option<f64>,
    /// Adam steps that refined each encoded latent (0: the encoder alone).
    pub encoder_refine_steps: usize,
    /// What the refinement lowered: "none" (no steps), "mse" (the squared
    /// error alone) or "mse+slope+curvature+depression" (Encode's objective).
    pub encoder_refine_objective: &'static str,
    /// The feature correction's refinement rate (0: kept as encoded), as
    /// the f32 given reads in decimal (0.05, not 0.0500000007).
    pub encoder_refine_feature_lr: f64,
    pub truncation: f32,
}

/// Root-mean-square difference of two grids of the same size.
fn rms_difference(a: &Heightfield, b: &Heightfield) -> f64 {
    let sum: f64 = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum();
    (sum / a.len().max(1) as f64).sqrt()
}

fn histogram(slopes: &[f64]) -> Vec<f64> {
    let mut h = vec![0.0; 90];
    for &s in slopes {
        h[(s.max(0.0) as usize).min(89)] += 1.0;
    }
    let n = slopes.len().max(1) as f64;
    h.iter_mut().for_each(|v| *v /= n);
    h
}

/// Earth mover's distance between two histograms of 1° bins, in degrees.
fn emd(a: &[f64], b: &[f64]) -> f64 {
    let (mut ca, mut cb, mut d) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        ca += x;
        cb += y;
        d += f64::abs(ca - cb);
    }
    d
}

/// Quantiles at which [`wasserstein`] compares two distributions.
const QUANTILES: usize = 1000;

/// Wasserstein-1 distance between the empirical distributions of two
/// sorted samples of any sizes: the mean gap between their quantile
/// functions, sampled at [`QUANTILES`] evenly spaced levels.
fn wasserstein(a: &[f64], b: &[f64]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return 0.0;
    }
    let q = |v: &[f64], u: f64| v[((u * v.len() as f64) as usize).min(v.len() - 1)];
    (0..QUANTILES)
        .map(|i| {
            let u = (i as f64 + 0.5) / QUANTILES as f64;
            (q(a, u) - q(b, u)).abs()
        })
        .sum::<f64>()
        / QUANTILES as f64
}

/// A set's distributions, kept to compare other sets with.
struct Distributions {
    slope_hist: Vec<f64>,
    /// Sorted.
    curvatures: Vec<f64>,
}

impl Distributions {
    fn of(set: &[Heightfield]) -> Self {
        let (mut slopes, mut curvatures) = (Vec::new(), Vec::new());
        for hf in set {
            slopes.extend(slopes_deg(hf));
            curvatures.extend(curvatures_per_km(hf));
        }
        curvatures.sort_by(f64::total_cmp);
        Distributions {
            slope_hist: histogram(&slopes),
            curvatures,
        }
    }

    fn curvature_p99(&self) -> f64 {
        percentile(self.curvatures.iter().map(|v| v.abs()).collect(), 0.99)
    }
}

fn stats(set: &[Heightfield], real: Option<&Distributions>) -> Result<(SetStats, Distributions)> {
    let ms = set.iter().map(metrics).collect::<Result<Vec<_>>>()?;
    let dist = Distributions::of(set);
    let n = ms.len().max(1) as f64;
    let mean =
        |f: &dyn Fn(&crate::terrain::metrics::Metrics) -> f64| ms.iter().map(f).sum::<f64>() / n;
    Ok((
        SetStats {
            patches: set.len(),
            breach_volume_m3_per_km2: mean(&|m| m.breach_volume_m3_per_km2),
            fill_volume_m3_per_km2: mean(&|m| m.fill_volume_m3_per_km2),
            slope_mean_deg: mean(&|m| m.slope_mean_deg),
            slope_emd_deg: real.map_or(0.0, |r| emd(&dist.slope_hist, &r.slope_hist)),
            curvature_emd_per_km: real
                .map_or(0.0, |r| wasserstein(&dist.curvatures, &r.curvatures)),
            curvature_p99_per_km: dist.curvature_p99(),
            spectrum_slope: mean(&|m| m.spectrum_slope),
        },
        dist,
    ))
}

/// The file of a model directory that records its evaluation figures (the
/// model card's measurements). It is not one of [`crate::nets::model::MODEL_FILES`]:
/// figures about a model do not change what it computes, so recording them
/// leaves the model's digest, and every cached result, as they were.
pub const EVALUATION_FILE: &str = "evaluation.json";

/// Records `report` as section `section` of the model directory's
/// [`EVALUATION_FILE`] (other sections are kept), atomically; returns the
/// file's path.
pub fn record(
    model_dir: &std::path::Path,
    section: &str,
    report: &impl Serialize,
) -> Result<PathBuf> {
    let path = model_dir.join(EVALUATION_FILE);
    let mut all = match std::fs::read(&path) {
        Ok(bytes) => match serde_json::from_slice::<serde_json::Value>(&bytes) {
            Ok(serde_json::Value::Object(m)) => m,
            Ok(_) => return Err(Error::decode(&path, "not a JSON object")),
            Err(e) => return Err(Error::decode(&path, e.to_string())),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => serde_json::Map::new(),
        Err(e) => return Err(Error::io(&path, e)),
    };
    let value = serde_json::to_value(report).map_err(|e| Error::encode(&path, e.to_string()))?;
    all.insert(section.to_string(), value);
    let text = serde_json::to_vec_pretty(&serde_json::Value::Object(all))
        .map_err(|e| Error::encode(&path, e.to_string()))?;
    crate::io::write_atomic(&path, |w| {
        std::io::Write::write_all(w, &text).map_err(|e| Error::io(&path, e))?;
        std::io::Write::write_all(w, b"\n").map_err(|e| Error::io(&path, e))
    })?;
    Ok(path)
}

/// Compares the model's terrains with real patches cut from `reference`.
pub fn evaluate(model: &Model, reference: &[PathBuf], opts: &EvalOptions) -> Result<EvalReport> {
    let card = &model.card;
    let r = card.resolution;
    let ds = dataset::build(
        reference,
        &DatasetOptions {
            cell_size: card.cell_size_m,
            size: r,
            stride: r,
            max_void_fraction: 0.1,
            max_sea_fraction: 0.5,
            min_relief_m: 10.0,
            exclude: vec![],
            progress: Default::default(),
        },
    )?;
    if ds.patches.is_empty() {
        return Err(Error::parameter(
            "the reference tiles give no patch of the model's size with enough relief",
        ));
    }
    let step = ds.patches.len().div_ceil(opts.max_real.max(1));
    let real: Vec<Heightfield> = ds
        .patches
        .iter()
        .step_by(step.max(1))
        .map(|p| {
            let span = p.max_m - p.min_m;
            let data = p
                .values
                .iter()
                .map(|v| p.min_m + (v + 1.0) * 0.5 * span)
                .collect();
            Heightfield::new(r, r, data, card.cell_size_m)
        })
        .collect::<Result<_>>()?;
    let (real_stats, real_dist) = stats(&real, None)?;

    // Samples, each with the range of a real patch in turn, in batches.
    let mut generated = Vec::with_capacity(opts.samples);
    let seeds: Vec<u64> = (0..opts.samples as u64).map(|i| opts.seed + i).collect();
    for chunk in seeds.chunks(16) {
        opts.progress
            .report("samples", generated.len() as u64, seeds.len() as u64);
        let latents = chunk
            .iter()
            .enumerate()
            .map(|(i, &s)| {
                let p = &real[(generated.len() + i) % real.len()];
                let st = p.stats();
                model.sample(s, opts.truncation, (st.min, st.max))
            })
            .collect::<Result<Vec<_>>>()?;
        let refs: Vec<_> = latents.iter().collect();
        generated.extend(model.generate(&refs, Noise::Const)?);
    }
    opts.progress
        .report("samples", generated.len() as u64, seeds.len() as u64);
    let (gen_stats, _) = stats(&generated, Some(&real_dist))?;

    let (refine, objective) = match (opts.refine, opts.refine_mse_only) {
        (0, _) => (Refine::NONE, "none"),
        (n, false) => (Refine::steps(n), "mse+slope+curvature+depression"),
        (n, true) => (Refine::steps(n).mse_only(), "mse"),
    };
    let refine = Refine {
        feature_lr: opts.refine_feature_lr,
        ..refine
    };
    let (encoded, rmse, rmse_raw) = if model.has_encoder() {
        let mut out = Vec::with_capacity(real.len());
        let (mut rmse, mut rmse_raw) = (0.0, 0.0);
        for chunk in real.chunks(16) {
            opts.progress
                .report("encodings", out.len() as u64, real.len() as u64);
            let refs: Vec<&Heightfield> = chunk.iter().collect();
            let latents = model.encode(&refs, refine)?;
            let lrefs: Vec<_> = latents.iter().collect();
            let rec = model.generate(&lrefs, Noise::Const)?;
            for (a, b) in chunk.iter().zip(&rec) {
                let st = a.stats();
                let relief = (st.max - st.min).max(1e-3) as f64;
                let retargeted = match_histogram(b, a)?;
                rmse_raw += rms_difference(a, b) / relief;
                rmse += rms_difference(a, &retargeted) / relief;
                out.push(retargeted);
            }
        }
        opts.progress
            .report("encodings", out.len() as u64, real.len() as u64);
        let (s, _) = stats(&out, Some(&real_dist))?;
        let n = real.len() as f64;
        (Some(s), Some(rmse / n), Some(rmse_raw / n))
    } else {
        (None, None, None)
    };
    let ratio =
        |s: &SetStats| s.breach_volume_m3_per_km2 / real_stats.breach_volume_m3_per_km2.max(1e-9);
    Ok(EvalReport {
        model: card.name.clone(),
        cell_size_m: card.cell_size_m,
        resolution: r,
        reference_tiles: ds.tiles.clone(),
        breach_ratio_generated: ratio(&gen_stats),
        breach_ratio_encoded: encoded.as_ref().map(ratio),
        real: real_stats,
        generated: gen_stats,
        encoded,
        encoder_rmse_of_relief: rmse,
        encoder_rmse_of_relief_raw: rmse_raw,
        encoder_refine_steps: opts.refine,
        encoder_refine_objective: objective,
        encoder_refine_feature_lr: opts
            .refine_feature_lr
            .to_string()
            .parse()
            .unwrap_or(f64::NAN),
        truncation: opts.truncation,
    })
}

/// What the super-resolution and cascade evaluations do.
#[derive(Debug, Clone)]
pub struct SrOptions {
    /// The reduction: real terrain at the (fine) model's cell size is
    /// averaged down by this factor, then super-resolved back (for the
    /// cascade, a multiple of the coarse model's factor).
    pub factor: usize,
    /// The window cut from the centre of each tile, in cells of the model's
    /// size (at most).
    pub window: usize,
    /// The patches' noise seed, as the SuperResolve node's `noise_seed`.
    pub noise_seed: Option<u64>,
    /// The drainage stage's strength, as the node's `drainage`; the terrain
    /// is also scored without the stage.
    pub drainage: f64,
    /// Where to write each tile's hillshades and heightfields
    /// (`TILE-real.png` and `.tif`, `-super-resolved`, `-undrained`,
    /// `-bicubic`), if anywhere.
    pub images: Option<PathBuf>,
    /// Also score the pipeline's output and the real terrain after this
    /// much erosion (the `Erode` node's model), if given.
    pub erode: Option<crate::terrain::erosion::StreamPower>,
    /// Where to report progress (stage `tiles`).
    pub progress: crate::progress::Progress,
}

impl Default for SrOptions {
    fn default() -> Self {
        SrOptions {
            factor: 6,
            window: 384,
            noise_seed: None,
            drainage: crate::pipeline::DRAINAGE,
            images: None,
            erode: None,
            progress: Default::default(),
        }
    }
}

/// One method's terrain against the real one.
#[derive(Debug, Clone, Serialize)]
pub struct SrScores {
    /// RMSE after averaging both down by the factor (the large-scale shape),
    /// in metres.
    pub lowpass_rmse_m: f64,
    /// Earth mover's distance to the real slope histogram, in degrees.
    pub slope_emd_deg: f64,
    /// Wasserstein-1 distance to the real curvatures, in 1/km.
    pub curvature_emd_per_km: f64,
    /// The 99th percentile of the curvature's magnitude, in 1/km.
    pub curvature_p99_per_km: f64,
    pub spectrum_slope: f64,
    pub drainage: Drainage,
    /// Breaching volume over the real terrain's (the real one at least
    /// 1 m³/km², so that a drained real window does not divide by zero).
    pub breaching_ratio: f64,
}

/// One tile's comparison.
#[derive(Debug, Clone, Serialize)]
pub struct SrTile {
    pub tile: String,
    pub cells: usize,
    pub real_spectrum_slope: f64,
    /// The 99th percentile of the real terrain's curvature magnitude, 1/km.
    pub real_curvature_p99_per_km: f64,
    pub real_drainage: Drainage,
    /// The pipeline's output, with the drainage stage.
    pub super_resolved: SrScores,
    /// The same patches without the drainage stage.
    pub undrained: SrScores,
    pub bicubic: SrScores,
    /// The pipeline's output after `SrOptions::erode`, where asked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eroded: Option<SrScores>,
    /// The real terrain after the same erosion, where asked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub real_eroded: Option<SrScores>,
    /// The 99th percentile of the gradient magnitude on the seam cells of the
    /// pipeline's output over that on the same cells of the same patches
    /// stitched with straight cuts (which lie elsewhere), through the same
    /// stages: what being a seam does to a cell's slope, whatever ground the
    /// seam runs over (> 1: the seams are steeper, a step or crease; goal ≤ 1).
    pub seam_contrast_p99: f64,
    /// Its 95 % interval (a bootstrap over 16×16-cell blocks: neighbouring
    /// cells are not independent), for telling a seam from the figure's own
    /// spread.
    pub seam_contrast_p99_interval: [f64; 2],
    /// The same without the drainage stage (for a cascade, its fine stage's).
    pub undrained_seam_contrast_p99: f64,
    /// The 99th percentile of the gradient magnitude on seam cells over that
    /// on the other cells of the super-resolved terrain (this mixes the seams
    /// with the ground they follow: the minimum-error cut prefers where the
    /// patches agree, often valley floors).
    pub seam_gradient_p99_ratio: f64,
    /// The largest gradient on seam cells over the largest elsewhere.
    pub seam_gradient_max_ratio: f64,
    /// The same ratio for the terrain without the drainage stage.
    pub undrained_seam_gradient_p99_ratio: f64,
    /// The same ratio for the real terrain on the same cells: how far from 1
    /// a terrain without seams lies where these seams happen to run (steep
    /// ground under a seam raises it).
    pub real_seam_gradient_p99_ratio: f64,
}

/// One method's figures over all tiles.
#[derive(Debug, Clone, Serialize)]
pub struct SrSummary {
    /// Mean over tiles of this ÷ bicubic low-pass RMSE (goal ≤ 1.2).
    pub lowpass_rmse_ratio: f64,
    /// Mean over tiles of this ÷ bicubic slope EMD (goal ≤ 0.5).
    pub slope_emd_ratio: f64,
    /// Mean over tiles of this ÷ bicubic curvature distance (no goal:
    /// bicubic is too smooth, a generator's notches too sharp; both show
    /// here).
    pub curvature_emd_ratio: f64,
    /// Mean over tiles of the curvature p99 ÷ the real one's (goal 0.8–1.25).
    pub curvature_p99_ratio: f64,
    /// Tiles whose spectrum slope is closer to the real one than bicubic's
    /// (goal: all).
    pub spectrum_closer_tiles: usize,
    /// Breaching volume ÷ real, on the median tile (goal ≤ 1.5) and the
    /// worst (goal ≤ 3).
    pub breaching_ratio_median: f64,
    pub breaching_ratio_max: f64,
    /// Medians over tiles.
    pub depressions_per_km2_median: f64,
    pub area_exponent_median: f64,
    pub edge_reaching_share_median: f64,
}

/// `eval-sr --erode-steps`: the erosion and what it does.
#[derive(Debug, Clone, Serialize)]
pub struct ErodeSummary {
    pub steps: usize,
    pub dt: f64,
    pub k: f64,
    pub m: f64,
    pub n: f64,
    pub diffusion: f64,
    /// The pipeline's output, eroded.
    pub super_resolved: SrSummary,
    /// The real terrain, eroded.
    pub real: SrSummary,
}

/// The evaluation's result: per tile, and over tiles for each method.
#[derive(Debug, Clone, Serialize)]
pub struct SrReport {
    /// The model (for the cascade, "coarse + fine").
    pub model: String,
    /// `super_resolve` or `cascade`.
    pub pipeline: &'static str,
    pub cell_size_m: f64,
    pub factor: usize,
    /// The drainage stage's strength.
    pub drainage: f64,
    pub tiles: Vec<SrTile>,
    /// The pipeline as it ships (with the drainage stage).
    pub super_resolved: SrSummary,
    pub undrained: SrSummary,
    pub bicubic: SrSummary,
    /// The erosion scored (`SrOptions::erode`) and its figures: of the
    /// pipeline's output, and of the real terrain (against itself uneroded).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub erode: Option<ErodeSummary>,
    /// Medians over tiles of the real terrain's figures.
    pub real_depressions_per_km2_median: f64,
    pub real_area_exponent_median: f64,
    pub real_edge_reaching_share_median: f64,
    /// The largest seam contrast (p99) over tiles (goal ≤ 1), with the
    /// drainage stage and without it.
    pub seam_contrast_p99_max: f64,
    pub undrained_seam_contrast_p99_max: f64,
    /// The median tile's seam contrast.
    pub seam_contrast_p99_median: f64,
    /// The largest seam gradient ratio (p99, seam cells over the others).
    pub seam_gradient_p99_ratio_max: f64,
    /// The largest ratio of the real terrain on the same cells.
    pub real_seam_gradient_p99_ratio_max: f64,
}

fn gradients(hf: &Heightfield) -> Vec<f64> {
    let (w, h) = (hf.width(), hf.height());
    let c = hf.cell_size();
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let gx = (hf.get(xr, y) - hf.get(xl, y)) as f64 / ((xr - xl).max(1) as f64 * c);
            let gy = (hf.get(x, yd) - hf.get(x, yu)) as f64 / ((yd - yu).max(1) as f64 * c);
            gx.hypot(gy)
        })
        .collect()
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The paper's super-resolution test: real terrain from each reference tile
/// at the model's cell size is averaged down `factor`×, super-resolved back
/// with the model (enlarge, patches, encode → generate → retarget, stitch,
/// back-project, drainage stage) and, for comparison, without the drainage
/// stage and enlarged bicubically; all are compared with the real terrain.
pub fn evaluate_super_resolution(
    model: &Model,
    reference: &[PathBuf],
    opts: &SrOptions,
) -> Result<SrReport> {
    let f = opts.factor.max(2);
    let pipeline = Options {
        noise: patch_noise_seed(opts.noise_seed),
        drainage: opts.drainage,
        ..Options::default()
    };
    evaluate_pipeline(
        model.card.name.clone(),
        "super_resolve",
        model.card.cell_size_m,
        reference,
        f,
        opts,
        |low| {
            let (sr, probe) = stitched(model, low, &pipeline, &NoCache, true)?;
            let undrained = back_project(sr, low)?;
            let drained = drain(undrained.clone(), low, opts.drainage)?;
            let seams = Seams::of(probe, undrained.clone(), low, opts.drainage)?;
            Ok((drained, undrained, seams))
        },
    )
}

/// The cascade's test: real terrain at the fine model's cell size is
/// averaged down `factor`× (a multiple of coarse ÷ fine), super-resolved at
/// the coarse model's cell size, then at the fine one's, with the drainage
/// stage at both (as the Cascade node) and without it; compared as
/// [`evaluate_super_resolution`].
pub fn evaluate_cascade(
    coarse: &Model,
    fine: &Model,
    reference: &[PathBuf],
    opts: &SrOptions,
) -> Result<SrReport> {
    let ratio = coarse.card.cell_size_m / fine.card.cell_size_m;
    let step = ratio.round() as usize;
    if step < 2 || (ratio - step as f64).abs() > 1e-6 || !opts.factor.is_multiple_of(step) {
        return Err(Error::parameter(format!(
            "the cascade needs a coarse cell size ({} m) a whole multiple (≥ 2) of the fine \
             one ({} m) that divides the reduction ({}×)",
            coarse.card.cell_size_m, fine.card.cell_size_m, opts.factor
        )));
    }
    let pipeline = Options {
        noise: patch_noise_seed(opts.noise_seed),
        ..Options::default()
    };
    evaluate_pipeline(
        format!("{} + {}", coarse.card.name, fine.card.name),
        "cascade",
        fine.card.cell_size_m,
        reference,
        opts.factor,
        opts,
        |low| {
            // As the Cascade node: each stage with its drainage stage; and
            // both without it.
            let stage = |m: &Model, low: &Heightfield, drainage: f64, seams: bool| {
                let (sr, s) = stitched(m, low, &pipeline, &NoCache, seams)?;
                let undrained = back_project(sr, low)?;
                let drained = drain(undrained.clone(), low, drainage)?;
                Ok::<_, Error>((drained, undrained, s))
            };
            let (structure, _, _) = stage(coarse, low, opts.drainage, false)?;
            let (drained, fine_undrained, probe) = stage(fine, &structure, opts.drainage, true)?;
            let seams = Seams::of(probe, fine_undrained, &structure, opts.drainage)?;
            let (structure, _, _) = stage(coarse, low, 0.0, false)?;
            let (undrained, _, _) = stage(fine, &structure, 0.0, false)?;
            Ok((drained, undrained, seams))
        },
    )
}

/// A pipeline's seam cells and the control: the same patches stitched with
/// straight cuts, back-projected onto the same input, with and without the
/// drainage stage (see [`SrTile::seam_contrast_p99`]).
struct Seams {
    cells: Vec<bool>,
    control: Heightfield,
    /// The stage's output without its drainage stage (for a cascade, the
    /// fine stage's on the drained coarse one), and the control's.
    undrained: Heightfield,
    undrained_control: Heightfield,
    control_cells: Vec<bool>,
}

impl Seams {
    fn of(
        probe: Option<SeamProbe>,
        undrained: Heightfield,
        low: &Heightfield,
        drainage: f64,
    ) -> Result<Seams> {
        let p = probe.ok_or_else(|| Error::parameter("the stitch recorded no seams"))?;
        let undrained_control = back_project(p.control, low)?;
        Ok(Seams {
            cells: p.seams,
            undrained,
            control: drain(undrained_control.clone(), low, drainage)?,
            undrained_control,
            control_cells: p.control_seams,
        })
    }
}

/// The seam contrast of [`SrTile::seam_contrast_p99`] from the gradients of
/// the pipeline's output and of the control (`width` cells a row), on the
/// seam cells that are not the control's, with its 95 % interval from a
/// block bootstrap (deterministic: a fixed seed).
fn seam_contrast(
    grad: &[f64],
    control: &[f64],
    seams: &[bool],
    control_seams: &[bool],
    width: usize,
) -> (f64, [f64; 2]) {
    const BLOCK: usize = 16;
    const RESAMPLES: usize = 200;
    let bw = width.div_ceil(BLOCK).max(1);
    let mut blocks: std::collections::BTreeMap<usize, Vec<(f64, f64)>> = Default::default();
    for (i, ((&a, &b), (&s, &c))) in grad
        .iter()
        .zip(control)
        .zip(seams.iter().zip(control_seams))
        .enumerate()
    {
        if s && !c {
            let (x, y) = (i % width.max(1), i / width.max(1));
            blocks
                .entry((y / BLOCK) * bw + x / BLOCK)
                .or_default()
                .push((a, b));
        }
    }
    let blocks: Vec<Vec<(f64, f64)>> = blocks.into_values().collect();
    let p99 = |v: &mut Vec<f64>| {
        if v.is_empty() {
            return 0.0;
        }
        let k = ((v.len() - 1) as f64 * 0.99).round() as usize;
        *v.select_nth_unstable_by(k, f64::total_cmp).1
    };
    let of = |pick: &mut dyn FnMut() -> Option<usize>| {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        while let Some(k) = pick() {
            for &(u, v) in &blocks[k] {
                a.push(u);
                b.push(v);
            }
        }
        let d = p99(&mut b);
        if d > 0.0 { p99(&mut a) / d } else { 0.0 }
    };
    let mut all = 0..blocks.len();
    let point = of(&mut || all.next());
    if blocks.is_empty() {
        return (point, [point, point]);
    }
    let mut rng = crate::nets::rng::SplitMix64::new(0x5ea3, 0);
    let mut draws: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            let mut left = blocks.len();
            of(&mut || {
                (left > 0).then(|| {
                    left -= 1;
                    (rng.next_u64() % blocks.len() as u64) as usize
                })
            })
        })
        .collect();
    draws.sort_by(f64::total_cmp);
    let at = |q: f64| draws[((RESAMPLES - 1) as f64 * q).round() as usize];
    (point, [at(0.025), at(0.975)])
}

fn median(v: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = v.collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let k = v.len() / 2;
    if v.len() % 2 == 1 {
        v[k]
    } else {
        (v[k - 1] + v[k]) / 2.0
    }
}

/// Scores `run` (a reduced window → the pipeline's output, the output
/// without the drainage stage, and the seam cells) on every tile.
fn evaluate_pipeline(
    model: String,
    pipeline: &'static str,
    cell_size_m: f64,
    reference: &[PathBuf],
    f: usize,
    opts: &SrOptions,
    run: impl Fn(&Heightfield) -> Result<(Heightfield, Heightfield, Seams)>,
) -> Result<SrReport> {
    use crate::terrain::drainage::drainage;
    use crate::terrain::{resample_to_size, to_square_cells};
    let mut tiles = Vec::new();
    for (done, path) in reference.iter().enumerate() {
        opts.progress
            .report("tiles", done as u64, reference.len() as u64);
        let mut hf = crate::io::read(path)?;
        crate::terrain::fill_voids(&mut hf)?;
        let sq = to_square_cells(&hf, Some(cell_size_m))?;
        let n = (opts.window.min(sq.width()).min(sq.height()) / f) * f;
        if n < f * 4 {
            return Err(Error::parameter(format!(
                "{}: too small for a {f}× reduction at {cell_size_m} m",
                path.display(),
            )));
        }
        let real = sq.crop((sq.width() - n) / 2, (sq.height() - n) / 2, n, n)?;
        let low = resample_to_size(&real, n / f, n / f)?;
        let (sr, undrained, seams) = run(&low)?;
        let bicubic = resample_to_size(&low, n, n)?;
        let eroded = match &opts.erode {
            Some(p) => Some((
                crate::terrain::erosion::erode(&sr, p, None)?.height,
                crate::terrain::erosion::erode(&real, p, None)?.height,
            )),
            None => None,
        };
        let real_dist = Distributions::of(std::slice::from_ref(&real));
        let real_drainage = drainage(&real);
        let score = |x: &Heightfield| -> Result<SrScores> {
            let down = resample_to_size(x, n / f, n / f)?;
            let dist = Distributions::of(std::slice::from_ref(x));
            let d = drainage(x);
            Ok(SrScores {
                lowpass_rmse_m: rms_difference(&down, &low),
                slope_emd_deg: emd(&dist.slope_hist, &real_dist.slope_hist),
                curvature_emd_per_km: wasserstein(&dist.curvatures, &real_dist.curvatures),
                curvature_p99_per_km: dist.curvature_p99(),
                spectrum_slope: crate::terrain::metrics::spectrum_slope(x)?,
                breaching_ratio: d.breaching_m3_per_km2
                    / real_drainage.breaching_m3_per_km2.max(1.0),
                drainage: d,
            })
        };
        if let Some(dir) = &opts.images {
            let stem = path
                .file_stem()
                .map_or_else(|| "tile".into(), |s| s.to_string_lossy().into_owned());
            let mut images = vec![
                ("real", &real),
                ("super-resolved", &sr),
                ("undrained", &undrained),
                ("bicubic", &bicubic),
            ];
            if let Some((e, re)) = &eroded {
                images.push(("eroded", e));
                images.push(("real-eroded", re));
            }
            for (name, x) in images {
                crate::io::preview::write(x, &dir.join(format!("{stem}-{name}.png")), None)?;
                crate::io::write(
                    x,
                    &dir.join(format!("{stem}-{name}.tif")),
                    &crate::io::WriteOptions::default(),
                )?;
            }
            // The seam cells (1) and the rest (0), on the same grid.
            let mask: Vec<f32> = seams
                .cells
                .iter()
                .map(|&s| f32::from(u8::from(s)))
                .collect();
            let mask =
                Heightfield::new(n, n, mask, real.cell_size())?.with_georef(real.georef().cloned());
            crate::io::write(
                &mask,
                &dir.join(format!("{stem}-seams.tif")),
                &crate::io::WriteOptions::default(),
            )?;
        }
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        let split = |x: &Heightfield| {
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for (v, &s) in gradients(x).iter().zip(&seams.cells) {
                if s { on.push(*v) } else { off.push(*v) }
            }
            (on, off)
        };
        let (on, off) = split(&sr);
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        let (max_on, max_off) = (max(&on), max(&off));
        let (u_on, u_off) = split(&undrained);
        let (r_on, r_off) = split(&real);
        let contrast = |x: &Heightfield, control: &Heightfield| {
            seam_contrast(
                &gradients(x),
                &gradients(control),
                &seams.cells,
                &seams.control_cells,
                n,
            )
        };
        let (drained_contrast, undrained_contrast) = (
            contrast(&sr, &seams.control),
            contrast(&seams.undrained, &seams.undrained_control),
        );
        tiles.push(SrTile {
            tile: path.file_name().map_or_else(
                || path.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
            cells: n,
            real_spectrum_slope: crate::terrain::metrics::spectrum_slope(&real)?,
            real_curvature_p99_per_km: real_dist.curvature_p99(),
            real_drainage,
            super_resolved: score(&sr)?,
            undrained: score(&undrained)?,
            bicubic: score(&bicubic)?,
            eroded: eroded.as_ref().map(|(e, _)| score(e)).transpose()?,
            real_eroded: eroded.as_ref().map(|(_, re)| score(re)).transpose()?,
            seam_contrast_p99: drained_contrast.0,
            seam_contrast_p99_interval: drained_contrast.1,
            undrained_seam_contrast_p99: undrained_contrast.0,
            seam_gradient_max_ratio: ratio(max_on, max_off),
            seam_gradient_p99_ratio: ratio(percentile(on, 0.99), percentile(off, 0.99)),
            undrained_seam_gradient_p99_ratio: ratio(
                percentile(u_on, 0.99),
                percentile(u_off, 0.99),
            ),
            real_seam_gradient_p99_ratio: ratio(percentile(r_on, 0.99), percentile(r_off, 0.99)),
        });
    }
    opts.progress
        .report("tiles", reference.len() as u64, reference.len() as u64);
    if tiles.is_empty() {
        return Err(Error::parameter("no reference tiles"));
    }
    let summary = |pick: &dyn Fn(&SrTile) -> &SrScores| {
        let n = tiles.len() as f64;
        let mean = |f: &dyn Fn(&SrTile) -> f64| tiles.iter().map(f).sum::<f64>() / n;
        let med = |f: &dyn Fn(&SrScores) -> f64| median(tiles.iter().map(|t| f(pick(t))));
        SrSummary {
            lowpass_rmse_ratio: mean(&|t| {
                pick(t).lowpass_rmse_m / t.bicubic.lowpass_rmse_m.max(1e-9)
            }),
            slope_emd_ratio: mean(&|t| pick(t).slope_emd_deg / t.bicubic.slope_emd_deg.max(1e-9)),
            curvature_emd_ratio: mean(&|t| {
                pick(t).curvature_emd_per_km / t.bicubic.curvature_emd_per_km.max(1e-9)
            }),
            curvature_p99_ratio: mean(&|t| {
                pick(t).curvature_p99_per_km / t.real_curvature_p99_per_km.max(1e-9)
            }),
            spectrum_closer_tiles: tiles
                .iter()
                .filter(|t| {
                    (pick(t).spectrum_slope - t.real_spectrum_slope).abs()
                        < (t.bicubic.spectrum_slope - t.real_spectrum_slope).abs()
                })
                .count(),
            breaching_ratio_median: med(&|s| s.breaching_ratio),
            breaching_ratio_max: tiles
                .iter()
                .map(|t| pick(t).breaching_ratio)
                .fold(0.0, f64::max),
            depressions_per_km2_median: med(&|s| s.drainage.depressions_per_km2),
            area_exponent_median: med(&|s| s.drainage.area_exponent),
            edge_reaching_share_median: med(&|s| s.drainage.edge_reaching_share),
        }
    };
    let real_med = |f: &dyn Fn(&Drainage) -> f64| median(tiles.iter().map(|t| f(&t.real_drainage)));
    Ok(SrReport {
        model,
        pipeline,
        cell_size_m,
        factor: f,
        drainage: opts.drainage,
        super_resolved: summary(&|t| &t.super_resolved),
        undrained: summary(&|t| &t.undrained),
        bicubic: summary(&|t| &t.bicubic),
        // Every tile has both scores when the erosion was asked for (the
        // fallbacks are never taken).
        erode: opts.erode.map(|p| ErodeSummary {
            steps: p.steps,
            dt: p.dt,
            k: p.k,
            m: p.m,
            n: p.n,
            diffusion: p.diffusion,
            super_resolved: summary(&|t| t.eroded.as_ref().unwrap_or(&t.super_resolved)),
            real: summary(&|t| t.real_eroded.as_ref().unwrap_or(&t.super_resolved)),
        }),
        real_depressions_per_km2_median: real_med(&|d| d.depressions_per_km2),
        real_area_exponent_median: real_med(&|d| d.area_exponent),
        real_edge_reaching_share_median: real_med(&|d| d.edge_reaching_share),
        seam_contrast_p99_max: tiles
            .iter()
            .map(|t| t.seam_contrast_p99)
            .fold(0.0, f64::max),
        seam_contrast_p99_median: median(tiles.iter().map(|t| t.seam_contrast_p99)),
        undrained_seam_contrast_p99_max: tiles
            .iter()
            .map(|t| t.undrained_seam_contrast_p99)
            .fold(0.0, f64::max),
        seam_gradient_p99_ratio_max: tiles
            .iter()
            .map(|t| t.seam_gradient_p99_ratio)
            .fold(0.0, f64::max),
        real_seam_gradient_p99_ratio_max: tiles
            .iter()
            .map(|t| t.real_seam_gradient_p99_ratio)
            .fold(0.0, f64::max),
        tiles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seam_contrast_is_one_on_unchanged_cells_and_sees_steepened_seams() {
        let n = 128;
        // Gradients varying over the grid; seams along every 32nd column and
        // row, the control's along others.
        let grad: Vec<f64> = (0..n * n)
            .map(|i| 1.0 + ((i % n) as f64 * 0.37).sin().abs() * 3.0 + (i / n) as f64 * 0.01)
            .collect();
        let seams: Vec<bool> = (0..n * n)
            .map(|i| (i % n) % 32 == 5 || (i / n) % 32 == 5)
            .collect();
        let control_seams: Vec<bool> = (0..n * n)
            .map(|i| (i % n) % 32 == 20 || (i / n) % 32 == 20)
            .collect();
        let (same, [lo, hi]) = seam_contrast(&grad, &grad, &seams, &control_seams, n);
        assert_eq!((same, lo, hi), (1.0, 1.0, 1.0));
        // The pipeline's seams 20 % steeper than the same cells in the control.
        let steep: Vec<f64> = grad
            .iter()
            .zip(&seams)
            .map(|(&g, &s)| if s { g * 1.2 } else { g })
            .collect();
        let (c, [lo, hi]) = seam_contrast(&steep, &grad, &seams, &control_seams, n);
        assert!((c - 1.2).abs() < 1e-9, "{c}");
        assert!(lo > 1.1 && hi < 1.3 && lo <= c && c <= hi, "{lo}–{hi}");
        // Only the control's seams changed: not the pipeline's.
        let elsewhere: Vec<f64> = grad
            .iter()
            .zip(&control_seams)
            .map(|(&g, &s)| if s { g * 3.0 } else { g })
            .collect();
        assert_eq!(
            seam_contrast(&elsewhere, &grad, &seams, &control_seams, n).0,
            1.0
        );
    }

    #[test]
    fn emd_is_the_shift_between_histograms() {
        let mut a = vec![0.0; 90];
        let mut b = vec![0.0; 90];
        a[10] = 1.0;
        b[13] = 1.0;
        assert!((emd(&a, &b) - 3.0).abs() < 1e-12);
        assert_eq!(emd(&a, &a), 0.0);
        let h = histogram(&[0.5, 1.5, 1.7, 95.0]);
        assert_eq!((h[0], h[1], h[89]), (0.25, 0.5, 0.25));
    }

    #[test]
    fn wasserstein_is_the_shift_between_samples_of_any_sizes() {
        let a: Vec<f64> = (0..500).map(|i| i as f64 / 10.0).collect();
        let b: Vec<f64> = (0..2000).map(|i| i as f64 / 40.0 + 3.0).collect();
        // b is a's distribution, finer and shifted by 3.
        assert!(
            (wasserstein(&a, &b) - 3.0).abs() < 0.05,
            "{}",
            wasserstein(&a, &b)
        );
        assert_eq!(wasserstein(&a, &a), 0.0);
        // Symmetric, and a spread-out copy is farther than the original.
        assert_eq!(wasserstein(&a, &b), wasserstein(&b, &a));
        let wide: Vec<f64> = a.iter().map(|v| 2.0 * v - 25.0).collect();
        assert!(wasserstein(&a, &wide) > 5.0);
    }
}
