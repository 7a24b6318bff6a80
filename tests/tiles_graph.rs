//! Tile → Retarget (tile by tile) → Stitch in a graph: untouched tiles stitch
//! back to the input exactly, and editing one corner of the input recomputes
//! only the tiles that hold it (the build report counts tiles computed and
//! cached per node).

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
    let report = root.join("report.json");
    let out = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("build")
        .arg(root.join("g.ron"))
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap()
}

fn node<'a>(report: &'a serde_json::Value, id: &str) -> &'a serde_json::Value {
    report["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["id"] == id)
        .unwrap()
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
    assert_eq!(node(&first, "matched")["tiles"]["computed"], 35);
    assert_eq!(node(&first, "matched")["tiles"]["cached"], 0);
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
    assert_eq!(m["tiles"]["computed"], 1, "{m}");
    assert_eq!(m["tiles"]["cached"], 34);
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
