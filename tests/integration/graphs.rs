//! The example graphs' edits: what a change to one of them recomputes
//! (every example graph building from a clone alone is `tests/examples.rs`).

use crate::common;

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
