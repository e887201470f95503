use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};

use serde::Serialize;
use slam_core::params::ParamValues;
use slam_core::{Stage, StageKind};
use slam_host::Registry;
use slam_pipeline::ResolvedStage;

/// How a check ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Passed,
    Failed,
    /// The check does not apply (e.g. no built-in cell model provides the layers a matcher
    /// reads); the detail says why.
    Skipped,
}

/// One check: what was tested, how it ended, and the measurement behind it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub outcome: Outcome,
    pub detail: String,
}

impl Check {
    pub fn pass(name: &'static str, detail: impl Into<String>) -> Check {
        Check {
            name,
            outcome: Outcome::Passed,
            detail: detail.into(),
        }
    }

    pub fn fail(name: &'static str, detail: impl Into<String>) -> Check {
        Check {
            name,
            outcome: Outcome::Failed,
            detail: detail.into(),
        }
    }

    pub fn skip(name: &'static str, detail: impl Into<String>) -> Check {
        Check {
            name,
            outcome: Outcome::Skipped,
            detail: detail.into(),
        }
    }

    /// Passes when `ok`, with the same detail either way.
    pub fn expect(name: &'static str, ok: bool, detail: impl Into<String>) -> Check {
        if ok {
            Check::pass(name, detail)
        } else {
            Check::fail(name, detail)
        }
    }
}

/// The checks of one plugin.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConformanceReport {
    pub kind: String,
    pub plugin: String,
    /// Where the plugin came from (built in, or the library's path).
    pub origin: String,
    pub checks: Vec<Check>,
}

impl ConformanceReport {
    pub(crate) fn new(kind: StageKind, name: &str, registry: &Registry) -> Self {
        ConformanceReport {
            kind: kind.to_string(),
            plugin: name.to_owned(),
            origin: registry
                .origin(kind, name)
                .map_or_else(|| "unknown".to_owned(), |o| o.to_string()),
            checks: Vec::new(),
        }
    }

    /// No check failed.
    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.outcome != Outcome::Failed)
    }

    pub fn failed_checks(&self) -> impl Iterator<Item = &Check> {
        self.checks.iter().filter(|c| c.outcome == Outcome::Failed)
    }
}

impl fmt::Display for ConformanceReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} plugin `{}` ({}): {}",
            self.kind,
            self.plugin,
            self.origin,
            if self.passed() { "conforms" } else { "FAILS" }
        )?;
        for c in &self.checks {
            let mark = match c.outcome {
                Outcome::Passed => "ok  ",
                Outcome::Failed => "FAIL",
                Outcome::Skipped => "skip",
            };
            writeln!(f, "  {mark} {:<28} {}", c.name, c.detail)?;
        }
        Ok(())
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

/// Runs `f`, turning a panic into an error message (the plugin's own boundary should already
/// have turned it into an error; a panic reaching here is itself a finding).
pub(crate) fn no_panic<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    catch_unwind(AssertUnwindSafe(f))
        .map_err(|p| format!("panicked: {}", slam_core::error::panic_message(&*p)))
}

pub(crate) fn builds(registry: &Registry, kind: StageKind, name: &str) -> Check {
    match create(registry, kind, name, 1) {
        Ok(s) if s.kind() == kind => Check::pass("builds from its defaults", "built with seed 1"),
        Ok(s) => Check::fail(
            "builds from its defaults",
            format!("declared as a {kind} but built a {}", s.kind()),
        ),
        Err(e) => Check::fail("builds from its defaults", e),
    }
}
