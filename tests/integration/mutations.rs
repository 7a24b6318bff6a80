//! The readers never panic on mutated real files: flipped bytes, truncations
//! and corrupted headers give errors (or, by chance, a valid grid), never a
//! panic. A deterministic companion to the cargo-fuzz targets in `fuzz/`.

use crate::common;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use styledem::io::{self, Compression, SampleType, WriteOptions};

struct XorShift(u64);
impl XorShift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn mutate(rng: &mut XorShift, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    match rng.below(4) {
        0 => b.truncate(rng.below(src.len())),
        _ => {
            for _ in 0..1 + rng.below(8) {
                // Half the flips land in the header and first IFD.
                let span = if rng.below(2) == 0 {
                    512.min(b.len())
                } else {
                    b.len()
                };
                let i = rng.below(span);
                b[i] = rng.next() as u8;
            }
        }
    }
    b
}

fn no_panics(name: &str, src: &[u8], iterations: usize, read: impl Fn(&[u8])) {
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15 ^ src.len() as u64);
    for i in 0..iterations {
        let b = mutate(&mut rng, src);
        let r = catch_unwind(AssertUnwindSafe(|| read(&b)));
        assert!(r.is_ok(), "{name}: mutation {i} panicked");
    }
}

#[test]
fn geotiff_reader_survives_mutated_real_files() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let tile = io::read(&dem.join("srtm3/N28E083.tif")).unwrap();
    let crop = tile.crop(300, 300, 96, 80).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for (t, c) in [
        (SampleType::Int16, Compression::Deflate),
        (SampleType::Float32, Compression::Lzw),
        (SampleType::Float32, Compression::None),
    ] {
        let p = dir.path().join(format!("{t:?}{c:?}.tif"));
        io::write(
            &crop,
            &p,
            &WriteOptions {
                sample_type: t,
                compression: c,
                ..Default::default()
            },
        )
        .unwrap();
        files.push(std::fs::read(&p).unwrap());
    }
    files.push(std::fs::read(dem.join("samples/lidar_1m_utm15n.tif")).unwrap());
    let path = Path::new("mutated.tif");
    for (k, f) in files.iter().enumerate() {
        no_panics(&format!("tiff {k}"), f, 400, |b| {
            let _ = io::geotiff::read_bytes(b, path);
        });
    }
}

#[test]
fn hgt_asc_png_and_raw_readers_survive_mutations() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let hgt = std::fs::read(dem.join("samples/N50E008.hgt")).unwrap();
    for name in ["N50E008.hgt", "S89W179.hgt", "X50E008.hgt", "N5.hgt"] {
        no_panics(name, &hgt, 60, |b| {
            let _ = io::hgt::read_bytes(b, Path::new(name));
        });
    }
    let hf = io::read(&dem.join("samples/srtm_bigtujunga30m_utm11.tif"))
        .unwrap()
        .crop(0, 0, 64, 40)
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    for name in ["a.asc", "a.png", "a.r16"] {
        let p = dir.path().join(name);
        io::write(&hf, &p, &WriteOptions::default()).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let sc = io::sidecar::read_optional(&p).unwrap();
        no_panics(name, &bytes, 300, |b| {
            let _ = match name {
                "a.asc" => io::asc::read_bytes(b, &p),
                "a.png" => io::png16::read_bytes(b, &p, sc.clone(), &Default::default()),
                _ => io::raw16::read_bytes(b, &p, sc.clone(), &Default::default()),
            };
        });
    }
}

#[test]
fn graph_parser_survives_mutated_graphs() {
    let text = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/graphs/srtm-540m.ron")).unwrap();
    let path = Path::new("mutated.ron");
    no_panics("graph", &text, 3000, |b| {
        let s = String::from_utf8_lossy(b);
        match styledem::nodes::parse(path, &s) {
            Ok(g) => {
                let _ = styledem::graph::validate::validate(&g);
                let _ = styledem::graph::validate::check_export_paths(&g, false);
            }
            Err(e) => {
                let _ = (e.line_col(), e.to_string());
            }
        }
    });
}
