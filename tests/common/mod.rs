//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Whether this run is CI, where nothing may be skipped.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true" || v == "1")
}

/// `../shared/dem`, or `None` (with a note) on a user's clone without it.
/// In CI its absence is a failure.
pub fn shared_dem() -> Option<PathBuf> {
    let dir = std::env::var_os("STYLEDEM_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"))
        .join("dem");
    if dir.join("srtm3").is_dir() {
        return Some(dir);
    }
    assert!(!in_ci(), "CI must have the DEM corpus at {}", dir.display());
    eprintln!("skipping: no DEM corpus at {}", dir.display());
    None
}

/// Whether GDAL's command-line tools are installed (required in CI).
pub fn have_gdal() -> bool {
    let ok = Command::new("gdalinfo")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(ok || !in_ci(), "CI must have gdal-bin installed");
    if !ok {
        eprintln!("skipping: gdalinfo is not installed (apt-get install gdal-bin)");
    }
    ok
}

/// Runs a command and returns its stdout, failing the test on error.
pub fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("command runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// A real SRTM tile of the corpus, by name.
pub fn srtm_tile(name: &str) -> Option<PathBuf> {
    shared_dem().map(|d| d.join("srtm3").join(name))
}

/// `styledem build GRAPH --report R EXTRA…` with extra environment
/// variables: the process's output and its build report (`Null` when it
/// wrote none).
pub fn build_report(
    graph: &Path,
    extra: &[&str],
    env: &[(&str, &str)],
) -> (Output, serde_json::Value) {
    let report = graph.with_file_name("report.json");
    let _ = std::fs::remove_file(&report);
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("build")
        .arg(graph)
        .arg("--report")
        .arg(&report)
        .args(extra)
        .envs(env.iter().copied())
        .output()
        .expect("styledem runs");
    let json = std::fs::read(&report)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(serde_json::Value::Null);
    (out, json)
}

/// [`build_report`], failing the test (with styledem's stderr) when the
/// build fails.
pub fn build_report_ok(graph: &Path, extra: &[&str]) -> serde_json::Value {
    let (out, json) = build_report(graph, extra, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    json
}

/// A node's entry in a build report.
pub fn report_node<'a>(report: &'a serde_json::Value, id: &str) -> &'a serde_json::Value {
    report["nodes"]
        .as_array()
        .expect("a build report")
        .iter()
        .find(|n| n["id"] == id)
        .unwrap_or_else(|| panic!("no node {id:?} in the report"))
}

/// The ids of the nodes a build report says were computed, sorted.
pub fn computed(report: &serde_json::Value) -> Vec<String> {
    let mut v: Vec<String> = report["nodes"]
        .as_array()
        .expect("a build report")
        .iter()
        .filter(|n| n["status"] == "computed")
        .map(|n| n["id"].as_str().unwrap().to_string())
        .collect();
    v.sort();
    v
}

/// Copies a model directory's files (those of its digest that it has, and
/// its golden outputs) into `to`, creating it.
pub fn copy_model(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in styledem::nets::model::MODEL_FILES
        .iter()
        .chain(&["golden.safetensors"])
    {
        if from.join(f).exists() {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
    }
}
