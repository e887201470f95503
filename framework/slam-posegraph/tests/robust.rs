//! Robust back ends on the published graphs with seeded wrong loop closures (issue 27): GNC-TLS
//! from the odometry start recovers the clean optimum, least squares does not, and the
//! certificate of GNC's inlier subgraph holds.

use slam_core::datasets::require_dataset;
use slam_core::stages::{Optimizer, PoseGraph, RobustKernel};
use slam_posegraph::certificate::CertificateOptions;
use slam_posegraph::io::read_graph;
use slam_posegraph::robust::{
    Kernel, Kernels, inject_outliers, loop_closures, outlier_precision_recall, rms_position_error,
};
use slam_posegraph::solve::{Init, Objective, Outcome, solve, solve_robust};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment};

fn optimizer() -> SparsePoseAdjustment {
    SparsePoseAdjustment::new(SpaSettings {
        rotation_error: RotationError::Chordal,
        max_iterations: 500,
        function_tolerance: 1e-12,
        parameter_tolerance: 0.0,
        ..SpaSettings::default()
    })
}

/// The graph's least-squares optimum without kernels (SE-Sync's objective, from the chordal
/// initialisation): what the robust back ends are scored against.
fn clean_optimum(graph: &PoseGraph, has_vertices: bool) -> Outcome {
    solve(
        graph,
        has_vertices,
        Init::Chordal,
        Objective::SeSync,
        &mut optimizer(),
        None,
    )
    .unwrap()
}

struct Run {
    clean: Outcome,
    robust: Outcome,
    added: Vec<bool>,
}

fn run(relative: &str, fraction: f64, seed: u64, kernel: Kernel) -> Run {
    let file = read_graph(&require_dataset(relative)).unwrap();
    let clean = clean_optimum(&file.graph, file.has_vertices);
    let (graph, added) = inject_outliers(&file.graph, fraction, seed).unwrap();
    let robust = solve_robust(
        &graph,
        file.has_vertices,
        Init::Odometry,
        Objective::SeSync,
        &mut optimizer(),
        Some(&CertificateOptions::default()),
        &Kernels::loop_closures(kernel),
        &loop_closures(&graph.edges),
    )
    .unwrap();
    Run {
        clean,
        robust,
        added,
    }
}

#[test]
fn the_injector_is_seeded_and_adds_loop_closures_only() {
    let file = read_graph(&require_dataset("posegraphs/se-sync/CSAIL.g2o")).unwrap();
    let (a, added) = inject_outliers(&file.graph, 0.05, 1).unwrap();
    let (b, _) = inject_outliers(&file.graph, 0.05, 1).unwrap();
    let (c, _) = inject_outliers(&file.graph, 0.05, 2).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    // 5 % of CSAIL's 1172 edges, as in the issue.
    assert_eq!(added.iter().filter(|x| **x).count(), 59);
    assert_eq!(a.edges.len(), file.graph.edges.len() + 59);
    for e in &a.edges[file.graph.edges.len()..] {
        assert!(e.from.abs_diff(e.to) > 1 && e.robust == RobustKernel::None);
    }
    assert!(inject_outliers(&file.graph, 1.5, 1).is_err());
    assert!(inject_outliers(&file.graph, f64::NAN, 1).is_err());
}

/// CSAIL with 5 % wrong closures (59): least squares is metres off, GNC-TLS from odometry is
/// within 0.3 m RMS of the clean optimum, rejects the wrong closures, and its inlier subgraph
/// is certified.
#[test]
fn gnc_recovers_csail_with_five_percent_wrong_closures() {
    let ls = run("posegraphs/se-sync/CSAIL.g2o", 0.05, 1, Kernel::None);
    let ls_rms = rms_position_error(&ls.robust.poses, &ls.clean.poses);
    assert!(ls_rms > 1.0, "least squares RMS {ls_rms}");
    let r = run("posegraphs/se-sync/CSAIL.g2o", 0.05, 1, Kernel::Gnc(3.368));
    let rms = rms_position_error(&r.robust.poses, &r.clean.poses);
    assert!(rms <= 0.3, "GNC RMS {rms} m (least squares {ls_rms} m)");
    let g = r.robust.gnc.as_ref().unwrap();
    let rejected: Vec<bool> = g.inliers.iter().map(|k| !k).collect();
    let (precision, recall) = outlier_precision_recall(&rejected, &r.added);
    assert!(recall >= 0.95 && precision >= 0.9, "{precision} {recall}");
    let c = r.robust.certificate.unwrap();
    assert!(c.certified, "{c:?} {:?}", c.reason());
}

/// intel with 5 % wrong closures (126): GNC-TLS within 0.3 m RMS.
#[test]
fn gnc_recovers_intel_with_five_percent_wrong_closures() {
    let r = run("posegraphs/se-sync/intel.g2o", 0.05, 1, Kernel::Gnc(3.368));
    assert_eq!(r.added.iter().filter(|x| **x).count(), 126);
    let rms = rms_position_error(&r.robust.poses, &r.clean.poses);
    let g = r.robust.gnc.as_ref().unwrap();
    let rejected: Vec<bool> = g.inliers.iter().map(|k| !k).collect();
    let (precision, recall) = outlier_precision_recall(&rejected, &r.added);
    assert!(recall >= 0.95 && precision >= 0.9, "{precision} {recall}");
    assert!(rms <= 0.3, "GNC RMS {rms} m");
}

/// The optimizer plugin's `loop_closure_kernel` runs the same GNC on the edges that carry a
/// kernel, and Cauchy IRLS runs through the contract's `RobustKernel::Cauchy`.
#[test]
fn the_optimizer_applies_its_loop_closure_kernel_to_kernel_edges() {
    let file = read_graph(&require_dataset("posegraphs/se-sync/CSAIL.g2o")).unwrap();
    let (mut graph, added) = inject_outliers(&file.graph, 0.05, 1).unwrap();
    let candidates = loop_closures(&graph.edges);
    let odometry: Vec<_> = graph
        .edges
        .iter()
        .zip(&candidates)
        .filter(|(_, c)| !**c)
        .map(|(e, _)| *e)
        .collect();
    graph.poses =
        slam_posegraph::init::odometry(graph.poses.len(), &odometry, 0, graph.poses[0]).unwrap();
    let mut iso = slam_posegraph::sesync::isotropic_graph(&graph);
    for (e, &c) in iso.edges.iter_mut().zip(&candidates) {
        if c {
            e.robust = RobustKernel::Huber(1.0);
        }
    }
    let clean = clean_optimum(&file.graph, false);
    let mut gnc = SparsePoseAdjustment::new(SpaSettings {
        loop_closure_kernel: Kernel::Gnc(3.368),
        ..optimizer().settings().clone()
    });
    let r = gnc.optimize(&iso.view()).unwrap();
    let rms = rms_position_error(&r.poses, &clean.poses);
    assert!(rms <= 0.3, "plugin GNC RMS {rms} m");
    assert!(added.iter().any(|x| *x));
    // Cauchy IRLS lowers the Cauchy cost from the same start.
    let mut cauchy = SparsePoseAdjustment::new(SpaSettings {
        loop_closure_kernel: Kernel::Cauchy(1.0),
        ..optimizer().settings().clone()
    });
    let before = {
        let mut g = iso.clone();
        for (e, &c) in g.edges.iter_mut().zip(&candidates) {
            if c {
                e.robust = RobustKernel::Cauchy(1.0);
            }
        }
        g
    };
    let rc = cauchy.optimize(&iso.view()).unwrap();
    let cost = |p: &[slam_core::Pose2]| {
        slam_posegraph::spa::spa_cost(p, &before.edges, RotationError::Chordal).unwrap()
    };
    assert!(
        cost(&rc.poses) < cost(&iso.poses),
        "{} vs {}",
        cost(&rc.poses),
        cost(&iso.poses)
    );
}

/// Geman–McClure IRLS (`gm:1`) on the loop closures, from odometry, with 5 % wrong closures:
/// least squares is metres off the clean optimum, GM is within 0.1 m (measured 0.013 m on
/// CSAIL and intel) and leaves almost every injected closure with a weight below 0.1.
#[test]
fn geman_mcclure_down_weights_wrong_closures() {
    for (graph, bound) in [
        ("posegraphs/se-sync/CSAIL.g2o", 0.1),
        ("posegraphs/se-sync/intel.g2o", 0.1),
    ] {
        let r = run(graph, 0.05, 1, Kernel::GemanMcClure(1.0));
        let rms = rms_position_error(&r.robust.poses, &r.clean.poses);
        assert!(rms <= bound, "{graph}: GM RMS {rms} m");
        // An M-estimator's objective is robust: no least-squares certificate.
        assert!(r.robust.certificate.is_none());
        let file = read_graph(&require_dataset(graph)).unwrap();
        let (g, _) = inject_outliers(&file.graph, 0.05, 1).unwrap();
        let iso = slam_posegraph::sesync::isotropic_graph(&g);
        let low = iso
            .edges
            .iter()
            .zip(&r.added)
            .filter(|(_, a)| **a)
            .filter(|(e, _)| {
                let s = slam_core::pose_graph::whitened_sq(
                    &slam_core::pose_graph::edge_error(&r.robust.poses, e).unwrap(),
                    &e.information,
                );
                slam_core::pose_graph::robust_weight(&RobustKernel::GemanMcClure(1.0), s) < 0.1
            })
            .count();
        let added = r.added.iter().filter(|a| **a).count();
        assert!(
            low as f64 >= 0.95 * added as f64,
            "{graph}: {low} of {added}"
        );
        // The per-class report: the odometry untouched, the closures down-weighted.
        let [odo, lc] = [&r.robust.classes[0], &r.robust.classes[1]];
        assert_eq!(odo.down_weighted, 0);
        assert!(lc.down_weighted >= added, "{lc:?}");
    }
}

/// GNC with the Geman–McClure surrogate (Yang et al. 2020's GNC-GM) on CSAIL with 5 % wrong
/// closures: the inlier subgraph is the clean one, certified.
#[test]
fn gnc_geman_mcclure_recovers_csail_with_five_percent_wrong_closures() {
    let r = run(
        "posegraphs/se-sync/CSAIL.g2o",
        0.05,
        1,
        Kernel::GncGm(3.368),
    );
    let rms = rms_position_error(&r.robust.poses, &r.clean.poses);
    assert!(rms <= 0.3, "GNC-GM RMS {rms} m");
    let g = r.robust.gnc.as_ref().unwrap();
    let rejected: Vec<bool> = g.inliers.iter().map(|k| !k).collect();
    let (precision, recall) = outlier_precision_recall(&rejected, &r.added);
    assert!(recall >= 0.95 && precision >= 0.9, "{precision} {recall}");
    assert!(r.robust.certificate.unwrap().certified);
}

/// Kernels per edge class act on their class only: a kernel on the odometry alone leaves the
/// wrong closures in least squares (metres off), one on the closures with another on the
/// odometry is as good as the closures' alone, and the report counts each class's edges.
#[test]
fn kernels_per_class_act_on_their_class() {
    let file = read_graph(&require_dataset("posegraphs/se-sync/CSAIL.g2o")).unwrap();
    let (graph, _) = inject_outliers(&file.graph, 0.05, 1).unwrap();
    let clean = clean_optimum(&file.graph, false);
    let lc = loop_closures(&graph.edges);
    let go = |kernels: Kernels| {
        let out = solve_robust(
            &graph,
            true,
            Init::Odometry,
            Objective::SeSync,
            &mut optimizer(),
            None,
            &kernels,
            &lc,
        )
        .unwrap();
        (rms_position_error(&out.poses, &clean.poses), out)
    };
    let (odo_only, out) = go(Kernels {
        odometry: Kernel::Cauchy(1.0),
        loop_closure: Kernel::None,
    });
    assert!(odo_only > 1.0, "odometry kernel only: {odo_only} m");
    let closures = lc.iter().filter(|c| **c).count();
    assert_eq!(out.classes[0].edges, graph.edges.len() - closures);
    assert_eq!(out.classes[1].edges, closures);
    assert_eq!(out.classes[1].down_weighted, 0);
    let (both, out) = go(Kernels {
        odometry: Kernel::Huber(3.0),
        loop_closure: Kernel::GemanMcClure(1.0),
    });
    let (alone, _) = go(Kernels::loop_closures(Kernel::GemanMcClure(1.0)));
    assert!(both <= 0.1 && alone <= 0.1, "{both} {alone}");
    assert_eq!(out.classes[0].kernel, Kernel::Huber(3.0));
    assert!(out.classes[1].down_weighted >= 59, "{:?}", out.classes[1]);
}
