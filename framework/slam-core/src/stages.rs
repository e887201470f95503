//! The six stage contracts of the predict–correct loop.
//!
//! Per processed scan the engine
//! 1. asks the **tracker** whether to process the scan and for each hypothesis' predicted pose,
//! 2. asks the **scan matcher** to correct each prediction against that hypothesis' map,
//! 3. asks **fusion** to combine prediction and match into the pose used for mapping,
//! 4. hands the results to the **map store**, which owns the hypotheses (weights, resampling,
//!    submaps, graphs),
//! 5. lets the **grid cell model** add the scan to each grid the store asks to update,
//! 6. runs the **optimizer** on whatever pose graph the store submits.
//!
//! Every call is coarse (one per scan, or per scan and hypothesis, or per optimisation); data
//! arrives as views that are cheap to pass across the plugin ABI.

use abi_stable::{StableAbi, std_types::RSlice};

use crate::error::Result;
use crate::grid::{GridView, GridViewMut, TileKey, scan_footprint};
use crate::{Pose2, ScanView};

// ---------------------------------------------------------------- tracker

/// What the tracker knows about the motion since the last processed scan.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct MotionInput {
    /// Counts processed scans; with the plugin seed it names random streams.
    pub step: u64,
    pub stamp: f64,
    /// Seconds since the last processed scan.
    pub dt: f64,
    /// Odometry increment since the last processed scan, in the base frame at that scan.
    pub odometry: Pose2,
    pub has_odometry: bool,
    /// Corrected motion of the best hypothesis over the previous processed interval, and
    /// that interval's length: what a constant-velocity model extrapolates.
    pub previous_motion: Pose2,
    pub previous_dt: f64,
}

/// Pose prediction from odometry or a motion model.
pub trait Tracker: Send + Sync {
    /// Whether this scan is matched and inserted. Skipped scans get their pose from the
    /// best hypothesis and odometry. Default: every scan.
    fn should_process(&self, _motion: &MotionInput) -> bool {
        true
    }

    /// Moves every hypothesis' pose (in: pose at the last processed scan; out: prediction).
    fn predict(&self, motion: &MotionInput, poses: &mut [Pose2]) -> Result<()>;

    /// Named counts for the run report (e.g. odometry increments judged implausible).
    fn stats(&self) -> Vec<(String, f64)> {
        Vec::new()
    }

    /// Whether the tracker doubts this interval's odometry (it implies a motion the robot
    /// cannot make). The engine then also matches from the other motion guesses it knows
    /// (raw odometry, constant velocity, no motion) and keeps the best-scoring match, so a
    /// wrong doubt costs time, not accuracy. Default: never.
    fn doubts(&self, _motion: &MotionInput) -> bool {
        false
    }
}

// ---------------------------------------------------------------- scan matcher

/// Which call this is, to name random streams.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatchContext {
    pub step: u64,
    pub hypothesis: u32,
}

/// A matcher's answer. Scores are the matcher's own, higher is better.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct MatchResult {
    pub pose: Pose2,
    pub score: f64,
    /// Score of the guess, so callers can see what matching gained.
    pub initial_score: f64,
    /// Log-likelihood of the scan at `pose`, for particle weights (0 if the matcher has none).
    pub log_likelihood: f64,
    /// Number of poses scored.
    pub evaluations: u32,
}

/// Default of the host's `[scan_matcher] retry_below` key: 0, no match is retried for its
/// score alone. Retrying a low-scoring match from other motion guesses and keeping the best
/// score broke Cartographer on ACES with stalled odometry (1.75 m against 0.034 m without the
/// score retries; docs/faults.md): while a fast turn is half-mapped, a wrong pose can score
/// higher than the right one. Low matches are counted either way (`LOW_MATCH_RATIO`).
pub const RETRY_BELOW_DEFAULT: f64 = 0.0;

/// Default of the host's `[scan_matcher] retry_after_odometry_gap` key (s): 0, off. Set to
/// `ODOMETRY_GAP` (1 s), a processed interval with an end interpolated across more than that
/// many seconds without odometry, during which the robot moved more than [`GAP_MOTION`], is
/// doubted and its matches are also tried from the other motion guesses. It kept GMapping
/// whole under 2-s odometry dropouts at ACES's fastest turns (seed 1: 0.631 → 0.042 m) but
/// broke Cartographer when a stall falls on ACES's own 2.95-s gap at 540 s (0.034 → 1.79 m):
/// the best score chose a wrong guess there, as with score-only retries
/// (docs/faults.md).
pub const RETRY_AFTER_ODOMETRY_GAP_DEFAULT: f64 = 0.0;

/// The gap that `retry_after_odometry_gap` is measured at (s): five times the 0.19-s period of
/// ACES's odometry, the slowest of the benchmark logs; a 2-s dropout at one of ACES's fastest
/// turns leaves its interpolated heading up to 0.3 rad off.
pub const ODOMETRY_GAP: f64 = 1.0;

/// Motion across an odometry gap (m or rad) below which interpolating across it is trusted:
/// linear interpolation is off by at most about that much, inside every matcher's window.
/// Intel's odometry comes in bursts, with 268 gaps over 1 s by stamp, of median rotation
/// 0.006 rad; 24 of them turn more than 0.1 rad.
pub const GAP_MOTION: f64 = 0.1;

/// A match scoring below this fraction of the median of the run's recent best scores is
/// counted as low in `run.json` (`match_stats.low_matches`).
pub const LOW_MATCH_RATIO: f64 = 0.5;

/// A point of a cloud a caller has already filtered (a loop-closure node's cloud), metres,
/// in the frame of the pose it is matched at.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CloudPoint {
    pub x: f64,
    pub y: f64,
}

/// What a scan matcher precomputed over one map that it will match many clouds against
/// ([`ScanMatcher::prepare`]), e.g. branch and bound's multi-resolution stack of a finished
/// submap. Opaque to everyone but the matcher that made it, which reads it back with
/// [`PreparedMap::downcast_ref`].
pub struct PreparedMap {
    data: Box<dyn std::any::Any + Send + Sync>,
    bytes: usize,
}

impl PreparedMap {
    /// Wraps a matcher's precomputation holding `bytes` bytes (for the run report).
    pub fn new<T: std::any::Any + Send + Sync>(data: T, bytes: usize) -> Self {
        PreparedMap {
            data: Box::new(data),
            bytes,
        }
    }

    /// Bytes the precomputation holds.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// The precomputation, if it is a `T`.
    pub fn downcast_ref<T: std::any::Any>(&self) -> Option<&T> {
        self.data.downcast_ref()
    }
}

impl std::fmt::Debug for PreparedMap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PreparedMap of {} bytes", self.bytes)
    }
}

/// Corrects a predicted pose by matching a scan against a grid.
///
/// A matcher that a loop closure runs (`[loop_closure]`, [`crate::loop_closure`]) is also
/// asked to [`prepare`](ScanMatcher::prepare) each finished map once and to match many node
/// clouds against it ([`match_cloud`](ScanMatcher::match_cloud)); the defaults prepare
/// nothing and match the cloud as a scan, so a matcher that only implements `match_scan`
/// works there too.
pub trait ScanMatcher: Send + Sync {
    /// Layers (besides occupancy) the matcher reads, by the names cell models give them.
    fn required_layers(&self) -> Vec<String> {
        Vec::new()
    }

    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult>;

    /// Matches starting from `start` where the tracker predicted `prediction`: how a chain
    /// of matchers (the host's `[scan_matcher] plugin = "chain"`) calls every step after its
    /// first, `start` being the pose the step before returned. A matcher whose cost holds the
    /// pose towards the prediction (`least_squares`' translation residual, which Cartographer
    /// anchors at the prediction even after its correlative search) keeps `prediction` for
    /// that and starts its search at `start`. Default: [`ScanMatcher::match_scan`] from
    /// `start`, for matchers without such a prior. Calls across the plugin ABI take the
    /// default: a matcher in a plugin library sees `start` as its guess.
    fn match_scan_from(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        prediction: &Pose2,
        start: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let _ = prediction;
        self.match_scan(scan, map, start, ctx)
    }

    /// Precomputes, for a map that will not change (a finished submap), what matching many
    /// clouds against it shares. Default: nothing, and [`ScanMatcher::match_cloud`] reads the
    /// grid. Across the plugin ABI the precomputation stays in the library that made it.
    fn prepare(&self, map: &GridView<'_>) -> Result<Option<PreparedMap>> {
        let _ = map;
        Ok(None)
    }

    /// Matches `cloud` (points the caller filtered, in the frame of `guess`) against `map`,
    /// with what [`ScanMatcher::prepare`] returned for that same map, if anything. The result
    /// must not depend on `prepared`: matching a prepared map gives what matching the grid
    /// gives (the conformance kit checks it). Default: the cloud as a scan of hits from the
    /// base origin (ranges and directions in f32), through [`ScanMatcher::match_scan`].
    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        prepared: Option<&PreparedMap>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let _ = prepared;
        let scan = crate::scan::Scan::from_points(cloud);
        self.match_scan(&scan.view(), map, guess, ctx)
    }
}

// ---------------------------------------------------------------- grid cell model

/// The layers of a cell model's cells. Layer 0 is always `occupancy`, a probability.
#[derive(Clone, Debug, PartialEq)]
pub struct CellLayout {
    pub names: Vec<String>,
    /// Value of each layer in a never-observed cell.
    pub defaults: Vec<f32>,
}

impl CellLayout {
    pub fn has(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }

    pub fn index_of(&self, name: &str) -> Option<u32> {
        self.names.iter().position(|n| n == name).map(|i| i as u32)
    }
}

/// How a cell stores evidence and how a scan is added to a grid.
pub trait CellModel: Send + Sync {
    fn layout(&self) -> CellLayout;

    /// Tiles that `integrate` may write for this scan and pose. The default traces every
    /// beam to its end; models that write past the end point or beside the beam widen it.
    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        scan_footprint(scan, pose, resolution, 0.0, 0.0)
    }

    /// Adds a scan taken at `pose` with the given insertion quality (from fusion).
    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> Result<()>;
}

// ---------------------------------------------------------------- fusion

/// The pose to map with, and how strongly to trust the scan inserted there.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct Fused {
    pub pose: Pose2,
    pub quality: f32,
}

/// Combines the tracker's prediction and the matcher's estimate.
pub trait Fusion: Send + Sync {
    /// `matched` is None when there was nothing to match against (first scan).
    fn fuse(&self, prediction: &Pose2, matched: Option<&MatchResult>) -> Result<Fused>;
}

// ---------------------------------------------------------------- map store

/// Which processed scan this is.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    pub step: u64,
    pub scan_index: u64,
    pub stamp: f64,
}

/// One hypothesis' outcome of a step.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct HypothesisUpdate {
    pub predicted: Pose2,
    pub pose: Pose2,
    pub quality: f32,
    /// Whether a match was made (false on the first scan).
    pub matched: bool,
    pub score: f64,
    pub log_likelihood: f64,
}

/// What the engine observed at a processed scan: the scan as every stage sees it (beams in
/// the base frame, after the run's range cap) and the motion input the tracker was given.
/// Stores that need the scan itself (node clouds) or the odometry (odometry edges) read them
/// here rather than rebuilding them from a grid or from predicted − previous pose, which
/// holds only for a tracker that adds the raw odometry.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug)]
pub struct Observation<'a> {
    pub scan: ScanView<'a>,
    pub motion: MotionInput,
}

/// A grid the store wants this scan added to, with the pose to add it at.
#[derive(Debug)]
pub struct InsertionTarget<'a> {
    pub hypothesis: u32,
    pub pose: Pose2,
    pub quality: f32,
    pub grid: GridViewMut<'a>,
}

/// A pose of a hypothesis' trajectory, for one processed scan.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrajectoryPoint {
    pub scan_index: u64,
    pub stamp: f64,
    pub pose: Pose2,
}

/// Owns the hypotheses: their poses, weights, trajectories and maps.
pub trait MapStore: Send + Sync {
    /// Called once before the first scan, with the cell model's layout.
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()>;

    fn hypotheses(&self) -> usize;
    /// Pose at the last processed scan, in the frame the hypothesis' matching grid and the
    /// tracker work in.
    fn pose(&self, hypothesis: usize) -> Pose2;
    /// The same pose in the map frame, as known now: what the online trajectory records.
    /// Differs from `pose` for stores whose local frame drifts from the map frame (submaps
    /// placed by an optimiser). Default: `pose`.
    fn map_pose(&self, hypothesis: usize) -> Pose2 {
        self.pose(hypothesis)
    }
    /// Resolution of the grids the store hands out, metres per cell.
    fn resolution(&self) -> f64;

    /// The grid hypothesis `h` matches against, None while it is empty.
    fn matching_grid(&self, hypothesis: usize) -> Option<GridView<'_>>;

    /// Told what the step observed (the scan and the tracker's motion input), right before
    /// [`MapStore::update`] with the same `step`. Default: ignored, for stores that need
    /// only the hypotheses' outcomes.
    fn observe(&mut self, step: &StepInfo, observation: &Observation<'_>) -> Result<()> {
        let _ = (step, observation);
        Ok(())
    }

    /// Takes the step's outcomes (one per hypothesis, in order). May reweight and resample:
    /// afterwards `hypotheses()` and `pose()` describe the set that receives the scan.
    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()>;

    /// Grids to add the scan to; `footprints[h]` are the tiles the cell model may write for
    /// hypothesis `h` at `pose(h)`.
    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>>;

    /// After insertion: bookkeeping such as finishing submaps or searching constraints.
    fn end_step(&mut self, _step: &StepInfo) -> Result<()> {
        Ok(())
    }

    /// A pose graph the store wants optimised now, if any. After each step (and after
    /// `finish`) the engine asks again after applying each result, up to `hypotheses()` times,
    /// so a store whose hypotheses carry their own graphs hands them out one after the other.
    fn pose_graph(&mut self) -> Option<PoseGraph> {
        None
    }

    /// The optimiser's poses for the graph last returned by `pose_graph`.
    fn apply_optimization(&mut self, _report: &OptimizeReport) -> Result<()> {
        Ok(())
    }

    /// End of input. The store may then submit a final pose graph.
    fn finish(&mut self) -> Result<()> {
        Ok(())
    }

    /// The hypothesis reported as the result.
    fn best(&self) -> usize {
        0
    }

    /// Poses of processed scans, in order.
    fn trajectory(&self, hypothesis: usize) -> Vec<TrajectoryPoint>;

    /// The map of a hypothesis as one grid (a store of submaps composes them).
    fn output_grid(&mut self, hypothesis: usize) -> GridView<'_>;

    /// Named figures for the run report (e.g. effective sample size, resamplings).
    fn stats(&self) -> Vec<(String, f64)> {
        Vec::new()
    }

    /// Takes the loop-closure role the host built from the pipeline's `[loop_closure]`
    /// ([`crate::loop_closure`]): the matchers every constraint search of the store runs. The
    /// host hands it only to stores that declare `closes_loops`, before `init`. Default:
    /// refused, for stores that search no loop closures.
    fn attach_loop_closure(
        &mut self,
        loop_closure: std::sync::Arc<crate::loop_closure::LoopClosure>,
    ) -> Result<()> {
        let _ = loop_closure;
        Err(crate::SlamError::new(
            "this map store searches no loop closures, so it takes no [loop_closure]",
        ))
    }

    /// The store's content as bytes, for `slam run --save-state` (docs/saved-state.md): what
    /// [`MapStore::load_state`] needs to reproduce the final map and to go on mapping. Called
    /// after `finish` and any final optimisation. The bytes are the store's own format; the
    /// framework wraps them in a versioned file. Default: refused.
    fn save_state(&self) -> Result<Vec<u8>> {
        Err(crate::SlamError::new(
            "this map store cannot save its state",
        ))
    }

    /// The hypothesis' pose graph as it stands, at its current poses, for `pose_graph.g2o`
    /// (called after `finish` and the final optimisation). Default: None, for stores that
    /// keep no graph.
    fn final_pose_graph(&self, hypothesis: usize) -> Option<PoseGraph> {
        let _ = hypothesis;
        None
    }

    /// Replaces the content `init` left with what [`MapStore::save_state`] wrote, for `slam
    /// run --continue`: called right after `init`, before the first scan. Afterwards
    /// `output_grid(best())` is the saved run's map, `pose(best())` its last pose (where the
    /// new log's first scan is matched from), and `trajectory` lists only the poses of the
    /// scans processed since (the saved trajectory stays in the state, written again by the
    /// next `save_state`). Bytes the store cannot read are refused with a clear error.
    /// Default: refused.
    fn load_state(&mut self, bytes: &[u8]) -> Result<()> {
        let _ = bytes;
        Err(crate::SlamError::new(
            "this map store cannot load a saved state",
        ))
    }
}

// ---------------------------------------------------------------- optimizer

/// A robust loss on an edge.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub enum RobustKernel {
    None,
    /// Huber loss with this scale (on the whitened residual norm).
    Huber(f64),
    /// Cauchy loss with this scale c (on the whitened residual norm): `c² ln(1 + s/c²)`.
    Cauchy(f64),
    /// Geman–McClure loss with this scale c (on the whitened residual norm): `c² s/(c² + s)`,
    /// bounded by c², so a wrong edge's pull vanishes as its residual grows.
    GemanMcClure(f64),
}

/// A relative-pose measurement between two graph nodes.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct GraphEdge {
    pub from: u32,
    pub to: u32,
    /// `poses[from]⁻¹ · poses[to]` as measured.
    pub measurement: Pose2,
    /// Upper triangle of the 3×3 information matrix: xx, xy, xθ, yy, yθ, θθ.
    pub information: [f64; 6],
    pub robust: RobustKernel,
}

/// A planar pose graph.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseGraph {
    pub poses: Vec<Pose2>,
    /// Nodes held constant (at least one, to fix the gauge).
    pub fixed: Vec<bool>,
    pub edges: Vec<GraphEdge>,
}

/// A graph as a borrowed view, as it crosses the ABI.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug)]
pub struct PoseGraphView<'a> {
    pub poses: RSlice<'a, Pose2>,
    pub fixed: RSlice<'a, bool>,
    pub edges: RSlice<'a, GraphEdge>,
}

impl PoseGraph {
    pub fn view(&self) -> PoseGraphView<'_> {
        PoseGraphView {
            poses: RSlice::from_slice(&self.poses),
            fixed: RSlice::from_slice(&self.fixed),
            edges: RSlice::from_slice(&self.edges),
        }
    }
}

/// What an optimisation did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OptimizeReport {
    pub poses: Vec<Pose2>,
    pub iterations: u32,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub converged: bool,
}

/// Pose-graph back end.
pub trait Optimizer: Send + Sync {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport>;
}
