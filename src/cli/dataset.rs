//! `dataset`: training patches cut from real DEM tiles.

use std::path::PathBuf;
use std::process::ExitCode;

use super::with_progress;

#[derive(clap::Args)]
pub struct DatasetArgs {
    /// Square cell size of the patches, in metres.
    #[arg(long, value_name = "M")]
    cell_size: f64,
    /// Patch size in cells (the model's resolution).
    #[arg(long, value_name = "N")]
    size: usize,
    /// Distance between patch origins in cells (default: the patch size).
    #[arg(long, value_name = "N")]
    stride: Option<usize>,
    /// Output safetensors file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Tiles to leave out entirely (comma-separated names, e.g. N36W114,N28E083).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    exclude: Vec<String>,
    /// Drop patches with more void cells than this share.
    #[arg(long, default_value_t = 0.05)]
    max_void: f64,
    /// Drop patches with more sea (|h| ≤ 0.5 m) than this share.
    #[arg(long, default_value_t = 0.5)]
    max_sea: f64,
    /// Drop patches whose relief is below this many metres.
    #[arg(long, default_value_t = 10.0)]
    min_relief: f32,
    /// Store values as float32 instead of float16.
    #[arg(long)]
    f32: bool,
    /// Input tiles (GeoTIFF or .hgt).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
}

pub fn dataset(a: DatasetArgs) -> anyhow::Result<ExitCode> {
    let options = styledem::dataset::DatasetOptions {
        cell_size: a.cell_size,
        size: a.size,
        stride: a.stride.unwrap_or(a.size),
        max_void_fraction: a.max_void,
        max_sea_fraction: a.max_sea,
        min_relief_m: a.min_relief,
        exclude: a.exclude,
        progress: Default::default(),
    };
    let t = std::time::Instant::now();
    let ds = with_progress("dataset", |progress| {
        let options = styledem::dataset::DatasetOptions {
            progress,
            ..options
        };
        styledem::dataset::build(&a.inputs, &options)
    })?;
    styledem::dataset::write(&ds, &a.out, a.f32)?;
    let c = &ds.counts;
    eprintln!(
        "{}: {} patches of {}² at {} m from {} tiles in {:.1} s (dropped: {} void, {} sea, {} flat); per relief class {:?}",
        a.out.display(),
        c.kept,
        a.size,
        a.cell_size,
        ds.tiles.len(),
        t.elapsed().as_secs_f64(),
        c.void,
        c.sea,
        c.flat,
        c.per_class
    );
    Ok(ExitCode::SUCCESS)
}
