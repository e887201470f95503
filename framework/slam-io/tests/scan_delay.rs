//! The scan delay estimated from a log alone: on the simulator with known, injected delays;
//! on the benchmark bags against the delay the relations showed; and its refusals.

use slam_core::Pose2;
use slam_core::datasets::require_dataset;
use slam_io::detect::Detect;
use slam_io::scan_delay::{DelayOptions, estimate_scan_delay, scan_rotation};
use slam_io::{LaserScan, Log, Odometry, ReadOptions, read_log};
use slam_sim::{SimConfig, simulate};

fn office() -> slam_sim::SimOutput {
    simulate(&SimConfig::default()).expect("the default config simulates")
}

/// The simulator's log with its laser stamps `delay` seconds late against the odometry. The
/// simulator stamps both sensors on one clock; stamping every odometry sample `delay` early
/// is the same as stamping every scan `delay` late, and leaves the scans' stamps (and so the
/// pair times) as simulated.
fn delayed(log: &Log, delay: f64) -> Log {
    let mut log = log.clone();
    for o in &mut log.odometry {
        o.stamp -= delay;
    }
    log
}

#[test]
fn scan_rotations_match_the_true_rotation() {
    let sim = office();
    let opts = DelayOptions::default();
    let mut errors = Vec::new();
    let mut turning = 0;
    for k in 0..sim.log.scans.len() - 1 {
        let truth = slam_core::normalize_angle(
            sim.ground_truth[k + 1].pose.theta - sim.ground_truth[k].pose.theta,
        );
        let Some(rot) = scan_rotation(&sim.log.scans[k], &sim.log.scans[k + 1], &opts) else {
            continue;
        };
        if rot.similarity < opts.min_similarity || rot.peak_ratio < opts.min_peak_ratio {
            continue;
        }
        turning += usize::from(truth.abs() > 3f64.to_radians());
        errors.push((rot.radians - truth).to_degrees().abs());
    }
    errors.sort_by(f64::total_cmp);
    let n = errors.len();
    let (median, p95) = (errors[n / 2], errors[n * 95 / 100]);
    eprintln!(
        "scan rotation error over {n} confident pairs ({turning} turning): median {median:.3}°, 95th percentile {p95:.3}°, max {:.3}°",
        errors[n - 1]
    );
    assert!(
        n * 10 > (sim.log.scans.len() - 1) * 9,
        "{n} confident pairs"
    );
    assert!(
        turning >= 30,
        "{turning} confident pairs turn by more than 3°"
    );
    assert!(median < 0.15 && p95 < 0.5, "median {median}°, p95 {p95}°");
}

#[test]
fn injected_delays_are_recovered_on_the_simulator() {
    let opts = DelayOptions::default();
    // A different noise realisation for each delay, so the errors are independent draws.
    for (seed, delay) in [0.0, 0.1, 0.15, -0.08].into_iter().enumerate() {
        let cfg = SimConfig {
            seed: seed as u64,
            ..SimConfig::default()
        };
        let log = delayed(&simulate(&cfg).unwrap().log, delay);
        let est = estimate_scan_delay(&log, &opts).unwrap_or_else(|e| panic!("{delay}: {e}"));
        eprintln!("injected {delay:+.3} s: {est}");
        let error = est.seconds - delay;
        assert!(error.abs() < 0.02, "injected {delay}: {est}");
        assert!(
            error.abs() < 4.0 * est.std_error + 0.003,
            "injected {delay}: the error {error:.4} s is not covered by the standard error: {est}"
        );
        assert!(est.std_error > 0.0 && est.std_error < 0.02, "{est}");
        // The shift explains the mismatch: the residuals shrink at the estimate.
        if delay != 0.0 {
            assert!(est.rms_deg < 0.5 * est.rms_deg_at_zero, "{est}");
        }
    }
}

/// The histograms, the blocks' costs and the bootstrap replicates run on rayon's threads:
/// the estimate must be the same on any number of them, down to the last bit (Debug prints
/// every f64 exactly).
#[test]
fn the_estimate_is_the_same_on_any_number_of_threads() {
    let log = delayed(&office().log, 0.1);
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| format!("{:?}", estimate_scan_delay(&log, &DelayOptions::default())))
    };
    let one = on(1);
    assert!(one.starts_with("Ok("), "{one}");
    for threads in [2, 3, 4] {
        assert_eq!(on(threads), one, "{threads} threads");
    }
}

#[test]
fn thinning_to_max_pairs_keeps_whole_blocks_and_the_estimate() {
    let log = delayed(&office().log, 0.1);
    let all = estimate_scan_delay(&log, &DelayOptions::default()).unwrap();
    let opts = DelayOptions {
        max_pairs: 60,
        min_blocks: 4,
        ..Default::default()
    };
    let thinned = estimate_scan_delay(&log, &opts).unwrap();
    eprintln!("all: {all}\nthinned: {thinned}");
    assert_eq!(thinned.rotation_pairs, all.rotation_pairs);
    assert!(
        thinned.pairs_used <= 70 && thinned.pairs_used >= 40,
        "{thinned}"
    );
    assert!(thinned.blocks < all.blocks, "{thinned}");
    assert!((thinned.seconds - 0.1).abs() < 0.03, "{thinned}");
}

#[test]
fn the_estimate_reads_the_odometry_at_acquired_minus_seconds() {
    // Moving the scans' `acquired` times by the estimate (what `--scan-delay` does) leaves
    // nothing to estimate.
    let sim = office();
    let opts = DelayOptions::default();
    let mut log = delayed(&sim.log, 0.12);
    let est = estimate_scan_delay(&log, &opts).unwrap();
    for s in &mut log.scans {
        s.acquired -= est.seconds;
    }
    let again = estimate_scan_delay(&log, &opts).unwrap();
    assert!(again.seconds.abs() < 0.005, "{est} then {again}");
}

fn scan(stamp: f64, ranges: Vec<f32>) -> LaserScan {
    LaserScan {
        stamp,
        acquired: stamp,
        angle_min: -std::f64::consts::FRAC_PI_2,
        angle_increment: std::f64::consts::PI / 180.0,
        range_min: 0.0,
        range_max: 20.0,
        ranges,
    }
}

#[test]
fn logs_without_timing_evidence_are_refused_with_a_reason() {
    let sim = office();
    let opts = DelayOptions::default();
    let mut cases = Vec::new();
    // No odometry.
    let mut no_odometry = sim.log.clone();
    no_odometry.odometry.clear();
    cases.push(("no odometry", no_odometry, "no odometry"));
    // One scan.
    let mut one_scan = sim.log.clone();
    one_scan.scans.truncate(1);
    cases.push(("one scan", one_scan, "1 scan"));
    // Driving straight along the first leg: nothing turns.
    let straight = SimConfig {
        duration_s: Some(8.0),
        ..SimConfig::default()
    };
    let straight = simulate(&straight).unwrap().log;
    cases.push(("straight", straight, "confident rotation near turns"));
    // 100 scans of a round room (every beam 3 m) with odometry headed by `heading(i)`.
    let round_room = |heading: &dyn Fn(usize) -> f64| Log {
        scans: (0..100)
            .map(|i| scan(i as f64 * 0.1, vec![3.0; 180]))
            .collect(),
        odometry: (0..200)
            .map(|i| Odometry {
                stamp: i as f64 * 0.05,
                pose: Pose2::new(0.0, 0.0, heading(i)),
                speed: None,
            })
            .collect(),
        ..Default::default()
    };
    // A robot standing in a room: scans and odometry never change.
    let still = round_room(&|_| 0.3);
    cases.push(("standing", still, "confident rotation near turns"));
    // Turning odometry, but the scans see a round room: no direction stands out, so no scan
    // rotation is confident.
    let round = round_room(&|i| slam_core::normalize_angle(i as f64 * 0.04));
    cases.push((
        "round room",
        round,
        "0 scan pairs with a confident rotation",
    ));
    // A delay beyond the searched ±0.5 s.
    cases.push(("too late", delayed(&sim.log, 0.8), "bound"));
    // Empty.
    cases.push(("empty", Log::default(), "no odometry"));
    for (name, log, says) in cases {
        match estimate_scan_delay(&log, &opts) {
            Ok(e) => panic!("{name}: estimated {e}"),
            Err(e) => {
                eprintln!("{name}: {e}");
                assert!(e.reason.contains(says), "{name}: {e}");
                assert!(!e.to_string().contains('\n'));
            }
        }
    }
}

/// A benchmark bag read with `read`, and its delay estimate.
fn estimate_bag(name: &str, label: &str, read: &ReadOptions) -> slam_io::scan_delay::DelayEstimate {
    let path = require_dataset(&format!("bags/benchmark/{name}.orig.bag"));
    let log = read_log(&path, read).unwrap_or_else(|e| panic!("{e}"));
    let est = estimate_scan_delay(&log, &DelayOptions::default())
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    eprintln!("{name} ({} scans, {}): {est}", log.scans.len(), label);
    est
}

#[test]
fn aces_and_fr079_laser_stamps_are_late() {
    // As recorded, and with the input corrections the reader applies by default (CARMEN beam
    // angles; on FR079 also the odometry direction from twist): neither changes rotations.
    for (name, label, read) in [
        ("aces", "as recorded", ReadOptions::as_recorded()),
        ("fr079", "as recorded", ReadOptions::as_recorded()),
        ("aces", "default corrections", corrected_but_not_delayed()),
        ("fr079", "default corrections", corrected_but_not_delayed()),
    ] {
        let est = estimate_bag(name, label, &read);
        assert!(
            (0.05..=0.20).contains(&est.seconds),
            "{name}: {est} (the relations say 0.10–0.15 s)"
        );
        assert!(est.std_error < 0.03, "{name}: {est}");
    }
    // Read with the defaults, the estimate is applied: what is left to estimate is nothing.
    for name in ["aces", "fr079"] {
        let path = require_dataset(&format!("bags/benchmark/{name}.orig.bag"));
        let log = read_log(&path, &ReadOptions::default()).unwrap();
        let d = log
            .detections
            .iter()
            .find(|d| d.quirk == "scan_delay")
            .unwrap();
        assert!(d.applied && d.evidence.starts_with("estimated 0."), "{d:?}");
        let left = estimate_scan_delay(&log, &DelayOptions::default()).unwrap();
        assert!(left.seconds.abs() < 0.01, "{name}: {left}");
    }
}

/// The reader's default corrections except the scan delay itself.
fn corrected_but_not_delayed() -> ReadOptions {
    ReadOptions {
        scan_delay: Some(0.0),
        ..Default::default()
    }
}

/// The estimate's time is measured by `cargo bench -p slam-io --bench reading`, not here.
#[test]
fn intel_delay_is_near_zero_and_deterministic_in_either_order() {
    for read in [
        ReadOptions::as_recorded(),
        ReadOptions {
            acquisition_order: Detect::On,
            ..ReadOptions::as_recorded()
        },
    ] {
        let path = require_dataset("bags/benchmark/intel.orig.bag");
        let log = read_log(&path, &read).unwrap_or_else(|e| panic!("{e}"));
        let first = estimate_scan_delay(&log, &DelayOptions::default()).expect("intel estimates");
        let again = estimate_scan_delay(&log, &DelayOptions::default()).expect("intel estimates");
        assert_eq!(first, again, "the estimate is deterministic");
        assert!(
            first.seconds.abs() < 0.5 && first.std_error < 0.05,
            "{first}"
        );
    }
}

#[test]
fn intel_is_not_late_without_its_scan_time_odometry() {
    // 8632 of Intel's 13631 scans have an odometry sample stamped less than 2 ms before them
    // (messages delivered in bursts), so zero delay is a knot of the interpolated heading for
    // most pairs. Without those samples the remaining odometry must still put the delay near 0,
    // or the estimate on the full log would only say where the knots are.
    let path = require_dataset("bags/benchmark/intel.orig.bag");
    let mut log = read_log(&path, &ReadOptions::as_recorded()).unwrap_or_else(|e| panic!("{e}"));
    let stamps: Vec<f64> = log.scans.iter().map(|s| s.stamp).collect();
    let n = log.odometry.len();
    log.odometry.retain(|o| {
        let i = stamps.partition_point(|&t| t < o.stamp);
        !(i < stamps.len() && stamps[i] - o.stamp < 0.002)
    });
    let removed = n - log.odometry.len();
    let est = estimate_scan_delay(&log, &DelayOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    eprintln!("intel without the {removed} odometry samples at scan stamps: {est}");
    assert!(removed > 5000, "{removed}");
    assert!(est.seconds.abs() < 0.03, "{est}");
}
