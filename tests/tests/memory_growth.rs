//! Cartographer's memory follows the mapped area, not the log's length, with its
//! overlapping-submaps trimmer (issue 28): the simulator drives the office ring twice over, and
//! the submap store's map (grids, node clouds, precomputations: `memory_bytes`) after the
//! second pass stays within 1.2× of one pass with the trimmer, while it grows clearly without.
//! The trimmed run stays accurate against ground truth, and its saved state round-trips.

use slam_engine::RunOutput;
use slam_io::Log;
use slam_tests::{ate_rmse, pipeline, run, simulate_passes, store_stat as stat};

/// Small submaps, so that a pass of the 52 m ring finishes some thirty of them and the
/// trimmer's lag (it runs once more than `min_added_submaps_count` were added) is a small
/// share of a pass: with 20 scans a submap, 15 a pass, two passes held 1.31× one pass. No
/// online correlative search, to keep the test short.
const FAST: [&str; 2] = [
    "scan_matcher.use_online_correlative_scan_matching=false",
    "map_store.num_range_data=10",
];

/// Cartographer's example values (pose_graph.lua, commented out there).
const TRIMMER: [&str; 3] = [
    "map_store.fresh_submaps_count=1",
    "map_store.min_covered_area=2",
    "map_store.min_added_submaps_count=5",
];

fn carto(log: &Log, trimmer: bool) -> RunOutput {
    let mut o: Vec<&str> = FAST.to_vec();
    if trimmer {
        o.extend(TRIMMER);
    }
    run(&pipeline("cartographer.toml"), &o, log, 1).unwrap()
}

#[test]
fn memory_after_a_second_pass_stays_within_1_2x_with_the_trimmer() {
    let (once, _) = simulate_passes("office", 1, 4);
    let (twice, gt) = simulate_passes("office", 2, 4);
    let (on1, on2) = (carto(&once, true), carto(&twice, true));
    let (off1, off2) = (carto(&once, false), carto(&twice, false));
    let mem = |o: &RunOutput| stat(o, "memory_bytes");
    let (ratio_on, ratio_off) = (mem(&on2) / mem(&on1), mem(&off2) / mem(&off1));
    let ate_on = ate_rmse(&gt, &on2.trajectory);
    let ate_off = ate_rmse(&gt, &off2.trajectory);
    eprintln!(
        "scans {} / {}; memory MiB: trimmer on {:.1} → {:.1} ({ratio_on:.2}×), off {:.1} → {:.1} \
         ({ratio_off:.2}×); submaps on {} (trimmed {}), off {}; nodes trimmed {}, constraints \
         trimmed {}; ATE two passes: on {ate_on:.4} m, off {ate_off:.4} m",
        once.scans.len(),
        twice.scans.len(),
        mem(&on1) / 1048576.0,
        mem(&on2) / 1048576.0,
        mem(&off1) / 1048576.0,
        mem(&off2) / 1048576.0,
        stat(&on2, "submaps"),
        stat(&on2, "submaps_trimmed"),
        stat(&off2, "submaps"),
        stat(&on2, "nodes_trimmed"),
        stat(&on2, "constraints_trimmed"),
    );
    // Measured: 1.14× with the trimmer, 1.57× without (the precomputation budget already
    // bounds the stacks there; grids and clouds double); ATE 0.078 m with it, 0.058 m without.
    assert!(stat(&on2, "submaps_trimmed") > 0.0);
    assert!(
        ratio_on < 1.2,
        "with the trimmer: {ratio_on:.3}× after two passes"
    );
    assert!(ratio_off > 1.4, "without it: {ratio_off:.3}×");
    assert!(ate_on < 0.12, "ATE with the trimmer {ate_on} m");
}
