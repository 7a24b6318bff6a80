//! glTF output checked by the Khronos glTF-Validator (npm `gltf-validator`,
//! which `.ci/test` installs under `target/npm`): a real DEM crop exported as
//! a mesh, whole and decimated, through `Export(path: "….glb")`, is valid
//! glTF 2.0 with the crop's extent in metres and its height range. Without
//! the validator (and Node.js) the test says so and skips, except in CI.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn validator() -> Option<PathBuf> {
    let dir = std::env::var_os("STYLEDEM_NPM")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target/npm"))
        .join("node_modules");
    let node = Command::new("node").arg("--version").output().is_ok();
    if node && dir.join("gltf-validator").is_dir() {
        return Some(dir);
    }
    assert!(
        !common::in_ci(),
        "CI must have Node.js and gltf-validator in {}",
        dir.display()
    );
    eprintln!(
        "skipping: no gltf-validator in {} (npm install --prefix target/npm gltf-validator)",
        dir.display()
    );
    None
}

fn validate(node_path: &Path, file: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/gltf-validate.cjs");
    let o = Command::new("node")
        .arg(&script)
        .arg(file)
        .env("NODE_PATH", node_path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn exported_meshes_are_valid_gltf_with_the_dem_s_extent() {
    let Some(node_path) = validator() else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let graph = tmp.path().join("mesh.ron");
    let data = root.join("graphs/data/N28E083-annapurna.tif");
    std::fs::write(
        &graph,
        format!(
            r#"Graph(
    format: 1,
    nodes: {{
        "tile":   Load(path: {data:?}),
        "square": Resample(input: "tile", cell_size: 90.0),
        "whole":  Export(input: "square", path: "whole.glb"),
        "small":  Export(input: "square", path: "small.glb", max_vertices: 10000),
        "tif":    Export(input: "square", path: "square.tif"),
    }},
)"#
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .args(["build"])
        .arg(&graph)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let hf = styledem::io::read(&tmp.path().join("square.tif")).unwrap();
    let stats = hf.stats();
    let (w, h) = (hf.width() as f64, hf.height() as f64);
    for (name, max) in [("whole.glb", None), ("small.glb", Some(10_000u64))] {
        let report = validate(&node_path, &tmp.path().join(name));
        let issues = &report["issues"];
        assert_eq!(issues["numErrors"], 0, "{name}: {issues}");
        assert_eq!(issues["numWarnings"], 0, "{name}: {issues}");
        let info = &report["info"];
        let vertices = info["totalVertexCount"].as_u64().unwrap();
        match max {
            None => assert_eq!(vertices, (w * h) as u64, "{name}"),
            Some(m) => assert!(vertices <= m && vertices > m / 4, "{name}: {vertices}"),
        }
        // The extent and heights, from the file itself.
        let bytes = std::fs::read(tmp.path().join(name)).unwrap();
        let jl = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let doc: serde_json::Value = serde_json::from_slice(&bytes[20..20 + jl]).unwrap();
        let pos = &doc["accessors"][0];
        let f = |v: &serde_json::Value, i: usize| v[i].as_f64().unwrap();
        let (lo, hi) = (&pos["min"], &pos["max"]);
        assert!(
            ((f(hi, 0) - f(lo, 0)) - (w - 1.0) * 90.0).abs() < 0.5,
            "{name}: {pos}"
        );
        assert!(
            ((f(hi, 2) - f(lo, 2)) - (h - 1.0) * 90.0).abs() < 0.5,
            "{name}: {pos}"
        );
        assert!((f(hi, 1) - stats.max as f64).abs() < 1e-3, "{name}: {pos}");
        if max.is_none() {
            assert!((f(lo, 1) - stats.min as f64).abs() < 1e-3, "{name}: {pos}");
        }
    }
}
