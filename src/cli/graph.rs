//! The commands on graph files: `build`, `watch`, `check`, `graph`, `set`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::ValueEnum;
use styledem::graph::eval::OutputStatus;
use styledem::graph::{BuildOptions, NodeKind, NodeReport, Status};
use styledem::nodes::Cache;

use super::{Usage, graph_report, info, messages, verbosity};

/// What `build` and `watch` share.
#[derive(clap::Args, Clone)]
pub struct RunArgs {
    /// The graph file (RON).
    pub graph: PathBuf,
    /// Output directory for Export paths (default: the graph's directory).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// The cache: a directory (default: .styledem/cache beside the graph),
    /// or a store that shards on other machines share, `s3://BUCKET/PREFIX`
    /// (credentials and endpoint from the AWS_* environment variables) or
    /// `file:///PATH` (a shared file system), read through --local-cache.
    #[arg(long, value_name = "DIR|URL")]
    cache: Option<String>,
    /// With a remote --cache: the local directory that keeps a copy of what
    /// is read from it (default: .styledem/cache beside the graph).
    #[arg(long, value_name = "DIR")]
    local_cache: Option<PathBuf>,
    /// Worker threads (default: one per core).
    #[arg(short = 'j', long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Allow Export paths outside the output directory.
    #[arg(long)]
    pub allow_outside_out: bool,
    /// `json`: also print one JSON object a line on stdout for each node as
    /// it finishes, each output and each build's end or failure (as cargo's
    /// `--message-format json`), for editors and add-ons.
    #[arg(long, value_enum, default_value_t = MessageFormat::Human)]
    message_format: MessageFormat,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MessageFormat {
    Human,
    Json,
}

impl RunArgs {
    pub fn graph_dir(&self) -> PathBuf {
        self.graph
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."))
            .to_path_buf()
    }

    /// The cache that --cache names, opened (a remote store is only
    /// configured: nothing is requested yet).
    pub fn cache(&self) -> anyhow::Result<Cache> {
        let memory = styledem::graph::cache::DEFAULT_MEMORY_BYTES;
        Ok(match self.cache_url() {
            Some(url) => {
                let remote = styledem::io::store::RemoteStore::open(url)?;
                Cache::with_remote(Some(self.cache_dir()), Box::new(remote), memory)
            }
            None => Cache::new(Some(self.cache_dir()), memory),
        })
    }

    /// The remote store's URL, when --cache names one.
    pub fn cache_url(&self) -> Option<&str> {
        self.cache
            .as_deref()
            .filter(|c| styledem::io::store::is_url(c))
    }

    /// The local cache directory: --cache, or with a remote --cache the
    /// read-through tier (--local-cache).
    pub fn cache_dir(&self) -> PathBuf {
        let default = || self.graph_dir().join(".styledem").join("cache");
        match (&self.cache, self.cache_url()) {
            (_, Some(_)) => self.local_cache.clone().unwrap_or_else(default),
            (Some(dir), None) => PathBuf::from(dir),
            (None, None) => default(),
        }
    }

    /// --local-cache, when given.
    pub fn local_cache(&self) -> Option<&std::path::Path> {
        self.local_cache.as_deref()
    }

    /// Where the cache is, as messages name it.
    pub fn cache_shown(&self) -> String {
        match self.cache_url() {
            Some(url) => format!("{url} (read through {})", self.cache_dir().display()),
            None => self.cache_dir().display().to_string(),
        }
    }

    pub fn out_dir(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| self.graph_dir())
    }

    fn options(&self, explain: bool, locked: bool) -> BuildOptions {
        BuildOptions {
            out_dir: self.out_dir(),
            jobs: self.jobs,
            explain,
            locked,
            allow_outside_out: self.allow_outside_out,
            shard: None,
            values: false,
        }
    }
}

#[derive(clap::Args)]
pub struct BuildArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Write a JSON build report (nodes, statuses, digests, outputs).
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,
    /// Say why each computed node ran.
    #[arg(long)]
    explain: bool,
    /// Write nothing and exit 1 if any output would change.
    #[arg(long)]
    locked: bool,
    /// Build shard I of N: this shard's share of the patch-wise work (and
    /// of the other nodes) into the cache, writing no output. Run every
    /// shard (in as many rounds as `styledem status` says, or through
    /// `styledem slurm`), then the build without --shard assembles and
    /// writes the outputs from the cache.
    #[arg(long, value_name = "I/N", value_parser = styledem::graph::node::Shard::parse, conflicts_with = "locked")]
    shard: Option<styledem::graph::node::Shard>,
}

#[derive(clap::Args)]
pub struct WatchArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Poll for changes instead of using file-system events.
    #[arg(long)]
    pub poll: bool,
    /// Quiet time that ends a burst of changes, in milliseconds.
    #[arg(long, default_value_t = 20)]
    pub debounce_ms: u64,
    /// Serve a live page of the exports (hillshade, 3D view, brush
    /// strokes and sliders that edit the graph file) at ADDR (default
    /// 127.0.0.1 on a free port; the address is printed).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:0")]
    pub serve: Option<std::net::SocketAddr>,
}

#[derive(clap::Args)]
pub struct CheckArgs {
    /// The graph file (RON).
    pub graph: PathBuf,
}

#[derive(clap::Args)]
pub struct GraphArgs {
    /// The graph file (RON).
    pub graph: PathBuf,
    /// As Graphviz DOT.
    #[arg(long)]
    pub dot: bool,
    /// As JSON: each node's kind, parameters and inputs, in build order.
    #[arg(long, conflicts_with = "dot")]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct SetArgs {
    /// The graph file (RON).
    pub graph: PathBuf,
    /// NODE.FIELD
    pub target: String,
    /// The new value, as RON (a number, a string in quotes, a list …).
    pub value: String,
}

pub fn build(a: BuildArgs) -> anyhow::Result<ExitCode> {
    let graph = &a.run.graph;
    let json = a.run.message_format == MessageFormat::Json;
    // A failed load or build also ends the JSON messages.
    let failed = |e: anyhow::Error| {
        if json {
            messages::failed(&e);
        }
        e
    };
    let g = styledem::nodes::load(graph).map_err(|e| failed(e.into()))?;
    let cache = a.run.cache().map_err(failed)?;
    let opts = BuildOptions {
        shard: a.shard,
        ..a.run.options(a.explain, a.locked)
    };
    // A progress bar on a terminal; plain lines otherwise (CI logs).
    use std::io::IsTerminal;
    let v = verbosity();
    let bar = (std::io::stderr().is_terminal() && !v.quiet).then(|| {
        let b = indicatif::ProgressBar::new(g.nodes.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} nodes {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let on_node = |n: &NodeReport| {
        if json {
            messages::node(n);
        }
        if v.verbose > 0 && n.status != Status::Computed {
            let status = format!("{:?}", n.status).to_lowercase();
            let line = format!("{status} {} ({})", n.id, n.kind);
            match &bar {
                Some(b) => b.println(line),
                None => eprintln!("{line}"),
            }
        }
        let deferred = (n.status == Status::Deferred && !v.quiet).then(|| {
            let p = n.patches.unwrap_or_default();
            format!(
                "deferred {} ({}): {} patches computed, {} cached, {} left to other shards",
                n.id, n.kind, p.computed, p.cached, p.deferred
            )
        });
        let line = deferred.or_else(|| {
            (n.status == Status::Computed && !v.quiet).then(|| {
                // Nodes that work patch by patch say how many they recomputed.
                let parts = n.patches.as_ref().map_or(String::new(), |t| {
                    format!(
                        ", {} of {} patches computed",
                        t.computed,
                        t.computed + t.cached
                    )
                });
                let why = n
                    .reason
                    .as_ref()
                    .map_or(String::new(), |r| format!(": {r}"));
                let warn = n.warning.as_ref().map_or(String::new(), |w| {
                    format!("\nwarning: node {:?}: {w}", n.id)
                });
                format!(
                    "computed {} ({}) in {:.1} ms{parts}{why}{warn}",
                    n.id, n.kind, n.ms
                )
            })
        });
        match &bar {
            Some(b) => {
                if let Some(l) = line {
                    b.println(l);
                }
                b.set_message(n.id.clone());
                b.inc(1);
            }
            None => {
                if let Some(l) = line {
                    eprintln!("{l}");
                }
            }
        }
    };
    let r = styledem::graph::build(&g, &cache, &opts, &on_node);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let r = r.map_err(|e| failed(e.into()))?;
    if json {
        messages::finished(&r, r.ms);
    }
    for o in &r.outputs {
        let what = match o.status {
            OutputStatus::Written => "wrote",
            OutputStatus::Unchanged => "unchanged",
            OutputStatus::WouldChange => "would change",
            OutputStatus::Removed => "removed",
        };
        if o.status != OutputStatus::Unchanged || v.verbose > 0 {
            info!("{what} {}", o.path);
        }
    }
    match r.shard {
        None => info!(
            "built {}: {} nodes computed, {} cached, in {:.0} ms",
            graph.display(),
            r.computed,
            r.cached,
            r.ms
        ),
        Some(shard) => {
            let p = r.nodes.iter().filter_map(|n| n.patches).fold(
                styledem::graph::eval::PatchCounts::default(),
                |a, p| styledem::graph::eval::PatchCounts {
                    computed: a.computed + p.computed,
                    cached: a.cached + p.cached,
                    deferred: a.deferred + p.deferred,
                    cached_own: a.cached_own + p.cached_own,
                },
            );
            let left = r.nodes.len() - r.computed - r.cached;
            info!(
                "built shard {}/{} of {}: {} patches computed, {} found in the cache, {} left                  to other shards; {} nodes whole, {left} left to a later round or the final                  build, in {:.0} ms",
                shard.index,
                shard.count,
                graph.display(),
                p.computed,
                p.cached,
                p.deferred,
                r.computed + r.cached,
                r.ms
            );
        }
    }
    if let (Some(t), Some(url)) = (&r.cache_traffic, a.run.cache_url()) {
        info!(
            "cache {url}: {} objects read ({:.1} MB), {} written ({:.1} MB), {} requests",
            t.objects_read,
            t.bytes_read as f64 / 1e6,
            t.objects_written,
            t.bytes_written as f64 / 1e6,
            t.requests
        );
        if t.writes_failed > 0 {
            eprintln!(
                "warning: cache {url}: {} background writes failed; what they held is made again by the \
                 build that needs it",
                t.writes_failed
            );
        }
    }
    if let Some(p) = &a.report {
        super::write_json(p, &r)?;
    }
    if a.locked && r.would_change() {
        eprintln!("error: --locked: outputs are out of date; nothing was written");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

pub fn watch(a: WatchArgs) -> anyhow::Result<ExitCode> {
    let WatchArgs {
        run,
        poll,
        debounce_ms,
        serve,
    } = a;
    let cache = run.cache()?;
    let opts = styledem::graph::watch::WatchOptions {
        // The live page shows every node's value.
        build: BuildOptions {
            values: true,
            ..run.options(false, false)
        },
        poll,
        debounce: std::time::Duration::from_millis(debounce_ms),
    };
    let json = run.message_format == MessageFormat::Json;
    let graph = run.graph;
    use std::io::Write;
    let server = match serve {
        Some(addr) => {
            let s = styledem::serve::Server::start(addr, &graph)
                .with_context(|| format!("cannot serve the live page on {addr}"))?;
            eprintln!("serving the live page at {}", s.url());
            if json {
                messages::serving(&s.url());
            }
            Some(s)
        }
        None => None,
    };
    styledem::graph::watch::watch::<styledem::nodes::Node>(&graph, &cache, &opts, |ev| {
        use styledem::nodes::WatchEvent;
        if let Some(s) = &server {
            s.update(&ev);
        }
        if json {
            match &ev {
                WatchEvent::Built(r, _, t) => {
                    for n in &r.nodes {
                        messages::node(n);
                    }
                    messages::finished(r, t.as_secs_f64() * 1e3);
                }
                WatchEvent::Failed(e) => messages::watch_failed(e),
                WatchEvent::Superseded => messages::superseded(),
            }
        }
        match ev {
            WatchEvent::Built(r, _, t) => {
                let written = r
                    .outputs
                    .iter()
                    .filter(|o| o.status == OutputStatus::Written)
                    .count();
                info!(
                    "built: {} computed, {} cached, {} outputs written, {:.0} ms",
                    r.computed,
                    r.cached,
                    written,
                    t.as_secs_f64() * 1e3
                );
            }
            WatchEvent::Failed(e) => {
                eprintln!("{:?}", graph_report(e));
                eprintln!("watching: the last good outputs are kept");
            }
            WatchEvent::Superseded => info!("rebuild superseded by a newer change"),
        }
        let _ = std::io::stderr().flush();
    })?;
    Ok(ExitCode::SUCCESS)
}

pub fn check(a: CheckArgs) -> anyhow::Result<ExitCode> {
    let CheckArgs { graph } = a;
    let g = styledem::nodes::load(&graph)?;
    styledem::graph::validate::validate(&g)?;
    styledem::graph::validate::check_export_paths(&g, false)?;
    println!("{}: ok, {} nodes", graph.display(), g.nodes.len());
    Ok(ExitCode::SUCCESS)
}

pub fn graph(a: GraphArgs) -> anyhow::Result<ExitCode> {
    let GraphArgs { graph, dot, json } = a;
    let g = styledem::nodes::load(&graph)?;
    let order = styledem::graph::validate::validate(&g)?;
    if json {
        let nodes: Vec<serde_json::Value> = order
            .iter()
            .map(|id| {
                let n = &g.nodes[id];
                let params = serde_json::to_value(n)
                    .ok()
                    .and_then(|v| v.as_object()?.values().next().cloned())
                    .unwrap_or_default();
                let inputs: Vec<&str> = n.inputs().iter().map(|i| i.node).collect();
                serde_json::json!({
                    "id": id, "kind": n.kind(), "params": params, "inputs": inputs,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({ "graph": graph.display().to_string(), "nodes": nodes })
        );
    } else if dot {
        println!("digraph styledem {{");
        println!("  rankdir=LR;");
        for id in &order {
            println!("  {:?} [label=\"{}\\n{}\"];", id, id, g.nodes[id].kind());
        }
        for id in &order {
            for i in g.nodes[id].inputs() {
                println!("  {:?} -> {:?};", i.node, id);
            }
        }
        println!("}}");
    } else {
        for id in &order {
            let ins: Vec<&str> = g.nodes[id].inputs().iter().map(|i| i.node).collect();
            println!("{id} ({}) <- {}", g.nodes[id].kind(), ins.join(", "));
        }
    }
    Ok(ExitCode::SUCCESS)
}

pub fn set(a: SetArgs) -> anyhow::Result<ExitCode> {
    let SetArgs {
        graph,
        target,
        value,
    } = a;
    let Some((node, field)) = target.split_once('.') else {
        return Err(Usage(format!(
            "{target:?}: name the field as NODE.FIELD, such as style.seed"
        ))
        .into());
    };
    let edit = styledem::graph::edit::Edit::Set {
        node: node.to_string(),
        field: field.to_string(),
        value: value.clone(),
    };
    styledem::graph::edit::apply_to_file::<styledem::nodes::Node>(&graph, &edit)?;
    println!("{}: {node}.{field} = {value}", graph.display());
    Ok(ExitCode::SUCCESS)
}
