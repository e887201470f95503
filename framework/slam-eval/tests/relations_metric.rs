//! Hand-computed cases for both variants of the relations metric and for the relations reader.

use slam_core::{Pose2, StampedPose};
use slam_eval::{
    EvalError, RelationsOptions, RelationsReport, RelationsVariant, UnmatchedPolicy,
    evaluate_relations, evaluate_relations_with_odometry, parse_relations, read_relations,
    relation_errors,
};

use RelationsVariant::{Cartographer, Freiburg};

fn sp(stamp: f64, x: f64, y: f64, theta_deg: f64) -> StampedPose {
    StampedPose {
        stamp,
        pose: Pose2::new(x, y, theta_deg.to_radians()),
    }
}

fn rels(text: &str) -> Vec<slam_eval::Relation> {
    parse_relations(text, "test.relations").unwrap_or_else(|e| panic!("{e}"))
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn angle_wraps_around_pi() {
    // Estimate turns to −179°, the relation says +179°: a 2° error, not 358°.
    let traj = [sp(1.0, 0.0, 0.0, 0.0), sp(2.0, 1.0, 0.0, -179.0)];
    let r = rels(&format!("1.0 2.0 1.0 0.0 0 0 0 {}\n", 179f64.to_radians()));
    let o = RelationsOptions::default();

    let f = evaluate_relations(&traj, &r, Freiburg, &o);
    assert!(close(f.rotation_abs.mean, 2.0, 1e-9), "{f}");
    assert!(close(f.rotation_sq.mean, 4.0, 1e-8));
    // Component difference: translations agree exactly.
    assert!(close(f.translation_abs.mean, 0.0, 1e-12));

    let c = evaluate_relations(&traj, &r, Cartographer, &o);
    assert!(close(c.rotation_abs.mean, 2.0, 1e-9), "{c}");
    // Composed error: t_s − R(θ_s − θ_g)·t_g = (1,0) − R(2°)(1,0), length 2·sin(1°).
    assert!(close(
        c.translation_abs.mean,
        2.0 * 1f64.to_radians().sin(),
        1e-12
    ));
    assert!(close(c.translation_abs.mean, 0.034904812874567, 1e-12));
}

#[test]
fn sensor_offset_evaluates_the_motion_of_the_laser() {
    // The base turns 90° on the spot; a laser 0.1 m ahead of it moves from (0.1, 0) to
    // (0, 0.1): in its first frame, (−0.1, 0.1) and 90°.
    let traj = [sp(1.0, 0.0, 0.0, 0.0), sp(2.0, 0.0, 0.0, 90.0)];
    let r = rels(&format!("1 2 -0.1 0.1 0 0 0 {}\n", 90f64.to_radians()));
    let laser = RelationsOptions {
        sensor_offset: Pose2::new(0.1, 0.0, 0.0),
        ..RelationsOptions::default()
    };
    for v in [Freiburg, Cartographer] {
        let at_laser = evaluate_relations(&traj, &r, v, &laser);
        assert!(
            close(at_laser.translation_abs.mean, 0.0, 1e-12),
            "{at_laser}"
        );
        assert!(close(at_laser.rotation_abs.mean, 0.0, 1e-9));
        let at_base = evaluate_relations(&traj, &r, v, &RelationsOptions::default());
        assert!(
            close(at_base.translation_abs.mean, 0.02f64.sqrt(), 1e-12),
            "{at_base}"
        );
    }
    // The report says where the poses were moved.
    let text = evaluate_relations(&traj, &r, Freiburg, &laser).to_string();
    assert!(
        text.contains("poses moved to the laser: p * (0.1, 0, 0 rad)"),
        "{text}"
    );
}

#[test]
fn relation_with_t1_after_t2_is_read_as_written() {
    // Pose at t=10 looks along +y; the pose at t=5 is 1 m ahead of it: A⁻¹·B = (1, 0, 0).
    let traj = [sp(5.0, 0.0, 1.0, 90.0), sp(10.0, 0.0, 0.0, 90.0)];
    let good = rels("10 5 1 0 0 0 0 0\n");
    let swapped = rels("10 5 -1 0 0 0 0 0\n");
    let o = RelationsOptions::default();
    for v in [Freiburg, Cartographer] {
        let g = evaluate_relations(&traj, &good, v, &o);
        assert_eq!(g.n_used, 1);
        assert!(close(g.translation_abs.mean, 0.0, 1e-12), "{v:?}: {g}");
        assert!(close(g.rotation_abs.mean, 0.0, 1e-12));
        // The motion of the reversed pair would be the inverse; error 2 m either way here.
        let s = evaluate_relations(&traj, &swapped, v, &o);
        assert!(close(s.translation_abs.mean, 2.0, 1e-12), "{v:?}: {s}");
    }
}

#[test]
fn missing_timestamps_are_counted_unmatched() {
    let traj = [
        sp(0.0, 0.0, 0.0, 0.0),
        sp(1.0, 1.0, 0.0, 0.0),
        sp(2.0, 2.0, 0.0, 0.0),
    ];
    // (1, 1.5): no pose within 0.1 s of 1.5, but inside the trajectory's span.
    // (2, 3):   3.0 lies 1 s after the last pose.
    // (0, 2.05): 2.05 is 0.05 s from a pose: matched by both.
    let r = rels("1 1.5 0.5 0 0 0 0 0\n2 3 1 0 0 0 0 0\n0 2.05 2.05 0 0 0 0 0\n");
    let o = RelationsOptions::default();

    let f = evaluate_relations(&traj, &r, Freiburg, &o);
    assert_eq!((f.n_relations, f.n_unmatched, f.n_used), (3, 2, 1));
    // The one used: nearest pose to 2.05 is x=2, so a 0.05 m error.
    assert!(close(f.translation_abs.mean, 0.05, 1e-12));

    let c = evaluate_relations(&traj, &r, Cartographer, &o);
    assert_eq!((c.n_unmatched, c.n_used), (1, 2));
    // Interpolated: x(1.5) = 1.5 → exact; 2.05 is clamped to x=2 → 0.05 m.
    assert!(close(c.translation_abs.mean, 0.025, 1e-12), "{c}");

    // The tools' own behaviour: use nearest (Freiburg; a tie goes to the earlier pose) or
    // clamped (Cartographer) poses anyway, still reporting how many were unmatched.
    let keep = RelationsOptions {
        unmatched: UnmatchedPolicy::UseNearest,
        ..o
    };
    let fk = evaluate_relations(&traj, &r, Freiburg, &keep);
    assert_eq!((fk.n_unmatched, fk.n_used), (2, 3));
    // (1, 1.5) → nearest of 1.5 is x=1 (tie, earlier): error 0.5; (2, 3) → x=2: error 1.
    assert!(
        close(fk.translation_abs.mean, (0.5 + 1.0 + 0.05) / 3.0, 1e-12),
        "{fk}"
    );
    let per = relation_errors(&traj, &r, Freiburg, &keep);
    assert_eq!(
        per.iter().map(|e| e.matched).collect::<Vec<_>>(),
        [false, false, true]
    );

    // An empty trajectory matches nothing and panics nowhere.
    let empty = evaluate_relations(&[], &r, Cartographer, &o);
    assert_eq!((empty.n_unmatched, empty.n_used), (3, 0));
    assert!(empty.translation_abs.mean.is_nan());
}

#[test]
fn sample_std_of_all_four_statistics() {
    // Straight trajectory x = t; relations (k, k+1) whose motions are off by 1, 2, 4 m in x
    // and by 1°, 2°, 4° in yaw.
    let traj: Vec<StampedPose> = (0..4).map(|k| sp(k as f64, k as f64, 0.0, 0.0)).collect();
    let d = |deg: f64| deg.to_radians();
    let r = rels(&format!(
        "0 1 2 0 0 0 0 {}\n1 2 -1 0 0 0 0 {}\n2 3 5 0 0 0 0 {}\n",
        d(1.0),
        d(-2.0),
        d(4.0)
    ));
    let f = evaluate_relations(&traj, &r, Freiburg, &RelationsOptions::default());
    // Values 1, 2, 4: mean 7/3, sample std √(42/9 / 2) = √(7/3); squares 1, 4, 16: mean 7,
    // sample std √(126/2) = √63. metricEvaluator's √((NΣv² − (Σv)²)/(N(N−1))) agrees.
    let check = |s: &slam_eval::SampleStats, mean: f64, std: f64| {
        assert!(
            close(s.mean, mean, 1e-9) && close(s.std, std, 1e-9),
            "{s:?}"
        );
        assert_eq!(s.n, 3);
    };
    check(&f.translation_abs, 7.0 / 3.0, (7.0f64 / 3.0).sqrt());
    check(&f.translation_sq, 7.0, 63f64.sqrt());
    check(&f.rotation_abs, 7.0 / 3.0, (7.0f64 / 3.0).sqrt());
    check(&f.rotation_sq, 7.0, 63f64.sqrt());
    assert_eq!((f.translation_abs.min, f.translation_abs.max), (1.0, 4.0));
    let tool = ((3.0 * 21.0 - 49.0) / 6.0f64).sqrt();
    assert!(close(f.translation_abs.std, tool, 1e-12));

    // Cartographer on pure translation errors gives the same translational numbers.
    let r = rels("0 1 2 0 0 0 0 0\n1 2 -1 0 0 0 0 0\n2 3 5 0 0 0 0 0\n");
    let c = evaluate_relations(&traj, &r, Cartographer, &RelationsOptions::default());
    check(&c.translation_abs, 7.0 / 3.0, (7.0f64 / 3.0).sqrt());
    check(&c.translation_sq, 7.0, 63f64.sqrt());
}

#[test]
fn five_decimal_stamps_match_within_1e5() {
    // Scan stamps with 6 decimals and a fast turn between them; the relations file prints
    // 5 decimals (and double spaces, and a comment line).
    let traj = [
        sp(100.123456, 0.0, 0.0, 0.0),
        sp(100.223457, 0.3, 0.0, 57.29578),
        sp(100.323458, 0.6, 0.1, 114.59156),
    ];
    let truth = traj[0].pose.between(&traj[2].pose);
    let text = format!(
        "# t1 t2 x y z roll pitch yaw\n100.12346  100.32346  {:.9}  {:.9}  0  0  0  {:.9}\n",
        truth.x, truth.y, truth.theta
    );
    let r = rels(&text);
    let strict = RelationsOptions {
        max_time_diff: 1e-5,
        ..Default::default()
    };
    let f = evaluate_relations(&traj, &r, Freiburg, &strict);
    assert_eq!((f.n_unmatched, f.n_used), (0, 1), "{f}");
    assert!(f.translation_abs.mean < 1e-8 && f.rotation_abs.mean < 1e-6);

    // Cartographer snaps to the scan pose within 1e-5 s instead of interpolating…
    let c = evaluate_relations(&traj, &r, Cartographer, &RelationsOptions::default());
    assert!(c.rotation_abs.mean < 1e-6, "{c}");
    // …where interpolating 4e-6 s into a 1 rad / 0.1 s turn would cost ~0.002°.
    let no_snap = RelationsOptions {
        snap_tolerance: 0.0,
        ..Default::default()
    };
    let ci = evaluate_relations(&traj, &r, Cartographer, &no_snap);
    assert!(ci.rotation_abs.mean > 1e-3, "{ci}");

    // A stamp 3e-5 s off is not the same scan.
    let off = rels(&format!(
        "100.12349 100.32346 {} {} 0 0 0 {}\n",
        truth.x, truth.y, truth.theta
    ));
    assert_eq!(
        evaluate_relations(&traj, &off, Freiburg, &strict).n_unmatched,
        1
    );
}

#[test]
fn odometry_corrects_far_endpoints() {
    // The SLAM trajectory is the odometry moved by a fixed rigid transform; it lacks a pose
    // at t = 1.5. metricEvaluator's correction slam(t_s)·odo(t_s)⁻¹·odo(t) is then exact.
    let odo: Vec<StampedPose> = (0..=20)
        .map(|k| {
            let t = k as f64 * 0.1;
            sp(t, t, 0.2 * t * t, 30.0 * t)
        })
        .collect();
    let offset = Pose2::new(3.0, -1.0, 0.7);
    let slam: Vec<StampedPose> = odo
        .iter()
        .filter(|p| (p.stamp - 1.5).abs() > 0.35)
        .map(|p| StampedPose {
            stamp: p.stamp,
            pose: offset.compose(&p.pose),
        })
        .collect();
    let truth = odo[5].pose.between(&odo[15].pose);
    let r = rels(&format!(
        "0.5 1.5 {} {} 0 0 0 {}\n",
        truth.x, truth.y, truth.theta
    ));
    let o = RelationsOptions::default();
    let plain = evaluate_relations(&slam, &r, Freiburg, &o);
    assert_eq!(plain.n_unmatched, 1);
    let rep = evaluate_relations_with_odometry(&slam, &odo, &r, &o);
    assert_eq!(
        (rep.n_unmatched, rep.n_odometry_corrected, rep.n_used),
        (0, 1, 1)
    );
    assert!(
        rep.translation_abs.mean < 1e-9 && rep.rotation_abs.mean < 1e-9,
        "{rep}"
    );
}

#[test]
fn reader_errors_name_file_and_line() {
    let e = parse_relations("# c\n\n1 2 3 4 5\n", "x.relations").unwrap_err();
    assert!(matches!(e, EvalError::Parse { line: 3, .. }));
    assert_eq!(
        e.to_string(),
        "x.relations:3: expected 8 fields `t1 t2 x y z roll pitch yaw`, found 5"
    );
    let e = parse_relations("1 2 3 4 0 0 0 abc\n", "y")
        .unwrap_err()
        .to_string();
    assert_eq!(e, "y:1: not a finite number: \"abc\"");
    let e = parse_relations("1 2 3 4 0.5 0 0 0\n", "z")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("z:1: non-planar relation"), "{e}");
    let e = read_relations("/nonexistent/file.relations").unwrap_err();
    assert!(matches!(e, EvalError::Io { .. }));
    assert!(!e.to_string().contains('\n'));
    // Comment lines with leading blanks, CRLF and tabs are fine; yaw is kept as written.
    let r = parse_relations("  # note\r\n1\t2 0.5 0 0 0 0 3.5\r\n", "w").unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!((r[0].t1, r[0].t2, r[0].motion.theta), (1.0, 2.0, 3.5));
}

#[test]
fn report_table_and_json() {
    let traj = [sp(1.0, 0.0, 0.0, 0.0), sp(2.0, 1.0, 0.0, 10.0)];
    let r = rels("1 2 1.1 0 0 0 0 0\n1 2 0.9 0 0 0 0 0\n");
    let rep: RelationsReport =
        evaluate_relations(&traj, &r, Freiburg, &RelationsOptions::default());
    let table = rep.to_string();
    for needle in [
        "Freiburg",
        "abs. translational (m)",
        "sq. rotational (deg^2)",
        "used 2",
    ] {
        assert!(table.contains(needle), "missing {needle:?} in\n{table}");
    }
    // All rows have the same width: the table is aligned.
    let widths: Vec<usize> = table.lines().skip(2).map(|l| l.chars().count()).collect();
    assert!(widths.windows(2).all(|w| w[0] == w[1]), "{table}");
    let json = serde_json::to_value(&rep).unwrap();
    assert_eq!(json["variant"], "freiburg");
    assert_eq!(json["n_used"], 2);
    assert!((json["translation_abs"]["mean"].as_f64().unwrap() - 0.1).abs() < 1e-12);
}
