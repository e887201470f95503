/*!
Planar motion models shared by the tracker plugins.

* SE(2) exponential and logarithm, and [`scale_motion`]: the constant-velocity extrapolation of
  a corrected motion over another interval.
* [`MotionLimits`]: odometry plausibility. Wheel odometry fails in ways a motion model must
  not believe: it **stalls** (messages keep coming but report no motion while the robot turns;
  USB latency, dropped serial packets) and then **catches up** in one increment, it **jumps**
  (a reset, a robot pushed by hand), and wheels **slip**. Each of these is a change of velocity
  that no robot can make. The limits compare the odometry increment of an interval with the
  constant-velocity extrapolation of the previous *corrected* interval: where the two differ by
  more than the robot's acceleration limits allow over the time between the intervals (plus a
  slack for the noise of the corrected motion), the odometry is not trusted and the increment
  is clamped to the nearest plausible one. A stall followed by a catch-up then predicts a turn
  that continues at about the rate the scan matcher measured, instead of composing the whole
  catch-up on top of the rotation the matcher already found.

The clamp leaves plausible increments bit-identical, so a log whose odometry never breaks the
limits runs exactly as without them.
*/

use slam_core::stages::MotionInput;
use slam_core::{Pose2, normalize_angle};

/// `exp(k · log(m))`: the motion of a body that keeps the twist that produced `m`, over `k`
/// times the time. Scaling (x, y, θ) component-wise would cut the arc of a turning robot.
pub fn scale_motion(m: &Pose2, k: f64) -> Pose2 {
    let (vx, vy, w) = se2_log(m);
    se2_exp(k * vx, k * vy, k * w)
}

/// `(A, B)` of the SE(2) left Jacobian `V = [[A, −B], [B, A]]`: A = sin θ / θ, B = (1 − cos θ) / θ.
fn jacobian_terms(theta: f64) -> (f64, f64) {
    if theta.abs() < 1e-6 {
        // Taylor series: the closed forms lose all precision near 0.
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, theta / 2.0 - theta * t2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta)
    }
}

/// Twist (vx, vy, ω) whose exponential is `m`; ω wrapped into (−π, π].
pub fn se2_log(m: &Pose2) -> (f64, f64, f64) {
    let w = normalize_angle(m.theta);
    let (a, b) = jacobian_terms(w);
    let det = a * a + b * b;
    ((a * m.x + b * m.y) / det, (-b * m.x + a * m.y) / det, w)
}

/// The motion reached by following twist (vx, vy, ω) for unit time.
pub fn se2_exp(vx: f64, vy: f64, w: f64) -> Pose2 {
    let (a, b) = jacobian_terms(w);
    Pose2::new(a * vx - b * vy, b * vx + a * vy, normalize_angle(w))
}

/// The constant-velocity extrapolation of the previous corrected motion over this interval,
/// if both intervals have a usable length.
pub fn constant_velocity(motion: &MotionInput) -> Option<Pose2> {
    let (dt, prev) = (motion.dt, motion.previous_dt);
    let usable = dt.is_finite()
        && prev.is_finite()
        && dt >= 0.0
        && prev > 0.0
        && motion.previous_motion.is_finite();
    usable.then(|| scale_motion(&motion.previous_motion, dt / prev))
}

/// Slack for the noise of the corrected motion the odometry is compared with, metres and
/// radians per interval: a few times a scan matcher's error (1–2 cm, 0.5°), so matching noise
/// alone never makes odometry implausible.
pub const SLACK_TRANSLATION: f64 = 0.05;
pub const SLACK_ROTATION: f64 = 0.05;

/// Shortest interval the judgement takes a stamp difference for, seconds. Logs whose stamps are
/// delivery times bunch scans and odometry together: on Intel 10 % of the scan intervals are
/// under 2 ms while the robot moves between them as far as in the others (~0.2 s), and taken
/// at face value 22 % of its intervals would break the limits; with intervals of at least
/// 0.1 s, 6 of 13 631 do (ACES and FR079, whose scans are 0.12–0.24 s apart: none either way).
pub const MIN_INTERVAL: f64 = 0.1;

/// How fast the robot's velocity can change: the bounds against which odometry is judged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionLimits {
    /// Largest change of forward or sideways speed, m/s²; 0 turns the limit off.
    pub linear_acceleration: f64,
    /// Largest change of turn rate, rad/s²; 0 turns the limit off.
    pub angular_acceleration: f64,
}

/// An odometry increment as judged by [`MotionLimits::judge`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Judged {
    /// The increment to predict with: the odometry's own, or the nearest plausible one.
    pub increment: Pose2,
    /// Whether the odometry broke a limit (and `increment` is not the odometry's).
    pub clamped: bool,
}

impl MotionLimits {
    pub const OFF: MotionLimits = MotionLimits {
        linear_acceleration: 0.0,
        angular_acceleration: 0.0,
    };

    pub fn is_off(&self) -> bool {
        self.linear_acceleration <= 0.0 && self.angular_acceleration <= 0.0
    }

    /// Judges `motion.odometry` against the constant-velocity extrapolation `r` of the previous
    /// corrected interval. In twist coordinates over the interval (the displacement along a
    /// constant-twist arc), the odometry may differ from `r` by `a·τ·dt` (a velocity change of
    /// at most `a·τ` between intervals whose middles are `τ = (dt + previous_dt)/2` apart,
    /// sustained over `dt`) plus the slack, scaled by `1 + dt/previous_dt` because `r` carries
    /// the previous interval's noise stretched to this one. Beyond that each component is
    /// clamped to the bound. Both intervals count as at least [`MIN_INTERVAL`] long. Without
    /// odometry, limits, or a previous interval, the odometry stands.
    pub fn judge(&self, motion: &MotionInput) -> Judged {
        let unchanged = Judged {
            increment: motion.odometry,
            clamped: false,
        };
        if self.is_off() || !motion.has_odometry || !motion.odometry.is_finite() {
            return unchanged;
        }
        if !(motion.dt.is_finite() && motion.previous_dt.is_finite())
            || motion.dt < 0.0
            || motion.previous_dt <= 0.0
        {
            return unchanged;
        }
        let (dt, prev) = (
            motion.dt.max(MIN_INTERVAL),
            motion.previous_dt.max(MIN_INTERVAL),
        );
        let Some(reference) = constant_velocity(&MotionInput {
            dt,
            previous_dt: prev,
            ..*motion
        }) else {
            return unchanged;
        };
        let tau = 0.5 * (dt + prev);
        let stretch = 1.0 + dt / prev;
        let bound = |accel: f64, slack: f64| {
            if accel > 0.0 {
                accel * tau * dt + slack * stretch
            } else {
                f64::INFINITY
            }
        };
        let b_xy = bound(self.linear_acceleration, SLACK_TRANSLATION);
        let b_th = bound(self.angular_acceleration, SLACK_ROTATION);
        let (ox, oy, ow) = se2_log(&motion.odometry);
        let (rx, ry, rw) = se2_log(&reference);
        let (ex, ey, ew) = (ox - rx, oy - ry, normalize_angle(ow - rw));
        if ex.abs() <= b_xy && ey.abs() <= b_xy && ew.abs() <= b_th {
            return unchanged;
        }
        Judged {
            increment: se2_exp(
                rx + ex.clamp(-b_xy, b_xy),
                ry + ey.clamp(-b_xy, b_xy),
                rw + ew.clamp(-b_th, b_th),
            ),
            clamped: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() < tol
            && (a.y - b.y).abs() < tol
            && normalize_angle(a.theta - b.theta).abs() < tol
    }

    fn motion(odometry: Pose2, dt: f64, previous_motion: Pose2, previous_dt: f64) -> MotionInput {
        MotionInput {
            step: 5,
            stamp: 1.0,
            dt,
            odometry,
            has_odometry: true,
            previous_motion,
            previous_dt,
        }
    }

    const LIMITS: MotionLimits = MotionLimits {
        linear_acceleration: 2.0,
        angular_acceleration: 4.0,
    };

    #[test]
    fn log_and_exp_are_inverse_and_scaling_follows_the_arc() {
        for m in [
            Pose2::new(0.3, -0.2, 1e-9),
            Pose2::new(-1.0, 2.0, 3.0),
            Pose2::new(0.0, 0.0, -2.5),
        ] {
            let (vx, vy, w) = se2_log(&m);
            assert!(close(&se2_exp(vx, vy, w), &m, 1e-12));
        }
        let arc = Pose2::new(0.4, 0.05, 0.25);
        assert!(close(&scale_motion(&arc, 2.0), &arc.compose(&arc), 1e-12));
    }

    #[test]
    fn plausible_odometry_is_kept_bit_for_bit() {
        // Turning at 1 rad/s, speeding up a little: well inside the limits.
        let m = motion(
            Pose2::new(0.1, 0.001, 0.21),
            0.2,
            Pose2::new(0.1, 0.0, 0.2),
            0.2,
        );
        assert_eq!(
            LIMITS.judge(&m),
            Judged {
                increment: m.odometry,
                clamped: false
            }
        );
        // Off, without odometry, or without a previous interval: never judged.
        let stalled = motion(Pose2::IDENTITY, 0.2, Pose2::new(0.0, 0.0, 0.35), 0.2);
        assert!(!MotionLimits::OFF.judge(&stalled).clamped);
        assert!(
            !LIMITS
                .judge(&motion(Pose2::IDENTITY, 0.2, stalled.previous_motion, 0.0))
                .clamped
        );
        let mut none = stalled;
        none.has_odometry = false;
        assert!(!LIMITS.judge(&none).clamped);
    }

    #[test]
    fn a_stall_and_its_catch_up_are_clamped_towards_the_measured_turn() {
        // The matcher measured a turn of 0.35 rad per 0.2 s (1.75 rad/s). The odometry stalls
        // (reports nothing), then catches up 1.48 rad (85°) in one interval.
        let turn = Pose2::new(0.0, 0.0, 0.35);
        let bound = 4.0 * 0.2 * 0.2 + SLACK_ROTATION * 2.0;
        let stall = LIMITS.judge(&motion(Pose2::IDENTITY, 0.2, turn, 0.2));
        assert!(stall.clamped);
        assert!(
            (stall.increment.theta - (0.35 - bound)).abs() < 1e-12,
            "{stall:?}"
        );
        let catch_up = LIMITS.judge(&motion(Pose2::new(0.0, 0.0, 1.48), 0.2, turn, 0.2));
        assert!(catch_up.clamped);
        assert!(
            (catch_up.increment.theta - (0.35 + bound)).abs() < 1e-12,
            "{catch_up:?}"
        );
        // The same catch-up spread over a long interval (a gated tracker that skipped the
        // stalled scans) is a plausible turn and stands.
        let long = motion(
            Pose2::new(0.0, 0.0, 1.48),
            1.0,
            Pose2::new(0.0, 0.0, 0.1),
            0.2,
        );
        assert!(!LIMITS.judge(&long).clamped);
    }

    #[test]
    fn bunched_stamps_are_not_taken_for_sudden_motion() {
        // Two scans delivered 1 ms apart after a 0.4 s gap, each 0.065 rad on from the one
        // before: the robot turns steadily, only the stamps bunch.
        let m = motion(
            Pose2::new(0.0, 0.0, 0.065),
            0.001,
            Pose2::new(0.0, 0.0, 0.074),
            0.4,
        );
        assert!(!LIMITS.judge(&m).clamped);
        let m = motion(
            Pose2::new(0.0, 0.0, 0.078),
            0.39,
            Pose2::new(0.0, 0.0, 0.066),
            0.009,
        );
        assert!(!LIMITS.judge(&m).clamped);
    }

    #[test]
    fn a_jump_is_clamped_in_translation() {
        // Driving straight at 0.5 m/s; the odometry jumps 1 m sideways.
        let m = motion(
            Pose2::new(0.1, 1.0, 0.0),
            0.2,
            Pose2::new(0.1, 0.0, 0.0),
            0.2,
        );
        let j = LIMITS.judge(&m);
        let bound = 2.0 * 0.2 * 0.2 + SLACK_TRANSLATION * 2.0;
        assert!(
            j.clamped && close(&j.increment, &Pose2::new(0.1, bound, 0.0), 1e-12),
            "{j:?}"
        );
    }

    #[test]
    fn constant_velocity_needs_both_intervals() {
        let m = motion(Pose2::IDENTITY, 0.2, Pose2::new(0.3, 0.0, 0.0), 0.1);
        assert!(close(
            &constant_velocity(&m).unwrap(),
            &Pose2::new(0.6, 0.0, 0.0),
            1e-12
        ));
        assert_eq!(
            constant_velocity(&motion(Pose2::IDENTITY, f64::NAN, m.previous_motion, 0.1)),
            None
        );
        assert_eq!(
            constant_velocity(&motion(Pose2::IDENTITY, 0.1, m.previous_motion, 0.0)),
            None
        );
    }
}
