//! The optimizer stage's turn: every pose graph the map store hands out is optimised, its
//! result certified (and replaced by the fallback's) when the pipeline asks, and applied.

use std::time::Instant;

use slam_core::{Pose2, StageKind};
use slam_posegraph::certificate::{Certificate, CertificateOptions, certify};
use slam_posegraph::sesync::chordal_weights;

use crate::guard::{EngineError, guarded, timed};
use crate::output::{FallbackOutcome, OptimizationCertificate, RunOutput};
use crate::stages::Stages;

fn certificate_of(
    poses: &[Pose2],
    edges: &[slam_core::stages::GraphEdge],
    label: &str,
) -> Result<Certificate, EngineError> {
    certify(
        poses,
        &chordal_weights(edges),
        &CertificateOptions::default(),
    )
    .map_err(|e| EngineError::new(format!("{label}: certificate: {e}")))
}

/// Optimises every pose graph the store hands out now: one per hypothesis at most (a store
/// whose hypotheses carry graphs hands them out one after the other; each report is applied
/// before the next graph is asked for).
pub(crate) fn optimize_if_requested<'l>(
    stages: &mut Stages,
    label: &dyn Fn(StageKind) -> &'l str,
    out: &mut RunOutput,
) -> Result<(), EngineError> {
    let store = &stages.map_store;
    let most = guarded(label(StageKind::MapStore), || Ok(store.hypotheses()))?.max(1);
    for _ in 0..most {
        if !optimize_one(stages, label, out)? {
            break;
        }
    }
    Ok(())
}

/// Optimises the store's next pose graph, if it hands one out; whether it did.
fn optimize_one<'l>(
    stages: &mut Stages,
    label: &dyn Fn(StageKind) -> &'l str,
    out: &mut RunOutput,
) -> Result<bool, EngineError> {
    let store = &mut stages.map_store;
    let Some(graph) = timed(&mut out.timings.map_store, || {
        guarded(label(StageKind::MapStore), || Ok(store.pose_graph()))
    })?
    else {
        return Ok(false);
    };
    let optimizer = &mut stages.optimizer;
    let mut report = timed(&mut out.timings.optimizer, || {
        guarded(label(StageKind::Optimizer), || {
            optimizer.optimize(&graph.view())
        })
    })?;
    if report.poses.len() != graph.poses.len() {
        return Err(EngineError::of_plugin(format!(
            "{} returned {} poses for a graph of {}",
            label(StageKind::Optimizer),
            report.poses.len(),
            graph.poses.len()
        )));
    }
    if (stages.certify || stages.fallback.is_some()) && !graph.poses.is_empty() {
        let t = Instant::now();
        let opt_label = label(StageKind::Optimizer);
        let local = certificate_of(&report.poses, &graph.edges, opt_label)?;
        let certify_seconds = t.elapsed().as_secs_f64();
        let mut fallback = None;
        if let Some((name, alt)) = stages.fallback.as_mut().filter(|_| !local.certified) {
            let t = Instant::now();
            let alt_label = format!("optimizer plugin `{name}` (fallback)");
            let tried = timed(&mut out.timings.optimizer, || {
                guarded(&alt_label, || alt.optimize(&graph.view()))
            });
            let (certificate, alt_report) = match tried {
                Ok(r) if r.poses.len() == graph.poses.len() => (
                    Ok(certificate_of(&r.poses, &graph.edges, &alt_label)?),
                    Some(r),
                ),
                Ok(r) => (
                    Err(format!(
                        "returned {} poses for a graph of {}",
                        r.poses.len(),
                        graph.poses.len()
                    )),
                    None,
                ),
                Err(e) => (Err(e.to_string()), None),
            };
            let used =
                matches!(&certificate, Ok(c) if c.certified || c.objective < local.objective);
            if let (true, Some(r)) = (used, alt_report) {
                report = r;
            }
            fallback = Some(FallbackOutcome {
                plugin: name.clone(),
                used,
                certificate,
                seconds: t.elapsed().as_secs_f64(),
            });
        }
        out.certificates.push(OptimizationCertificate {
            optimization: out.optimizations.len(),
            nodes: graph.poses.len(),
            edges: graph.edges.len(),
            local,
            certify_seconds,
            fallback,
        });
    }
    let store = &mut stages.map_store;
    timed(&mut out.timings.map_store, || {
        guarded(label(StageKind::MapStore), || {
            store.apply_optimization(&report)
        })
    })?;
    out.optimizations.push(report);
    Ok(true)
}
