//! Graph engine benchmark: a fully cached rebuild of a 50-node graph (process
//! start to exit), and watch latency (save → output renamed into place) for a
//! one-node change, with the node's own compute time reported beside it.
//! `cargo bench --bench graph`. Goals: cached rebuild < 50 ms; watch overhead
//! beyond the node's compute < 50 ms.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use styledem::heightfield::{Crs, GeoRef, Heightfield};
use styledem::io::{self, WriteOptions};

const EXE: &str = env!("CARGO_BIN_EXE_styledem");

/// 1 Load, 24 Resample/FillVoids pairs in a fan (48 nodes), 1 Export: 50 nodes.
fn graph(cell0: f64) -> String {
    let mut s = String::from(
        "Graph(\n    format: 1,\n    nodes: {\n        \"dem\": Load(path: \"in.tif\"),\n",
    );
    for i in 0..24 {
        let cell = if i == 0 { cell0 } else { 20.0 + i as f64 };
        s += &format!("        \"r{i}\": Resample(input: \"dem\", cell_size: {cell:?}),\n");
        s += &format!("        \"f{i}\": FillVoids(input: \"r{i}\"),\n");
    }
    s += "        \"out\": Export(input: \"f0\", path: \"out.tif\"),\n    },\n)\n";
    s
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    let data = (0..256 * 256)
        .map(|i| ((i % 256) as f32 * 0.05).sin() * 100.0 + (i / 256) as f32)
        .collect();
    let hf = Heightfield::new(256, 256, data, 10.0)
        .expect("grid")
        .with_georef(Some(GeoRef {
            crs: Some(Crs::from_epsg(32633)),
            transform: [500000.0, 10.0, 0.0, 6000000.0, 0.0, -10.0],
            pixel_is_point: false,
            geokeys: None,
        }));
    io::write(&hf, &d.join("in.tif"), &WriteOptions::default()).expect("write");
    let g = d.join("g.ron");
    std::fs::write(&g, graph(20.0)).expect("write");
    let build = || {
        let t = Instant::now();
        let o = Command::new(EXE)
            .arg("build")
            .arg(&g)
            .output()
            .expect("runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        t.elapsed().as_secs_f64() * 1e3
    };
    let first = build();
    let cached: Vec<f64> = (0..15).map(|_| build()).collect();
    let version = || {
        let t = Instant::now();
        let _ = Command::new(EXE).arg("--version").output();
        t.elapsed().as_secs_f64() * 1e3
    };
    let start: Vec<f64> = (0..15).map(|_| version()).collect();
    println!(
        "50-node graph: first build {first:.1} ms; fully cached rebuild {:.1} ms median (process start to exit; `styledem --version` alone {:.1} ms)",
        median(cached),
        median(start)
    );

    // Watch latency.
    let mut child = Command::new(EXE)
        .arg("watch")
        .arg(&g)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .expect("watch starts");
    let (tx, rx) = std::sync::mpsc::channel();
    let stderr = child.stderr.take().expect("stderr");
    std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let wait_built = || loop {
        let l = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("watch reports");
        if l.starts_with("built:") {
            return l;
        }
    };
    wait_built();
    let out = d.join("out.tif");
    let mut latencies = Vec::new();
    let mut builds = Vec::new();
    for k in 0..10 {
        let before = std::fs::read(&out).expect("output");
        let cell = if k % 2 == 0 { 30.0 } else { 20.0 };
        let tmp = d.join("g.ron.tmp");
        std::fs::write(&tmp, graph(cell)).expect("write");
        let t = Instant::now();
        std::fs::rename(&tmp, &g).expect("rename");
        loop {
            if std::fs::read(&out).ok().is_some_and(|b| b != before) {
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
            assert!(t.elapsed() < Duration::from_secs(30), "no rebuild");
        }
        latencies.push(t.elapsed().as_secs_f64() * 1e3);
        let line = wait_built();
        let ms: f64 = line
            .rsplit(", ")
            .next()
            .and_then(|s| s.trim_end_matches(" ms").parse().ok())
            .unwrap_or(f64::NAN);
        builds.push(ms);
    }
    let _ = child.kill();
    let _ = child.wait();
    let (lat, b) = (median(latencies), median(builds));
    println!(
        "watch: save → output renamed into place {lat:.1} ms median; the rebuild itself (parse, hash, 2 nodes, export) {b:.1} ms; overhead beyond it {:.1} ms (the 20 ms debounce included)",
        lat - b
    );
    let _ = Path::new(".");
}
