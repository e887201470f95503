//! `slam localize`: a localization pipeline (`pipelines/localize-amcl.toml` unless
//! `--pipeline` names another) run over a log on a saved map, as `slam run` runs it. The map
//! and the start reach the map store as its `map` and `initial_pose` parameters, so run.json
//! records them with the resolved pipeline.

use std::path::PathBuf;

use clap::{Args, Parser};
use slam_core::Pose2;

use crate::PipelineArgs;
use crate::commands::{self, RunArgs};
use crate::failure::Failure;

#[derive(Args, Clone, Debug)]
pub struct LocalizeArgs {
    /// The map: a map_server YAML (`slam run --map-modes scale` writes `map_scale.yaml` with
    /// the probabilities; the trinary `map.yaml` works too).
    #[arg(long)]
    pub map: PathBuf,
    /// The start in the map frame, `X,Y,THETA` (m, m, rad). Without it the start is unknown
    /// and found by branch and bound over the whole map at the first scan.
    #[arg(long, value_name = "X,Y,THETA", value_parser = commands::parse_pose, allow_hyphen_values = true)]
    pub initial_pose: Option<Pose2>,
    /// The localization pipeline. Default: pipelines/localize-amcl.toml (of the current
    /// directory, else of the source tree `slam` was built from).
    #[arg(long)]
    pub pipeline: Option<PathBuf>,
    /// Everything else as `slam run` takes it (--input, --out, --seed, --relations,
    /// --time-window, --set, ...).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub run: Vec<String>,
}

/// `slam run`'s arguments, parsed from the rest of the command line.
#[derive(Parser)]
#[command(name = "slam localize", no_binary_name = true)]
struct RunOnly {
    #[command(flatten)]
    run: RunArgs,
}

fn default_pipeline() -> PathBuf {
    let here = PathBuf::from("pipelines/localize-amcl.toml");
    if here.is_file() {
        return here;
    }
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../pipelines/localize-amcl.toml"
    ))
}

/// The `slam run` arguments a localization amounts to.
pub fn run_args(a: &LocalizeArgs) -> Result<RunArgs, Failure> {
    if a.run
        .iter()
        .any(|r| r == "--map-modes" || r.starts_with("--map-modes="))
    {
        return Err(Failure::Usage(
            "slam localize writes no new map (the map is frozen): --map-modes does not apply"
                .to_owned(),
        ));
    }
    let pipeline = a.pipeline.clone().unwrap_or_else(default_pipeline);
    let mut argv = vec![pipeline.display().to_string()];
    argv.extend(a.run.iter().cloned());
    let mut run = RunOnly::try_parse_from(argv)
        .map_err(|e| Failure::Usage(e.to_string().trim_end().to_owned()))?
        .run;
    if !a.map.is_file() {
        return Err(Failure::Usage(format!(
            "--map {}: no such file",
            a.map.display()
        )));
    }
    let map = std::fs::canonicalize(&a.map).unwrap_or_else(|_| a.map.clone());
    let PipelineArgs { overrides, .. } = &mut run.pipeline;
    // Before the user's --set, so that those still win.
    let mut ours = vec![format!("map_store.map={:?}", map.display().to_string())];
    if let Some(p) = a.initial_pose {
        ours.push(format!(
            "map_store.initial_pose=\"{},{},{}\"",
            p.x, p.y, p.theta
        ));
    }
    ours.append(overrides);
    *overrides = ours;
    Ok(run)
}

pub fn localize(a: &LocalizeArgs, verbose: bool) -> Result<(), Failure> {
    commands::run(&run_args(a)?, verbose)
}
