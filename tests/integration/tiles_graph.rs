//! Tile → Retarget (tile by tile) → Stitch in a graph: untouched tiles stitch
//! back to the input exactly, and editing one corner of the input recomputes
//! only the tiles that hold it (the build report counts tiles computed and
//! cached per node).

use crate::common;

use std::path::Path;
use std::process::Command;

use styledem::Heightfield;
use styledem::io::{self, WriteOptions};

const GRAPH: &str = r#"Graph(
    format: 1,
    nodes: {
        "dem":      Load(path: "in.tif"),
        "ref":      Load(path: "ref.tif"),
        "tiles":    Tile(input: "dem", size: 64),
        "refs":     Tile(input: "ref", size: 64),
        "matched":  Retarget(input: "tiles", reference: "refs"),
        "back":     Stitch(tiles: "tiles"),
        "joined":   Stitch(tiles: "matched", method: Cut, blend: 2),
        "feather":  Stitch(tiles: "matched", method: Feather),
        "out_back": Export(input: "back", path: "back.tif"),
        "out_join": Export(input: "joined", path: "joined.tif"),
        "out_fth":  Export(input: "feather", path: "feather.tif"),
        "breached": Breach(input: "joined"),
        "filled":   FillDepressions(input: "joined"),
        "out_br":   Export(input: "breached", path: "breached.tif", metrics: "joined-metrics.json"),
        "out_fl":   Export(input: "filled", path: "filled.tif"),
    },
)
"#;

fn terrain(w: usize, h: usize, phase: f32) -> Heightfield {
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            500.0 + 300.0 * (x * 0.05 + phase).sin() * (y * 0.04).cos() + 2.0 * x
        })
        .collect();
    Heightfield::new(w, h, data, 90.0).unwrap()
}

fn build(root: &Path) -> serde_json::Value {
    common::build_report_ok(&root.join("g.ron"), &[])
}

fn node<'a>(report: &'a serde_json::Value, id: &str) -> &'a serde_json::Value {
    common::report_node(report, id)
}

#[test]
fn tiles_stitch_back_exactly_and_recompute_only_edited_tiles() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let input = terrain(200, 150, 0.0);
    io::write(&input, &root.join("in.tif"), &WriteOptions::default()).unwrap();
    io::write(
        &terrain(200, 150, 1.3),
        &root.join("ref.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    std::fs::write(root.join("g.ron"), GRAPH).unwrap();

    let first = build(&root);
    // 200×150 in 64² tiles: k = 4 × 3, so 7 × 5 = 35 patches.
    assert_eq!(node(&first, "matched")["patches"]["computed"], 35);
    assert_eq!(node(&first, "matched")["patches"]["cached"], 0);
    let back = io::read(&root.join("back.tif")).unwrap();
    assert_eq!(
        back.data(),
        input.data(),
        "untouched tiles stitch back exactly"
    );
    let joined = io::read(&root.join("joined.tif")).unwrap();
    assert_eq!((joined.width(), joined.height()), (200, 150));
    assert!(joined.data().iter().all(|v| v.is_finite()));
    // Filling only raises cells; the metrics file is the breached DEM's.
    let breached = io::read(&root.join("breached.tif")).unwrap();
    let filled = io::read(&root.join("filled.tif")).unwrap();
    let (mut lowered, mut raised) = (0, 0);
    for ((b, f), j) in breached.data().iter().zip(filled.data()).zip(joined.data()) {
        assert!(f >= j, "filling only raises");
        lowered += (b < j) as usize;
        raised += (b > j) as usize;
    }
    // Breaching lowers channels (and raises single-cell pits to their lowest
    // neighbour, as RichDEM does); the result drains completely.
    assert!(
        lowered > raised && raised > 0,
        "lowered {lowered}, raised {raised}"
    );
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("joined-metrics.json")).unwrap()).unwrap();
    assert_eq!(m["breach_volume_m3"], 0.0);
    assert_eq!(m["fill_volume_m3"], 0.0);
    assert_eq!(m["width"], 200);

    // Edit the top-left corner: only the tile holding it is matched again.
    let mut edited = input.clone();
    for y in 0..10 {
        for x in 0..10 {
            edited.set(x, y, 2000.0);
        }
    }
    io::write(&edited, &root.join("in.tif"), &WriteOptions::default()).unwrap();
    let second = build(&root);
    let m = node(&second, "matched");
    assert_eq!(m["status"], "computed");
    assert_eq!(m["patches"]["computed"], 1, "{m}");
    assert_eq!(m["patches"]["cached"], 34);
    let back = io::read(&root.join("back.tif")).unwrap();
    assert_eq!(back.data(), edited.data());
}

#[test]
fn tiles_are_typed() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    io::write(
        &terrain(70, 70, 0.0),
        &root.join("in.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    io::write(
        &terrain(70, 70, 1.0),
        &root.join("ref.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    // Retarget of tiles against a heightfield, and exporting tiles, are refused.
    let g = GRAPH.replace(r#"reference: "refs""#, r#"reference: "ref""#);
    std::fs::write(root.join("g.ron"), g).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("check")
        .arg(root.join("g.ron"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        e.contains("input and reference are a tiling and a heightfield"),
        "{e}"
    );
    let g = GRAPH.replace(r#"Export(input: "back""#, r#"Export(input: "tiles""#);
    std::fs::write(root.join("g.ron"), g).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("check")
        .arg(root.join("g.ron"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("needs a heightfield but \"tiles\" (Tile) produces a tiling"),
        "{e}"
    );
}

#[test]
fn mask_blend_takes_an_image_mask_and_strokes() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let flat = |v: f32| Heightfield::new(40, 30, vec![v; 1200], 90.0).unwrap();
    io::write(&flat(0.0), &root.join("a.tif"), &WriteOptions::default()).unwrap();
    io::write(&flat(100.0), &root.join("b.tif"), &WriteOptions::default()).unwrap();
    // An 8-bit mask at half the size: white on the right half.
    let (mw, mh) = (20u32, 15u32);
    let pixels: Vec<u8> = (0..mw * mh)
        .map(|i| if i % mw >= 10 { 255 } else { 0 })
        .collect();
    let file = std::fs::File::create(root.join("mask.png")).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), mw, mh);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .unwrap()
        .write_image_data(&pixels)
        .unwrap();
    let graph = r#"Graph(
        format: 1,
        nodes: {
            "a": Load(path: "a.tif"),
            "b": Load(path: "b.tif"),
            "m": MaskBlend(a: "a", b: "b", mask: "mask.png",
                           strokes: [Circle(x: 5.0, y: 5.0, radius: 2.0, falloff: 0.0)]),
            "f": MaskBlend(a: "a", b: "b", mask: "mask.png", feather: 4),
            "out": Export(input: "m", path: "m.tif"),
            "out_f": Export(input: "f", path: "f.tif"),
        },
    )"#;
    std::fs::write(root.join("g.ron"), graph).unwrap();
    build(&root);
    let m = io::read(&root.join("m.tif")).unwrap();
    assert!(m.get(2, 20).abs() < 1e-3, "black keeps a");
    assert!((m.get(37, 20) - 100.0).abs() < 1e-3, "white takes b");
    assert!(
        (m.get(5, 5) - 100.0).abs() < 1e-3,
        "the stroke paints over the mask"
    );
    let f = io::read(&root.join("f.tif")).unwrap();
    let edge = f.get(20, 20);
    assert!(edge > 10.0 && edge < 90.0, "feathered edge {edge}");
    assert!(f.get(2, 20).abs() < 1e-3);
}

#[test]
fn engine_tiles_share_edges_and_one_range_and_rebuilds_rewrite_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    io::write(
        &terrain(300, 200, 0.3),
        &root.join("in.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    std::fs::write(
        root.join("g.ron"),
        r#"Graph(
    format: 1,
    nodes: {
        "dem": Load(path: "in.tif"),
        "ue":  Export(input: "dem", path: "ue", tiles: (engine: Unreal, size: 127)),
        "un":  Export(input: "dem", path: "un", tiles: (engine: Unity, size: 129, range: (0.0, 2000.0))),
    },
)"#,
    )
    .unwrap();
    let report = build(root);
    let world: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("ue/world.json")).unwrap()).unwrap();
    // 299 / 126 → 3 across, 199 / 126 → 2 down.
    assert_eq!(
        (world["tiles_x"].as_u64(), world["tiles_y"].as_u64()),
        (Some(3), Some(2))
    );
    let read = |p: &Path| {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        r.next_frame(&mut buf).unwrap();
        buf.chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect::<Vec<u16>>()
    };
    let (a, b) = (
        read(&root.join("ue/heightmap_x0_y0.png")),
        read(&root.join("ue/heightmap_x1_y0.png")),
    );
    for y in 0..127 {
        assert_eq!(a[y * 127 + 126], b[y * 127], "shared edge, row {y}");
    }
    // One range across tiles: the codes map back to the input's heights.
    let dem = terrain(300, 200, 0.3);
    let (lo, hi) = (
        world["min_m"].as_f64().unwrap(),
        world["max_m"].as_f64().unwrap(),
    );
    let st = dem.stats();
    assert_eq!((lo as f32, hi as f32), (st.min, st.max));
    let z = |c: u16| lo + c as f64 / 65535.0 * (hi - lo);
    let (x, y) = (126 + 40, 77);
    let got = z(b[y * 127 + 40]);
    assert!(
        (got - dem.get(x, y) as f64).abs() <= (hi - lo) / 65535.0,
        "{got}"
    );
    // Unity: little-endian RAW of 129² samples, the given range.
    let raw = std::fs::read(root.join("un/heightmap_0_0.raw")).unwrap();
    assert_eq!(raw.len(), 129 * 129 * 2);
    let unity: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("un/world.json")).unwrap()).unwrap();
    assert_eq!(unity["unity"]["terrain_height_m"], 2000.0);
    assert_eq!(report["outputs"].as_array().unwrap().len(), 6 + 1 + 6 + 1);
    // A rebuild writes nothing.
    let again = build(root);
    assert!(
        again["outputs"]
            .as_array()
            .unwrap()
            .iter()
            .all(|o| o["status"] == "unchanged"),
        "{again}"
    );
    // A size the engine does not take is a located error.
    let g = std::fs::read_to_string(root.join("g.ron"))
        .unwrap()
        .replace("size: 127", "size: 128");
    std::fs::write(root.join("g.ron"), g).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("build")
        .arg(root.join("g.ron"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("1009") && e.contains("g.ron:5:"),
        "{e}"
    );
}

/// A smaller world removes the tiles the last export wrote and no longer
/// does (by its `world.json`'s list), and nothing else: not a tile-named
/// file the export never wrote, not a file a hand-edited list names.
#[test]
fn a_smaller_world_removes_only_the_tiles_its_last_export_wrote() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    io::write(
        &terrain(300, 200, 0.3),
        &root.join("in.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    let graph = |size: usize| {
        format!(
            r#"Graph(format: 1, nodes: {{
                "dem": Load(path: "in.tif"),
                "small": Resample(input: "dem", width: {size}, height: {size}),
                "ue": Export(input: "small", path: "ue", tiles: (engine: Unreal, size: 127)),
            }})"#
        )
    };
    std::fs::write(root.join("g.ron"), graph(300)).unwrap();
    build(root);
    let tile = |x: usize, y: usize| root.join(format!("ue/heightmap_x{x}_y{y}.png"));
    assert!(tile(2, 2).exists());
    // Files of the same pattern the export did not write.
    std::fs::write(tile(9, 9), b"mine").unwrap();
    std::fs::write(root.join("ue/notes.txt"), b"mine").unwrap();
    std::fs::write(root.join("g.ron"), graph(120)).unwrap();
    let report = build(root);
    assert!(tile(0, 0).exists() && !tile(1, 0).exists() && !tile(2, 2).exists());
    assert!(tile(9, 9).exists() && root.join("ue/notes.txt").exists());
    let removed = report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| o["status"] == "removed")
        .count();
    assert_eq!(removed, 8, "{report}");
    let world: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("ue/world.json")).unwrap()).unwrap();
    assert_eq!(world["files"], serde_json::json!(["heightmap_x0_y0.png"]));
    // A list edited to name other files (or paths) removes none of them.
    let mut edited = world.clone();
    edited["files"] = serde_json::json!(["heightmap_x0_y0.png", "../in.tif", "notes.txt"]);
    std::fs::write(root.join("ue/world.json"), edited.to_string()).unwrap();
    build(root);
    assert!(root.join("in.tif").exists() && root.join("ue/notes.txt").exists());
}

/// Unity tiles of earlier versions (`heightmap_x{X}_y{Y}.raw`, north row
/// first) are replaced: the export writes `heightmap_{X}_{Z}.raw` and
/// removes the old files its directory's `world.json` lists.
#[test]
fn unity_tiles_of_the_earlier_naming_are_replaced() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    io::write(
        &terrain(200, 120, 0.3),
        &root.join("in.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    std::fs::create_dir(root.join("un")).unwrap();
    let old = ["heightmap_x0_y0.raw", "heightmap_x1_y0.raw"];
    for f in old {
        std::fs::write(root.join("un").join(f), b"old").unwrap();
    }
    std::fs::write(
        root.join("un/world.json"),
        serde_json::json!({"format": "styledem-engine-tiles", "files": old}).to_string(),
    )
    .unwrap();
    std::fs::write(
        root.join("g.ron"),
        r#"Graph(format: 1, nodes: {
            "dem": Load(path: "in.tif"),
            "un": Export(input: "dem", path: "un", tiles: (engine: Unity, size: 129)),
        })"#,
    )
    .unwrap();
    build(root);
    for f in old {
        assert!(!root.join("un").join(f).exists(), "{f} left");
    }
    let world: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("un/world.json")).unwrap()).unwrap();
    assert_eq!(
        world["files"],
        serde_json::json!(["heightmap_0_0.raw", "heightmap_1_0.raw"])
    );
    let cell = world["cell_size_m"].as_f64().unwrap();
    assert_eq!(world["tiles"][1]["position_m"][0], 128.0 * cell);
    assert!(root.join("un/heightmap_1_0.raw").exists());
}

/// A derived layer exported as engine masks: 8-bit grayscale PNGs named as
/// the engine's heightmaps with the mask's name, north row first for both
/// engines, the codes spanning the given range; each sample is the layer's
/// value at the place the engine puts it (Unity's tiles counted from the
/// south), and `world.json` says what the tiles hold.
#[test]
fn maps_export_as_engine_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let dem = terrain(200, 130, 0.3);
    io::write(&dem, &root.join("in.tif"), &WriteOptions::default()).unwrap();
    std::fs::write(
        root.join("g.ron"),
        r#"Graph(format: 1, nodes: {
            "dem": Load(path: "in.tif"),
            "high": Maps(input: "dem", layer: HeightBand(lo: 600.0, hi: 5000.0, feather: 100.0)),
            "ue": Export(input: "high", path: "ue", tiles: (engine: Unreal, size: 127, kind: Mask, name: "snow", range: (0.0, 1.0))),
            "un": Export(input: "high", path: "un", tiles: (engine: Unity, size: 129, kind: Mask, bits: 16, name: "snow", range: (0.0, 1.0))),
        })"#,
    )
    .unwrap();
    build(root);
    let band = |z: f32| ((z - 500.0) / 100.0).clamp(0.0, 1.0);
    let decode = |p: &Path| {
        let mut r = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()))
            .read_info()
            .unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        (info.width as usize, info.bit_depth, buf)
    };
    // Unreal: 2 × 2 tiles of 127, 8-bit; tile (1, 1) starts at (126, 126).
    let (t, depth, b) = decode(&root.join("ue/snow_x1_y0.png"));
    assert_eq!((t, depth), (127, png::BitDepth::Eight));
    for (x, y) in [(0, 0), (40, 77), (73, 5)] {
        let want = (band(dem.get(126 + x, y)) * 255.0).round() as u8;
        assert_eq!(b[y * t + x], want, "Unreal ({x}, {y})");
    }
    let world: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("ue/world.json")).unwrap()).unwrap();
    assert_eq!(world["kind"], "Mask");
    assert_eq!(world["pattern"], "snow_x{X}_y{Y}.png");
    assert!(world.get("unreal").is_none());
    // Unity: 129-sample tiles, 2 across and 2 down; the north row of tiles
    // is Z = 1, its first PNG row the world's north edge.
    let (t, depth, b) = decode(&root.join("un/snow_0_1.png"));
    assert_eq!((t, depth), (129, png::BitDepth::Sixteen));
    for (x, y) in [(0, 0), (50, 100), (128, 3)] {
        let got = u16::from_be_bytes([b[2 * (y * t + x)], b[2 * (y * t + x) + 1]]);
        let want = (band(dem.get(x, y)) * 65535.0).round() as u16;
        assert_eq!(got, want, "Unity ({x}, {y})");
    }
    assert!(root.join("un/snow_1_0.png").exists());
    // A 12-bit mask or a heightmap of 8 bits is refused at the field.
    let g = std::fs::read_to_string(root.join("g.ron"))
        .unwrap()
        .replace("bits: 16", "bits: 12");
    std::fs::write(root.join("g.ron"), g).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("check")
        .arg(root.join("g.ron"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() == Some(65) && e.contains("8- or 16-bit") && e.contains("g.ron:5:"),
        "{e}"
    );
}
