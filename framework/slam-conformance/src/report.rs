use slam_core::params::ParamValues;
use slam_core::{Stage, StageKind};
use slam_host::Registry;
use slam_pipeline::ResolvedStage;

pub use slam_conformance_core::{Check, ConformanceReport, Outcome, no_panic};

/// The registry as the stage-level checks see it.
pub(crate) struct RegistryPlugins<'a>(pub &'a Registry);

impl slam_conformance_core::Plugins for RegistryPlugins<'_> {
    fn create(&self, kind: StageKind, name: &str, seed: u64) -> Result<Stage, String> {
        create(self.0, kind, name, seed)
    }

    fn names(&self, kind: StageKind) -> Vec<String> {
        use slam_pipeline::PluginCatalog;
        self.0.names(kind)
    }

    fn origin(&self, kind: StageKind, name: &str) -> String {
        self.0
            .origin(kind, name)
            .map_or_else(|| "unknown".to_owned(), |o| o.to_string())
    }
}

/// The stage description of plugin `name` with its default parameters.
pub(crate) fn default_stage(
    registry: &Registry,
    kind: StageKind,
    name: &str,
) -> Result<ResolvedStage, String> {
    use slam_pipeline::PluginCatalog;
    let info = registry
        .find(kind, name)
        .ok_or_else(|| format!("no {kind} plugin `{name}` is registered"))?;
    Ok(ResolvedStage {
        kind,
        plugin: name.to_owned(),
        library: None,
        params: ParamValues::defaults(&info.params),
        info,
        host: ParamValues::defaults(&slam_pipeline::host_keys(kind)),
    })
}

/// Builds plugin `name` with its defaults and the given run seed.
pub(crate) fn create(
    registry: &Registry,
    kind: StageKind,
    name: &str,
    seed: u64,
) -> Result<Stage, String> {
    let stage = default_stage(registry, kind, name)?;
    registry.create(&stage, seed).map_err(|e| e.to_string())
}
