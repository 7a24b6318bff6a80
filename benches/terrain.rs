//! Terrain tools against their peers, in one run on the same data:
//! Retarget (exact histogram matching) on 4096² against scikit-image's
//! `match_histograms`; priority-flood filling and complete breaching on a
//! 3601² grid against RichDEM; flow routing (the depression-resolved
//! surface, D8 receivers and drainage areas: each step of SuperResolve's
//! drainage stage) against RichDEM's `FillDepressions(epsilon=True)` +
//! `FlowAccumulation(method="D8")`; Stitch of a 6×6 tiling of 128² patches;
//! Erode (100 steps of stream-power incision and diffusion) on 1024² and
//! 4096² against fastscapelib's SPLEroder + DiffusionADIEroder loop.
//! `cargo bench --bench terrain` (needs Python with numpy, scikit-image,
//! richdem and fastscapelib for the peers; prints "skipped" for a peer that
//! is missing). `cargo bench --bench terrain -- erode` runs only Erode.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use styledem::heightfield::Heightfield;
use styledem::terrain::drainage::{route, route_basins};
use styledem::terrain::hydrology::{breach_depressions, fill_depressions};
use styledem::terrain::retarget::match_histogram;
use styledem::terrain::tiling::{stitch, tile};
use styledem::terrain::{resample_to_size, to_square_cells};

fn time<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut v: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn write_raw(hf: &Heightfield, path: &Path) {
    let b: Vec<u8> = hf.data().iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, b).expect("write");
}

/// Runs a Python snippet that prints "MS <median ms>".
fn python(script: &str, args: &[String]) -> Option<f64> {
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|l| l.split("MS ").nth(1).and_then(|v| v.trim().parse().ok()))
}

const SKIMAGE: &str = r#"
import sys, time, numpy as np
from skimage.exposure import match_histograms
n = int(sys.argv[3])
a = np.fromfile(sys.argv[1], dtype='<f4').reshape(n, n)
b = np.fromfile(sys.argv[2], dtype='<f4').reshape(n, n)
ts = []
for _ in range(3):
    t = time.time(); match_histograms(a, b); ts.append((time.time() - t) * 1000)
print("MS", sorted(ts)[1])
"#;

const RICHDEM: &str = r#"
import sys, time, numpy as np, richdem as rd
n = int(sys.argv[2])
a = np.fromfile(sys.argv[1], dtype='<f4').reshape(n, n)
op = sys.argv[3]
ts = []
for _ in range(3):
    d = rd.rdarray(a.copy(), no_data=-3.0e38)
    t = time.time()
    if op == "route":
        rd.FillDepressions(d, epsilon=True, in_place=True)
        rd.FlowAccumulation(d, method="D8")
    else:
        (rd.FillDepressions if op == "fill" else rd.BreachDepressions)(d, in_place=True)
    ts.append((time.time() - t) * 1000)
print("MS", sorted(ts)[1])
"#;

fn main() {
    let tile_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/dem/srtm3/N28E083.tif");
    if !tile_path.exists() {
        println!("terrain bench skipped: {} is missing", tile_path.display());
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let mut real = styledem::io::read(&tile_path).expect("tile");
    styledem::terrain::fill_voids(&mut real).expect("fill");
    let only_erode = std::env::args().any(|a| a == "erode");
    if !only_erode {
        peers(&real, dir.path());
    }
    erode(&real, dir.path());
}

/// Erode against fastscapelib, 100 steps on 1024² and 4096² of a real tile
/// in square cells.
fn erode(real: &Heightfield, dir: &Path) {
    use styledem::terrain::erosion::{StreamPower, erode};
    let sq = to_square_cells(real, None).expect("square");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/fastscape_erode.py");
    let p = StreamPower {
        k: 2e-5,
        m: 0.45,
        n: 1.0,
        diffusion: 0.05,
        uplift: 0.0,
        dt: 1000.0,
        steps: 100,
        deposition: 0.0,
        threshold_slope: 0.0,
    };
    for n in [1024, 4096] {
        let g = resample_to_size(&sq, n, n).expect("resample");
        let t = Instant::now();
        let ours = erode(&g, &p, None).expect("erode");
        let ours_s = t.elapsed().as_secs_f64();
        let (pin, pout) = (dir.join("e.f32"), dir.join("fs.f32"));
        write_raw(&g, &pin);
        let out = Command::new("python3")
            .arg(&script)
            .arg("--input")
            .arg(&pin)
            .arg("--output")
            .arg(&pout)
            .args(["--width", &n.to_string(), "--height", &n.to_string()])
            .args(["--cell", &g.cell_size().to_string()])
            .args([
                "--k",
                "2e-5",
                "--m",
                "0.45",
                "--n",
                "1",
                "--diffusion",
                "0.05",
            ])
            .args(["--dt", "1000", "--steps", "100"])
            .output();
        let theirs = out.ok().filter(|o| o.status.success()).and_then(|o| {
            let text = String::from_utf8_lossy(&o.stdout).to_string();
            serde_json::from_str::<serde_json::Value>(text.trim()).ok()?["seconds"].as_f64()
        });
        match theirs {
            Some(t) => {
                let fs: Vec<f32> = std::fs::read(&pout)
                    .expect("fastscapelib output")
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                let worst = ours
                    .height
                    .data()
                    .iter()
                    .zip(&fs)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                println!(
                    "Erode {n}², 100 steps: styledem {ours_s:.1} s, fastscapelib {t:.1} s: ratio {:.2} (largest height difference {worst:.3} m)",
                    ours_s / t
                );
            }
            None => println!(
                "Erode {n}², 100 steps: styledem {ours_s:.1} s; fastscapelib skipped (pip install fastscapelib)"
            ),
        }
    }
}

/// The other tools against their peers.
fn peers(real: &Heightfield, dir: &Path) {
    let real = real.clone();

    // Retarget 4096².
    let a = resample_to_size(&real, 4096, 4096).expect("resample");
    let b = resample_to_size(&real.crop(100, 200, 900, 900).expect("crop"), 4096, 4096)
        .expect("resample");
    let ours = time(3, || match_histogram(&a, &b).expect("retarget"));
    let (pa, pb) = (dir.join("a.f32"), dir.join("b.f32"));
    write_raw(&a, &pa);
    write_raw(&b, &pb);
    let sk = python(
        SKIMAGE,
        &[
            pa.display().to_string(),
            pb.display().to_string(),
            "4096".into(),
        ],
    );
    match sk {
        Some(t) => println!(
            "Retarget 4096²: styledem {ours:.0} ms, scikit-image match_histograms {t:.0} ms: {:.1}× faster",
            t / ours
        ),
        None => println!(
            "Retarget 4096²: styledem {ours:.0} ms; scikit-image skipped (pip install scikit-image)"
        ),
    }
    drop((a, b));

    // Fill and breach 3601².
    let sq = to_square_cells(&real, None).expect("square");
    let g = resample_to_size(&sq, 3601, 3601).expect("resample");
    let pg = dir.join("g.f32");
    write_raw(&g, &pg);
    for (name, op) in [
        ("priority-flood fill", "fill"),
        ("complete breaching", "breach"),
        ("flow routing (fill+ε, D8, areas)", "route"),
        ("flow routing on the basin graph (D8, areas)", "basins"),
    ] {
        let ours = time(3, || match op {
            "fill" => fill_depressions(&g).1.cells,
            "breach" => breach_depressions(&g).1.cells,
            "route" => route(g.data(), g.width(), g.height()).order.len(),
            _ => route_basins(g.data(), g.width(), g.height()).order.len(),
        });
        // RichDEM has no basin-graph router: its flood router is the peer.
        let peer = if op == "basins" { "route" } else { op };
        match python(
            RICHDEM,
            &[pg.display().to_string(), "3601".into(), peer.into()],
        ) {
            Some(t) => println!(
                "{name} 3601²: styledem {ours:.0} ms, RichDEM {t:.0} ms: ratio {:.2}",
                ours / t
            ),
            None => println!(
                "{name} 3601²: styledem {ours:.0} ms; RichDEM skipped (pip install richdem2)"
            ),
        }
    }

    // The drainage stage's grid: 384² (SuperResolve of 25 fine patches).
    let small = resample_to_size(&sq, 384, 384).expect("resample");
    let (w, h) = (small.width(), small.height());
    let flood = time(20, || route(small.data(), w, h).order.len());
    let basins = time(20, || route_basins(small.data(), w, h).order.len());
    println!(
        "flow routing 384²: priority flood {flood:.1} ms, basin graph {basins:.1} ms: ratio {:.2}",
        basins / flood
    );

    // Stitch a 6×6 tiling of 128² patches (121 patches).
    let src = resample_to_size(&sq, 768, 768).expect("resample");
    let t = tile(&src, 128).expect("tile");
    assert_eq!(t.len(), 121);
    let ms = time(5, || stitch(&t, 3).expect("stitch"));
    println!("Stitch 6×6 × 128² (121 patches, minimum-error cut): {ms:.1} ms");
}
