//! The command line end to end: info, convert and preview on real data, and
//! bad input giving one clear line and its exit code (65 bad data, 74 I/O), never a panic.

use crate::common;

use std::path::Path;
use std::process::{Command, Output};

use styledem::heightfield::Heightfield;
use styledem::io::{self, Compression, SampleType, WriteOptions};

fn styledem(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_styledem"))
        .args(args)
        .output()
        .expect("styledem runs")
}

fn os(s: &str) -> &std::ffi::OsStr {
    std::ffi::OsStr::new(s)
}

/// Runs a command that must fail on bad input: exit 65 (EX_DATAERR), one
/// line naming the file and containing `expect`.
fn assert_bad_input(args: &[&std::ffi::OsStr], file: &Path, expect: &str) {
    assert_fails(args, file, expect, 65)
}

/// Runs a command that must fail with exit `code`, printing one line naming
/// the file and containing `expect`.
fn assert_fails(args: &[&std::ffi::OsStr], file: &Path, expect: &str, code: i32) {
    let out = styledem(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    let name = file.file_name().unwrap().to_string_lossy();
    assert!(err.contains(&*name), "names the file: {err}");
    assert!(err.contains(expect), "expected {expect:?} in: {err}");
}

/// A small uncompressed little-endian float32 TIFF and the offsets of its IFD entries.
fn small_tiff(dir: &Path) -> (std::path::PathBuf, Vec<u8>) {
    let path = dir.join("small.tif");
    let hf = Heightfield::filled(8, 8, 100.0, 1.0).unwrap();
    io::write(
        &hf,
        &path,
        &WriteOptions {
            sample_type: SampleType::Float32,
            compression: Compression::None,
            ..Default::default()
        },
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

/// Sets the value of a SHORT or LONG entry `tag` in the first IFD of a classic
/// little-endian TIFF.
fn patch_tag(bytes: &mut [u8], tag: u16, value: u32) {
    assert_eq!(&bytes[..2], b"II");
    let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes(bytes[ifd..ifd + 2].try_into().unwrap()) as usize;
    for k in 0..n {
        let e = ifd + 2 + 12 * k;
        if u16::from_le_bytes(bytes[e..e + 2].try_into().unwrap()) == tag {
            let ty = u16::from_le_bytes(bytes[e + 2..e + 4].try_into().unwrap());
            match ty {
                3 => bytes[e + 8..e + 10].copy_from_slice(&(value as u16).to_le_bytes()),
                4 => bytes[e + 8..e + 12].copy_from_slice(&value.to_le_bytes()),
                _ => panic!("tag {tag} has type {ty}"),
            }
            return;
        }
    }
    panic!("tag {tag} not found");
}

#[test]
fn info_convert_and_preview_on_a_real_tile() {
    let Some(tile) = common::srtm_tile("N36W114.tif") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = styledem(&[os("info"), tile.as_os_str()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("1201 × 1201") && text.contains("EPSG:4326"),
        "{text}"
    );
    assert!(text.contains("not square"), "{text}");

    // Square 90 m cells, then 540 m, with a preview.
    let sq = dir.path().join("sq.tif");
    let png = dir.path().join("sq.png");
    let out = styledem(&[
        os("convert"),
        tile.as_os_str(),
        sq.as_os_str(),
        os("--square"),
        os("--fill-voids"),
        os("--preview"),
        png.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let hf = io::read(&sq).unwrap();
    assert!(hf.has_square_cells() && hf.void_count() == 0);
    let (dx, _) = hf.ground_cell_size();
    assert!((dx - 92.5).abs() < 1.0, "{dx}");
    let coarse = dir.path().join("coarse.asc");
    let out = styledem(&[
        os("convert"),
        tile.as_os_str(),
        coarse.as_os_str(),
        os("--cell-size"),
        os("540"),
    ]);
    assert!(out.status.success());
    let c = io::read(&coarse).unwrap();
    assert!((c.ground_cell_size().1 - 540.0).abs() < 0.01);
    assert!((c.height() as f64 - 1201.0 * 92.5 / 540.0).abs() < 2.0);

    let out = styledem(&[os("info"), os("--json"), sq.as_os_str()]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["square_cells"], true);
    assert_eq!(v["voids"], 0);

    let prev = dir.path().join("p.png");
    let out = styledem(&[
        os("preview"),
        tile.as_os_str(),
        prev.as_os_str(),
        os("--max-size"),
        os("300"),
    ]);
    assert!(out.status.success());
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&prev).unwrap()));
    let info = dec.read_info().unwrap().info().clone();
    // Shown with square ground cells: narrower east–west by cos(36.5°).
    assert_eq!((info.height, info.color_type), (300, png::ColorType::Rgb));
    let want = 300.0 * 36.5f64.to_radians().cos();
    assert!((info.width as f64 - want).abs() <= 2.0, "{}", info.width);
}

#[test]
fn bad_files_give_one_line_and_their_exit_code() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let info = |p: &Path, expect: &str| assert_bad_input(&[os("info"), p.as_os_str()], p, expect);

    // A file that cannot be read is an I/O error (EX_IOERR).
    let missing = d.join("missing.tif");
    assert_fails(
        &[os("info"), missing.as_os_str()],
        &missing,
        "No such file",
        74,
    );
    let garbage = d.join("garbage.tif");
    std::fs::write(&garbage, b"this is not a tiff at all").unwrap();
    info(&garbage, "invalid TIFF");
    let xyz = d.join("terrain.xyz");
    std::fs::write(&xyz, b"1 2 3").unwrap();
    info(&xyz, "extension .xyz is not supported");

    let (_, bytes) = small_tiff(d);
    let jpeg = d.join("jpeg.tif");
    let mut b = bytes.clone();
    patch_tag(&mut b, 259, 7);
    std::fs::write(&jpeg, &b).unwrap();
    info(&jpeg, "compression JPEG is not supported");

    let huge = d.join("huge.tif");
    let mut b = bytes.clone();
    patch_tag(&mut b, 256, 65535);
    patch_tag(&mut b, 257, 65535);
    std::fs::write(&huge, &b).unwrap();
    info(&huge, "exceeds the limit");

    let truncated = d.join("truncated.tif");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let out = styledem(&[os("info"), truncated.as_os_str()]);
    assert_eq!(out.status.code(), Some(65));
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1);

    let asc = d.join("huge.asc");
    std::fs::write(
        &asc,
        "ncols 65536\nnrows 32768\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n",
    )
    .unwrap();
    info(&asc, "exceeds the limit");
    let short_asc = d.join("short.asc");
    std::fs::write(
        &short_asc,
        "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4\n",
    )
    .unwrap();
    info(&short_asc, "truncated");

    let hgt = d.join("N10E010.hgt");
    std::fs::write(&hgt, vec![0u8; 1000]).unwrap();
    info(&hgt, "neither an SRTM3");
    let noname = d.join("tile.hgt");
    std::fs::write(&noname, vec![0u8; 1201 * 1201 * 2]).unwrap();
    info(&noname, "position from its name");

    let raw = d.join("h.r16");
    std::fs::write(&raw, vec![0u8; 100]).unwrap();
    std::fs::write(
        d.join("h.r16.json"),
        r#"{"format":"styledem-heightmap","version":1,"width":4294967295,"height":4294967295,"min_m":0,"max_m":1,"cell_size_m":1}"#,
    )
    .unwrap();
    info(&raw, "exceeds the limit");

    let png = d.join("bad.png");
    std::fs::write(&png, b"\x89PNG\r\n\x1a\nnonsense").unwrap();
    info(&png, "invalid PNG");
}

#[test]
fn convert_refuses_an_unknown_output_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.jpg");
    let input = dir.path().join("missing.tif");
    assert_bad_input(
        &[os("convert"), input.as_os_str(), out.as_os_str()],
        &out,
        "not supported",
    );
}

/// `build --message-format json`: one JSON object a line on stdout, a
/// `node-finished` for every node, an `output` for every file written and a
/// last `build-finished`; a broken graph gives `success: false` with the
/// file, line and column. A second build reports every node cached.
#[test]
fn build_messages_are_json_lines() {
    let tmp = tempfile::tempdir().unwrap();
    let g = tmp.path().join("g.ron");
    std::fs::write(
        &g,
        r#"Graph(
    format: 1,
    nodes: {
        "s": Sketch(width: 16, height: 16, cell_size: 30.0, strokes: [Peak(x: 8.0, y: 8.0, elevation: 300.0, radius: 4.0)]),
        "small": Resample(input: "s", width: 8, height: 8),
        "out": Export(input: "small", path: "small.tif", preview: "small.png"),
    },
)"#,
    )
    .unwrap();
    let run = |g: &Path| {
        let o = styledem(&[
            os("build"),
            g.as_os_str(),
            os("--message-format"),
            os("json"),
        ]);
        let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
            .collect();
        (o.status.code(), lines)
    };
    let count = |lines: &[serde_json::Value], reason: &str| {
        lines.iter().filter(|l| l["reason"] == reason).count()
    };
    let (code, lines) = run(&g);
    assert_eq!(code, Some(0));
    assert_eq!(count(&lines, "node-finished"), 3, "{lines:?}");
    assert_eq!(count(&lines, "output"), 2, "{lines:?}");
    let last = lines.last().unwrap();
    assert_eq!(last["reason"], "build-finished");
    assert_eq!(last["success"], true);
    assert_eq!(last["computed"], 3);
    let (_, again) = run(&g);
    assert!(
        again
            .iter()
            .filter(|l| l["reason"] == "node-finished")
            .all(|l| l["status"] == "cached"),
        "{again:?}"
    );
    assert_eq!(again.last().unwrap()["computed"], 0);

    let bad = tmp.path().join("bad.ron");
    std::fs::write(
        &bad,
        "Graph(\n    format: 1,\n    nodes: { \"a\": Resampl(input: \"x\") },\n)",
    )
    .unwrap();
    let (code, lines) = run(&bad);
    assert_eq!(code, Some(65));
    let last = lines.last().unwrap();
    assert_eq!(last["success"], false, "{last}");
    assert_eq!(last["line"], 3, "{last}");
    assert_eq!(last["column"], 19, "{last}");
    assert!(
        last["file"].as_str().unwrap().ends_with("bad.ron"),
        "{last}"
    );
}

#[test]
fn set_edits_one_field_and_refuses_what_would_not_build() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    let text = "// my terrain\nGraph(\n    format: 1,\n    nodes: {\n        \"s\": Sketch(width: 8, height: 8, cell_size: 90.0), // flat\n        \"m\": Lerp(a: \"s\", b: \"s\", alpha: 0.5),\n        \"out\": Export(input: \"m\", path: \"o.tif\"),\n    },\n)\n";
    std::fs::write(&g, text).unwrap();
    let out = styledem(&[os("set"), g.as_os_str(), os("m.alpha"), os("0.25")]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let after = std::fs::read_to_string(&g).unwrap();
    assert_eq!(after, text.replace("alpha: 0.5", "alpha: 0.25"));
    // A wrong type, an unknown node, a missing input: refused, file kept.
    for (target, value) in [
        ("m.alpha", "\"x\""),
        ("nope.alpha", "1.0"),
        ("m.a", "\"gone\""),
    ] {
        let out = styledem(&[os("set"), g.as_os_str(), os(target), os(value)]);
        assert_eq!(out.status.code(), Some(65), "{target} {value}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("g.ron"));
        assert_eq!(std::fs::read_to_string(&g).unwrap(), after);
    }
    let out = styledem(&[os("graph"), g.as_os_str(), os("--json")]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["nodes"][1]["params"]["alpha"], 0.25);
    assert_eq!(v["nodes"][1]["inputs"], serde_json::json!(["s", "s"]));
}

#[test]
fn a_fifo_is_refused_not_waited_on() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.tif");
    let made = Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("skipping: mkfifo is not available");
        return;
    }
    // Reading it would block forever; the readers look before they open.
    assert_fails(
        &[os("info"), fifo.as_os_str()],
        &fifo,
        "not a regular file",
        74,
    );
    let g = dir.path().join("g.ron");
    std::fs::write(
        &g,
        "Graph(format: 1, nodes: { \"a\": Load(path: \"pipe.tif\"), \"o\": Export(input: \"a\", path: \"o.tif\") })",
    )
    .unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    assert_eq!(out.status.code(), Some(74));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a regular file"));
}

#[test]
fn int16_exports_and_sketches_refuse_what_they_cannot_hold() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    let graph = |elevation: &str| {
        format!(
            "Graph(format: 1, nodes: {{\n  \"s\": Sketch(width: 16, height: 16, cell_size: 90.0, strokes: [Peak(x: 8.0, y: 8.0, elevation: {elevation}, radius: 4.0)]),\n  \"o\": Export(input: \"s\", path: \"o.tif\", sample_type: Int16),\n}})"
        )
    };
    // 100 km high: clipped to 32,767 m before; now refused, nothing written.
    std::fs::write(&g, graph("100000.0")).unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(65), "{err}");
    assert!(
        err.contains("do not fit 16-bit integer samples") && err.contains("o.tif"),
        "{err}"
    );
    assert!(!dir.path().join("o.tif").exists());
    // A NaN elevation made void cells before; now `check` refuses it.
    std::fs::write(&g, graph("NaN")).unwrap();
    let out = styledem(&[os("check"), g.as_os_str()]);
    assert_eq!(out.status.code(), Some(65));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a finite number"));
    std::fs::write(&g, graph("3000.0")).unwrap();
    assert!(styledem(&[os("build"), g.as_os_str()]).status.success());
}

#[test]
fn a_cache_that_cannot_be_written_warns_and_builds() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(
        &g,
        "Graph(format: 1, nodes: { \"s\": Sketch(width: 8, height: 8, cell_size: 90.0, base: 5.0), \"o\": Export(input: \"s\", path: \"o.tif\") })",
    )
    .unwrap();
    // A file where the cache directory should be: nothing can be written there.
    let cache = dir.path().join("not-a-dir");
    std::fs::write(&cache, b"x").unwrap();
    let out = styledem(&[os("build"), g.as_os_str(), os("--cache"), cache.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning: node \"s\": cannot write the cache"),
        "{err}"
    );
    assert!(dir.path().join("o.tif").exists());
}

#[test]
fn a_heightmap_without_its_sidecar_loads_only_with_its_range_and_cells_stated() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A 4×4 RAW of codes 0, 4369, …, 65535 and no sidecar.
    let codes: Vec<u8> = (0..16u16).flat_map(|k| (k * 4369).to_le_bytes()).collect();
    std::fs::write(d.join("h.r16"), &codes).unwrap();
    let graph = |load: &str| {
        format!(
            "Graph(format: 1, nodes: {{\n  \"h\": {load},\n  \"o\": Export(input: \"h\", path: \"o.tif\"),\n}})"
        )
    };
    let g = d.join("g.ron");
    std::fs::write(&g, graph("Load(path: \"h.r16\")")).unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("h.r16") && err.contains("no sidecar"),
        "{err}"
    );
    assert!(!d.join("o.tif").exists());
    // A range that is not one: a located error from check.
    std::fs::write(
        &g,
        graph("Load(path: \"h.r16\", range: (5.0, 1.0), cell_size: 30.0)"),
    )
    .unwrap();
    let out = styledem(&[os("check"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("g.ron:2:") && err.contains("the first lower"),
        "{err}"
    );
    std::fs::write(
        &g,
        graph("Load(path: \"h.r16\", range: (100.0, 250.0), cell_size: 30.0)"),
    )
    .unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let hf = styledem::io::read(&d.join("o.tif")).unwrap();
    assert_eq!(hf.cell_size(), 30.0);
    assert_eq!((hf.get(0, 0), hf.get(3, 3)), (100.0, 250.0));
    // The CLI states them with flags.
    let out = styledem(&[
        os("info"),
        d.join("h.r16").as_os_str(),
        os("--range"),
        os("100,250"),
        os("--input-cell-size"),
        os("30"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A sidecar, once written, is part of the Load's key: the next build
    // reads it (the stated values still replace its range and cells).
    std::fs::write(&g, graph("Load(path: \"h.r16\")")).unwrap();
    std::fs::write(
        d.join("h.r16.json"),
        r#"{"format":"styledem-heightmap","version":1,"width":4,"height":4,"min_m":0,"max_m":1500,"cell_size_m":90}"#,
    )
    .unwrap();
    assert!(styledem(&[os("build"), g.as_os_str()]).status.success());
    let hf = styledem::io::read(&d.join("o.tif")).unwrap();
    assert_eq!((hf.get(3, 3), hf.cell_size()), (1500.0, 90.0));
    std::fs::write(
        d.join("h.r16.json"),
        r#"{"format":"styledem-heightmap","version":1,"width":4,"height":4,"min_m":0,"max_m":3000,"cell_size_m":90}"#,
    )
    .unwrap();
    assert!(styledem(&[os("build"), g.as_os_str()]).status.success());
    assert_eq!(
        styledem::io::read(&d.join("o.tif")).unwrap().get(3, 3),
        3000.0
    );
}

/// A node whose output would exceed the cell budget is refused before it
/// allocates (a Resample of a small tile to 0.5 m cells ran 22 s and took
/// 2 GB before); `--max-cells` sets the budget.
#[test]
fn grids_beyond_the_cell_budget_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(
        &g,
        "Graph(format: 1, nodes: { \"s\": Sketch(width: 100, height: 100, cell_size: 90.0, base: 5.0), \"r\": Resample(input: \"s\", cell_size: 0.5), \"o\": Export(input: \"r\", path: \"o.tif\") })",
    )
    .unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("\"r\"") && err.contains("18000×18000") && err.contains("--max-cells"),
        "{err}"
    );
    assert!(!dir.path().join("o.tif").exists());
    // A smaller budget refuses the sketch itself; the default builds it.
    std::fs::write(
        &g,
        "Graph(format: 1, nodes: { \"s\": Sketch(width: 100, height: 100, cell_size: 90.0, base: 5.0), \"o\": Export(input: \"s\", path: \"o.tif\") })",
    )
    .unwrap();
    let out = styledem(&[os("build"), g.as_os_str(), os("--max-cells"), os("5000")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("limit of 5000 cells"),
        "{err}"
    );
    assert!(styledem(&[os("build"), g.as_os_str()]).status.success());
}

/// Messages quote a bounded excerpt of what they name: a 5 MB path in a
/// graph gives a short message (the line and column, the path's start and
/// end), not megabytes.
#[test]
fn errors_quote_a_bounded_excerpt_of_a_huge_path() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    let long = "y".repeat(5_000_000);
    std::fs::write(
        &g,
        format!("Graph(format: 1, nodes: {{ \"a\": Load(path: \"{long}.tif\"), \"o\": Export(input: \"a\", path: \"o.tif\") }})"),
    )
    .unwrap();
    for cmd in ["build", "check"] {
        let out = styledem(&[os(cmd), g.as_os_str()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.len() < 4000, "{cmd}: {} bytes", err.len());
        if cmd == "build" {
            assert!(!out.status.success());
            assert!(
                err.contains("g.ron:1:")
                    && err.contains("characters left out")
                    && err.contains(".tif"),
                "{err}"
            );
        }
    }
}

#[test]
fn temporaries_left_by_killed_builds_are_swept_and_live_ones_kept() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(
        &g,
        "Graph(format: 1, nodes: { \"s\": Sketch(width: 8, height: 8, cell_size: 90.0, base: 5.0), \"o\": Export(input: \"s\", path: \"o.tif\") })",
    )
    .unwrap();
    let cache = dir.path().join("cache");
    // Process ids above Linux's largest (2^22) belong to no process.
    let dead = [
        cache.join("cas/00/.styledem-tmp.4194305.0"),
        cache.join("ac/.styledem-tmp.4194306.3"),
        dir.path().join(".o.tif.styledem-tmp.4194307.0"),
    ];
    // This test's own process is alive; a file of another tool is not ours.
    let kept = [
        dir.path()
            .join(format!(".o.tif.styledem-tmp.{}.0", std::process::id())),
        dir.path().join(".notes.tmp.4194308.1"),
    ];
    for p in dead.iter().chain(&kept) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, vec![0u8; 4096]).unwrap();
    }
    let out = styledem(&[os("build"), g.as_os_str(), os("--cache"), cache.as_os_str()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for p in &dead {
        assert!(!p.exists(), "{} was left", p.display());
    }
    for p in &kept {
        assert!(p.exists(), "{} was removed", p.display());
    }
    assert!(dir.path().join("o.tif").exists());
}

#[test]
fn completions_and_the_man_page_come_from_the_cli() {
    let out = styledem(&[os("completions"), os("bash")]);
    assert!(out.status.success());
    let script = String::from_utf8_lossy(&out.stdout);
    assert!(
        script.contains("_styledem") && script.contains("watch"),
        "{script}"
    );
    // A script bash can read.
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("styledem.bash");
    std::fs::write(&f, script.as_bytes()).unwrap();
    assert!(
        Command::new("bash")
            .arg("-n")
            .arg(&f)
            .status()
            .unwrap()
            .success()
    );
    let man = styledem(&[os("man")]);
    let man = String::from_utf8_lossy(&man.stdout);
    assert!(
        man.contains(".TH styledem 1") && man.contains("watch"),
        "{man}"
    );
    assert_eq!(
        styledem(&[os("completions"), os("nosuchshell")])
            .status
            .code(),
        Some(64),
        "a command line that does not parse is EX_USAGE"
    );
}

/// Every output file under `dir` (hidden files, the transaction's, left
/// out) with its digest.
fn output_set(dir: &Path) -> std::collections::BTreeMap<String, blake3::Hash> {
    let mut set = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if e.file_name().to_string_lossy().starts_with('.') {
                continue;
            }
            if e.file_type().unwrap().is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                set.insert(rel, blake3::hash(&std::fs::read(&p).unwrap()));
            }
        }
    }
    set
}

/// Hidden files of the transaction (journals, staged temporaries) under `dir`.
fn transaction_files(dir: &Path) -> Vec<String> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            } else if name.contains(io::commit::JOURNAL_MARK)
                || name.contains(io::commit::STAGED_MARK)
            {
                found.push(name);
            }
        }
    }
    found
}

#[test]
fn builds_killed_at_random_moments_leave_the_old_outputs_or_the_new() {
    // The example world of engine tiles (two Exports: eight tiles, two
    // world.json, a preview), in two versions whose every output differs.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("data")).unwrap();
    std::fs::copy(
        root.join("graphs/data/N28E083-annapurna.tif"),
        dir.path().join("data/N28E083-annapurna.tif"),
    )
    .unwrap();
    let text = std::fs::read_to_string(root.join("graphs/world-tiles.ron")).unwrap();
    assert!(text.contains("x: 100,"));
    let versions = [text.clone(), text.replace("x: 100,", "x: 140,")];
    let g = dir.path().join("world.ron");
    let out = dir.path().join("out");
    let build = |v: usize| {
        std::fs::write(&g, &versions[v]).unwrap();
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .args([os("build"), g.as_os_str(), os("-j"), os("1")])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let mut sets = Vec::new();
    let mut full = std::time::Duration::ZERO;
    for v in [0, 1, 0] {
        let t = std::time::Instant::now();
        assert!(build(v).wait().unwrap().success());
        full = full.max(t.elapsed());
        sets.push(output_set(&out));
    }
    let (old, new) = (&sets[0], &sets[1]);
    assert_eq!(&sets[2], old, "a build of the same graph is the same set");
    assert_eq!(old.len(), 11, "{old:?}");
    let differ = old.iter().filter(|(k, d)| new.get(*k) != Some(d)).count();
    assert!(
        differ >= 9,
        "only {differ} files differ between the versions"
    );

    // Kill moments spread over a whole (cached) build and a little beyond,
    // from a fixed sequence.
    let mut state = 0x6b11u64;
    let mut next = || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        (z ^ (z >> 31)) as f64 / u64::MAX as f64
    };
    let mut now = 0;
    let (mut kept, mut replaced, mut rolled) = (0, 0, 0);
    for trial in 0..20 {
        let target = 1 - now;
        let mut child = build(target);
        std::thread::sleep(full.mul_f64(1.2 * next()));
        let _ = child.kill();
        child.wait().unwrap();
        // Whatever the moment, each file is whole: the old one or the new.
        let seen = output_set(&out);
        for (k, d) in &seen {
            assert!(
                old.get(k) == Some(d) || new.get(k) == Some(d),
                "trial {trial}: {k} is neither version"
            );
        }
        // Finishing what the killed build left gives one whole set.
        // (The graph's directory is the output directory; its Exports
        // write under out/.)
        let pending = !transaction_files(dir.path()).is_empty();
        io::commit::recover(dir.path());
        assert!(
            transaction_files(dir.path()).is_empty(),
            "trial {trial}: {:?} left after recovery",
            transaction_files(dir.path())
        );
        let after = output_set(&out);
        let sets = [old, new];
        let whole = if &after == sets[now] {
            now
        } else if &after == sets[target] {
            target
        } else {
            let mixed: Vec<&String> = after
                .iter()
                .filter(|(k, d)| sets[now].get(*k) != Some(d))
                .map(|(k, _)| k)
                .collect();
            panic!("trial {trial}: a mix of both versions (changed: {mixed:?})");
        };
        match (whole == target, pending && seen != after) {
            (_, true) => rolled += 1,
            (true, false) => replaced += 1,
            (false, false) => kept += 1,
        }
        now = whole;
    }
    eprintln!(
        "20 kills: {kept} left the old set, {replaced} the new, {rolled} were finished by recovery"
    );
    // The next build completes and leaves no temporary behind.
    assert!(build(1 - now).wait().unwrap().success());
    assert_eq!(&output_set(&out), [old, new][1 - now]);
    assert!(transaction_files(dir.path()).is_empty());
}

#[test]
fn check_refuses_windows_and_patches_no_grid_can_have() {
    // `check` reads no input, so these are refused from the graph alone,
    // at their field (before: `check` passed them and `build` refused).
    let dir = tempfile::tempdir().unwrap();
    for (node, field, expect) in [
        (
            "Crop(input: \"a\", x: 18446744073709551615, y: 0, width: 2, height: 2)",
            "x: ",
            "lies beyond any grid",
        ),
        (
            "Crop(input: \"a\", x: 0, y: 0, width: 4294967296, height: 4294967296)",
            "width: ",
            "exceeds the limit",
        ),
        (
            "Tile(input: \"a\", size: 1000000)",
            "size: ",
            "exceeds the limit",
        ),
    ] {
        let text = format!(
            "Graph(format: 1, nodes: {{\n  \"a\": Load(path: \"in.tif\"),\n  \"b\": {node},\n}})\n"
        );
        let g = dir.path().join("g.ron");
        std::fs::write(&g, &text).unwrap();
        let out = styledem(&[os("check"), g.as_os_str()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(65), "{node}: {err}");
        let col = text.lines().nth(2).unwrap().find(field).unwrap() + field.len() + 1;
        assert!(err.contains(&format!("g.ron:3:{col}:")), "{node}: {err}");
        assert!(err.contains(expect), "{node}: {err}");
    }
}

#[test]
fn a_tiff_tag_claiming_more_values_than_the_file_holds_is_refused_before_allocating() {
    // Found by fuzzing the build path: ModelPixelScale claiming 2^27
    // doubles made the TIFF decoder allocate 4 GB for the tag. Any tag:
    // here StripByteCounts.
    let dir = tempfile::tempdir().unwrap();
    let (path, mut bytes) = small_tiff(dir.path());
    let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes(bytes[ifd..ifd + 2].try_into().unwrap()) as usize;
    let e = (0..n)
        .map(|k| ifd + 2 + 12 * k)
        .find(|&e| u16::from_le_bytes(bytes[e..e + 2].try_into().unwrap()) == 279)
        .expect("the writer gives StripByteCounts");
    bytes[e + 4..e + 8].copy_from_slice(&(1u32 << 27).to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    assert_bad_input(
        &[os("info"), path.as_os_str()],
        &path,
        "claims 134217728 values",
    );
}

/// An Erode graph on a sketch, with `fields` added to the Erode node.
fn erode_graph(fields: &str, extra: &str) -> String {
    format!(
        "Graph(format: 1, nodes: {{\n  \"s\": Sketch(width: 48, height: 40, cell_size: 90.0, base: 100.0, strokes: [Ridge(points: [(4.0, 30.0, 300.0), (40.0, 10.0, 900.0)], width: 3.0), Basin(x: 30.0, y: 28.0, elevation: 80.0, radius: 4.0)]),\n{extra}  \"e\": Erode(input: \"s\"{fields}),\n  \"o\": Export(input: \"e\", path: \"e.tif\"),\n}})\n"
    )
}

#[test]
fn erode_refuses_bad_parameters_at_their_field() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    let voids = dir.path().join("voids.tif");
    let mut hf = Heightfield::filled(48, 40, 1.0, 90.0).unwrap();
    hf.data_mut()[5 * 48 + 7] = f32::NAN;
    io::write(&hf, &voids, &WriteOptions::default()).unwrap();
    let rain = "  \"rain\": Load(path: \"voids.tif\"),\n";
    for (fields, extra, field, expect, cmd) in [
        (", k: -1e-5", "", "k: ", "k must be ≥ 0", "check"),
        (", dt: 0.0", "", "dt: ", "dt must be > 0", "check"),
        (", n: NaN", "", "n: ", "n must be a finite number", "check"),
        (
            ", n: 9.0",
            "",
            "n: ",
            "n must be between 0.5 and 4",
            "check",
        ),
        (", steps: 0", "", "steps: ", "steps must be 1 to", "check"),
        (
            ", diffusion: -1.0",
            "",
            "diffusion: ",
            "diffusion must be ≥ 0",
            "check",
        ),
        (
            ", n: 2.0, deposition: 1.0",
            "",
            "deposition: ",
            "deposition is solved for n = 1 only",
            "check",
        ),
        (
            ", threshold_slope: -0.5",
            "",
            "threshold_slope: ",
            "threshold_slope must be ≥ 0",
            "check",
        ),
        (
            ", precipitation: \"rain\"",
            rain,
            "precipitation: ",
            "cell (7, 5) is NaN (a void)",
            "build",
        ),
    ] {
        let text = erode_graph(fields, extra);
        std::fs::write(&g, &text).unwrap();
        let out = styledem(&[os(cmd), g.as_os_str()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(65), "{fields}: {err}");
        let (line, l) = text
            .lines()
            .enumerate()
            .find(|(_, l)| l.contains("Erode("))
            .unwrap();
        let col = l.find(field).unwrap() + field.len() + 1;
        assert!(
            err.contains(&format!("g.ron:{}:{col}:", line + 1))
                && err.contains("node \"e\" (Erode)"),
            "{fields}: {err}"
        );
        assert!(err.contains(expect), "{fields}: {err}");
    }
    // A geographic grid straight from its file has cells of other sizes
    // east–west and north–south.
    let crop = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs/data/N36W114-crop.tif");
    std::fs::write(
        &g,
        format!(
            "Graph(format: 1, nodes: {{\n  \"d\": Load(path: {:?}),\n  \"f\": FillVoids(input: \"d\"),\n  \"e\": Erode(input: \"f\"),\n  \"o\": Export(input: \"e\", path: \"e.tif\"),\n}})\n",
            crop.display().to_string()
        ),
    )
    .unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(65), "{err}");
    assert!(
        err.contains("g.ron:4:21:") && err.contains("erosion needs square cells"),
        "{err}"
    );
}

#[test]
fn erode_cuts_valleys_and_its_layers_account_for_the_change() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    let layers = "  \"area\": Erode(input: \"s\", output: DrainageArea),\n  \"cut\": Erode(input: \"s\", output: Erosion),\n  \"laid\": Erode(input: \"s\", output: Deposition),\n  \"oa\": Export(input: \"area\", path: \"area.tif\"),\n  \"oc\": Export(input: \"cut\", path: \"cut.tif\"),\n  \"ol\": Export(input: \"laid\", path: \"laid.tif\"),\n  \"os\": Export(input: \"s\", path: \"s.tif\"),\n";
    std::fs::write(&g, erode_graph("", layers)).unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read = |n: &str| io::read(&dir.path().join(n)).unwrap();
    let (s, e, area, cut, laid) = (
        read("s.tif"),
        read("e.tif"),
        read("area.tif"),
        read("cut.tif"),
        read("laid.tif"),
    );
    // Height = input − erosion + deposition, cell for cell (no uplift).
    for i in 0..s.data().len() {
        let want = s.data()[i] - cut.data()[i] + laid.data()[i];
        assert!((e.data()[i] - want).abs() < 1e-3, "cell {i}");
        assert!(cut.data()[i] >= 0.0 && laid.data()[i] >= 0.0);
    }
    assert!(
        cut.data().iter().cloned().fold(0.0, f32::max) > 1.0,
        "nothing was cut"
    );
    // Every cell drains at least itself; the outlets drain everything.
    let cell = 90.0f32 * 90.0;
    assert!(area.data().iter().all(|&a| a >= cell * 0.999));
    let edge_sum: f64 = (0..s.data().len())
        .filter(|&i| styledem::terrain::hydrology::is_edge(48, 40, i))
        .map(|i| area.data()[i] as f64)
        .sum();
    assert!(
        (edge_sum / (48.0 * 40.0 * cell as f64) - 1.0).abs() < 1e-3,
        "{edge_sum}"
    );
    // Erosion drains the sketch's closed basin.
    let before = styledem::terrain::drainage::drainage(&s);
    let after = styledem::terrain::drainage::drainage(&e);
    assert!(
        after.breaching_m3_per_km2 < 0.5 * before.breaching_m3_per_km2,
        "{before:?} {after:?}"
    );
}

/// An Export whose path is an existing directory fails at that node, before
/// the build commits anything: the other export is not written either, and
/// the directory is left as it was.
#[test]
fn an_export_onto_a_directory_is_a_located_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _) = small_tiff(dir.path());
    std::fs::create_dir(dir.path().join("o.png")).unwrap();
    std::fs::write(dir.path().join("o.png/mine.txt"), b"mine").unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(
        &g,
        r#"Graph(format: 1, nodes: {
    "in": Load(path: "small.tif"),
    "a": Export(input: "in", path: "a.tif"),
    "e": Export(input: "in", path: "o.png"),
})"#,
    )
    .unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    // A file that cannot be written: EX_IOERR.
    assert_eq!(out.status.code(), Some(74), "{err}");
    assert!(
        err.contains("node \"e\" (Export)") && err.contains("is a directory"),
        "{err}"
    );
    assert!(!dir.path().join("a.tif").exists());
    assert_eq!(
        std::fs::read(dir.path().join("o.png/mine.txt")).unwrap(),
        b"mine"
    );
}

/// `Export(cog: true)` writes a tiled GeoTIFF with overviews that reads
/// back to the same heights; on a path that is not a GeoTIFF, `check`
/// refuses it at the field.
#[test]
fn cog_exports_read_back_and_need_a_tif_path() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("in.tif");
    let hf = Heightfield::new(
        700,
        600,
        (0..700 * 600).map(|i| (i % 997) as f32 * 0.5).collect(),
        30.0,
    )
    .unwrap();
    io::write(&hf, &src, &WriteOptions::default()).unwrap();
    let g = dir.path().join("g.ron");
    let graph = |path: &str| {
        format!(
            "Graph(format: 1, nodes: {{\n    \"in\": Load(path: \"in.tif\"),\n    \"e\": Export(input: \"in\", path: \"{path}\", cog: true),\n}})"
        )
    };
    std::fs::write(&g, graph("c.tif")).unwrap();
    let out = styledem(&[os("build"), g.as_os_str()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(dir.path().join("c.tif")).unwrap();
    assert!(String::from_utf8_lossy(&bytes[8..200]).contains("LAYOUT=IFDS_BEFORE_DATA"));
    assert_eq!(
        io::read(&dir.path().join("c.tif")).unwrap().data(),
        hf.data()
    );
    let text = graph("c.png");
    std::fs::write(&g, &text).unwrap();
    let out = styledem(&[os("check"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(65), "{err}");
    let col = text.lines().nth(2).unwrap().find("cog: ").unwrap() + "cog: ".len() + 1;
    assert!(
        err.contains(&format!("g.ron:3:{col}:")) && err.contains("cog applies to a GeoTIFF"),
        "{err}"
    );
}

/// Exit codes follow sysexits.h: a command line that does not parse (or
/// names a wrong combination) is 64, help and version 0; `--help` lists
/// the codes.
#[test]
fn usage_errors_exit_64_and_help_lists_the_codes() {
    let code = |args: &[&str]| {
        let a: Vec<&std::ffi::OsStr> = args.iter().map(|s| os(s)).collect();
        styledem(&a).status.code()
    };
    assert_eq!(code(&["build"]), Some(64));
    assert_eq!(code(&["frobnicate"]), Some(64));
    assert_eq!(code(&["info", "--no-such-flag", "x.tif"]), Some(64));
    assert_eq!(code(&[]), Some(64));
    assert_eq!(code(&["--version"]), Some(0));
    let dir = tempfile::tempdir().unwrap();
    let (tif, _) = small_tiff(dir.path());
    let png = dir.path().join("o.png");
    let out = styledem(&[os("convert"), tif.as_os_str(), png.as_os_str(), os("--cog")]);
    assert_eq!(out.status.code(), Some(64));
    assert!(!png.exists());
    let help = styledem(&[os("--help")]);
    assert_eq!(help.status.code(), Some(0));
    let text = String::from_utf8_lossy(&help.stdout);
    for c in ["64", "65", "74", "--locked"] {
        assert!(text.contains(c), "{c}: {text}");
    }
}

/// `-q` prints nothing on success; `-v` also names the cached nodes and
/// unchanged outputs; the library's long calls report their progress
/// (what the bars draw) up to done = total.
#[test]
fn quiet_verbose_and_progress() {
    let dir = tempfile::tempdir().unwrap();
    let (tif, _) = small_tiff(dir.path());
    let g = dir.path().join("g.ron");
    std::fs::write(
        &g,
        "Graph(format: 1, nodes: {\n  \"in\": Load(path: \"small.tif\"),\n  \"f\": FillVoids(input: \"in\"),\n  \"o\": Export(input: \"f\", path: \"o.tif\"),\n})",
    )
    .unwrap();
    let quiet = styledem(&[os("build"), g.as_os_str(), os("-q")]);
    assert!(quiet.status.success());
    assert_eq!(String::from_utf8_lossy(&quiet.stderr), "");
    let verbose = styledem(&[os("-v"), os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&verbose.stderr);
    assert!(
        err.contains("cached in (Load)") && err.contains("unchanged ") && err.contains("built "),
        "{err}"
    );
    let plain = styledem(&[os("build"), g.as_os_str()]);
    let err = String::from_utf8_lossy(&plain.stderr);
    assert!(
        !err.contains("cached in") && !err.contains("unchanged") && err.contains("built "),
        "{err}"
    );

    // Progress of cutting a dataset: every tile reported, ending at total.
    let reports = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let r = reports.clone();
    let mut inputs = Vec::new();
    for k in 0..3 {
        let p = dir.path().join(format!("t{k}.tif"));
        let hf = Heightfield::new(
            64,
            64,
            (0..64 * 64)
                .map(|i| ((i * (k + 3)) % 97) as f32 * 3.0)
                .collect(),
            90.0,
        )
        .unwrap();
        io::write(&hf, &p, &WriteOptions::default()).unwrap();
        inputs.push(p);
    }
    let options = styledem::dataset::DatasetOptions {
        cell_size: 90.0,
        size: 32,
        stride: 32,
        max_void_fraction: 0.1,
        max_sea_fraction: 0.5,
        min_relief_m: 1.0,
        exclude: vec![],
        progress: styledem::progress::Progress::new(move |stage, done, total| {
            r.lock().unwrap().push((stage.to_string(), done, total));
        }),
    };
    let ds = styledem::dataset::build(&inputs, &options).unwrap();
    assert!(!ds.patches.is_empty());
    let got = reports.lock().unwrap().clone();
    assert_eq!(got.first(), Some(&("tiles".to_string(), 0, 3)));
    let mut done: Vec<u64> = got.iter().map(|r| r.1).collect();
    done.sort();
    assert_eq!(done, [0, 1, 2, 3]);
    drop(tif);
}
