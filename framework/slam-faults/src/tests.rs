use super::*;
use slam_io::LaserScan;

fn spec(text: &str) -> FaultSpec {
    FaultSpec::from_toml_str(text, "faults.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// 20 s of 50 Hz odometry driving a wavy arc (so every increment has x, y and θ) and 10 Hz
/// scans of 100 beams at 2 m.
fn synthetic() -> Log {
    let odometry = (0..=1000)
        .map(|k| {
            let t = k as f64 / 50.0;
            Odometry {
                stamp: 100.0 + t,
                pose: Pose2::new(
                    0.5 * t,
                    (0.3 * t).sin(),
                    normalize_angle(0.2 * t + 0.5 * t.sin()),
                ),
                speed: None,
            }
        })
        .collect();
    let scans = (0..200)
        .map(|k| {
            let stamp = 100.0 + k as f64 / 10.0;
            LaserScan {
                stamp,
                acquired: stamp,
                angle_min: -1.5,
                angle_increment: 0.03,
                range_min: 0.1,
                range_max: 10.0,
                ranges: vec![2.0; 100],
            }
        })
        .collect();
    Log {
        source: "synthetic".into(),
        scans,
        odometry,
        laser_offset: Pose2::IDENTITY,
        ..Default::default()
    }
}

fn sim_log(cfg: slam_sim::SimConfig) -> (Log, Vec<slam_core::StampedPose>) {
    let out = slam_sim::simulate(&cfg).unwrap();
    (out.log, out.ground_truth)
}

fn increments(o: &[Odometry]) -> Vec<Pose2> {
    o.windows(2)
        .map(|w| w[0].pose.between(&w[1].pose))
        .collect()
}

fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
    (a.x - b.x).abs() < tol
        && (a.y - b.y).abs() < tol
        && normalize_angle(a.theta - b.theta).abs() < tol
}

/// Odometry pose at `t`, linearly interpolated as the engine does.
fn odom_at(o: &[Odometry], t: f64) -> Pose2 {
    let i = o.partition_point(|s| s.stamp <= t).clamp(1, o.len() - 1);
    let (a, b) = (&o[i - 1], &o[i]);
    let f = ((t - a.stamp) / (b.stamp - a.stamp)).clamp(0.0, 1.0);
    a.pose.interpolate(&b.pose, f)
}

#[test]
fn a_stall_hides_the_motion_and_one_increment_catches_it_up() {
    let mut log = synthetic();
    let original = log.odometry.clone();
    let notes = apply(
        &mut log,
        &spec("[[fault]]\nkind = \"odometry_stall\"\nat = 5.0\nduration = 0.8\n"),
        0,
    )
    .unwrap();
    // Samples stamped 105.0 ..= 105.8 (41 of them at 50 Hz) repeat the one at 104.98.
    let inside: Vec<usize> = (0..original.len())
        .filter(|&k| (105.0..=105.8).contains(&original[k].stamp))
        .collect();
    let (i0, i1) = (inside[0], *inside.last().unwrap() + 1);
    assert_eq!(i1 - i0, 41);
    assert!(
        inside
            .iter()
            .all(|&k| log.odometry[k].pose == original[i0 - 1].pose)
    );
    let (got, want) = (increments(&log.odometry), increments(&original));
    // Every increment is as recorded except those inside (none) and exactly one catch-up.
    let changed: Vec<usize> = (0..got.len()).filter(|&k| got[k] != want[k]).collect();
    let catch_up: Vec<usize> = changed
        .iter()
        .copied()
        // A repeated pose gives an identity increment (to rounding).
        .filter(|&k| !close(&got[k], &Pose2::IDENTITY, 1e-12))
        .collect();
    assert_eq!(catch_up, vec![i1 - 1], "{changed:?}");
    assert!(changed.iter().all(|&k| (i0 - 1..i1).contains(&k)));
    let hidden = original[i0 - 1].pose.between(&original[i1].pose);
    assert!(close(&got[i1 - 1], &hidden, 1e-12));
    assert!(
        hidden.norm() > 0.4 && hidden.theta.abs() > 0.1,
        "{hidden:?}"
    );
    assert!(
        notes[0].contains("41 samples") && notes[0].contains("t = 5.0 s"),
        "{}",
        notes[0]
    );
    assert_eq!(log.notes, notes);
}

#[test]
fn a_dropout_removes_exactly_the_window() {
    let mut log = synthetic();
    let original = log.odometry.clone();
    apply(&mut log, &spec("[[fault]]\nkind = \"odometry_dropout\"\nat = 3\nduration = 1.5\ncount = 2\nevery = 10\n"), 0).unwrap();
    let outside = |t: f64| !((103.0..=104.5).contains(&t) || (113.0..=114.5).contains(&t));
    let kept: Vec<Odometry> = original
        .iter()
        .copied()
        .filter(|o| outside(o.stamp))
        .collect();
    assert_eq!(log.odometry, kept);
    assert_eq!(original.len() - kept.len(), 2 * 76);
}

#[test]
fn a_jump_moves_the_pose_once_and_keeps_later_increments() {
    let mut log = synthetic();
    let original = log.odometry.clone();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"odometry_jump\"\nat = 4\ndx = 0.3\ndy = -0.1\ndtheta = 0.2\n"),
        0,
    )
    .unwrap();
    let i0 = original.partition_point(|o| o.stamp < 104.0);
    assert_eq!(&log.odometry[..i0], &original[..i0]);
    let (a, b) = (original[i0].pose, log.odometry[i0].pose);
    assert!(close(
        &b,
        &Pose2::new(a.x + 0.3, a.y - 0.1, a.theta + 0.2),
        1e-12
    ));
    let (got, want) = (increments(&log.odometry), increments(&original));
    for k in i0..got.len() {
        assert!(close(&got[k], &want[k], 1e-9), "increment {k}");
    }
}

#[test]
fn zero_bias_is_bit_identical_and_a_bias_scales_and_drifts() {
    let mut log = synthetic();
    let original = log.odometry.clone();
    let zero = "[[fault]]\nkind = \"odometry_bias\"\nheading_drift = 0\ntranslation_scale = 0\nrotation_scale = 0\n";
    let notes = apply(&mut log, &spec(zero), 0).unwrap();
    assert_eq!(log.odometry, original);
    assert!(notes[0].contains("0 increments"), "{}", notes[0]);

    // Scale only: every increment's translation × 1.1, rotation × 0.9, from the first pose.
    apply(&mut log, &spec("[[fault]]\nkind = \"odometry_bias\"\nheading_drift = 0\ntranslation_scale = 0.1\nrotation_scale = -0.1\n"), 0).unwrap();
    assert_eq!(log.odometry[0], original[0]);
    let (got, want) = (increments(&log.odometry), increments(&original));
    for (g, w) in got.iter().zip(&want) {
        assert!(close(
            g,
            &Pose2::new(1.1 * w.x, 1.1 * w.y, 0.9 * w.theta),
            1e-12
        ));
    }
    // Drift only, from t = 10 s: the heading at the end is 10 s × 0.02 rad/s off, the poses
    // before the window untouched.
    let mut log = synthetic();
    apply(&mut log, &spec("[[fault]]\nkind = \"odometry_bias\"\nat = 10\nheading_drift = 0.02\ntranslation_scale = 0\nrotation_scale = 0\n"), 0).unwrap();
    let i0 = original.partition_point(|o| o.stamp < 110.0);
    assert_eq!(&log.odometry[..i0], &original[..i0]);
    let off = normalize_angle(
        log.odometry.last().unwrap().pose.theta - original.last().unwrap().pose.theta,
    );
    // 0.02 rad/s over the increments ending at or after 110 s (from the sample before).
    let span = original.last().unwrap().stamp - original[i0 - 1].stamp;
    assert!((off - 0.02 * span).abs() < 1e-9, "{off} {span}");
}

#[test]
fn decimation_keeps_every_kth_scan() {
    let mut log = synthetic();
    let stamps: Vec<f64> = log.scans.iter().map(|s| s.stamp).collect();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"scan_decimation\"\nkeep_every = 3\n"),
        0,
    )
    .unwrap();
    let kept: Vec<f64> = log.scans.iter().map(|s| s.stamp).collect();
    assert_eq!(kept, stamps.iter().copied().step_by(3).collect::<Vec<_>>());
    // In a window only: scans before and after it stay.
    let mut log = synthetic();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"scan_decimation\"\nat = 5\nduration = 2.95\nkeep_every = 5\n"),
        0,
    )
    .unwrap();
    assert_eq!(log.scans.len(), 200 - 30 + 6);
}

/// `hit` of `n` trials lies within 5 standard deviations of a binomial(n, p) mean.
fn binomial_ok(hit: usize, n: usize, p: f64) -> bool {
    let (mean, sd) = (n as f64 * p, (n as f64 * p * (1.0 - p)).sqrt());
    (hit as f64 - mean).abs() <= 5.0 * sd
}

#[test]
fn dropped_scans_follow_their_probability_or_a_block() {
    let mut log = synthetic();
    let original = log.scans.clone();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"dropped_scans\"\nprobability = 0.3\n"),
        7,
    )
    .unwrap();
    let dropped = original.len() - log.scans.len();
    assert!(binomial_ok(dropped, 200, 0.3), "{dropped}");
    assert!(log.scans.iter().all(|s| original.contains(s)));
    let mut log = synthetic();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"dropped_scans\"\nat = 2\nduration = 1.95\nprobability = 1\n"),
        7,
    )
    .unwrap();
    let want: Vec<LaserScan> = original
        .iter()
        .filter(|s| !(102.0..=103.95).contains(&s.stamp))
        .cloned()
        .collect();
    assert_eq!(log.scans, want);
}

#[test]
fn beam_faults_hit_a_binomial_fraction_with_the_right_readings() {
    let mut log = synthetic();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"max_range_beams\"\nprobability = 0.2\n"),
        3,
    )
    .unwrap();
    let beams: Vec<f32> = log.scans.iter().flat_map(|s| s.ranges.clone()).collect();
    let hit = beams.iter().filter(|&&r| r != 2.0).count();
    assert!(
        binomial_ok(hit, beams.len(), 0.2),
        "{hit} of {}",
        beams.len()
    );
    assert!(beams.iter().all(|&r| r == 2.0 || r > 10.0));

    let mut log = synthetic();
    let notes = apply(&mut log, &spec("[[fault]]\nkind = \"spurious_short_beams\"\nprobability = 0.05\nmin_range = 0.1\nmax_range = 0.4\n"), 3).unwrap();
    let beams: Vec<f32> = log.scans.iter().flat_map(|s| s.ranges.clone()).collect();
    let short: Vec<f32> = beams.iter().copied().filter(|&r| r != 2.0).collect();
    assert!(
        binomial_ok(short.len(), beams.len(), 0.05),
        "{}",
        short.len()
    );
    assert!(short.iter().all(|&r| (0.1..0.4).contains(&r)));
    // Spread over the interval, not one value.
    let mean = short.iter().sum::<f32>() / short.len() as f32;
    assert!((mean - 0.25).abs() < 0.02, "{mean}");
    assert!(
        notes[0].contains(&format!("{} of 20000 beams", short.len())),
        "{}",
        notes[0]
    );
}

const RANDOM: &str = "[[fault]]\nkind = \"dropped_scans\"\nprobability = 0.1\n[[fault]]\nkind = \"max_range_beams\"\nprobability = 0.1\n[[fault]]\nkind = \"spurious_short_beams\"\n";

#[test]
fn same_seed_same_log_other_seed_other_log() {
    let run = |seed: u64| {
        let mut log = synthetic();
        let notes = apply(&mut log, &spec(RANDOM), seed).unwrap();
        (log.scans, notes)
    };
    assert_eq!(run(5), run(5));
    let (a, b) = (run(5).0, run(6).0);
    assert_ne!(a, b);
    // Each fault draws from its own stream: the scans the first one drops do not depend on
    // what follows it in the file.
    let mut one = synthetic();
    apply(
        &mut one,
        &spec(RANDOM.split("[[fault]]\nkind = \"max").next().unwrap()),
        5,
    )
    .unwrap();
    let stamps = |s: &[LaserScan]| s.iter().map(|s| s.stamp).collect::<Vec<_>>();
    assert_eq!(stamps(&one.scans), stamps(&a));
}

#[test]
fn a_scan_delay_is_undone_by_reading_odometry_that_much_earlier() {
    let mut log = synthetic();
    let original = log.odometry.clone();
    apply(
        &mut log,
        &spec("[[fault]]\nkind = \"scan_delay\"\ndelay = 0.15\n"),
        0,
    )
    .unwrap();
    assert!(
        log.scans.iter().all(|s| s.acquired == s.stamp),
        "scan stamps stay"
    );
    for s in &log.scans[1..150] {
        // What the faulty log gives at the scan's time: the pose 0.15 s later.
        assert!(close(
            &odom_at(&log.odometry, s.acquired),
            &odom_at(&original, s.acquired + 0.15),
            1e-9
        ));
        // `--scan-delay 0.15` reads it 0.15 s earlier: the true pose again.
        assert!(close(
            &odom_at(&log.odometry, s.acquired - 0.15),
            &odom_at(&original, s.acquired),
            1e-9
        ));
    }
}

#[test]
fn turns_are_found_at_their_start_in_the_simulator() {
    // Office: six corners turned in place at 1 rad/s (the last one back to the start).
    let (log, gt) = sim_log(slam_sim::SimConfig::default());
    let turns = fastest_turns(&log.odometry, 3, 5.8);
    assert_eq!(turns.len(), 3);
    assert!(turns.windows(2).all(|w| w[1] - w[0] >= 5.8));
    // Each is where the ground truth starts to turn: still 0.2 s before, turning 0.3 s after.
    let heading_rate = |t: f64| {
        let (a, b) = (odom_at_gt(&gt, t - 0.05), odom_at_gt(&gt, t + 0.05));
        normalize_angle(b.theta - a.theta).abs() / 0.1
    };
    for &t in &turns {
        assert!(
            heading_rate(t - 0.2) < 0.05,
            "{t}: {}",
            heading_rate(t - 0.2)
        );
        assert!(
            heading_rate(t + 0.3) > 0.9,
            "{t}: {}",
            heading_rate(t + 0.3)
        );
    }
    // A stall there hides the first 0.8 s of each turn (odometry at 50 Hz: up to the last
    // sample in the window).
    let mut faulty = log.clone();
    let notes = apply(
        &mut faulty,
        &spec("[[fault]]\nkind = \"odometry_stall\"\n"),
        0,
    )
    .unwrap();
    assert!(notes[0].contains("at the 3 fastest turns"), "{}", notes[0]);
    for &t in &turns {
        let (a, b) = (
            odom_at(&faulty.odometry, t + 0.01),
            odom_at(&faulty.odometry, t + 0.77),
        );
        assert_eq!(a, b);
    }
    // No turns at all is an error, not a silent no-op.
    let mut straight = synthetic();
    for o in &mut straight.odometry {
        o.pose.theta = 0.0;
    }
    let e = apply(
        &mut straight,
        &spec("[[fault]]\nkind = \"odometry_stall\"\n"),
        0,
    )
    .unwrap_err();
    assert!(e.to_string().contains("no turns"), "{e}");
}

fn odom_at_gt(gt: &[slam_core::StampedPose], t: f64) -> Pose2 {
    let o: Vec<Odometry> = gt
        .iter()
        .map(|p| Odometry {
            stamp: p.stamp,
            pose: p.pose,
            speed: None,
        })
        .collect();
    odom_at(&o, t)
}

#[test]
fn faulty_sim_scans_keep_ground_truth_stamps() {
    let (log, gt) = sim_log(slam_sim::SimConfig {
        duration_s: Some(30.0),
        ..Default::default()
    });
    let all = "[[fault]]\nkind = \"scan_decimation\"\n[[fault]]\nkind = \"dropped_scans\"\n[[fault]]\nkind = \"scan_delay\"\n[[fault]]\nkind = \"odometry_jump\"\n[[fault]]\nkind = \"max_range_beams\"\n";
    let mut faulty = log.clone();
    let notes = apply(&mut faulty, &spec(all), 1).unwrap();
    assert_eq!(notes.len(), 5);
    assert!(faulty.scans.len() < log.scans.len() / 4);
    // Every scan left is a scan of the log, named by the stamp its ground truth has.
    for s in &faulty.scans {
        assert!(gt.iter().any(|p| p.stamp == s.stamp));
    }
    assert_eq!(faulty.laser_offset, log.laser_offset);
}

fn error_of(text: &str) -> String {
    let e = FaultSpec::from_toml_str(text, "faults.toml")
        .expect_err("invalid")
        .to_string();
    assert!(!e.contains('\n'), "one line: {e}");
    e
}

#[test]
fn bad_specs_are_one_line_errors_naming_file_line_and_key() {
    let cases = [
        (
            "[[fault]]\nkind = \"odometry_stall\"\ncolour = 1\n",
            "faults.toml:3:",
            "colour",
        ),
        (
            "[[fault]]\nkind = \"odometry_stall\"\ndx = 0.1\n",
            "faults.toml:3:",
            "`dx` does not apply to odometry_stall",
        ),
        (
            "[[fault]]\nkind = \"max_range_beams\"\nprobability = 2\n",
            "faults.toml:3:",
            "`probability` must be in [0, 1]",
        ),
        (
            "[[fault]]\nkind = \"wheel_fire\"\n",
            "faults.toml:2:",
            "unknown fault kind `wheel_fire`",
        ),
        (
            "[[fault]]\nkind = \"odometry_stall\"\nat = \"later\"\n",
            "faults.toml:3:",
            "`at`",
        ),
        (
            "[[fault]]\nkind = \"dropped_scans\"\ncount = 2\nduration = 1\n",
            "faults.toml:3:",
            "needs `every`",
        ),
        (
            "[[fault]]\nkind = \"odometry_dropout\"\nat = 1\ncount = 2\nevery = 1\n",
            "faults.toml:5:",
            "longer than `duration`",
        ),
        (
            "[[fault]]\nkind = \"scan_decimation\"\nkeep_every = 1\n",
            "faults.toml:3:",
            "keep_every",
        ),
        (
            "[[fault]]\nkind = \"scan_delay\"\nat = 3\n",
            "faults.toml:3:",
            "`at` does not apply to scan_delay",
        ),
        ("[[fault]]\ndelay = 0.1\n", "faults.toml:1:", "kind"),
        ("", "faults.toml:1:1:", "no faults"),
    ];
    for (text, at, needle) in cases {
        let e = error_of(text);
        assert!(
            e.starts_with(at) && e.contains(needle),
            "expected `{at}` and `{needle}` in: {e}"
        );
    }
    let e = FaultSpec::from_file("no/such/faults.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("no/such/faults.toml"), "{e}");
}

#[test]
fn a_fault_outside_the_log_is_an_error() {
    let mut log = synthetic();
    let e = apply(
        &mut log,
        &spec("[[fault]]\nkind = \"odometry_jump\"\nat = 500\n"),
        0,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("faults.toml fault 1/1 odometry_jump") && e.contains("after the end of the log"),
        "{e}"
    );
}

#[test]
fn canonical_text_ignores_spelling_and_sees_values() {
    let a = spec("# stall\n[[fault]]\nkind = \"odometry_stall\"\n");
    let b =
        spec("[[fault]]\nduration = 0.8\nkind = \"odometry_stall\"\nat = \"turns\"\ncount = 3\n");
    let c = spec("[[fault]]\nkind = \"odometry_stall\"\nduration = 0.9\n");
    assert_eq!(a.canonical(), b.canonical());
    assert_ne!(a.canonical(), c.canonical());
    assert_eq!(
        a.canonical(),
        "odometry_stall at=turns count=3 every=- duration=0.8\n"
    );
}
