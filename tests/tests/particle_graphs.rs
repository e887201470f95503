//! Particles carrying submap graphs (`pipelines/hybrids/particle-submap-graphs.toml`,
//! `plugins/mapstore-particle-graphs`): loop-closure hypotheses that compete, on the simulated
//! loop whose corridor aliasing misleads a single graph (docs/cartographer.md), and thread-count
//! independence.

use slam_tests::{ate_rmse, in_pool, pipeline, run, same_run, simulate, store_stat as stat};

const HYBRID: &str = "hybrids/particle-submap-graphs.toml";

/// On the simulated loop (seed 5, 2704 scans) most loop closures are aliased. Particles that
/// draw which closures to keep and are weighted by their graph's residuals end closer to the
/// ground truth than the same particles keeping every closure (measured: ATE 0.30 m against
/// 0.43 m; no loop closure at all: 0.18 m).
#[test]
fn competing_loop_closures_beat_keeping_every_closure_on_the_simulated_loop() {
    let (log, gt) = simulate("loop", 5, None);
    let competing = run(&pipeline(HYBRID), &[], &log, 5).unwrap();
    let keep_all = run(
        &pipeline(HYBRID),
        &["map_store.loop_closure_acceptance=1.0"],
        &log,
        5,
    )
    .unwrap();
    let (a, b) = (
        ate_rmse(&gt, &competing.trajectory),
        ate_rmse(&gt, &keep_all.trajectory),
    );
    eprintln!("ATE competing {a:.3} m, keeping every closure {b:.3} m");
    assert!(stat(&competing, "loop_closures_kept_by_draws") > 0.0);
    assert!(stat(&competing, "loop_closures_left_out_by_draws") > 0.0);
    assert_eq!(stat(&keep_all, "loop_closures_left_out_by_draws"), 0.0);
    assert!(stat(&competing, "resamplings") > 0.0);
    // Every particle's graph is optimised: the final optimisation alone gives 8.
    assert!(competing.optimizations.len() >= 8 * 2);
    assert!(
        a < b,
        "competing {a:.3} m vs keeping every closure {b:.3} m"
    );
    assert!(a < 0.4, "ATE {a:.3} m");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let (log, _) = simulate("loop", 6, Some(600));
    // Small submaps, so that submaps finish and every particle searches closures.
    let small = ["map_store.num_range_data=20", "map_store.particles=4"];
    let with = |threads| in_pool(threads, || run(&pipeline(HYBRID), &small, &log, 3).unwrap());
    let one = with(1);
    let two = with(2);
    assert!(
        stat(&one, "candidate_pairs_matched") > 0.0,
        "branch and bound ran"
    );
    assert!(same_run(&one, &two));
}
