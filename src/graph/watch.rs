//! Watch mode: build, then rebuild whenever the graph file or a file its nodes
//! read changes.
//!
//! As watchexec and bacon do: watch the *parent directories* (editors save by
//! writing a new file and renaming it over the old one), debounce bursts of
//! events, and re-hash the watched files before acting, so touching a file
//! without changing it, or writing outputs into a watched directory, rebuilds
//! nothing. An overflow or rescan event counts as "anything may have changed".
//! A graph that fails to parse or validate leaves the last good outputs in
//! place; the next good save rebuilds. A change that arrives during a rebuild
//! cancels it (between levels, before any export is written) and starts anew.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use notify::{EventKind, RecursiveMode, Watcher};

use super::cache::Cache;
use super::error::{GraphError, GraphErrorKind};
use super::eval::{BuildOptions, BuildReport, build_cancellable};
use super::format::{Graph, load};
use super::node::NodeKind;

/// What the watcher reports.
pub enum WatchEvent<'a, N: NodeKind> {
    /// A build of the graph finished.
    Built(&'a BuildReport<N::Value>, &'a Graph<N>, Duration),
    /// The graph could not be parsed, validated or built; outputs were kept.
    Failed(&'a GraphError),
    /// A rebuild was cancelled by a newer change.
    Superseded,
}

#[derive(Debug, Clone)]
pub struct WatchOptions {
    pub build: BuildOptions,
    /// Poll instead of using the OS's change events.
    pub poll: bool,
    /// Quiet time that ends a burst of events.
    pub debounce: Duration,
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// Content hashes of the watched files (`None`: missing).
fn snapshot(files: &[PathBuf]) -> BTreeMap<PathBuf, Option<[u8; 32]>> {
    files
        .iter()
        .map(|f| {
            (
                f.clone(),
                super::files::digest(f).ok().map(|d| *d.as_bytes()),
            )
        })
        .collect()
}

/// Watches `graph` and rebuilds on every change, forever (until the process
/// ends). Errors only when the watcher itself cannot start.
pub fn watch<N: NodeKind>(
    graph: &Path,
    cache: &Cache<N::Value>,
    opts: &WatchOptions,
    mut on_event: impl FnMut(WatchEvent<'_, N>),
) -> Result<(), notify::Error> {
    let graph = absolute(graph);
    let watched: Arc<Mutex<HashSet<PathBuf>>> =
        Arc::new(Mutex::new(HashSet::from([graph.clone()])));
    let dirty = Arc::new(AtomicBool::new(false));
    let (tx, rx) = mpsc::channel::<()>();
    let handler = {
        let watched = watched.clone();
        let dirty = dirty.clone();
        move |res: notify::Result<notify::Event>| {
            let relevant = match &res {
                // Our own reads (hashing, loading) show up as access events.
                Ok(ev) if matches!(ev.kind, EventKind::Access(_)) => false,
                Ok(ev) => {
                    ev.need_rescan()
                        || matches!(ev.kind, EventKind::Other)
                        || watched
                            .lock()
                            .map(|w| ev.paths.iter().any(|p| w.contains(p)))
                            .unwrap_or(true)
                }
                Err(_) => true,
            };
            if relevant {
                dirty.store(true, Ordering::SeqCst);
                let _ = tx.send(());
            }
        }
    };
    let mut watcher: Box<dyn Watcher> = if opts.poll {
        Box::new(notify::PollWatcher::new(
            handler,
            // Modification times only: the snapshot below hashes what changed
            // (comparing contents re-read every watched file, model weights
            // included, ten times a second).
            notify::Config::default().with_poll_interval(Duration::from_millis(100)),
        )?)
    } else {
        Box::new(notify::recommended_watcher(handler)?)
    };
    let mut dirs: HashSet<PathBuf> = HashSet::new();
    let mut files: Vec<PathBuf> = vec![graph.clone()];

    loop {
        dirty.store(false, Ordering::SeqCst);
        let t = Instant::now();
        let mut before = snapshot(&files);
        match load::<N>(&graph) {
            Ok(g) => {
                files = std::iter::once(graph.clone())
                    .chain(
                        g.nodes
                            .values()
                            .flat_map(|n| n.files(&g.dir))
                            .map(|f| absolute(&f)),
                    )
                    .collect();
                if let Ok(mut w) = watched.lock() {
                    *w = files.iter().cloned().collect();
                }
                before = snapshot(&files);
                for f in &files {
                    if let Some(d) = f.parent()
                        && !dirs.contains(d)
                        && watcher.watch(d, RecursiveMode::NonRecursive).is_ok()
                    {
                        // A directory that does not exist yet is tried again
                        // at the next rebuild.
                        dirs.insert(d.to_path_buf());
                    }
                }
                match build_cancellable(&g, cache, &opts.build, &|_| {}, Some(&dirty)) {
                    Ok(r) => on_event(WatchEvent::Built(&r, &g, t.elapsed())),
                    Err(e) if e.kind == GraphErrorKind::Superseded => {
                        on_event(WatchEvent::Superseded);
                        std::thread::sleep(opts.debounce);
                        while rx.try_recv().is_ok() {}
                        continue;
                    }
                    Err(e) => on_event(WatchEvent::Failed(&e)),
                }
            }
            Err(e) => {
                if let Some(d) = graph.parent()
                    && !dirs.contains(d)
                    && watcher.watch(d, RecursiveMode::NonRecursive).is_ok()
                {
                    dirs.insert(d.to_path_buf());
                }
                on_event(WatchEvent::Failed(&e));
            }
        }
        // Wait for a change of content in a watched file.
        let mut current = snapshot(&files);
        if current != before {
            // Changed while building: go again.
            continue;
        }
        loop {
            if rx.recv().is_err() {
                return Ok(());
            }
            while rx.recv_timeout(opts.debounce).is_ok() {}
            let now = snapshot(&files);
            if now != current {
                break;
            }
            current = now;
        }
    }
}
