//! Independent check on real data: the odometry-only baseline of the benchmark logs against
//! their relations files, compared with the figures in `shared/datasets/README.md`
//! ("Odometry-only baseline … absolute translational error, mean: Intel 7.38 m, ACES 0.56 m,
//! FR079 6.51 m").
//!
//! The CARMEN text of `derived/<name>.from-bag.log.gz` is parsed here, not with the
//! framework's reader, so that the check does not depend on it.
//!
//! Two odometry trajectories are evaluated:
//! - *scan-time*: the odometry pose at each RAWLASER1 stamp, linearly interpolated between
//!   the ODOM lines around it (heading along the shorter arc) — one pose per scan, so every
//!   relation endpoint matches a pose exactly;
//! - *raw*: the ODOM samples themselves, where the Freiburg variant takes the ODOM line
//!   nearest each relation stamp (metricEvaluator fed the odometry as its SLAM log).
//!
//! Findings (recorded in the assertions): the README's three figures are reproduced to their
//! printed precision by the Freiburg variant on the *raw* ODOM samples (ACES 0.5632, Intel
//! 7.3764, FR079 6.5073). On the scan-time trajectory the Freiburg variant gives ACES 0.5490
//! and FR079 6.5040, i.e. 0.55 and 6.50 at `%.2f` — not the README's 0.56 and 6.51 — while the
//! Cartographer variant gives ACES 0.5608. The scan-time Freiburg values were cross-checked
//! with an independent Python script (same construction, written separately from this crate).

use std::io::{BufRead, BufReader};

use slam_core::datasets::require_dataset;
use slam_core::{Pose2, StampedPose, normalize_angle};
use slam_eval::{
    RelationsOptions, RelationsReport, RelationsVariant, UnmatchedPolicy, evaluate_relations,
    read_relations,
};

struct Log {
    odom: Vec<StampedPose>,
    scan_stamps: Vec<f64>,
}

/// Reads ODOM poses and RAWLASER1 stamps. Every message line ends with
/// `ipc_timestamp ipc_hostname logger_timestamp`, so the stamp is the third field from the end.
fn read_log(name: &str) -> Log {
    let path = require_dataset(&format!("derived/{name}.from-bag.log.gz"));
    let file = std::fs::File::open(&path).unwrap();
    let reader = BufReader::new(flate2::read::GzDecoder::new(file));
    let mut log = Log {
        odom: Vec::new(),
        scan_stamps: Vec::new(),
    };
    for line in reader.lines() {
        let line = line.unwrap();
        let f: Vec<&str> = line.split_ascii_whitespace().collect();
        let num = |s: &str| s.parse::<f64>().unwrap();
        match f.first() {
            Some(&"ODOM") => log.odom.push(StampedPose {
                stamp: num(f[f.len() - 3]),
                pose: Pose2::new(num(f[1]), num(f[2]), num(f[3])),
            }),
            Some(&"RAWLASER1") => log.scan_stamps.push(num(f[f.len() - 3])),
            _ => {}
        }
    }
    assert!(log.odom.windows(2).all(|w| w[0].stamp <= w[1].stamp));
    log
}

/// Odometry at time t: linear between the bracketing ODOM samples, clamped at the ends.
fn odom_at(odom: &[StampedPose], t: f64) -> Pose2 {
    let k = odom.partition_point(|p| p.stamp < t);
    if k == 0 {
        return odom[0].pose;
    }
    if k == odom.len() {
        return odom[k - 1].pose;
    }
    let (a, b) = (&odom[k - 1], &odom[k]);
    if b.stamp == t {
        return b.pose;
    }
    let u = (t - a.stamp) / (b.stamp - a.stamp);
    Pose2::new(
        a.pose.x + u * (b.pose.x - a.pose.x),
        a.pose.y + u * (b.pose.y - a.pose.y),
        normalize_angle(a.pose.theta + u * normalize_angle(b.pose.theta - a.pose.theta)),
    )
}

/// One odometry pose per scan, at the scan's stamp.
fn scan_time_odometry(log: &Log) -> Vec<StampedPose> {
    log.scan_stamps
        .iter()
        .map(|&t| StampedPose {
            stamp: t,
            pose: odom_at(&log.odom, t),
        })
        .collect()
}

struct Result3 {
    scan_freiburg: RelationsReport,
    scan_cartographer: RelationsReport,
    raw_freiburg: RelationsReport,
}

fn evaluate(name: &str, n_relations: usize) -> Result3 {
    let log = read_log(name);
    let rels = read_relations(require_dataset(&format!("relations/{name}.relations"))).unwrap();
    assert_eq!(rels.len(), n_relations);
    let scan_traj = scan_time_odometry(&log);
    let o = RelationsOptions::default();
    let scan_freiburg = evaluate_relations(&scan_traj, &rels, RelationsVariant::Freiburg, &o);
    let scan_cartographer =
        evaluate_relations(&scan_traj, &rels, RelationsVariant::Cartographer, &o);
    // As the tool: an ODOM line farther than 0.1 s is still used (with a warning there).
    let keep = RelationsOptions {
        unmatched: UnmatchedPolicy::UseNearest,
        ..o
    };
    let raw_freiburg = evaluate_relations(&log.odom, &rels, RelationsVariant::Freiburg, &keep);
    for rep in [&scan_freiburg, &scan_cartographer] {
        // One pose per scan and relation stamps are scan stamps: nothing is unmatched.
        assert_eq!(
            (rep.n_unmatched, rep.n_used),
            (0, n_relations),
            "{name}: {rep}"
        );
    }
    assert_eq!(raw_freiburg.n_used, n_relations);
    println!("{name}, odometry at scan stamps:\n{scan_freiburg}\n{scan_cartographer}");
    println!("{name}, raw ODOM samples:\n{raw_freiburg}");
    Result3 {
        scan_freiburg,
        scan_cartographer,
        raw_freiburg,
    }
}

/// `%.2f` of the value equals the printed figure.
fn prints_as(v: f64, printed: &str) -> bool {
    format!("{v:.2}") == printed
}

#[test]
fn aces_odometry_baseline() {
    let r = evaluate("aces", 1279);
    // README figure, 0.56 m: Freiburg variant on the raw ODOM samples.
    let raw = r.raw_freiburg.translation_abs.mean;
    assert!(prints_as(raw, "0.56"), "raw Freiburg {raw}");
    assert!((raw - 0.56325).abs() < 5e-5, "{raw}");
    // Scan-time odometry (the independent Python script: 0.549034, 0.560750).
    let f = &r.scan_freiburg;
    assert!((f.translation_abs.mean - 0.549034).abs() < 1e-6, "{f}");
    assert!(prints_as(f.translation_abs.mean, "0.55"));
    let c = &r.scan_cartographer;
    assert!((c.translation_abs.mean - 0.560750).abs() < 1e-6, "{c}");
    assert!(prints_as(c.translation_abs.mean, "0.56"));
    // The remaining figures (scan-time), to 4 decimals, from the same Python script.
    let want = [
        (&f.translation_abs, 0.5490, 2.6825),
        (&f.translation_sq, 7.4915, 45.8553),
        (&f.rotation_abs, 2.2153, 6.1773),
        (&f.rotation_sq, 43.0371, 226.6893),
        (&c.translation_abs, 0.5608, 2.7258),
        (&c.translation_sq, 7.7385, 47.1226),
        (&c.rotation_abs, 2.2153, 6.1773),
        (&c.rotation_sq, 43.0371, 226.6893),
    ];
    for (s, mean, std) in want {
        assert!(
            (s.mean - mean).abs() < 5e-5 && (s.std - std).abs() < 5e-5,
            "{s:?}"
        );
    }
}

#[test]
fn intel_odometry_baseline() {
    // 6 relations of intel.relations have t1 > t2.
    let r = evaluate("intel", 2984);
    assert!(prints_as(r.raw_freiburg.translation_abs.mean, "7.38"));
    assert!(prints_as(r.scan_freiburg.translation_abs.mean, "7.38"));
}

#[test]
fn fr079_odometry_baseline() {
    let r = evaluate("fr079", 1685);
    assert!(prints_as(r.raw_freiburg.translation_abs.mean, "6.51"));
    // Scan-time odometry prints 6.50, a hundredth below the README's figure.
    assert!(prints_as(r.scan_freiburg.translation_abs.mean, "6.50"));
}

/// Which frame the relations are motions of. FR079's laser sits 0.04 m ahead of the base
/// (`/tf_static`). Over the short relations (< 3 s) in which the robot turns by more than
/// 0.2 rad, where the two frames differ most, the odometry (a base-frame measurement,
/// independent of any SLAM result) agrees with the relations better once moved to the laser
/// than left at the base: the relations are motions of the laser. Measured, Freiburg variant,
/// mean over 450 relations: 0.0646 m at the base, 0.0602 m at the laser, 0.0748 m 0.04 m
/// behind the base.
#[test]
fn fr079_relations_are_motions_of_the_laser() {
    let log = read_log("fr079");
    let rels: Vec<_> = read_relations(require_dataset("relations/fr079.relations"))
        .unwrap()
        .into_iter()
        .filter(|r| (r.t2 - r.t1).abs() < 3.0 && r.motion.theta.abs() > 0.2)
        .collect();
    assert_eq!(rels.len(), 450);
    let scan_traj = scan_time_odometry(&log);
    let error_at = |x: f64| {
        let o = RelationsOptions {
            sensor_offset: Pose2::new(x, 0.0, 0.0),
            ..RelationsOptions::default()
        };
        evaluate_relations(&scan_traj, &rels, RelationsVariant::Freiburg, &o)
            .translation_abs
            .mean
    };
    let (behind, base, laser) = (error_at(-0.04), error_at(0.0), error_at(0.04));
    println!("behind {behind:.4}, base {base:.4}, laser {laser:.4}");
    assert!(
        laser < 0.95 * base && base < behind,
        "{behind} {base} {laser}"
    );
}
