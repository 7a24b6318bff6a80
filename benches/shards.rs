//! Sharded builds against one build of the same Cascade world, in the same
//! run (`cargo bench --bench shards [-- TILE.tif... [SHARDS]]`): CPU seconds of
//! every shard of every round plus the merge over the single build's, the
//! largest shard's CPU over the mean, and the bytes that went through the
//! shared remote cache per patch, each shard and the merge reading it
//! through a local tier of its own (as machines of their own would). The
//! remote cache is the S3 server at `STYLEDEM_TEST_S3_ENDPOINT`
//! (tests/tools/s3.sh) when that is set, otherwise a `file://` store. Every
//! build runs on one thread (`-j 1`), so that CPU seconds count work, not
//! waiting. The world: whole SRTM tiles of `../shared/dem` (default
//! N28E083, the Annapurna range; several make several worlds in one graph)
//! at 90 m, each reduced to 3240 m and cascaded back through the shipped
//! models; the outputs are checked identical. The machine's speed varies
//! from run to run by more than the shards add, so the whole sequence (the
//! single build, every shard of every round, the merge) runs
//! `STYLEDEM_BENCH_REPEATS` times (default 3), each time on a fresh cache
//! and between two single builds. The figures: the median over the repeats
//! of the shards and merge over the mean of the single builds around them
//! (a drift of the machine's speed cancels), and, for comparison, each
//! process at its least CPU over the repeats.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `styledem ARGS` and returns its CPU seconds (user + system), from
/// bash's `times` for its child.
fn cpu(args: &[&str], env: &[(&str, String)]) -> f64 {
    let out = Command::new("bash")
        .envs(env.iter().map(|(k, v)| (k, v)))
        .arg("-c")
        .arg(r#""$@" >/dev/null 2>"$STYLEDEM_BENCH_ERR"; s=$?; times; exit $s"#)
        .arg("_")
        .arg(env!("CARGO_BIN_EXE_styledem"))
        .args(args)
        .env(
            "STYLEDEM_BENCH_ERR",
            std::env::temp_dir().join("shards-bench.err"),
        )
        .output()
        .expect("bash runs");
    assert!(
        out.status.success(),
        "styledem {args:?} failed: {}",
        std::fs::read_to_string(std::env::temp_dir().join("shards-bench.err")).unwrap_or_default()
    );
    // `times`: the shell's own line, then its children's: "0m1.234s 0m0.056s".
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or("");
    line.split_whitespace()
        .map(|t| {
            let (m, s) = t
                .trim_end_matches('s')
                .split_once('m')
                .unwrap_or(("0", "0"));
            m.parse::<f64>().unwrap_or(0.0) * 60.0 + s.parse::<f64>().unwrap_or(0.0)
        })
        .sum()
}

fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The tiles (each a world of its own in the one graph, as a studio
    // reviews several) and the shard count.
    let mut tiles: Vec<PathBuf> = args
        .iter()
        .filter(|a| a.parse::<usize>().is_err())
        .map(PathBuf::from)
        .collect();
    if tiles.is_empty() {
        tiles.push(root.join("../shared/dem/srtm3/N28E083.tif"));
    }
    let shards: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(4);
    if let Some(t) = tiles.iter().find(|t| !t.exists()) {
        println!("shards: skipped ({} is missing)", t.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let graph = d.join("world.ron");
    let mut nodes = String::new();
    for (k, tile) in tiles.iter().enumerate() {
        nodes += &format!(
            r#"
        "tile{k}":   Load(path: {:?}),
        "filled{k}": FillVoids(input: "tile{k}"),
        "real{k}":   Resample(input: "filled{k}", cell_size: 90.0),
        "low{k}":    Resample(input: "real{k}", cell_size: 3240.0),
        "world{k}":  Cascade(input: "low{k}", coarse: "coarse", fine: "fine"),
        "out{k}":    Export(input: "world{k}", path: "world{k}.tif", preview: "world{k}.png"),"#,
            std::path::absolute(tile).unwrap()
        );
    }
    std::fs::write(
        &graph,
        format!(
            r#"Graph(
    format: 1,
    models: {{ "coarse": {:?}, "fine": {:?} }},
    nodes: {{{nodes}
    }},
)"#,
            root.join("models/srtm-540m"),
            root.join("models/srtm-90m"),
        ),
    )
    .unwrap();
    let g = graph.to_str().unwrap();
    let path = |p: &str| d.join(p).to_string_lossy().into_owned();
    let (c1, o1, on) = (path("c1"), path("o1"), path("on"));
    // The remote cache and the environment that reaches it (`run`: a fresh
    // prefix or directory for each repeat).
    let (env, server) = match std::env::var("STYLEDEM_TEST_S3_ENDPOINT") {
        Ok(endpoint) if !endpoint.is_empty() => {
            let env = vec![
                ("AWS_ACCESS_KEY_ID", "bench".to_string()),
                ("AWS_SECRET_ACCESS_KEY", "bench".to_string()),
                ("AWS_REGION", "us-east-1".to_string()),
                ("AWS_ENDPOINT_URL", endpoint.clone()),
                ("AWS_ALLOW_HTTP", "true".to_string()),
            ];
            (env, Some(endpoint))
        }
        _ => (Vec::new(), None),
    };
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    let remote = |run: usize| match &server {
        Some(_) => format!("s3://styledem-test/bench-{stamp}-{run}"),
        None => url::Url::from_directory_path(d.join(format!("remote-{run}")))
            .unwrap()
            .to_string(),
    };
    let server = match &server {
        Some(endpoint) => format!("S3 at {endpoint}"),
        None => "a file:// store".to_string(),
    };
    let report = |name: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join(name)).unwrap()).unwrap()
    };
    let rounds = {
        let g = styledem::nodes::load(&graph).unwrap();
        styledem::graph::shards::shard_rounds(&g).unwrap()
    };
    let repeats: usize = std::env::var("STYLEDEM_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3)
        .max(1);
    // Each process's least CPU over the repeats: the single build, every
    // (round, shard), the merge.
    let least = |a: &mut f64, b: f64| *a = a.min(b);
    let mut single = f64::INFINITY;
    let mut per_run = vec![vec![f64::INFINITY; shards]; rounds];
    let mut merge = f64::INFINITY;
    let mut reports = Vec::new();
    // Each repeat's ratio against the mean of a single build just before
    // and one just after its shards (which cancels a drift of the machine's
    // speed over the repeat), and its largest shard over the mean.
    let mut ratios = Vec::new();
    let mut spreads = Vec::new();
    let single_build = || {
        for p in [&c1, &o1] {
            let _ = std::fs::remove_dir_all(p);
        }
        cpu(&["build", g, "--cache", &c1, "--out", &o1, "-j", "1"], &env)
    };
    for run in 0..repeats {
        let url = remote(run);
        let _ = std::fs::remove_dir_all(&on);
        let before = single_build();
        least(&mut single, before);
        let mut this_run = vec![0.0; shards];
        reports.clear();
        for (r, round) in per_run.iter_mut().enumerate() {
            for (i, t) in round.iter_mut().enumerate() {
                let s = format!("{i}/{shards}");
                let (tier, rep) = (path(&format!("tier-{run}-{i}")), format!("r{r}-{i}.json"));
                let c = cpu(
                    &[
                        "build",
                        g,
                        "--cache",
                        &url,
                        "--local-cache",
                        &tier,
                        "--out",
                        &on,
                        "-j",
                        "1",
                        "--shard",
                        &s,
                        "--report",
                        &path(&rep),
                    ],
                    &env,
                );
                least(t, c);
                this_run[i] += c;
                reports.push(report(&rep));
            }
        }
        let m = cpu(
            &[
                "build",
                g,
                "--cache",
                &url,
                "--local-cache",
                &path(&format!("tier-{run}-merge")),
                "--out",
                &on,
                "-j",
                "1",
                "--report",
                &path("merge.json"),
            ],
            &env,
        );
        least(&mut merge, m);
        reports.push(report("merge.json"));
        let after = single_build();
        least(&mut single, after);
        assert_eq!(
            files(Path::new(&o1)),
            files(Path::new(&on)),
            "outputs differ"
        );
        let sum: f64 = this_run.iter().sum();
        ratios.push((sum + m) / ((before + after) / 2.0));
        spreads.push(this_run.iter().cloned().fold(0.0, f64::max) / (sum / shards as f64));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        (v[(n - 1) / 2] + v[n / 2]) / 2.0
    };
    let range = |v: &[f64]| format!("{:.3}–{:.3}", v[0], v[v.len() - 1]);
    let (ratio, spread) = (median(&mut ratios), median(&mut spreads));
    let per_shard: Vec<f64> = (0..shards)
        .map(|i| per_run.iter().map(|round| round[i]).sum())
        .collect();
    let merged = report("merge.json");
    let total: f64 = per_shard.iter().sum::<f64>() + merge;
    let mean = per_shard.iter().sum::<f64>() / shards as f64;
    let max = per_shard.iter().cloned().fold(0.0, f64::max);
    let node = |id: &str| {
        merged["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["id"] == id)
            .unwrap()
            .clone()
    };
    let patches: u64 = (0..tiles.len())
        .map(|k| {
            node(&format!("world{k}"))["patches"]["cached"]
                .as_u64()
                .unwrap()
        })
        .sum();
    let traffic = |field: &str| -> u64 {
        reports
            .iter()
            .map(|r| r["cache_traffic"][field].as_u64().unwrap_or(0))
            .sum()
    };
    let (up, down) = (traffic("bytes_written"), traffic("bytes_read"));
    println!(
        "{}: {rounds} rounds × {shards} shards through {server}, {repeats} runs; shards + merge \
         over the single builds around them: median {ratio:.3} ({}; goal ≤ 1.1); largest shard / \
         mean: median {spread:.3} ({}; goal ≤ 1.1); each process at its least: single build \
         {single:.1} CPU-s, shards + merge {total:.1} (merge {merge:.1}, shards {per_shard:.1?}), \
         ratio {:.3}, largest / mean {:.3}; {patches} patches; through the remote cache {:.1} MB \
         written, {:.1} MB read, {} requests: {:.1} KB per patch; outputs identical",
        tiles
            .iter()
            .map(|t| t.file_name().unwrap_or_default().to_string_lossy())
            .collect::<Vec<_>>()
            .join(" + "),
        range(&ratios),
        range(&spreads),
        total / single,
        max / mean,
        up as f64 / 1e6,
        down as f64 / 1e6,
        traffic("requests"),
        (up + down) as f64 / patches.max(1) as f64 / 1e3,
    );
}
