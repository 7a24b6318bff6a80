//! Writes an 8192² float32 GeoTIFF made from a real tile by bicubic
//! enlargement: `cargo run --release --example make_big -- TILE OUT.tif`.
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    anyhow::ensure!(args.len() == 2, "usage: make_big TILE OUT.tif");
    let hf = styledem::io::read(&args[0])?;
    let big = styledem::terrain::resample_to_size(&hf, 8192, 8192)?;
    let opts = styledem::io::WriteOptions {
        compression: styledem::io::Compression::None,
        ..Default::default()
    };
    styledem::io::write(&big, &args[1], &opts)?;
    Ok(())
}
