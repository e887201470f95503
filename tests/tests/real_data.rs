//! Bounded regressions on the benchmark logs (Kümmerle et al. 2009): tinySLAM and its
//! improved variant against the odometry baseline and the scan-matching baseline under the
//! relations metric. Only relations whose both stamps fall inside the slice count.
//!
//! Needs `../shared/datasets` (or `SLAM_DATA_DIR`); fails with a clear message without it.

use slam_core::datasets::require_dataset;
use slam_eval::{RelationsOptions, RelationsVariant, evaluate_relations, read_relations};
use slam_io::{Detect, ReadOptions, read_log};
use slam_tests::{pipeline, run};

/// Mean absolute translational relations error (m) and relations used, for a pipeline on the
/// first `scans` scans of a log.
fn relations_error(pipeline_file: &str, bag: &str, relations: &str, scans: usize) -> (f64, usize) {
    let log = read_log(
        &require_dataset(bag),
        &ReadOptions {
            max_scans: Some(scans),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(log.scans.len(), scans);
    let rels = read_relations(require_dataset(relations)).unwrap();
    let out = run(&pipeline(pipeline_file), &[], &log, 1).unwrap();
    assert_eq!(out.trajectory.len(), scans, "one pose per scan");
    let r = evaluate_relations(
        &out.trajectory,
        &rels,
        RelationsVariant::Freiburg,
        &RelationsOptions::default(),
    );
    (r.translation_abs.mean, r.n_used)
}

fn check(
    pipeline_file: &str,
    bag: &str,
    relations: &str,
    scans: usize,
    scan_matching_baseline: f64,
) {
    let (odom, n) = relations_error("odometry.toml", bag, relations, scans);
    let (slam, n2) = relations_error(pipeline_file, bag, relations, scans);
    eprintln!(
        "{bag} first {scans} scans, {n} relations: {pipeline_file} {slam:.4} m, odometry {odom:.4} m"
    );
    assert_eq!(n, n2);
    assert!(n > 100, "the slice holds enough relations ({n})");
    // Where odometry alone misses the baseline, SLAM must do better than odometry; where the
    // slice's odometry is already good (the start of ACES), SLAM must stay within the baseline.
    if odom > scan_matching_baseline {
        assert!(
            slam < odom,
            "{pipeline_file} {slam} m is not better than odometry {odom} m"
        );
    }
    assert!(
        slam < scan_matching_baseline,
        "{pipeline_file} {slam} m vs the scan-matching baseline {scan_matching_baseline} m"
    );
}

#[test]
fn tinyslam_on_aces_beats_the_scan_matching_baseline() {
    check(
        "tinyslam.toml",
        "bags/benchmark/aces.orig.bag",
        "relations/aces.relations",
        2500,
        0.173,
    );
}

#[test]
fn improved_tinyslam_on_aces_beats_the_scan_matching_baseline() {
    check(
        "tinyslam-improved.toml",
        "bags/benchmark/aces.orig.bag",
        "relations/aces.relations",
        2500,
        0.173,
    );
}

#[test]
fn tinyslam_on_intel_beats_the_scan_matching_baseline() {
    check(
        "tinyslam.toml",
        "bags/benchmark/intel.orig.bag",
        "relations/intel.relations",
        3000,
        0.220,
    );
}

#[test]
fn improved_tinyslam_on_intel_beats_the_scan_matching_baseline() {
    check(
        "tinyslam-improved.toml",
        "bags/benchmark/intel.orig.bag",
        "relations/intel.relations",
        3000,
        0.220,
    );
}

/// FR079's odometry loses the direction of travel: while the robot reverses (negative
/// `twist.linear.x`), its pose still moves forward. Reversing those increments
/// (`--odometry-direction-from-twist`) brings the odometry closer to the relations; ACES and
/// Intel report no negative speed, so nothing changes there.
#[test]
fn fr079_odometry_direction_from_twist_agrees_better_with_the_relations() {
    let bag = require_dataset("bags/benchmark/fr079.orig.bag");
    let rels = read_relations(require_dataset("relations/fr079.relations")).unwrap();
    let odometry_error = |direction_from_twist: Detect| {
        let log = read_log(
            &bag,
            &ReadOptions {
                direction_from_twist,
                ..Default::default()
            },
        )
        .unwrap();
        let notes = log.notes.join("\n");
        let out = run(&pipeline("odometry.toml"), &[], &log, 1).unwrap();
        let r = evaluate_relations(
            &out.trajectory,
            &rels,
            RelationsVariant::Freiburg,
            &RelationsOptions::default(),
        );
        (r.translation_abs.mean, notes)
    };
    let (raw, _) = odometry_error(Detect::Off);
    let (repaired, notes) = odometry_error(Detect::On);
    // The default detects the quirk from the odometry alone and repairs it the same way.
    let (detected, detected_notes) = odometry_error(Detect::Auto);
    assert_eq!(detected, repaired);
    assert!(
        detected_notes.contains("odometry_direction_from_twist (auto): applied — 366 of the 389"),
        "{detected_notes}"
    );
    eprintln!("FR079 odometry: {raw:.3} m as recorded, {repaired:.3} m repaired; {notes}");
    assert!(notes.contains("increments reversed"), "{notes}");
    assert!(repaired < 0.8 * raw, "{repaired} vs {raw}");
    let aces = read_log(
        &require_dataset("bags/benchmark/aces.orig.bag"),
        &ReadOptions {
            direction_from_twist: Detect::On,
            max_scans: Some(500),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(
        aces.notes.iter().any(|n| n.contains(": 0 of")),
        "{:?}",
        aces.notes
    );
    // Detected, ACES's odometry (which never reports a negative speed) is left alone.
    let aces = read_log(
        &require_dataset("bags/benchmark/aces.orig.bag"),
        &ReadOptions {
            max_scans: Some(500),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(
        aces.detections
            .iter()
            .any(|d| d.quirk == "odometry_direction_from_twist" && !d.applied),
        "{:?}",
        aces.detections
    );
}

/// Intel's stamps are CARMEN IPC delivery times: 631 scans are stamped later than the scan
/// recorded after them (ROS1 `header.seq`), by up to 0.9 s. Read in acquisition order, scans
/// and odometry follow the recording order and are timed at most at their stamps, so the
/// odometry read at a delayed scan is where the robot was when the scan was taken: odometry
/// alone then agrees better with the relations over short spans, and the trajectory still
/// names every scan by its own stamp, in stamp order.
#[test]
fn intel_in_acquisition_order_agrees_better_with_the_relations() {
    let bag = require_dataset("bags/benchmark/intel.orig.bag");
    let rels = read_relations(require_dataset("relations/intel.relations")).unwrap();
    let short: Vec<_> = rels
        .iter()
        .filter(|r| (r.t2 - r.t1).abs() < 5.0)
        .cloned()
        .collect();
    let read = |acquisition_order: Detect| {
        read_log(
            &bag,
            &ReadOptions {
                acquisition_order,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let odometry_error = |log: &slam_io::Log| {
        let out = run(&pipeline("odometry.toml"), &[], log, 1).unwrap();
        let stamps: Vec<f64> = out.trajectory.iter().map(|p| p.stamp).collect();
        assert!(
            stamps.windows(2).all(|w| w[0] <= w[1]),
            "trajectory in stamp order"
        );
        let mut recorded: Vec<f64> = log.scans.iter().map(|s| s.stamp).collect();
        recorded.sort_by(f64::total_cmp);
        assert_eq!(
            stamps, recorded,
            "one pose per scan, under the scan's own stamp"
        );
        evaluate_relations(
            &out.trajectory,
            &short,
            RelationsVariant::Freiburg,
            &RelationsOptions::default(),
        )
        .translation_abs
        .mean
    };
    let (by_stamp, ordered) = (read(Detect::Off), read(Detect::On));
    // Read by stamp, the reader says what it noticed.
    assert!(
        by_stamp
            .notes
            .iter()
            .any(|n| n.contains("not applied — 631 of 13631 scans are stamped later")),
        "{:?}",
        by_stamp.notes
    );
    // By default the late stamps are detected and the log read in acquisition order.
    let detected = read(Detect::Auto);
    assert!(
        detected
            .scans
            .iter()
            .zip(&ordered.scans)
            .all(|(a, b)| (a.stamp, a.acquired) == (b.stamp, b.acquired))
    );
    let note = ordered.notes.join("\n");
    assert!(note.contains("999 of 13631 scans"), "{note}");
    assert!(
        ordered
            .scans
            .windows(2)
            .all(|w| w[0].acquired <= w[1].acquired)
    );
    assert!(ordered.scans.iter().all(|s| s.acquired <= s.stamp));
    assert!(
        ordered
            .odometry
            .windows(2)
            .all(|w| w[0].stamp <= w[1].stamp)
    );
    let (raw, repaired) = (odometry_error(&by_stamp), odometry_error(&ordered));
    eprintln!(
        "Intel odometry, short relations: {raw:.4} m by stamp, {repaired:.4} m in acquisition order"
    );
    assert!(repaired < 0.9 * raw, "{repaired} vs {raw}");
    // ACES's scans were recorded in stamp order (one odometry sample of 7375 was not).
    let aces = read_log(
        &require_dataset("bags/benchmark/aces.orig.bag"),
        &ReadOptions {
            acquisition_order: Detect::On,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(
        aces.notes
            .iter()
            .any(|n| n.contains(", 0 of 7374 scans and 1 of 7375")),
        "{:?}",
        aces.notes
    );
    // ROS2 messages carry no recording order: a clear error, not a silent stamp sort.
    let err = read_log(
        &require_dataset("bags/derived/aces_ros2"),
        &ReadOptions {
            acquisition_order: Detect::On,
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("header.seq"), "{err}");
}

/// A genuine corrected CARMEN log that prints every stamp as 1.01893e+09: read by stamp, all
/// 395 scans got one odometry pose and the run processed one scan. With the stamps detected
/// as unusable, the scans take the odometry their own lines carry, and Cartographer's
/// trajectory agrees with the poses the log records (the corrected solution) to decimetres.
#[test]
fn a_log_whose_stamps_are_all_alike_is_read_in_file_order() {
    let path = require_dataset("carmen/corrected/belgioioso-corrected.log.gz");
    let log = read_log(&path, &ReadOptions::default()).unwrap();
    let d = log
        .detections
        .iter()
        .find(|d| d.quirk == "ignore_stamps")
        .unwrap();
    assert!(d.applied, "{}", d.note());
    assert_eq!(log.scans.len(), 395);
    assert!(
        log.scans.windows(2).all(|w| w[1].stamp > w[0].stamp),
        "a strictly increasing synthesized clock"
    );
    assert_eq!(log.recorded_poses.len(), 395);
    let out = run(&pipeline("cartographer.toml"), &[], &log, 1).unwrap();
    assert_eq!(out.trajectory.len(), 395);
    let ate = slam_tests::ate_rmse(&log.recorded_poses, &out.trajectory);
    let first = log.recorded_poses[0].pose;
    let extent = log
        .recorded_poses
        .iter()
        .map(|p| (p.pose.x - first.x).hypot(p.pose.y - first.y))
        .fold(0.0, f64::max);
    eprintln!(
        "Belgioioso: Cartographer ATE {ate:.3} m against the recorded poses, which reach {extent:.1} m from the start"
    );
    assert!(
        ate < 0.3,
        "Cartographer ATE {ate} m against the recorded poses"
    );
    assert!(
        extent > 10.0,
        "the log's trajectory spans the building ({extent} m)"
    );
    // As recorded (stamps used), the same log gives the silently wrong result it used to.
    let by_stamp = read_log(
        &path,
        &ReadOptions {
            ignore_stamps: Detect::Off,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(
        by_stamp
            .scans
            .iter()
            .all(|s| s.stamp == by_stamp.scans[0].stamp)
    );
}

/// A log without odometry (the CCNY handheld Hokuyo demo): tinySLAM's travel gate cannot
/// measure travel, so every scan is matched, as tinySLAM's own loop does. It used to
/// process the first scan only and report the laser standing still.
#[test]
fn without_odometry_tinyslam_matches_every_scan() {
    let log = read_log(
        &require_dataset("bags/ccny_laser_scan_matcher_demo.bag"),
        &ReadOptions {
            max_scans: Some(60),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(log.odometry.is_empty(), "the demo bag has no odometry");
    let out = run(&pipeline("tinyslam.toml"), &[], &log, 1).unwrap();
    assert_eq!(out.processed_scans, 60);
    let last = out.trajectory.last().unwrap().pose;
    let moved = out
        .trajectory
        .iter()
        .map(|p| (p.pose.x - out.trajectory[0].pose.x).hypot(p.pose.y - out.trajectory[0].pose.y))
        .fold(0.0, f64::max);
    eprintln!("CCNY, 60 scans: tinySLAM moved up to {moved:.3} m, last pose {last:?}");
    assert!(moved > 0.05, "the matched laser moves ({moved} m)");
}
