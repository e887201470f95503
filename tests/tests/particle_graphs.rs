//! Particles carrying submap graphs (`pipelines/hybrids/particle-submap-graphs.toml`,
//! `plugins/mapstore-particle-graphs`): loop-closure hypotheses that compete, on the simulated
//! loop whose corridor aliasing misleads a single graph (docs/cartographer.md), thread-count
//! independence, and the overlapping-submaps trimmer in every particle's graph.

use slam_tests::{
    ate_rmse, in_pool, pipeline, run, same_run, simulate, simulate_passes, store_stat as stat,
};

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

/// The store forwards every `submap_graph` key to each particle's graph, the overlapping-submaps
/// trimmer's among them (Cartographer's example values, as tests/memory_growth.rs). On the
/// office ring driven twice the reported particle's graph trims submaps, the particle set's
/// memory (tiles that particles share since a resampling counted once) after two passes stays
/// within 1.2× of one pass (measured 1.04×; 1.82× without the trimmer), the trajectory stays
/// accurate (ATE 0.057 m; 0.040 m without), and a trimming run is the same with one thread or
/// two (resampled particles copy trimmed graphs).
#[test]
fn the_trimmer_runs_in_every_particles_graph() {
    let (once, _) = simulate_passes("office", 1, 4);
    let (twice, gt) = simulate_passes("office", 2, 4);
    let opts = [
        "map_store.particles=3",
        "map_store.num_range_data=10",
        "map_store.optimize_every_n_nodes=30",
        "map_store.fresh_submaps_count=1",
        "map_store.min_covered_area=2",
        "map_store.min_added_submaps_count=5",
    ];
    let go = |log| run(&pipeline(HYBRID), &opts, log, 2).unwrap();
    let one_pass = go(&once);
    let (one_thread, two_threads) = (in_pool(1, || go(&twice)), in_pool(2, || go(&twice)));
    let ratio = stat(&two_threads, "map_bytes") / stat(&one_pass, "map_bytes");
    let ate = ate_rmse(&gt, &two_threads.trajectory);
    eprintln!(
        "memory two passes / one {ratio:.2}×; submaps trimmed {} of {}; resamplings {}; ATE \
         {ate:.4} m",
        stat(&two_threads, "submaps_trimmed"),
        stat(&two_threads, "submaps"),
        stat(&two_threads, "resamplings"),
    );
    assert!(stat(&two_threads, "submaps_trimmed") > 0.0);
    assert!(
        stat(&two_threads, "resamplings") > 0.0,
        "particles were copied"
    );
    assert!(ratio < 1.2, "{ratio:.3}× after two passes");
    assert!(ate < 0.1, "ATE {ate} m");
    assert!(same_run(&one_thread, &two_threads));
}
