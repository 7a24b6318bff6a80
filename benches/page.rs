//! The live page's latency (`styledem watch --serve`): a brush stroke dragged
//! on the page in headless Chromium, to the page's new image of the view
//! (the stroke written into the graph file, the rebuild, the view fetched and
//! shaded). `cargo bench --bench page`; needs `chromium` and puppeteer-core
//! (`.ci/test` installs both). Goals (issue 39): under 150 ms for the style
//! brush on the 540 m model, under 1 s for the 90 m brush + SuperResolve.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

const EXE: &str = env!("CARGO_BIN_EXE_styledem");
const STROKES: usize = 20;

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// `graphs/NAME` with its relative paths made absolute, in `dir`.
fn copy_graph(root: &Path, name: &str, dir: &Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(root.join("graphs").join(name)).expect("graph");
    let text = text
        .replace("\"../models/", &format!("\"{}/models/", root.display()))
        .replace("\"data/", &format!("\"{}/graphs/data/", root.display()));
    let g = dir.join(name);
    std::fs::write(&g, text).expect("write graph");
    g
}

fn bench(root: &Path, graph: &str, view: &str) {
    let dir = tempfile::tempdir().expect("temp dir");
    let g = copy_graph(root, graph, dir.path());
    let mut child = Command::new(EXE)
        .arg("watch")
        .arg(&g)
        .arg("--out")
        .arg(dir.path().join("out"))
        .args(["--serve", "--message-format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("styledem watch");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
    let mut url = None;
    // The address, then the first build.
    for line in lines.by_ref().map_while(Result::ok) {
        let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_default();
        if v["reason"] == "serving" {
            url = v["url"].as_str().map(str::to_string);
        }
        if v["reason"] == "build-finished" {
            break;
        }
    }
    let url = url.expect("serving url");
    let o = Command::new("node")
        .arg(root.join("tests/browser/page-test.cjs"))
        .arg(&url)
        .args(["--view", view, "--strokes", &STROKES.to_string()])
        .env(
            "PUPPETEER",
            root.join("target/npm/node_modules/puppeteer-core"),
        )
        .output()
        .expect("node");
    let _ = child.kill();
    let _ = child.wait();
    let out = String::from_utf8_lossy(&o.stdout);
    let seen: serde_json::Value = out
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("{out}\n{}", String::from_utf8_lossy(&o.stderr)));
    let times: Vec<f64> = seen["stroke_to_image_ms"]
        .as_array()
        .expect("times")
        .iter()
        .filter_map(|t| t.as_f64())
        .collect();
    println!(
        "{graph} (view {view}): stroke → new image on the page, {} strokes: p50 {:.0} ms, p95 {:.0} ms",
        times.len(),
        percentile(&times, 0.5),
        percentile(&times, 0.95)
    );
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !root.join("target/npm/node_modules/puppeteer-core").is_dir()
        || Command::new("chromium").arg("--version").output().is_err()
    {
        println!("skipping: chromium or puppeteer-core is missing (run .ci/test once)");
        return;
    }
    bench(root, "style-brush-540m.ron", "out");
    bench(root, "brush-super-resolve-90m.ron", "out_sr");
}
