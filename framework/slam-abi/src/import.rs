//! Host side of the ABI: sabi trait objects wrapped back into native stages.
//!
//! Fallible methods return the plugin's error; an infallible method whose plugin reported an
//! error (a caught panic) panics in the host with that message, where the host's stage guard
//! turns it into an error naming the plugin.

use std::sync::Arc;

use abi_stable::sabi_trait::TD_Opaque;
use abi_stable::std_types::{ROption, RResult, RSlice, RSliceMut, RString, RVec, Tuple2};
use slam_core::grid::{GridView, GridViewMut, TileKey};
use slam_core::loop_closure::LoopClosure;
use slam_core::stages::{
    CellLayout, CellModel, CloudPoint, Fused, Fusion, HypothesisUpdate, InsertionTarget, MapStore,
    MatchContext, MatchResult, MotionInput, Observation, OptimizeReport, Optimizer, PoseGraph,
    PoseGraphView, PreparedMap, ScanMatcher, StepInfo, Tracker, TrajectoryPoint,
};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage};

use crate::export::StageAbi;
use crate::traits::*;
use crate::types::StatsAbi;

fn res<T>(r: RResult<T, RString>) -> Result<T> {
    r.into_result().map_err(|e| SlamError(e.into_string()))
}

fn val<T>(r: RResult<T, RString>) -> T {
    match r.into_result() {
        Ok(v) => v,
        Err(e) => panic!("{e}"),
    }
}

pub struct DynTracker(pub TrackerBox);
impl Tracker for DynTracker {
    fn should_process(&self, motion: &MotionInput) -> bool {
        val(self.0.should_process(motion))
    }
    fn predict(&self, motion: &MotionInput, poses: &mut [Pose2]) -> Result<()> {
        res(self.0.predict(motion, RSliceMut::from_mut_slice(poses)))
    }
    fn stats(&self) -> Vec<(String, f64)> {
        from_stats_abi(val(self.0.stats()))
    }
    fn doubts(&self, motion: &MotionInput) -> bool {
        val(self.0.doubts(motion))
    }
}

fn from_stats_abi(stats: StatsAbi) -> Vec<(String, f64)> {
    stats
        .into_iter()
        .map(|t| (t.0.into_string(), t.1))
        .collect()
}

pub struct DynScanMatcher(pub ScanMatcherBox);
impl ScanMatcher for DynScanMatcher {
    fn required_layers(&self) -> Vec<String> {
        val(self.0.required_layers())
            .into_iter()
            .map(|s| s.into_string())
            .collect()
    }
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        res(self.0.match_scan(scan, map, guess, ctx))
    }
    fn prepare(&self, map: &GridView<'_>) -> Result<Option<PreparedMap>> {
        let handle = res(self.0.prepare(map))?.into_option();
        Ok(handle.map(|h| {
            let bytes = h.bytes();
            PreparedMap::new(h, bytes)
        }))
    }
    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        prepared: Option<&PreparedMap>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let handle = match prepared {
            None => ROption::RNone,
            Some(p) => ROption::RSome(p.downcast_ref::<PreparedMapBox>().ok_or_else(|| {
                SlamError::new(
                    "the prepared map was not made by this plugin library's scan matcher",
                )
            })?),
        };
        res(self
            .0
            .match_cloud(RSlice::from_slice(cloud), map, handle, guess, ctx))
    }
}

pub struct DynCellModel(pub CellModelBox);
impl CellModel for DynCellModel {
    fn layout(&self) -> CellLayout {
        (&val(self.0.layout())).into()
    }
    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        val(self.0.footprint(scan, pose, resolution)).into()
    }
    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> Result<()> {
        res(self.0.integrate(grid, scan, pose, quality))
    }
}

pub struct DynFusion(pub FusionBox);
impl Fusion for DynFusion {
    fn fuse(&self, prediction: &Pose2, matched: Option<&MatchResult>) -> Result<Fused> {
        res(self.0.fuse(prediction, matched.copied().into()))
    }
}

pub struct DynMapStore(pub MapStoreBox);
impl MapStore for DynMapStore {
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()> {
        res(self.0.init(&layout.into(), start))
    }
    fn hypotheses(&self) -> usize {
        val(self.0.hypotheses())
    }
    fn pose(&self, hypothesis: usize) -> Pose2 {
        val(self.0.pose(hypothesis))
    }
    fn map_pose(&self, hypothesis: usize) -> Pose2 {
        val(self.0.map_pose(hypothesis))
    }
    fn resolution(&self) -> f64 {
        val(self.0.resolution())
    }
    fn matching_grid(&self, hypothesis: usize) -> Option<GridView<'_>> {
        val(self.0.matching_grid(hypothesis)).into_option()
    }
    fn observe(&mut self, step: &StepInfo, observation: &Observation<'_>) -> Result<()> {
        res(self.0.observe(step, observation))
    }
    fn save_state(&self) -> Result<Vec<u8>> {
        res(self.0.save_state()).map(RVec::into_vec)
    }
    fn load_state(&mut self, bytes: &[u8]) -> Result<()> {
        res(self.0.load_state(RSlice::from_slice(bytes)))
    }
    fn final_pose_graph(&self, hypothesis: usize) -> Option<PoseGraph> {
        val(self.0.final_pose_graph(hypothesis))
            .into_option()
            .map(PoseGraph::from)
    }
    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        res(self.0.update(step, RSlice::from_slice(updates)))
    }
    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>> {
        let fps: Vec<RVec<TileKey>> = footprints
            .iter()
            .map(|f| f.iter().copied().collect())
            .collect();
        let targets = res(self.0.insertion_targets(RSlice::from_slice(&fps)))?;
        Ok(targets.into_iter().map(InsertionTarget::from).collect())
    }
    fn end_step(&mut self, step: &StepInfo) -> Result<()> {
        res(self.0.end_step(step))
    }
    fn pose_graph(&mut self) -> Option<PoseGraph> {
        val(self.0.pose_graph()).into_option().map(PoseGraph::from)
    }
    fn apply_optimization(&mut self, report: &OptimizeReport) -> Result<()> {
        res(self.0.apply_optimization(&report.into()))
    }
    fn finish(&mut self) -> Result<()> {
        res(self.0.finish())
    }
    fn best(&self) -> usize {
        val(self.0.best())
    }
    fn trajectory(&self, hypothesis: usize) -> Vec<TrajectoryPoint> {
        val(self.0.trajectory(hypothesis)).into()
    }
    fn output_grid(&mut self, hypothesis: usize) -> GridView<'_> {
        val(self.0.output_grid(hypothesis))
    }
    fn stats(&self) -> Vec<(String, f64)> {
        from_stats_abi(val(self.0.stats()))
    }
    fn attach_loop_closure(&mut self, loop_closure: Arc<LoopClosure>) -> Result<()> {
        use slam_core::params::Params;
        let params = loop_closure.params().to_values().to_toml_string();
        let steps = (0..loop_closure.steps())
            .map(|i| {
                let name = loop_closure
                    .step(i)
                    .map(|(n, _)| n.to_owned())
                    .unwrap_or_default();
                let step = LoopStep {
                    loop_closure: loop_closure.clone(),
                    i,
                };
                let m = ScanMatcherAbi_TO::from_value(
                    crate::export::FfiScanMatcher(Box::new(step)),
                    TD_Opaque,
                );
                Tuple2(RString::from(name), m)
            })
            .collect();
        res(self.0.attach_loop_closure(params.into(), steps))
    }
}

/// Step `i` of the host's loop closure as a scan matcher of its own, to be sent to a store in
/// a library: the matcher stays in the host, the library calls it through the ABI.
struct LoopStep {
    loop_closure: Arc<LoopClosure>,
    i: usize,
}

impl LoopStep {
    fn matcher(&self) -> &dyn ScanMatcher {
        self.loop_closure
            .step(self.i)
            .map(|(_, m)| m)
            .expect("a loop-closure step index within the role")
    }
}

impl ScanMatcher for LoopStep {
    fn required_layers(&self) -> Vec<String> {
        self.matcher().required_layers()
    }
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.matcher().match_scan(scan, map, guess, ctx)
    }
    fn prepare(&self, map: &GridView<'_>) -> Result<Option<PreparedMap>> {
        self.matcher().prepare(map)
    }
    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        prepared: Option<&PreparedMap>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.matcher().match_cloud(cloud, map, prepared, guess, ctx)
    }
}

pub struct DynOptimizer(pub OptimizerBox);
impl Optimizer for DynOptimizer {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        res(self.0.optimize(graph)).map(|r| OptimizeReport::from(&r))
    }
}

/// Wraps a stage that came across the ABI as a native stage.
pub fn from_abi(stage: StageAbi) -> Stage {
    match stage {
        StageAbi::Tracker(s) => Stage::Tracker(Box::new(DynTracker(s))),
        StageAbi::ScanMatcher(s) => Stage::ScanMatcher(Box::new(DynScanMatcher(s))),
        StageAbi::CellModel(s) => Stage::CellModel(Box::new(DynCellModel(s))),
        StageAbi::Fusion(s) => Stage::Fusion(Box::new(DynFusion(s))),
        StageAbi::MapStore(s) => Stage::MapStore(Box::new(DynMapStore(s))),
        StageAbi::Optimizer(s) => Stage::Optimizer(Box::new(DynOptimizer(s))),
    }
}

/// Sends a native stage through the ABI adapters and back, in process: exercises every
/// adapter without loading a library (used by tests and the conformance kit).
pub fn round_trip(stage: Stage) -> Stage {
    from_abi(crate::export::to_abi(stage))
}
