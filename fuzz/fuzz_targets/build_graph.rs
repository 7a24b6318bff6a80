//! The whole `build` path on arbitrary input: a graph (any text) and the
//! heightfield file it may load, built in a fresh directory with a small cell
//! budget. Every outcome must be a report or an error with its text, never a
//! panic, a hang or an abort.
//!
//! Input layout: byte 0 picks the input file's name (`in.tif`, `in.hgt`
//! named as a tile, `in.asc`, `in.png` or `in.raw`, the last two with a
//! sidecar); bytes 1–2 the graph's length (little-endian); then the graph;
//! the rest is the file (and, for the 16-bit formats, its first 256 bytes the
//! sidecar).
#![no_main]

use libfuzzer_sys::fuzz_target;

const NAMES: [&str; 5] = ["in.tif", "N28E083.hgt", "in.asc", "in.png", "in.raw"];

fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let name = NAMES[data[0] as usize % NAMES.len()];
    let len = u16::from_le_bytes([data[1], data[2]]) as usize;
    let rest = &data[3..];
    let (graph, mut file) = rest.split_at(len.min(rest.len()));
    let Ok(text) = std::str::from_utf8(graph) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary directory");
    if name.ends_with(".png") || name.ends_with(".raw") {
        let (sidecar, f) = file.split_at(file.len().min(256));
        std::fs::write(dir.path().join(format!("{name}.json")), sidecar).expect("write");
        file = f;
    }
    std::fs::write(dir.path().join(name), file).expect("write");
    // About 16 MB of heights at most, so that each run is quick.
    styledem::heightfield::set_cell_budget(1 << 22);
    let path = dir.path().join("fuzz.ron");
    let g = match styledem::nodes::parse(&path, text) {
        Ok(g) => g,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    let cache = styledem::nodes::Cache::new(Some(dir.path().join("cache")), 64 << 20);
    let opts = styledem::graph::BuildOptions {
        out_dir: dir.path().join("out"),
        jobs: Some(1),
        explain: false,
        locked: false,
        allow_outside_out: false,
        shard: None,
        values: false,
    };
    match styledem::graph::build(&g, &cache, &opts, &|_| {}) {
        Ok(report) => {
            let _ = serde_json::to_string(&report);
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
