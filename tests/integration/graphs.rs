//! Every example graph in `graphs/` checks and builds (into a temporary output
//! directory and cache), twice: the second build computes nothing. The graphs
//! read only the crops in `graphs/data/`, so this needs nothing beside the
//! repository.

use crate::common;

use std::process::Command;

#[test]
fn example_graphs_build() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs");
    let mut graphs: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "ron"))
        .collect();
    graphs.sort();
    assert!(!graphs.is_empty());
    let tmp = tempfile::tempdir().unwrap();
    for g in graphs {
        let run = |args: &[&str]| {
            let report = tmp.path().join("report.json");
            let o = Command::new(env!("CARGO_BIN_EXE_styledem"))
                .args(args)
                .arg(&g)
                .arg("--out")
                .arg(tmp.path().join("out"))
                .arg("--cache")
                .arg(tmp.path().join("cache"))
                .arg("--report")
                .arg(&report)
                .output()
                .unwrap();
            assert!(
                o.status.success(),
                "{}: {}",
                g.display(),
                String::from_utf8_lossy(&o.stderr)
            );
            let r: serde_json::Value =
                serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
            r
        };
        let check = Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("check")
            .arg(&g)
            .output()
            .unwrap();
        assert!(
            check.status.success(),
            "{}",
            String::from_utf8_lossy(&check.stderr)
        );
        let first = run(&["build"]);
        assert!(
            first["outputs"]
                .as_array()
                .unwrap()
                .iter()
                .all(|o| o["status"] == "written")
        );
        let second = run(&["build"]);
        assert_eq!(second["computed"], 0, "{}", g.display());
    }
}

/// The README's one-corner edit on the shipped fine model: moving the brush
/// stroke of `graphs/brush-super-resolve-90m.ron` recomputes only the
/// super-resolution patches under it, and the far corner of the output stays
/// the same to within a centimetre, while the terrain under the stroke moves
/// by metres (the drainage stage runs over the whole output: drainage areas,
/// and so incision, change downstream of an edit).
#[test]
fn moving_the_brush_recomputes_only_the_patches_under_it() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("graphs/brush-super-resolve-90m.ron")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let at = |circle: &str| {
        let t = text
            .replace("data/", &root.join("graphs/data/").display().to_string())
            .replace("../models", &root.join("models").display().to_string())
            .replace("Circle(x: 8.0, y: 8.0, radius: 6.0", circle);
        assert_ne!(t, text);
        let g = tmp.path().join("g.ron");
        std::fs::write(&g, t).unwrap();
        let cache = tmp.path().join("cache").display().to_string();
        common::build_report_ok(&g, &["--cache", &cache])
    };
    let sr_tif = tmp.path().join("out/brush-sr90/sr-90m.tif");
    let first = at("Circle(x: 8.0, y: 8.0, radius: 6.0");
    assert_eq!(common::report_node(&first, "sr")["patches"]["computed"], 25);
    let before = styledem::io::read(&sr_tif).unwrap();
    let second = at("Circle(x: 8.0, y: 8.0, radius: 7.0");
    let t = &common::report_node(&second, "sr")["patches"];
    let computed = t["computed"].as_u64().unwrap();
    assert!((1..=9).contains(&computed), "{t}");
    assert_eq!(computed + t["cached"].as_u64().unwrap(), 25);
    let after = styledem::io::read(&sr_tif).unwrap();
    assert_eq!((after.width(), after.height()), (384, 384));
    assert_ne!(before.data(), after.data());
    let mut far = 0.0f32;
    for y in 256..384 {
        for x in 256..384 {
            far = far.max((after.get(x, y) - before.get(x, y)).abs());
        }
    }
    assert!(far < 0.01, "the far corner moved by {far} m");
    let mut near = 0.0f32;
    for y in 0..96 {
        for x in 0..96 {
            near = near.max((after.get(x, y) - before.get(x, y)).abs());
        }
    }
    assert!(near > 1.0, "the stroke moved the terrain by {near} m");
}
