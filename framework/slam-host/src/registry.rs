//! The registry of plugins by stage kind and name.

use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use slam_core::rng::derive_seed_str;
use slam_core::{PluginFactory, PluginInfo, Stage, StageKind};
use slam_pipeline::{PluginCatalog, ResolvedStage};

use crate::library::{self, LibraryFactory, SearchPath};

/// Where a plugin comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PluginOrigin {
    Builtin,
    Library(PathBuf),
}

impl fmt::Display for PluginOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PluginOrigin::Builtin => f.write_str("built-in"),
            PluginOrigin::Library(p) => write!(f, "{}", p.display()),
        }
    }
}

/// A one-line error about plugins.
#[derive(Clone, Debug, PartialEq)]
pub struct HostError(pub String);

impl fmt::Display for HostError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for HostError {}

struct Entry {
    info: PluginInfo,
    factory: Arc<dyn PluginFactory>,
    origin: PluginOrigin,
}

/// Every available plugin.
#[derive(Default)]
pub struct Registry {
    entries: Vec<Entry>,
    loaded: Vec<PathBuf>,
}

impl Registry {
    /// A registry of the built-in plugins.
    pub fn with_builtins() -> Registry {
        let mut r = Registry::default();
        for f in crate::builtins::factories() {
            r.add(f, PluginOrigin::Builtin)
                .expect("built-in plugin names are unique");
        }
        r
    }

    pub fn add(
        &mut self,
        factory: Box<dyn PluginFactory>,
        origin: PluginOrigin,
    ) -> Result<(), HostError> {
        let info = factory.info();
        if let Some(e) = self
            .entries
            .iter()
            .find(|e| e.info.kind == info.kind && e.info.name == info.name)
        {
            return Err(HostError(format!(
                "{} plugin `{}` from {origin} has the same name as the one from {}",
                info.kind, info.name, e.origin
            )));
        }
        self.entries.push(Entry {
            info,
            factory: Arc::from(factory),
            origin,
        });
        Ok(())
    }

    /// Loads a plugin library (once) and registers its plugins. Returns their names.
    pub fn load_library(&mut self, path: &Path, verbose: bool) -> Result<Vec<String>, HostError> {
        let canonical = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        if self.loaded.contains(&canonical) {
            return Ok(Vec::new());
        }
        let lib = library::load(path, verbose).map_err(HostError)?;
        let infos = library::infos(path, lib).map_err(HostError)?;
        let mut names = Vec::new();
        for info in infos {
            names.push(info.name.clone());
            self.add(
                Box::new(LibraryFactory { lib, info }),
                PluginOrigin::Library(canonical.clone()),
            )?;
        }
        self.loaded.push(canonical);
        Ok(names)
    }

    /// Loads the library a pipeline stage names, found on `search`.
    pub fn load_named(
        &mut self,
        library: &str,
        search: &SearchPath,
        verbose: bool,
    ) -> Result<Vec<String>, HostError> {
        let path = search.locate(library).map_err(HostError)?;
        self.load_library(&path, verbose)
    }

    pub fn plugins(&self) -> impl Iterator<Item = (&PluginInfo, &PluginOrigin)> {
        self.entries.iter().map(|e| (&e.info, &e.origin))
    }

    pub fn origin(&self, kind: StageKind, name: &str) -> Option<&PluginOrigin> {
        self.entry(kind, name).map(|e| &e.origin)
    }

    fn entry(&self, kind: StageKind, name: &str) -> Option<&Entry> {
        self.entries
            .iter()
            .find(|e| e.info.kind == kind && e.info.name == name)
    }

    /// Builds a stage. Its seed is derived from the run seed and the stage, so stages draw
    /// independent streams and changing one stage's plugin leaves the others' draws alone.
    pub fn create(&self, stage: &ResolvedStage, run_seed: u64) -> Result<Stage, HostError> {
        let seed = derive_seed_str(run_seed, stage.kind.table());
        if slam_pipeline::is_chain(stage.kind, &stage.plugin)
            && self.origin(stage.kind, &stage.plugin) == Some(&PluginOrigin::Builtin)
        {
            return self.create_chain(stage, seed);
        }
        self.create_seeded(stage, seed)
    }

    /// A chain's steps, each built as a stage of its own (seeds as `crate::chain` says).
    fn create_chain(&self, chain: &ResolvedStage, seed: u64) -> Result<Stage, HostError> {
        let steps = slam_pipeline::chain_steps(chain, self).map_err(HostError)?;
        let mut built = Vec::with_capacity(steps.len());
        for (i, step) in steps.iter().enumerate() {
            let step_seed = match i {
                0 => seed,
                _ => derive_seed_str(seed, &format!("{}.{i}", slam_pipeline::STEPS)),
            };
            let stage = self
                .create_seeded(step, step_seed)
                .map_err(|e| HostError(format!("[scan_matcher] steps.{i}: {e}")))?;
            match stage {
                Stage::ScanMatcher(m) => built.push((step.plugin.clone(), m)),
                other => {
                    return Err(HostError(format!(
                        "[scan_matcher] steps.{i}: plugin `{}` built a {}, not a scan matcher",
                        step.plugin,
                        other.kind()
                    )));
                }
            }
        }
        let chain = crate::chain::ChainMatcher::new(built).map_err(|e| HostError(e.to_string()))?;
        Ok(Stage::ScanMatcher(Box::new(chain)))
    }

    /// The loop-closure role of a pipeline: every step built as a scan matcher stage (built in
    /// or from its library), passed through `wrap` as the pipeline's stages are, each with the
    /// seed derived from the run seed and `loop_closure.steps.N`.
    pub fn create_loop_closure(
        &self,
        lc: &slam_pipeline::ResolvedLoopClosure,
        run_seed: u64,
        wrap: &dyn Fn(Stage) -> Stage,
    ) -> Result<slam_core::loop_closure::LoopClosure, HostError> {
        use slam_core::params::Params;
        let table = slam_pipeline::LOOP_CLOSURE;
        let steps = lc.step_stages(self).map_err(HostError)?;
        let mut built = Vec::with_capacity(steps.len());
        for (i, step) in steps.iter().enumerate() {
            let seed = derive_seed_str(run_seed, &format!("{table}.{}.{i}", slam_pipeline::STEPS));
            let stage = self
                .create_seeded(step, seed)
                .map_err(|e| HostError(format!("[{table}] steps.{i}: {e}")))?;
            match wrap(stage) {
                Stage::ScanMatcher(m) => built.push((step.plugin.clone(), m)),
                other => {
                    return Err(HostError(format!(
                        "[{table}] steps.{i}: plugin `{}` built a {}, not a scan matcher",
                        step.plugin,
                        other.kind()
                    )));
                }
            }
        }
        let params = slam_core::loop_closure::LoopClosureParams::from_values(&lc.params)
            .map_err(|e| HostError(format!("[{table}] {e}")))?;
        slam_core::loop_closure::LoopClosure::new(params, built)
            .map_err(|e| HostError(format!("[{table}] {e}")))
    }

    fn create_seeded(&self, stage: &ResolvedStage, seed: u64) -> Result<Stage, HostError> {
        let e = self.entry(stage.kind, &stage.plugin).ok_or_else(|| {
            HostError(format!("unknown {} plugin `{}`", stage.kind, stage.plugin))
        })?;
        let label = format!("{} plugin `{}`", stage.kind, stage.plugin);
        match catch_unwind(AssertUnwindSafe(|| e.factory.create(&stage.params, seed))) {
            Ok(Ok(s)) => Ok(s),
            Ok(Err(err)) => Err(HostError(format!("{label}: {err}"))),
            Err(p) => Err(HostError(format!(
                "{label} panicked while being built: {}",
                slam_core::error::panic_message(&*p)
            ))),
        }
    }
}

impl fmt::Debug for Registry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list()
            .entries(
                self.entries
                    .iter()
                    .map(|e| (e.info.kind, &e.info.name, &e.origin)),
            )
            .finish()
    }
}

impl PluginCatalog for Registry {
    fn find(&self, kind: StageKind, name: &str) -> Option<PluginInfo> {
        self.entry(kind, name).map(|e| e.info.clone())
    }

    fn names(&self, kind: StageKind) -> Vec<String> {
        self.entries
            .iter()
            .filter(|e| e.info.kind == kind)
            .map(|e| e.info.name.clone())
            .collect()
    }
}

/// Reads a pipeline file, applies `--set` overrides, loads the plugin libraries it names
/// (found on `search`) and validates it against the plugins' parameter specs.
pub fn load_pipeline(
    path: &Path,
    overrides: &[String],
    search: &SearchPath,
    verbose: bool,
) -> Result<(slam_pipeline::ResolvedPipeline, Registry), HostError> {
    let mut doc = slam_pipeline::PipelineDoc::load(path).map_err(|e| HostError(e.to_string()))?;
    for o in overrides {
        doc.apply_override(o).map_err(HostError)?;
    }
    let mut registry = Registry::with_builtins();
    for table in doc.stages.values().chain(&doc.loop_closure) {
        // The stage's library and its chain steps' (`steps.N.library`).
        for lib in table.libraries() {
            // Not a string: resolving reports it.
            let Some(name) = lib.value.as_str() else {
                continue;
            };
            registry
                .load_named(name, search, verbose)
                .map_err(|e| HostError(format!("{}: {e}", lib.origin)))?;
        }
    }
    let resolved = slam_pipeline::resolve(&doc, &registry).map_err(|e| HostError(e.to_string()))?;
    Ok((resolved, registry))
}

impl Registry {
    /// Builds every stage of a resolved pipeline, in [`StageKind::ALL`] order.
    pub fn build(
        &self,
        pipeline: &slam_pipeline::ResolvedPipeline,
        run_seed: u64,
    ) -> Result<Vec<Stage>, HostError> {
        pipeline
            .stages
            .iter()
            .map(|s| self.create(s, run_seed))
            .collect()
    }
}
