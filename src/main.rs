//! The `styledem` command line. A thin layer over the library: parse the
//! arguments, call the library, print, and map errors to exit codes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use styledem::graph::eval::OutputStatus;
use styledem::graph::{BuildOptions, Cache, GraphError, NodeReport, Status};
use styledem::heightfield::Heightfield;
use styledem::io::{self, Compression, Format, SampleType, WriteOptions};
use styledem::terrain;

#[derive(Parser)]
#[command(
    name = "styledem",
    version,
    about = "Author terrains as reproducible dataflow graphs",
    long_about = "styledem reads and writes real elevation data (GeoTIFF, SRTM .hgt, ESRI\n\
ASCII, 16-bit PNG, RAW), renders hillshade previews, and builds terrain graphs.\n\n\
Errors in input files print one line naming the file (and, in a graph, the
node, line and column).

Exit codes (as sysexits.h): 0 success; 1 `build --locked` found outputs out
of date; 64 a command line that does not parse; 65 bad input (a file that
cannot be decoded, a graph that does not validate, a parameter a node
refuses); 74 a file that cannot be read or written (missing, no permission,
disk full)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// The largest grid, in cells, that a file or node may make (default
    /// 2^28: 1 GiB of heights; at most 2^30). Larger ones are refused before
    /// anything is allocated.
    #[arg(long, global = true, value_name = "CELLS")]
    max_cells: Option<u64>,
    /// Print errors only: no per-node lines, outputs, summaries or
    /// progress bars.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// Print more: cached nodes and unchanged outputs too (`build`).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Colour in diagnostics: `auto` (a terminal, unless NO_COLOR is set),
    /// `always` or `never`.
    #[arg(long, global = true, value_enum, default_value_t = ColorArg::Auto)]
    color: ColorArg,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ColorArg {
    Auto,
    Always,
    Never,
}

/// How much the CLI prints, set once from the global flags.
#[derive(Clone, Copy)]
struct Verbosity {
    quiet: bool,
    verbose: u8,
}

static VERBOSITY: std::sync::OnceLock<Verbosity> = std::sync::OnceLock::new();

fn verbosity() -> Verbosity {
    VERBOSITY.get().copied().unwrap_or(Verbosity {
        quiet: false,
        verbose: 0,
    })
}

/// `eprintln!` unless `-q`.
macro_rules! info {
    ($($t:tt)*) => {
        if !verbosity().quiet {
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

/// What a 16-bit PNG or RAW heightmap without a sidecar does not say.
#[derive(clap::Args, Clone, Copy, Default)]
struct StatedArgs {
    /// A 16-bit PNG or RAW input's heights of code 0 and of the top code, in
    /// metres (required without its sidecar; replaces the sidecar's).
    #[arg(long, value_name = "LO,HI", value_parser = parse_range)]
    range: Option<(f64, f64)>,
    /// Its cell size in metres (likewise).
    #[arg(long, value_name = "M")]
    input_cell_size: Option<f64>,
}

impl StatedArgs {
    fn stated(self) -> io::sidecar::Stated {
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

#[derive(Subcommand)]
enum Command {
    /// Print a heightfield's size, cell size, CRS, elevation range and voids.
    Info {
        /// A heightfield file (.tif, .hgt, .asc, .png, .r16, .raw).
        file: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        stated: StatedArgs,
    },
    /// Convert between formats, optionally to square cells and without voids.
    ///
    /// The formats are chosen by the extensions; `--square` or `--cell-size`
    /// resample to square metric cells, `--fill-voids` fills nodata cells.
    Convert {
        /// Input heightfield.
        input: PathBuf,
        /// Output heightfield (.tif, .hgt, .asc, .png, .r16, .raw).
        output: PathBuf,
        /// Resample to square cells of this many metres (bicubic when
        /// enlarging, area-averaging when shrinking).
        #[arg(long, value_name = "M")]
        cell_size: Option<f64>,
        /// Resample a geographic grid to square metric cells at its own
        /// north–south cell size.
        #[arg(long, conflicts_with = "cell_size")]
        square: bool,
        /// Fill voids (membrane inpainting) before writing.
        #[arg(long)]
        fill_voids: bool,
        /// GeoTIFF sample type.
        #[arg(long = "type", value_enum, default_value_t = TypeArg::Float32)]
        sample_type: TypeArg,
        /// GeoTIFF compression.
        #[arg(long, value_enum, default_value_t = CompressionArg::Deflate)]
        compression: CompressionArg,
        /// Write a Cloud-Optimized GeoTIFF (512² tiles, averaged overviews,
        /// IFDs first, as GDAL's COG driver).
        #[arg(long)]
        cog: bool,
        /// Also write a hillshade preview PNG.
        #[arg(long, value_name = "PNG")]
        preview: Option<PathBuf>,
        #[command(flatten)]
        stated: StatedArgs,
    },
    /// Render a hillshade preview PNG.
    ///
    /// A multi-directional hillshade over a hypsometric colour ramp.
    Preview {
        /// Input heightfield.
        input: PathBuf,
        /// Output PNG.
        output: PathBuf,
        /// Shrink so that neither side exceeds this many pixels.
        #[arg(long, value_name = "PIXELS")]
        max_size: Option<usize>,
        #[command(flatten)]
        stated: StatedArgs,
    },
    /// Realism metrics of a heightfield, as JSON.
    ///
    /// Breaching and filling volumes (Lindsay 2016, Barnes 2014), slope
    /// distribution, power-spectrum slope.
    Metrics {
        /// A heightfield file.
        file: PathBuf,
        /// Fill voids first (otherwise voids are outlets).
        #[arg(long)]
        fill_voids: bool,
        #[command(flatten)]
        stated: StatedArgs,
    },
    /// How real a model's samples and encodings are, against real patches.
    ///
    /// Breaching volume, slope distribution, curvature and power-spectrum
    /// slope of generated samples and encoder reconstructions against real
    /// patches cut from the reference tiles (a table; --json FILE for the
    /// full report).
    #[command(after_help = "Examples:
  styledem eval --model models/srtm-90m --reference graphs/data/N28E083-annapurna.tif
  styledem eval --model models/srtm-90m --refine 100 --json eval.json --reference TILE.tif...")]
    Eval {
        /// A model directory (card.ron, generator.safetensors, encoder.safetensors).
        #[arg(long)]
        model: PathBuf,
        /// Reference DEM tiles (typically the held-out ones).
        #[arg(long, num_args = 1.., required = true)]
        reference: Vec<PathBuf>,
        /// Generated samples (seeds SEED..SEED+N).
        #[arg(long, default_value_t = 64)]
        samples: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Truncation ψ of the samples (1 = none).
        #[arg(long, default_value_t = 1.0)]
        truncation: f32,
        /// At most this many real patches.
        #[arg(long, default_value_t = 64)]
        max_real: usize,
        /// Refine each encoded latent with N Adam steps through the generator
        /// (as Encode's `refine: N`); 0 measures the encoder alone.
        #[arg(long, default_value_t = 0)]
        refine: usize,
        /// Refine by the squared error alone, without Encode's slope,
        /// curvature and depression terms (recorded as realism_refineN_mse).
        #[arg(long)]
        refine_mse_only: bool,
        /// The refinement's learning rate for the encoder's feature
        /// correction, in units of its own RMS (Encode's: 0.05; 0 holds it
        /// as encoded and refines W+ alone). Other than Encode's, recorded
        /// as realism_refineN_featureX.
        #[arg(long, default_value_t = styledem::nets::Refine::DEFAULT_FEATURE_LR)]
        refine_feature_lr: f32,
        /// Also write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also record the figures in the model directory's evaluation.json
        /// (the model card's measurements).
        #[arg(long)]
        record: bool,
    },
    /// The super-resolution test: real terrain reduced and super-resolved back.
    ///
    /// Real terrain at the model's cell size from each reference tile is
    /// averaged down FACTOR×, super-resolved back, and compared with the real
    /// terrain beside plain bicubic enlargement (low-pass RMSE, slope
    /// distribution, spectrum slope, seam gradients, drainage) and beside the
    /// same without the drainage stage.
    #[command(after_help = "Example:
  styledem eval-sr --model models/srtm-90m --images sr-images --reference graphs/data/N28E083-annapurna.tif")]
    EvalSr {
        /// A model directory.
        #[arg(long)]
        model: PathBuf,
        /// The reduction.
        #[arg(long, default_value_t = 6)]
        factor: usize,
        /// The window cut from each tile's centre, in model cells (at most).
        #[arg(long, default_value_t = 384)]
        window: usize,
        #[command(flatten)]
        eval: PipelineEvalArgs,
    },
    /// The cascade's test: real terrain reduced and cascaded back.
    ///
    /// Real terrain at the fine model's cell size is averaged down FACTOR×
    /// (3240 m for the shipped 90 m model), cascaded back through the coarse
    /// and the fine model, and compared as `eval-sr` does, against bicubic and
    /// against the same cascade without the drainage stage.
    #[command(after_help = "Example:
  styledem eval-cascade --coarse models/srtm-540m --fine models/srtm-90m \\
      --reference graphs/data/N28E083-annapurna.tif")]
    EvalCascade {
        /// The coarse model directory.
        #[arg(long)]
        coarse: PathBuf,
        /// The fine model directory (the figures are recorded in its
        /// evaluation.json).
        #[arg(long)]
        fine: PathBuf,
        /// The reduction, a multiple of coarse ÷ fine cell size.
        #[arg(long, default_value_t = 36)]
        factor: usize,
        /// The window cut from each tile's centre, in fine cells (at most).
        #[arg(long, default_value_t = 720)]
        window: usize,
        #[command(flatten)]
        eval: PipelineEvalArgs,
    },
    /// Build a terrain graph: compute what changed, write what changed.
    ///
    /// Everything else comes from the cache; only the exports whose content
    /// changed are written.
    #[command(after_help = "Examples:
  styledem build graphs/super-resolve-90m.ron
  styledem build graphs/cascade-90m.ron --out /tmp/out --report report.json --explain
  styledem build terrain.ron --locked        # in CI: fail if an output is out of date")]
    Build(BuildArgs),
    /// Build, then rebuild whenever the graph or a file it reads changes.
    ///
    /// One status line per rebuild; a graph that fails to parse keeps the
    /// last good outputs.
    #[command(after_help = "Examples:
  styledem watch graphs/brush-super-resolve-90m.ron     # then edit the graph and save
  styledem watch terrain.ron --out /tmp/out --poll      # on file systems without events
  styledem watch graphs/style-brush-540m.ron --serve    # and open the printed address")]
    Watch {
        #[command(flatten)]
        run: RunArgs,
        /// Poll for changes instead of using file-system events.
        #[arg(long)]
        poll: bool,
        /// Quiet time that ends a burst of changes, in milliseconds.
        #[arg(long, default_value_t = 20)]
        debounce_ms: u64,
        /// Serve a live page of the exports (hillshade, 3D view, brush
        /// strokes and sliders that edit the graph file) at ADDR (default
        /// 127.0.0.1 on a free port; the address is printed).
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:0")]
        serve: Option<std::net::SocketAddr>,
    },
    /// Parse and validate a graph without building it.
    Check {
        /// The graph file (RON).
        graph: PathBuf,
    },
    /// Print a graph's nodes and edges.
    Graph {
        /// The graph file (RON).
        graph: PathBuf,
        /// As Graphviz DOT.
        #[arg(long)]
        dot: bool,
        /// As JSON: each node's kind, parameters and inputs, in build order.
        #[arg(long, conflicts_with = "dot")]
        json: bool,
    },
    /// Set one field of a node in a graph file, keeping the file's comments
    /// and layout (the edit is checked by parsing and validating the result).
    #[command(after_help = "Examples:
  styledem set graphs/style-brush-540m.ron style.seed 18
  styledem set terrain.ron sr.level 6
  styledem set terrain.ron brushed.strokes '[Circle(x: 10.0, y: 12.0, radius: 4.0)]'")]
    Set {
        /// The graph file (RON).
        graph: PathBuf,
        /// NODE.FIELD
        target: String,
        /// The new value, as RON (a number, a string in quotes, a list …).
        value: String,
    },
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    #[command(after_help = "Example:
  styledem completions bash > ~/.local/share/bash-completion/completions/styledem")]
    Completions { shell: clap_complete::Shell },
    /// Print the manual page (roff), for `man -l -` or a man directory.
    #[command(after_help = "Example:
  styledem man > ~/.local/share/man/man1/styledem.1")]
    Man,
    /// Cut a training dataset from real DEM tiles.
    ///
    /// Mosaic neighbours, fill voids, make square cells, cut patches, drop
    /// sea / void / flat ones, normalise each to [−1, 1] keeping its range;
    /// one safetensors file.
    Dataset(DatasetArgs),
}

/// What `build` and `watch` share.
#[derive(clap::Args)]
struct RunArgs {
    /// The graph file (RON).
    graph: PathBuf,
    /// Output directory for Export paths (default: the graph's directory).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Cache directory (default: .styledem/cache beside the graph).
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
    /// Worker threads (default: one per core).
    #[arg(short = 'j', long, value_name = "N")]
    jobs: Option<usize>,
    /// Allow Export paths outside the output directory.
    #[arg(long)]
    allow_outside_out: bool,
    /// `json`: also print one JSON object a line on stdout for each node as
    /// it finishes, each output and each build's end or failure (as cargo's
    /// `--message-format json`), for editors and add-ons.
    #[arg(long, value_enum, default_value_t = MessageFormat::Human)]
    message_format: MessageFormat,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum MessageFormat {
    Human,
    Json,
}

/// The machine-readable messages of `--message-format json`: one JSON object
/// a line on stdout, tagged by `reason`.
mod messages {
    use std::io::Write;

    use serde_json::{Value, json};
    use styledem::graph::eval::OutputReport;
    use styledem::graph::{BuildReport, GraphError, NodeReport};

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

impl RunArgs {
    fn graph_dir(&self) -> PathBuf {
        self.graph
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."))
            .to_path_buf()
    }

    fn cache(&self) -> Cache {
        let dir = self
            .cache
            .clone()
            .unwrap_or_else(|| self.graph_dir().join(".styledem").join("cache"));
        Cache::new(Some(dir), styledem::graph::cache::DEFAULT_MEMORY_BYTES)
    }

    fn options(&self, explain: bool, locked: bool) -> BuildOptions {
        BuildOptions {
            out_dir: self.out.clone().unwrap_or_else(|| self.graph_dir()),
            jobs: self.jobs,
            explain,
            locked,
            allow_outside_out: self.allow_outside_out,
        }
    }
}

#[derive(clap::Args)]
struct BuildArgs {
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
}

#[derive(clap::Args)]
struct DatasetArgs {
    /// Square cell size of the patches, in metres.
    #[arg(long, value_name = "M")]
    cell_size: f64,
    /// Patch size in cells (the model's resolution).
    #[arg(long, value_name = "N")]
    size: usize,
    /// Distance between patch origins in cells (default: the patch size).
    #[arg(long, value_name = "N")]
    stride: Option<usize>,
    /// Output safetensors file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Tiles to leave out entirely (comma-separated names, e.g. N36W114,N28E083).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    exclude: Vec<String>,
    /// Drop patches with more void cells than this share.
    #[arg(long, default_value_t = 0.05)]
    max_void: f64,
    /// Drop patches with more sea (|h| ≤ 0.5 m) than this share.
    #[arg(long, default_value_t = 0.5)]
    max_sea: f64,
    /// Drop patches whose relief is below this many metres.
    #[arg(long, default_value_t = 10.0)]
    min_relief: f32,
    /// Store values as float32 instead of float16.
    #[arg(long)]
    f32: bool,
    /// Input tiles (GeoTIFF or .hgt).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
}

#[derive(Clone, Copy, ValueEnum)]
enum TypeArg {
    Float32,
    Int16,
}

#[derive(Clone, Copy, ValueEnum)]
enum CompressionArg {
    Deflate,
    Lzw,
    None,
}

/// The exit codes, as sysexits.h names them (and `--locked`'s 1).
mod exit {
    pub const USAGE: u8 = 64;
    pub const DATA: u8 = 65;
    pub const IO: u8 = 74;
}

/// A command line that names a wrong combination of arguments.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Usage(String);

/// The exit code for an error: I/O when the file system failed, else bad
/// input (a usage error for [`Usage`]).
fn exit_code(e: &anyhow::Error) -> u8 {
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

fn main() -> ExitCode {
    // `--color` also colours clap's own messages, so it is read before
    // parsing.
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let color = args.windows(2).find_map(|w| {
        let (a, b) = (w[0].to_string_lossy(), w[1].to_string_lossy());
        match (a.as_ref(), b.as_ref()) {
            ("--color", v) => Some(v.to_string()),
            (v, _) if v.starts_with("--color=") => Some(v["--color=".len()..].to_string()),
            _ => None,
        }
    });
    let choice = match color.as_deref() {
        Some("always") => clap::ColorChoice::Always,
        Some("never") => clap::ColorChoice::Never,
        _ => clap::ColorChoice::Auto,
    };
    use clap::{CommandFactory, FromArgMatches};
    let parsed = Cli::command()
        .color(choice)
        .try_get_matches_from(&args)
        .and_then(|m| Cli::from_arg_matches(&m));
    let cli = match parsed {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return match e.kind() {
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion => {
                    ExitCode::SUCCESS
                }
                _ => ExitCode::from(exit::USAGE),
            };
        }
    };
    let _ = VERBOSITY.set(Verbosity {
        quiet: cli.quiet,
        verbose: cli.verbose,
    });
    let color = cli.color;
    let _ = miette::set_hook(Box::new(move |_| {
        let opts = miette::MietteHandlerOpts::new().wrap_lines(false);
        Box::new(
            match color {
                ColorArg::Auto => opts,
                ColorArg::Always => opts.color(true),
                ColorArg::Never => opts.color(false),
            }
            .build(),
        )
    }));
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            match e.downcast_ref::<GraphError>() {
                Some(g) => eprintln!("{:?}", graph_report(g)),
                None => eprintln!("error: {e}"),
            }
            ExitCode::from(exit_code(&e))
        }
    }
}

/// A graph error as a miette report: file, line, column and a caret.
fn graph_report(e: &GraphError) -> miette::Report {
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

fn build_cmd(a: BuildArgs) -> anyhow::Result<ExitCode> {
    let graph = &a.run.graph;
    let json = a.run.message_format == MessageFormat::Json;
    // A failed load or build also ends the JSON messages.
    let failed = |e: anyhow::Error| {
        if json {
            messages::failed(&e);
        }
        e
    };
    let g = styledem::graph::load(graph).map_err(|e| failed(e.into()))?;
    let cache = a.run.cache();
    let opts = a.run.options(a.explain, a.locked);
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
        let line = (n.status == Status::Computed && !v.quiet).then(|| {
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
    info!(
        "built {}: {} nodes computed, {} cached, in {:.0} ms",
        graph.display(),
        r.computed,
        r.cached,
        r.ms
    );
    if let Some(p) = &a.report {
        let json = serde_json::to_string_pretty(&r)?;
        io::write_atomic(p, |w| {
            use std::io::Write;
            w.write_all(json.as_bytes())
                .map_err(|e| styledem::Error::Io {
                    path: p.clone(),
                    source: e,
                })
        })?;
    }
    if a.locked && r.would_change() {
        eprintln!("error: --locked: outputs are out of date; nothing was written");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    if let Some(n) = cli.max_cells {
        styledem::heightfield::set_cell_budget(n);
    }
    match cli.command {
        Command::Build(a) => build_cmd(a),
        Command::Metrics {
            file,
            fill_voids,
            stated,
        } => {
            let mut hf = io::read_with(&file, &stated.stated())?;
            if fill_voids {
                terrain::fill_voids(&mut hf)?;
            }
            let m = terrain::metrics::metrics(&hf)?;
            println!("{}", serde_json::to_string_pretty(&m)?);
            Ok(ExitCode::SUCCESS)
        }
        Command::EvalSr {
            model,
            factor,
            window,
            eval,
        } => {
            let m = styledem::nets::Model::load(&model)?;
            let (progress, bar) = progress_bar("eval-sr");
            let r = styledem::realism::evaluate_super_resolution(
                &m,
                &eval.reference,
                &styledem::realism::SrOptions {
                    progress,
                    ..eval.options(factor, window)?
                },
            );
            if let Some(b) = bar {
                b.finish_and_clear();
            }
            eval.report(&r?, &model, "super_resolution")
        }
        Command::EvalCascade {
            coarse,
            fine,
            factor,
            window,
            eval,
        } => {
            let c = styledem::nets::Model::load(&coarse)?;
            let f = styledem::nets::Model::load(&fine)?;
            let (progress, bar) = progress_bar("eval-cascade");
            let r = styledem::realism::evaluate_cascade(
                &c,
                &f,
                &eval.reference,
                &styledem::realism::SrOptions {
                    progress,
                    ..eval.options(factor, window)?
                },
            );
            if let Some(b) = bar {
                b.finish_and_clear();
            }
            eval.report(&r?, &fine, "cascade")
        }
        Command::Eval {
            model,
            reference,
            samples,
            seed,
            truncation,
            max_real,
            refine,
            refine_mse_only,
            refine_feature_lr,
            json,
            record,
        } => {
            let m = styledem::nets::Model::load(&model)?;
            let (progress, bar) = progress_bar("eval");
            let opts = styledem::realism::EvalOptions {
                samples,
                seed,
                truncation,
                max_real,
                refine,
                refine_mse_only,
                refine_feature_lr,
                progress,
            };
            let r = styledem::realism::evaluate(&m, &reference, &opts);
            if let Some(b) = bar {
                b.finish_and_clear();
            }
            let r = r?;
            println!(
                "{} ({}², {} m cells) against {} real patches from {} tiles",
                r.model,
                r.resolution,
                r.cell_size_m,
                r.real.patches,
                r.reference_tiles.len()
            );
            println!(
                "{:<10} {:>8} {:>16} {:>8} {:>14} {:>12} {:>10} {:>9} {:>10} {:>10}",
                "set",
                "patches",
                "breach m³/km²",
                "ratio",
                "fill m³/km²",
                "slope mean°",
                "slope EMD°",
                "spectrum",
                "curv EMD",
                "curv p99"
            );
            let row = |name: &str, s: &styledem::realism::SetStats, ratio: Option<f64>| {
                println!(
                    "{:<10} {:>8} {:>16.0} {:>8} {:>14.0} {:>12.2} {:>10.2} {:>9.2} {:>10.2} {:>10.2}",
                    name,
                    s.patches,
                    s.breach_volume_m3_per_km2,
                    ratio.map_or("-".into(), |v| format!("{v:.2}")),
                    s.fill_volume_m3_per_km2,
                    s.slope_mean_deg,
                    s.slope_emd_deg,
                    s.spectrum_slope,
                    s.curvature_emd_per_km,
                    s.curvature_p99_per_km
                )
            };
            row("real", &r.real, None);
            row("generated", &r.generated, Some(r.breach_ratio_generated));
            if let Some(e) = &r.encoded {
                row("encoded", e, r.breach_ratio_encoded);
            }
            if let (Some(v), Some(raw)) = (r.encoder_rmse_of_relief, r.encoder_rmse_of_relief_raw) {
                let how = match r.encoder_refine_steps {
                    0 => String::new(),
                    n => format!(", refined with {n} steps ({})", r.encoder_refine_objective),
                };
                println!(
                    "encoder reconstruction RMSE{how}: {:.2} % of relief after retargeting ({:.2} % before)",
                    100.0 * v,
                    100.0 * raw
                );
            }
            if let Some(path) = json {
                write_json(&path, &r)?;
            }
            if record {
                // The refined reconstructions are recorded beside the
                // encoder's own, not over them.
                let mut section = match (refine, refine_mse_only) {
                    (0, _) => "realism".to_string(),
                    (n, false) => format!("realism_refine{n}"),
                    (n, true) => format!("realism_refine{n}_mse"),
                };
                if refine > 0 && refine_feature_lr != styledem::nets::Refine::DEFAULT_FEATURE_LR {
                    section.push_str(&format!("_feature{refine_feature_lr}"));
                }
                let at = styledem::realism::record(&model, &section, &r)?;
                println!("recorded in {}", at.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Watch {
            run,
            poll,
            debounce_ms,
            serve,
        } => {
            let cache = run.cache();
            let opts = styledem::graph::watch::WatchOptions {
                build: run.options(false, false),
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
            styledem::graph::watch::watch(&graph, &cache, &opts, |ev| {
                use styledem::graph::watch::WatchEvent;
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
        Command::Completions { shell } => {
            let mut cmd = <Cli as clap::CommandFactory>::command();
            clap_complete::generate(shell, &mut cmd, "styledem", &mut std::io::stdout());
            Ok(ExitCode::SUCCESS)
        }
        Command::Man => {
            let cmd = <Cli as clap::CommandFactory>::command();
            clap_mangen::Man::new(cmd)
                .render(&mut std::io::stdout())
                .context("cannot write the manual page")?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Check { graph } => {
            let g = styledem::graph::load(&graph)?;
            styledem::graph::validate::validate(&g)?;
            styledem::graph::validate::check_export_paths(&g, false)?;
            println!("{}: ok, {} nodes", graph.display(), g.nodes.len());
            Ok(ExitCode::SUCCESS)
        }
        Command::Graph { graph, dot, json } => {
            let g = styledem::graph::load(&graph)?;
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
        Command::Set {
            graph,
            target,
            value,
        } => {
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
            styledem::graph::edit::apply_to_file(&graph, &edit)?;
            println!("{}: {node}.{field} = {value}", graph.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Info { file, json, stated } => {
            info(&file, json, &stated.stated()).map(|_| ExitCode::SUCCESS)
        }
        Command::Convert {
            input,
            output,
            cell_size,
            square,
            fill_voids,
            sample_type,
            compression,
            cog,
            preview,
            stated,
        } => {
            // Refuse an unknown output format before reading anything.
            let format = Format::from_path(&output)?;
            if cog && format != Format::GeoTiff {
                return Err(Usage(format!(
                    "{}: --cog writes a GeoTIFF: give a .tif output",
                    output.display()
                ))
                .into());
            }
            let mut hf = io::read_with(&input, &stated.stated())?;
            if fill_voids {
                let n = terrain::fill_voids(&mut hf)?;
                if n > 0 {
                    info!("filled {n} void cells");
                }
            }
            if let Some(c) = cell_size {
                hf = terrain::resample_to_cell_size(&hf, c)?;
            } else if square {
                hf = terrain::to_square_cells(&hf, None)?;
            }
            let options = WriteOptions {
                sample_type: match sample_type {
                    TypeArg::Float32 => SampleType::Float32,
                    TypeArg::Int16 => SampleType::Int16,
                },
                compression: match compression {
                    CompressionArg::Deflate => Compression::Deflate,
                    CompressionArg::Lzw => Compression::Lzw,
                    CompressionArg::None => Compression::None,
                },
                cog,
                ..Default::default()
            };
            io::write(&hf, &output, &options)?;
            if let Some(p) = preview {
                io::preview::write(&hf, &p, None)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Dataset(a) => {
            let options = styledem::dataset::DatasetOptions {
                cell_size: a.cell_size,
                size: a.size,
                stride: a.stride.unwrap_or(a.size),
                max_void_fraction: a.max_void,
                max_sea_fraction: a.max_sea,
                min_relief_m: a.min_relief,
                exclude: a.exclude,
                progress: Default::default(),
            };
            let (progress, bar) = progress_bar("dataset");
            let options = styledem::dataset::DatasetOptions {
                progress,
                ..options
            };
            let t = std::time::Instant::now();
            let ds = styledem::dataset::build(&a.inputs, &options);
            if let Some(b) = bar {
                b.finish_and_clear();
            }
            let ds = ds?;
            styledem::dataset::write(&ds, &a.out, a.f32)?;
            let c = &ds.counts;
            eprintln!(
                "{}: {} patches of {}² at {} m from {} tiles in {:.1} s (dropped: {} void, {} sea, {} flat); per relief class {:?}",
                a.out.display(),
                c.kept,
                a.size,
                a.cell_size,
                ds.tiles.len(),
                t.elapsed().as_secs_f64(),
                c.void,
                c.sea,
                c.flat,
                c.per_class
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Preview {
            input,
            output,
            max_size,
            stated,
        } => {
            let hf = io::read_with(&input, &stated.stated())?;
            io::preview::write(&hf, &output, max_size)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn info(file: &std::path::Path, json: bool, stated: &io::sidecar::Stated) -> anyhow::Result<()> {
    let format = Format::from_path(file)?;
    let hf = io::read_with(file, stated)?;
    let s = hf.stats();
    let (dx, dy) = hf.ground_cell_size();
    let georef = hf.georef();
    if json {
        let v = serde_json::json!({
            "file": file.display().to_string(),
            "format": format!("{format:?}"),
            "width": hf.width(),
            "height": hf.height(),
            "cell_size_m": hf.cell_size(),
            "ground_cell_size_m": [dx, dy],
            "square_cells": hf.has_square_cells(),
            "epsg": georef.and_then(|g| g.crs).and_then(|c| c.epsg),
            "geographic": georef.is_some_and(|g| g.is_geographic()),
            "geotransform": georef.map(|g| g.transform),
            "pixel_is_point": georef.is_some_and(|g| g.pixel_is_point),
            "min_m": finite(s.min as f64),
            "max_m": finite(s.max as f64),
            "mean_m": finite(s.mean),
            "voids": s.voids,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("file        {}", file.display());
    println!("format      {format:?}");
    println!("size        {} × {} cells", hf.width(), hf.height());
    print_cells(&hf, dx, dy);
    match georef {
        Some(g) => {
            let crs = match g.crs {
                Some(c) => format!(
                    "{} ({})",
                    c.epsg
                        .map_or("user-defined".to_string(), |e| format!("EPSG:{e}")),
                    if c.geographic {
                        "geographic"
                    } else {
                        "projected"
                    }
                ),
                None => "unknown".to_string(),
            };
            println!("crs         {crs}");
            let t = g.transform;
            println!(
                "transform   [{}, {}, {}, {}, {}, {}]{}",
                t[0],
                t[1],
                t[2],
                t[3],
                t[4],
                t[5],
                if g.pixel_is_point {
                    " (PixelIsPoint)"
                } else {
                    ""
                }
            );
        }
        None => println!("crs         none (not georeferenced)"),
    }
    if s.valid > 0 {
        println!(
            "elevation   min {:.2} m, max {:.2} m, mean {:.2} m",
            s.min, s.max, s.mean
        );
    } else {
        println!("elevation   every cell is void");
    }
    println!(
        "voids       {} cells ({:.3} %)",
        s.voids,
        100.0 * s.voids as f64 / hf.len() as f64
    );
    Ok(())
}

fn print_cells(hf: &Heightfield, dx: f64, dy: f64) {
    if hf.has_square_cells() {
        println!("cell size   {:.3} m", dx);
    } else {
        println!(
            "cell size   {dx:.3} m east–west × {dy:.3} m north–south (not square: \
             convert --square or --cell-size M makes square metric cells)"
        );
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Writes a report as pretty JSON, atomically.
fn write_json(path: &std::path::Path, report: &impl serde::Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_vec_pretty(report)?;
    styledem::io::write_atomic(path, |w| {
        std::io::Write::write_all(w, &text).map_err(|e| styledem::Error::Io {
            path: path.to_path_buf(),
            source: e,
        })
    })?;
    Ok(())
}

/// What `eval-sr` and `eval-cascade` share: the reference tiles, the
/// pipeline's options and what to do with the report.
#[derive(clap::Args, Debug)]
struct PipelineEvalArgs {
    /// Reference DEM tiles (typically the held-out ones).
    #[arg(long, num_args = 1.., required = true)]
    reference: Vec<PathBuf>,
    /// The patches' noise seed (as the node's `noise_seed`; default 0).
    #[arg(long)]
    noise_seed: Option<u64>,
    /// The drainage stage's strength (as the node's `drainage`); the terrain
    /// is also scored without the stage.
    #[arg(long, default_value_t = styledem::nodes::super_resolve::DRAINAGE)]
    drainage: f64,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write each tile's hillshades and heightfields (real, the pipeline's,
    /// undrained, bicubic; PNG and GeoTIFF) into this directory.
    #[arg(long)]
    images: Option<PathBuf>,
    /// Also record the figures in the (fine) model directory's
    /// evaluation.json (the model card's measurements).
    #[arg(long)]
    record: bool,
    /// Also score the output and the real terrain after STEPS steps of the
    /// Erode node (its default parameters otherwise).
    #[arg(long, value_name = "STEPS")]
    erode_steps: Option<usize>,
    /// With --erode-steps: the erodibility K (the node's `k`).
    #[arg(long, value_name = "K", requires = "erode_steps")]
    erode_k: Option<f64>,
    /// With --erode-steps: the hillslope diffusivity, m²/yr (the node's
    /// `diffusion`).
    #[arg(long, value_name = "D", requires = "erode_steps")]
    erode_diffusion: Option<f64>,
}

impl PipelineEvalArgs {
    /// The evaluation's options (creating the images' directory).
    fn options(
        &self,
        factor: usize,
        window: usize,
    ) -> anyhow::Result<styledem::realism::SrOptions> {
        if let Some(dir) = &self.images {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        Ok(styledem::realism::SrOptions {
            factor,
            window,
            noise_seed: self.noise_seed,
            drainage: self.drainage,
            images: self.images.clone(),
            erode: self.erode_steps.map(|steps| {
                let mut p = styledem::nodes::erode::default_stream_power(steps);
                p.k = self.erode_k.unwrap_or(p.k);
                p.diffusion = self.erode_diffusion.unwrap_or(p.diffusion);
                p
            }),
            progress: Default::default(),
        })
    }

    /// Prints `r`, writes it as JSON where asked, and records it as
    /// `section` of `model`'s evaluation.json where asked.
    fn report(
        &self,
        r: &styledem::realism::SrReport,
        model: &std::path::Path,
        section: &str,
    ) -> anyhow::Result<ExitCode> {
        print_sr_report(r);
        if let Some(path) = &self.json {
            write_json(path, r)?;
        }
        if self.record {
            let at = styledem::realism::record(model, section, r)?;
            println!("recorded in {}", at.display());
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// The table of `eval-sr` and `eval-cascade`.
fn print_sr_report(r: &styledem::realism::SrReport) {
    println!(
        "{} ({}): {}× reduction to {} m, rebuilt at {} m with drainage {}, against bicubic \
         and without the drainage stage",
        r.model,
        r.pipeline,
        r.factor,
        r.cell_size_m * r.factor as f64,
        r.cell_size_m,
        r.drainage
    );
    println!(
        "{:<12} {:>6} {:>18} {:>22} {:>8} {:>24} {:>16} {:>16} {:>10}",
        "tile",
        "cells",
        "slope EMD° SR/bic",
        "breaching ×real SR/un/bic",
        "real τ",
        "τ SR/un/bic",
        "seam ×ctl SR/un",
        "seam ×off SR/re",
        "curv p99 ×"
    );
    for t in &r.tiles {
        println!(
            "{:<12} {:>6} {:>9.2} {:>8.2} {:>7.2} {:>7.2} {:>6.2} {:>8.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>7.2} {:>8.2} {:>7.2} {:>10.2}",
            t.tile,
            t.cells,
            t.super_resolved.slope_emd_deg,
            t.bicubic.slope_emd_deg,
            t.super_resolved.breaching_ratio,
            t.undrained.breaching_ratio,
            t.bicubic.breaching_ratio,
            t.real_drainage.area_exponent,
            t.super_resolved.drainage.area_exponent,
            t.undrained.drainage.area_exponent,
            t.bicubic.drainage.area_exponent,
            t.seam_contrast_p99,
            t.undrained_seam_contrast_p99,
            t.seam_gradient_p99_ratio,
            t.real_seam_gradient_p99_ratio,
            t.super_resolved.curvature_p99_per_km / t.real_curvature_p99_per_km.max(1e-9)
        );
    }
    let n = r.tiles.len();
    let eroded = r.erode.as_ref().map(|e| {
        (
            format!("eroded ({} steps of {} years)", e.steps, e.dt),
            "the real terrain eroded the same (breaching ×its own)".to_string(),
            e,
        )
    });
    let mut rows = vec![
        ("with the drainage stage".to_string(), &r.super_resolved),
        ("without it".to_string(), &r.undrained),
        ("bicubic".to_string(), &r.bicubic),
    ];
    if let Some((a, b, e)) = &eroded {
        rows.push((a.clone(), &e.super_resolved));
        rows.push((b.clone(), &e.real));
    }
    for (name, s) in rows {
        println!(
            "{name}: breaching ×real median {:.2} (goal ≤ 1.5), max {:.2} (goal ≤ 3); slope EMD \
             ×bicubic {:.2} (goal ≤ 0.5); spectrum closer than bicubic on {}/{n} tiles; curvature \
             p99 ×real {:.2} (goal 0.8–1.25); low-pass RMSE ×bicubic {:.2}; depressions/km² {:.3} \
             (real {:.3}); τ {:.2} (real {:.2}); edge-reaching share {:.3} (real {:.3})",
            s.breaching_ratio_median,
            s.breaching_ratio_max,
            s.slope_emd_ratio,
            s.spectrum_closer_tiles,
            s.curvature_p99_ratio,
            s.lowpass_rmse_ratio,
            s.depressions_per_km2_median,
            r.real_depressions_per_km2_median,
            s.area_exponent_median,
            r.real_area_exponent_median,
            s.edge_reaching_share_median,
            r.real_edge_reaching_share_median,
        );
    }
    if let Some(w) = r
        .tiles
        .iter()
        .max_by(|a, b| a.seam_contrast_p99.total_cmp(&b.seam_contrast_p99))
    {
        println!(
            "seam contrast (gradient p99 on seam cells ×the same cells stitched elsewhere) ≤ {:.2} \
             on {} (95 % interval {:.2}–{:.2}; goal ≤ 1), median {:.2}; without the drainage \
             stage ≤ {:.2}; seam cells ×the others ≤ {:.2} (the real terrain on the same cells \
             ≤ {:.2})",
            w.seam_contrast_p99,
            w.tile,
            w.seam_contrast_p99_interval[0],
            w.seam_contrast_p99_interval[1],
            r.seam_contrast_p99_median,
            r.undrained_seam_contrast_p99_max,
            r.seam_gradient_p99_ratio_max,
            r.real_seam_gradient_p99_ratio_max
        );
    }
}
