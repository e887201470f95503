//! A stage inside a reference pipeline on a simulated world with ground truth.

use slam_core::StageKind;
use slam_host::Registry;
use slam_pipeline::ResolvedPipeline;

use crate::report::{Check, default_stage, no_panic};
use crate::world::{Drive, office};

/// Where the reference pipeline comes from: the repository's tinySLAM pipeline, built into
/// this crate so that an installed `slam` checks against the same file without the source
/// tree. It is the pipeline the documentation names (docs/writing-a-plugin.md) and the one a
/// plugin's own `pipeline.toml` (from `slam new-plugin`) extends, so a stage is checked in the
/// pipeline its author runs: the same tracker gating (a scan is matched after 0.2 m or 0.1 rad
/// of odometry), matcher window, cells and range cap. A reference that matched every scan
/// instead failed one matcher at 0.644 m that reaches 0.020 m in tinySLAM.
pub const REFERENCE_PIPELINE: &str = "pipelines/tinyslam.toml";

/// The text of [`REFERENCE_PIPELINE`] as this crate was built with it.
pub const REFERENCE_PIPELINE_TOML: &str = include_str!("../../../pipelines/tinyslam.toml");

/// Scans of the simulated office drive a pipeline check runs on.
const SCANS: usize = 300;
/// ATE RMSE bound of a pipeline check, metres. On this drive the reference pipeline reaches
/// 0.019 m, odometry alone (prediction-only fusion) 0.075 m, mean-probability cells in place of
/// the blended ones 0.072 m, the `odometry` tracker with its defaults (every scan matched)
/// 0.022 m (measured); a stage that breaks mapping ends far beyond.
const ATE_BOUND: f64 = 0.15;

/// The reference pipeline ([`REFERENCE_PIPELINE`]) with `substitutions` (stage kind, plugin
/// with its defaults) applied; a substituted stage keeps the table's host keys (e.g. the
/// matcher's `range_limit`).
pub fn reference_pipeline(
    registry: &Registry,
    substitutions: &[(StageKind, &str)],
) -> Result<ResolvedPipeline, String> {
    let doc = slam_pipeline::PipelineDoc::from_text(
        std::path::Path::new(REFERENCE_PIPELINE),
        REFERENCE_PIPELINE_TOML,
    )
    .map_err(|e| e.to_string())?;
    let mut p = slam_pipeline::resolve(&doc, registry).map_err(|e| {
        format!("the reference pipeline {REFERENCE_PIPELINE} does not resolve: {e}")
    })?;
    for stage in &mut p.stages {
        if let Some((_, sub)) = substitutions.iter().find(|(k, _)| *k == stage.kind) {
            let host = std::mem::take(&mut stage.host);
            *stage = default_stage(registry, stage.kind, sub)?;
            stage.host = host;
        }
    }
    p.name = format!("conformance reference ({REFERENCE_PIPELINE})");
    Ok(p)
}

/// How a pipeline fared.
#[derive(Clone, Debug, PartialEq)]
pub enum PipelineOutcome {
    /// The stages do not fit together; the sentence says why (what `slam check` prints).
    Refused(String),
    /// The run failed with this error.
    Failed(String),
    /// The run finished: ATE RMSE against the simulator's truth, and the trajectory.
    Ran {
        ate_rmse: f64,
        trajectory: Vec<slam_core::StampedPose>,
    },
}

/// Runs `pipeline` on a drive with `threads` worker threads.
fn run_on(
    registry: &Registry,
    pipeline: &ResolvedPipeline,
    drive: &Drive,
    seed: u64,
    threads: usize,
) -> PipelineOutcome {
    let mut stages = match slam_host::build_stages(pipeline, registry, seed) {
        Ok(s) => s,
        Err(e) => return PipelineOutcome::Failed(e),
    };
    if let Err(e) = stages.check_compatibility() {
        return PipelineOutcome::Refused(e.to_string());
    }
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(p) => p,
        Err(e) => return PipelineOutcome::Failed(e.to_string()),
    };
    let out = match no_panic(|| pool.install(|| slam_engine::run(&drive.log, &mut stages, None))) {
        Ok(Ok(o)) => o,
        Ok(Err(e)) => return PipelineOutcome::Failed(e.to_string()),
        Err(p) => return PipelineOutcome::Failed(p),
    };
    match slam_eval::evaluate_ate(&drive.truth, &out.trajectory, &Default::default()) {
        Ok(r) => PipelineOutcome::Ran {
            ate_rmse: r.translation.rmse,
            trajectory: out.trajectory,
        },
        Err(e) => PipelineOutcome::Failed(format!("evaluation: {e}")),
    }
}

/// Runs the reference pipeline with `substitutions` on the simulated office drive (300 scans,
/// default noise and drift) with `threads` worker threads.
pub fn run_substituted(
    registry: &Registry,
    substitutions: &[(StageKind, &str)],
    seed: u64,
    threads: usize,
) -> PipelineOutcome {
    match reference_pipeline(registry, substitutions) {
        Ok(p) => run_on(registry, &p, &office(SCANS, true, 1), seed, threads),
        Err(e) => PipelineOutcome::Failed(e),
    }
}

fn bits(t: &[slam_core::StampedPose]) -> Vec<[u64; 3]> {
    t.iter()
        .map(|p| [p.pose.x, p.pose.y, p.pose.theta].map(f64::to_bits))
        .collect()
}

pub(crate) fn checks(registry: &Registry, kind: StageKind, name: &str) -> Vec<Check> {
    const RUNS: &str = "maps in the reference pipeline";
    const SAME: &str = "thread count changes nothing";
    // A matcher that reads extra layers runs with a cell model that provides them.
    let mut subs = vec![(kind, name.to_owned())];
    if kind == StageKind::ScanMatcher
        && let Ok(slam_core::Stage::ScanMatcher(m)) = crate::report::create(registry, kind, name, 1)
        && let Ok(layers) = no_panic(|| m.required_layers())
        && !layers.is_empty()
        && let Some((cells, _)) =
            slam_conformance_core::cells_for(&crate::report::RegistryPlugins(registry), &layers)
    {
        subs.push((StageKind::CellModel, cells));
    }
    let subs: Vec<(StageKind, &str)> = subs.iter().map(|(k, n)| (*k, n.as_str())).collect();
    let one = run_substituted(registry, &subs, 1, 1);
    let (ate, trajectory) = match one {
        PipelineOutcome::Refused(why) => {
            return vec![Check::skip(
                RUNS,
                format!("the reference pipeline refuses it: {why}"),
            )];
        }
        PipelineOutcome::Failed(e) => return vec![Check::fail(RUNS, e)],
        PipelineOutcome::Ran {
            ate_rmse,
            trajectory,
        } => (ate_rmse, trajectory),
    };
    let mut out = vec![Check::expect(
        RUNS,
        ate <= ATE_BOUND,
        format!(
            "ATE RMSE {ate:.3} m on {SCANS} simulated office scans (bound {ATE_BOUND} m; \
             replacing the {kind} of {REFERENCE_PIPELINE})"
        ),
    )];
    out.push(match run_substituted(registry, &subs, 1, 2) {
        PipelineOutcome::Ran { trajectory: t2, .. } => Check::expect(
            SAME,
            bits(&t2) == bits(&trajectory),
            if bits(&t2) == bits(&trajectory) {
                "1 and 2 worker threads give bit-identical trajectories".to_owned()
            } else {
                "1 and 2 worker threads give different trajectories".to_owned()
            },
        ),
        other => Check::fail(SAME, format!("the 2-thread run did not finish: {other:?}")),
    });
    out
}
