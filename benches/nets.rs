//! The networks against PyTorch on the same weights, in one run on this CPU:
//! generator synthesis (W+ → heights) and encoder forward passes at batch 1
//! and 16 for the 64² (coarse) and 128² (fine) architectures, on our fused
//! kernels, on candle's built-in operations, and in PyTorch; then the hottest
//! convolution shapes against a plain GEMM of the same size.
//!
//! `cargo bench --bench nets`. Models are randomly initialised by the trainer
//! (`python3 -m styledem_train export-random`, into `target/bench-models/`),
//! so the bench needs Python with torch; without it, only the Rust side runs
//! on models already there.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use styledem::nets::kernels::{self, Act, ConvShape, Fused};
use styledem::nets::rng::normal_vec;
use styledem::nets::{Backend, Model, Noise};

fn time(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut v: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn training_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("training")
}

fn model_dir(preset: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target/bench-models")
        .join(preset);
    if !dir.join("card.ron").exists() {
        let ok = Command::new("python3")
            .args([
                "-m",
                "styledem_train",
                "export-random",
                "--preset",
                preset,
                "--out",
            ])
            .arg(&dir)
            .current_dir(training_dir())
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if !ok {
            return None;
        }
    }
    Some(dir)
}

/// PyTorch's medians: {batch: (generator ms, encoder ms)}.
fn pytorch(preset: &str, threads: usize) -> Option<serde_json::Value> {
    let out = Command::new("python3")
        .args([
            "-m",
            "styledem_train",
            "bench-infer",
            "--preset",
            preset,
            "--batches",
            "1,16",
        ])
        .args(["--threads", &threads.to_string(), "--iters", "15"])
        .current_dir(training_dir())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

fn main() {
    let threads = rayon::current_num_threads();
    println!("threads: {threads}");
    println!(
        "{:<8} {:>5} {:<10} {:>9} {:>9} {:>9} {:>8}",
        "model", "batch", "network", "fast ms", "candle ms", "torch ms", "fast/torch"
    );
    let mut torch_runs = Vec::new();
    for preset in ["coarse", "fine"] {
        let Some(dir) = model_dir(preset) else {
            println!("{preset}: skipped (no model, and the trainer could not write one)");
            continue;
        };
        let mut fast = Model::load(&dir).expect("load");
        let mut reference = Model::load(&dir).expect("load");
        fast.set_backend(Backend::Fast);
        reference.set_backend(Backend::Candle);
        let torch = pytorch(preset, threads);
        torch_runs.push((preset, torch.clone()));
        let (l, d, r) = (fast.card.num_ws, fast.card.w_dim, fast.card.resolution);
        for n in [1usize, 16] {
            let ws = normal_vec(1, 0, n * l * d);
            let x: Vec<f32> = normal_vec(2, 0, n * r * r)
                .iter()
                .map(|v| v.tanh())
                .collect();
            let runs = if n == 1 { 30 } else { 8 };
            let rows: [(&str, f64, f64); 2] = [
                (
                    "generator",
                    time(runs, || {
                        fast.synthesize(&ws, n, Noise::Const).expect("run");
                    }),
                    time(runs.min(8), || {
                        reference.synthesize(&ws, n, Noise::Const).expect("run");
                    }),
                ),
                (
                    "encoder",
                    time(runs, || {
                        fast.encode_normalised(&x, n).expect("run");
                    }),
                    time(runs.min(8), || {
                        reference.encode_normalised(&x, n).expect("run");
                    }),
                ),
            ];
            for (net, f, c) in rows {
                let t = torch
                    .as_ref()
                    .and_then(|j| j["batches"][n.to_string()][net].as_f64());
                println!(
                    "{:<8} {:>5} {:<10} {:>9.2} {:>9.2} {:>9} {:>8}",
                    preset,
                    n,
                    net,
                    f,
                    c,
                    t.map_or("skipped".into(), |t| format!("{t:.2}")),
                    t.map_or("-".into(), |t| format!("{:.2}", f / t)),
                );
            }
        }
    }

    // The convolution kernel against a plain GEMM of the same size
    // ([cout × cin·9] · [cin·9 × n·h·w]), for the generator's widest layers.
    println!();
    println!(
        "{:<24} {:>9} {:>9} {:>10} {:>10} {:>6}",
        "conv (cin→cout @ h², n)", "conv ms", "gemm ms", "conv GF/s", "gemm GF/s", "ratio"
    );
    for &(cin, cout, h, n) in &[
        (128, 128, 8, 16),
        (128, 64, 16, 16),
        (64, 32, 32, 16),
        (32, 16, 64, 16),
        (16, 8, 128, 16),
        (64, 32, 32, 1),
    ] {
        let shape = ConvShape {
            cin,
            cout,
            k: 3,
            stride: 1,
            pad: 1,
        };
        let x = normal_vec(3, 0, n * cin * h * h);
        let w = normal_vec(4, 0, cout * cin * 9);
        let s = normal_vec(5, 0, n * cin);
        let dm = vec![1.0f32; n * cout];
        let b = vec![0.1f32; cout];
        let fused = Fused {
            in_scale: Some(&s),
            out_scale: Some(&dm),
            noise: None,
            bias: Some(&b),
            residual: None,
        };
        let act = Act::LeakyRelu {
            gain: kernels::LRELU_GAIN,
        };
        let runs = 20;
        let packed = kernels::PackedConv::new(&w, shape);
        let conv = time(runs, || {
            std::hint::black_box(kernels::conv2d_packed(&x, n, h, h, &packed, fused, act));
        });
        let (m, k, p) = (cout, cin * 9, n * h * h);
        let lhs = normal_vec(6, 0, m * k);
        let rhs = normal_vec(7, 0, k * p);
        let mut dst = vec![0.0f32; m * p];
        let gemm_ms = time(runs, || unsafe {
            gemm::gemm(
                m,
                p,
                k,
                dst.as_mut_ptr(),
                1,
                p as isize,
                false,
                lhs.as_ptr(),
                1,
                k as isize,
                rhs.as_ptr(),
                1,
                p as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(threads),
            );
        });
        let flops = 2.0 * (m * k * p) as f64;
        println!(
            "{:<24} {:>9.3} {:>9.3} {:>10.1} {:>10.1} {:>5.0}%",
            format!("{cin}→{cout} @ {h}², {n}"),
            conv,
            gemm_ms,
            flops / conv / 1e6,
            flops / gemm_ms / 1e6,
            100.0 * gemm_ms / conv
        );
    }

    refine_steps(&torch_runs);
    super_resolve_pipeline(threads);
    cascade_pipeline();
}

/// The Cascade pipeline as a sketch-sized input goes through it: 16² cells
/// of 3240 m super-resolved by the coarse model to 540 m, then by the fine
/// model to 90 m (576² cells), without and with the drainage stage.
fn cascade_pipeline() {
    use styledem::Heightfield;
    use styledem::pipeline::{DRAINAGE, NoCache, Options, super_resolve};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let (Ok(c), Ok(f)) = (
        Model::load(&root.join("srtm-540m")),
        Model::load(&root.join("srtm-90m")),
    ) else {
        println!("cascade: skipped (the shipped models are missing)");
        return;
    };
    let n = 16;
    let data = (0..n * n)
        .map(|i| {
            let (x, y) = ((i % n) as f32, (i / n) as f32);
            900.0 + 600.0 * (x / 5.0).sin() * (y / 7.0).cos() + 40.0 * x
        })
        .collect();
    let hf = Heightfield::new(n, n, data, 3240.0).expect("grid");
    let run = |drainage: f64| {
        let opts = Options {
            noise: Noise::Seeded(0),
            drainage,
            ..Options::default()
        };
        let s = super_resolve(&c, &hf, &opts, &NoCache).expect("coarse");
        super_resolve(&f, &s, &opts, &NoCache).expect("fine")
    };
    let cells = run(0.0).len();
    let before = time(3, || {
        run(0.0);
    });
    let after = time(3, || {
        run(DRAINAGE);
    });
    println!();
    println!(
        "cascade 16² × 3240 m → {cells} cells at 90 m: {before:.0} ms without the drainage \
         stage, {after:.0} ms with it ({:.2}×)",
        after / before
    );
}

/// One step of Encode's `refine` (synthesis, backward to W+, Adam) at batch
/// 1, on the differentiable backend against candle's autograd through the
/// reference backend and PyTorch, all three on the squared error alone (what
/// the PyTorch side computes); then Encode's full objective (with the slope,
/// curvature and depression terms) on ours.
fn refine_steps(torch_runs: &[(&str, Option<serde_json::Value>)]) {
    use styledem::nets::refine::{Refine, refine_on};
    println!();
    println!(
        "{:<8} {:>16} {:>19} {:>9} {:>11} {:>17}",
        "model", "refine step ms", "candle autograd ms", "torch ms", "ours/torch", "with terms ms"
    );
    for (preset, torch) in torch_runs {
        let Some(dir) = model_dir(preset) else {
            continue;
        };
        let model = Model::load(&dir).expect("load");
        let g = &model.generator;
        let (l, d, r) = (g.num_ws, g.w_dim, g.resolution);
        let ws = normal_vec(1, 0, l * d);
        let x: Vec<f32> = normal_vec(2, 0, r * r).iter().map(|v| v.tanh()).collect();
        let steps = 10;
        let per_step = |backend: Backend, opts: Refine| {
            time(2, || {
                refine_on(g, &ws, &x, 1, None, Noise::Const, opts, backend).expect("refine");
            }) / steps as f64
        };
        let mse = Refine::steps(steps).mse_only();
        let ours = per_step(Backend::Differentiable, mse);
        let candle = per_step(Backend::Candle, mse);
        let full = per_step(Backend::Differentiable, Refine::steps(steps));
        let torch = torch.as_ref().and_then(|j| j["refine_step"].as_f64());
        println!(
            "{:<8} {:>16.1} {:>19.1} {:>9} {:>11} {:>17.1}",
            preset,
            ours,
            candle,
            torch.map_or("skipped".into(), |t| format!("{t:.1}")),
            torch.map_or("-".into(), |t| format!("{:.2}", ours / t)),
            full,
        );
    }
}

/// The whole SuperResolve pipeline (tile, per patch encode → generate →
/// retarget at batch 1, minimum-error stitch) on k×k patches, (2k−1)² in all,
/// of a smooth terrain at the model's cell size, against the same per-patch
/// pipeline with the PyTorch networks and numpy (`bench-sr`: histogram
/// matching by argsort, a Hann-window blend instead of the cut).
fn super_resolve_pipeline(threads: usize) {
    use styledem::Heightfield;
    use styledem::pipeline::{DRAINAGE, NoCache, Options, super_resolve};
    println!();
    println!(
        "{:<8} {:>4} {:>8} {:>12} {:>12} {:>8} {:>14} {:>14}",
        "model", "k", "patches", "styledem ms", "torch ms", "ratio", "+drainage ms", "ms per patch"
    );
    for (preset, shipped) in [("coarse", "srtm-540m"), ("fine", "srtm-90m")] {
        // The shipped model (what users run), the preset's random export
        // where it is missing; the torch side has the preset's architecture.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(shipped);
        let Some(dir) = Some(dir)
            .filter(|d| d.join("card.ron").exists())
            .or_else(|| model_dir(preset))
        else {
            continue;
        };
        let m = Model::load(&dir).expect("load");
        let torch = Command::new("python3")
            .args(["-m", "styledem_train", "bench-sr", "--preset", preset])
            .args(["--k", "3,6", "--threads", &threads.to_string()])
            .current_dir(training_dir())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok());
        let r = m.card.resolution;
        for k in [3usize, 6] {
            let n = k * r;
            let data = (0..n * n)
                .map(|i| {
                    let (x, y) = ((i % n) as f32, (i / n) as f32);
                    800.0
                        + 500.0 * (x / 37.0).sin() * (y / 53.0).cos()
                        + 200.0 * ((x + y) / 17.0).sin()
                })
                .collect();
            let hf = Heightfield::new(n, n, data, m.card.cell_size_m).expect("grid");
            let opts = |drainage| Options {
                noise: Noise::Const,
                drainage,
                ..Options::default()
            };
            // The pipeline the torch one mirrors (no drainage stage), then
            // as SuperResolve runs it by default.
            let ours = time(3, || {
                super_resolve(&m, &hf, &opts(0.0), &NoCache).expect("run");
            });
            let drained = time(3, || {
                super_resolve(&m, &hf, &opts(DRAINAGE), &NoCache).expect("run");
            });
            let t = torch
                .as_ref()
                .and_then(|j| j["k"][k.to_string()]["ms"].as_f64());
            let patches = (2 * k - 1) * (2 * k - 1);
            println!(
                "{:<8} {:>4} {:>8} {:>12.0} {:>12} {:>8} {:>14.0} {:>14.1}",
                preset,
                k,
                patches,
                ours,
                t.map_or("skipped".into(), |t| format!("{t:.0}")),
                t.map_or("".into(), |t| format!("{:.2}", ours / t)),
                drained,
                drained / patches as f64
            );
        }
    }
}
