//! The networks against the trainer: outputs for the inputs in each model's
//! `golden.safetensors` (written by `training/styledem_train/export.py`), for
//! both backends, plus the properties of the latent operations. Needs no
//! Python: the fixture models (`tests/fixtures/random-tiny` and `random-tiny-90m`,
//! randomly initialised tiny generators and encoders, at 540 and 90 m) and the shipped models carry their
//! golden outputs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use styledem::Heightfield;
use styledem::nets::{Backend, Feature, Latent, Model, Noise, Refine};
use styledem::terrain::retarget::match_histogram;

use crate::common;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny")
}

/// Every model directory the parity test covers: the fixtures and the shipped models.
fn models() -> Vec<PathBuf> {
    let mut v = vec![
        fixture(),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-90m"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-cond"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-feature"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-residual"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-wplus"),
    ];
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    if let Ok(rd) = std::fs::read_dir(shipped) {
        let mut dirs: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("golden.safetensors").exists())
            .collect();
        dirs.sort();
        v.extend(dirs);
    }
    v
}

fn golden(dir: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(dir.join("golden.safetensors"), &Device::Cpu).unwrap()
}

fn vec(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn outputs_match_the_trainer_within_1e_4() {
    for dir in models() {
        let g = golden(&dir);
        for backend in [Backend::Fast, Backend::Candle] {
            let mut model = Model::load(&dir).unwrap();
            model.set_backend(backend);
            let gen_ = &model.generator;
            let z = &g["z"];
            let n = z.dims()[0];
            let c = g.get("c").map(vec);
            assert_eq!(c.is_some(), gen_.conditioned(), "{}", dir.display());
            let w = gen_.mapping(z, c.as_deref(), 1.0).unwrap();
            let d = max_abs_diff(&vec(&w), &vec(&g["w"]));
            assert!(
                d < 1e-4,
                "{}: mapping differs by {d} ({backend:?})",
                dir.display()
            );

            let ws = w.unsqueeze(1).unwrap().repeat((1, gen_.num_ws, 1)).unwrap();
            for (input, want) in [(ws.clone(), "img"), (g["ws_mixed"].clone(), "img_mixed")] {
                let img = model.synthesize(&vec(&input), n, Noise::Const).unwrap();
                let d = max_abs_diff(&img, &vec(&g[want]));
                assert!(
                    d < 1e-4,
                    "{}: {want} differs by {d} ({backend:?})",
                    dir.display()
                );
            }
            let wt = gen_.mapping(z, c.as_deref(), 0.7).unwrap();
            let wst = wt
                .unsqueeze(1)
                .unwrap()
                .repeat((1, gen_.num_ws, 1))
                .unwrap();
            let img = model.synthesize(&vec(&wst), n, Noise::Const).unwrap();
            let d = max_abs_diff(&img, &vec(&g["img_psi0.7"]));
            assert!(
                d < 1e-4,
                "{}: truncation differs by {d} ({backend:?})",
                dir.display()
            );

            if let Some(x) = g.get("encoder_in") {
                let n = x.dims()[0];
                let (out, features) = model.encode_normalised_full(&vec(x), n).unwrap();
                let d = max_abs_diff(&out, &vec(&g["encoder_out"]));
                assert!(
                    d < 1e-4,
                    "{}: encoder differs by {d} ({backend:?})",
                    dir.display()
                );
                // An encoder with a feature head: its correction, and the
                // generator's output with it.
                assert_eq!(
                    features.is_some(),
                    g.contains_key("encoder_feature_x"),
                    "{}",
                    dir.display()
                );
                if let Some(features) = features {
                    let xs: Vec<f32> = features.iter().flat_map(|f| f.x.clone()).collect();
                    let imgs: Vec<f32> = features.iter().flat_map(|f| f.img.clone()).collect();
                    for (have, want) in [(&xs, "encoder_feature_x"), (&imgs, "encoder_feature_img")]
                    {
                        let d = max_abs_diff(have, &vec(&g[want]));
                        assert!(
                            d < 1e-4,
                            "{}: {want} differs by {d} ({backend:?})",
                            dir.display()
                        );
                    }
                    // The generator with the trainer's own W+ and correction,
                    // so that the encoder's differences do not add to its.
                    let (fx, fimg) = (vec(&g["encoder_feature_x"]), vec(&g["encoder_feature_img"]));
                    let (res, channels) = (features[0].res, features[0].channels);
                    let golden: Vec<Feature> = (0..n)
                        .map(|i| Feature {
                            res,
                            channels,
                            x: fx[i * channels * res * res..(i + 1) * channels * res * res]
                                .to_vec(),
                            img: fimg[i * res * res..(i + 1) * res * res].to_vec(),
                        })
                        .collect();
                    let refs: Vec<_> = golden.iter().map(Some).collect();
                    let ws_golden = vec(&g["encoder_out"]);
                    let img = model
                        .synthesize_with(&ws_golden, &refs, Noise::Const)
                        .unwrap();
                    let want = vec(&g["encoder_img"]);
                    let d = max_abs_diff(&img, &want);
                    // Encoded latents drive the generator to raw outputs far
                    // outside [-1, 1] (up to ±16 for the shipped coarse
                    // model; the reconstruction is normalised afterwards),
                    // so the bound is relative to the output's magnitude.
                    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                    assert!(
                        d < 1e-4 * scale,
                        "{}: the generator with the feature correction differs by {d} ({backend:?})",
                        dir.display()
                    );
                    // The correction matters: without it the output differs.
                    let plain = model.synthesize(&ws_golden, n, Noise::Const).unwrap();
                    assert!(max_abs_diff(&plain, &img) > 1e-3, "{}", dir.display());
                }
                // A model with an encoder of W+ alone: W+-only encodings
                // are its, not the main encoder's W+ path.
                assert_eq!(
                    model.wplus_encoder.is_some(),
                    g.contains_key("wplus_encoder_out"),
                    "{}",
                    dir.display()
                );
                if let Some(want) = g.get("wplus_encoder_out") {
                    let alone = model.encode_normalised(&vec(x), n).unwrap();
                    let d = max_abs_diff(&alone, &vec(want));
                    assert!(
                        d < 1e-4,
                        "{}: the encoder of W+ alone differs by {d} ({backend:?})",
                        dir.display()
                    );
                    assert!(max_abs_diff(&alone, &out) > 1e-3, "{}", dir.display());
                }
            }
        }
    }
}

#[test]
fn fast_path_matches_candle_reference_at_batch_sizes() {
    let mut fast = Model::load(&fixture()).unwrap();
    let mut reference = Model::load(&fixture()).unwrap();
    fast.set_backend(Backend::Fast);
    reference.set_backend(Backend::Candle);
    let (l, d) = (fast.card.num_ws, fast.card.w_dim);
    for n in [1usize, 3, 16] {
        // Distinct styles per layer and sample, and seeded noise.
        let ws = styledem::nets::rng::normal_vec(n as u64, 9, n * l * d);
        let a = fast.synthesize(&ws, n, Noise::Seeded(5)).unwrap();
        let b = reference.synthesize(&ws, n, Noise::Seeded(5)).unwrap();
        assert!(max_abs_diff(&a, &b) < 1e-4, "batch {n}");
        let r = fast.card.resolution;
        let x: Vec<f32> = styledem::nets::rng::normal_vec(3, n as u64, n * r * r)
            .iter()
            .map(|v| v.tanh())
            .collect();
        let a = fast.encode_normalised(&x, n).unwrap();
        let b = reference.encode_normalised(&x, n).unwrap();
        assert!(max_abs_diff(&a, &b) < 1e-4, "encoder batch {n}");
    }
}

#[test]
fn batched_results_equal_single_results_and_are_deterministic() {
    let model = Model::load(&fixture()).unwrap();
    let (l, d, r) = (model.card.num_ws, model.card.w_dim, model.card.resolution);
    let ws = styledem::nets::rng::normal_vec(1, 1, 4 * l * d);
    let batch = model.synthesize(&ws, 4, Noise::Const).unwrap();
    assert_eq!(batch, model.synthesize(&ws, 4, Noise::Const).unwrap());
    for i in 0..4 {
        let one = model
            .synthesize(&ws[i * l * d..(i + 1) * l * d], 1, Noise::Const)
            .unwrap();
        assert!(max_abs_diff(&one, &batch[i * r * r..(i + 1) * r * r]) < 1e-5);
    }
    // Noise: seeded noise is reproducible, and it matters.
    let a = model.synthesize(&ws, 4, Noise::Seeded(1)).unwrap();
    assert_eq!(a, model.synthesize(&ws, 4, Noise::Seeded(1)).unwrap());
    assert_ne!(a, model.synthesize(&ws, 4, Noise::Seeded(2)).unwrap());
}

/// A model conditioned on relief maps the same seed to a different w for
/// a different relief (and the same relief to the same w, whatever the
/// base elevation); an unconditioned one ignores the range.
#[test]
fn sample_follows_the_relief_only_in_a_conditioned_model() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-cond");
    let cond = Model::load(&dir).unwrap();
    assert!(cond.generator.conditioned());
    let (c, m) = (&cond.card, cond.card.log_relief_mean.unwrap());
    let at_mean = m.exp() as f32;
    assert!(c.relief_condition((0.0, at_mean)).unwrap().abs() < 1e-5);
    assert!(c.relief_condition((0.0, 10.0)).unwrap() < -1.0);
    let low = cond.sample(7, 1.0, (100.0, 130.0)).unwrap();
    let low_shifted = cond.sample(7, 1.0, (2100.0, 2130.0)).unwrap();
    let high = cond.sample(7, 1.0, (100.0, 3100.0)).unwrap();
    assert_eq!(low.ws, low_shifted.ws);
    assert!(max_abs_diff(&low.ws, &high.ws) > 1e-3);
    let plain = Model::load(&fixture()).unwrap();
    assert!(!plain.generator.conditioned() && plain.card.relief_condition((0.0, 1.0)).is_none());
    assert_eq!(
        plain.sample(7, 1.0, (100.0, 130.0)).unwrap().ws,
        plain.sample(7, 1.0, (100.0, 3100.0)).unwrap().ws
    );
    // The card's conditioning fields come together, and the weights with them.
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("m");
    std::fs::create_dir(&bad).unwrap();
    for f in ["card.ron", "generator.safetensors"] {
        std::fs::copy(dir.join(f), bad.join(f)).unwrap();
    }
    let card = std::fs::read_to_string(dir.join("card.ron")).unwrap();
    let no_std: String = card
        .lines()
        .filter(|l| !l.contains("log_relief_std"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(bad.join("card.ron"), no_std).unwrap();
    let e = Model::load(&bad).err().unwrap().to_string();
    assert!(
        e.contains("card.ron") && e.contains("given together"),
        "{e}"
    );
    std::fs::write(bad.join("card.ron"), &card).unwrap();
    let mut tensors =
        candle_core::safetensors::load(dir.join("generator.safetensors"), &Device::Cpu).unwrap();
    tensors.remove("mapping.cond.weight");
    candle_core::safetensors::save(&tensors, bad.join("generator.safetensors")).unwrap();
    let e = Model::load(&bad).err().unwrap().to_string();
    assert!(e.contains("mapping.cond.weight is missing"), "{e}");
}

#[test]
fn style_mix_and_lerp_have_exact_ends() {
    let model = Model::load(&fixture()).unwrap();
    let u = model.sample(1, 1.0, (0.0, 1000.0)).unwrap();
    let v = model.sample(2, 1.0, (100.0, 500.0)).unwrap();
    assert_ne!(u.ws, v.ws);
    let n = model.card.num_ws;
    assert_eq!(Latent::style_mix(&u, &v, 0).unwrap().ws, v.ws);
    assert_eq!(Latent::style_mix(&u, &v, n).unwrap().ws, u.ws);
    let mid = Latent::style_mix(&u, &v, 2).unwrap();
    let d = model.card.w_dim;
    assert_eq!(mid.ws[..2 * d], u.ws[..2 * d]);
    assert_eq!(mid.ws[2 * d..], v.ws[2 * d..]);
    assert!(Latent::style_mix(&u, &v, n + 1).is_err());
    assert_eq!(Latent::lerp(&u, &v, 0.0).unwrap(), u);
    let one = Latent::lerp(&u, &v, 1.0).unwrap();
    assert_eq!((one.ws, one.range), (v.ws.clone(), v.range));
    let half = Latent::lerp(&u, &v, 0.5).unwrap();
    assert_eq!(half.range, (50.0, 750.0));
    assert!((half.ws[0] - 0.5 * (u.ws[0] + v.ws[0])).abs() < 1e-6);
    // Latents of another model are refused, with a message saying so.
    let mut other = v.clone();
    other.model[0] ^= 1;
    let e = Latent::style_mix(&u, &other, 1).unwrap_err().to_string();
    assert!(e.contains("different models"), "{e}");
    assert!(model.generate(&[&other], Noise::Const).is_err());
}

#[test]
fn encode_then_generate_runs_for_each_kind_of_input() {
    let model = Model::load(&fixture()).unwrap();
    let r = model.card.resolution;
    let cell = model.card.cell_size_m;
    let ramp: Vec<f32> = (0..r * r).map(|i| (i % r) as f32 * 10.0 + 200.0).collect();
    let bumps: Vec<f32> = (0..r * r)
        .map(|i| {
            let (x, y) = ((i % r) as f32, (i / r) as f32);
            500.0 + 300.0 * (x * 0.4).sin() * (y * 0.3).cos()
        })
        .collect();
    // A "sketch": quantised levels; and a flat patch.
    let sketch: Vec<f32> = bumps.iter().map(|v| (v / 100.0).round() * 100.0).collect();
    let flat = vec![42.0f32; r * r];
    for (name, data) in [
        ("ramp", ramp),
        ("bumps", bumps),
        ("sketch", sketch),
        ("flat", flat),
    ] {
        let hf = Heightfield::new(r, r, data.clone(), cell).unwrap();
        let lat = model.encode(&[&hf], Refine::NONE).unwrap().remove(0);
        assert_eq!(lat.ws.len(), model.card.num_ws * model.card.w_dim, "{name}");
        assert!(lat.ws.iter().all(|v| v.is_finite()), "{name}");
        let lo = data.iter().cloned().fold(f32::INFINITY, f32::min);
        let hi = data.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(lat.range, (lo, hi), "{name}");
        let out = model.generate(&[&lat], Noise::Const).unwrap().remove(0);
        assert_eq!((out.width(), out.height(), out.cell_size()), (r, r, cell));
        assert!(out.data().iter().all(|v| v.is_finite()), "{name}");
    }
    // Wrong sizes and voids are refused with a reason.
    let small = Heightfield::new(r / 2, r / 2, vec![0.0; r * r / 4], cell).unwrap();
    let e = model
        .encode(&[&small], Refine::NONE)
        .unwrap_err()
        .to_string();
    assert!(e.contains("Resample or Tile"), "{e}");
}

#[test]
fn broken_model_directories_name_the_file_and_tensor() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    common::copy_model(&fixture(), &dir);
    assert!(Model::load(&dir).is_ok());
    // A missing tensor: rewrite the generator without one.
    let mut tensors =
        candle_core::safetensors::load(fixture().join("generator.safetensors"), &Device::Cpu)
            .unwrap();
    tensors.remove("synthesis.b8.conv1.weight");
    candle_core::safetensors::save(&tensors, dir.join("generator.safetensors")).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(
        e.contains("generator.safetensors") && e.contains("synthesis.b8.conv1.weight is missing"),
        "{e}"
    );
    // A tensor of the wrong shape.
    let mut tensors =
        candle_core::safetensors::load(fixture().join("generator.safetensors"), &Device::Cpu)
            .unwrap();
    tensors.insert(
        "mapping.w_avg".into(),
        Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&tensors, dir.join("generator.safetensors")).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(e.contains("mapping.w_avg has shape [3]"), "{e}");
    std::fs::copy(
        fixture().join("generator.safetensors"),
        dir.join("generator.safetensors"),
    )
    .unwrap();
    // A card that disagrees with itself, and a missing file.
    let card = std::fs::read_to_string(fixture().join("card.ron")).unwrap();
    std::fs::write(dir.join("card.ron"), card.replace("num_ws: 6", "num_ws: 7")).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(e.contains("card.ron") && e.contains("num_ws is 7"), "{e}");
    std::fs::write(
        dir.join("card.ron"),
        card.replace("resolution: 16", "resolution: [16"),
    )
    .unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(e.contains("card.ron") && e.contains("line"), "{e}");
    std::fs::write(dir.join("card.ron"), &card).unwrap();
    std::fs::remove_file(dir.join("generator.safetensors")).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(e.contains("generator.safetensors: file not found"), "{e}");
}

/// Weights that load but are not the model's: damaged bytes, another
/// architecture's tensors, another run's weights. Each is refused on load,
/// naming the file (the golden outputs catch what names, shapes and finite
/// values cannot).
#[test]
fn damaged_or_foreign_weights_are_refused_on_load() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    let gen_path = dir.join("generator.safetensors");
    common::copy_model(&fixture(), &dir);
    let original = std::fs::read(&gen_path).unwrap();
    // 100 bytes flipped in the tensor data (after the JSON header).
    let header = 8 + u64::from_le_bytes(original[..8].try_into().unwrap()) as usize;
    let mut flipped = original.clone();
    for k in 0..100 {
        let at = header + (k * 7919) % (original.len() - header);
        flipped[at] ^= 0x5a;
    }
    std::fs::write(&gen_path, &flipped).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(
        e.contains("generator.safetensors") || e.contains("golden.safetensors"),
        "{e}"
    );
    // One weight nudged: names, shapes and values all plausible.
    let mut tensors =
        candle_core::safetensors::load(fixture().join("generator.safetensors"), &Device::Cpu)
            .unwrap();
    let w = &tensors["synthesis.b8.conv1.weight"];
    let nudged = (w + 0.05).unwrap();
    tensors.insert("synthesis.b8.conv1.weight".into(), nudged);
    candle_core::safetensors::save(&tensors, &gen_path).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(
        e.contains("synthesis does not reproduce golden.safetensors"),
        "{e}"
    );
    // Without a golden file there is nothing to check against: it loads.
    std::fs::remove_file(dir.join("golden.safetensors")).unwrap();
    assert!(Model::load(&dir).is_ok());
    std::fs::copy(
        fixture().join("golden.safetensors"),
        dir.join("golden.safetensors"),
    )
    .unwrap();
    // A tensor the architecture does not have.
    let mut tensors =
        candle_core::safetensors::load(fixture().join("generator.safetensors"), &Device::Cpu)
            .unwrap();
    tensors.insert(
        "synthesis.b32.conv1.weight".into(),
        Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&tensors, &gen_path).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(
        e.contains("generator.safetensors")
            && e.contains(
                "1 tensor the card's architecture does not have (synthesis.b32.conv1.weight)"
            ),
        "{e}"
    );
    // Another model's generator (conditioned on relief: one tensor more).
    let cond = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-cond");
    std::fs::copy(cond.join("generator.safetensors"), &gen_path).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(e.contains("mapping.cond.weight"), "{e}");
    std::fs::write(&gen_path, &original).unwrap();
    assert!(Model::load(&dir).is_ok());
}

/// The encoder of W+ alone is there exactly when the card says so, and its
/// bytes are part of the model's digest.
#[test]
fn an_encoder_of_w_plus_alone_is_declared_by_the_card_and_digested() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-wplus");
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    common::copy_model(&src, &dir);
    let with = Model::load(&dir).unwrap();
    assert!(with.wplus_encoder.is_some());
    // SuperResolve's encoding (W+ alone) comes from it.
    let r = with.card.resolution;
    let cell = with.card.cell_size_m;
    let data: Vec<f32> = (0..r * r)
        .map(|i| ((i % r) as f32 * 0.7).sin() * 40.0 + (i / r) as f32 * 3.0)
        .collect();
    let hf = Heightfield::new(r, r, data, cell).unwrap();
    let alone = with.encode_w_plus(&[&hf], Refine::NONE).unwrap().remove(0);
    let full = with.encode(&[&hf], Refine::NONE).unwrap().remove(0);
    assert!(alone.feature.is_none() && full.feature.is_some());
    assert!(max_abs_diff(&alone.ws, &full.ws) > 1e-3);

    // The main encoder loads when first used (W+-only encodings do not
    // need it), and is checked against the golden outputs then: a nudged
    // weight loads, encodes W+ alone, and is refused at the first full
    // encoding, naming the golden file.
    let enc_path = dir.join("encoder.safetensors");
    let mut tensors = candle_core::safetensors::load(&enc_path, &Device::Cpu).unwrap();
    // Every weight, not one picked from a map's (random) order: some alone
    // move the outputs by less than the golden tolerance.
    for t in tensors
        .iter_mut()
        .filter(|(k, _)| k.ends_with("weight"))
        .map(|(_, t)| t)
    {
        *t = (&*t + 0.05).unwrap();
    }
    candle_core::safetensors::save(&tensors, &enc_path).unwrap();
    let damaged = Model::load(&dir).unwrap();
    assert!(damaged.has_encoder());
    let again = damaged
        .encode_w_plus(&[&hf], Refine::NONE)
        .unwrap()
        .remove(0);
    assert_eq!(again.ws, alone.ws);
    let e = damaged
        .encode(&[&hf], Refine::NONE)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("encoder does not reproduce golden.safetensors"),
        "{e}"
    );
    std::fs::copy(src.join("encoder.safetensors"), &enc_path).unwrap();

    std::fs::remove_file(dir.join("encoder-wplus.safetensors")).unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(
        e.contains("encoder-wplus.safetensors") && e.contains("wplus_encoder"),
        "{e}"
    );
    let card = std::fs::read_to_string(src.join("card.ron")).unwrap();
    std::fs::write(
        dir.join("card.ron"),
        card.replace("    wplus_encoder: true,\n", ""),
    )
    .unwrap();
    let without = Model::load(&dir).unwrap();
    assert!(without.wplus_encoder.is_none());
    assert_ne!(without.digest, with.digest);
    std::fs::copy(
        src.join("encoder-wplus.safetensors"),
        dir.join("encoder-wplus.safetensors"),
    )
    .unwrap();
    let e = Model::load(&dir).err().unwrap().to_string();
    assert!(
        e.contains("card.ron") && e.contains("does not set wplus_encoder"),
        "{e}"
    );
}

/// The refinement backend: the same synthesis as the fast path, and the same
/// gradient with respect to W+ as candle's autograd through the reference.
#[test]
fn differentiable_synthesis_matches_and_its_gradient_matches_the_reference() {
    use candle_core::Var;
    for dir in [
        fixture(),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-90m"),
    ] {
        let model = Model::load(&dir).unwrap();
        let g = &model.generator;
        let n = 3;
        let ws = styledem::nets::rng::normal_vec(4, 2, n * g.num_ws * g.w_dim);
        let fast = model.synthesize(&ws, n, Noise::Seeded(5)).unwrap();
        let w =
            Var::from_tensor(&Tensor::from_vec(ws, (n, g.num_ws, g.w_dim), &Device::Cpu).unwrap())
                .unwrap();
        let mut grads = Vec::new();
        for backend in [Backend::Differentiable, Backend::Candle] {
            let y = g
                .synthesis_on(w.as_tensor(), Noise::Seeded(5), backend)
                .unwrap();
            let d = max_abs_diff(&vec(&y), &fast);
            assert!(d < 1e-4, "{}: {backend:?} differs by {d}", dir.display());
            // A loss that weighs every output cell differently.
            let weights = Tensor::from_vec(
                styledem::nets::rng::normal_vec(8, 8, y.elem_count()),
                y.shape(),
                &Device::Cpu,
            )
            .unwrap();
            let loss = (y.sqr().unwrap() * weights).unwrap().sum_all().unwrap();
            let store = loss.backward().unwrap();
            grads.push(vec(store.get(w.as_tensor()).unwrap()));
        }
        let scale = grads[1].iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let d = max_abs_diff(&grads[0], &grads[1]);
        assert!(
            scale > 0.0 && d <= 1e-4 * scale,
            "{}: gradient differs by {d} of {scale}",
            dir.display()
        );
    }
}

/// Encode's refinement objective keeps the input's texture: against a target
/// with fine relief the generator cannot place cell for cell (one of its own
/// samples plus a ripple), the squared error alone is lowered by smoothing,
/// so its reconstruction's slope distribution drifts away from the target's;
/// with the slope and curvature terms it stays closer, and closed
/// depressions beyond the target's are no deeper.
#[test]
fn refine_terms_keep_the_slope_distribution_and_drainage() {
    let model = Model::load(&fixture()).unwrap();
    let r = model.card.resolution;
    let lat = model.sample(3, 1.0, (0.0, 800.0)).unwrap();
    let base = model.generate(&[&lat], Noise::Const).unwrap().remove(0);
    let ripple: Vec<f32> = base
        .data()
        .iter()
        .enumerate()
        .map(|(i, z)| {
            let (x, y) = ((i % r) as f32, (i / r) as f32);
            z + 40.0 * (1.9 * x + 0.7 * y).sin() * (1.3 * y - 0.4 * x).cos()
        })
        .collect();
    let target = Heightfield::new(r, r, ripple, base.cell_size()).unwrap();
    let slopes = |h: &Heightfield| {
        let d = h.data();
        let mut m: Vec<f32> = (1..r - 1)
            .flat_map(|y| (1..r - 1).map(move |x| (x, y)))
            .map(|(x, y)| {
                let gx = (d[y * r + x + 1] - d[y * r + x - 1]) / 2.0;
                let gy = (d[(y + 1) * r + x] - d[(y - 1) * r + x]) / 2.0;
                (gx * gx + gy * gy).sqrt()
            })
            .collect();
        m.sort_by(f32::total_cmp);
        m
    };
    let want = slopes(&target);
    let w1 = |opts: Refine| {
        let l = model.encode(&[&target], opts).unwrap().remove(0);
        let out = model.generate(&[&l], Noise::Const).unwrap().remove(0);
        let have = slopes(&out);
        let d: f32 = have.iter().zip(&want).map(|(a, b)| (a - b).abs()).sum();
        let filled = styledem::terrain::hydrology::fill_depressions(&out)
            .1
            .volume_m3;
        (d / want.len() as f32, filled)
    };
    let (plain, plain_fill) = w1(Refine::steps(40).mse_only());
    let (terms, terms_fill) = w1(Refine::steps(40));
    assert!(
        terms < 0.8 * plain,
        "slope W1 {terms} m/cell with the terms, {plain} without"
    );
    let target_fill = styledem::terrain::hydrology::fill_depressions(&target)
        .1
        .volume_m3;
    assert!(
        terms_fill <= plain_fill.max(target_fill) * 1.05,
        "filled volume {terms_fill} m³ with the terms, {plain_fill} without, target {target_fill}"
    );
}

/// Refining an encoded latent brings the reconstruction closer to the input,
/// keeps the latent's range, and gives the same latent every time.
#[test]
fn refine_lowers_the_reconstruction_error_deterministically() {
    let model = Model::load(&fixture()).unwrap();
    let (r, cell) = (model.card.resolution, model.card.cell_size_m);
    // A target the generator can make: one of its own samples.
    let lat = model.sample(11, 1.0, (100.0, 900.0)).unwrap();
    let target = model.generate(&[&lat], Noise::Const).unwrap().remove(0);
    assert_eq!((target.width(), target.cell_size()), (r, cell));
    let error = |l: &Latent| {
        let out = model.generate(&[l], Noise::Const).unwrap().remove(0);
        let sum: f64 = out
            .data()
            .iter()
            .zip(target.data())
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum();
        (sum / (r * r) as f64).sqrt()
    };
    let plain = model.encode(&[&target], Refine::NONE).unwrap().remove(0);
    let refined = model
        .encode(&[&target], Refine::steps(60))
        .unwrap()
        .remove(0);
    assert_eq!(refined.range, plain.range);
    let (e0, e1) = (error(&plain), error(&refined));
    assert!(
        e1 < 0.5 * e0,
        "refining took the RMSE from {e0} m to {e1} m"
    );
    let again = model
        .encode(&[&target], Refine::steps(60))
        .unwrap()
        .remove(0);
    assert_eq!(again.ws, refined.ws);
}

/// A model whose encoder has a feature head: encoded latents carry the
/// correction, Generate applies it, refinement keeps it, and the latent
/// operations follow their rules for it.
#[test]
fn feature_corrections_travel_with_latents() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-tiny-feature");
    let model = Model::load(&dir).unwrap();
    let (fr, fc) = model.card.feature_shape().unwrap();
    let r = model.card.resolution;
    let data: Vec<f32> = (0..r * r)
        .map(|i| 300.0 + 200.0 * ((i % r) as f32 * 0.5).sin() + (i / r) as f32 * 7.0)
        .collect();
    let hf = Heightfield::new(r, r, data, model.card.cell_size_m).unwrap();
    let enc = model.encode(&[&hf], Refine::NONE).unwrap().remove(0);
    let f = enc
        .feature
        .as_ref()
        .expect("an encoded latent carries its correction");
    assert_eq!(
        (f.res, f.channels, f.x.len(), f.img.len()),
        (fr, fc, fc * fr * fr, fr * fr)
    );
    // Encoding to W+ alone (as SuperResolve does) gives the same W+ bit for
    // bit and no correction.
    let plain = model.encode_w_plus(&[&hf], Refine::NONE).unwrap().remove(0);
    assert_eq!(
        (plain.ws.as_slice(), plain.feature.as_ref()),
        (enc.ws.as_slice(), None)
    );
    assert_eq!(plain.range, enc.range);
    // Generate applies it: dropping it changes the terrain.
    let with = model.generate(&[&enc], Noise::Const).unwrap().remove(0);
    let mut bare = enc.clone();
    bare.feature = None;
    let without = model.generate(&[&bare], Noise::Const).unwrap().remove(0);
    assert!(max_abs_diff(with.data(), without.data()) > 1e-3);
    // A batch mixing latents with and without a correction gives each its own.
    let sampled = model.sample(3, 1.0, (0.0, 500.0)).unwrap();
    // (Batches match single runs to rounding, as without corrections.)
    let batch = model.generate(&[&enc, &sampled], Noise::Const).unwrap();
    assert!(max_abs_diff(batch[0].data(), with.data()) < 5e-3);
    let alone = model.generate(&[&sampled], Noise::Const).unwrap().remove(0);
    assert!(max_abs_diff(batch[1].data(), alone.data()) < 5e-3);
    // Refinement with the correction held changes W+ only; by default it
    // refines the correction too, deterministically.
    let held = Refine {
        feature_lr: 0.0,
        ..Refine::steps(3)
    };
    let refined = model.encode(&[&hf], held).unwrap().remove(0);
    assert_eq!(refined.feature, enc.feature);
    assert_ne!(refined.ws, enc.ws);
    let both = model.encode(&[&hf], Refine::steps(3)).unwrap().remove(0);
    let bf = both.feature.as_ref().unwrap();
    let ef = enc.feature.as_ref().unwrap();
    assert_eq!((bf.res, bf.channels), (ef.res, ef.channels));
    assert!(max_abs_diff(&bf.x, &ef.x) > 0.0 && max_abs_diff(&bf.img, &ef.img) > 0.0);
    assert_ne!(both.ws, enc.ws);
    assert_eq!(
        model.encode(&[&hf], Refine::steps(3)).unwrap().remove(0),
        both
    );
    // StyleMix: the correction goes with the latent that gives the layers
    // through its block.
    let through = styledem::nets::ModelCard::layers_through(fr);
    let n = model.card.num_ws;
    assert_eq!(
        Latent::style_mix(&enc, &sampled, through).unwrap().feature,
        enc.feature
    );
    assert_eq!(
        Latent::style_mix(&enc, &sampled, n).unwrap().feature,
        enc.feature
    );
    assert_eq!(
        Latent::style_mix(&enc, &sampled, through - 1)
            .unwrap()
            .feature,
        None
    );
    assert_eq!(
        Latent::style_mix(&sampled, &enc, 0).unwrap().feature,
        enc.feature
    );
    // Lerp: exact ends; between them the correction scales (none counts as zeros).
    assert_eq!(Latent::lerp(&enc, &sampled, 0.0).unwrap(), enc);
    assert_eq!(Latent::lerp(&enc, &sampled, 1.0).unwrap().feature, None);
    let half = Latent::lerp(&enc, &sampled, 0.5).unwrap();
    let hfeat = half.feature.unwrap();
    for (h, e) in hfeat.x.iter().zip(&f.x) {
        assert!((h - 0.5 * e).abs() < 1e-6);
    }
    // A correction of the wrong shape is refused.
    let mut wrong = enc.clone();
    wrong.feature.as_mut().unwrap().channels += 1;
    let e = model
        .generate(&[&wrong], Noise::Const)
        .unwrap_err()
        .to_string();
    assert!(e.contains("feature correction"), "{e}");
}

/// The shipped fine model's feature correction brings its reconstructions of
/// real terrain it was not trained on (a held-out tile) much closer than its
/// W+ alone (RMSE after retargeting, as a share of each patch's relief), and
/// refining the correction with W+ closer than refining W+ alone.
#[test]
fn the_feature_correction_brings_held_out_terrain_closer() {
    let Some(tile) = common::srtm_tile("N28E083.tif") else {
        return;
    };
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/srtm-90m");
    let model = Model::load(&dir).unwrap();
    assert!(
        model.card.encoder_feature_res > 0,
        "the fine model has a feature head"
    );
    let mut hf = styledem::io::read(&tile).unwrap();
    styledem::terrain::fill::fill_voids(&mut hf).unwrap();
    let hf =
        styledem::terrain::resample::to_square_cells(&hf, Some(model.card.cell_size_m)).unwrap();
    let r = model.card.resolution;
    let patches: Vec<Heightfield> = [(0, 0), (1, 2), (2, 1), (3, 3)]
        .iter()
        .map(|&(i, j)| hf.crop(i * r * 3 / 4, j * r * 3 / 4, r, r).unwrap())
        .collect();
    let refs: Vec<&Heightfield> = patches.iter().collect();
    let error = |latents: Vec<Latent>| -> f64 {
        let lrefs: Vec<&Latent> = latents.iter().collect();
        let out = model.generate(&lrefs, Noise::Const).unwrap();
        out.iter()
            .zip(&patches)
            .map(|(o, p)| {
                let m = match_histogram(o, p).unwrap();
                let s = p.stats();
                let mse = m
                    .data()
                    .iter()
                    .zip(p.data())
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum::<f64>()
                    / (r * r) as f64;
                mse.sqrt() / f64::from(s.max - s.min)
            })
            .sum::<f64>()
            / patches.len() as f64
    };
    let with = error(model.encode(&refs, Refine::NONE).unwrap());
    let without = error(model.encode_w_plus(&refs, Refine::NONE).unwrap());
    assert!(
        with < 0.8 * without,
        "with the correction {with:.4}, W+ alone {without:.4}"
    );
    // Refining the correction with W+ (Encode's default) brings them closer
    // than refining W+ alone through the encoder's correction.
    let steps = 30;
    let held = Refine {
        feature_lr: 0.0,
        ..Refine::steps(steps)
    };
    let w_only = error(model.encode(&refs, held).unwrap());
    let both = error(model.encode(&refs, Refine::steps(steps)).unwrap());
    assert!(
        both < w_only.min(with),
        "{steps} steps: {both:.4} refining the correction too, {w_only:.4} W+ alone, {with:.4} none"
    );
}
