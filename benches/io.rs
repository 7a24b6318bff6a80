//! I/O benchmark against GDAL, measured in the same run on the same files.
//!
//! `cargo bench --bench io` times whole commands, process start to exit, each
//! the median of several runs: `styledem info` against `gdalinfo -stats` (both
//! read every cell and compute statistics) and `styledem convert` against
//! `gdal_translate` with the same output type and compression. Inputs: a real
//! 1201² SRTM tile from `../shared/dem` and an 8192² float32 GeoTIFF made from
//! it by bicubic enlargement. Prints a table; ratios below 1 mean we are faster.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use styledem::io::{self, Compression, SampleType, WriteOptions};
use styledem::terrain::resample_to_size;

const RUNS: usize = 7;

fn median_ms(mut cmd: impl FnMut() -> Command, runs: usize) -> f64 {
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let mut c = cmd();
            let t = Instant::now();
            let out = c.output().expect("command runs");
            let ms = t.elapsed().as_secs_f64() * 1e3;
            assert!(
                out.status.success(),
                "{c:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            ms
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn ours(args: &[&str], files: &[&Path]) -> impl FnMut() -> Command + use<> {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let files: Vec<PathBuf> = files.iter().map(|p| p.to_path_buf()).collect();
    move || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_styledem"));
        c.args(&args[..1]).args(&files).args(&args[1..]);
        c
    }
}

fn gdal(program: &str, args: &[&str], files: &[&Path]) -> impl FnMut() -> Command + use<> {
    let program = program.to_string();
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let files: Vec<PathBuf> = files.iter().map(|p| p.to_path_buf()).collect();
    move || {
        let mut c = Command::new(&program);
        c.env("GDAL_PAM_ENABLED", "NO").args(&args).args(&files);
        c
    }
}

fn main() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/dem/srtm3/N28E083.tif");
    if !shared.exists() {
        println!("io bench skipped: {} is missing", shared.display());
        return;
    }
    if Command::new("gdalinfo").arg("--version").output().is_err() {
        println!("io bench skipped: GDAL is not installed (apt-get install gdal-bin)");
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    let tile = shared.as_path();

    // The 8192² float32 input, uncompressed and deflate.
    let t = Instant::now();
    let hf = io::read(tile).expect("tile reads");
    let read_tile_ms = t.elapsed().as_secs_f64() * 1e3;
    let big = resample_to_size(&hf, 8192, 8192).expect("resample");
    let big_raw = d.join("big_none.tif");
    let big_deflate = d.join("big_deflate.tif");
    let t = Instant::now();
    io::write(
        &big,
        &big_raw,
        &WriteOptions {
            sample_type: SampleType::Float32,
            compression: Compression::None,
            ..Default::default()
        },
    )
    .expect("write");
    let write_big_raw_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    io::write(
        &big,
        &big_deflate,
        &WriteOptions {
            sample_type: SampleType::Float32,
            compression: Compression::Deflate,
            ..Default::default()
        },
    )
    .expect("write");
    let write_big_deflate_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let _ = io::read(&big_deflate).expect("read");
    let read_big_deflate_ms = t.elapsed().as_secs_f64() * 1e3;
    drop(big);

    let out = d.join("out.tif");
    let o = out.as_path();
    type Case = (
        &'static str,
        Box<dyn FnMut() -> Command>,
        Box<dyn FnMut() -> Command>,
        usize,
    );
    let cases: Vec<Case> = vec![
        (
            "read 1201² SRTM int16 deflate (info vs gdalinfo -stats)",
            Box::new(ours(&["info"], &[tile])),
            Box::new(gdal("gdalinfo", &["-stats"], &[tile])),
            RUNS,
        ),
        (
            "1201² SRTM → float32 uncompressed",
            Box::new(ours(&["convert", "--compression", "none"], &[tile, o])),
            Box::new(gdal(
                "gdal_translate",
                &["-q", "-ot", "Float32"],
                &[tile, o],
            )),
            RUNS,
        ),
        (
            "1201² SRTM → int16 deflate + predictor 2",
            Box::new(ours(&["convert", "--type", "int16"], &[tile, o])),
            Box::new(gdal(
                "gdal_translate",
                &["-q", "-co", "COMPRESS=DEFLATE", "-co", "PREDICTOR=2"],
                &[tile, o],
            )),
            RUNS,
        ),
        (
            "read 8192² float32 uncompressed",
            Box::new(ours(&["info"], &[&big_raw])),
            Box::new(gdal("gdalinfo", &["-stats"], &[&big_raw])),
            3,
        ),
        (
            "read 8192² float32 deflate",
            Box::new(ours(&["info"], &[&big_deflate])),
            Box::new(gdal("gdalinfo", &["-stats"], &[&big_deflate])),
            3,
        ),
        (
            "8192² float32 → float32 uncompressed",
            Box::new(ours(&["convert", "--compression", "none"], &[&big_raw, o])),
            Box::new(gdal("gdal_translate", &["-q"], &[&big_raw, o])),
            3,
        ),
        (
            "8192² float32 → float32 deflate",
            Box::new(ours(&["convert"], &[&big_raw, o])),
            Box::new(gdal(
                "gdal_translate",
                &["-q", "-co", "COMPRESS=DEFLATE"],
                &[&big_raw, o],
            )),
            3,
        ),
    ];
    println!("styledem vs GDAL, whole commands, median of runs (ms)");
    println!(
        "{:<58} {:>10} {:>10} {:>8}",
        "case", "styledem", "GDAL", "ratio"
    );
    for (name, mut a, mut b, runs) in cases {
        let ta = median_ms(&mut a, runs);
        let tb = median_ms(&mut b, runs);
        println!("{name:<58} {ta:>10.1} {tb:>10.1} {:>8.2}", ta / tb);
    }
    println!();
    println!(
        "in-process library calls (ms): read 1201² tile {read_tile_ms:.1}; write 8192² float32 uncompressed {write_big_raw_ms:.1}, deflate {write_big_deflate_ms:.1}; read 8192² deflate {read_big_deflate_ms:.1}"
    );
}
