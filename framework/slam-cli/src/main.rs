//! `slam`: run, check and evaluate SLAM pipelines.

mod assemble;
mod child;
mod commands;
mod conformance;
mod convert;
mod failure;
mod input;
mod inspect;
mod localize;
mod lock;
mod new_plugin;
mod optimize;
mod report;
mod slurm;
mod sweep;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, CommandFactory, Parser, Subcommand};

use failure::Failure;

/// The commit this binary was built from (`git describe`; "-modified" when the tree had
/// uncommitted changes).
pub const COMMIT: &str = git_version::git_version!(
    args = ["--always", "--dirty=-modified", "--abbrev=12"],
    fallback = "not built from a git checkout"
);

/// The crate version and the commit, as `slam -V` prints it and run.json records it.
pub fn version() -> &'static str {
    static VERSION: std::sync::LazyLock<String> =
        std::sync::LazyLock::new(|| format!("{} ({COMMIT})", env!("CARGO_PKG_VERSION")));
    VERSION.as_str()
}

#[derive(Parser)]
#[command(
    name = "slam",
    version = version(),
    about = "Plugin-based 2D laser SLAM: run, check and evaluate pipelines",
    after_help = failure::EXIT_STATUS_HELP
)]
struct Cli {
    /// Print full details of errors (e.g. abi_stable's layout report for an incompatible plugin).
    #[arg(long, global = true)]
    verbose: bool,
    #[command(subcommand)]
    command: Command,
}

/// Options shared by commands that assemble a pipeline.
#[derive(Args, Clone, Debug, Default)]
pub struct PipelineArgs {
    /// Pipeline file (TOML).
    pub pipeline: PathBuf,
    /// Override a parameter: `stage.key=value` (repeatable), e.g. `scan_matcher.sigma_xy=0.05`.
    #[arg(long = "set", value_name = "STAGE.KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Extra directory to search for plugin libraries (repeatable); also `SLAM_PLUGIN_PATH`.
    #[arg(long = "plugin-dir", value_name = "DIR")]
    pub plugin_dirs: Vec<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Run a pipeline over a log (or the built-in simulator) and write its results.
    Run(commands::RunArgs),
    /// Localize on a saved map: run a localization pipeline over a log with `--map MAP.yaml`
    /// (AMCL, pipelines/localize-amcl.toml) or `--state FILE` (a submap graph: Cartographer's
    /// pure localization, pipelines/localize-cartographer.toml; other states: AMCL on their
    /// map), and `--initial-pose X,Y,THETA|last` (none: global localization); the other
    /// options are `slam run`'s.
    Localize(localize::LocalizeArgs),
    /// Validate a pipeline without running it; prints it with every default filled in.
    Check(PipelineArgs),
    /// List every available plugin with its stage, version, parameters and defaults.
    Plugins(commands::PluginsArgs),
    /// Evaluate a trajectory against relations or a ground-truth trajectory.
    Eval(commands::EvalArgs),
    /// Read a log as `slam run` would, check it and summarise it: streams, scans, beams,
    /// rates, stamp gaps, odometry coverage, and how long reading took.
    Inspect(inspect::InspectArgs),
    /// Rewrite a ROS log (ROS1 bag, MCAP, rosbag2) as a rosbag2-style MCAP file (CDR messages,
    /// zstd chunks by default), which reads several times faster than a bz2 ROS1 bag. Carries
    /// every LaserScan, Odometry and TF message whole, with its topic, frames, header stamp and
    /// record time, and a ROS1 header.seq in the MCAP sequence field (the recording order);
    /// drops topics of other types and ROS1 connection headers. CARMEN logs are not converted.
    Convert(convert::ConvertArgs),
    /// Check plugins (from libraries, or built in) against their stage's contract on
    /// simulated data; exits with status 1 if one does not conform.
    Conformance(conformance::ConformanceArgs),
    /// Run a sweep (pipelines × parameters × datasets × seeds), resumably, and report it.
    Sweep(sweep::SweepArgs),
    /// Merge the results of sweep output directories into results.csv, report.md and plots.
    Report(sweep::ReportArgs),
    /// Optimise a pose-graph file (g2o or TORO) and certify the result.
    Optimize(optimize::OptimizeArgs),
    /// Create an out-of-tree plugin crate: a working stage, its parameters, the cdylib export
    /// and a test that runs the conformance checks on it.
    NewPlugin(new_plugin::NewPluginArgs),
    /// Print a shell completion script, e.g. `slam completions bash > ~/.local/share/bash-completion/completions/slam`.
    Completions { shell: clap_complete::Shell },
}

impl Command {
    /// What the command was doing, for the one line that reports an internal error.
    fn activity(&self) -> String {
        let pipeline = |p: &PipelineArgs| p.pipeline.display().to_string();
        match self {
            Command::Run(a) => format!(
                "running {} on {}",
                pipeline(&a.pipeline),
                a.input.as_deref().unwrap_or("sim")
            ),
            Command::Localize(a) => format!("localizing on {}", a.source()),
            Command::Check(a) => format!("checking {}", pipeline(a)),
            Command::Plugins(_) => "listing plugins".to_owned(),
            Command::Eval(a) => format!("evaluating {}", a.trajectory.display()),
            Command::Inspect(a) => format!("inspecting {}", a.log.display()),
            Command::Convert(a) => format!("converting {}", a.input.display()),
            Command::Conformance(_) => "checking plugins' conformance".to_owned(),
            Command::Sweep(a) => format!("running the sweep {}", a.sweep.display()),
            Command::Report(_) => "writing the sweep report".to_owned(),
            Command::Optimize(a) => format!("optimising {}", a.graph.display()),
            Command::NewPlugin(_) => "creating a plugin crate".to_owned(),
            Command::Completions { .. } => "printing completions".to_owned(),
        }
    }
}

/// Large buffers (submaps' grids, branch-and-bound stacks, particle maps) are mapped and
/// unmapped on their own instead of coming from glibc's heap, whose threshold otherwise grows
/// with the first large buffer freed: freed stacks then stay in the heap, and a store that
/// frees precomputations to keep within a budget would not get smaller.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn release_large_buffers_when_freed() {
    // SAFETY: mallopt only sets an allocator parameter; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn release_large_buffers_when_freed() {}

fn main() -> ExitCode {
    // Output piped into `head` ends the process quietly, as for other Unix tools, instead of
    // making every print fail.
    // SAFETY: restoring a signal's default disposition before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    release_large_buffers_when_freed();
    let cli = Cli::parse();
    failure::install_panic_hook(cli.verbose);
    let activity = cli.command.activity();
    failure::report_deaths_by_signal(activity.clone());
    let verbose = cli.verbose;
    let (status, line) =
        failure::conclude(&activity, version(), move || dispatch(cli.command, verbose));
    if let Some(line) = line {
        eprintln!("{line}");
    }
    ExitCode::from(status)
}

fn dispatch(command: Command, verbose: bool) -> Result<(), Failure> {
    match command {
        Command::Run(a) => commands::run(&a, verbose),
        Command::Localize(a) => localize::localize(&a, verbose),
        Command::Check(a) => Ok(commands::check(&a, verbose)?),
        Command::Plugins(a) => Ok(commands::plugins(&a, verbose)?),
        Command::Eval(a) => Ok(commands::eval(&a)?),
        Command::Inspect(a) => Ok(inspect::inspect(&a)?),
        Command::Convert(a) => Ok(convert::convert(&a)?),
        Command::Conformance(a) => match conformance::conformance(&a, verbose)? {
            true => Ok(()),
            false => Err(Failure::Runtime(
                "some plugins do not conform (see the report above)".to_owned(),
            )),
        },
        Command::Sweep(a) => Ok(sweep::sweep(&a, verbose)?),
        Command::Report(a) => Ok(sweep::report(&a)?),
        Command::Optimize(a) => Ok(optimize::optimize(&a, verbose)?),
        Command::NewPlugin(a) => Ok(new_plugin::run(&a)?),
        Command::Completions { shell } => {
            clap_complete::generate(shell, &mut Cli::command(), "slam", &mut std::io::stdout());
            Ok(())
        }
    }
}
