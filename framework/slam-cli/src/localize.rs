//! `slam localize`: a localization pipeline run over a log on a saved map, as `slam run` runs
//! it (docs/localization.md). The map is a map_server map (`--map`, AMCL) or a saved state
//! (`--state`): a submap graph's is localized in by Cartographer's pure localization
//! (`pipelines/localize-cartographer.toml`, the state loaded as `slam run --continue` loads
//! it), any other state's map by AMCL (`pipelines/localize-amcl.toml`); `--pipeline` picks
//! another. The map and the start reach the map store as its parameters, so run.json records
//! them with the resolved pipeline.

use std::path::{Path, PathBuf};

use clap::{Args, Parser};
use slam_core::Pose2;

use crate::PipelineArgs;
use crate::commands::{self, RunArgs};
use crate::failure::Failure;

/// Where the robot starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InitialPose {
    /// In the map frame.
    At(Pose2),
    /// The saved state's last pose (the log continues the one that made the state).
    StateEnd,
}

fn parse_initial_pose(s: &str) -> Result<InitialPose, String> {
    if s == "last" {
        return Ok(InitialPose::StateEnd);
    }
    commands::parse_pose(s).map(InitialPose::At)
}

#[derive(Args, Clone, Debug)]
pub struct LocalizeArgs {
    /// The map: a map_server YAML (`slam run --map-modes scale` writes `map_scale.yaml` with
    /// the probabilities; the trinary `map.yaml` works too).
    #[arg(long, conflicts_with = "state", required_unless_present = "state")]
    pub map: Option<PathBuf>,
    /// Or a saved state (`slam run --save-state`): a submap graph is localized in by
    /// Cartographer's pure localization, any other store's map by AMCL.
    #[arg(long, value_name = "FILE")]
    pub state: Option<PathBuf>,
    /// The start in the map frame, `X,Y,THETA` (m, m, rad), or `last` with `--state`: the
    /// state's last pose. Without it the start is unknown and found by global search.
    #[arg(long, value_name = "X,Y,THETA|last", value_parser = parse_initial_pose, allow_hyphen_values = true)]
    pub initial_pose: Option<InitialPose>,
    /// The localization pipeline. Default: pipelines/localize-amcl.toml, or
    /// pipelines/localize-cartographer.toml for a submap-graph state (of the current
    /// directory, else of the source tree `slam` was built from).
    #[arg(long)]
    pub pipeline: Option<PathBuf>,
    /// Everything else as `slam run` takes it (--input, --out, --seed, --relations,
    /// --time-window, --set, ...).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub run: Vec<String>,
}

impl LocalizeArgs {
    /// What the localization is on, for messages.
    pub fn source(&self) -> String {
        match (&self.map, &self.state) {
            (Some(m), _) => m.display().to_string(),
            (None, Some(s)) => s.display().to_string(),
            (None, None) => "no map".to_owned(),
        }
    }
}

/// `slam run`'s arguments, parsed from the rest of the command line.
#[derive(Parser)]
#[command(name = "slam localize", no_binary_name = true)]
struct RunOnly {
    #[command(flatten)]
    run: RunArgs,
}

fn shipped_pipeline(name: &str) -> PathBuf {
    let here = Path::new("pipelines").join(name);
    if here.is_file() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../pipelines")
        .join(name)
}

/// The map store whose states Cartographer's pure localization reads.
const SUBMAP_STORE: &str = "submap_graph";

/// The map store plugin a pipeline file names, after the user's `--set`s.
fn store_plugin(p: &PipelineArgs) -> Result<Option<String>, Failure> {
    let mut doc =
        slam_pipeline::PipelineDoc::load(&p.pipeline).map_err(|e| Failure::Usage(e.to_string()))?;
    for o in &p.overrides {
        doc.apply_override(o).map_err(Failure::Usage)?;
    }
    Ok(doc
        .stages
        .get(&slam_core::StageKind::MapStore)
        .and_then(|t| t.plugin.as_ref())
        .and_then(|s| s.value.as_str().map(str::to_owned)))
}

/// The `slam run` arguments a localization amounts to.
pub fn run_args(a: &LocalizeArgs) -> Result<RunArgs, Failure> {
    for flag in ["--map-modes", "--save-state", "--continue"] {
        if a.run
            .iter()
            .any(|r| r == flag || r.starts_with(&format!("{flag}=")))
        {
            return Err(Failure::Usage(format!(
                "slam localize changes no map (it is frozen): {flag} does not apply{}",
                if flag == "--continue" {
                    "; give the state with --state"
                } else {
                    ""
                }
            )));
        }
    }
    let source = a.map.as_ref().or(a.state.as_ref()).ok_or_else(|| {
        Failure::Usage("slam localize needs --map MAP.yaml or --state FILE".to_owned())
    })?;
    if !source.is_file() {
        return Err(Failure::Usage(format!(
            "{} {}: no such file",
            if a.map.is_some() { "--map" } else { "--state" },
            source.display()
        )));
    }
    let source = std::fs::canonicalize(source).unwrap_or_else(|_| source.clone());
    // A state is read here once for its store (which pipeline) and last pose; the store
    // reads it again itself, refusing what it cannot use.
    let state = match &a.state {
        Some(_) => Some(slam_state::read(&source).map_err(Failure::Runtime)?),
        None => None,
    };
    let submap_graph = state
        .as_ref()
        .is_some_and(|s| s.header.store == SUBMAP_STORE);
    let pipeline = a.pipeline.clone().unwrap_or_else(|| {
        shipped_pipeline(if submap_graph {
            "localize-cartographer.toml"
        } else {
            "localize-amcl.toml"
        })
    });
    let mut argv = vec![pipeline.display().to_string()];
    argv.extend(a.run.iter().cloned());
    let mut run = RunOnly::try_parse_from(argv)
        .map_err(|e| Failure::Usage(e.to_string().trim_end().to_owned()))?
        .run;
    let start = match (a.initial_pose, &state) {
        (None, _) => None,
        (Some(InitialPose::At(p)), _) => Some(p),
        (Some(InitialPose::StateEnd), Some(s)) => match s.trajectory.last() {
            Some(t) => Some(t.pose),
            None => {
                return Err(Failure::Runtime(format!(
                    "--initial-pose last: {} holds no pose",
                    source.display()
                )));
            }
        },
        (Some(InitialPose::StateEnd), None) => {
            return Err(Failure::Usage(
                "--initial-pose last takes the last pose of a --state; a --map has none".to_owned(),
            ));
        }
    };
    let path = format!("{:?}", source.display().to_string());
    // Before the user's --set, so that those still win.
    let mut ours = Vec::new();
    if a.map.is_some() {
        ours.push(format!("map_store.map={path}"));
    } else {
        // The pipeline's store decides how it takes a state: a store that localizes by
        // itself in a loaded state (`submap_graph` in pure localization) gets it as
        // `slam run --continue` gives it, any other as its `state` parameter.
        if store_plugin(&run.pipeline)?.as_deref() == Some(SUBMAP_STORE) {
            run.continue_from = Some(source.clone());
        } else {
            ours.push(format!("map_store.state={path}"));
        }
    }
    if let Some(p) = start {
        ours.push(format!(
            "map_store.initial_pose=\"{},{},{}\"",
            p.x, p.y, p.theta
        ));
    }
    let PipelineArgs { overrides, .. } = &mut run.pipeline;
    ours.append(overrides);
    *overrides = ours;
    Ok(run)
}

pub fn localize(a: &LocalizeArgs, verbose: bool) -> Result<(), Failure> {
    commands::run(&run_args(a)?, verbose)
}
