//! Fault injection: a test bed for "defaults that hold on unseen logs". Real sensors fail —
//! odometry stalls over USB and catches up, serial packets go missing, wheels slip, a laser
//! driver stamps late or drops scans, beams return nothing or hit the robot's own cables —
//! and a SLAM configuration tuned on clean logs should degrade gracefully under each.
//!
//! [`apply`] transforms an in-memory [`Log`] by the faults of a [`FaultSpec`] (a TOML file,
//! docs/faults.md), deterministically from a seed. Faults touch only the sensor data: scans
//! and odometry. Scan stamps are never changed, so a simulated log's ground truth (matched to
//! the estimate by stamp) still evaluates every scan that is left.
//!
//! ```toml
//! [[fault]]
//! kind = "odometry_stall"
//! at = "turns"      # or seconds after the first scan
//! count = 3
//! duration = 0.8
//! ```
//!
//! A fault acts in `count` windows `[t, t + duration]`: the first at `at`, the others `every`
//! seconds later each (with `at = "turns"`: at the next fastest turns). A window without a
//! duration lasts to the end of the log. Kinds, their parameters and their defaults (the
//! *default strength* the fault sweep uses):
//!
//! | kind | parameters (default) | window default |
//! |---|---|---|
//! | `odometry_stall` | — | `at = "turns"`, `count = 3`, `duration = 0.8` |
//! | `odometry_dropout` | — | `at = "turns"`, `count = 3`, `duration = 2.0` |
//! | `odometry_jump` | `dx = 0.2`, `dy = 0.0` (m, odometry frame), `dtheta = 0.1` (rad) | `at = 10`, no duration |
//! | `odometry_bias` | `heading_drift = 0.01` (rad/s), `translation_scale = 0.05`, `rotation_scale = 0.05` | whole log |
//! | `scan_decimation` | `keep_every = 4` | whole log |
//! | `dropped_scans` | `probability = 0.2` | whole log |
//! | `max_range_beams` | `probability = 0.2` | whole log |
//! | `spurious_short_beams` | `probability = 0.05`, `min_range = 0.05`, `max_range = 0.5` (m) | whole log |
//! | `scan_delay` | `delay = 0.1` (s) | whole log (takes no window keys) |
//!
//! Times are on the log's clock: `at` counts from the first scan's acquisition time
//! (`LaserScan::acquired`), odometry windows compare odometry stamps, scan windows the scans'
//! acquisition times. Faults apply in file order, each to the log as the ones before left it.

mod spec;

use slam_core::rng::{StreamRng, derive_seed_str, stream, uniform01};
use slam_core::{Pose2, normalize_angle};
use slam_io::{Log, Odometry};

pub use spec::{At, Fault, FaultKind, FaultSpec, KINDS};

/// Why a fault file could not be read or applied.
#[derive(Debug, thiserror::Error)]
pub enum FaultError {
    /// The file is malformed, names an unknown key, or a value is out of range.
    #[error("{file}:{line}:{column}: {message}")]
    Spec {
        file: String,
        /// 1-based; the first line when the parser could not say where.
        line: usize,
        column: usize,
        message: String,
    },
    #[error("cannot read {file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// A fault cannot act on this log (e.g. it starts after the log ends): a fault that does
    /// nothing would make a clean run look robust.
    #[error("{0}")]
    Apply(String),
}

/// The heading-rate window of [`fastest_turns`], seconds.
pub const TURN_WINDOW: f64 = 0.5;
/// Slowest heading rate that counts as a turn, rad/s (straight driving with a drifting gyro
/// stays far below it).
pub const MIN_TURN_RATE: f64 = 0.1;
/// Turns picked by [`fastest_turns`] for a fault of duration `d` are at least `d +` this
/// apart, so that the pipeline has recovered from one before the next.
pub const TURN_SEPARATION: f64 = 5.0;

/// Applies every fault of `spec` to `log`, in file order; the random ones draw from streams
/// named by `seed` and the fault's position in the file. Returns one note per fault saying
/// what was done, and pushes the same notes to `log.notes`.
pub fn apply(log: &mut Log, spec: &FaultSpec, seed: u64) -> Result<Vec<String>, FaultError> {
    let Some(first) = log.scans.first() else {
        return Err(FaultError::Apply(format!(
            "{}: the log has no scans to inject faults into",
            spec.origin
        )));
    };
    // Fixed before any fault: `at` times count from the log's first scan as it was read.
    let t0 = first.acquired;
    let base = derive_seed_str(seed, "faults");
    let mut notes = Vec::new();
    for (i, fault) in spec.faults.iter().enumerate() {
        let what = format!(
            "{} fault {}/{} {}",
            spec.origin,
            i + 1,
            spec.faults.len(),
            fault.kind.name()
        );
        let mut rng = stream(base, &[i as u64]);
        let done = apply_one(log, fault, t0, &mut rng)
            .map_err(|e| FaultError::Apply(format!("{what}: {e}")))?;
        notes.push(format!("{what}: {done}"));
    }
    log.notes.extend(notes.iter().cloned());
    Ok(notes)
}

/// Start times (odometry clock) of the `count` fastest turns of `odometry`: the moments of
/// highest heading rate over [`TURN_WINDOW`], each moved back to the start of its turn (the
/// earliest time before it from which the rate stays at least half its peak), picked
/// greedily, fastest first, at least `separation` seconds apart, returned in time order.
/// Rates below [`MIN_TURN_RATE`] are not turns, so fewer may come back. Deterministic: ties
/// go to the earlier sample.
pub fn fastest_turns(odometry: &[Odometry], count: usize, separation: f64) -> Vec<f64> {
    let n = odometry.len();
    if n < 2 || count == 0 {
        return Vec::new();
    }
    let t: Vec<f64> = odometry.iter().map(|o| o.stamp).collect();
    // Unwrapped heading, so a rate across ±π is not a jump of 2π.
    let mut heading = vec![odometry[0].pose.theta; n];
    for k in 1..n {
        heading[k] =
            heading[k - 1] + normalize_angle(odometry[k].pose.theta - odometry[k - 1].pose.theta);
    }
    let half = TURN_WINDOW / 2.0;
    // Centred window, widened to the enclosing samples so sparse odometry still has a rate.
    let rate: Vec<f64> = (0..n)
        .map(|k| {
            let a = t.partition_point(|&s| s <= t[k] - half).saturating_sub(1);
            let b = t.partition_point(|&s| s < t[k] + half).min(n - 1);
            let span = t[b] - t[a];
            if span > 0.0 {
                (heading[b] - heading[a]).abs() / span
            } else {
                0.0
            }
        })
        .collect();
    let mut order: Vec<usize> = (0..n).filter(|&k| rate[k] >= MIN_TURN_RATE).collect();
    order.sort_by(|&a, &b| rate[b].total_cmp(&rate[a]).then(a.cmp(&b)));
    let mut starts: Vec<f64> = Vec::new();
    for k in order {
        if starts.len() == count {
            break;
        }
        let mut s = k;
        while s > 0 && rate[s - 1] >= 0.5 * rate[k] {
            s -= 1;
        }
        if starts.iter().all(|&u| (u - t[s]).abs() >= separation) {
            starts.push(t[s]);
        }
    }
    starts.sort_by(f64::total_cmp);
    starts
}

/// The windows of a fault, absolute times, in time order; only those starting within the
/// log.
fn windows(fault: &Fault, log: &Log, t0: f64) -> Result<Vec<(f64, f64)>, String> {
    let end_of_log = log
        .scans
        .last()
        .map(|s| s.acquired)
        .into_iter()
        .chain(log.odometry.last().map(|o| o.stamp))
        .fold(f64::NEG_INFINITY, f64::max);
    let length = fault.duration.unwrap_or(f64::INFINITY);
    let starts: Vec<f64> = match fault.at {
        At::Seconds(a) => (0..fault.count)
            .map(|i| t0 + a + i as f64 * fault.every.unwrap_or(0.0))
            .collect(),
        At::Turns => {
            let separation = fault.duration.unwrap_or(0.0) + TURN_SEPARATION;
            let turns = fastest_turns(&log.odometry, fault.count, separation);
            if turns.is_empty() {
                return Err(format!(
                    "no turns in the odometry (no heading rate of {MIN_TURN_RATE} rad/s or more over {TURN_WINDOW} s)"
                ));
            }
            turns
        }
    };
    let inside: Vec<(f64, f64)> = starts
        .iter()
        .filter(|&&s| s <= end_of_log)
        .map(|&s| (s, s + length))
        .collect();
    if inside.is_empty() {
        return Err(format!(
            "starts {:.1} s after the first scan, after the end of the log ({:.1} s)",
            starts[0] - t0,
            end_of_log - t0
        ));
    }
    Ok(inside)
}

fn in_any(w: &[(f64, f64)], t: f64) -> bool {
    w.iter().any(|&(a, b)| a <= t && t <= b)
}

/// `times` after the first scan, for notes.
fn list_times(w: &[(f64, f64)], t0: f64) -> String {
    let v: Vec<String> = w.iter().map(|(a, _)| format!("{:.1}", a - t0)).collect();
    format!("t = {} s", v.join(", "))
}

fn window_text(fault: &Fault, w: &[(f64, f64)], t0: f64) -> String {
    let missing = if w.len() < fault.count {
        format!(
            " (only {} of the {} asked for fit the log)",
            w.len(),
            fault.count
        )
    } else {
        String::new()
    };
    let place = match fault.at {
        At::Turns => format!(
            "at the {} fastest turn{} ({}){missing}",
            w.len(),
            if w.len() == 1 { "" } else { "s" },
            list_times(w, t0)
        ),
        At::Seconds(a) if a == 0.0 && fault.duration.is_none() => {
            return "over the whole log".into();
        }
        At::Seconds(_) => format!("at {}{missing}", list_times(w, t0)),
    };
    match fault.duration {
        Some(d) => format!("{place}, {d} s each"),
        None => format!("{place}, to the end of the log"),
    }
}

fn need_odometry(log: &Log) -> Result<(), String> {
    if log.odometry.is_empty() {
        Err("the log has no odometry".into())
    } else {
        Ok(())
    }
}

/// Applies one fault; returns what was done.
fn apply_one(log: &mut Log, fault: &Fault, t0: f64, rng: &mut StreamRng) -> Result<String, String> {
    if let FaultKind::ScanDelay { delay } = fault.kind {
        need_odometry(log)?;
        // Moving odometry earlier reads, at each scan's time, the pose `delay` later: what a
        // laser stamped `delay` late gives. `--scan-delay` undoes it exactly.
        for o in &mut log.odometry {
            o.stamp -= delay;
        }
        return Ok(format!(
            "every scan taken {delay} s before its stamp: {} odometry stamps moved {delay} s earlier",
            log.odometry.len()
        ));
    }
    let w = windows(fault, log, t0)?;
    let place = window_text(fault, &w, t0);
    let odometry_fault = matches!(
        fault.kind,
        FaultKind::OdometryStall
            | FaultKind::OdometryDropout
            | FaultKind::OdometryJump { .. }
            | FaultKind::OdometryBias { .. }
    );
    if odometry_fault {
        need_odometry(log)?;
    }
    Ok(match fault.kind {
        FaultKind::OdometryStall => {
            let (held, catch_ups) = stall(&mut log.odometry, &w);
            let c: Vec<String> = catch_ups
                .iter()
                .map(|p| format!("{:.3} m {:.3} rad", p.norm(), p.theta.abs()))
                .collect();
            format!(
                "odometry stalls {place}: {held} samples repeat the pose before the stall; catch-up increments {}",
                if c.is_empty() {
                    "none (the log ends stalled)".into()
                } else {
                    c.join(", ")
                }
            )
        }
        FaultKind::OdometryDropout => {
            let before = log.odometry.len();
            log.odometry.retain(|o| !in_any(&w, o.stamp));
            format!(
                "odometry missing {place}: {} of {before} samples removed",
                before - log.odometry.len()
            )
        }
        FaultKind::OdometryJump { dx, dy, dtheta } => {
            let moved = jump(&mut log.odometry, &w, Pose2::new(dx, dy, dtheta));
            format!(
                "odometry jumps by ({dx} m, {dy} m, {dtheta} rad) {place}: {moved} samples moved"
            )
        }
        FaultKind::OdometryBias {
            heading_drift,
            translation_scale,
            rotation_scale,
        } => {
            let n = bias(
                &mut log.odometry,
                &w,
                heading_drift,
                translation_scale,
                rotation_scale,
            );
            format!(
                "odometry biased {place}: heading drift {heading_drift} rad/s, translation × {}, rotation × {}; {n} increments re-integrated",
                1.0 + translation_scale,
                1.0 + rotation_scale
            )
        }
        FaultKind::ScanDecimation { keep_every } => {
            let before = log.scans.len();
            let mut k = vec![0usize; w.len()];
            log.scans.retain(|s| {
                match w
                    .iter()
                    .position(|&(a, b)| a <= s.acquired && s.acquired <= b)
                {
                    None => true,
                    Some(i) => {
                        k[i] += 1;
                        (k[i] - 1).is_multiple_of(keep_every)
                    }
                }
            });
            format!(
                "every {keep_every}th scan kept {place}: {} of {before} scans left",
                log.scans.len()
            )
        }
        FaultKind::DroppedScans { probability } => {
            let before = log.scans.len();
            let mut eligible = 0;
            log.scans.retain(|s| {
                if !in_any(&w, s.acquired) {
                    return true;
                }
                eligible += 1;
                uniform01(rng) >= probability
            });
            if log.scans.is_empty() {
                return Err("every scan was dropped".into());
            }
            format!(
                "scans dropped with probability {probability} {place}: {} of {eligible} dropped, {} of {before} left",
                before - log.scans.len(),
                log.scans.len()
            )
        }
        FaultKind::MaxRangeBeams { probability } => {
            let (hit, total) = corrupt_beams(log, &w, probability, rng, |s, _| s.range_max + 1.0);
            format!(
                "beams read no return (range_max + 1) with probability {probability} {place}: {hit} of {total} beams ({:.2} %)",
                100.0 * hit as f64 / total.max(1) as f64
            )
        }
        FaultKind::SpuriousShortBeams {
            probability,
            min_range,
            max_range,
        } => {
            let (hit, total) = corrupt_beams(log, &w, probability, rng, |_, u| {
                (min_range + (max_range - min_range) * u) as f32
            });
            format!(
                "beams read a random {min_range}–{max_range} m with probability {probability} {place}: {hit} of {total} beams ({:.2} %)",
                100.0 * hit as f64 / total.max(1) as f64
            )
        }
        FaultKind::ScanDelay { .. } => unreachable!("handled above"),
    })
}

/// Holds the odometry over each window: every sample inside repeats the last pose before
/// the window (the first sample's if there is none). Returns the number of samples held and
/// the catch-up increment of each window (from the held pose to the first sample after).
fn stall(odometry: &mut [Odometry], w: &[(f64, f64)]) -> (usize, Vec<Pose2>) {
    let mut held = 0;
    let mut catch_ups = Vec::new();
    for &(a, b) in w {
        let i0 = odometry.partition_point(|o| o.stamp < a);
        let i1 = odometry.partition_point(|o| o.stamp <= b);
        if i0 == i1 {
            continue;
        }
        let hold = odometry[i0.saturating_sub(1)].pose;
        for o in &mut odometry[i0..i1] {
            o.pose = hold;
        }
        held += i1 - i0;
        if let Some(after) = odometry.get(i1) {
            catch_ups.push(hold.between(&after.pose));
        }
    }
    (held, catch_ups)
}

/// Moves the odometry rigidly from each window start on: the first sample at or after it
/// gains (`j.x`, `j.y`) in the odometry frame and `j.theta` of heading, and the rest of the
/// path turns with it about that sample's position, so every later increment is unchanged.
/// Returns the number of samples moved (counting a sample once per jump).
fn jump(odometry: &mut [Odometry], w: &[(f64, f64)], j: Pose2) -> usize {
    let mut moved = 0;
    for &(a, _) in w {
        let i0 = odometry.partition_point(|o| o.stamp < a);
        let Some(pivot) = odometry.get(i0).map(|o| o.pose) else {
            continue;
        };
        let (s, c) = j.theta.sin_cos();
        for o in &mut odometry[i0..] {
            let (px, py) = (o.pose.x - pivot.x, o.pose.y - pivot.y);
            o.pose = Pose2::new(
                pivot.x + j.x + c * px - s * py,
                pivot.y + j.y + s * px + c * py,
                normalize_angle(o.pose.theta + j.theta),
            );
        }
        moved += odometry.len() - i0;
    }
    moved
}

/// Re-integrates the increments that end inside a window with a heading drift and scale
/// errors; poses before the first changed increment stay exactly as recorded (so zero
/// bias changes nothing, bit for bit). Returns the number of increments changed.
fn bias(
    odometry: &mut [Odometry],
    w: &[(f64, f64)],
    heading_drift: f64,
    translation_scale: f64,
    rotation_scale: f64,
) -> usize {
    let recorded: Vec<Pose2> = odometry.iter().map(|o| o.pose).collect();
    let mut changed = 0;
    let mut chained = recorded[0];
    for k in 1..odometry.len() {
        let mut inc = recorded[k - 1].between(&recorded[k]);
        if in_any(w, odometry[k].stamp) {
            let dt = odometry[k].stamp - odometry[k - 1].stamp;
            let biased = Pose2::new(
                inc.x * (1.0 + translation_scale),
                inc.y * (1.0 + translation_scale),
                normalize_angle(inc.theta * (1.0 + rotation_scale) + heading_drift * dt),
            );
            if biased != inc {
                changed += 1;
            }
            inc = biased;
        }
        chained = if changed == 0 {
            recorded[k]
        } else {
            chained.compose(&inc)
        };
        odometry[k].pose = chained;
    }
    changed
}

/// Replaces each beam of each scan inside a window, independently with probability `p`, by
/// `reading(scan, u)` (`u` uniform in [0, 1)). Returns (beams replaced, beams considered).
fn corrupt_beams(
    log: &mut Log,
    w: &[(f64, f64)],
    p: f64,
    rng: &mut StreamRng,
    reading: impl Fn(&slam_io::LaserScan, f64) -> f32,
) -> (usize, usize) {
    let (mut hit, mut total) = (0, 0);
    for s in &mut log.scans {
        if !in_any(w, s.acquired) {
            continue;
        }
        for k in 0..s.ranges.len() {
            total += 1;
            // Two draws per beam whatever the outcome, so the beams hit do not depend on
            // the values drawn for earlier beams.
            let (hit_draw, value_draw) = (uniform01(rng), uniform01(rng));
            if hit_draw < p {
                s.ranges[k] = reading(s, value_draw);
                hit += 1;
            }
        }
    }
    (hit, total)
}

#[cfg(test)]
mod tests;
