//! The graph engine end to end, through `styledem build --report`: exactly the
//! nodes downstream of a change compute; unchanged files and new processes hit
//! the cache; early cutoff; corrupt cache entries are recomputed; concurrent
//! builds share a cache; outputs do not depend on the thread count; --locked.

mod common;

use common::computed;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use styledem::io::{self, Compression, SampleType, WriteOptions};

const GRAPH: &str = r#"Graph(
    format: 1,
    nodes: {
        "dem":    Load(path: "in.tif"),
        "coarse": Resample(input: "dem", cell_size: 540.0),
        "out_a":  Export(input: "coarse", path: "a.tif"),
        "filled": FillVoids(input: "dem"),
        "fine":   Resample(input: "filled", width: 150, height: 120),
        "out_b":  Export(input: "fine", path: "b.asc", preview: "b.png"),
    },
)
"#;

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
}

impl Fixture {
    fn new() -> Option<Fixture> {
        let dem = common::shared_dem()?;
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let tile = io::read(&dem.join("srtm3/N00E114.tif")).unwrap();
        let crop = tile.crop(400, 400, 240, 200).unwrap();
        assert!(crop.void_count() > 0 || tile.void_count() > 0);
        io::write(&crop, &root.join("in.tif"), &WriteOptions::default()).unwrap();
        std::fs::write(root.join("g.ron"), GRAPH).unwrap();
        Some(Fixture { _dir: dir, root })
    }

    fn build(&self, extra: &[&str]) -> (Output, serde_json::Value) {
        common::build_report(&self.root.join("g.ron"), extra, &[])
    }

    fn build_ok(&self, extra: &[&str]) -> serde_json::Value {
        common::build_report_ok(&self.root.join("g.ron"), extra)
    }
}

fn outputs(report: &serde_json::Value) -> BTreeMap<String, String> {
    report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            let p = Path::new(o["path"].as_str().unwrap())
                .file_name()
                .unwrap()
                .to_string_lossy()
                .to_string();
            (p, o["digest"].as_str().unwrap().to_string())
        })
        .collect()
}

#[test]
fn only_what_is_downstream_of_a_change_computes() {
    let Some(f) = Fixture::new() else { return };
    let first = f.build_ok(&[]);
    assert_eq!(computed(&first).len(), 6);
    assert_eq!(first["outputs"].as_array().unwrap().len(), 3);
    assert!(first["graph_digest"].as_str().unwrap().len() == 64);

    // A new process: everything cached, outputs unchanged.
    let second = f.build_ok(&[]);
    assert!(computed(&second).is_empty());
    assert!(
        second["outputs"]
            .as_array()
            .unwrap()
            .iter()
            .all(|o| o["status"] == "unchanged")
    );
    assert_eq!(outputs(&first), outputs(&second));

    // One parameter: exactly its node and what is downstream of it.
    let g = GRAPH.replace("cell_size: 540.0", "cell_size: 270.0");
    std::fs::write(f.root.join("g.ron"), &g).unwrap();
    let third = f.build_ok(&["--explain"]);
    assert_eq!(computed(&third), vec!["coarse", "out_a"]);
    let coarse = third["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["id"] == "coarse")
        .unwrap()
        .clone();
    assert!(
        coarse["reason"]
            .as_str()
            .unwrap()
            .contains("parameter cell_size changed"),
        "{coarse}"
    );

    // The same bytes written again: nothing computes.
    let bytes = std::fs::read(f.root.join("in.tif")).unwrap();
    std::fs::write(f.root.join("in.tif"), &bytes).unwrap();
    assert!(computed(&f.build_ok(&[])).is_empty());

    // Early cutoff: new bytes, same heights (LZW instead of deflate): only Load runs.
    let hf = io::read(&f.root.join("in.tif")).unwrap();
    io::write(
        &hf,
        &f.root.join("in.tif"),
        &WriteOptions {
            sample_type: SampleType::Float32,
            compression: Compression::Lzw,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!(bytes, std::fs::read(f.root.join("in.tif")).unwrap());
    assert_eq!(computed(&f.build_ok(&[])), vec!["dem"]);
}

#[test]
fn corrupt_cache_entries_are_recomputed_not_trusted() {
    let Some(f) = Fixture::new() else { return };
    let first = f.build_ok(&[]);
    // Flip a byte in every stored value.
    let cas = f.root.join(".styledem/cache/cas");
    let mut n = 0;
    for d in std::fs::read_dir(&cas).unwrap() {
        for e in std::fs::read_dir(d.unwrap().path()).unwrap() {
            let p = e.unwrap().path();
            let mut b = std::fs::read(&p).unwrap();
            let i = b.len() / 2;
            b[i] ^= 0x55;
            std::fs::write(&p, b).unwrap();
            n += 1;
        }
    }
    assert!(n >= 4);
    // Remove the outputs so the rebuild must write them from recomputed values.
    for o in ["a.tif", "b.asc", "b.png"] {
        std::fs::remove_file(f.root.join(o)).unwrap();
    }
    let again = f.build_ok(&["--explain"]);
    // Nodes whose values share a digest share an entry: once one of them has
    // recomputed and rewritten it, the others find it verified.
    let dem = again["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["id"] == "dem")
        .unwrap()
        .clone();
    assert_eq!(dem["status"], "computed");
    assert!(dem["reason"].as_str().unwrap().contains("corrupt"), "{dem}");
    assert!(computed(&again).len() >= 4);
    assert_eq!(outputs(&first), outputs(&again));
}

#[test]
fn outputs_do_not_depend_on_threads_and_concurrent_builds_share_a_cache() {
    let Some(f) = Fixture::new() else { return };
    let one = f.build_ok(&[
        "--jobs",
        "1",
        "--cache",
        f.root.join("c1").to_str().unwrap(),
    ]);
    let two = f.build_ok(&[
        "--jobs",
        "2",
        "--cache",
        f.root.join("c2").to_str().unwrap(),
    ]);
    assert_eq!(outputs(&one), outputs(&two));
    let digests = |r: &serde_json::Value| -> Vec<String> {
        r["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n["digest"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(digests(&one), digests(&two));

    // Two builds at once on one fresh cache, into two output directories.
    let cache = f.root.join("shared-cache");
    let spawn = |out: &str| {
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("build")
            .arg(f.root.join("g.ron"))
            .args([
                "--cache",
                cache.to_str().unwrap(),
                "--out",
                f.root.join(out).to_str().unwrap(),
            ])
            .output()
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| spawn("outA").unwrap());
        let b = s.spawn(|| spawn("outB").unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    assert!(
        a.status.success() && b.status.success(),
        "{}",
        String::from_utf8_lossy(&b.stderr)
    );
    for o in ["a.tif", "b.asc", "b.png"] {
        let x = std::fs::read(f.root.join("outA").join(o)).unwrap();
        let y = std::fs::read(f.root.join("outB").join(o)).unwrap();
        let z = std::fs::read(f.root.join(o)).unwrap();
        assert!(x == y && y == z, "{o} differs");
    }
}

#[test]
fn locked_builds_write_nothing_and_fail_when_outputs_are_stale() {
    let Some(f) = Fixture::new() else { return };
    f.build_ok(&[]);
    let (ok, _) = f.build(&["--locked"]);
    assert_eq!(ok.status.code(), Some(0));
    let before = std::fs::read(f.root.join("a.tif")).unwrap();
    std::fs::write(f.root.join("g.ron"), GRAPH.replace("540.0", "1080.0")).unwrap();
    let (stale, report) = f.build(&["--locked"]);
    assert_eq!(stale.status.code(), Some(1));
    assert!(
        report["outputs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|o| o["status"] == "would-change")
    );
    assert_eq!(
        before,
        std::fs::read(f.root.join("a.tif")).unwrap(),
        "nothing written"
    );
}

#[test]
fn graph_errors_name_file_line_and_column() {
    let Some(f) = Fixture::new() else { return };
    let cases = [
        (
            GRAPH.replace("FillVoids(", "FilVoids("),
            "unknown node kind",
            "did you mean `FillVoids`?",
            7,
        ),
        (
            GRAPH.replace("input: \"filled\"", "input: \"filed\""),
            "not a node of this graph",
            "did you mean \"filled\"?",
            8,
        ),
        (
            GRAPH.replace("path: \"a.tif\"", "path: \"../a.tif\""),
            "outside the output directory",
            "--allow-outside-out",
            6,
        ),
        (
            GRAPH.replace("cell_size: 540.0", "cell_size: 540.0, colour: 3"),
            "unknown field `colour`",
            "",
            5,
        ),
        (
            GRAPH.replace("format: 1", "format: 2"),
            "format",
            "reads format 1",
            2,
        ),
        (
            GRAPH.replace(
                "Load(path: \"in.tif\")",
                "Resample(input: \"fine\", cell_size: 1.0)",
            ),
            "cycle: dem, filled, fine",
            "",
            4,
        ),
    ];
    for (text, msg, help, line) in cases {
        std::fs::write(f.root.join("g.ron"), &text).unwrap();
        let (out, _) = f.build(&[]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(msg) && err.contains(help), "{msg}: {err}");
        assert!(err.contains("g.ron:"), "{err}");
        if line > 0 {
            assert!(
                err.contains(&format!("g.ron:{line}:")),
                "line {line}: {err}"
            );
        }
        assert!(!err.contains("panicked"));
    }
    // Outside the output directory with permission.
    std::fs::write(
        f.root.join("g.ron"),
        GRAPH.replace("path: \"a.tif\"", "path: \"../a.tif\""),
    )
    .unwrap();
    let (out, _) = f.build(&["--allow-outside-out"]);
    assert!(out.status.success());
}
