//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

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
