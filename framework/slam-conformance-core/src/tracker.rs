//! Checks of a tracker: the same seed gives the same predictions, predictions scatter around
//! the odometry (a stochastic tracker's spread grows with the motion and follows its seed), and
//! bad odometry is an error, not a panic or a non-finite pose.

use slam_core::stages::{MotionInput, Tracker};
use slam_core::{Pose2, Stage, StageKind, normalize_angle};

use crate::report::{Check, no_panic, pose_bits};
use crate::{Plugins, build};

/// Hypotheses predicted at once (a particle set's size).
const HYPOTHESES: usize = 64;
/// Seconds per interval.
const DT: f64 = 0.5;
/// Where every hypothesis starts.
const START: Pose2 = Pose2 {
    x: 1.0,
    y: 2.0,
    theta: 0.5,
};

fn tracker(plugins: &dyn Plugins, name: &str, seed: u64) -> Result<Box<dyn Tracker>, String> {
    match build(plugins, StageKind::Tracker, name, seed)? {
        Stage::Tracker(t) => Ok(t),
        _ => unreachable!("build checks the kind"),
    }
}

/// An interval with odometry `odometry`, after one of the same motion (so that no tracker's
/// acceleration limit doubts it).
fn motion(step: u64, odometry: Pose2) -> MotionInput {
    MotionInput {
        step,
        stamp: step as f64 * DT,
        dt: DT,
        odometry,
        has_odometry: true,
        previous_motion: odometry,
        previous_dt: DT,
    }
}

/// What the engine does per processed interval: asks whether to process, then predicts.
fn step(t: &dyn Tracker, m: &MotionInput, poses: &mut [Pose2]) -> Result<bool, String> {
    let process = no_panic(|| t.should_process(m))?;
    no_panic(|| t.predict(m, poses))?.map_err(|e| format!("error: {e}"))?;
    Ok(process)
}

pub(crate) fn checks(plugins: &dyn Plugins, name: &str) -> Vec<Check> {
    if let Err(e) = tracker(plugins, name, 1) {
        return vec![Check::fail("builds", e)];
    }
    let (scatter, spread) = scatters_around_odometry(plugins, name);
    let mut out = vec![deterministic(plugins, name), scatter];
    if let Some(spread) = spread {
        out.push(spread);
    }
    out.push(bad_odometry(plugins, name));
    out
}

/// A drive of ten intervals: straight, turning, in place, backwards.
fn sequence() -> Vec<Pose2> {
    (0..10)
        .map(|i| match i % 4 {
            0 => Pose2::new(0.3, 0.0, 0.02),
            1 => Pose2::new(0.25, 0.02, 0.2),
            2 => Pose2::new(0.0, 0.0, 0.3),
            _ => Pose2::new(-0.1, 0.0, -0.05),
        })
        .collect()
}

fn deterministic(plugins: &dyn Plugins, name: &str) -> Check {
    const NAME: &str = "same seed, same predictions";
    let mut runs = Vec::new();
    for _ in 0..2 {
        let t = match tracker(plugins, name, 1) {
            Ok(t) => t,
            Err(e) => return Check::fail(NAME, e),
        };
        let mut poses = vec![START; HYPOTHESES];
        let mut trace = Vec::new();
        for (s, odo) in sequence().iter().enumerate() {
            let m = motion(s as u64 + 1, *odo);
            match step(&*t, &m, &mut poses) {
                Ok(p) => trace.push((p, poses.iter().map(pose_bits).collect::<Vec<_>>())),
                Err(e) => return Check::fail(NAME, format!("interval {s}: {e}")),
            }
        }
        runs.push(trace);
    }
    Check::expect(
        NAME,
        runs[0] == runs[1],
        if runs[0] == runs[1] {
            format!(
                "two instances with seed 1, {} intervals of {HYPOTHESES} hypotheses: \
                 bit-identical predictions and processing decisions",
                sequence().len()
            )
        } else {
            "two instances with the same seed predicted differently".to_owned()
        },
    )
}

/// Mean position and heading offset from `expected`, and RMS spread about the mean (m, rad).
fn statistics(poses: &[Pose2], expected: &Pose2) -> (f64, f64, f64, f64) {
    let n = poses.len() as f64;
    let (mx, my) = (
        poses.iter().map(|p| p.x).sum::<f64>() / n,
        poses.iter().map(|p| p.y).sum::<f64>() / n,
    );
    let dth: Vec<f64> = poses
        .iter()
        .map(|p| normalize_angle(p.theta - expected.theta))
        .collect();
    let mth = dth.iter().sum::<f64>() / n;
    let spread = (poses
        .iter()
        .map(|p| (p.x - mx).powi(2) + (p.y - my).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let spread_th = (dth.iter().map(|d| (d - mth).powi(2)).sum::<f64>() / n).sqrt();
    (
        (mx - expected.x).hypot(my - expected.y),
        mth.abs(),
        spread,
        spread_th,
    )
}

fn scatters_around_odometry(plugins: &dyn Plugins, name: &str) -> (Check, Option<Check>) {
    const NAME: &str = "predictions scatter around odometry";
    const SPREAD: &str = "spread grows with motion, follows seed";
    let motions = [Pose2::new(0.1, 0.0, 0.02), Pose2::new(0.6, 0.05, 0.15)];
    let mut spreads = Vec::new();
    let mut samples = Vec::new();
    let mut notes = Vec::new();
    for (i, odo) in motions.iter().enumerate() {
        let t = match tracker(plugins, name, 1) {
            Ok(t) => t,
            Err(e) => return (Check::fail(NAME, e), None),
        };
        let mut poses = vec![START; HYPOTHESES];
        if let Err(e) = step(&*t, &motion(1, *odo), &mut poses) {
            return (Check::fail(NAME, format!("odometry {odo:?}: {e}")), None);
        }
        if poses.iter().any(|p| !p.is_finite()) {
            return (
                Check::fail(NAME, format!("odometry {odo:?}: a non-finite prediction")),
                None,
            );
        }
        let expected = START.compose(odo);
        let (bias, bias_th, spread, spread_th) = statistics(&poses, &expected);
        let n = (HYPOTHESES as f64).sqrt();
        let allowed = 0.1 * odo.x.hypot(odo.y) + 3.0 * spread / n + 1e-9;
        let allowed_th = 0.1 * odo.theta.abs() + 3.0 * spread_th / n + 1e-9;
        if bias > allowed || bias_th > allowed_th {
            return (
                Check::fail(
                    NAME,
                    format!(
                        "odometry {:.2} m, {:.2} rad: the predictions' mean is {bias:.3} m and \
                         {bias_th:.3} rad from pose ⊕ odometry (allowed {allowed:.3} m, \
                         {allowed_th:.3} rad: 10 % of the motion plus three standard errors)",
                        odo.x.hypot(odo.y),
                        odo.theta
                    ),
                ),
                None,
            );
        }
        notes.push(format!(
            "{:.2} m: mean off by {bias:.3} m, spread {spread:.3} m / {spread_th:.3} rad",
            odo.x.hypot(odo.y)
        ));
        spreads.push((spread, spread_th));
        if i == motions.len() - 1 {
            samples = poses;
        }
    }
    let scatter = Check::pass(
        NAME,
        format!(
            "{HYPOTHESES} hypotheses from one pose; {}",
            notes.join("; ")
        ),
    );
    let (small, large) = (spreads[0], spreads[1]);
    // Below a nanometre (or nanoradian) is rounding, not randomness.
    const ZERO: f64 = 1e-9;
    if large.0 < ZERO && large.1 < ZERO && small.0 < ZERO && small.1 < ZERO {
        // Deterministic: every hypothesis moved alike; nothing to measure about spread.
        return (scatter, None);
    }
    if large.0 < small.0 - ZERO || large.1 < small.1 - ZERO {
        return (
            scatter,
            Some(Check::fail(
                SPREAD,
                format!(
                    "spread {:.3} m / {:.3} rad after 0.1 m but {:.3} m / {:.3} rad after 0.6 m: \
                     more motion should mean more uncertainty",
                    small.0, small.1, large.0, large.1
                ),
            )),
        );
    }
    let other = match tracker(plugins, name, 2) {
        Ok(t) => t,
        Err(e) => return (scatter, Some(Check::fail(SPREAD, e))),
    };
    let mut poses = vec![START; HYPOTHESES];
    if let Err(e) = step(&*other, &motion(1, motions[1]), &mut poses) {
        return (scatter, Some(Check::fail(SPREAD, format!("seed 2: {e}"))));
    }
    let same = poses
        .iter()
        .zip(&samples)
        .all(|(a, b)| pose_bits(a) == pose_bits(b));
    let spread = Check::expect(
        SPREAD,
        !same,
        if same {
            "seeds 1 and 2 drew the same predictions: the tracker's randomness does not come \
             from its seed"
                .to_owned()
        } else {
            format!(
                "spread {:.3} → {:.3} m, {:.3} → {:.3} rad from 0.1 to 0.6 m of odometry; seeds \
                 1 and 2 draw differently",
                small.0, large.0, small.1, large.1
            )
        },
    );
    (scatter, Some(spread))
}

fn bad_odometry(plugins: &dyn Plugins, name: &str) -> Check {
    const NAME: &str = "bad odometry is an error";
    let nan = Pose2::new(f64::NAN, 0.0, 0.1);
    let inf = Pose2::new(0.1, 0.0, f64::INFINITY);
    let mut notes = Vec::new();
    for (what, odo) in [("NaN odometry", nan), ("infinite odometry", inf)] {
        let t = match tracker(plugins, name, 1) {
            Ok(t) => t,
            Err(e) => return Check::fail(NAME, e),
        };
        let m = MotionInput {
            previous_motion: Pose2::new(0.1, 0.0, 0.0),
            ..motion(1, odo)
        };
        let mut poses = vec![START; 4];
        if let Err(p) = no_panic(|| (t.should_process(&m), t.doubts(&m))) {
            return Check::fail(NAME, format!("{what}: should_process or doubts {p}"));
        }
        match no_panic(|| t.predict(&m, &mut poses)) {
            Err(p) => return Check::fail(NAME, format!("{what}: {p}")),
            Ok(Ok(())) => {
                return Check::fail(
                    NAME,
                    format!(
                        "{what}: accepted without an error (predictions {:?})",
                        poses[0]
                    ),
                );
            }
            Ok(Err(e)) => notes.push(format!("{what}: \"{e}\"")),
        }
    }
    // No odometry at all is a log without it: an answer (e.g. constant velocity) or an
    // error, never a panic or a non-finite pose.
    let t = match tracker(plugins, name, 1) {
        Ok(t) => t,
        Err(e) => return Check::fail(NAME, e),
    };
    let m = MotionInput {
        has_odometry: false,
        odometry: Pose2::IDENTITY,
        ..motion(1, Pose2::new(0.2, 0.0, 0.05))
    };
    let mut poses = vec![START; 4];
    match no_panic(|| (t.should_process(&m), t.predict(&m, &mut poses))) {
        Err(p) => return Check::fail(NAME, format!("no odometry: {p}")),
        Ok((_, Ok(()))) if poses.iter().any(|p| !p.is_finite()) => {
            return Check::fail(
                NAME,
                "no odometry: a non-finite prediction without an error",
            );
        }
        Ok((_, Ok(()))) => notes.push("no odometry: ok".to_owned()),
        Ok((_, Err(e))) => notes.push(format!("no odometry: error (\"{e}\")")),
    }
    Check::pass(NAME, notes.join("; "))
}
