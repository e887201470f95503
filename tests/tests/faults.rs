//! Faulty odometry on a real log. Wheel odometry stalls (messages keep coming but report no
//! motion while the robot turns) and then catches up in one message; a pipeline that composes
//! the whole catch-up on top of the turn its matcher already followed predicts a pose far
//! outside its search window. The fault is injected into ACES's odometry at the fastest turns
//! of a slice, and every default pipeline must stay within the fault target of its clean run:
//! 1.5× the clean error, or the clean error + 0.02 m, whichever is larger (docs/faults.md).

use slam_core::datasets::require_dataset;
use slam_eval::{RelationsOptions, RelationsVariant, evaluate_relations, read_relations};
use slam_faults::FaultSpec;
use slam_io::{Log, ReadOptions, read_log};
use slam_tests::{pipeline, run};

const SCANS: usize = 1500;

/// ACES's first scans, as the defaults read them.
fn aces_slice() -> Log {
    read_log(
        &require_dataset("bags/benchmark/aces.orig.bag"),
        &ReadOptions {
            max_scans: Some(SCANS),
            ..Default::default()
        },
    )
    .unwrap()
}

/// The slice with its odometry stalled for 0.8 s at the start of its three fastest turns.
fn stalled(clean: &Log) -> Log {
    let spec = FaultSpec::from_toml_str(
        "[[fault]]\nkind = \"odometry_stall\"\nat = \"turns\"\ncount = 3\nduration = 0.8\n",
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
fn a_stall_that_catches_up_breaks_no_default_pipeline_on_aces() {
    let clean = aces_slice();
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
        eprintln!("{pipe}: ACES first {SCANS} scans {c:.4} m clean, {f:.4} m with the stall");
        assert!(within_target(f, c), "{pipe}: {f} m stalled, {c} m clean");
    }
}
