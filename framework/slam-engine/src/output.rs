//! What a run produces: trajectories, map, counts, optimisation reports and certificates,
//! stage timings and the stages' statistics.

use std::time::Duration;

use slam_core::grid::Raster;
use slam_core::stages::{OptimizeReport, PoseGraph};
use slam_core::{StageKind, StampedPose};
use slam_posegraph::certificate::Certificate;

/// Wall time spent in each stage.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub tracker: Duration,
    pub scan_matcher: Duration,
    pub fusion: Duration,
    pub map_store: Duration,
    pub cell_model: Duration,
    pub optimizer: Duration,
}

impl StageTimings {
    pub fn by_stage(&self) -> [(StageKind, Duration); 6] {
        [
            (StageKind::Tracker, self.tracker),
            (StageKind::ScanMatcher, self.scan_matcher),
            (StageKind::CellModel, self.cell_model),
            (StageKind::Fusion, self.fusion),
            (StageKind::MapStore, self.map_store),
            (StageKind::Optimizer, self.optimizer),
        ]
    }
}

/// What a run produced.
#[derive(Clone, Debug, Default)]
pub struct RunOutput {
    /// One pose per input scan, at the scan's stamp, of the robot base.
    pub trajectory: Vec<StampedPose>,
    /// One pose per input scan as known when that scan was processed.
    pub trajectory_online: Vec<StampedPose>,
    pub map: Option<Raster>,
    pub scans: usize,
    pub processed_scans: usize,
    pub beams_invalid: usize,
    pub beams_no_return: usize,
    /// Readings that were hits by the scan's own `range_max` but at or beyond the run's range
    /// cap (`Stages::range_limit`): counted among `beams_no_return` too.
    pub beams_beyond_range_limit: usize,
    pub optimizations: Vec<OptimizeReport>,
    /// One per optimisation when `[optimizer] certify` (or `fallback`) is set.
    pub certificates: Vec<OptimizationCertificate>,
    pub timings: StageTimings,
    pub store_stats: Vec<(String, f64)>,
    /// The tracker's statistics (e.g. odometry increments it judged implausible).
    pub tracker_stats: Vec<(String, f64)>,
    /// Matches retried from other motion guesses because they scored far below the usual.
    pub match_stats: Vec<(String, f64)>,
    /// The best hypothesis' pose graph at the end (`MapStore::final_pose_graph`), for stores
    /// that keep one.
    pub final_graph: Option<PoseGraph>,
}

/// The optimality certificate of one optimisation's result
/// ([`slam_posegraph::certificate::certify`] on the graph's cost with the chordal heading
/// residual and isotropic translation weights, [`slam_posegraph::sesync::chordal_weights`]).
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizationCertificate {
    /// Index into [`RunOutput::optimizations`].
    pub optimization: usize,
    pub nodes: usize,
    pub edges: usize,
    /// The configured optimizer's result.
    pub local: Certificate,
    pub certify_seconds: f64,
    pub fallback: Option<FallbackOutcome>,
}

/// What the `[optimizer] fallback` plugin did for a result that was not certified.
#[derive(Clone, Debug, PartialEq)]
pub struct FallbackOutcome {
    pub plugin: String,
    /// Whether its result replaced the local one (it is certified, or has a lower objective).
    pub used: bool,
    /// Its result's certificate, or why it has none (e.g. the plugin refused the graph).
    pub certificate: std::result::Result<Certificate, String>,
    pub seconds: f64,
}

impl OptimizationCertificate {
    /// The certificate of the result that was applied.
    pub fn applied(&self) -> &Certificate {
        match &self.fallback {
            Some(FallbackOutcome {
                used: true,
                certificate: Ok(c),
                ..
            }) => c,
            _ => &self.local,
        }
    }
}
