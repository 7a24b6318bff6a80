//! The command line's commands, one function each (grouped by what they
//! work on), and what they share: verbosity, progress bars, the JSON
//! messages, exit codes, error reports.

use styledem::graph::GraphError;
use styledem::io;

/// How much the CLI prints, set once from the global flags.
#[derive(Clone, Copy)]
pub struct Verbosity {
    pub quiet: bool,
    pub verbose: u8,
}

pub static VERBOSITY: std::sync::OnceLock<Verbosity> = std::sync::OnceLock::new();

pub fn verbosity() -> Verbosity {
    VERBOSITY.get().copied().unwrap_or(Verbosity {
        quiet: false,
        verbose: 0,
    })
}

/// `eprintln!` unless `-q`.
macro_rules! info_ {
    ($($t:tt)*) => {
        if !$crate::cli::verbosity().quiet {
            eprintln!($($t)*);
        }
    };
}

/// A progress bar on a terminal (none under `-q` or when stderr is not a
/// terminal: CI logs get the final lines only), and the library's
/// [`styledem::progress::Progress`] that moves it: each stage's name, done
/// and total.
fn progress_bar(what: &str) -> (styledem::progress::Progress, Option<indicatif::ProgressBar>) {
    use std::io::IsTerminal;
    if verbosity().quiet || !std::io::stderr().is_terminal() {
        return (Default::default(), None);
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} {msg:>10} {bar:30} {pos}/{len} {elapsed}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(what.to_string());
    let b = bar.clone();
    let progress = styledem::progress::Progress::new(move |stage, done, total| {
        b.set_message(stage.to_string());
        b.set_length(total);
        b.set_position(done);
    });
    (progress, Some(bar))
}

/// `f`'s result, with a progress bar (see [`progress_bar`]) moved by the
/// [`styledem::progress::Progress`] it is given, cleared at the end.
pub fn with_progress<T>(what: &str, f: impl FnOnce(styledem::progress::Progress) -> T) -> T {
    let (progress, bar) = progress_bar(what);
    let r = f(progress);
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    r
}

pub(crate) use info_ as info;

pub mod cluster;
pub mod dataset;
pub mod eval;
pub mod files;
pub mod graph;

/// What a 16-bit PNG or RAW heightmap without a sidecar does not say.
#[derive(clap::Args, Clone, Copy, Default)]
pub struct StatedArgs {
    /// A 16-bit PNG or RAW input's heights of code 0 and of the top code, in
    /// metres (required without its sidecar; replaces the sidecar's).
    #[arg(long, value_name = "LO,HI", value_parser = parse_range)]
    range: Option<(f64, f64)>,
    /// Its cell size in metres (likewise).
    #[arg(long, value_name = "M")]
    input_cell_size: Option<f64>,
}

impl StatedArgs {
    pub fn stated(self) -> io::sidecar::Stated {
        io::sidecar::Stated {
            range: self.range,
            cell_size: self.input_cell_size,
        }
    }
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (lo, hi) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: give two heights as LO,HI"))?;
    let num = |v: &str| v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}"));
    Ok((num(lo)?, num(hi)?))
}

/// The machine-readable messages of `--message-format json`: one JSON object
/// a line on stdout, tagged by `reason`.
pub mod messages {
    use std::io::Write;

    use serde_json::{Value, json};
    use styledem::graph::eval::OutputReport;
    use styledem::graph::{GraphError, NodeReport};
    use styledem::nodes::BuildReport;

    fn emit(v: Value) {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{v}");
        let _ = out.flush();
    }

    fn tagged(reason: &str, body: impl serde::Serialize) -> Value {
        let mut v = serde_json::to_value(body).unwrap_or(Value::Null);
        if let Value::Object(m) = &mut v {
            m.insert("reason".into(), json!(reason));
        }
        v
    }

    /// A node finished (computed or from the cache).
    pub fn node(n: &NodeReport) {
        emit(tagged("node-finished", n));
    }

    /// The outputs of a build, then its end.
    pub fn finished(r: &BuildReport, ms: f64) {
        for o in &r.outputs {
            output(o);
        }
        emit(json!({
            "reason": "build-finished",
            "success": true,
            "graph": r.graph,
            "computed": r.computed,
            "cached": r.cached,
            "ms": ms,
        }));
    }

    fn output(o: &OutputReport) {
        emit(tagged("output", o));
    }

    /// A build that failed, located where the error is in the graph file.
    pub fn failed(e: &anyhow::Error) {
        let mut v = json!({
            "reason": "build-finished",
            "success": false,
            "message": e.to_string(),
        });
        if let Some(g) = e.downcast_ref::<GraphError>() {
            graph_error(&mut v, g);
        }
        emit(v);
    }

    /// A rebuild of `watch` that failed (the last good outputs are kept).
    pub fn watch_failed(g: &GraphError) {
        let mut v = json!({
            "reason": "build-finished",
            "success": false,
            "message": g.message,
        });
        graph_error(&mut v, g);
        emit(v);
    }

    fn graph_error(v: &mut Value, g: &GraphError) {
        v["file"] = json!(g.file.display().to_string());
        v["message"] = json!(g.message);
        if let Some((line, column)) = g.line_col() {
            v["line"] = json!(line);
            v["column"] = json!(column);
        }
        if let Some(h) = &g.help {
            v["help"] = json!(h);
        }
    }

    /// `watch --serve` is listening.
    pub fn serving(url: &str) {
        emit(json!({ "reason": "serving", "url": url }));
    }

    /// A rebuild of `watch` given up for a newer change.
    pub fn superseded() {
        emit(json!({ "reason": "build-superseded" }));
    }
}

/// The exit codes, as sysexits.h names them (and `--locked`'s 1).
pub mod exit {
    pub const USAGE: u8 = 64;
    pub const DATA: u8 = 65;
    pub const IO: u8 = 74;
}

/// A command line that names a wrong combination of arguments.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Usage(pub String);

/// The exit code for an error: I/O when the file system failed, else bad
/// input (a usage error for [`Usage`]).
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if let Some(g) = e.downcast_ref::<GraphError>() {
        return match g.kind {
            styledem::graph::GraphErrorKind::Io => exit::IO,
            _ => exit::DATA,
        };
    }
    if let Some(e) = e.downcast_ref::<styledem::Error>() {
        return if e.is_io() { exit::IO } else { exit::DATA };
    }
    if e.downcast_ref::<std::io::Error>().is_some() {
        return exit::IO;
    }
    if e.downcast_ref::<Usage>().is_some() {
        return exit::USAGE;
    }
    exit::DATA
}

/// A graph error as a miette report: file, line, column and a caret.
pub fn graph_report(e: &GraphError) -> miette::Report {
    let mut d = miette::MietteDiagnostic::new(e.headline());
    if let Some(span) = &e.span {
        let label = match e.line_col() {
            Some((l, c)) => format!("line {l}, column {c}"),
            None => "here".to_string(),
        };
        d = d.with_label(miette::LabeledSpan::at(span.clone(), label));
    }
    if let Some(h) = &e.help {
        d = d.with_help(h.clone());
    }
    // The snippet shows the span's line; a line too long to quote (see
    // `excerpt`) leaves the headline's line and column alone.
    let line_len = e.span.as_ref().map_or(0, |span| {
        let text = &e.source_text;
        let at = span.start.min(text.len());
        let start = text[..at].rfind('\n').map_or(0, |i| i + 1);
        let end = text[at..].find('\n').map_or(text.len(), |i| at + i);
        end - start
    });
    if line_len > styledem::error::EXCERPT_CHARS {
        return miette::Report::new(d);
    }
    miette::Report::new(d).with_source_code(miette::NamedSource::new(
        e.file.display().to_string(),
        e.source_text.to_string(),
    ))
}

pub fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Writes a report as pretty JSON, atomically.
pub fn write_json(path: &std::path::Path, report: &impl serde::Serialize) -> anyhow::Result<()> {
    write_file(path, &serde_json::to_vec_pretty(report)?)
}

/// Writes `bytes` to `path`, atomically.
pub fn write_file(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    styledem::io::write_atomic(path, |w| {
        std::io::Write::write_all(w, bytes).map_err(|e| styledem::Error::Io {
            path: path.to_path_buf(),
            source: e,
        })
    })?;
    Ok(())
}
