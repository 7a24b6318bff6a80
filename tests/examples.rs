//! Every example graph in `graphs/` checks and builds (into a temporary output
//! directory and cache), twice: the second build computes nothing. The graphs
//! read only the crops in `graphs/data/`, so this needs nothing beside the
//! repository. A test binary of its own, apart from `tests/integration/`:
//! `.ci/clone-alone` compiles and runs it in a fresh clone, where compiling
//! every integration test again would cost minutes.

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
