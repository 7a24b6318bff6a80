//! The `styledem` command line. A thin layer over the library: parse the
//! arguments, call the library, print, and map errors to exit codes.

use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use styledem::graph::GraphError;

mod cli;
use cli::{VERBOSITY, Verbosity, exit, exit_code, graph_report};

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

#[derive(Subcommand)]
enum Command {
    /// Print a heightfield's size, cell size, CRS, elevation range and voids.
    Info(cli::files::InfoArgs),
    /// Convert between formats, optionally to square cells and without voids.
    ///
    /// The formats are chosen by the extensions; `--square` or `--cell-size`
    /// resample to square metric cells, `--fill-voids` fills nodata cells.
    Convert(cli::files::ConvertArgs),
    /// Render a hillshade preview PNG.
    ///
    /// A multi-directional hillshade over a hypsometric colour ramp.
    Preview(cli::files::PreviewArgs),
    /// Realism metrics of a heightfield, as JSON.
    ///
    /// Breaching and filling volumes (Lindsay 2016, Barnes 2014), slope
    /// distribution, power-spectrum slope.
    Metrics(cli::files::MetricsArgs),
    /// How real a model's samples and encodings are, against real patches.
    ///
    /// Breaching volume, slope distribution, curvature and power-spectrum
    /// slope of generated samples and encoder reconstructions against real
    /// patches cut from the reference tiles (a table; --json FILE for the
    /// full report).
    #[command(after_help = "Examples:
  styledem eval --model models/srtm-90m --reference graphs/data/N28E083-annapurna.tif
  styledem eval --model models/srtm-90m --refine 100 --json eval.json --reference TILE.tif...")]
    Eval(cli::eval::EvalArgs),
    /// The super-resolution test: real terrain reduced and super-resolved back.
    ///
    /// Real terrain at the model's cell size from each reference tile is
    /// averaged down FACTOR×, super-resolved back, and compared with the real
    /// terrain beside plain bicubic enlargement (low-pass RMSE, slope
    /// distribution, spectrum slope, seam gradients, drainage) and beside the
    /// same without the drainage stage.
    #[command(after_help = "Example:
  styledem eval-sr --model models/srtm-90m --images sr-images --reference graphs/data/N28E083-annapurna.tif")]
    EvalSr(cli::eval::EvalSrArgs),
    /// The cascade's test: real terrain reduced and cascaded back.
    ///
    /// Real terrain at the fine model's cell size is averaged down FACTOR×
    /// (3240 m for the shipped 90 m model), cascaded back through the coarse
    /// and the fine model, and compared as `eval-sr` does, against bicubic and
    /// against the same cascade without the drainage stage.
    #[command(after_help = "Example:
  styledem eval-cascade --coarse models/srtm-540m --fine models/srtm-90m \\
      --reference graphs/data/N28E083-annapurna.tif")]
    EvalCascade(cli::eval::EvalCascadeArgs),
    /// Build a terrain graph: compute what changed, write what changed.
    ///
    /// Everything else comes from the cache; only the exports whose content
    /// changed are written.
    #[command(after_help = "Examples:
  styledem build graphs/super-resolve-90m.ron
  styledem build graphs/cascade-90m.ron --out /tmp/out --report report.json --explain
  styledem build terrain.ron --locked        # in CI: fail if an output is out of date")]
    Build(cli::graph::BuildArgs),
    /// Build, then rebuild whenever the graph or a file it reads changes.
    ///
    /// One status line per rebuild; a graph that fails to parse keeps the
    /// last good outputs.
    #[command(after_help = "Examples:
  styledem watch graphs/brush-super-resolve-90m.ron     # then edit the graph and save
  styledem watch terrain.ron --out /tmp/out --poll      # on file systems without events
  styledem watch graphs/style-brush-540m.ron --serve    # and open the printed address")]
    Watch(cli::graph::WatchArgs),
    /// Write (and with --submit, submit) Slurm job arrays that build a graph
    /// in shards.
    ///
    /// One job array of N shards (`build --shard $SLURM_ARRAY_TASK_ID/N`) per
    /// round of patch-wise work, each round after the one before (afterok),
    /// then a merge job: the build without --shard, which assembles the
    /// outputs from the shared cache. Cache and output directories must be
    /// on a file system every node sees.
    #[command(after_help = "Example:
  styledem slurm graphs/cascade-90m.ron --shards 16 --cache /shared/cache --out /shared/out \\
      --submit -- --partition=cpu --cpus-per-task=8 --time=1:00:00")]
    Slurm(cli::cluster::SlurmArgs),
    /// Write Kubernetes Jobs that build a graph in shards.
    ///
    /// One Indexed Job of N pods (`build --shard $(JOB_COMPLETION_INDEX)/N`)
    /// per round of patch-wise work and a merge Job, as JSON manifests, with
    /// submit.sh, which applies each once the one before completed (kubectl
    /// wait). The graph, its inputs and models, the cache and the outputs
    /// live on a ReadWriteMany claim.
    #[command(after_help = "Example:
  styledem k8s world.ron --shards 16 --image registry.example/styledem:0.1 \\
      --claim terrain-work --cpus 8 --cache .styledem/cache --out out")]
    K8s(cli::cluster::K8sArgs),
    /// What the shards of a sharded build have done, from the cache.
    Status(cli::cluster::StatusArgs),
    /// Parse and validate a graph without building it.
    Check(cli::graph::CheckArgs),
    /// Print a graph's nodes and edges.
    Graph(cli::graph::GraphArgs),
    /// Set one field of a node in a graph file, keeping the file's comments
    /// and layout (the edit is checked by parsing and validating the result).
    #[command(after_help = "Examples:
  styledem set graphs/style-brush-540m.ron style.seed 18
  styledem set terrain.ron sr.level 6
  styledem set terrain.ron brushed.strokes '[Circle(x: 10.0, y: 12.0, radius: 4.0)]'")]
    Set(cli::graph::SetArgs),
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
    Dataset(cli::dataset::DatasetArgs),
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

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    use cli::{cluster, dataset, eval, files, graph};
    if let Some(n) = cli.max_cells {
        styledem::heightfield::set_cell_budget(n);
    }
    match cli.command {
        Command::Info(a) => files::info(a),
        Command::Convert(a) => files::convert(a),
        Command::Preview(a) => files::preview(a),
        Command::Metrics(a) => files::metrics(a),
        Command::Eval(a) => eval::eval(a),
        Command::EvalSr(a) => eval::eval_sr(a),
        Command::EvalCascade(a) => eval::eval_cascade(a),
        Command::Build(a) => graph::build(a),
        Command::Watch(a) => graph::watch(a),
        Command::Check(a) => graph::check(a),
        Command::Graph(a) => graph::graph(a),
        Command::Set(a) => graph::set(a),
        Command::Dataset(a) => dataset::dataset(a),
        Command::Slurm(a) => cluster::slurm(a),
        Command::Status(a) => cluster::status(a),
        Command::K8s(a) => cluster::k8s(a),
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
    }
}
