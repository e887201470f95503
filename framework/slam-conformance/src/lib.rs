/*!
Conformance checks for stage plugins.

A plugin author runs these against a plugin — built in, or loaded from its library — to learn
whether it keeps the contracts of its stage kind: it builds from its defaults, gives the same
answer for the same input, turns bad input into errors rather than panics, and does its job
(a scan matcher corrects a perturbed guess, an optimizer lowers a graph's cost and recovers a
loop, any stage runs inside a reference pipeline on a simulated world with bounded error).

Every check is a real measurement on simulated data with ground truth; a check fails with a
sentence saying what was measured. `slam conformance LIBRARY` prints the same report.
*/

mod matcher;
mod optimizer;
mod pipeline;
mod report;
mod world;

pub use pipeline::{PipelineOutcome, reference_pipeline, run_substituted};
pub use report::{Check, ConformanceReport, Outcome};

use slam_core::StageKind;
use slam_host::Registry;

/// Runs every check that applies to plugin `name` of stage `kind` in `registry`.
pub fn check_plugin(registry: &Registry, kind: StageKind, name: &str) -> ConformanceReport {
    // Named if the process dies of a signal during the checks (slam-engine's crash report).
    let _in = slam_engine::crash::InPlugin::enter(&format!("{kind} plugin `{name}`"));
    let mut report = ConformanceReport::new(kind, name, registry);
    let built = report::builds(registry, kind, name);
    let ok = built.outcome == Outcome::Passed;
    report.checks.push(built);
    if !ok {
        return report;
    }
    match kind {
        StageKind::ScanMatcher => report.checks.extend(matcher::checks(registry, name)),
        StageKind::Optimizer => report.checks.extend(optimizer::checks(registry, name)),
        _ => {}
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
