//! Every real log of the shared datasets loads with the documented counts, and the three
//! encodings of the ACES log (ROS1 bag, ROS2 MCAP, CARMEN export) agree.

use slam_core::datasets::require_dataset;
use slam_io::{BeamAngles, Detect, Log, ReadOptions, read_log};
use std::sync::OnceLock;

/// The ACES bag is compared against three times; read it once per test binary.
fn aces_bag_log() -> &'static Log {
    static ACES: OnceLock<Log> = OnceLock::new();
    ACES.get_or_init(|| load("bags/benchmark/aces.orig.bag"))
}

fn load(rel: &str) -> Log {
    let p = require_dataset(rel);
    // The reader's own tests read what the log holds, without the corrections.
    read_log(&p, &ReadOptions::as_recorded()).unwrap_or_else(|e| panic!("{e}"))
}

fn assert_sorted(log: &Log) {
    assert!(
        log.scans.windows(2).all(|w| w[0].stamp <= w[1].stamp),
        "scans not sorted"
    );
    assert!(
        log.odometry.windows(2).all(|w| w[0].stamp <= w[1].stamp),
        "odometry not sorted"
    );
}

/// Counts, beams, range_max and laser x-offset of one benchmark bag.
fn check_bag(
    log: &Log,
    rel: &str,
    scans: usize,
    odom: usize,
    beams: usize,
    range_max: f32,
    x_offset: f64,
) {
    assert_eq!(log.scans.len(), scans, "{rel} scans");
    assert_eq!(log.odometry.len(), odom, "{rel} odometry");
    assert!(
        log.scans.iter().all(|s| s.ranges.len() == beams),
        "{rel} beams"
    );
    assert!(
        log.scans.iter().all(|s| s.range_max == range_max),
        "{rel} range_max"
    );
    assert!(
        (log.laser_offset.x - x_offset).abs() < 1e-12,
        "{rel} offset {:?}",
        log.laser_offset
    );
    assert!(log.laser_offset.y.abs() < 1e-12 && log.laser_offset.theta.abs() < 1e-12);
    // The converter's FLASER convention: −π/2 in π/(n−1) steps.
    let s = &log.scans[0];
    assert!((s.angle_min + std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    assert!((s.angle_increment - std::f64::consts::PI / (beams - 1) as f64).abs() < 1e-6);
    assert_sorted(log);
}

#[test]
fn aces_bag() {
    check_bag(aces_bag_log(), "aces", 7374, 7375, 180, 50.0, 0.0);
}

#[test]
fn fr079_bag_has_laser_offset() {
    check_bag(
        &load("bags/benchmark/fr079.orig.bag"),
        "fr079",
        4934,
        8951,
        360,
        80.0,
        0.04,
    );
}

#[test]
fn intel_bag() {
    let log = load("bags/benchmark/intel.orig.bag");
    check_bag(&log, "intel", 13631, 26915, 180, 80.0, 0.0);
    let span = log.scans.last().unwrap().stamp - log.scans[0].stamp;
    assert!((span - 2691.3).abs() < 0.1, "span {span}");
}

#[test]
fn mit_killian_bag() {
    let log = load("bags/benchmark/mit-killian.clf2bag.bag");
    check_bag(&log, "mit-killian", 17480, 17480, 180, 80.0, 0.0);
    // Regenerated stamps 1e9 + i·0.1 s.
    assert!((log.scans[1].stamp - log.scans[0].stamp - 0.1).abs() < 1e-6);
}

#[test]
fn ccny_bag_with_broken_index_is_recovered() {
    let log = load("bags/ccny_laser_scan_matcher_demo.bag");
    assert_eq!(log.scans.len(), 360);
    assert!(log.scans.iter().all(|s| s.ranges.len() == 681));
    assert!(log.odometry.is_empty());
    let s = &log.scans[0];
    assert!((s.angle_min + 2.0862).abs() < 1e-3, "{}", s.angle_min);
    assert!((s.range_min - 0.02).abs() < 1e-6 && (s.range_max - 5.6).abs() < 1e-5);
    let span = log.scans.last().unwrap().stamp - s.stamp;
    assert!((span - 35.8).abs() < 0.1, "span {span}");
    assert!(
        log.notes
            .iter()
            .any(|n| n.contains("index was inconsistent") && n.contains("rebuilt")),
        "{:?}",
        log.notes
    );
    assert!(
        log.notes.iter().any(|n| n.contains("no odometry")),
        "{:?}",
        log.notes
    );
    assert_sorted(&log);
}

fn assert_same_log(a: &Log, b: &Log) {
    assert_eq!(a.scans, b.scans);
    assert_eq!(a.odometry, b.odometry);
    assert_eq!(a.laser_offset, b.laser_offset);
}

#[test]
fn aces_mcap_equals_ros1_bag() {
    let bag = aces_bag_log();
    let dir = load("bags/derived/aces_ros2");
    let file = load("bags/derived/aces_ros2/aces_ros2.mcap");
    assert_eq!(dir.scans.len(), 7374);
    assert_same_log(bag, &dir);
    assert_same_log(bag, &file);
}

#[test]
fn aces_carmen_export_equals_ros1_bag() {
    let bag = aces_bag_log();
    let txt = load("derived/aces.from-bag.log.gz");
    assert_eq!(txt.scans.len(), bag.scans.len());
    assert_eq!(txt.odometry.len(), bag.odometry.len());
    for (i, (a, b)) in bag.scans.iter().zip(&txt.scans).enumerate() {
        assert!(
            (a.stamp - b.stamp).abs() < 1e-6,
            "scan {i} stamp {} vs {}",
            a.stamp,
            b.stamp
        );
        assert_eq!(a.ranges, b.ranges, "scan {i} ranges");
        assert!((a.angle_min - b.angle_min).abs() < 1e-6, "scan {i}");
        assert!(
            (a.angle_increment - b.angle_increment).abs() < 1e-6,
            "scan {i}"
        );
        assert_eq!(a.range_max, b.range_max);
        // range_min is the one field CARMEN does not carry (0 by convention; 0.1 in the bag).
        assert_eq!(b.range_min, 0.0);
    }
    for (i, (a, b)) in bag.odometry.iter().zip(&txt.odometry).enumerate() {
        assert!((a.stamp - b.stamp).abs() < 1e-6, "odom {i}");
        assert!(
            (a.pose.x - b.pose.x).abs() < 1e-6 && (a.pose.y - b.pose.y).abs() < 1e-6,
            "odom {i}"
        );
        assert!(
            slam_core::normalize_angle(a.pose.theta - b.pose.theta).abs() < 1e-6,
            "odom {i}"
        );
    }
}

#[test]
fn carmen_exports_of_fr079_and_intel() {
    for (rel, scans, odom, beams) in [
        ("derived/fr079.from-bag.log.gz", 4934, 8951, 360),
        ("derived/intel.from-bag.log.gz", 13631, 26915, 180),
    ] {
        let log = load(rel);
        assert_eq!(log.scans.len(), scans, "{rel}");
        assert_eq!(log.odometry.len(), odom, "{rel}");
        assert!(log.scans.iter().all(|s| s.ranges.len() == beams), "{rel}");
        assert_sorted(&log);
    }
}

#[test]
fn carmen_corrected_logs() {
    let table = [
        ("acapulco", 861, 181, 12142),
        ("aces", 440, 180, 7814),
        ("belgioioso", 395, 361, 4442),
        ("edmonton", 340, 180, 6351),
        ("fhw", 488, 180, 13935),
        ("freiburg-079", 4791, 360, 9725),
        ("freiburg-101", 292, 360, 4569),
        ("freiburg-campus", 2008, 360, 17691),
        ("infinite-corridor", 1941, 180, 18191),
        ("intel", 910, 180, 14541),
        ("orebro", 237, 181, 255),
        ("seattle", 241, 361, 19311),
    ];
    let mut range_max = std::collections::HashMap::new();
    for (name, scans, beams, odom) in table {
        let rel = format!("carmen/corrected/{name}-corrected.log.gz");
        let log = load(&rel);
        range_max.insert(name, log.scans[0].range_max);
        assert_eq!(log.scans.len(), scans, "{rel}");
        assert_eq!(log.odometry.len(), odom, "{rel}");
        assert!(log.scans.iter().all(|s| s.ranges.len() == beams), "{rel}");
        let s = &log.scans[0];
        assert_eq!(s.angle_min, -std::f64::consts::FRAC_PI_2);
        assert_eq!(s.angle_increment, std::f64::consts::PI / (beams - 1) as f64);
        assert_sorted(&log);
        assert!(
            log.notes.iter().any(|n| n.contains("range_max")),
            "{rel}: {:?}",
            log.notes
        );
        assert!(
            log.notes
                .iter()
                .all(|n| !n.contains("unknown message types")),
            "{rel}: {:?}",
            log.notes
        );
    }
    // PARAM robot_front_laser_max sets FLASER range_max; 80 m without it.
    assert_eq!(range_max["freiburg-079"], 80.99);
    assert_eq!(range_max["edmonton"], 10.0);
    assert_eq!(range_max["intel"], 80.0);
}

#[test]
fn max_scans_keeps_one_odometry_sample_past_the_last_scan() {
    let p = require_dataset("bags/benchmark/aces.orig.bag");
    let opts = ReadOptions {
        max_scans: Some(100),
        ..ReadOptions::as_recorded()
    };
    let log = read_log(&p, &opts).unwrap();
    assert_eq!(log.scans.len(), 100);
    let last = log.scans[99].stamp;
    let n = log.odometry.len();
    assert!(log.odometry[n - 1].stamp > last);
    assert!(log.odometry[n - 2].stamp <= last);
    let full = aces_bag_log();
    assert_eq!(&full.scans[..100], &log.scans[..]);
    assert_eq!(&full.odometry[..n], &log.odometry[..]);
}

#[test]
fn a_time_window_keeps_its_scans_and_the_odometry_around_them() {
    let full = aces_bag_log();
    let t0 = full.scans[0].stamp;
    let window: slam_io::TimeWindow = "300..600".parse().unwrap();
    let opts = ReadOptions {
        time_window: Some(window),
        ..ReadOptions::as_recorded()
    };
    let log = read_log(&require_dataset("bags/benchmark/aces.orig.bag"), &opts).unwrap();
    let inside: Vec<_> = full
        .scans
        .iter()
        .filter(|s| (300.0..600.0).contains(&(s.stamp - t0)))
        .cloned()
        .collect();
    assert!(inside.len() > 500, "{} scans in 300..600 s", inside.len());
    assert_eq!(log.scans, inside);
    let (first, last) = (log.scans[0].stamp, log.scans.last().unwrap().stamp);
    let n = log.odometry.len();
    assert!(log.odometry[0].stamp <= first && log.odometry[1].stamp > first);
    assert!(log.odometry[n - 1].stamp > last && log.odometry[n - 2].stamp <= last);
    assert!(full.odometry.windows(n).any(|w| w == &log.odometry[..]));
    for bad in ["300", "600..300", "-1..5", "a..b", "0..inf"] {
        assert!(bad.parse::<slam_io::TimeWindow>().is_err(), "{bad}");
    }
    assert_eq!(
        "..5".parse::<slam_io::TimeWindow>().unwrap(),
        slam_io::TimeWindow {
            start: 0.0,
            end: 5.0
        }
    );
}

#[test]
fn topic_options_are_checked() {
    // The small uncompressed bag keeps this fast.
    let p = require_dataset("bags/ccny_laser_scan_matcher_demo.bag");
    let opts = ReadOptions {
        odom_topic: Some("/scan".into()),
        ..Default::default()
    };
    let e = read_log(&p, &opts).unwrap_err().to_string();
    assert!(
        e.contains("ccny_laser_scan_matcher_demo.bag") && e.contains("not nav_msgs/Odometry"),
        "{e}"
    );
    let opts = ReadOptions {
        scan_topic: Some("/nope".into()),
        ..Default::default()
    };
    let e = read_log(&p, &opts).unwrap_err().to_string();
    assert!(
        e.contains("not found") && e.contains("/scan [sensor_msgs/LaserScan] (360)"),
        "{e}"
    );
    let opts = ReadOptions {
        scan_topic: Some("scan".into()),
        odom_topic: None,
        max_scans: Some(3),
        time_window: None,
        direction_from_twist: Detect::Off,
        acquisition_order: Detect::Off,
        beam_angles: BeamAngles::Declared,
        scan_delay: Some(0.0),
        ignore_stamps: Detect::Off,
    };
    assert_eq!(read_log(&p, &opts).unwrap().scans.len(), 3);
}

/// The benchmark bags declare their 180 beams π/179 apart over ±90°, a converter's spread of
/// CARMEN lines that carry no angles; read by default (detected) or with `carmen`, they are
/// 1° apart from −90°, and nothing else changes.
#[test]
fn carmen_beam_angles_place_the_aces_beams_one_degree_apart() {
    let declared = |max_scans| ReadOptions {
        beam_angles: BeamAngles::Declared,
        max_scans,
        ..Default::default()
    };
    let path = require_dataset("bags/benchmark/aces.orig.bag");
    let recorded = read_log(&path, &declared(None)).unwrap();
    let s = &recorded.scans[0];
    // The bag stores f32 angles.
    assert!((s.angle_increment - std::f64::consts::PI / 179.0).abs() < 1e-7);
    let opts = ReadOptions {
        beam_angles: BeamAngles::Carmen,
        max_scans: Some(50),
        ..Default::default()
    };
    let carmen = read_log(&path, &opts).unwrap();
    assert!(
        carmen
            .notes
            .iter()
            .any(|n| n.contains("7374 of 7374 scans")),
        "{:?}",
        carmen.notes
    );
    let detected = read_log(&path, &ReadOptions::default()).unwrap();
    let detected = &detected;
    let d = detected
        .detections
        .iter()
        .find(|d| d.quirk == "beam_angles")
        .unwrap();
    assert!(
        d.applied && d.evidence.starts_with("all 7374 scans of 180 beams"),
        "{d:?}"
    );
    assert_eq!(
        detected.scans[0].angle_increment,
        std::f64::consts::PI / 180.0
    );
    // The CARMEN-syntax export of the same bag carries the angles as text: detected alike.
    let text = read_log(
        &require_dataset("derived/aces.from-bag.log.gz"),
        &ReadOptions {
            max_scans: Some(50),
            ..Default::default()
        },
    )
    .unwrap();
    for (a, b) in text.scans.iter().zip(&detected.scans) {
        assert_eq!(
            (a.angle_min, a.angle_increment),
            (b.angle_min, b.angle_increment)
        );
    }
    for (a, b) in carmen.scans.iter().zip(&recorded.scans) {
        assert_eq!(a.angle_min, -std::f64::consts::FRAC_PI_2);
        assert_eq!(a.angle_increment, std::f64::consts::PI / 180.0);
        assert_eq!((a.stamp, &a.ranges), (b.stamp, &b.ranges));
    }
}
