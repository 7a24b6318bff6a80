//! The commands on heightfield files: `info`, `convert`, `preview`, `metrics`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::ValueEnum;
use styledem::heightfield::Heightfield;
use styledem::io::{self, Compression, Format, SampleType, WriteOptions};
use styledem::terrain;

use super::{StatedArgs, Usage, finite, info};

#[derive(clap::Args)]
pub struct InfoArgs {
    /// A heightfield file (.tif, .hgt, .asc, .png, .r16, .raw).
    pub file: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub stated: StatedArgs,
}

#[derive(clap::Args)]
pub struct ConvertArgs {
    /// Input heightfield.
    pub input: PathBuf,
    /// Output heightfield (.tif, .hgt, .asc, .png, .r16, .raw).
    pub output: PathBuf,
    /// Resample to square cells of this many metres (bicubic when
    /// enlarging, area-averaging when shrinking).
    #[arg(long, value_name = "M")]
    pub cell_size: Option<f64>,
    /// Resample a geographic grid to square metric cells at its own
    /// north–south cell size.
    #[arg(long, conflicts_with = "cell_size")]
    pub square: bool,
    /// Fill voids (membrane inpainting) before writing.
    #[arg(long)]
    pub fill_voids: bool,
    /// GeoTIFF sample type.
    #[arg(long = "type", value_enum, default_value_t = TypeArg::Float32)]
    pub sample_type: TypeArg,
    /// GeoTIFF compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::Deflate)]
    pub compression: CompressionArg,
    /// Write a Cloud-Optimized GeoTIFF (512² tiles, averaged overviews,
    /// IFDs first, as GDAL's COG driver).
    #[arg(long)]
    pub cog: bool,
    /// Also write a hillshade preview PNG.
    #[arg(long, value_name = "PNG")]
    pub preview: Option<PathBuf>,
    #[command(flatten)]
    pub stated: StatedArgs,
}

#[derive(clap::Args)]
pub struct PreviewArgs {
    /// Input heightfield.
    pub input: PathBuf,
    /// Output PNG.
    pub output: PathBuf,
    /// Shrink so that neither side exceeds this many pixels.
    #[arg(long, value_name = "PIXELS")]
    pub max_size: Option<usize>,
    #[command(flatten)]
    pub stated: StatedArgs,
}

#[derive(clap::Args)]
pub struct MetricsArgs {
    /// A heightfield file.
    pub file: PathBuf,
    /// Fill voids first (otherwise voids are outlets).
    #[arg(long)]
    pub fill_voids: bool,
    #[command(flatten)]
    pub stated: StatedArgs,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum TypeArg {
    Float32,
    Int16,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum CompressionArg {
    Deflate,
    Lzw,
    None,
}

pub fn info(a: InfoArgs) -> anyhow::Result<ExitCode> {
    let InfoArgs { file, json, stated } = a;
    show(&file, json, &stated.stated()).map(|_| ExitCode::SUCCESS)
}

pub fn convert(a: ConvertArgs) -> anyhow::Result<ExitCode> {
    let ConvertArgs {
        input,
        output,
        cell_size,
        square,
        fill_voids,
        sample_type,
        compression,
        cog,
        preview,
        stated,
    } = a;
    // Refuse an unknown output format before reading anything.
    let format = Format::from_path(&output)?;
    if cog && format != Format::GeoTiff {
        return Err(Usage(format!(
            "{}: --cog writes a GeoTIFF: give a .tif output",
            output.display()
        ))
        .into());
    }
    let mut hf = io::read_with(&input, &stated.stated())?;
    if fill_voids {
        let n = terrain::fill_voids(&mut hf)?;
        if n > 0 {
            info!("filled {n} void cells");
        }
    }
    if let Some(c) = cell_size {
        hf = terrain::resample_to_cell_size(&hf, c)?;
    } else if square {
        hf = terrain::to_square_cells(&hf, None)?;
    }
    let options = WriteOptions {
        sample_type: match sample_type {
            TypeArg::Float32 => SampleType::Float32,
            TypeArg::Int16 => SampleType::Int16,
        },
        compression: match compression {
            CompressionArg::Deflate => Compression::Deflate,
            CompressionArg::Lzw => Compression::Lzw,
            CompressionArg::None => Compression::None,
        },
        cog,
        ..Default::default()
    };
    io::write(&hf, &output, &options)?;
    if let Some(p) = preview {
        io::preview::write(&hf, &p, None)?;
    }
    Ok(ExitCode::SUCCESS)
}

pub fn preview(a: PreviewArgs) -> anyhow::Result<ExitCode> {
    let PreviewArgs {
        input,
        output,
        max_size,
        stated,
    } = a;
    let hf = io::read_with(&input, &stated.stated())?;
    io::preview::write(&hf, &output, max_size)?;
    Ok(ExitCode::SUCCESS)
}

pub fn metrics(a: MetricsArgs) -> anyhow::Result<ExitCode> {
    let MetricsArgs {
        file,
        fill_voids,
        stated,
    } = a;
    let mut hf = io::read_with(&file, &stated.stated())?;
    if fill_voids {
        terrain::fill_voids(&mut hf)?;
    }
    let m = terrain::metrics::metrics(&hf)?;
    println!("{}", serde_json::to_string_pretty(&m)?);
    Ok(ExitCode::SUCCESS)
}

fn show(file: &std::path::Path, json: bool, stated: &io::sidecar::Stated) -> anyhow::Result<()> {
    let format = Format::from_path(file)?;
    let hf = io::read_with(file, stated)?;
    let s = hf.stats();
    let (dx, dy) = hf.ground_cell_size();
    let georef = hf.georef();
    if json {
        let v = serde_json::json!({
            "file": file.display().to_string(),
            "format": format!("{format:?}"),
            "width": hf.width(),
            "height": hf.height(),
            "cell_size_m": hf.cell_size(),
            "ground_cell_size_m": [dx, dy],
            "square_cells": hf.has_square_cells(),
            "epsg": georef.and_then(|g| g.crs).and_then(|c| c.epsg),
            "geographic": georef.is_some_and(|g| g.is_geographic()),
            "geotransform": georef.map(|g| g.transform),
            "pixel_is_point": georef.is_some_and(|g| g.pixel_is_point),
            "min_m": finite(s.min as f64),
            "max_m": finite(s.max as f64),
            "mean_m": finite(s.mean),
            "voids": s.voids,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("file        {}", file.display());
    println!("format      {format:?}");
    println!("size        {} × {} cells", hf.width(), hf.height());
    print_cells(&hf, dx, dy);
    match georef {
        Some(g) => {
            let crs = match g.crs {
                Some(c) => format!(
                    "{} ({})",
                    c.epsg
                        .map_or("user-defined".to_string(), |e| format!("EPSG:{e}")),
                    if c.geographic {
                        "geographic"
                    } else {
                        "projected"
                    }
                ),
                None => "unknown".to_string(),
            };
            println!("crs         {crs}");
            let t = g.transform;
            println!(
                "transform   [{}, {}, {}, {}, {}, {}]{}",
                t[0],
                t[1],
                t[2],
                t[3],
                t[4],
                t[5],
                if g.pixel_is_point {
                    " (PixelIsPoint)"
                } else {
                    ""
                }
            );
        }
        None => println!("crs         none (not georeferenced)"),
    }
    if s.valid > 0 {
        println!(
            "elevation   min {:.2} m, max {:.2} m, mean {:.2} m",
            s.min, s.max, s.mean
        );
    } else {
        println!("elevation   every cell is void");
    }
    println!(
        "voids       {} cells ({:.3} %)",
        s.voids,
        100.0 * s.voids as f64 / hf.len() as f64
    );
    Ok(())
}

fn print_cells(hf: &Heightfield, dx: f64, dy: f64) {
    if hf.has_square_cells() {
        println!("cell size   {:.3} m", dx);
    } else {
        println!(
            "cell size   {dx:.3} m east–west × {dy:.3} m north–south (not square: \
             convert --square or --cell-size M makes square metric cells)"
        );
    }
}
