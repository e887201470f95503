//! From a pipeline file to constructed stages.

use slam_core::StageKind;
use slam_core::params::ParamValues;
use slam_engine::Stages;
use slam_host::{Registry, SearchPath, load_pipeline};
use slam_pipeline::{ResolvedPipeline, ResolvedStage};

use crate::PipelineArgs;

/// Reads, overrides and validates a pipeline, loading the plugin libraries it names.
pub fn resolve_pipeline(
    args: &PipelineArgs,
    verbose: bool,
) -> Result<(ResolvedPipeline, Registry), String> {
    let search = SearchPath::standard(&args.plugin_dirs);
    load_pipeline(&args.pipeline, &args.overrides, &search, verbose).map_err(|e| e.to_string())
}

/// Builds the six stages and checks that they fit together.
pub fn build_stages(
    p: &ResolvedPipeline,
    registry: &Registry,
    seed: u64,
) -> Result<Stages, String> {
    let stages = registry.build(p, seed).map_err(|e| e.to_string())?;
    let names = StageKind::ALL.map(|k| p.stage(k).plugin.clone());
    let mut stages = Stages::assemble(stages, names).map_err(|e| e.to_string())?;
    stages.apply_scan_matcher_keys(&p.stage(StageKind::ScanMatcher).host)?;
    let host = &p.stage(StageKind::Optimizer).host;
    stages.certify = host.get::<bool>("certify", false)?;
    let fallback = host.get::<String>("fallback", String::new())?;
    if !fallback.is_empty() {
        use slam_pipeline::PluginCatalog;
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
        match registry.create(&stage, seed).map_err(|e| e.to_string())? {
            slam_core::Stage::Optimizer(o) => stages.fallback = Some((fallback, o)),
            _ => {
                return Err(format!(
                    "[optimizer] fallback: `{fallback}` is not an optimizer"
                ));
            }
        }
    }
    stages.check_compatibility().map_err(|e| {
        format!(
            "{}: {e}",
            p.files
                .first()
                .map(|f| f.display().to_string())
                .unwrap_or_default()
        )
    })?;
    Ok(stages)
}
