//! Faulty odometry on a real log. Wheel odometry stalls (messages keep coming but report no
//! motion while the robot turns) and then catches up in one message; a pipeline that composes
//! the whole catch-up on top of the turn its matcher already followed predicts a pose far
//! outside its search window. The fault is injected into ACES's odometry at the fastest turns
//! of the log, and every default pipeline must stay within the fault target of its clean run:
//! 1.5× the clean error, or the clean error + 0.02 m, whichever is larger (docs/faults.md).
//! The stalls last 1.5 s at the five fastest turns: shorter ones (0.8 s at the three fastest
//! turns of the first 1500 scans) break not even Cartographer without the motion limits.

use slam_core::datasets::require_dataset;
use slam_eval::{RelationsOptions, RelationsVariant, evaluate_relations, read_relations};
use slam_faults::FaultSpec;
use slam_io::{Log, ReadOptions, read_log};
use slam_tests::{pipeline, run};

/// ACES as the defaults read it.
fn aces() -> Log {
    read_log(
        &require_dataset("bags/benchmark/aces.orig.bag"),
        &ReadOptions::default(),
    )
    .unwrap()
}

/// The log with its odometry stalled for 1.5 s at the start of its five fastest turns.
fn stalled(clean: &Log) -> Log {
    let spec = FaultSpec::from_toml_str(
        "[[fault]]\nkind = \"odometry_stall\"\nat = \"turns\"\ncount = 5\nduration = 1.5\n",
        "stall.toml",
    )
    .unwrap();
    let mut log = clean.clone();
    let notes = slam_faults::apply(&mut log, &spec, 1).unwrap();
    assert!(notes[0].contains("odometry_stall"), "{notes:?}");
    log
}

fn relations_error(pipe: &str, overrides: &[&str], log: &Log) -> f64 {
    let rels = read_relations(require_dataset("relations/aces.relations")).unwrap();
    let out = run(&pipeline(pipe), overrides, log, 1).unwrap();
    let r = evaluate_relations(
        &out.trajectory,
        &rels,
        RelationsVariant::Freiburg,
        &RelationsOptions::default(),
    );
    assert!(r.n_used > 100, "{pipe}: {} relations", r.n_used);
    r.translation_abs.mean
}

fn within_target(faulty: f64, clean: f64) -> bool {
    faulty <= (1.5 * clean).max(clean + 0.02)
}

#[test]
fn stalls_that_catch_up_break_no_default_pipeline_on_aces() {
    let clean = aces();
    let faulty = stalled(&clean);
    for pipe in [
        "cartographer.toml",
        "gmapping-heading-recovery.toml",
        "tinyslam.toml",
    ] {
        let (c, f) = (
            relations_error(pipe, &[], &clean),
            relations_error(pipe, &[], &faulty),
        );
        eprintln!("{pipe}: ACES {c:.4} m clean, {f:.4} m with the stalls");
        assert!(within_target(f, c), "{pipe}: {f} m stalled, {c} m clean");
    }
}

/// The motion limits are what holds: without them the same stalls break Cartographer (it
/// composes each catch-up on top of the turn its matcher already followed).
#[test]
fn without_the_motion_limits_the_stalls_break_cartographer() {
    let clean = aces();
    let faulty = stalled(&clean);
    let off = [
        "tracker.max_linear_acceleration=0",
        "tracker.max_angular_acceleration=0",
    ];
    let c = relations_error("cartographer.toml", &off, &clean);
    let f = relations_error("cartographer.toml", &off, &faulty);
    eprintln!("cartographer.toml without limits: {c:.4} m clean, {f:.4} m stalled");
    assert!(!within_target(f, c), "{f} m stalled, {c} m clean");
}

/// Odometry that stops coming: 2 s without a message at ACES's three fastest turns (the fault
/// sweep's `odometry_dropout`). The engine interpolates across the gap, a straight line
/// through a 1.3-rad turn; GMapping's particles are drawn from it and on seed 1 the filter
/// broke. With `[scan_matcher] retry_after_odometry_gap = 1.0` an interval interpolated
/// across a gap the robot moved through is doubted and its matches retried from the other
/// motion guesses, which keeps GMapping within its ACES target; it is off by default because
/// it breaks Cartographer when a stall meets ACES's own odometry gap (docs/faults.md).
#[test]
fn odometry_dropouts_at_fast_turns_break_gmapping_unless_gaps_are_retried() {
    let spec = FaultSpec::from_toml_str(
        "[[fault]]\nkind = \"odometry_dropout\"\nat = \"turns\"\ncount = 3\nduration = 2.0\n",
        "dropout.toml",
    )
    .unwrap();
    // As `slam run --faults` reads it: the faults model the sensors, so the detections see
    // them (the scan delay is estimated from the faulty odometry).
    let opts = ReadOptions::default();
    let mut faulty =
        slam_io::read_raw(&require_dataset("bags/benchmark/aces.orig.bag"), &opts).unwrap();
    let notes = slam_faults::apply(&mut faulty, &spec, 1).unwrap();
    assert!(notes[0].contains("odometry_dropout"), "{notes:?}");
    slam_io::prepare(&mut faulty, &opts).unwrap();
    let pipe = "gmapping-heading-recovery.toml";
    let with = relations_error(
        pipe,
        &["scan_matcher.retry_after_odometry_gap=1.0"],
        &faulty,
    );
    let without = relations_error(pipe, &[], &faulty);
    eprintln!(
        "{pipe}: ACES with dropouts {with:.4} m with the gap retries, {without:.4} m without (the default)"
    );
    assert!(
        with < 0.060,
        "{pipe}: {with} m with the dropouts (target 0.060 m)"
    );
    assert!(
        without > 0.3,
        "the dropouts should break it without the retries: {without} m"
    );
}
