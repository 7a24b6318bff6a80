//! The latent nodes in graphs, through `styledem build --report`: Sample,
//! Encode, Generate, StyleMix and Lerp on latents build and cache like every
//! node; a changed seed or model recomputes exactly what depends on it; type
//! errors (a heightfield where a latent belongs, latents of two models) are
//! located in the graph file. Uses the fixture model in `tests/fixtures`.

use crate::common;

use common::computed;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use styledem::io::{self, WriteOptions};
use styledem::{Crs, GeoRef, Heightfield};

const GRAPH: &str = r#"Graph(
    format: 1,
    models: { "tiny": "models/tiny" },
    nodes: {
        "dem":     Load(path: "in.tif"),
        "patch":   Resample(input: "dem", width: 16, height: 16),
        "enc":     Encode(input: "patch", model: "models/tiny"),
        "style":   Sample(model: "tiny", seed: 7, range: (100.0, 900.0)),
        "mixed":   StyleMix(structure: "enc", style: "style", level: 2),
        "half":    Lerp(a: "enc", b: "style", alpha: 0.5),
        "terrain": Generate(latent: "mixed", model: "models/tiny"),
        "blend":   Generate(latent: "half", model: "models/tiny", noise_seed: 3),
        "out_a":   Export(input: "terrain", path: "mixed.tif"),
        "out_b":   Export(input: "blend", path: "half.tif"),
    },
)
"#;

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
}

impl Fixture {
    fn new(graph: &str) -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny");
        common::copy_model(&model, &root.join("models/tiny"));
        common::copy_model(&model, &root.join("models/other"));
        let data: Vec<f32> = (0..40 * 30)
            .map(|i| {
                let (x, y) = ((i % 40) as f32, (i / 40) as f32);
                300.0 + 200.0 * (x * 0.2).sin() + 5.0 * y
            })
            .collect();
        let hf = Heightfield::new(40, 30, data, 540.0)
            .unwrap()
            .with_georef(Some(GeoRef {
                crs: Some(Crs::from_epsg(32645)),
                transform: [500_000.0, 540.0, 0.0, 3_100_000.0, 0.0, -540.0],
                pixel_is_point: false,
                geokeys: None,
            }));
        io::write(&hf, &root.join("in.tif"), &WriteOptions::default()).unwrap();
        std::fs::write(root.join("g.ron"), graph).unwrap();
        Fixture { _dir: dir, root }
    }

    fn build(&self) -> (Output, serde_json::Value) {
        common::build_report(&self.root.join("g.ron"), &[], &[])
    }

    fn build_ok(&self) -> serde_json::Value {
        common::build_report_ok(&self.root.join("g.ron"), &[])
    }

    fn build_err(&self) -> String {
        let (out, _) = self.build();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    }
}

/// A super-resolved terrain averaged down to its input's grid matches the
/// input (back-projection), to 5 % of the input's relief everywhere.
fn assert_agrees_with_input(out: &Heightfield, input: &Heightfield) {
    let down = styledem::terrain::resample_to_size(out, input.width(), input.height()).unwrap();
    let s = input.stats();
    let worst = down
        .data()
        .iter()
        .zip(input.data())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        worst <= 0.05 * (s.max - s.min),
        "worst {worst} m, relief {}",
        s.max - s.min
    );
}

/// A node's tile counts in a build report.
fn tiles(report: &serde_json::Value, id: &str) -> serde_json::Value {
    common::report_node(report, id)["patches"].clone()
}

#[test]
fn latent_nodes_build_cache_and_recompute_downstream_only() {
    let f = Fixture::new(GRAPH);
    let first = f.build_ok();
    assert_eq!(computed(&first).len(), 10);
    let out = f.root.clone();
    let a = io::read(&out.join("mixed.tif")).unwrap();
    assert_eq!((a.width(), a.height(), a.cell_size()), (16, 16, 540.0));
    assert!(a.data().iter().all(|v| v.is_finite()));
    // The encoded patch's origin is kept, with the model's cell size.
    let t = a.georef().unwrap().transform;
    assert_eq!(
        (t[0], t[1], t[3], t[5]),
        (500_000.0, 540.0, 3_100_000.0, -540.0)
    );
    let b = io::read(&out.join("half.tif")).unwrap();
    assert_ne!(a.data(), b.data());

    assert!(
        computed(&f.build_ok()).is_empty(),
        "a second build is cached"
    );

    // A new seed: the sample and what depends on it, not the encoding.
    let g = GRAPH.replace("seed: 7", "seed: 8");
    std::fs::write(f.root.join("g.ron"), g).unwrap();
    let third = f.build_ok();
    assert_eq!(
        computed(&third),
        [
            "blend", "half", "mixed", "out_a", "out_b", "style", "terrain"
        ]
    );

    // New weights (another model's bytes under the same name): every node
    // that uses the model recomputes.
    let mut card = std::fs::read_to_string(f.root.join("models/tiny/card.ron")).unwrap();
    card = card.replace("\"random-tiny\"", "\"random-tiny-renamed\"");
    std::fs::write(f.root.join("models/tiny/card.ron"), card).unwrap();
    let fourth = f.build_ok();
    for id in ["enc", "style", "mixed", "half", "terrain", "blend"] {
        assert!(
            computed(&fourth).contains(&id.to_string()),
            "{id} recomputes"
        );
    }
    assert!(!computed(&fourth).contains(&"patch".to_string()));
}

/// `Encode(refine: N)`: the reconstruction comes closer to the encoded
/// patch, and changing `refine` recomputes the encoding and what follows.
#[test]
fn encode_refine_reconstructs_closer_and_is_part_of_the_cache_key() {
    const G: &str = r#"Graph(
    format: 1,
    nodes: {
        "dem":   Load(path: "in.tif"),
        "patch": Resample(input: "dem", width: 16, height: 16),
        "enc":   Encode(input: "patch", model: "models/tiny"),
        "rec":   Generate(latent: "enc", model: "models/tiny"),
        "out":   Export(input: "rec", path: "rec.tif"),
        "inp":   Export(input: "patch", path: "patch.tif"),
    },
)
"#;
    let f = Fixture::new(G);
    let rmse = || {
        let a = io::read(&f.root.join("rec.tif")).unwrap();
        let b = io::read(&f.root.join("patch.tif")).unwrap();
        let sum: f64 = a
            .data()
            .iter()
            .zip(b.data())
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum();
        (sum / a.len() as f64).sqrt()
    };
    f.build_ok();
    let plain = rmse();
    std::fs::write(
        f.root.join("g.ron"),
        G.replace(
            r#"model: "models/tiny"),
        "rec""#,
            r#"model: "models/tiny", refine: 80),
        "rec""#,
        ),
    )
    .unwrap();
    let report = f.build_ok();
    assert_eq!(computed(&report), ["enc", "out", "rec"]);
    let refined = rmse();
    assert!(
        refined < 0.7 * plain,
        "refining took the RMSE from {plain} m to {refined} m"
    );
}

#[test]
fn type_errors_are_located_in_the_graph_file() {
    // A heightfield where a latent belongs.
    let f =
        Fixture::new(&GRAPH.replace(r#"Generate(latent: "mixed""#, r#"Generate(latent: "patch""#));
    let e = f.build_err();
    assert!(
        e.contains("needs a latent") && e.contains("produces a heightfield"),
        "{e}"
    );
    assert!(e.contains("g.ron:11:"), "located: {e}");

    // Latents of two models.
    let f =
        Fixture::new(&GRAPH.replace(r#"Sample(model: "tiny""#, r#"Sample(model: "models/other""#));
    let e = f.build_err();
    assert!(e.contains("latents of different models"), "{e}");
    assert!(e.contains("g.ron:9:"), "located: {e}");

    // A latent generated with another model than its own.
    let f = Fixture::new(&GRAPH.replace(
        r#"Generate(latent: "half", model: "models/tiny""#,
        r#"Generate(latent: "half", model: "models/other""#,
    ));
    let e = f.build_err();
    assert!(e.contains("latent's model"), "{e}");

    // Lerp of a heightfield and a latent.
    let f = Fixture::new(&GRAPH.replace(r#"Lerp(a: "enc""#, r#"Lerp(a: "patch""#));
    let e = f.build_err();
    assert!(e.contains("a heightfield and a latent"), "{e}");

    // A missing model directory names the file.
    let f =
        Fixture::new(&GRAPH.replace(r#"Sample(model: "tiny""#, r#"Sample(model: "models/none""#));
    let e = f.build_err();
    assert!(e.contains("models/none"), "{e}");
}

#[test]
fn eval_compares_generated_and_encoded_terrains_with_real_patches() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("eval.json");
    let model = tmp.path().join("model");
    common::copy_model(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny"),
        &model,
    );
    let digest = styledem::nets::Model::load(&model).unwrap().digest;
    let table = common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .args(["eval", "--model"])
            .arg(&model)
            .arg("--reference")
            .arg(dem.join("srtm3/N28E083.tif"))
            .args(["--samples", "8", "--max-real", "8", "--record", "--json"])
            .arg(&json),
    );
    // --record keeps the figures beside the card, and the model's digest
    // (its cached results) as it was.
    let recorded: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("evaluation.json")).unwrap()).unwrap();
    assert_eq!(
        recorded["realism"],
        serde_json::from_slice::<serde_json::Value>(&std::fs::read(&json).unwrap()).unwrap()
    );
    assert_eq!(styledem::nets::Model::load(&model).unwrap().digest, digest);
    assert!(
        table.contains("generated") && table.contains("encoded"),
        "{table}"
    );
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(r["generated"]["patches"], 8);
    assert_eq!(r["real"]["patches"], 8);
    let real = r["real"]["breach_volume_m3_per_km2"].as_f64().unwrap();
    let gen_ = r["generated"]["breach_volume_m3_per_km2"].as_f64().unwrap();
    let ratio = r["breach_ratio_generated"].as_f64().unwrap();
    assert!(real > 0.0 && (ratio - gen_ / real).abs() < 1e-9 * ratio.max(1.0));
    assert_eq!(r["real"]["slope_emd_deg"], 0.0);
    // The filling volume beside it: real patches have closed depressions;
    // every set reports one, in the table too.
    assert!(r["real"]["fill_volume_m3_per_km2"].as_f64().unwrap() > 0.0);
    for set in ["generated", "encoded"] {
        let v = r[set]["fill_volume_m3_per_km2"].as_f64().unwrap();
        assert!(v.is_finite() && v >= 0.0, "{set}: {v}");
    }
    assert!(table.contains("fill m³/km²"), "{table}");
    // The curvature distribution: real against itself is 0; the untrained
    // model's samples are some distance from it.
    assert_eq!(r["real"]["curvature_emd_per_km"], 0.0);
    assert!(r["real"]["curvature_p99_per_km"].as_f64().unwrap() > 0.0);
    assert!(r["generated"]["curvature_emd_per_km"].as_f64().unwrap() > 0.0);
    // Retargeting the reconstructions to the real patches' histograms (their
    // exact elevations) takes out the range and distribution errors.
    let retargeted = r["encoder_rmse_of_relief"].as_f64().unwrap();
    let raw = r["encoder_rmse_of_relief_raw"].as_f64().unwrap();
    assert!(
        retargeted > 0.0 && retargeted < raw,
        "{retargeted} vs {raw}"
    );
}

#[test]
fn eval_sr_compares_super_resolution_and_bicubic_with_the_real_terrain() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("sr.json");
    let model = tmp.path().join("model");
    common::copy_model(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny"),
        &model,
    );
    // An earlier record of another evaluation is kept.
    std::fs::write(
        model.join("evaluation.json"),
        r#"{"realism": {"kept": true}}"#,
    )
    .unwrap();
    let table = common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .args(["eval-sr", "--model"])
            .arg(&model)
            .arg("--reference")
            .arg(dem.join("srtm3/N28E083.tif"))
            .arg(dem.join("srtm3/N36W114.tif"))
            .args(["--window", "96", "--record", "--json"])
            .arg(&json),
    );
    let recorded: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("evaluation.json")).unwrap()).unwrap();
    assert_eq!(recorded["realism"]["kept"], true);
    assert_eq!(
        recorded["super_resolution"],
        serde_json::from_slice::<serde_json::Value>(&std::fs::read(&json).unwrap()).unwrap()
    );
    assert!(
        table.contains("N28E083.tif") && table.contains("goal"),
        "{table}"
    );
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let tiles = r["tiles"].as_array().unwrap();
    assert_eq!(tiles.len(), 2);
    for t in tiles {
        // 96² cells of 540 m, averaged down 6× to 16²: bicubic keeps the
        // large scales, and so does back-projection, whatever the model adds.
        assert_eq!(t["cells"], 96);
        let sr = t["super_resolved"]["lowpass_rmse_m"].as_f64().unwrap();
        let bic = t["bicubic"]["lowpass_rmse_m"].as_f64().unwrap();
        assert!(sr.is_finite() && bic > 0.0 && sr < 3.0 * bic, "{t}");
        assert!(t["seam_gradient_p99_ratio"].as_f64().unwrap() > 0.0, "{t}");
        // The seams against the same cells stitched elsewhere, with an
        // interval.
        let c = t["seam_contrast_p99"].as_f64().unwrap();
        let lo = t["seam_contrast_p99_interval"][0].as_f64().unwrap();
        let hi = t["seam_contrast_p99_interval"][1].as_f64().unwrap();
        assert!(c > 0.0 && 0.0 < lo && lo <= hi, "{t}");
        assert!(
            t["bicubic"]["spectrum_slope"].as_f64().unwrap()
                < t["real_spectrum_slope"].as_f64().unwrap()
        );
        // Bicubic enlargement is smoother than the real terrain: its
        // sharpest curvatures fall short of the real ones.
        assert!(
            t["bicubic"]["curvature_p99_per_km"].as_f64().unwrap()
                < t["real_curvature_p99_per_km"].as_f64().unwrap(),
            "{t}"
        );
        assert!(t["bicubic"]["curvature_emd_per_km"].as_f64().unwrap() > 0.0);
    }
    for method in ["super_resolved", "undrained", "bicubic"] {
        let s = &r[method];
        assert!(s["spectrum_closer_tiles"].as_u64().unwrap() <= 2, "{s}");
        assert!(
            s["breaching_ratio_median"].as_f64().unwrap().is_finite(),
            "{s}"
        );
    }
    assert!(r["super_resolved"]["curvature_emd_ratio"].as_f64().unwrap() > 0.0);
    assert!(r["real_area_exponent_median"].as_f64().unwrap() > 0.0);
}

#[test]
fn eval_cascade_reduces_real_terrain_and_rebuilds_it_through_two_models() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (coarse, fine) = (tmp.path().join("coarse"), tmp.path().join("fine"));
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny");
    common::copy_model(&tiny, &fine);
    common::copy_model(&tiny, &coarse);
    // The coarse model: the same networks at three times the cell size.
    let card = std::fs::read_to_string(coarse.join("card.ron")).unwrap();
    std::fs::write(
        coarse.join("card.ron"),
        card.replace("cell_size_m: 540.0", "cell_size_m: 1620.0"),
    )
    .unwrap();
    let json = tmp.path().join("cascade.json");
    let images = tmp.path().join("images");
    let cmd = |factor: &str| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_styledem"));
        c.arg("eval-cascade")
            .arg("--coarse")
            .arg(&coarse)
            .arg("--fine")
            .arg(&fine)
            .arg("--reference")
            .arg(dem.join("srtm3/N28E083.tif"))
            .args(["--factor", factor, "--window", "96", "--record", "--json"])
            .arg(&json)
            .arg("--images")
            .arg(&images);
        c
    };
    // The reduction must be a multiple of coarse ÷ fine.
    let out = cmd("4").output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("multiple"));
    let table = common::run_ok(&mut cmd("6"));
    assert!(
        table.contains("cascade") && table.contains("goal"),
        "{table}"
    );
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(r["pipeline"], "cascade");
    let recorded: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fine.join("evaluation.json")).unwrap()).unwrap();
    assert_eq!(recorded["cascade"], r);
    let t = &r["tiles"][0];
    assert_eq!(t["cells"], 96);
    // Back-projection at both stages keeps the large scales of the input.
    let sr = t["super_resolved"]["lowpass_rmse_m"].as_f64().unwrap();
    let bic = t["bicubic"]["lowpass_rmse_m"].as_f64().unwrap();
    assert!(sr < 3.0 * bic, "{t}");
    // Real 90 m Himalaya has closed depressions, and a drainage network.
    assert!(t["real_drainage"]["breaching_m3_per_km2"].as_f64().unwrap() > 0.0);
    let tau = t["real_drainage"]["area_exponent"].as_f64().unwrap();
    assert!((0.3..0.7).contains(&tau), "{tau}");
    for name in ["real", "super-resolved", "undrained", "bicubic"] {
        assert!(
            images.join(format!("N28E083-{name}.png")).exists(),
            "{name}"
        );
    }
}

#[test]
fn super_resolve_keeps_the_extent_and_recomputes_only_edited_patches() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny");
    common::copy_model(&model, &root.join("models/tiny"));
    // 40×30 cells of 1620 m: three times the model's 540 m.
    let coarse = |edit: bool| {
        let data: Vec<f32> = (0..40 * 30)
            .map(|i| {
                let (x, y) = ((i % 40) as f32, (i / 40) as f32);
                let v = 800.0 + 400.0 * (x * 0.3).sin() * (y * 0.25).cos();
                if edit && x < 3.0 && y < 3.0 {
                    v + 500.0
                } else {
                    v
                }
            })
            .collect();
        Heightfield::new(40, 30, data, 1620.0)
            .unwrap()
            .with_georef(Some(GeoRef {
                crs: Some(Crs::from_epsg(32645)),
                transform: [500_000.0, 1620.0, 0.0, 3_100_000.0, 0.0, -1620.0],
                pixel_is_point: false,
                geokeys: None,
            }))
    };
    io::write(
        &coarse(false),
        &root.join("in.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    let graph = r#"Graph(
        format: 1,
        models: { "tiny": "models/tiny" },
        nodes: {
            "low":   Load(path: "in.tif"),
            "style": Sample(model: "tiny", seed: 3),
            "sr":    SuperResolve(input: "low", model: "tiny"),
            "sr2":   SuperResolve(input: "low", model: "tiny", style: "style", level: 2),
            "out":   Export(input: "sr", path: "sr.tif"),
            "out2":  Export(input: "sr2", path: "sr2.tif"),
        },
    )"#;
    std::fs::write(root.join("g.ron"), graph).unwrap();
    let f = Fixture {
        _dir: tmp,
        root: root.clone(),
    };
    let first = f.build_ok();
    // 120×90 cells of 540 m in 16² patches: 15 × 11 half-overlapping patches.
    assert_eq!(tiles(&first, "sr")["computed"], 165);
    let sr = io::read(&root.join("sr.tif")).unwrap();
    assert_eq!((sr.width(), sr.height(), sr.cell_size()), (120, 90, 540.0));
    let t = sr.georef().unwrap().transform;
    assert_eq!((t[0], t[3]), (500_000.0, 3_100_000.0));
    // Back-projection: the output averaged down to the input's grid is the
    // input, within a few per cent of its relief.
    assert_agrees_with_input(&sr, &coarse(false));
    let sr2 = io::read(&root.join("sr2.tif")).unwrap();
    assert_ne!(sr.data(), sr2.data(), "the style changes the detail");

    // Edit one corner of the input: only the patches that hold it recompute.
    io::write(
        &coarse(true),
        &root.join("in.tif"),
        &WriteOptions::default(),
    )
    .unwrap();
    let second = f.build_ok();
    let t2 = tiles(&second, "sr");
    let computed = t2["computed"].as_u64().unwrap();
    assert!((1..=9).contains(&computed), "{t2}");
    assert_eq!(computed + t2["cached"].as_u64().unwrap(), 165);
}

#[test]
fn cascade_runs_coarse_then_fine_and_recomputes_only_touched_patches() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    common::copy_model(&fixtures.join("random-tiny"), &root.join("models/coarse"));
    common::copy_model(&fixtures.join("random-tiny-90m"), &root.join("models/fine"));
    // 12×10 cells of 3240 m: six times the coarse model's 540 m, 36 times
    // the fine model's 90 m.
    let low = |edit: bool| {
        let data: Vec<f32> = (0..12 * 10)
            .map(|i| {
                let (x, y) = ((i % 12) as f32, (i / 12) as f32);
                let v = 600.0 + 300.0 * (x * 0.9).sin() + 40.0 * y;
                if edit && i == 0 { v + 400.0 } else { v }
            })
            .collect();
        Heightfield::new(12, 10, data, 3240.0)
            .unwrap()
            .with_georef(Some(GeoRef {
                crs: Some(Crs::from_epsg(32645)),
                transform: [400_000.0, 3240.0, 0.0, 3_000_000.0, 0.0, -3240.0],
                pixel_is_point: false,
                geokeys: None,
            }))
    };
    io::write(&low(false), &root.join("in.tif"), &WriteOptions::default()).unwrap();
    let graph = r#"Graph(
        format: 1,
        models: { "coarse": "models/coarse", "fine": "models/fine" },
        nodes: {
            "low":    Load(path: "in.tif"),
            "world":  Cascade(input: "low", coarse: "coarse", fine: "fine", drainage: 0.0),
            "drained": Cascade(input: "low", coarse: "coarse", fine: "fine"),
            "seed":   Sample(model: "coarse", seed: 5, range: (200.0, 1400.0)),
            "detail": Sample(model: "fine", seed: 9),
            "dream":  Cascade(input: "seed", coarse: "coarse", fine: "fine", style: "detail", level: 3),
            "out":    Export(input: "world", path: "world.tif"),
            "out2":   Export(input: "dream", path: "dream.tif"),
            "out3":   Export(input: "drained", path: "drained.tif"),
        },
    )"#;
    std::fs::write(root.join("g.ron"), graph).unwrap();
    let f = Fixture {
        _dir: tmp,
        root: root.clone(),
    };
    let first = f.build_ok();
    // Coarse: 72×60 cells in 16² patches, 5×4 → 9×7 = 63 patches; fine:
    // 432×360 cells, 27×23 → 53×45 = 2385 patches.
    const ALL: u64 = 63 + 2385;
    assert_eq!(tiles(&first, "world")["computed"], ALL);
    let world = io::read(&root.join("world.tif")).unwrap();
    assert_eq!(
        (world.width(), world.height(), world.cell_size()),
        (432, 360, 90.0)
    );
    let t = world.georef().unwrap().transform;
    assert_eq!((t[0], t[3]), (400_000.0, 3_000_000.0));
    assert_agrees_with_input(&world, &low(false));
    // With the drainage stage (the default) the world keeps the input's
    // large scales and drains: it needs far less breaching.
    let drained = io::read(&root.join("drained.tif")).unwrap();
    assert_agrees_with_input(&drained, &low(false));
    let (b0, b1) = (
        styledem::terrain::drainage::drainage(&world).breaching_m3_per_km2,
        styledem::terrain::drainage::drainage(&drained).breaching_m3_per_km2,
    );
    assert!(b1 < 0.5 * b0, "breaching {b0} → {b1} m³/km²");
    // A latent of the coarse model: one 16² patch of 540 m, 96² at 90 m.
    let dream = io::read(&root.join("dream.tif")).unwrap();
    assert_eq!((dream.width(), dream.height()), (96, 96));
    let d = dream.stats();
    assert!(d.valid == 96 * 96 && d.max > d.min, "{d:?}");

    // One corner cell edited: the coarse patches holding it and the fine
    // patches over those recompute; the rest come from the per-patch cache.
    // (Without the drainage stage: with it, the coarse stage's drainage
    // changes downstream of the edit and the fine patches over that change.)
    io::write(&low(true), &root.join("in.tif"), &WriteOptions::default()).unwrap();
    let second = f.build_ok();
    let t2 = tiles(&second, "world");
    let computed = t2["computed"].as_u64().unwrap();
    // (The world is small: the edited cell and the bicubic back-projection's
    // reach of two input cells span a good part of its 12×10 cells.)
    assert!(computed > 0 && computed < ALL / 2, "{t2}");
    assert_eq!(computed + t2["cached"].as_u64().unwrap(), ALL);
    let edited = io::read(&root.join("world.tif")).unwrap();
    // The far corner is untouched, bit for bit.
    for y in 270..360 {
        for x in 324..432 {
            assert_eq!(edited.get(x, y).to_bits(), world.get(x, y).to_bits());
        }
    }
}

#[test]
fn a_negative_drainage_is_refused_where_it_is_written() {
    let f = Fixture::new(
        r#"Graph(
    format: 1,
    nodes: {
        "dem": Load(path: "in.tif"),
        "sr":  SuperResolve(input: "dem", model: "models/tiny", drainage: -0.5),
        "out": Export(input: "sr", path: "sr.tif"),
    },
)"#,
    );
    let e = f.build_err();
    assert!(e.contains("drainage must be a number ≥ 0"), "{e}");
    assert!(
        e.contains("g.ron:5:") && e.contains("\"sr\""),
        "located: {e}"
    );
    assert!(!f.root.join("sr.tif").exists());
}

#[test]
fn cascade_checks_its_models() {
    let f = Fixture::new(
        r#"Graph(
    format: 1,
    nodes: {
        "dem": Load(path: "in.tif"),
        "lat": Sample(model: "models/other", seed: 1),
        "c":   Cascade(input: "lat", coarse: "models/tiny", fine: "models/tiny"),
    },
)"#,
    );
    let e = f.build_err();
    assert!(e.contains("coarse model and the input's model"), "{e}");
    assert!(e.contains("g.ron:6:"), "located: {e}");
    // The same model twice divides (ratio 1); a fine model coarser than the
    // coarse one does not.
    let f = Fixture::new(
        r#"Graph(
    format: 1,
    nodes: {
        "dem": Load(path: "in.tif"),
        "c":   Cascade(input: "dem", coarse: "models/tiny", fine: "models/fine"),
        "out": Export(input: "c", path: "c.tif"),
    },
)"#,
    );
    common::copy_model(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-90m"),
        &f.root.join("models/fine"),
    );
    // Swap the roles: the 90 m model as coarse.
    std::fs::write(
        f.root.join("g.ron"),
        std::fs::read_to_string(f.root.join("g.ron"))
            .unwrap()
            .replace(
                r#"coarse: "models/tiny", fine: "models/fine""#,
                r#"coarse: "models/fine", fine: "models/tiny""#,
            ),
    )
    .unwrap();
    let e = f.build_err();
    assert!(e.contains("whole multiple"), "{e}");
}
