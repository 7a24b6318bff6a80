//! The Blender add-on (`blender/styledem_blender`) in a real Blender (Debian's
//! `blender`, which `.ci/test` installs), in background mode: it builds a
//! graph of the shipped Annapurna crop through the add-on's operator and
//! checks the imported meshes' vertex counts, extents in metres and height
//! ranges against the exported GeoTIFF, its parameter controls, and its
//! following of `styledem watch` (`blender/tests/test_addon.py`).
//! Without Blender the test says so and skips, except in CI.

use crate::common;

use std::path::Path;
use std::process::Command;

#[test]
fn the_add_on_imports_a_built_graph_at_true_scale() {
    if Command::new("blender").arg("--version").output().is_err() {
        assert!(!common::in_ci(), "CI must have Blender (Debian's blender)");
        eprintln!("skipping: Blender is not installed (apt-get install blender)");
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let o = Command::new("blender")
        .args([
            "--background",
            "--factory-startup",
            "--python-exit-code",
            "1",
        ])
        .arg("--python")
        .arg(root.join("blender/tests/test_addon.py"))
        .arg("--")
        .arg(env!("CARGO_BIN_EXE_styledem"))
        .arg(tmp.path())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && out.contains("styledem add-on test passed"),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
