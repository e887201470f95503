//! From a pipeline file to constructed stages.

use slam_engine::Stages;
use slam_host::{Registry, SearchPath, load_pipeline};
use slam_pipeline::ResolvedPipeline;

use crate::PipelineArgs;

/// Reads, overrides and validates a pipeline, loading the plugin libraries it names.
pub fn resolve_pipeline(
    args: &PipelineArgs,
    verbose: bool,
) -> Result<(ResolvedPipeline, Registry), String> {
    let search = SearchPath::standard(&args.plugin_dirs);
    load_pipeline(&args.pipeline, &args.overrides, &search, verbose).map_err(|e| e.to_string())
}

/// Builds the six stages ([`slam_host::build_stages`]: host keys applied) and checks that they
/// fit together, naming the pipeline file when they do not.
pub fn build_stages(
    p: &ResolvedPipeline,
    registry: &Registry,
    seed: u64,
) -> Result<Stages, String> {
    let stages = slam_host::build_stages(p, registry, seed)?;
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
