//! The realism evaluations: `eval`, `eval-sr`, `eval-cascade`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::{with_progress, write_json};

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A model directory (card.ron, generator.safetensors, encoder.safetensors).
    #[arg(long)]
    pub model: PathBuf,
    /// Reference DEM tiles (typically the held-out ones).
    #[arg(long, num_args = 1.., required = true)]
    pub reference: Vec<PathBuf>,
    /// Generated samples (seeds SEED..SEED+N).
    #[arg(long, default_value_t = 64)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Truncation ψ of the samples (1 = none).
    #[arg(long, default_value_t = 1.0)]
    pub truncation: f32,
    /// At most this many real patches.
    #[arg(long, default_value_t = 64)]
    pub max_real: usize,
    /// Refine each encoded latent with N Adam steps through the generator
    /// (as Encode's `refine: N`); 0 measures the encoder alone.
    #[arg(long, default_value_t = 0)]
    pub refine: usize,
    /// Refine by the squared error alone, without Encode's slope,
    /// curvature and depression terms (recorded as realism_refineN_mse).
    #[arg(long)]
    pub refine_mse_only: bool,
    /// The refinement's learning rate for the encoder's feature
    /// correction, in units of its own RMS (Encode's: 0.05; 0 holds it
    /// as encoded and refines W+ alone). Other than Encode's, recorded
    /// as realism_refineN_featureX.
    #[arg(long, default_value_t = styledem::nets::Refine::DEFAULT_FEATURE_LR)]
    pub refine_feature_lr: f32,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also record the figures in the model directory's evaluation.json
    /// (the model card's measurements).
    #[arg(long)]
    pub record: bool,
}

#[derive(clap::Args)]
pub struct EvalSrArgs {
    /// A model directory.
    #[arg(long)]
    pub model: PathBuf,
    /// The reduction.
    #[arg(long, default_value_t = 6)]
    pub factor: usize,
    /// The window cut from each tile's centre, in model cells (at most).
    #[arg(long, default_value_t = 384)]
    pub window: usize,
    #[command(flatten)]
    pub eval: PipelineEvalArgs,
}

#[derive(clap::Args)]
pub struct EvalCascadeArgs {
    /// The coarse model directory.
    #[arg(long)]
    pub coarse: PathBuf,
    /// The fine model directory (the figures are recorded in its
    /// evaluation.json).
    #[arg(long)]
    pub fine: PathBuf,
    /// The reduction, a multiple of coarse ÷ fine cell size.
    #[arg(long, default_value_t = 36)]
    pub factor: usize,
    /// The window cut from each tile's centre, in fine cells (at most).
    #[arg(long, default_value_t = 720)]
    pub window: usize,
    #[command(flatten)]
    pub eval: PipelineEvalArgs,
}

pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let EvalArgs {
        model,
        reference,
        samples,
        seed,
        truncation,
        max_real,
        refine,
        refine_mse_only,
        refine_feature_lr,
        json,
        record,
    } = a;
    let m = styledem::nets::Model::load(&model)?;
    let r = with_progress("eval", |progress| {
        let opts = styledem::realism::EvalOptions {
            samples,
            seed,
            truncation,
            max_real,
            refine,
            refine_mse_only,
            refine_feature_lr,
            progress,
        };
        styledem::realism::evaluate(&m, &reference, &opts)
    });
    let r = r?;
    print!("{r}");
    if let Some(path) = json {
        write_json(&path, &r)?;
    }
    if record {
        // The refined reconstructions are recorded beside the
        // encoder's own, not over them.
        let mut section = match (refine, refine_mse_only) {
            (0, _) => "realism".to_string(),
            (n, false) => format!("realism_refine{n}"),
            (n, true) => format!("realism_refine{n}_mse"),
        };
        if refine > 0 && refine_feature_lr != styledem::nets::Refine::DEFAULT_FEATURE_LR {
            section.push_str(&format!("_feature{refine_feature_lr}"));
        }
        let at = styledem::realism::record(&model, &section, &r)?;
        println!("recorded in {}", at.display());
    }
    Ok(ExitCode::SUCCESS)
}

pub fn eval_sr(a: EvalSrArgs) -> anyhow::Result<ExitCode> {
    let EvalSrArgs {
        model,
        factor,
        window,
        eval,
    } = a;
    let m = styledem::nets::Model::load(&model)?;
    let opts = eval.options(factor, window)?;
    let r = with_progress("eval-sr", |progress| {
        let opts = styledem::realism::SrOptions { progress, ..opts };
        styledem::realism::evaluate_super_resolution(&m, &eval.reference, &opts)
    });
    eval.report(&r?, &model, "super_resolution")
}

pub fn eval_cascade(a: EvalCascadeArgs) -> anyhow::Result<ExitCode> {
    let EvalCascadeArgs {
        coarse,
        fine,
        factor,
        window,
        eval,
    } = a;
    let c = styledem::nets::Model::load(&coarse)?;
    let f = styledem::nets::Model::load(&fine)?;
    let opts = eval.options(factor, window)?;
    let r = with_progress("eval-cascade", |progress| {
        let opts = styledem::realism::SrOptions { progress, ..opts };
        styledem::realism::evaluate_cascade(&c, &f, &eval.reference, &opts)
    });
    eval.report(&r?, &fine, "cascade")
}

/// What `eval-sr` and `eval-cascade` share: the reference tiles, the
/// pipeline's options and what to do with the report.
#[derive(clap::Args, Debug)]
pub struct PipelineEvalArgs {
    /// Reference DEM tiles (typically the held-out ones).
    #[arg(long, num_args = 1.., required = true)]
    reference: Vec<PathBuf>,
    /// The patches' noise seed (as the node's `noise_seed`; default 0).
    #[arg(long)]
    noise_seed: Option<u64>,
    /// The drainage stage's strength (as the node's `drainage`); the terrain
    /// is also scored without the stage.
    #[arg(long, default_value_t = styledem::pipeline::DRAINAGE)]
    drainage: f64,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write each tile's hillshades and heightfields (real, the pipeline's,
    /// undrained, bicubic; PNG and GeoTIFF) into this directory.
    #[arg(long)]
    images: Option<PathBuf>,
    /// Also record the figures in the (fine) model directory's
    /// evaluation.json (the model card's measurements).
    #[arg(long)]
    record: bool,
    /// Also score the output and the real terrain after STEPS steps of the
    /// Erode node (its default parameters otherwise).
    #[arg(long, value_name = "STEPS")]
    erode_steps: Option<usize>,
    /// With --erode-steps: the erodibility K (the node's `k`).
    #[arg(long, value_name = "K", requires = "erode_steps")]
    erode_k: Option<f64>,
    /// With --erode-steps: the hillslope diffusivity, m²/yr (the node's
    /// `diffusion`).
    #[arg(long, value_name = "D", requires = "erode_steps")]
    erode_diffusion: Option<f64>,
}

impl PipelineEvalArgs {
    /// The evaluation's options (creating the images' directory).
    fn options(
        &self,
        factor: usize,
        window: usize,
    ) -> anyhow::Result<styledem::realism::SrOptions> {
        if let Some(dir) = &self.images {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        Ok(styledem::realism::SrOptions {
            factor,
            window,
            noise_seed: self.noise_seed,
            drainage: self.drainage,
            images: self.images.clone(),
            erode: self.erode_steps.map(|steps| {
                let mut p = styledem::nodes::erode::default_stream_power(steps);
                p.k = self.erode_k.unwrap_or(p.k);
                p.diffusion = self.erode_diffusion.unwrap_or(p.diffusion);
                p
            }),
            progress: Default::default(),
        })
    }

    /// Prints `r`, writes it as JSON where asked, and records it as
    /// `section` of `model`'s evaluation.json where asked.
    fn report(
        &self,
        r: &styledem::realism::SrReport,
        model: &std::path::Path,
        section: &str,
    ) -> anyhow::Result<ExitCode> {
        print!("{r}");
        if let Some(path) = &self.json {
            write_json(path, r)?;
        }
        if self.record {
            let at = styledem::realism::record(model, section, r)?;
            println!("recorded in {}", at.display());
        }
        Ok(ExitCode::SUCCESS)
    }
}
