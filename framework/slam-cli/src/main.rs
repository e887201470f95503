//! `slam`: run, check and evaluate SLAM pipelines.

mod assemble;
mod commands;
mod conformance;
mod input;
mod new_plugin;
mod optimize;
mod report;
mod slurm;
mod sweep;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "slam",
    version,
    about = "Plugin-based 2D laser SLAM: run, check and evaluate pipelines"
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
    /// Validate a pipeline without running it; prints it with every default filled in.
    Check(PipelineArgs),
    /// List every available plugin with its stage, version, parameters and defaults.
    Plugins(commands::PluginsArgs),
    /// Evaluate a trajectory against relations or a ground-truth trajectory.
    Eval(commands::EvalArgs),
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Panics inside stages are reported as errors naming the plugin; the default hook would
    // also print them, so it stays quiet unless asked.
    if !cli.verbose {
        std::panic::set_hook(Box::new(|_| {}));
    }
    let result = match cli.command {
        Command::Run(a) => commands::run(&a, cli.verbose),
        Command::Check(a) => commands::check(&a, cli.verbose),
        Command::Plugins(a) => commands::plugins(&a, cli.verbose),
        Command::Eval(a) => commands::eval(&a),
        Command::Conformance(a) => match conformance::conformance(&a, cli.verbose) {
            Ok(true) => Ok(()),
            Ok(false) => return ExitCode::from(1),
            Err(e) => Err(e),
        },
        Command::Sweep(a) => sweep::sweep(&a, cli.verbose),
        Command::Report(a) => sweep::report(&a),
        Command::Optimize(a) => optimize::optimize(&a, cli.verbose),
        Command::NewPlugin(a) => new_plugin::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
