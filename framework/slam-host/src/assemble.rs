//! From a resolved pipeline to the engine's stages: the one place where stages are assembled
//! (`slam run` / `slam check` / sweeps, the conformance pipelines and the end-to-end tests).

use slam_core::params::ParamValues;
use slam_core::{Stage, StageKind};
use slam_engine::Stages;
use slam_pipeline::{PluginCatalog, ResolvedPipeline, ResolvedStage};

use crate::Registry;

/// Builds the six stages of a pipeline, and the loop closure its map store searches with
/// (`[loop_closure]`, handed to the store), and applies the host's keys of its tables: the
/// `[scan_matcher]` keys (`retry_below`, `retry_after_odometry_gap`, `range_limit`) and the
/// `[optimizer]` keys `certify` and `fallback` (the fallback plugin built with its default
/// parameters and the run's seed).
///
/// Whether the stages fit together is left to [`Stages::check_compatibility`], which the
/// caller reports in its own words and the engine checks again before a run.
pub fn build_stages(
    p: &ResolvedPipeline,
    registry: &Registry,
    seed: u64,
) -> Result<Stages, String> {
    build_stages_with(p, registry, seed, |s| s)
}

/// [`build_stages`], passing every constructed stage, the fallback optimizer's too, through
/// `wrap` (e.g. the round trip through the stable ABI).
pub fn build_stages_with(
    p: &ResolvedPipeline,
    registry: &Registry,
    seed: u64,
    wrap: impl Fn(Stage) -> Stage,
) -> Result<Stages, String> {
    let stages = registry.build(p, seed).map_err(|e| e.to_string())?;
    let names = StageKind::ALL.map(|k| p.stage(k).plugin.clone());
    let mut stages = Stages::assemble(stages.into_iter().map(&wrap).collect(), names)
        .map_err(|e| e.to_string())?;
    if let Some(lc) = &p.loop_closure {
        let role = registry
            .create_loop_closure(lc, seed, &wrap)
            .map_err(|e| e.to_string())?;
        stages
            .map_store
            .attach_loop_closure(std::sync::Arc::new(role))
            .map_err(|e| {
                format!(
                    "[{}]: map store `{}`: {e}",
                    slam_pipeline::LOOP_CLOSURE,
                    p.stage(StageKind::MapStore).plugin
                )
            })?;
    }
    stages.apply_scan_matcher_keys(&p.stage(StageKind::ScanMatcher).host)?;
    let host = &p.stage(StageKind::Optimizer).host;
    stages.certify = host.get::<bool>("certify", false)?;
    let fallback = host.get::<String>("fallback", String::new())?;
    if !fallback.is_empty() {
        let info = registry
            .find(StageKind::Optimizer, &fallback)
            .ok_or_else(|| {
                format!("[optimizer] fallback: unknown optimizer plugin `{fallback}`")
            })?;
        let stage = ResolvedStage {
            kind: StageKind::Optimizer,
            plugin: fallback.clone(),
            library: None,
            params: ParamValues::defaults(&info.params),
            info,
            host: ParamValues::default(),
        };
        match wrap(registry.create(&stage, seed).map_err(|e| e.to_string())?) {
            Stage::Optimizer(o) => stages.fallback = Some((fallback, o)),
            _ => {
                return Err(format!(
                    "[optimizer] fallback: `{fallback}` is not an optimizer"
                ));
            }
        }
    }
    Ok(stages)
}
