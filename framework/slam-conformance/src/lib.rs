/*!
Conformance checks for stage plugins.

A plugin author runs these against a plugin — built in, or loaded from its library — to learn
whether it keeps the contracts of its stage kind. The stage-level checks of every kind (it
builds from its defaults, gives the same answer for the same input, turns bad input into errors
rather than panics, and does its job) live in `slam-conformance-core`, which a plugin crate's
own tests can use without building the host; this crate adds the pipeline-level checks: the
stage replaces its own in the reference pipeline ([`REFERENCE_PIPELINE`], the repository's
`pipelines/tinyslam.toml`) on a simulated world with bounded error, and 1 and 2 worker threads
give the same trajectory.

Every check is a real measurement on simulated data with ground truth; a check fails with a
sentence saying what was measured. `slam conformance LIBRARY` prints the same report.
*/

mod pipeline;
mod report;
mod world;

pub use pipeline::{
    PipelineOutcome, REFERENCE_PIPELINE, REFERENCE_PIPELINE_TOML, reference_pipeline,
    run_substituted,
};
pub use report::{Check, ConformanceReport, Outcome};
pub use slam_conformance_core as core;

use slam_core::StageKind;
use slam_host::Registry;

/// Runs every check that applies to plugin `name` of stage `kind` in `registry`.
pub fn check_plugin(registry: &Registry, kind: StageKind, name: &str) -> ConformanceReport {
    // Named if the process dies of a signal during the checks (slam-engine's crash report).
    let _in = slam_engine::crash::InPlugin::enter(&format!("{kind} plugin `{name}`"));
    let plugins = report::RegistryPlugins(registry);
    let mut report = slam_conformance_core::check_plugin(&plugins, kind, name);
    if report.checks.first().map(|c| c.outcome) != Some(Outcome::Passed) {
        return report;
    }
    // An optimizer is exercised by graphs, not by the reference pipeline (whose map store
    // submits none).
    if kind != StageKind::Optimizer {
        report.checks.extend(pipeline::checks(registry, kind, name));
    }
    report
}

/// Checks every plugin of `registry` that `select` accepts, in registry order.
pub fn check_all(
    registry: &Registry,
    select: impl Fn(StageKind, &str) -> bool,
) -> Vec<ConformanceReport> {
    let subjects: Vec<(StageKind, String)> = registry
        .plugins()
        .filter(|(i, _)| select(i.kind, &i.name))
        .map(|(i, _)| (i.kind, i.name.clone()))
        .collect();
    subjects
        .iter()
        .map(|(k, n)| check_plugin(registry, *k, n))
        .collect()
}
