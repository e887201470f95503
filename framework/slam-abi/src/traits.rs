//! `#[sabi_trait]` mirrors of the stage traits. Every method returns `RResult` so that a
//! panic caught on the plugin side can travel back as an error. New methods go after the
//! `last_prefix_field`, with default bodies, so older plugins keep loading.

use abi_stable::{
    sabi_trait,
    std_types::{RBox, ROption, RResult, RSlice, RSliceMut, RString, RVec, Tuple2},
};
use slam_core::grid::{GridView, GridViewMut, TileKey};
use slam_core::stages::{
    CloudPoint, Fused, HypothesisUpdate, MatchContext, MatchResult, MotionInput, Observation,
    StepInfo, TrajectoryPoint,
};
use slam_core::{Pose2, ScanView};

use crate::types::{CellLayoutAbi, InsertionTargetAbi, OptimizeReportAbi, PoseGraphAbi, StatsAbi};
use slam_core::stages::PoseGraphView;

pub type AbiResult<T> = RResult<T, RString>;

#[sabi_trait]
pub trait TrackerAbi: Send + Sync {
    fn should_process(&self, motion: &MotionInput) -> AbiResult<bool>;
    fn predict(&self, motion: &MotionInput, poses: RSliceMut<'_, Pose2>) -> AbiResult<()>;
    fn stats(&self) -> AbiResult<StatsAbi>;
    #[sabi(last_prefix_field)]
    fn doubts(&self, motion: &MotionInput) -> AbiResult<bool>;
}
pub type TrackerBox = TrackerAbi_TO<'static, RBox<()>>;

#[sabi_trait]
pub trait ScanMatcherAbi: Send + Sync {
    fn required_layers(&self) -> AbiResult<RVec<RString>>;
    #[sabi(last_prefix_field)]
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> AbiResult<MatchResult>;
    /// `ScanMatcher::prepare`: the precomputation stays in the library, behind the handle.
    fn prepare(&self, map: &GridView<'_>) -> AbiResult<ROption<PreparedMapBox>>;
    /// `ScanMatcher::match_cloud`, with a handle this matcher's `prepare` returned.
    fn match_cloud(
        &self,
        cloud: RSlice<'_, CloudPoint>,
        map: &GridView<'_>,
        prepared: ROption<&PreparedMapBox>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> AbiResult<MatchResult>;
}
pub type ScanMatcherBox = ScanMatcherAbi_TO<'static, RBox<()>>;

/// A scan matcher's precomputation over one map (`slam_core::stages::PreparedMap`), owned by
/// the library that made it; only that library's matcher reads what it holds (it downcasts
/// the handle back to its own type).
#[sabi_trait]
pub trait PreparedMapAbi: Send + Sync {
    #[sabi(last_prefix_field)]
    fn bytes(&self) -> usize;
}
pub type PreparedMapBox = PreparedMapAbi_TO<'static, RBox<()>>;

#[sabi_trait]
pub trait CellModelAbi: Send + Sync {
    fn layout(&self) -> AbiResult<CellLayoutAbi>;
    fn footprint(
        &self,
        scan: &ScanView<'_>,
        pose: &Pose2,
        resolution: f64,
    ) -> AbiResult<RVec<TileKey>>;
    #[sabi(last_prefix_field)]
    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> AbiResult<()>;
}
pub type CellModelBox = CellModelAbi_TO<'static, RBox<()>>;

#[sabi_trait]
pub trait FusionAbi: Send + Sync {
    #[sabi(last_prefix_field)]
    fn fuse(&self, prediction: &Pose2, matched: ROption<MatchResult>) -> AbiResult<Fused>;
}
pub type FusionBox = FusionAbi_TO<'static, RBox<()>>;

#[sabi_trait]
pub trait MapStoreAbi: Send + Sync {
    fn init(&mut self, layout: &CellLayoutAbi, start: &Pose2) -> AbiResult<()>;
    fn hypotheses(&self) -> AbiResult<usize>;
    fn pose(&self, hypothesis: usize) -> AbiResult<Pose2>;
    fn map_pose(&self, hypothesis: usize) -> AbiResult<Pose2>;
    fn resolution(&self) -> AbiResult<f64>;
    fn matching_grid(&self, hypothesis: usize) -> AbiResult<ROption<GridView<'_>>>;
    fn update(&mut self, step: &StepInfo, updates: RSlice<'_, HypothesisUpdate>) -> AbiResult<()>;
    fn insertion_targets(
        &mut self,
        footprints: RSlice<'_, RVec<TileKey>>,
    ) -> AbiResult<RVec<InsertionTargetAbi<'_>>>;
    fn end_step(&mut self, step: &StepInfo) -> AbiResult<()>;
    fn pose_graph(&mut self) -> AbiResult<ROption<PoseGraphAbi>>;
    fn apply_optimization(&mut self, report: &OptimizeReportAbi) -> AbiResult<()>;
    fn finish(&mut self) -> AbiResult<()>;
    fn best(&self) -> AbiResult<usize>;
    fn trajectory(&self, hypothesis: usize) -> AbiResult<RVec<TrajectoryPoint>>;
    fn output_grid(&mut self, hypothesis: usize) -> AbiResult<GridView<'_>>;
    #[sabi(last_prefix_field)]
    fn stats(&self) -> AbiResult<StatsAbi>;
    /// `MapStore::observe`.
    fn observe(&mut self, step: &StepInfo, observation: &Observation<'_>) -> AbiResult<()>;
    /// `MapStore::attach_loop_closure`: the role's keys as TOML and its steps, each the
    /// host's scan matcher behind the ABI with its plugin's name; the library builds its own
    /// `LoopClosure` from them, so its store runs the matchers the pipeline names.
    fn attach_loop_closure(
        &mut self,
        params: RString,
        steps: RVec<Tuple2<RString, ScanMatcherBox>>,
    ) -> AbiResult<()>;
    /// `MapStore::save_state`: the store's content crosses as bytes in its own format.
    fn save_state(&self) -> AbiResult<RVec<u8>>;
    /// `MapStore::load_state`.
    fn load_state(&mut self, bytes: RSlice<'_, u8>) -> AbiResult<()>;
    /// `MapStore::final_pose_graph`.
    fn final_pose_graph(&self, hypothesis: usize) -> AbiResult<ROption<PoseGraphAbi>>;
}
pub type MapStoreBox = MapStoreAbi_TO<'static, RBox<()>>;

#[sabi_trait]
pub trait OptimizerAbi: Send + Sync {
    #[sabi(last_prefix_field)]
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> AbiResult<OptimizeReportAbi>;
}
pub type OptimizerBox = OptimizerAbi_TO<'static, RBox<()>>;
