//! The CARMEN reader's documented conventions, on small hand-written logs.

use slam_io::{Detect, ReadOptions, read_log};
use std::f64::consts::{FRAC_PI_2, PI};

fn read(text: &str, opts: &ReadOptions) -> slam_io::Log {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("t.log");
    std::fs::write(&p, text).unwrap();
    read_log(&p, opts).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn flaser_angles_range_max_and_odometry_fallback() {
    // No ODOM lines: odometry comes from FLASER's second triple. Unknown types are counted.
    let log = read(
        "# comment\nPARAM robot_frontlaser_offset -0.04 nohost 0\n\
         FLASER 3 1.5 2.5 90.0 10 20 0.5 1 2 0.25 2.000000 h 2.0\n\
         TRUEPOS 1 2 3 4 5 6 1.0 h 1.0\nSYNC x\nNEFF 3\n\
         PARAM robot_front_laser_max 30 nohost 0\n\
         FLASER 3 1 1 1 10 20 0.5 3 4 0.5 1.000000 h 1.0\n",
        &ReadOptions::as_recorded(),
    );
    assert_eq!(log.scans.len(), 2);
    // Sorted by stamp: the second line (stamp 1.0) comes first.
    let (a, b) = (&log.scans[0], &log.scans[1]);
    assert_eq!((a.stamp, b.stamp), (1.0, 2.0));
    assert_eq!(a.angle_min, -FRAC_PI_2);
    assert_eq!(a.angle_increment, PI / 2.0);
    assert_eq!(
        b.ranges,
        vec![1.5, 2.5, 90.0],
        "ranges kept as recorded, even above range_max"
    );
    assert_eq!(b.range_max, 80.0, "default before the PARAM line");
    assert_eq!(a.range_max, 30.0, "PARAM robot_front_laser_max");
    assert_eq!(a.range_min, 0.0);
    assert_eq!(log.odometry.len(), 2);
    assert_eq!(
        (
            log.odometry[0].pose.x,
            log.odometry[0].pose.y,
            log.odometry[0].pose.theta
        ),
        (3.0, 4.0, 0.5)
    );
    assert_eq!(log.laser_offset, slam_core::Pose2::IDENTITY);
    let notes = log.notes.join(" | ");
    assert!(notes.contains("TRUEPOS (1)"), "{notes}");
    assert!(notes.contains("robot_frontlaser_offset -0.04"), "{notes}");
    assert!(
        notes.contains("odometry taken from the odometry triple of FLASER"),
        "{notes}"
    );
}

#[test]
fn odom_lines_win_and_equal_stamps_keep_file_order() {
    let log = read(
        "ODOM 1 0 0 0 0 0 0 h 0\nODOM 2 0 0 0 0 0 0 h 0\n\
         FLASER 2 1 1 0 0 0 9 9 9 0 h 0\nFLASER 2 2 2 0 0 0 9 9 9 0 h 0\n",
        &ReadOptions {
            ignore_stamps: Detect::Off,
            ..ReadOptions::default()
        },
    );
    assert_eq!(
        log.odometry.iter().map(|o| o.pose.x).collect::<Vec<_>>(),
        vec![1.0, 2.0]
    );
    assert_eq!(log.scans[0].ranges[0], 1.0);
    assert_eq!(log.scans[1].ranges[0], 2.0);
}

#[test]
fn acquisition_order_keeps_file_order_and_times_delayed_lines_earlier() {
    // The second scan line was delivered late: stamp 3.0 after the third line's 2.0.
    let text = "ODOM 0 0 0 0 0 0 0.0 h 0.0\nFLASER 2 1 1 0 0 0 9 9 9 1.0 h 1.0\n\
                ODOM 1 0 0 0 0 0 1.5 h 1.5\nFLASER 2 2 2 0 0 0 9 9 9 3.0 h 3.0\n\
                FLASER 2 3 3 0 0 0 9 9 9 2.0 h 2.0\nODOM 2 0 0 0 0 0 2.5 h 2.5\n";
    let by_stamp = read(
        text,
        &ReadOptions {
            acquisition_order: Detect::Off,
            ..Default::default()
        },
    );
    let ranges = |log: &slam_io::Log| log.scans.iter().map(|s| s.ranges[0]).collect::<Vec<_>>();
    assert_eq!(ranges(&by_stamp), vec![1.0, 3.0, 2.0]);
    // Read by stamp, the reader still says what it noticed.
    assert!(
        by_stamp.notes.iter().any(|n| n
            .starts_with("acquisition_order (off): not applied — 1 of 3 scans are stamped later")),
        "{:?}",
        by_stamp.notes
    );
    // The default detects the late stamp and reads in file order, as `on` does.
    let ordered = read(text, &ReadOptions::default());
    assert!(
        ordered
            .detections
            .iter()
            .any(|d| d.quirk == "acquisition_order" && d.applied)
    );
    let forced = read(
        text,
        &ReadOptions {
            acquisition_order: Detect::On,
            ..Default::default()
        },
    );
    assert_eq!(
        forced.scans.iter().map(|s| s.acquired).collect::<Vec<_>>(),
        ordered.scans.iter().map(|s| s.acquired).collect::<Vec<_>>()
    );
    assert_eq!(ranges(&ordered), vec![1.0, 2.0, 3.0]);
    let stamps: Vec<f64> = ordered.scans.iter().map(|s| s.stamp).collect();
    let acquired: Vec<f64> = ordered.scans.iter().map(|s| s.acquired).collect();
    assert_eq!(stamps, vec![1.0, 3.0, 2.0], "stamps as recorded");
    assert_eq!(
        acquired,
        vec![1.0, 1.5, 2.0],
        "between its neighbours, before its stamp"
    );
    assert!(
        ordered
            .notes
            .iter()
            .any(|n| n.contains("1 of 3 scans and 0 of 3 odometry"))
    );
}

#[test]
fn robotlaser1_gives_laser_offset_and_robot_pose() {
    // Robot at (1, 2, π/2); laser 0.1 m ahead of it → laser at (1, 2.1, π/2).
    let line = "ROBOTLASER1 0 -1.57 3.14 0.0174 40 0.01 0 2 3.5 4.5 1 0.7 1 2.1 1.5707963267948966 1 2 1.5707963267948966 0 0 0.5 0.3 0 5.5 h 5.5\n";
    let log = read(line, &ReadOptions::default());
    let s = &log.scans[0];
    assert_eq!(
        (s.angle_min, s.angle_increment, s.range_max, s.stamp),
        (-1.57, 0.0174, 40.0, 5.5)
    );
    assert_eq!(s.ranges, vec![3.5, 4.5]);
    assert!((log.laser_offset.x - 0.1).abs() < 1e-12 && log.laser_offset.y.abs() < 1e-12);
    assert_eq!(log.odometry.len(), 1);
    assert_eq!(log.odometry[0].pose.x, 1.0);
}

#[test]
fn several_laser_types_need_a_choice() {
    let text = "FLASER 2 1 1 0 0 0 0 0 0 1 h 1\nRAWLASER1 0 -1.5 3.1 1.5 50 0.01 0 2 1 1 0 1 h 1\n";
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("two.log");
    std::fs::write(&p, text).unwrap();
    let e = read_log(&p, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("several laser message types") && e.contains("FLASER (1)"),
        "{e}"
    );
    let opts = ReadOptions {
        scan_topic: Some("RAWLASER1".into()),
        ..Default::default()
    };
    let log = read_log(&p, &opts).unwrap();
    assert_eq!(log.scans[0].angle_increment, 1.5);
    assert!(log.odometry.is_empty());
}

/// A corrected log that prints every stamp as 0: FLASER lines with robot pose (first triple)
/// and odometry (second triple), ODOM lines that cannot be matched to them.
const ZERO_STAMPS: &str = "ODOM 5 5 5 0 0 0 0 h 0\n\
    FLASER 2 1 1 0.1 0 0 0 0 0 0 h 0\n\
    FLASER 2 2 2 0.2 0 0 3 0 0 0 h 0\n\
    ODOM 6 6 6 0 0 0 0 h 0\n\
    FLASER 2 3 3 0.3 0 0.5 3 0 2 0 h 0\n\
    FLASER 2 4 4 0.4 0 0.5 3.1 0 2 0 h 0\n";

#[test]
fn unusable_stamps_are_ignored_with_the_odometry_of_the_laser_lines() {
    let log = read(ZERO_STAMPS, &ReadOptions::default());
    let d = log
        .detections
        .iter()
        .find(|d| d.quirk == "ignore_stamps")
        .expect("detection recorded");
    assert!(d.applied, "{}", d.note());
    assert!(
        d.evidence.starts_with("3 of 3 consecutive scans repeat"),
        "{}",
        d.evidence
    );
    // File order, and the odometry each line carries.
    let first_beam: Vec<f32> = log.scans.iter().map(|s| s.ranges[0]).collect();
    assert_eq!(first_beam, vec![1.0, 2.0, 3.0, 4.0]);
    let odom_x: Vec<f64> = log.odometry.iter().map(|o| o.pose.x).collect();
    assert_eq!(odom_x, vec![0.0, 3.0, 3.0, 3.1]);
    // The clock: at least 1 s per scan, at most 0.5 m/s and 0.5 rad/s.
    let t: Vec<f64> = log.scans.iter().map(|s| s.stamp).collect();
    let expect = [0.0, 6.0, 10.0, 11.0];
    for (got, want) in t.iter().zip(expect) {
        assert!(
            (got - want).abs() < 1e-9,
            "clock {t:?}, expected {expect:?}"
        );
    }
    for (s, o) in log.scans.iter().zip(&log.odometry) {
        assert_eq!((s.acquired, o.stamp), (s.stamp, s.stamp));
    }
    // The robot poses the lines record, on the same clock.
    let recorded: Vec<(f64, f64)> = log
        .recorded_poses
        .iter()
        .map(|p| (p.stamp, p.pose.x))
        .collect();
    assert_eq!(recorded.len(), 4);
    assert_eq!(recorded[3].1, 0.4);
    assert!((recorded[3].0 - 11.0).abs() < 1e-9);
    let notes = log.notes.join(" | ");
    assert!(notes.contains("2 ODOM lines not used"), "{notes}");
    assert!(
        notes.contains("scan delay") || notes.contains("scan_delay"),
        "{notes}"
    );
}

#[test]
fn usable_stamps_are_kept_and_off_keeps_zero_stamps() {
    let ordered = "ODOM 0 0 0 0 0 0 0.5 h 0\nFLASER 2 1 1 0 0 0 9 9 9 1.0 h 0\n\
                   FLASER 2 1 1 0 0 0 9 9 9 2.0 h 0\nODOM 1 0 0 0 0 0 2.5 h 0\n";
    let log = read(ordered, &ReadOptions::default());
    let d = log
        .detections
        .iter()
        .find(|d| d.quirk == "ignore_stamps")
        .unwrap();
    assert!(!d.applied, "{}", d.note());
    assert_eq!(log.scans[1].stamp, 2.0);
    assert_eq!(log.odometry.len(), 2, "ODOM lines used");
    let off = read(
        ZERO_STAMPS,
        &ReadOptions {
            ignore_stamps: Detect::Off,
            ..ReadOptions::default()
        },
    );
    assert!(off.scans.iter().all(|s| s.stamp == 0.0));
    assert_eq!(off.odometry.len(), 2, "ODOM lines used as asked");
}

#[test]
fn unusable_stamps_without_laser_odometry_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("raw.log");
    std::fs::write(
        &p,
        "ODOM 0 0 0 0 0 0 0 h 0\n\
         RAWLASER1 0 -1.5 3 1.5 50 0.01 0 2 1 1 0 0 h 0\n\
         RAWLASER1 0 -1.5 3 1.5 50 0.01 0 2 1 1 0 0 h 0\n",
    )
    .unwrap();
    let e = read_log(&p, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("raw.log"), "{e}");
    assert!(e.contains("RAWLASER1 lines carry no odometry pose"), "{e}");
    assert!(!e.contains('\n'), "one line: {e}");
}

#[test]
fn scans_far_apart_are_noted() {
    let line = |i: usize, x: f64| format!("FLASER 2 1 1 {x} 0 0 {x} 0 0 {i}.0 h 0\n");
    let far: String = (0..12).map(|i| line(i, i as f64)).collect();
    let near: String = (0..12).map(|i| line(i, 0.01 * i as f64)).collect();
    let note = |text: &str| {
        read(text, &ReadOptions::default())
            .notes
            .iter()
            .any(|n| n.starts_with("the scans are far apart: median 1.00 m"))
    };
    assert!(note(&far));
    assert!(!note(&near));
}
