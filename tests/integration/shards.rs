//! Sharded builds: `build --shard I/N` round after round, then the build
//! without it, give the outputs of one build, byte for byte; each patch is
//! computed once, shared out evenly; a killed shard re-run, two racing
//! shards and a corrupted cache object all end in the same outputs; and
//! `styledem slurm --submit` builds the example Cascade world the same on a
//! real one-node Slurm cluster (Debian's slurmctld, slurmd and munged,
//! started by tests/tools/slurm.sh), the shards sharing a cache on a real
//! S3-compatible server (moto's, started by tests/tools/s3.sh), where the
//! same faults end the same too.

use std::path::{Path, PathBuf};
use std::process::Command;

use styledem::heightfield::{Crs, GeoRef, Heightfield};
use styledem::io::store::{Put, RemoteStore, Store};
use styledem::io::{self, WriteOptions};

use crate::common;

/// A Cascade world of the tiny models (coarse 540 m, fine 90 m) from a
/// small 3240 m input, with a derived layer after it.
struct World {
    _dir: tempfile::TempDir,
    root: PathBuf,
    /// The environment of every command (the S3 server's settings).
    env: Vec<(&'static str, String)>,
}

const GRAPH: &str = r#"Graph(
    format: 1,
    models: { "coarse": "models/coarse", "fine": "models/fine" },
    nodes: {
        "low":   Load(path: "in.tif"),
        "world": Cascade(input: "low", coarse: "coarse", fine: "fine"),
        "slope": Maps(input: "world", layer: Slope),
        "out":   Export(input: "world", path: "world.tif", preview: "world.png"),
        "out2":  Export(input: "slope", path: "slope.tif"),
    },
)"#;

impl World {
    fn new() -> World {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
        common::copy_model(&fixtures.join("random-tiny"), &root.join("models/coarse"));
        common::copy_model(&fixtures.join("random-tiny-90m"), &root.join("models/fine"));
        let data: Vec<f32> = (0..8 * 6)
            .map(|i| {
                let (x, y) = ((i % 8) as f32, (i / 8) as f32);
                600.0 + 300.0 * (x * 0.9).sin() + 40.0 * y
            })
            .collect();
        let low = Heightfield::new(8, 6, data, 3240.0)
            .unwrap()
            .with_georef(Some(GeoRef {
                crs: Some(Crs::from_epsg(32645)),
                transform: [400_000.0, 3240.0, 0.0, 3_000_000.0, 0.0, -3240.0],
                pixel_is_point: false,
                geokeys: None,
            }));
        io::write(&low, &root.join("in.tif"), &WriteOptions::default()).unwrap();
        std::fs::write(root.join("g.ron"), GRAPH).unwrap();
        World {
            _dir: dir,
            root,
            env: Vec::new(),
        }
    }

    /// `styledem build GRAPH` with the world's environment.
    fn command(&self) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_styledem"));
        c.arg("build")
            .arg(self.graph())
            .current_dir(&self.root)
            .envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    fn graph(&self) -> PathBuf {
        self.root.join("g.ron")
    }

    /// `styledem build` with `args`, into cache `cache` and outputs `out`
    /// (under the world's directory); its report.
    fn build(&self, cache: &str, out: &str, args: &[&str]) -> serde_json::Value {
        let report = self.root.join(format!("report-{}.json", rand_name()));
        let o = self
            .command()
            .args(["--cache", cache, "--out", out, "--report"])
            .arg(&report)
            .args(args)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "build {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap()
    }

    /// Every round of `count` shards, each shard in turn; their reports.
    fn shards(&self, cache: &str, count: usize) -> Vec<serde_json::Value> {
        let rounds = rounds(&self.graph());
        let mut reports = Vec::new();
        for _ in 0..rounds {
            for i in 0..count {
                reports.push(self.build(cache, "shard-out", &["--shard", &format!("{i}/{count}")]));
            }
        }
        reports
    }

    /// The bytes of every file under `out`, by relative path.
    fn outputs(&self, out: &str) -> Vec<(String, Vec<u8>)> {
        let dir = self.root.join(out);
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_file())
            .map(|e| {
                (
                    e.file_name().to_string_lossy().into_owned(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect();
        files.sort();
        files
    }
}

fn rand_name() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    N.fetch_add(1, Ordering::Relaxed)
}

fn rounds(graph: &Path) -> usize {
    let g = styledem::nodes::load(graph).unwrap();
    styledem::graph::shards::shard_rounds(&g).unwrap()
}

/// A node's patch counts in a report (zeros when it has none).
fn patches(report: &serde_json::Value, id: &str) -> (u64, u64, u64) {
    let n = common::report_node(report, id);
    let p = &n["patches"];
    let get = |k: &str| p[k].as_u64().unwrap_or(0);
    (get("computed"), get("cached"), get("deferred"))
}

#[test]
fn sharded_rounds_then_the_final_build_give_one_builds_outputs() {
    let w = World::new();
    // Two rounds: the coarse stage's patches, then the fine stage's (on the
    // coarse stage stitched and drained).
    assert_eq!(rounds(&w.graph()), 2);
    let single = w.build("cache-1", "out-1", &[]);
    let (total, _, _) = patches(&single, "world");
    assert!(total > 100, "{total} patches");

    let shards = w.shards("cache-4", 4);
    // Shards write no output.
    assert!(!w.root.join("shard-out/world.tif").exists());
    // Each patch computed once over all shards and rounds, shared out
    // evenly.
    let per_shard: Vec<u64> = (0..4)
        .map(|i| {
            shards
                .iter()
                .filter(|r| r["shard"]["index"] == i)
                .map(|r| patches(r, "world").0)
                .sum()
        })
        .collect();
    assert_eq!(per_shard.iter().sum::<u64>(), total, "{per_shard:?}");
    let (lo, hi) = (
        per_shard.iter().min().unwrap(),
        per_shard.iter().max().unwrap(),
    );
    assert!(hi - lo <= 4, "unbalanced shares {per_shard:?}");
    // Round 1 leaves the cascade for the next round: its status is deferred.
    assert_eq!(
        common::report_node(&shards[0], "world")["status"],
        "deferred"
    );
    assert_eq!(common::report_node(&shards[0], "out")["status"], "skipped");

    // The final build finds every patch in the cache, computes none,
    // assembles the world (the shards leave that to it) and writes what one
    // build writes.
    let merged = w.build("cache-4", "out-4", &[]);
    assert_eq!(patches(&merged, "world"), (0, total, 0));
    assert_eq!(w.outputs("out-1"), w.outputs("out-4"));
    let digests = |r: &serde_json::Value| -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = r["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| (n["id"].to_string(), n["digest"].to_string()))
            .collect();
        v.sort();
        v
    };
    assert_eq!(digests(&single), digests(&merged));

    // Status sums what the shards left in the cache.
    let status = common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("status")
            .arg(w.graph())
            .args(["--cache", "cache-4"])
            .current_dir(&w.root),
    );
    assert!(
        status.contains(&format!("patches done {total} of {total} seen (100 %)")),
        "{status}"
    );
    assert!(status.contains("4 shards: 4 reported"), "{status}");
}

#[test]
fn rounds_count_the_patch_wise_work_the_input_types_make() {
    let w = World::new();
    let rounds_of = |nodes: &str| {
        let path = w.root.join("r.ron");
        std::fs::write(&path, format!("Graph(format: 1, nodes: {{ {nodes} }})")).unwrap();
        rounds(&path)
    };
    // Retarget is patch-wise on tilings only.
    let hf = r#""a": Load(path: "in.tif"), "b": Load(path: "in.tif"),
        "m": Retarget(input: "a", reference: "b")"#;
    assert_eq!(rounds_of(hf), 0);
    let tiles = r#""a": Load(path: "in.tif"), "ta": Tile(input: "a", size: 4),
        "tb": Tile(input: "a", size: 4), "m": Retarget(input: "ta", reference: "tb"),
        "s": Stitch(tiles: "m")"#;
    assert_eq!(rounds_of(tiles), 1);
    // The world's graph: the cascade's two stages.
    assert_eq!(rounds(&w.graph()), 2);
}

#[test]
fn a_killed_shard_racing_shards_and_a_corrupted_object_end_the_same() {
    faults(&World::new(), "cache-2", None);
}

#[test]
fn the_same_faults_with_the_cache_on_a_real_s3_server() {
    let Some(endpoint) = s3_endpoint() else {
        return;
    };
    let mut w = World::new();
    w.env = s3_env(&endpoint);
    let url = s3_url("faults");
    faults(&w, &url, Some(&s3_store(&endpoint, &url)));
}

/// Shard 1 of 2 killed part way through each round and run again alone to
/// its end, while shard 0 runs twice at once (two processes racing on the
/// same keys), then one object corrupted: the final build finds it out,
/// computes it again and writes one build's outputs. `cache` is a directory
/// or (with `remote`, the store it names) a remote cache, which each
/// process reads through a local tier of its own.
fn faults(w: &World, cache: &str, remote: Option<&RemoteStore>) {
    w.build("cache-1", "out-1", &[]);
    let tier = |name: &str| -> Vec<String> {
        match remote {
            Some(_) => vec!["--local-cache".into(), name.into()],
            None => Vec::new(),
        }
    };
    let killed_tier = match remote {
        Some(_) => w.root.join("lc-killed"),
        None => w.root.join(cache),
    };
    let kill_then_finish = |args: &[&str]| {
        let mut args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        args.extend(tier("lc-killed"));
        let mut child = w
            .command()
            .args(["--cache", cache, "--out", "shard-out", "-q"])
            .args(&args)
            .spawn()
            .unwrap();
        // Killed once it has stored a few objects of its own: mid-run.
        let objects = || {
            std::fs::read_dir(killed_tier.join("cas"))
                .map(|d| {
                    d.flatten()
                        .map(|e| std::fs::read_dir(e.path()).map_or(0, |f| f.count()))
                        .sum::<usize>()
                })
                .unwrap_or(0)
        };
        let before = objects();
        let t0 = std::time::Instant::now();
        while child.try_wait().unwrap().is_none()
            && objects() < before + 3
            && t0.elapsed().as_secs() < 60
        {
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        let _ = child.kill();
        let killed = !child.wait().unwrap().success();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        (killed, w.build(cache, "shard-out", &args))
    };
    let mut kills = 0;
    let mut report = serde_json::Value::Null;
    for _round in 0..2 {
        let racers: Vec<_> = (0..2)
            .map(|i| {
                w.command()
                    .args([
                        "--cache",
                        cache,
                        "--out",
                        "shard-out",
                        "-q",
                        "--shard",
                        "0/2",
                    ])
                    .args(tier(&format!("lc-race-{i}")))
                    .spawn()
                    .unwrap()
            })
            .collect();
        let (killed, r) = kill_then_finish(&["--shard", "1/2"]);
        kills += killed as usize;
        report = r;
        for mut r in racers {
            assert!(r.wait().unwrap().success());
        }
    }
    assert!(
        kills > 0,
        "no shard was killed part way (they ran too fast)"
    );
    // Every object is whole: its name is the digest of its bytes (in the
    // remote store: those the killed shard wrote or read).
    let read = |name: &str| -> Vec<u8> {
        match remote {
            Some(r) => r.get(name).unwrap().unwrap(),
            None => std::fs::read(w.root.join(cache).join(name)).unwrap(),
        }
    };
    let cas = killed_tier.join("cas");
    let mut objects = 0;
    for d in std::fs::read_dir(&cas).unwrap().flatten() {
        for f in std::fs::read_dir(d.path()).unwrap().flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                continue;
            }
            let object = format!("cas/{}/{name}", d.file_name().to_string_lossy());
            assert_eq!(blake3::hash(&read(&object)).to_hex().as_str(), name);
            objects += 1;
        }
    }
    assert!(objects > 10, "{objects} objects");
    // The input's value, which every shard reads, corrupted where the
    // cache keeps it.
    let digest = common::report_node(&report, "low")["digest"]
        .as_str()
        .unwrap()
        .to_string();
    let victim = format!("cas/{}/{digest}", &digest[..2]);
    let mut bytes = read(&victim);
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x55;
    match remote {
        Some(r) => r.put(&victim, &bytes).unwrap(),
        None => std::fs::write(w.root.join(cache).join(&victim), &bytes).unwrap(),
    }
    let tier = tier("lc-final");
    let args: Vec<&str> = tier.iter().map(String::as_str).collect();
    let merged = w.build(cache, "out-2", &args);
    assert_eq!(common::report_node(&merged, "low")["status"], "computed");
    assert_eq!(w.outputs("out-1"), w.outputs("out-2"));
    // Written again, whole.
    assert_eq!(blake3::hash(&read(&victim)).to_hex().as_str(), digest);
}

/// The test S3 server's endpoint (tests/tools/s3.sh, started by .ci/test),
/// or `None` with a note where none runs; CI must have one.
fn s3_endpoint() -> Option<String> {
    match std::env::var("STYLEDEM_TEST_S3_ENDPOINT") {
        Ok(e) if !e.is_empty() => Some(e),
        _ => {
            assert!(
                !common::in_ci(),
                "CI must run the S3 tests (STYLEDEM_TEST_S3_ENDPOINT)"
            );
            eprintln!("skipping: no S3 server (tests/tools/s3.sh start DIR)");
            None
        }
    }
}

/// What points styledem at the test server: the credentials and endpoint
/// in the environment, as the AWS tools read them.
fn s3_env(endpoint: &str) -> Vec<(&'static str, String)> {
    vec![
        ("AWS_ACCESS_KEY_ID", "test".into()),
        ("AWS_SECRET_ACCESS_KEY", "test-secret".into()),
        ("AWS_REGION", "us-east-1".into()),
        ("AWS_ENDPOINT_URL", endpoint.into()),
        ("AWS_ALLOW_HTTP", "true".into()),
    ]
}

/// The test server's store at `url`, opened here.
fn s3_store(endpoint: &str, url: &str) -> RemoteStore {
    RemoteStore::open_with(
        url,
        &[
            ("aws_endpoint", endpoint),
            ("aws_access_key_id", "test"),
            ("aws_secret_access_key", "test-secret"),
            ("aws_region", "us-east-1"),
            ("aws_allow_http", "true"),
        ],
    )
    .unwrap()
}

/// A prefix of the test bucket that no other test or run uses.
fn s3_url(what: &str) -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    format!("s3://styledem-test/{what}-{}-{t}", std::process::id())
}

#[test]
fn racing_writers_on_s3_leave_one_whole_object() {
    let Some(endpoint) = s3_endpoint() else {
        return;
    };
    let store = s3_store(&endpoint, &s3_url("race"));
    // Sixteen writers at once, each with bytes of its own, on one name:
    // one write is taken (the server's If-None-Match), the others find it.
    let written: Vec<bool> = std::thread::scope(|scope| {
        let hs: Vec<_> = (0..16u8)
            .map(|i| {
                let store = &store;
                scope.spawn(move || store.put_new("ac/race", &[i; 10_000]).unwrap() == Put::Written)
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(written.iter().filter(|&&w| w).count(), 1, "{written:?}");
    let winner = written.iter().position(|&w| w).unwrap() as u8;
    assert_eq!(store.get("ac/race").unwrap().unwrap(), vec![winner; 10_000]);
}

/// Every file under `dir`, by path relative to it, with its bytes.
fn tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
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

/// The example Cascade world (`graphs/cascade-90m.ron`: 65 km of the
/// Annapurna range at 3240 m cascaded to 90 m through the shipped models,
/// with and without the drainage stage) as 4 shards × 2 rounds of job
/// arrays and a merge job on a real Slurm cluster, against a local build.
#[test]
fn slurm_job_arrays_build_the_example_cascade_on_a_real_cluster() {
    let graph = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs/cascade-90m.ron");
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let scripts = t.join("slurm");
    // The shards share a cache on the test S3 server (credentials in the
    // environment, which sbatch passes on to the jobs), each job reading
    // it through a local tier; a directory where no server runs.
    let endpoint = s3_endpoint();
    let cache = match &endpoint {
        Some(_) => s3_url("slurm"),
        None => t.join("cache-s").display().to_string(),
    };
    let slurm = |extra: &[&str], conf: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_styledem"));
        c.arg("slurm")
            .arg(&graph)
            .args(["--shards", "4", "--cache", &cache]);
        if let Some(e) = &endpoint {
            c.arg("--local-cache")
                .arg(t.join("local-tier"))
                .envs(s3_env(e));
        }
        c.arg("--out")
            .arg(t.join("out-s"))
            .arg("--scripts")
            .arg(&scripts)
            .args(extra);
        if let Some(conf) = conf {
            c.env("SLURM_CONF", conf);
        }
        common::run_ok(&mut c)
    };
    let out = slurm(&["--", "--cpus-per-task=1"], None);
    assert!(out.contains("2 round(s) of 4 shards"), "{out}");
    let round = std::fs::read_to_string(scripts.join("round-2.sbatch")).unwrap();
    assert!(round.contains("#SBATCH --array=0-3"), "{round}");
    assert!(round.contains("#SBATCH --cpus-per-task=1"), "{round}");
    assert!(
        round.contains("--shard \"$SLURM_ARRAY_TASK_ID/4\""),
        "{round}"
    );
    let submit = std::fs::read_to_string(scripts.join("submit.sh")).unwrap();
    assert!(submit.contains("--dependency=afterok:$dep"), "{submit}");

    // The real cluster: tests/tools/slurm.sh started by .ci/test (SLURM_CONF
    // set), or here on a machine that has Slurm.
    let Some(conf) = slurm_conf() else {
        assert!(!common::in_ci(), "CI must run the Slurm test (SLURM_CONF)");
        eprintln!("skipping the cluster run: no Slurm (tests/tools/slurm.sh start DIR)");
        return;
    };
    common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("build")
            .arg(&graph)
            .arg("--cache")
            .arg(t.join("cache-1"))
            .arg("--out")
            .arg(t.join("out-1"))
            .arg("--report")
            .arg(t.join("single.json")),
    );
    let single: serde_json::Value =
        serde_json::from_slice(&std::fs::read(t.join("single.json")).unwrap()).unwrap();
    let submitted = slurm(&["--submit", "--", "--cpus-per-task=1"], Some(&conf));
    let merge = submitted
        .lines()
        .find_map(|l| l.strip_prefix("merge.sbatch "))
        .unwrap_or_else(|| panic!("no merge job id in {submitted:?}"))
        .trim()
        .to_string();
    // Wait (at most 10 minutes) for the merge job to leave the queue.
    let t0 = std::time::Instant::now();
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-j", &merge, "-o", "%T %r"])
            .env("SLURM_CONF", &conf)
            .output()
            .unwrap();
        let state = String::from_utf8_lossy(&q.stdout).trim().to_string();
        if state.is_empty() {
            break;
        }
        // A round that failed leaves the merge waiting for ever.
        assert!(
            !state.contains("DependencyNeverSatisfied"),
            "a round failed; its logs: {}",
            std::fs::read_dir(&scripts)
                .unwrap()
                .flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "log"))
                .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
                .collect::<Vec<_>>()
                .join("\n")
        );
        assert!(
            t0.elapsed().as_secs() < 600,
            "the jobs did not finish: {state}"
        );
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    let log = std::fs::read_to_string(scripts.join("merge.log")).unwrap_or_default();
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(scripts.join("report.json"))
            .unwrap_or_else(|_| panic!("the merge wrote no report; its log:\n{log}")),
    )
    .unwrap();
    // The merge computed no patch: every one came from a shard.
    for id in ["cascade", "undrained"] {
        let (total, _, _) = patches(&single, id);
        assert!(total > 100, "{id}: {total} patches");
        assert_eq!(patches(&report, id), (0, total, 0), "{id}: {log}");
    }
    let (a, b) = (tree(&t.join("out-1")), tree(&t.join("out-s")));
    assert_eq!(
        a.len(),
        11,
        "{:?}",
        a.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert!(a == b, "the merged outputs differ from the local build's");
    if let Some(e) = &endpoint {
        // No credential in the scripts: they reached the jobs in the
        // environment.
        let round = std::fs::read_to_string(scripts.join("round-1.sbatch")).unwrap();
        assert!(!round.contains("test-secret"), "{round}");
        // The jobs shared one node and so one local tier; a build on a
        // machine of its own (a local tier of its own) finds every value in
        // S3, computes nothing and writes the same outputs.
        let again = t.join("again.json");
        common::run_ok(
            Command::new(env!("CARGO_BIN_EXE_styledem"))
                .arg("build")
                .arg(&graph)
                .args(["--cache", &cache, "--local-cache"])
                .arg(t.join("other-machine"))
                .arg("--out")
                .arg(t.join("out-again"))
                .arg("--report")
                .arg(&again)
                .envs(s3_env(e)),
        );
        let again: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&again).unwrap()).unwrap();
        for n in again["nodes"].as_array().unwrap() {
            assert!(n["kind"] == "Export" || n["status"] == "cached", "{n}");
        }
        assert!(
            tree(&t.join("out-again")) == a,
            "the outputs through S3 differ"
        );
        assert!(
            again["cache_traffic"]["bytes_read"].as_u64().unwrap() > 0,
            "{again}"
        );
    }
}

/// The test cluster's configuration, when one runs.
fn slurm_conf() -> Option<String> {
    let conf = std::env::var("SLURM_CONF").ok()?;
    let up = Command::new("sinfo")
        .args(["-h", "-o", "%t"])
        .env("SLURM_CONF", &conf)
        .output()
        .is_ok_and(|o| o.status.success());
    up.then_some(conf)
}

#[test]
fn k8s_manifests_are_indexed_jobs_that_validate_against_the_schemas() {
    let w = World::new();
    let dir = w.root.join("k8s");
    let out = common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("k8s")
            .arg(w.graph())
            .args([
                "--shards",
                "4",
                "--image",
                "styledem:test",
                "--claim",
                "terrain",
            ])
            .args(["--cache", "cache-k", "--out", "out-k", "--cpus", "2"])
            .arg("--manifests")
            .arg(&dir)
            .current_dir(&w.root),
    );
    assert!(out.contains("2 round(s) of 4 shards"), "{out}");
    let job = |f: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.join(f)).unwrap()).unwrap()
    };
    let r1 = job("round-1.json");
    assert_eq!(r1["kind"], "Job");
    assert_eq!(r1["spec"]["completionMode"], "Indexed");
    assert_eq!(r1["spec"]["completions"], 4);
    let c = &r1["spec"]["template"]["spec"]["containers"][0];
    let args: Vec<&str> = c["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    assert!(args.contains(&"$(JOB_COMPLETION_INDEX)/4"), "{args:?}");
    // Paths as the containers see them, under the claim's mount.
    assert!(args.contains(&"/styledem/g.ron"), "{args:?}");
    assert!(args.contains(&"/styledem/cache-k"), "{args:?}");
    let merge = job("merge.json");
    assert!(merge["spec"].get("completionMode").is_none());
    let submit = std::fs::read_to_string(dir.join("submit.sh")).unwrap();
    assert!(
        submit.contains("kubectl wait --for=condition=complete --timeout=24h job/styledem-g-r1"),
        "{submit}"
    );
    // A path outside the claim's directory is refused, naming it.
    let o = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("k8s")
        .arg(w.graph())
        .args([
            "--shards",
            "4",
            "--image",
            "i",
            "--claim",
            "c",
            "--cache",
            "/tmp/elsewhere",
        ])
        .current_dir(&w.root)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(64));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not inside --workdir"));

    // With the cache on S3: the URL passed on, a scratch volume for the
    // local tier, the credentials from a Secret, none in the manifests.
    let s3 = w.root.join("k8s-s3");
    common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("k8s")
            .arg(w.graph())
            .args([
                "--shards",
                "4",
                "--image",
                "styledem:test",
                "--claim",
                "terrain",
            ])
            .args([
                "--cache",
                "s3://terrain-cache/g",
                "--env-secret",
                "s3-creds",
            ])
            .arg("--manifests")
            .arg(&s3)
            .current_dir(&w.root),
    );
    let r1: serde_json::Value =
        serde_json::from_slice(&std::fs::read(s3.join("round-1.json")).unwrap()).unwrap();
    let pod = &r1["spec"]["template"]["spec"];
    let c = &pod["containers"][0];
    assert_eq!(c["envFrom"][0]["secretRef"]["name"], "s3-creds");
    let args = c["args"].to_string();
    assert!(
        args.contains(r#""--cache","s3://terrain-cache/g","--local-cache""#),
        "{args}"
    );
    assert!(pod["volumes"].to_string().contains("emptyDir"), "{pod}");

    // Kubernetes' own JSON schemas (kubernetes-validate, from PyPI, installed
    // by .ci/test), strictly: no property Kubernetes does not know.
    let v = Command::new("kubernetes-validate")
        .args(["--strict", "-k", "1.30.0"])
        .arg(dir.join("round-1.json"))
        .arg(dir.join("round-2.json"))
        .arg(dir.join("merge.json"))
        .arg(s3.join("round-1.json"))
        .arg(s3.join("merge.json"))
        .output();
    match v {
        Ok(v) => assert!(
            v.status.success(),
            "{}{}",
            String::from_utf8_lossy(&v.stdout),
            String::from_utf8_lossy(&v.stderr)
        ),
        Err(_) => {
            assert!(!common::in_ci(), "CI must have kubernetes-validate");
            eprintln!("skipping the schema check: pip install kubernetes-validate");
        }
    }
}
