//! Builds sharded across a cluster: `slurm` (job-array scripts, chained
//! round after round, then the merge) and `status` (what the shards left in
//! the cache).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use super::Usage;
use super::graph::RunArgs;

#[derive(clap::Args)]
pub struct SlurmArgs {
    #[command(flatten)]
    run: RunArgs,
    /// How many shards each round runs (the job array's size).
    #[arg(long, value_name = "N")]
    shards: usize,
    /// Where to write the scripts (default: slurm/ beside the graph).
    #[arg(long, value_name = "DIR")]
    scripts: Option<PathBuf>,
    /// Submit them (sbatch, each round after the one before, the merge
    /// last) and print the job ids.
    #[arg(long)]
    submit: bool,
    /// Options for every job, as `#SBATCH` lines (after `--`: such as
    /// `-- --partition=cpu --time=2:00:00 --cpus-per-task=16`).
    #[arg(last = true, value_name = "SBATCH OPTIONS")]
    sbatch: Vec<String>,
}

/// An absolute form of `p` (the jobs run elsewhere, from another
/// directory).
fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    std::path::absolute(p).with_context(|| format!("{}: cannot make it absolute", p.display()))
}

/// `s` quoted for bash.
fn quote(s: &str) -> String {
    if !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-=:,+%@".contains(&b))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// One job script: `#SBATCH` lines, then the command.
fn script(name: &str, log: &Path, array: Option<usize>, sbatch: &[String], cmd: &str) -> String {
    let mut s = String::from("#!/bin/bash\n");
    s += &format!("#SBATCH --job-name={}\n", quote(name));
    s += &format!("#SBATCH --output={}\n", quote(&log.display().to_string()));
    if let Some(n) = array {
        s += &format!("#SBATCH --array=0-{}\n", n - 1);
    }
    for o in sbatch {
        s += &format!("#SBATCH {o}\n");
    }
    s += "set -euo pipefail\n";
    s += &format!("exec {cmd}\n");
    s
}

pub fn slurm(a: SlurmArgs) -> anyhow::Result<ExitCode> {
    if a.shards == 0 {
        return Err(Usage("--shards must be at least 1".into()).into());
    }
    if let Some(bad) = a.sbatch.iter().find(|o| o.contains('\n')) {
        return Err(Usage(format!("{bad:?}: an sbatch option on one line, please")).into());
    }
    let g = styledem::nodes::load(&a.run.graph)?;
    let rounds = styledem::graph::shards::shard_rounds(&g)?.max(1);
    let graph = absolute(&a.run.graph)?;
    let stem = graph
        .file_stem()
        .map_or("graph".into(), |s| s.to_string_lossy().into_owned());
    let scripts = absolute(
        &a.scripts
            .clone()
            .unwrap_or_else(|| a.run.graph_dir().join("slurm")),
    )?;
    std::fs::create_dir_all(&scripts)
        .with_context(|| format!("cannot create {}", scripts.display()))?;
    let exe = std::env::current_exe().context("cannot find the styledem executable")?;
    // A remote cache is passed on as it is, read through a directory of
    // the node the job runs on (the credentials reach the jobs in the
    // environment sbatch exports); a local one is made absolute.
    let cache = match a.run.cache_url() {
        Some(url) => format!(
            "{} --local-cache {}",
            quote(url),
            match a.run.local_cache() {
                Some(d) => quote(&absolute(d)?.display().to_string()),
                None => "\"${TMPDIR:-/tmp}/styledem-cache\"".to_string(),
            }
        ),
        None => quote(&absolute(&a.run.cache_dir())?.display().to_string()),
    };
    let common = format!(
        "{} build {} --cache {cache} --out {}{}",
        quote(&exe.display().to_string()),
        quote(&graph.display().to_string()),
        quote(&absolute(&a.run.out_dir())?.display().to_string()),
        a.run.jobs.map_or(String::new(), |j| format!(" --jobs {j}"))
            + if a.run.allow_outside_out {
                " --allow-outside-out"
            } else {
                ""
            }
    );
    let mut files = Vec::new();
    for r in 1..=rounds {
        let name = format!("round-{r}.sbatch");
        let text = script(
            &format!("styledem-{stem}-r{r}"),
            &scripts.join(format!("round-{r}-%a.log")),
            Some(a.shards),
            &a.sbatch,
            &format!("{common} --shard \"$SLURM_ARRAY_TASK_ID/{}\"", a.shards),
        );
        files.push((name, text));
    }
    files.push((
        "merge.sbatch".into(),
        script(
            &format!("styledem-{stem}-merge"),
            &scripts.join("merge.log"),
            None,
            &a.sbatch,
            &format!(
                "{common} --report {}",
                quote(&scripts.join("report.json").display().to_string())
            ),
        ),
    ));
    // Each round waits for the whole array before it (afterok: every task
    // succeeded), the merge for the last round.
    let mut submit = String::from(
        "#!/bin/bash\n# Submits the rounds of shards, each after the one before, then the merge.\n\
         set -euo pipefail\ncd \"$(dirname \"$0\")\"\ndep=\n",
    );
    for (name, _) in &files {
        submit += &format!(
            "id=$(sbatch --parsable ${{dep:+--dependency=afterok:$dep}} {name})\nid=${{id%%;*}}\necho \"{name} $id\"\ndep=$id\n"
        );
    }
    files.push(("submit.sh".into(), submit));
    for (name, text) in &files {
        super::write_file(&scripts.join(name), text.as_bytes())?;
    }
    println!(
        "{}: {rounds} round(s) of {} shards, then the merge: {}",
        a.run.graph.display(),
        a.shards,
        scripts.join("submit.sh").display()
    );
    if a.submit {
        let out = std::process::Command::new("bash")
            .arg(scripts.join("submit.sh"))
            .output()
            .context("cannot run bash to submit the jobs")?;
        print!("{}", String::from_utf8_lossy(&out.stdout));
        if !out.status.success() {
            anyhow::bail!(
                "sbatch refused the jobs: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    run: RunArgs,
}

pub fn status(a: StatusArgs) -> anyhow::Result<ExitCode> {
    let g = styledem::nodes::load(&a.run.graph)?;
    let rounds = styledem::graph::shards::shard_rounds(&g)?;
    let cache = a.run.cache()?;
    let all = styledem::graph::shards::shard_progress(&g, &cache);
    println!(
        "{}: {rounds} round(s) of patch-wise work; cache {}",
        a.run.graph.display(),
        a.run.cache_shown()
    );
    if all.is_empty() {
        println!("no shard of this graph has reported to this cache");
        return Ok(ExitCode::SUCCESS);
    }
    let mut counts: Vec<usize> = all.iter().map(|p| p.count).collect();
    counts.dedup();
    for n in counts {
        let of: Vec<_> = all.iter().filter(|p| p.count == n).collect();
        let done: usize = of.iter().map(|p| p.done).sum();
        let seen = of.iter().map(|p| p.seen).max().unwrap_or(0);
        println!(
            "{n} shards: {} reported; patches done {done} of {seen} seen{}",
            of.len(),
            if seen > 0 {
                format!(" ({:.0} %)", 100.0 * done as f64 / seen as f64)
            } else {
                String::new()
            }
        );
        for p in of {
            println!(
                "  shard {}/{}: {} of its patches done, {} nodes whole, {} left (last run ended at {})",
                p.index, p.count, p.done, p.nodes_done, p.nodes_left, p.finished_at
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct K8sArgs {
    #[command(flatten)]
    run: RunArgs,
    /// How many shards each round runs (the Indexed Job's completions).
    #[arg(long, value_name = "N")]
    shards: usize,
    /// The container image, with styledem on its PATH.
    #[arg(long, value_name = "IMAGE")]
    image: String,
    /// The PersistentVolumeClaim (ReadWriteMany) that holds `--workdir`:
    /// the graph, its inputs and models, the cache and the outputs.
    #[arg(long, value_name = "NAME")]
    claim: String,
    /// The directory here that the claim holds; the graph, --cache and
    /// --out must lie inside it (default: the graph's directory).
    #[arg(long, value_name = "DIR")]
    workdir: Option<PathBuf>,
    /// Where the claim is mounted in the containers.
    #[arg(long, value_name = "PATH", default_value = "/styledem")]
    mount: String,
    /// CPUs each shard requests (and uses: `-j`).
    #[arg(long, value_name = "N", default_value_t = 1)]
    cpus: usize,
    /// With a remote --cache: the Secret whose keys (AWS_ACCESS_KEY_ID,
    /// AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL …) become the containers'
    /// environment, so that no credential is in the manifests.
    #[arg(long, value_name = "NAME")]
    env_secret: Option<String>,
    /// Where to write the manifests (default: k8s/ beside the graph).
    #[arg(long, value_name = "DIR")]
    manifests: Option<PathBuf>,
}

/// Where a pod keeps its copy of what it reads from a remote cache.
const LOCAL_CACHE: &str = "/styledem-local-cache";

/// A name Kubernetes takes (RFC 1123 label: lower case, digits, `-`).
fn k8s_name(s: &str) -> String {
    let n: String = s
        .to_ascii_lowercase()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    n.trim_matches('-').chars().take(40).collect()
}

/// A Job running `args` in `image`: an Indexed Job of `shards` completions,
/// or (none) one pod.
fn job(a: &K8sArgs, name: &str, shards: Option<usize>, args: Vec<String>) -> serde_json::Value {
    use serde_json::json;
    let cpu = a.cpus.to_string();
    let mut spec = json!({
        "backoffLimit": 3 * shards.unwrap_or(1),
        "template": {
            "metadata": { "labels": { "app.kubernetes.io/name": "styledem", "styledem/job": name } },
            "spec": {
                "restartPolicy": "Never",
                "containers": [{
                    "name": "styledem",
                    "image": a.image,
                    "command": ["styledem"],
                    "args": args,
                    "resources": {
                        "requests": { "cpu": cpu },
                        "limits": { "cpu": cpu },
                    },
                    "volumeMounts": [{ "name": "work", "mountPath": a.mount }],
                }],
                "volumes": [{
                    "name": "work",
                    "persistentVolumeClaim": { "claimName": a.claim },
                }],
            },
        },
    });
    if a.run.cache_url().is_some() {
        let pod = &mut spec["template"]["spec"];
        if let Some(v) = pod["volumes"].as_array_mut() {
            v.push(json!({ "name": "local-cache", "emptyDir": {} }));
        }
        let c = &mut pod["containers"][0];
        if let Some(v) = c["volumeMounts"].as_array_mut() {
            v.push(json!({ "name": "local-cache", "mountPath": LOCAL_CACHE }));
        }
        if let Some(secret) = &a.env_secret {
            c["envFrom"] = json!([{ "secretRef": { "name": secret } }]);
        }
    }
    if let Some(n) = shards {
        spec["completionMode"] = json!("Indexed");
        spec["completions"] = json!(n);
        spec["parallelism"] = json!(n);
    }
    json!({
        "apiVersion": "batch/v1",
        "kind": "Job",
        "metadata": { "name": name, "labels": { "app.kubernetes.io/name": "styledem" } },
        "spec": spec,
    })
}

pub fn k8s(a: K8sArgs) -> anyhow::Result<ExitCode> {
    if a.shards == 0 || a.cpus == 0 {
        return Err(Usage("--shards and --cpus must be at least 1".into()).into());
    }
    let g = styledem::nodes::load(&a.run.graph)?;
    let rounds = styledem::graph::shards::shard_rounds(&g)?.max(1);
    let work = absolute(&a.workdir.clone().unwrap_or_else(|| a.run.graph_dir()))?;
    // A path here as the containers see it, under the claim's mount.
    let inside = |p: &Path, what: &str| -> anyhow::Result<String> {
        let abs = absolute(p)?;
        let rel = abs.strip_prefix(&work).map_err(|_| {
            Usage(format!(
                "{what} {} is not inside --workdir {} (the directory the claim holds)",
                abs.display(),
                work.display()
            ))
        })?;
        Ok(Path::new(&a.mount).join(rel).display().to_string())
    };
    let graph = inside(&a.run.graph, "the graph")?;
    // A remote cache is read through a scratch volume of each pod.
    let cache = match a.run.cache_url() {
        Some(url) => vec![
            url.to_string(),
            "--local-cache".to_string(),
            LOCAL_CACHE.to_string(),
        ],
        None => vec![inside(&a.run.cache_dir(), "the cache")?],
    };
    if a.env_secret.is_some() && a.run.cache_url().is_none() {
        return Err(Usage("--env-secret is for a remote --cache (s3://…)".into()).into());
    }
    let out = inside(&a.run.out_dir(), "the output directory")?;
    let stem = k8s_name(
        &a.run
            .graph
            .file_stem()
            .map_or("graph".into(), |s| s.to_string_lossy().into_owned()),
    );
    let dir = absolute(
        &a.manifests
            .clone()
            .unwrap_or_else(|| a.run.graph_dir().join("k8s")),
    )?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let common = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = vec!["build".into(), graph.clone(), "--cache".into()];
        v.extend(cache.iter().cloned());
        v.extend(["--out".to_string(), out.clone()]);
        v.extend(["-j".to_string(), a.cpus.to_string()]);
        if a.run.allow_outside_out {
            v.push("--allow-outside-out".into());
        }
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let mut files = Vec::new();
    for r in 1..=rounds {
        let name = format!("styledem-{stem}-r{r}");
        // Kubernetes expands $(VAR) in args from the container's
        // environment, where an Indexed Job puts the pod's index.
        let shard = format!("$(JOB_COMPLETION_INDEX)/{}", a.shards);
        let m = job(&a, &name, Some(a.shards), common(&["--shard", &shard]));
        files.push((format!("round-{r}.json"), name, m));
    }
    let name = format!("styledem-{stem}-merge");
    let m = job(&a, &name, None, common(&[]));
    files.push(("merge.json".into(), name, m));
    let mut submit = String::from(
        "#!/bin/bash\n# Applies the rounds of shards, each once the one before completed, then the merge.\n\
         set -euo pipefail\ncd \"$(dirname \"$0\")\"\n",
    );
    for (file, name, _) in &files {
        submit += &format!(
            "kubectl apply -f {file}\nkubectl wait --for=condition=complete --timeout=24h job/{name}\n"
        );
    }
    for (file, _, m) in &files {
        let p = dir.join(file);
        let mut text = serde_json::to_vec_pretty(m)?;
        text.push(b'\n');
        super::write_file(&p, &text)?;
    }
    let p = dir.join("submit.sh");
    super::write_file(&p, submit.as_bytes())?;
    println!(
        "{}: {rounds} round(s) of {} shards (Indexed Jobs), then the merge Job: {}",
        a.run.graph.display(),
        a.shards,
        p.display()
    );
    Ok(ExitCode::SUCCESS)
}
