//! The graph engine end to end, through `styledem build --report`: exactly the
//! nodes downstream of a change compute; unchanged files and new processes hit
//! the cache; early cutoff; corrupt cache entries are recomputed; concurrent
//! builds share a cache; outputs do not depend on the thread count; --locked.

use crate::common;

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
        assert_eq!(out.status.code(), Some(65), "{err}");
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

/// Random graphs of every node kind, with parameters drawn from plain and
/// hostile values (zero, huge, negative, NaN, infinite; inputs of the wrong
/// type, missing or in a cycle; paths outside the output directory, onto
/// the graph or its input; models that are missing or of another cell
/// size), built with the CLI on a real crop and the tiny fixture models: each
/// builds or fails with an error that locates the fault (the graph file's
/// line and column, or the node), never a panic or a signal.
#[test]
fn random_graphs_build_or_fail_with_a_located_error() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    // A real crop with its voids (for hostile graphs) and filled.
    let voids = dir.path().join("voids.tif");
    std::fs::copy(root.join("graphs/data/N36W114-crop.tif"), &voids).unwrap();
    let filled = dir.path().join("in.tif");
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .args(["convert", "--fill-voids"])
        .args([&voids, &filled])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::create_dir_all(dir.path().join("models")).unwrap();
    for (from, to) in [("random-tiny", "tiny"), ("random-tiny-90m", "tiny90")] {
        common::copy_model(
            &root.join("tests/fixtures").join(from),
            &dir.path().join("models").join(to),
        );
    }
    let mut rng = Rng(0x006e_0de5);
    let (mut built, mut failed) = (0, 0);
    let mut kinds_built = std::collections::BTreeSet::new();
    // At least 200 graphs, and on until every kind has been in a graph that
    // built (the sequence is fixed, so the count is too).
    let mut case = 0;
    while case < 200
        || (case < 600
            && !styledem::nodes::KINDS
                .iter()
                .all(|k| kinds_built.contains(k)))
    {
        case += 1;
        let (text, kinds) = random_graph(&mut rng);
        let g = dir.path().join("g.ron");
        std::fs::write(&g, &text).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
            .args(["build", "g.ron", "--max-cells", "1048576", "-j", "1"])
            .current_dir(dir.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !err.contains("panicked") && out.status.code().is_some(),
            "case {case}: {:?}\n{err}\n{text}",
            out.status
        );
        match out.status.code() {
            Some(0) => {
                built += 1;
                kinds_built.extend(kinds);
            }
            // Bad input (EX_DATAERR) or a file that cannot be read or
            // written (EX_IOERR).
            Some(65 | 74) => {
                failed += 1;
                if std::env::var_os("SHOW_ERRORS").is_some() {
                    eprintln!("{}", err.lines().next().unwrap_or(""));
                }
                let head = err.lines().find(|l| l.contains("g.ron")).unwrap_or("");
                let located = head.split("g.ron:").nth(1).is_some_and(|rest| {
                    let mut parts = rest.splitn(3, ':');
                    let num = |p: Option<&str>| {
                        p.is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
                    };
                    num(parts.next()) && num(parts.next())
                }) || err.contains("node \"");
                assert!(located, "case {case}: not located:\n{err}\n{text}");
            }
            code => panic!("case {case}: exit {code:?}\n{err}\n{text}"),
        }
    }
    eprintln!(
        "{case} random graphs: {built} built, {failed} refused with a located error; kinds in built graphs: {kinds_built:?}"
    );
    assert!(built >= 20, "only {built} random graphs built");
    // Every kind of the library builds in some graph: the generator
    // reaches them all (a new kind fails here until it is added).
    for k in styledem::nodes::KINDS {
        assert!(kinds_built.contains(k), "no graph with {k} built");
    }
}

/// SplitMix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

/// A random graph's text and the kinds of its nodes. Half the graphs are
/// plain: every input of the type its field takes, values a user would
/// write, one model; so that deep graphs build and late nodes run. The others
/// draw every input and value from everything, hostile values included.
fn random_graph(rng: &mut Rng) -> (String, Vec<&'static str>) {
    // Each kind with the value types of its inputs (h heightfield, l latent,
    // t tiling) and what it produces ('=' the type of its first input).
    const KINDS: [(&str, &str, char); 22] = [
        ("Load", "", 'h'),
        ("Sketch", "", 'h'),
        ("Sample", "", 'l'),
        ("Resample", "h", 'h'),
        ("Crop", "h", 'h'),
        ("FillVoids", "h", 'h'),
        ("Breach", "h", 'h'),
        ("FillDepressions", "h", 'h'),
        ("Retarget", "hh", 'h'),
        ("Lerp", "hh", 'h'),
        ("Encode", "h", 'l'),
        ("Generate", "l", 'h'),
        ("StyleMix", "ll", 'l'),
        ("SuperResolve", "h", 'h'),
        ("Cascade", "h", 'h'),
        ("MaskBlend", "hh", 'h'),
        ("Tile", "h", 't'),
        ("Stitch", "t", 'h'),
        ("Erode", "h", 'h'),
        ("Maps", "h", 'h'),
        ("Clamp", "h", 'h'),
        ("Export", "h", '='),
    ];
    let n = 2 + rng.below(6);
    let hostile = rng.chance(0.5);
    let mut nodes = Vec::new();
    let mut kinds = Vec::new();
    let mut types: Vec<char> = Vec::new();
    // Which nodes give 16² heightfields, the tiny models' patch (Encode's
    // input in plain graphs).
    let mut small: Vec<bool> = Vec::new();
    // A value: a plain one, or (in hostile graphs, mostly) any of `wild`.
    macro_rules! v {
        ($plain:expr, $wild:expr) => {{
            let (plain, wild): (&[&str], &[&str]) = ($plain, $wild);
            if hostile && rng.chance(0.7) {
                wild[rng.below(wild.len())].to_string()
            } else {
                plain[rng.below(plain.len())].to_string()
            }
        }};
    }
    for i in 0..n {
        // Plain: a kind whose inputs exist. Hostile: any.
        let choices: Vec<&(&str, &str, char)> = KINDS
            .iter()
            .filter(|(k, ins, _)| {
                hostile
                    || (ins.chars().all(|t| types.contains(&t))
                        && (*k != "Encode" || small.contains(&true)))
            })
            .collect();
        let &(kind, ins, out) = choices[rng.below(choices.len())];
        kinds.push(kind);
        // The nodes feeding each input field, in order.
        let mut picked: Vec<String> = Vec::new();
        for t in ins.chars() {
            let of_type: Vec<usize> = (0..i)
                .filter(|&j| types[j] == t && (kind != "Encode" || small[j]))
                .collect();
            let name = if hostile && (i == 0 || rng.chance(0.15)) {
                // A node of any type, a later one (a cycle or a forward
                // reference) or one that does not exist.
                match rng.below(3) {
                    0 => "nope".to_string(),
                    1 => format!("n{}", rng.below(n)),
                    _ => format!("n{}", rng.below(i.max(1))),
                }
            } else if of_type.is_empty() {
                format!("n{}", rng.below(i.max(1)))
            } else {
                format!("n{}", of_type[rng.below(of_type.len())])
            };
            picked.push(name);
        }
        let input = |k: usize| picked.get(k).cloned().unwrap_or_default();
        let ty = match out {
            '=' => picked
                .first()
                .and_then(|p| p.strip_prefix('n')?.parse::<usize>().ok())
                .and_then(|j| types.get(j).copied())
                .unwrap_or('h'),
            c => c,
        };
        types.push(ty);

        const INT: &[&str] = &[
            "0",
            "1",
            "2",
            "3",
            "17",
            "64",
            "100",
            "4096",
            "8589934592",
            "18446744073709551615",
        ];
        const SIZE: &[&str] = &["0", "1", "2", "8", "17", "64", "100000", "4294967296"];
        const FLOAT: &[&str] = &[
            "0.0", "1.0", "-1.0", "90.0", "1000.0", "1e9", "-1e30", "1e-30", "NaN", "inf", "-inf",
        ];
        const CELL: &[&str] = &[
            "90.0", "540.0", "900.0", "0.0", "-90.0", "NaN", "inf", "1e-30", "0.5",
        ];
        const MODEL: &[&str] = &[
            "\"models/tiny\"",
            "\"models/tiny90\"",
            "\"models/missing\"",
            "\"in.tif\"",
            "\"\"",
        ];
        const PATH: &[&str] = &[
            "\"o.tif\"",
            "\"./o.tif\"",
            "\"sub/o.png\"",
            "\"o.r16\"",
            "\"o.asc\"",
            "\"o.glb\"",
            "\"o.hgt\"",
            "\"N10E010.hgt\"",
            "\"../escape.tif\"",
            "\"/tmp/abs.tif\"",
            "\"g.ron\"",
            "\"in.tif\"",
            "\"o.xyz\"",
            "\"\"",
            "\"sub/\"",
        ];
        let own_path = format!("\"o{i}.{}\"", ["tif", "png", "asc", "r16", "glb"][i % 5]);
        let own = [own_path.as_str()];
        let model = "\"models/tiny\"";
        let mut f: Vec<String> = Vec::new();
        match kind {
            "Load" => {
                f.push(format!(
                    "path: {}",
                    v!(
                        &["\"in.tif\""],
                        &[
                            "\"voids.tif\"",
                            "\"missing.tif\"",
                            "\"g.ron\"",
                            "\"models/tiny/card.ron\"",
                            "\"/dev/zero\"",
                            "\"models\""
                        ]
                    )
                ));
                if hostile && rng.chance(0.2) {
                    f.push(format!(
                        "range: ({}, {})",
                        v!(&["0.0"], FLOAT),
                        v!(&["100.0"], FLOAT)
                    ));
                }
                if hostile && rng.chance(0.2) {
                    f.push(format!("cell_size: {}", v!(&["90.0"], CELL)));
                }
            }
            "Resample" => {
                if rng.chance(0.7) {
                    f.push(format!(
                        "input: \"{}\", cell_size: {}",
                        input(0),
                        v!(&["540.0", "900.0", "1800.0"], CELL)
                    ));
                } else {
                    f.push(format!(
                        "input: \"{}\", width: {}, height: {}",
                        input(0),
                        v!(&["16", "40"], SIZE),
                        v!(&["16", "33"], SIZE)
                    ));
                }
            }
            "Crop" => f.push(format!(
                "input: \"{}\", x: {}, y: {}, width: {}, height: {}",
                input(0),
                v!(&["0", "3", "10"], INT),
                v!(&["0", "5"], INT),
                v!(&["16", "32", "48"], SIZE),
                v!(&["16", "32", "48"], SIZE)
            )),
            "Sketch" => {
                f.push(format!(
                    "width: {}, height: {}, cell_size: {}, base: {}",
                    v!(&["16", "48", "64"], SIZE),
                    v!(&["16", "64"], SIZE),
                    v!(&["540.0", "90.0"], CELL),
                    v!(&["200.0", "0.0"], FLOAT)
                ));
                if rng.chance(0.6) {
                    f.push(format!(
                        "strokes: [Ridge(points: [({}, 4.0, 900.0), (20.0, {}, {})], width: {}), Peak(x: 10.0, y: 10.0, elevation: {}, radius: {}), Basin(x: {}, y: 20.0, elevation: 100.0, radius: 3.0), LevelSet(points: [(2.0, 2.0), (9.0, 3.0), (6.0, 8.0)], elevation: {})]",
                        v!(&["4.0"], FLOAT),
                        v!(&["20.0"], FLOAT),
                        v!(&["1500.0"], FLOAT),
                        v!(&["2.0"], FLOAT),
                        v!(&["1800.0"], FLOAT),
                        v!(&["4.0"], FLOAT),
                        v!(&["25.0"], FLOAT),
                        v!(&["600.0"], FLOAT)
                    ));
                }
                if hostile && rng.chance(0.1) {
                    f.push("image: \"in.tif\"".into());
                }
            }
            "FillVoids" | "Breach" | "FillDepressions" => {
                f.push(format!("input: \"{}\"", input(0)))
            }
            "Clamp" => {
                f.push(format!("input: \"{}\"", input(0)));
                let (lo, hi) = (v!(&["0.0", "100.0"], FLOAT), v!(&["1000.0"], FLOAT));
                match rng.below(3) {
                    0 => f.push(format!("min: {lo}")),
                    1 => f.push(format!("max: {hi}")),
                    _ => f.push(format!("min: {lo}, max: {hi}")),
                }
            }
            "Maps" => {
                let band = format!(
                    "(lo: {}, hi: {}, feather: {})",
                    v!(&["10.0", "0.0"], FLOAT),
                    v!(&["40.0", "3000.0"], FLOAT),
                    v!(&["5.0", "0.0"], FLOAT)
                );
                let layer = match rng.below(7) {
                    0 => "Slope".to_string(),
                    1 => "Aspect".to_string(),
                    2 => "Curvature".to_string(),
                    3 => "FlowAccumulation".to_string(),
                    4 => "Wetness".to_string(),
                    5 => format!("HeightBand{band}"),
                    _ => format!("SlopeBand{band}"),
                };
                f.push(format!("input: \"{}\", layer: {layer}", input(0)));
            }
            "Retarget" => f.push(format!(
                "input: \"{}\", reference: \"{}\", mean_range: {}",
                input(0),
                input(1),
                rng.chance(0.5)
            )),
            "Lerp" => f.push(format!(
                "a: \"{}\", b: \"{}\", alpha: {}",
                input(0),
                input(1),
                v!(&["0.0", "0.3", "1.0"], FLOAT)
            )),
            "Sample" => {
                f.push(format!(
                    "model: {}, seed: {}, truncation: {}",
                    v!(&[model], MODEL),
                    v!(&["0", "7"], INT),
                    v!(&["0.7", "1.0"], FLOAT)
                ));
                if rng.chance(0.5) {
                    f.push(format!(
                        "range: ({}, {})",
                        v!(&["0.0"], FLOAT),
                        v!(&["1500.0"], FLOAT)
                    ));
                }
            }
            "Encode" => f.push(format!(
                "input: \"{}\", model: {}, refine: {}",
                input(0),
                v!(&[model], MODEL),
                v!(&["0", "1", "2"], &["100000000000", "3"])
            )),
            "Generate" => f.push(format!(
                "latent: \"{}\", model: {}",
                input(0),
                v!(&[model], MODEL)
            )),
            "StyleMix" => f.push(format!(
                "structure: \"{}\", style: \"{}\", level: {}",
                input(0),
                input(1),
                v!(&["0", "3", "6"], &["7", "1000", "18446744073709551615"])
            )),
            "SuperResolve" | "Cascade" => {
                f.push(format!("input: \"{}\"", input(0)));
                if kind == "SuperResolve" {
                    f.push(format!("model: {}", v!(&[model], MODEL)));
                } else {
                    f.push(format!(
                        "coarse: {}, fine: {}",
                        v!(&[model], MODEL),
                        v!(&["\"models/tiny90\""], MODEL)
                    ));
                }
                if hostile && rng.chance(0.3) {
                    f.push(format!(
                        "style: \"{}\", level: {}",
                        input(0),
                        v!(&["2"], &["0", "6", "99"])
                    ));
                }
                if rng.chance(0.3) {
                    f.push(format!("drainage: {}", v!(&["0.0", "1.0"], FLOAT)));
                }
            }
            "MaskBlend" => {
                f.push(format!(
                    "a: \"{}\", b: \"{}\", feather: {}, strokes: [Circle(x: {}, y: 8.0, radius: {}, falloff: {}), Polyline(points: [(0.0, 0.0), (30.0, {})], radius: 2.0)]",
                    input(0),
                    input(1),
                    v!(&["0", "2"], &["1000000", "18446744073709551615"]),
                    v!(&["8.0"], FLOAT),
                    v!(&["5.0"], FLOAT),
                    v!(&["2.0"], FLOAT),
                    v!(&["20.0"], FLOAT)
                ));
                if hostile && rng.chance(0.1) {
                    f.push("mask: \"in.tif\"".into());
                }
            }
            "Erode" => {
                f.push(format!(
                    "input: \"{}\", k: {}, n: {}, deposition: {}, dt: {}, steps: {}, output: {}",
                    input(0),
                    v!(&["2e-5", "1e-4"], FLOAT),
                    v!(&["1.0", "1.0", "2.0"], FLOAT),
                    v!(&["0.0", "0.0", "0.5"], FLOAT),
                    v!(&["1000.0"], FLOAT),
                    v!(&["1", "3"], &["0", "100001", "18446744073709551615"]),
                    ["Height", "DrainageArea", "Erosion", "Deposition"][rng.below(4)]
                ));
                if rng.chance(0.2) {
                    f.push(format!("precipitation: \"{}\"", input(0)));
                }
                if rng.chance(0.3) {
                    f.push(format!("threshold_slope: {}", v!(&["0.5"], FLOAT)));
                }
            }
            "Tile" => f.push(format!(
                "input: \"{}\", size: {}",
                input(0),
                v!(&["16", "32"], SIZE)
            )),
            "Stitch" => f.push(format!(
                "tiles: \"{}\", method: {}, blend: {}",
                input(0),
                ["Cut", "Feather"][rng.below(2)],
                v!(&["0", "2"], &["8", "1000", "18446744073709551615"])
            )),
            "Export" => {
                f.push(format!("input: \"{}\", path: {}", input(0), v!(&own, PATH)));
                if rng.chance(0.3) {
                    f.push(format!("preview: {}", v!(&["\"p.png\""], PATH)));
                }
                if rng.chance(0.2) {
                    f.push(format!("metrics: {}", v!(&["\"m.json\""], PATH)));
                }
                if rng.chance(0.2) {
                    f.push(format!(
                        "sample_type: {}",
                        ["Float32", "Int16"][rng.below(2)]
                    ));
                }
                if rng.chance(0.15) {
                    let mask = if rng.chance(0.4) {
                        format!(
                            ", kind: Mask, bits: {}, name: {}",
                            v!(&["8", "16"], &["0", "12", "255"]),
                            v!(&["\"slope\""], &["\"\"", "\"../x\"", "\"a b\""])
                        )
                    } else {
                        String::new()
                    };
                    f.push(format!(
                        "tiles: (engine: {}, size: {}{mask})",
                        ["Unreal", "Unity"][rng.below(2)],
                        v!(&["33", "65", "127"], &["0", "8", "17", "1000000"])
                    ));
                }
                if rng.chance(0.1) {
                    f.push(format!("max_vertices: {}", v!(&["100", "10000"], INT)));
                }
                if rng.chance(0.1) {
                    f.push("cog: true".into());
                }
            }
            _ => unreachable!(),
        }
        let text = f.join(", ");
        small.push(
            kind == "Generate"
                || (matches!(kind, "Resample" | "Crop" | "Sketch")
                    && text.contains("width: 16,")
                    && text.contains("height: 16")),
        );
        nodes.push(format!("        \"n{i}\": {kind}({text}),"));
    }
    (
        format!(
            "Graph(\n    format: 1,\n    nodes: {{\n{}\n    }},\n)\n",
            nodes.join("\n")
        ),
        kinds,
    )
}
