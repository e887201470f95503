//! `slam inspect`: the figures of a small log, and one-line errors for malformed ones.

use std::process::Command;

mod common;
use common::slam;

fn output(cmd: &mut Command) -> (bool, String, String) {
    let out = cmd.output().expect("slam runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Ten FLASER scans of four readings 0.2 s apart, one 2 s gap before the eighth, one
/// reading beyond FLASER's range_max (a no-return) in every scan, and 21 ODOM lines 0.1 s
/// apart that end at 102 s, before the last three scans.
fn carmen_log() -> String {
    let mut text = String::from("# a fixture\nPARAM robot_front_laser_max 50\n");
    let mut t = 100.0;
    for k in 0..10 {
        if k == 7 {
            t += 1.8;
        }
        text.push_str(&format!(
            "FLASER 4 1.0 2.0 60.0 3.0 0 0 0 0 0 0 {t:.6} h {t:.6}\n"
        ));
        t += 0.2;
    }
    for k in 0..21 {
        let s = 100.0 + 0.1 * k as f64;
        text.push_str(&format!(
            "ODOM {:.2} 0 0 0.1 0 0 {s:.6} h {s:.6}\n",
            0.01 * k as f64
        ));
    }
    text
}

#[test]
fn inspect_counts_the_scans_beams_gaps_and_streams_of_a_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("fixture.log");
    std::fs::write(&log, carmen_log()).unwrap();
    let (ok, out, err) = output(slam().arg("inspect").arg(&log).arg("--as-recorded"));
    assert!(ok, "{err}");
    for want in [
        "CARMEN log",
        "FLASER [CARMEN text]: 10 messages",
        "ODOM [CARMEN text]: 21 messages",
        "PARAM [CARMEN text]: 1 messages",
        "scans: 10 over 3.6 s (100.000000 … 103.600000), 2.50 Hz",
        "beams per scan: 4 / 4 / 4",
        "readings: 30 hits (75.0 %), 10 no-returns (25.0 %), 0 invalid",
        "stamp gaps over 1 s: 1 (longest 2.000 s, before scan 7)",
        "odometry: 21 samples; 7 of 10 scans within its time span",
        "read in ",
    ] {
        assert!(out.contains(want), "{want:?} missing from:\n{out}");
    }
}

#[test]
fn a_malformed_log_is_one_line_naming_the_file_and_where() {
    let dir = tempfile::tempdir().unwrap();
    // A CARMEN line cut short: the file and the line.
    let log = dir.path().join("cut.log");
    let mut text = carmen_log();
    text.push_str("FLASER 4 1.0 2.0\n");
    std::fs::write(&log, &text).unwrap();
    let (ok, _, err) = output(slam().arg("inspect").arg(&log));
    let line = text.lines().count();
    assert!(!ok);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains(&format!("{}:{line}:", log.display())), "{err}");
    // A ROS1 bag whose first record is garbage: the file and the byte.
    let bag = dir.path().join("broken.bag");
    let mut bytes = b"#ROSBAG V2.0\n".to_vec();
    bytes.extend_from_slice(&[0xff; 64]);
    std::fs::write(&bag, &bytes).unwrap();
    let (ok, _, err) = output(slam().arg("inspect").arg(&bag));
    assert!(!ok);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains(&bag.display().to_string()) && err.contains("byte"),
        "{err}"
    );
}
