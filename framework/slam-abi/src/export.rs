//! Plugin side of the ABI: native stages wrapped as sabi trait objects.
//!
//! Each call runs inside `catch_unwind`; a panic becomes an `RErr` with its message, because
//! abi_stable ends the process when a panic reaches the boundary.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::OnceLock;

use abi_stable::{
    prefix_type::PrefixTypeTrait,
    sabi_extern_fn,
    sabi_trait::{TD_CanDowncast, TD_Opaque},
    std_types::{RErr, ROk, ROption, RResult, RSlice, RSliceMut, RStr, RString, RVec, Tuple2},
};
use slam_core::grid::{GridView, GridViewMut, TileKey};
use slam_core::params::ParamValues;
use slam_core::stages::{
    CellModel, CloudPoint, Fused, Fusion, HypothesisUpdate, MapStore, MatchContext, MatchResult,
    MotionInput, Observation, Optimizer, PoseGraphView, PreparedMap, ScanMatcher, StepInfo,
    Tracker, TrajectoryPoint,
};
use slam_core::{PluginFactory, Pose2, ScanView, Stage, StageKind};

use crate::traits::*;
use crate::types::*;
use crate::{SlamPluginLib, SlamPluginLibRef};

/// Runs `f`, turning a panic into an error message.
pub fn guard<T>(f: impl FnOnce() -> Result<T, String>) -> AbiResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => ROk(v),
        Ok(Err(e)) => RErr(e.into()),
        Err(payload) => RErr(format!("panicked: {}", panic_message(&*payload)).into()),
    }
}

pub use slam_core::error::panic_message;

fn ok<T>(v: T) -> Result<T, String> {
    Ok(v)
}

pub struct FfiTracker(pub Box<dyn Tracker>);
impl TrackerAbi for FfiTracker {
    fn should_process(&self, motion: &MotionInput) -> AbiResult<bool> {
        guard(|| ok(self.0.should_process(motion)))
    }
    fn predict(&self, motion: &MotionInput, mut poses: RSliceMut<'_, Pose2>) -> AbiResult<()> {
        guard(|| {
            self.0
                .predict(motion, poses.as_mut_slice())
                .map_err(|e| e.0)
        })
    }
    fn stats(&self) -> AbiResult<StatsAbi> {
        guard(|| ok(stats_abi(self.0.stats())))
    }
    fn doubts(&self, motion: &MotionInput) -> AbiResult<bool> {
        guard(|| ok(self.0.doubts(motion)))
    }
}

fn stats_abi(stats: Vec<(String, f64)>) -> StatsAbi {
    stats
        .into_iter()
        .map(|(k, v)| Tuple2(RString::from(k), v))
        .collect()
}

pub struct FfiScanMatcher(pub Box<dyn ScanMatcher>);
impl ScanMatcherAbi for FfiScanMatcher {
    fn required_layers(&self) -> AbiResult<RVec<RString>> {
        guard(|| {
            ok(self
                .0
                .required_layers()
                .into_iter()
                .map(RString::from)
                .collect())
        })
    }
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> AbiResult<MatchResult> {
        guard(|| self.0.match_scan(scan, map, guess, ctx).map_err(|e| e.0))
    }
    fn prepare(&self, map: &GridView<'_>) -> AbiResult<ROption<PreparedMapBox>> {
        guard(|| {
            let prepared = self.0.prepare(map).map_err(|e| e.0)?;
            ok(prepared
                .map(|p| PreparedMapAbi_TO::from_value(FfiPreparedMap(p), TD_CanDowncast))
                .into())
        })
    }
    fn match_cloud(
        &self,
        cloud: RSlice<'_, CloudPoint>,
        map: &GridView<'_>,
        prepared: ROption<&PreparedMapBox>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> AbiResult<MatchResult> {
        guard(|| {
            let prepared = match prepared.into_option() {
                None => None,
                Some(handle) => Some(
                    &handle
                        .obj
                        .downcast_as::<FfiPreparedMap>()
                        .map_err(|_| {
                            "the prepared map was not made by a scan matcher of this library"
                                .to_owned()
                        })?
                        .0,
                ),
            };
            self.0
                .match_cloud(cloud.as_slice(), map, prepared, guess, ctx)
                .map_err(|e| e.0)
        })
    }
}

/// A precomputation as it leaves the library that made it.
pub struct FfiPreparedMap(pub PreparedMap);
impl PreparedMapAbi for FfiPreparedMap {
    fn bytes(&self) -> usize {
        self.0.bytes()
    }
}

pub struct FfiCellModel(pub Box<dyn CellModel>);
impl CellModelAbi for FfiCellModel {
    fn layout(&self) -> AbiResult<CellLayoutAbi> {
        guard(|| ok(CellLayoutAbi::from(&self.0.layout())))
    }
    fn footprint(
        &self,
        scan: &ScanView<'_>,
        pose: &Pose2,
        resolution: f64,
    ) -> AbiResult<RVec<TileKey>> {
        guard(|| ok(self.0.footprint(scan, pose, resolution).into()))
    }
    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> AbiResult<()> {
        guard(|| self.0.integrate(grid, scan, pose, quality).map_err(|e| e.0))
    }
}

pub struct FfiFusion(pub Box<dyn Fusion>);
impl FusionAbi for FfiFusion {
    fn fuse(&self, prediction: &Pose2, matched: ROption<MatchResult>) -> AbiResult<Fused> {
        guard(|| {
            self.0
                .fuse(prediction, matched.as_ref().into_option())
                .map_err(|e| e.0)
        })
    }
}

pub struct FfiMapStore(pub Box<dyn MapStore>);
impl MapStoreAbi for FfiMapStore {
    fn init(&mut self, layout: &CellLayoutAbi, start: &Pose2) -> AbiResult<()> {
        guard(|| self.0.init(&layout.into(), start).map_err(|e| e.0))
    }
    fn hypotheses(&self) -> AbiResult<usize> {
        guard(|| ok(self.0.hypotheses()))
    }
    fn pose(&self, hypothesis: usize) -> AbiResult<Pose2> {
        guard(|| ok(self.0.pose(hypothesis)))
    }
    fn map_pose(&self, hypothesis: usize) -> AbiResult<Pose2> {
        guard(|| ok(self.0.map_pose(hypothesis)))
    }
    fn resolution(&self) -> AbiResult<f64> {
        guard(|| ok(self.0.resolution()))
    }
    fn matching_grid(&self, hypothesis: usize) -> AbiResult<ROption<GridView<'_>>> {
        guard(|| ok(self.0.matching_grid(hypothesis).into()))
    }
    fn observe(&mut self, step: &StepInfo, observation: &Observation<'_>) -> AbiResult<()> {
        guard(|| self.0.observe(step, observation).map_err(|e| e.0))
    }
    fn save_state(&self) -> AbiResult<RVec<u8>> {
        guard(|| self.0.save_state().map(RVec::from).map_err(|e| e.0))
    }
    fn load_state(&mut self, bytes: RSlice<'_, u8>) -> AbiResult<()> {
        guard(|| self.0.load_state(bytes.as_slice()).map_err(|e| e.0))
    }
    fn final_pose_graph(&self, hypothesis: usize) -> AbiResult<ROption<PoseGraphAbi>> {
        guard(|| {
            ok(self
                .0
                .final_pose_graph(hypothesis)
                .map(PoseGraphAbi::from)
                .into())
        })
    }
    fn update(&mut self, step: &StepInfo, updates: RSlice<'_, HypothesisUpdate>) -> AbiResult<()> {
        guard(|| self.0.update(step, updates.as_slice()).map_err(|e| e.0))
    }
    fn insertion_targets(
        &mut self,
        footprints: RSlice<'_, RVec<TileKey>>,
    ) -> AbiResult<RVec<InsertionTargetAbi<'_>>> {
        let fps: Vec<Vec<TileKey>> = footprints.iter().map(|f| f.to_vec()).collect();
        guard(|| {
            let targets = self.0.insertion_targets(&fps).map_err(|e| e.0)?;
            Ok(targets.into_iter().map(InsertionTargetAbi::from).collect())
        })
    }
    fn end_step(&mut self, step: &StepInfo) -> AbiResult<()> {
        guard(|| self.0.end_step(step).map_err(|e| e.0))
    }
    fn pose_graph(&mut self) -> AbiResult<ROption<PoseGraphAbi>> {
        guard(|| ok(self.0.pose_graph().map(PoseGraphAbi::from).into()))
    }
    fn apply_optimization(&mut self, report: &OptimizeReportAbi) -> AbiResult<()> {
        guard(|| self.0.apply_optimization(&report.into()).map_err(|e| e.0))
    }
    fn finish(&mut self) -> AbiResult<()> {
        guard(|| self.0.finish().map_err(|e| e.0))
    }
    fn best(&self) -> AbiResult<usize> {
        guard(|| ok(self.0.best()))
    }
    fn trajectory(&self, hypothesis: usize) -> AbiResult<RVec<TrajectoryPoint>> {
        guard(|| ok(self.0.trajectory(hypothesis).into()))
    }
    fn output_grid(&mut self, hypothesis: usize) -> AbiResult<GridView<'_>> {
        guard(|| ok(self.0.output_grid(hypothesis)))
    }
    fn stats(&self) -> AbiResult<StatsAbi> {
        guard(|| ok(stats_abi(self.0.stats())))
    }
    fn attach_loop_closure(
        &mut self,
        params: RString,
        steps: RVec<Tuple2<RString, ScanMatcherBox>>,
    ) -> AbiResult<()> {
        use slam_core::loop_closure::{LoopClosure, LoopClosureParams};
        use slam_core::params::Params;
        guard(|| {
            let values = ParamValues::from_toml_str(params.as_str(), &LoopClosureParams::specs())
                .map_err(|e| format!("[loop_closure] as the host sent it: {e}"))?;
            let params = LoopClosureParams::from_values(&values)?;
            let steps = steps
                .into_iter()
                .map(|Tuple2(name, m)| {
                    let m: Box<dyn ScanMatcher> = Box::new(crate::import::DynScanMatcher(m));
                    (name.into_string(), m)
                })
                .collect();
            let lc = LoopClosure::new(params, steps).map_err(|e| e.0)?;
            self.0
                .attach_loop_closure(std::sync::Arc::new(lc))
                .map_err(|e| e.0)
        })
    }
}

pub struct FfiOptimizer(pub Box<dyn Optimizer>);
impl OptimizerAbi for FfiOptimizer {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> AbiResult<OptimizeReportAbi> {
        guard(|| {
            self.0
                .optimize(graph)
                .map(|r| OptimizeReportAbi::from(&r))
                .map_err(|e| e.0)
        })
    }
}

/// One constructed stage as the ABI carries it.
pub enum StageAbi {
    Tracker(TrackerBox),
    ScanMatcher(ScanMatcherBox),
    CellModel(CellModelBox),
    Fusion(FusionBox),
    MapStore(MapStoreBox),
    Optimizer(OptimizerBox),
}

/// Wraps a native stage for the ABI.
pub fn to_abi(stage: Stage) -> StageAbi {
    match stage {
        Stage::Tracker(s) => StageAbi::Tracker(TrackerAbi_TO::from_value(FfiTracker(s), TD_Opaque)),
        Stage::ScanMatcher(s) => {
            StageAbi::ScanMatcher(ScanMatcherAbi_TO::from_value(FfiScanMatcher(s), TD_Opaque))
        }
        Stage::CellModel(s) => {
            StageAbi::CellModel(CellModelAbi_TO::from_value(FfiCellModel(s), TD_Opaque))
        }
        Stage::Fusion(s) => StageAbi::Fusion(FusionAbi_TO::from_value(FfiFusion(s), TD_Opaque)),
        Stage::MapStore(s) => {
            StageAbi::MapStore(MapStoreAbi_TO::from_value(FfiMapStore(s), TD_Opaque))
        }
        Stage::Optimizer(s) => {
            StageAbi::Optimizer(OptimizerAbi_TO::from_value(FfiOptimizer(s), TD_Opaque))
        }
    }
}

// ---------------------------------------------------------------- root module

static FACTORIES: OnceLock<Vec<Box<dyn PluginFactory>>> = OnceLock::new();

fn factories() -> &'static [Box<dyn PluginFactory>] {
    FACTORIES.get().map(|v| v.as_slice()).unwrap_or(&[])
}

/// Builds the root module of a plugin library (used by [`export_plugin!`](crate::export_plugin)).
pub fn library(make: fn() -> Vec<Box<dyn PluginFactory>>) -> SlamPluginLibRef {
    FACTORIES.get_or_init(make);
    // A library has its own copy of std, hence its own panic hook. Every panic is caught at
    // the boundary and reported by the host as an error naming the plugin, so the default
    // hook's message and backtrace on stderr would only repeat it, in the middle of the
    // host's output. `SLAM_PLUGIN_PANIC_HOOK=1` keeps the default hook for debugging.
    if std::env::var_os("SLAM_PLUGIN_PANIC_HOOK").is_none_or(|v| v != "1") {
        std::panic::set_hook(Box::new(|_| {}));
    }
    SlamPluginLib {
        // This library's own copy of slam-core computed it: what its code was compiled with.
        contract: slam_core::contract::CONTRACT,
        plugins,
        create_tracker,
        create_scan_matcher,
        create_cell_model,
        create_fusion,
        create_map_store,
        create_optimizer,
    }
    .leak_into_prefix()
}

#[sabi_extern_fn]
fn plugins() -> RVec<PluginInfoAbi> {
    // A panicking `info()` must not cross the boundary either: drop that plugin's entry.
    factories()
        .iter()
        .filter_map(|f| catch_unwind(AssertUnwindSafe(|| PluginInfoAbi::from(&f.info()))).ok())
        .collect()
}

fn create(
    kind: StageKind,
    name: RStr<'_>,
    params: RStr<'_>,
    seed: u64,
) -> Result<StageAbi, String> {
    let f = factories()
        .iter()
        .find(|f| {
            let i = f.info();
            i.kind == kind && i.name == name.as_str()
        })
        .ok_or_else(|| format!("this library has no {kind} plugin `{name}`"))?;
    let specs = f.info().params;
    let values = ParamValues::from_toml_str(params.as_str(), &specs)?;
    f.create(&values, seed).map(to_abi).map_err(|e| e.0)
}

macro_rules! creator {
    ($fn_name:ident, $kind:ident, $box:ty) => {
        #[sabi_extern_fn]
        fn $fn_name(name: RStr<'_>, params: RStr<'_>, seed: u64) -> RResult<$box, RString> {
            guard(|| match create(StageKind::$kind, name, params, seed)? {
                StageAbi::$kind(s) => Ok(s),
                _ => Err(format!("plugin `{name}` built a stage of another kind")),
            })
        }
    };
}
creator!(create_tracker, Tracker, TrackerBox);
creator!(create_scan_matcher, ScanMatcher, ScanMatcherBox);
creator!(create_cell_model, CellModel, CellModelBox);
creator!(create_fusion, Fusion, FusionBox);
creator!(create_map_store, MapStore, MapStoreBox);
creator!(create_optimizer, Optimizer, OptimizerBox);
