//! The `sdp_relaxation` optimizer against the certified local solve: constructed graphs with a
//! known optimum, a ring where the local solve from a poor start is stuck and not certified, a
//! prefix of the intel benchmark graph, parameter and graph errors, determinism.

use optimizer_sdp::{SdpParams, SdpRelaxation, SdpSettings};
use slam_core::datasets::require_dataset;
use slam_core::params::{ParamValue, ParamValues, Params};
use slam_core::stages::{Optimizer, PoseGraph};
use slam_core::{Pose2, Stage};
use slam_posegraph::certificate::{CertificateOptions, certify};
use slam_posegraph::io::{prefix, read_graph};
use slam_posegraph::sesync::{isotropic_graph, objective};
use slam_posegraph::solve::{Init, Objective, Outcome, solve};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment};

fn local_optimizer() -> SparsePoseAdjustment {
    SparsePoseAdjustment::new(SpaSettings {
        rotation_error: RotationError::Chordal,
        max_iterations: 500,
        function_tolerance: 1e-12,
        parameter_tolerance: 0.0,
        ..SpaSettings::default()
    })
}

/// The staircase behind the optimizer contract.
struct StaircaseOptimizer(slam_posegraph::staircase::StaircaseSettings);

impl Optimizer for StaircaseOptimizer {
    fn optimize(
        &mut self,
        graph: &slam_core::stages::PoseGraphView<'_>,
    ) -> slam_core::Result<slam_core::stages::OptimizeReport> {
        Ok(slam_posegraph::staircase::staircase(graph, &self.0)?.report)
    }
}

fn sdp() -> SdpRelaxation {
    SdpRelaxation::new(SdpSettings::default())
}

fn run(graph: &PoseGraph, init: Init, optimizer: &mut dyn Optimizer) -> Outcome {
    solve(
        graph,
        true,
        init,
        Objective::SeSync,
        optimizer,
        Some(&CertificateOptions::default()),
    )
    .unwrap()
}

/// A ring with chords and noisy headings, and a start wound once more than its measurements.
fn ring(n: usize, chord: usize) -> (PoseGraph, Vec<Pose2>) {
    slam_posegraph::synthetic::winding_ring(n, chord, true)
}

#[test]
fn reaches_the_certified_optimum_of_the_local_solve_on_constructed_graphs() {
    for (n, chord) in [(8, 0), (12, 3), (30, 4)] {
        let (graph, _) = ring(n, chord);
        let local = run(&graph, Init::Chordal, &mut local_optimizer());
        assert!(local.certificate.unwrap().certified, "{n}: local solve");
        let relaxed = run(&graph, Init::Odometry, &mut sdp());
        let c = relaxed.certificate.unwrap();
        assert!(c.certified, "{n}: {c:?}");
        let rel = (relaxed.f - local.f).abs() / local.f;
        assert!(rel < 1e-6, "{n}: F {} vs {} ({rel:e})", relaxed.f, local.f);
        // The anchor keeps its pose.
        assert_eq!(relaxed.poses[0], graph.poses[0]);
    }
}

#[test]
fn the_rounding_alone_is_the_optimum_when_the_relaxation_is_tight() {
    let (graph, _) = ring(12, 3);
    let local = run(&graph, Init::Chordal, &mut local_optimizer());
    let iso = isotropic_graph(&graph);
    let out = sdp().relax(&iso.view()).unwrap();
    assert!(out.solved, "{}", out.status);
    assert_eq!(out.cone_order, 3 * 12 - 1);
    let f = objective(&out.poses, &graph.edges).unwrap();
    assert!(
        (f - local.f).abs() <= 1e-5 * local.f,
        "rounded F {f} vs {}",
        local.f
    );
    // Exactness: the relaxation's value is F* (to the interior-point solve's accuracy; its
    // multipliers are feasible only to that accuracy, so the value is no rigorous bound).
    assert!(
        (out.relaxation_bound - local.f).abs() <= 1e-3 * local.f,
        "{} vs {}",
        out.relaxation_bound,
        local.f
    );
}

#[test]
fn recovers_the_global_optimum_where_the_local_solve_from_a_poor_start_is_stuck() {
    let (graph, wound) = ring(8, 0);
    // The local solve from one extra winding of the headings: a worse stationary point.
    let mut problem = isotropic_graph(&graph);
    problem.poses = wound;
    let stuck = local_optimizer().optimize(&problem.view()).unwrap();
    let f_stuck = objective(&stuck.poses, &graph.edges).unwrap();
    let c_stuck = certify(&stuck.poses, &graph.edges, &CertificateOptions::default()).unwrap();
    assert!(!c_stuck.certified && !c_stuck.psd, "{c_stuck:?}");
    // The relaxation needs no start: from the same wound poses it finds the global optimum.
    let mut sdp = sdp();
    let r = sdp.optimize(&problem.view()).unwrap();
    let f = objective(&r.poses, &graph.edges).unwrap();
    let c = certify(&r.poses, &graph.edges, &CertificateOptions::default()).unwrap();
    assert!(c.certified, "{c:?}");
    let global = run(&graph, Init::Chordal, &mut local_optimizer());
    assert!(global.certificate.unwrap().certified);
    assert!(
        (f - global.f).abs() <= 1e-6 * global.f,
        "{f} vs {}",
        global.f
    );
    assert!(f_stuck > f + 1.0, "stuck {f_stuck} vs global {f}");
    // The Riemannian staircase from the same wound poses agrees with the relaxation.
    let st = slam_posegraph::staircase::staircase(
        &problem.view(),
        &slam_posegraph::staircase::StaircaseSettings::default(),
    )
    .unwrap();
    let f_st = objective(&st.report.poses, &graph.edges).unwrap();
    assert!(
        st.certificate.certified && st.rank > 2,
        "{:?}",
        st.certificate
    );
    assert!(
        (f_st - f).abs() <= 1e-6 * f,
        "staircase {f_st} vs relaxation {f}"
    );
}

#[test]
fn reaches_the_optimum_on_a_prefix_of_intel() {
    let file = read_graph(&require_dataset("posegraphs/se-sync/intel.g2o")).unwrap();
    // The first 300 nodes hold 25 loop closures.
    let graph = prefix(&file.graph, 300);
    assert_eq!(graph.edges.len(), 324);
    let local = run(&graph, Init::Chordal, &mut local_optimizer());
    let relaxed = run(&graph, Init::Odometry, &mut sdp());
    assert!(relaxed.certificate.unwrap().certified);
    // SE-Sync's staircase (rank 5, trust region) from the odometry start agrees.
    let mut lifted = StaircaseOptimizer(slam_posegraph::staircase::StaircaseSettings {
        start: slam_posegraph::staircase::StartMode::Lifted,
        ..Default::default()
    });
    let st = run(&graph, Init::Odometry, &mut lifted);
    assert!(st.certificate.unwrap().certified);
    assert!(
        (st.f - relaxed.f).abs() <= 1e-6 * relaxed.f,
        "staircase {} vs relaxation {}",
        st.f,
        relaxed.f
    );
    assert!(
        (relaxed.f - local.f).abs() <= 1e-6 * local.f,
        "{} vs {}",
        relaxed.f,
        local.f
    );
}

#[test]
fn refuses_graphs_above_max_nodes_and_bad_graphs_with_one_line_errors() {
    let (graph, _) = ring(12, 3);
    let mut small = SdpRelaxation::new(SdpSettings {
        max_nodes: 10,
        ..SdpSettings::default()
    });
    let e = small.optimize(&graph.view()).unwrap_err().to_string();
    assert!(
        e.starts_with("sdp_relaxation: the graph has 12 nodes, above max_nodes = 10")
            && !e.contains('\n'),
        "{e}"
    );
    let mut two_fixed = graph.clone();
    two_fixed.fixed[5] = true;
    let e = sdp().optimize(&two_fixed.view()).unwrap_err().to_string();
    assert!(e.contains("2 nodes are fixed"), "{e}");
    let mut split = graph.clone();
    split.edges.retain(|e| e.from < 6 && e.to < 6);
    let e = sdp().optimize(&split.view()).unwrap_err().to_string();
    assert!(e.contains("is not connected to node 0"), "{e}");
    let mut bad = graph.clone();
    bad.edges[0].to = 99;
    let e = sdp().optimize(&bad.view()).unwrap_err().to_string();
    assert!(
        e.starts_with("sdp_relaxation: ") && e.contains("out of range"),
        "{e}"
    );
}

#[test]
fn parameters_are_validated_and_documented() {
    let specs = SdpParams::specs();
    let names: Vec<&str> = specs.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "max_nodes",
            "max_iterations",
            "tolerance",
            "refine_iterations"
        ]
    );
    assert!(specs.iter().all(|s| !s.doc.trim().is_empty()));
    let max_nodes = specs.iter().find(|s| s.name == "max_nodes").unwrap();
    assert!(max_nodes.check(&ParamValue::Int(0)).is_err());
    let tolerance = specs.iter().find(|s| s.name == "tolerance").unwrap();
    assert!(tolerance.check(&ParamValue::Float(0.5)).is_err());
    let factory = optimizer_sdp::plugins().pop().unwrap();
    assert_eq!(factory.info().name, "sdp_relaxation");
    let built = factory.create(&ParamValues::defaults(&specs), 0).unwrap();
    assert!(matches!(built, Stage::Optimizer(_)));
}

#[test]
fn results_are_bit_identical_for_any_thread_count() {
    let (graph, _) = ring(30, 4);
    let iso = isotropic_graph(&graph);
    let with = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| sdp().optimize(&iso.view()).unwrap().poses)
    };
    assert_eq!(with(1), with(2));
}

/// The staircase with trust-region subproblems, both from the local solve (escalating when it
/// is refused) and SE-Sync's way (lifted to rank 5 at once), reaches the relaxation's optimum
/// from the wound starts that trap the local solve, and certifies it.
#[test]
fn the_trust_region_staircase_reaches_the_relaxations_optimum() {
    use slam_posegraph::staircase::{StaircaseSettings, StartMode, SubproblemSolver, staircase};
    for (n, chord) in [(8, 0), (12, 3), (30, 4)] {
        let (graph, wound) = ring(n, chord);
        let mut problem = isotropic_graph(&graph);
        problem.poses = wound;
        let relaxed = sdp().optimize(&problem.view()).unwrap();
        let f_sdp = objective(&relaxed.poses, &graph.edges).unwrap();
        assert!(
            certify(&relaxed.poses, &graph.edges, &CertificateOptions::default())
                .unwrap()
                .certified
        );
        for start in [StartMode::Local, StartMode::Lifted] {
            let settings = StaircaseSettings {
                start,
                solver: SubproblemSolver::TrustRegion,
                ..StaircaseSettings::default()
            };
            let st = staircase(&problem.view(), &settings).unwrap();
            let f = objective(&st.report.poses, &graph.edges).unwrap();
            // With chords the local solve may unwind the start by itself (rank 2).
            let climbed = st.rank > 2 && st.riemannian_iterations > 0;
            assert!(
                st.certificate.certified && (climbed || (start == StartMode::Local && chord > 0)),
                "ring {n}, {start:?}: {:?} rank {}",
                st.certificate,
                st.rank
            );
            assert!(
                (f - f_sdp).abs() <= 1e-6 * f_sdp,
                "ring {n}, {start:?}: staircase {f} vs relaxation {f_sdp}"
            );
            assert!(st.hessian_vector_products >= u64::from(st.riemannian_iterations));
        }
    }
}

/// A rounding the certificate accepts is returned as it is: the polish runs only on refused
/// roundings (on the loop world's 1e10 weights one polish step from a certified rounding made
/// S indefinite beyond η, docs/pose-graphs.md).
#[test]
fn a_certified_rounding_is_not_polished() {
    let (graph, _) = ring(12, 3);
    let problem = isotropic_graph(&graph);
    let rounded = SdpRelaxation::new(SdpSettings {
        refine_iterations: 0,
        ..SdpSettings::default()
    })
    .optimize(&problem.view())
    .unwrap();
    let c = certify(&rounded.poses, &graph.edges, &CertificateOptions::default()).unwrap();
    assert!(c.certified, "{c:?}");
    let refined = sdp().optimize(&problem.view()).unwrap();
    assert_eq!(rounded.poses, refined.poses);
}
