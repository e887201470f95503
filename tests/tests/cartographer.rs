//! Cartographer 2D (`pipelines/cartographer.toml`) end to end: a simulated loop closed by the
//! pose graph, thread-count independence, and a bounded slice of ACES.

use slam_core::datasets::require_dataset;
use slam_eval::{RelationsOptions, RelationsVariant, evaluate_relations, read_relations};
use slam_io::{ReadOptions, read_log};
use slam_tests::{ate_rmse, in_pool, pipeline, run, same_run, simulate, store_stat as stat};

#[test]
#[ignore = "known failure: corridor aliasing gives wrong loop closures and the biased odometry edges pull the graph (docs/cartographer.md, open points)"]
fn the_pose_graph_closes_the_simulated_loop() {
    let (log, gt) = simulate("loop", 5, None);
    let out = run(&pipeline("cartographer.toml"), &[], &log, 1).unwrap();
    let online = ate_rmse(&gt, &out.trajectory_online);
    let offline = ate_rmse(&gt, &out.trajectory);
    let loops = stat(&out, "loop_closure_constraints");
    eprintln!(
        "loop: {} scans, ATE online {online:.4} m, offline {offline:.4} m, {loops} loop closures, precision {:?}",
        log.scans.len(),
        out.store_stats
            .iter()
            .find(|(k, _)| k == "loop_closure_precision")
    );
    assert!(loops > 0.0, "loop closures were found");
    assert!(!out.optimizations.is_empty());
    assert!(offline <= online + 1e-3, "{offline} vs {online}");
    assert!(offline < 0.05, "offline ATE {offline}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let (log, _) = simulate("loop", 6, Some(600));
    // Without the correlative search, to keep the test short; small submaps, so that submaps
    // finish and branch and bound runs on the pool.
    let fast = [
        "scan_matcher.use_online_correlative_scan_matching=false",
        "map_store.num_range_data=20",
    ];
    let with = |threads| {
        in_pool(threads, || {
            run(&pipeline("cartographer.toml"), &fast, &log, 3).unwrap()
        })
    };
    let one = with(1);
    let two = with(2);
    assert!(
        stat(&one, "candidate_pairs_matched") > 0.0,
        "branch and bound ran"
    );
    assert!(same_run(&one, &two));
}

#[test]
fn cartographer_on_an_aces_slice_stays_within_its_measured_bound() {
    let scans = 1000;
    let log = read_log(
        &require_dataset("bags/benchmark/aces.orig.bag"),
        &ReadOptions {
            max_scans: Some(scans),
            ..Default::default()
        },
    )
    .unwrap();
    let rels = read_relations(require_dataset("relations/aces.relations")).unwrap();
    let out = run(&pipeline("cartographer.toml"), &[], &log, 1).unwrap();
    assert_eq!(out.trajectory.len(), scans);
    let err = |t: &[slam_core::StampedPose]| {
        let r = evaluate_relations(
            t,
            &rels,
            RelationsVariant::Cartographer,
            &RelationsOptions::default(),
        );
        (r.translation_abs.mean, r.n_used)
    };
    let (offline, n) = err(&out.trajectory);
    let (online, _) = err(&out.trajectory_online);
    eprintln!(
        "ACES first {scans} scans, {n} relations: offline {offline:.4} m, online {online:.4} m"
    );
    assert!(n > 100);
    assert!(offline < BOUND_OFFLINE, "offline {offline} m");
    assert!(online < BOUND_ONLINE, "online {online} m");
}

/// Measured on this slice (docs/cartographer.md): offline 0.035 m, online 0.036 m; the bounds
/// leave a margin.
const BOUND_OFFLINE: f64 = 0.06;
const BOUND_ONLINE: f64 = 0.07;
