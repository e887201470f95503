//! GMapping (`pipelines/gmapping.toml`) end to end: its matcher on a simulated map, accuracy
//! on the simulator against ground truth, bit-identical replays whatever the thread count,
//! map sharing between particles, and a bounded regression on the Intel log.

use cells_hit_mean::{HitMean, HitMeanParams};
use matcher_hill_climbing::{HillClimbMatcher, HillClimbParams};
use slam_core::datasets::require_dataset;
use slam_core::grid::TiledGrid;
use slam_core::stages::{CellModel, MatchContext, ScanMatcher};
use slam_core::{Pose2, Scan};
use slam_eval::{RelationsOptions, RelationsVariant, evaluate_relations, read_relations};
use slam_io::{Detect, ReadOptions, read_log};
use slam_tests::{ate_rmse, in_pool, pipeline, run, same_bits, simulate, store_stat};

fn scans_of(log: &slam_io::Log) -> Vec<Scan> {
    (0..log.scans.len()).map(|k| log.scan(k).0).collect()
}

#[test]
fn the_matcher_converges_from_perturbed_starts_on_a_simulated_map() {
    let (log, gt) = simulate("office", 3, Some(200));
    let scans = scans_of(&log);
    let cells = HitMean::new(HitMeanParams::default());
    let mut grid = TiledGrid::new(0.05, cells.layout().defaults);
    for (s, p) in scans.iter().zip(&gt).take(120).step_by(4) {
        let fp = cells.footprint(&s.view(), &p.pose, 0.05);
        cells
            .integrate(&mut grid.view_mut(&fp), &s.view(), &p.pose, 1.0)
            .unwrap();
    }
    let m = HillClimbMatcher::new(HillClimbParams::default());
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    let mut errors = Vec::new();
    for k in [125, 140, 160] {
        let truth = gt[k].pose;
        for (dx, dy, dt) in [(0.1, 0.05, 0.04), (-0.08, -0.1, -0.05), (0.0, 0.12, 0.0)] {
            let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dt);
            let r = m
                .match_scan(&scans[k].view(), &grid.view(), &guess, &ctx)
                .unwrap();
            let e = ((r.pose.x - truth.x).powi(2) + (r.pose.y - truth.y).powi(2)).sqrt();
            let e0 = (dx * dx + dy * dy).sqrt();
            // Every start improves (a corridor may leave the along-axis error partly open)...
            assert!(e < 0.5 * e0, "scan {k} from {guess:?}: {:?}", r.pose);
            assert!(
                slam_core::normalize_angle(r.pose.theta - truth.theta).abs() < 0.01,
                "scan {k}: heading {:?} vs {truth:?}",
                r.pose
            );
            errors.push(e);
        }
    }
    // ... and on average the search lands within half a cell.
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    eprintln!("hill climbing: position errors {errors:.4?} m, mean {mean:.4}");
    assert!(mean < 0.035, "mean position error {mean} m");
}

#[test]
fn gmapping_beats_odometry_on_the_simulated_office() {
    let (log, gt) = simulate("office", 7, None);
    let slam = run(&pipeline("gmapping.toml"), &[], &log, 7).unwrap();
    let odom = run(&pipeline("odometry.toml"), &[], &log, 7).unwrap();
    assert_eq!(slam.trajectory.len(), log.scans.len(), "one pose per scan");
    let (e_slam, e_odom) = (
        ate_rmse(&gt, &slam.trajectory),
        ate_rmse(&gt, &odom.trajectory),
    );
    let stat = |k: &str| store_stat(&slam, k);
    eprintln!(
        "office: GMapping ATE RMSE {e_slam:.4} m, odometry {e_odom:.4} m; {} processed, {} resamplings, tiles {} distinct of {}",
        slam.processed_scans,
        stat("resamplings"),
        stat("distinct_tiles"),
        stat("particle_tiles")
    );
    assert!(e_slam < 0.1, "GMapping ATE RMSE {e_slam} m");
    assert!(
        e_slam < 0.5 * e_odom,
        "GMapping {e_slam} vs odometry {e_odom}"
    );
    // Gating: far fewer scans processed than read.
    assert!(slam.processed_scans * 3 < log.scans.len());
    // The particles' maps share the tiles no particle changed since their common ancestor.
    assert!(stat("distinct_tiles") < 0.8 * stat("particle_tiles"));
}

#[test]
fn gmapping_is_bit_identical_whatever_the_thread_count() {
    let (log, _) = simulate("loop", 5, Some(900));
    let with = |threads: usize, seed: u64| {
        in_pool(threads, || {
            run(
                &pipeline("gmapping.toml"),
                &["map_store.particles=12"],
                &log,
                seed,
            )
            .unwrap()
        })
    };
    let one = with(1, 11);
    let two = with(2, 11);
    assert!(same_bits(&one.trajectory, &two.trajectory));
    assert!(same_bits(&one.trajectory_online, &two.trajectory_online));
    assert!(slam_tests::same_map(&one.map, &two.map));
    assert_eq!(one.store_stats, two.store_stats);
    let other = with(2, 12);
    assert!(
        !same_bits(&one.trajectory, &other.trajectory),
        "the seed reaches the motion model"
    );
}

#[test]
fn gmapping_on_an_intel_slice_beats_the_scan_matching_baseline() {
    let scans = 2000;
    let log = read_log(
        &require_dataset("bags/benchmark/intel.orig.bag"),
        &ReadOptions {
            max_scans: Some(scans),
            ..Default::default()
        },
    )
    .unwrap();
    let rels = read_relations(require_dataset("relations/intel.relations")).unwrap();
    let out = run(&pipeline("gmapping.toml"), &[], &log, 1).unwrap();
    assert_eq!(out.trajectory.len(), scans);
    let r = evaluate_relations(
        &out.trajectory,
        &rels,
        RelationsVariant::Freiburg,
        &RelationsOptions::default(),
    );
    eprintln!(
        "intel first {scans} scans: GMapping {:.4} m over {} relations",
        r.translation_abs.mean, r.n_used
    );
    assert!(r.n_used > 100);
    assert!(r.translation_abs.mean < 0.1, "{} m", r.translation_abs.mean);
}

/// The whole FR079 log with its odometry's direction taken from the twist: with seed 3,
/// GMapping as slam_gmapping configures it breaks at ~1000 s (0.20 m), where the odometry
/// misses 0.3–0.45 rad of turning and the greedy climb settles on a rotated pose. The heading
/// recovery (`pipelines/gmapping-heading-recovery.toml`) finds the heading there and keeps
/// the trajectory within the benchmark's GMapping figure (0.061 m ± a few mm).
#[test]
fn the_heading_recovery_keeps_fr079_unbroken() {
    let log = read_log(
        &require_dataset("bags/benchmark/fr079.orig.bag"),
        &ReadOptions {
            direction_from_twist: Detect::On,
            ..Default::default()
        },
    )
    .unwrap();
    let rels = read_relations(require_dataset("relations/fr079.relations")).unwrap();
    let out = run(&pipeline("gmapping-heading-recovery.toml"), &[], &log, 3).unwrap();
    let r = evaluate_relations(
        &out.trajectory,
        &rels,
        RelationsVariant::Freiburg,
        &RelationsOptions {
            sensor_offset: log.laser_offset,
            ..Default::default()
        },
    );
    eprintln!(
        "FR079, direction from twist, seed 3: heading recovery {:.4} m over {} relations",
        r.translation_abs.mean, r.n_used
    );
    assert!(r.n_used > 1600);
    assert!(
        r.translation_abs.mean < 0.066,
        "{} m",
        r.translation_abs.mean
    );
}
