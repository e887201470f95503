//! Sparse pose adjustment on simulated loop graphs: recovery, robustness, gauge, errors, replay.

use optimizer_sparse::plugins;
use slam_core::params::ParamValues;
use slam_core::rng::{standard_normal, stream};
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraph, RobustKernel};
use slam_core::{Pose2, Stage};
use slam_posegraph::spa::{SpaSettings, SparsePoseAdjustment};

const INFO: [f64; 6] = [400.0, 0.0, 0.0, 400.0, 0.0, 2500.0]; // σ = 5 cm, 0.02 rad

/// Two laps of a 10 m × 6 m rectangle, one pose every metre; odometry edges with noise of the
/// stated information, loop closures from every second-lap pose to the first-lap pose at the
/// same place (equally noisy). Returns (graph with odometry-composed initial poses, ground truth).
fn loop_graph(seed: u64) -> (PoseGraph, Vec<Pose2>) {
    let mut truth = Vec::new();
    let mut p = Pose2::new(0.0, 0.0, 0.0);
    for _lap in 0..2 {
        for (len, turn) in [(10, true), (6, true), (10, true), (6, true)] {
            for k in 0..len {
                truth.push(p);
                let t = if turn && k + 1 == len {
                    std::f64::consts::FRAC_PI_2
                } else {
                    0.0
                };
                p = p.compose(&Pose2::new(1.0, 0.0, t));
            }
        }
    }
    let n = truth.len();
    let lap = n / 2;
    let mut rng = stream(seed, &[7]);
    let mut noisy = |z: Pose2| {
        Pose2::new(
            z.x + 0.05 * standard_normal(&mut rng),
            z.y + 0.05 * standard_normal(&mut rng),
            z.theta + 0.02 * standard_normal(&mut rng),
        )
    };
    let mut edges = Vec::new();
    for i in 0..n - 1 {
        edges.push(edge(i, i + 1, noisy(truth[i].between(&truth[i + 1]))));
    }
    for i in lap..n {
        edges.push(edge(i - lap, i, noisy(truth[i - lap].between(&truth[i]))));
    }
    let mut poses = vec![truth[0]];
    for e in &edges[..n - 1] {
        let last = *poses.last().unwrap();
        poses.push(last.compose(&e.measurement));
    }
    let mut fixed = vec![false; n];
    fixed[0] = true;
    (
        PoseGraph {
            poses,
            fixed,
            edges,
        },
        truth,
    )
}

fn edge(from: usize, to: usize, m: Pose2) -> GraphEdge {
    GraphEdge {
        from: from as u32,
        to: to as u32,
        measurement: m,
        information: INFO,
        robust: RobustKernel::None,
    }
}

fn max_error(poses: &[Pose2], truth: &[Pose2]) -> f64 {
    poses
        .iter()
        .zip(truth)
        .map(|(p, t)| (p.x - t.x).hypot(p.y - t.y))
        .fold(0.0, f64::max)
}

fn spa() -> SparsePoseAdjustment {
    SparsePoseAdjustment::new(SpaSettings::default())
}

fn run(g: &PoseGraph) -> OptimizeReport {
    spa().optimize(&g.view()).unwrap()
}

#[test]
fn recovers_a_simulated_loop_graph() {
    let (g, truth) = loop_graph(1);
    let drift = max_error(&g.poses, &truth);
    let r = run(&g);
    assert!(r.converged && r.iterations > 0, "{r:?}");
    assert!(
        r.final_cost <= r.initial_cost,
        "{} > {}",
        r.final_cost,
        r.initial_cost
    );
    // ½χ² at the optimum is about ½(3m − 3n) for correctly weighted noise.
    let dof = 3.0 * (g.edges.len() as f64 - g.poses.len() as f64 + 1.0);
    assert!(
        r.final_cost < dof,
        "final cost {} for {dof} degrees of freedom",
        r.final_cost
    );
    let err = max_error(&r.poses, &truth);
    assert!(
        drift > 0.5,
        "odometry drift {drift} too small for the test to mean anything"
    );
    // What remains is the random walk of the odometry noise between closures (~0.05·√32 m).
    assert!(
        err < 0.35 && err < drift / 4.0,
        "max error {err} m (odometry alone: {drift} m)"
    );
    assert_eq!(r.poses[0], g.poses[0], "the fixed node moved");
}

#[test]
fn huber_suppresses_a_wrong_loop_closure() {
    let (mut g, _) = loop_graph(2);
    let clean = run(&g);
    let lap = g.poses.len() / 2;
    // A false closure claiming pose lap+10 is where pose 26 is (on the opposite side).
    g.edges.push(edge(26, lap + 10, Pose2::IDENTITY));
    let plain = run(&g);
    // Huber on the loop closures, as Cartographer does (odometry edges stay quadratic).
    for e in &mut g.edges[2 * lap - 1..] {
        e.robust = RobustKernel::Huber(1.0);
    }
    let robust = run(&g);
    // Compared with the solution without the wrong closure.
    let (ep, er) = (
        max_error(&plain.poses, &clean.poses),
        max_error(&robust.poses, &clean.poses),
    );
    assert!(
        ep > 1.0,
        "the wrong closure should distort the plain solution: {ep} m"
    );
    // Huber bounds the closure's pull (to a 1σ force), it does not remove it.
    assert!(
        er < 0.5 && er < ep / 10.0,
        "Huber solution off by {er} m (plain: {ep} m)"
    );
    assert!(robust.final_cost <= robust.initial_cost);
}

#[test]
fn fixed_nodes_fix_the_gauge() {
    let (mut g, _) = loop_graph(3);
    let anchor = Pose2::new(5.0, -2.0, 1.0);
    let n = g.poses.len();
    g.poses[0] = anchor;
    g.fixed[0] = true;
    let r = run(&g);
    assert_eq!(r.poses[0], anchor);
    // Fixing a second node also holds it exactly.
    let mut g2 = g.clone();
    g2.fixed[n / 3] = true;
    let r2 = run(&g2);
    assert_eq!(r2.poses[n / 3], g2.poses[n / 3]);
    // The same graph expressed relative to a moved anchor gives the same relative solution.
    let rel = |p: &[Pose2]| p.iter().map(|q| p[0].between(q)).collect::<Vec<_>>();
    let mut g3 = g.clone();
    g3.poses = g
        .poses
        .iter()
        .map(|p| Pose2::IDENTITY.compose(&anchor.between(p)))
        .collect();
    let r3 = run(&g3);
    for (a, b) in rel(&r.poses).iter().zip(rel(&r3.poses)) {
        assert!(
            (a.x - b.x).abs() < 1e-6 && (a.y - b.y).abs() < 1e-6,
            "{a:?} vs {b:?}"
        );
    }
}

#[test]
fn bad_graphs_are_one_line_errors() {
    let (g, _) = loop_graph(4);
    let mut bad = Vec::new();
    let mut b = g.clone();
    b.edges[3].to = 10_000;
    bad.push(b);
    let mut b = g.clone();
    b.poses[5].x = f64::NAN;
    bad.push(b);
    let mut b = g.clone();
    b.edges[2].measurement.theta = f64::INFINITY;
    bad.push(b);
    let mut b = g.clone();
    b.edges[1].information[0] = -1.0;
    bad.push(b);
    let mut b = g.clone();
    b.edges[1].robust = RobustKernel::Huber(0.0);
    bad.push(b);
    let mut b = g.clone();
    b.fixed.pop();
    bad.push(b);
    for b in bad {
        let e = spa().optimize(&b.view()).expect_err("bad graph accepted");
        let msg = e.to_string();
        assert!(!msg.contains('\n') && !msg.is_empty(), "{msg:?}");
    }
}

#[test]
fn replays_bit_identically_and_reuses_the_symbolic_factorisation() {
    let (g, _) = loop_graph(5);
    let mut opt = spa();
    let a = opt.optimize(&g.view()).unwrap();
    // Same structure, other values: no new analysis.
    let (g2, _) = loop_graph(6);
    let _ = opt.optimize(&g2.view()).unwrap();
    assert_eq!(opt.symbolic_factorizations(), 1);
    let b = opt.optimize(&g.view()).unwrap();
    assert_eq!(a, b);
    // Other structure: a new analysis.
    let mut g3 = g.clone();
    g3.edges.pop();
    let _ = opt.optimize(&g3.view()).unwrap();
    assert_eq!(opt.symbolic_factorizations(), 2);
    // Independent of the rayon pool.
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let c = pool.install(|| run(&g));
        assert_eq!(a, c, "{threads} threads");
    }
}

#[test]
fn plugin_is_built_from_params() {
    let f = &plugins()[0];
    let info = f.info();
    assert_eq!(info.name, "sparse_pose_adjustment");
    let mut values = ParamValues::defaults(&info.params);
    values.0.insert(
        "max_iterations".into(),
        slam_core::params::ParamValue::Int(3),
    );
    let Stage::Optimizer(mut opt) = f.create(&values, 0).unwrap() else {
        panic!("not an optimizer")
    };
    let (g, _) = loop_graph(7);
    let r = opt.optimize(&g.view()).unwrap();
    assert!(r.iterations <= 3 && r.final_cost < r.initial_cost, "{r:?}");
}

/// `riemannian_staircase` with its trust-region subproblems, from the wound ring that traps the
/// local solve (so the rank-r path runs), both starts: the same poses, bit for bit, in pools of
/// 1 and 2 threads; the parameters reach the library.
#[test]
fn the_staircase_is_bit_identical_for_any_thread_count() {
    let f = plugins()
        .into_iter()
        .find(|f| f.info().name == "riemannian_staircase")
        .unwrap();
    let (graph, wound) = slam_posegraph::synthetic::winding_ring(30, 4, true);
    let mut problem = slam_posegraph::sesync::isotropic_graph(&graph);
    problem.poses = wound;
    for start in ["local", "lifted"] {
        let mut values = ParamValues::defaults(&f.info().params);
        values.0.insert(
            "start".into(),
            slam_core::params::ParamValue::Str(start.into()),
        );
        let solve = || {
            let Stage::Optimizer(mut opt) = f.create(&values, 0).unwrap() else {
                panic!("not an optimizer")
            };
            opt.optimize(&problem.view()).unwrap()
        };
        let reference = solve();
        let c = slam_posegraph::certificate::certify(
            &reference.poses,
            &slam_posegraph::sesync::chordal_weights(&problem.edges),
            &Default::default(),
        )
        .unwrap();
        assert!(c.certified, "{start}: {c:?}");
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let again = pool.install(solve);
            assert_eq!(reference, again, "{start}, {threads} threads");
        }
    }
}
