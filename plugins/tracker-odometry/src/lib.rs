/*!
Tracker plugins: the odometry-increment motion model.

`"odometry"` predicts every hypothesis as `pose ⊕ odometry increment`, deterministically, as
tinySLAM (`ts_iterative_map_building` in `CoreSLAM_state.c`) and BreezySLAM
(`SinglePositionSLAM`) do before their search. When a log has no odometry it falls back to a
constant-velocity model: the previous corrected motion, extrapolated over the new interval at
the same twist. The distance / rotation / time gates decide which scans are processed at all
(tinySLAM processes every scan: all gates default to 0).

Odometry is not believed blindly: an increment whose implied change of speed or turn rate
against the previous corrected interval exceeds `max_linear_acceleration` /
`max_angular_acceleration` is clamped to the nearest plausible one (`slam_motion::MotionLimits`:
a stalled odometry that then catches up in one message, a jump, a slip). The count of clamped
increments is a tracker statistic in `run.json`.
*/

use std::sync::atomic::{AtomicU64, Ordering};

use slam_core::capabilities::Capability;
use slam_core::stages::{MotionInput, Tracker};
use slam_core::{Pose2, Result, SlamError, Stage, StageKind, factory, normalize_angle};
use slam_motion::{MotionLimits, constant_velocity};

slam_core::params! {
    /// Parameters of the `odometry` tracker.
    pub struct OdometryParams {
        /// Translation since the last processed scan that triggers processing, metres; 0 turns
        /// the gate off. Default 0: tinySLAM (`ts_iterative_map_building`) processes every scan.
        /// Without odometry this gate and `min_rotation` pass every scan.
        min_travel: f64 = 0.0, range(0.0, 100.0);
        /// Rotation since the last processed scan that triggers processing, radians; 0 turns
        /// the gate off. Default 0, as tinySLAM.
        min_rotation: f64 = 0.0, range(0.0, 10.0);
        /// Time since the last processed scan that triggers processing, seconds; 0 turns the
        /// gate off. Default 0, as tinySLAM.
        min_interval: f64 = 0.0, range(0.0, 3600.0);
        /// Without odometry, extrapolate the previous corrected motion at constant velocity
        /// (the same twist, over dt instead of previous_dt); false predicts no motion.
        /// Default true, this framework's choice: the references have no such model
        /// (BreezySLAM's `RMHC_SLAM` without odometry searches around the last pose, the `false`
        /// case), and extrapolating is the better guess when scans come at a steady rate.
        constant_velocity: bool = true;
        /// Largest change of speed between processed intervals the odometry may imply, m/s²;
        /// beyond it the increment is clamped to the nearest plausible one. 0 turns the check
        /// off. Default 2.0, this framework's choice (no reference system checks odometry):
        /// above what indoor robots do (the benchmark logs' odometry changes speed by at most
        /// 2.2 m/s² between scans) and far below a stall's catch-up or a jump.
        max_linear_acceleration: f64 = 2.0, range(0.0, 1000.0);
        /// Largest change of turn rate between processed intervals, rad/s²; 0 turns the check
        /// off. Default 4.0 (the benchmark logs: 99.9 % of scan intervals below 3.3 rad/s²).
        max_angular_acceleration: f64 = 4.0, range(0.0, 1000.0);
    }
}

/// The `odometry` tracker.
#[derive(Debug)]
pub struct OdometryTracker {
    params: OdometryParams,
    limits: MotionLimits,
    /// Processed intervals whose odometry broke a limit.
    clamped: AtomicU64,
}

impl OdometryTracker {
    pub fn new(params: OdometryParams) -> Self {
        let limits = MotionLimits {
            linear_acceleration: params.max_linear_acceleration,
            angular_acceleration: params.max_angular_acceleration,
        };
        OdometryTracker {
            params,
            limits,
            clamped: AtomicU64::new(0),
        }
    }

    pub fn params(&self) -> &OdometryParams {
        &self.params
    }

    /// The motion this tracker applies to every hypothesis for `motion`: the odometry
    /// increment, clamped to the motion limits.
    pub fn increment(&self, motion: &MotionInput) -> Pose2 {
        self.judged(motion).0
    }

    /// The increment, and whether the odometry broke a limit.
    fn judged(&self, motion: &MotionInput) -> (Pose2, bool) {
        if motion.has_odometry {
            let j = self.limits.judge(motion);
            return (j.increment, j.clamped);
        }
        if !self.params.constant_velocity {
            return (Pose2::IDENTITY, false);
        }
        (constant_velocity(motion).unwrap_or(Pose2::IDENTITY), false)
    }
}

impl Tracker for OdometryTracker {
    fn should_process(&self, motion: &MotionInput) -> bool {
        let p = &self.params;
        if p.min_travel <= 0.0 && p.min_rotation <= 0.0 && p.min_interval <= 0.0 {
            return true;
        }
        // Without odometry there is no travel to measure: the motion the tracker would
        // predict starts at nothing and stays there until a scan is processed, so a travel
        // gate would never open (tinySLAM processed 1 scan of the 360 of a log without
        // odometry). Every scan is matched, as tinySLAM's own loop does without odometry.
        if !motion.has_odometry {
            return true;
        }
        let inc = self.increment(motion);
        (p.min_travel > 0.0 && inc.norm() >= p.min_travel)
            || (p.min_rotation > 0.0 && normalize_angle(inc.theta).abs() >= p.min_rotation)
            || (p.min_interval > 0.0 && motion.dt >= p.min_interval)
    }

    fn predict(&self, motion: &MotionInput, poses: &mut [Pose2]) -> Result<()> {
        if motion.has_odometry && !motion.odometry.is_finite() {
            return Err(SlamError::new(format!(
                "step {}: the odometry increment {:?} is not finite",
                motion.step, motion.odometry
            )));
        }
        let (inc, clamped) = self.judged(motion);
        if clamped {
            self.clamped.fetch_add(1, Ordering::Relaxed);
        }
        for p in poses.iter_mut() {
            *p = p.compose(&inc);
        }
        Ok(())
    }

    fn stats(&self) -> Vec<(String, f64)> {
        vec![(
            "odometry_clamped".into(),
            self.clamped.load(Ordering::Relaxed) as f64,
        )]
    }

    fn doubts(&self, motion: &MotionInput) -> bool {
        self.judged(motion).1
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<OdometryParams>(
        StageKind::Tracker,
        "odometry",
        env!("CARGO_PKG_VERSION"),
        "Predicts pose ⊕ odometry increment (constant velocity without odometry), tinySLAM-style",
        |p, _seed| Ok(Stage::Tracker(Box::new(OdometryTracker::new(p)))),
    )
    .with_capabilities(&[(Capability::Stochastic, false)])]
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::params::ParamValues;

    fn motion(odometry: Option<Pose2>, dt: f64, previous: Pose2, previous_dt: f64) -> MotionInput {
        MotionInput {
            step: 3,
            stamp: 10.0,
            dt,
            odometry: odometry.unwrap_or_default(),
            has_odometry: odometry.is_some(),
            previous_motion: previous,
            previous_dt,
        }
    }

    fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() < tol
            && (a.y - b.y).abs() < tol
            && normalize_angle(a.theta - b.theta).abs() < tol
    }

    #[test]
    fn predicts_composition_with_odometry_for_every_hypothesis() {
        // Without limits, odometry wins over any previous motion.
        let t = OdometryTracker::new(OdometryParams {
            max_linear_acceleration: 0.0,
            max_angular_acceleration: 0.0,
            ..Default::default()
        });
        let odo = Pose2::new(0.5, 0.1, 0.2);
        let start = [
            Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2),
            Pose2::new(-3.0, 0.0, 3.0),
        ];
        let mut poses = start;
        t.predict(
            &motion(Some(odo), 0.1, Pose2::new(9.0, 9.0, 1.0), 0.1),
            &mut poses,
        )
        .unwrap();
        // Hand-computed for the first: heading +y, so forward 0.5 is +y and left 0.1 is −x.
        assert!(close(
            &poses[0],
            &Pose2::new(0.9, 2.5, std::f64::consts::FRAC_PI_2 + 0.2),
            1e-12
        ));
        assert!(close(&poses[1], &start[1].compose(&odo), 1e-12));
        // Odometry wins over the previous motion and the heading wraps.
        assert!(poses[1].theta <= std::f64::consts::PI && poses[1].theta > -std::f64::consts::PI);
    }

    #[test]
    fn without_odometry_extrapolates_constant_velocity() {
        let t = OdometryTracker::new(OdometryParams::default());
        // A straight motion scales linearly.
        let m = motion(None, 0.2, Pose2::new(0.3, 0.0, 0.0), 0.1);
        assert!(close(&t.increment(&m), &Pose2::new(0.6, 0.0, 0.0), 1e-12));
        // An arc: twice the time along the same circle equals the motion applied twice.
        let arc = Pose2::new(0.4, 0.05, 0.25);
        let m = motion(None, 0.2, arc, 0.1);
        assert!(close(&t.increment(&m), &arc.compose(&arc), 1e-12));
        // Half the time, applied twice, gives the motion back.
        let half = t.increment(&motion(None, 0.05, arc, 0.1));
        assert!(close(&half.compose(&half), &arc, 1e-12));
        let mut poses = [Pose2::new(1.0, 1.0, 0.5)];
        t.predict(&m, &mut poses).unwrap();
        assert!(close(
            &poses[0],
            &Pose2::new(1.0, 1.0, 0.5).compose(&arc).compose(&arc),
            1e-12
        ));
    }

    #[test]
    fn constant_velocity_off_or_undefined_predicts_no_motion() {
        let off = OdometryTracker::new(OdometryParams {
            constant_velocity: false,
            ..Default::default()
        });
        let m = motion(None, 0.1, Pose2::new(0.3, 0.1, 0.2), 0.1);
        assert_eq!(off.increment(&m), Pose2::IDENTITY);
        let on = OdometryTracker::new(OdometryParams::default());
        assert_eq!(
            on.increment(&motion(None, 0.1, Pose2::new(0.3, 0.1, 0.2), 0.0)),
            Pose2::IDENTITY
        );
        assert_eq!(
            on.increment(&motion(None, f64::NAN, Pose2::new(0.3, 0.1, 0.2), 0.1)),
            Pose2::IDENTITY
        );
        let mut poses = [Pose2::new(4.0, 5.0, 6.0 - std::f64::consts::TAU)];
        off.predict(&m, &mut poses).unwrap();
        assert!(close(&poses[0], &Pose2::new(4.0, 5.0, 6.0), 1e-12));
    }

    #[test]
    fn without_odometry_every_scan_passes_the_travel_gates() {
        let gated = OdometryTracker::new(OdometryParams {
            min_travel: 0.2,
            min_rotation: 0.1,
            constant_velocity: false,
            ..Default::default()
        });
        assert!(gated.should_process(&motion(None, 0.1, Pose2::IDENTITY, 0.0)));
        assert!(!gated.should_process(&motion(Some(Pose2::IDENTITY), 0.1, Pose2::IDENTITY, 0.1)));
    }

    #[test]
    fn gates_process_every_scan_by_default_and_any_threshold_triggers() {
        let all = OdometryTracker::new(OdometryParams::default());
        assert!(all.should_process(&motion(Some(Pose2::IDENTITY), 0.0, Pose2::IDENTITY, 0.0)));

        let gated = OdometryTracker::new(OdometryParams {
            min_travel: 0.5,
            min_rotation: 0.3,
            min_interval: 2.0,
            ..Default::default()
        });
        let still = motion(Some(Pose2::new(0.1, 0.1, 0.1)), 0.5, Pose2::IDENTITY, 0.5);
        assert!(!gated.should_process(&still));
        assert!(gated.should_process(&motion(
            Some(Pose2::new(0.3, 0.4, 0.0)),
            0.5,
            Pose2::IDENTITY,
            0.5
        )));
        assert!(gated.should_process(&motion(
            Some(Pose2::new(0.0, 0.0, -0.3)),
            0.5,
            Pose2::IDENTITY,
            0.5
        )));
        assert!(gated.should_process(&motion(
            Some(Pose2::new(0.0, 0.0, 0.0)),
            2.0,
            Pose2::IDENTITY,
            0.5
        )));

        // A gate set to 0 is off, not "always reached".
        let travel_only = OdometryTracker::new(OdometryParams {
            min_travel: 0.5,
            ..Default::default()
        });
        assert!(!travel_only.should_process(&motion(
            Some(Pose2::new(0.0, 0.0, 3.0)),
            100.0,
            Pose2::IDENTITY,
            1.0
        )));

        // Without odometry the travel gate passes every scan: a gate on the constant-velocity
        // prediction never opened after a first scan with no motion before it.
        assert!(travel_only.should_process(&motion(None, 0.1, Pose2::IDENTITY, 0.0)));
        assert!(travel_only.should_process(&motion(None, 0.1, Pose2::new(0.3, 0.0, 0.0), 0.1)));
    }

    #[test]
    fn implausible_odometry_is_clamped_and_counted() {
        let t = OdometryTracker::new(OdometryParams::default());
        // The matcher measured 0.35 rad per 0.2 s; the odometry catches up 1.48 rad at once.
        let turn = Pose2::new(0.0, 0.0, 0.35);
        let catch_up = motion(Some(Pose2::new(0.0, 0.0, 1.48)), 0.2, turn, 0.2);
        let mut poses = [Pose2::IDENTITY];
        t.predict(&catch_up, &mut poses).unwrap();
        let bound = 4.0 * 0.2 * 0.2 + 2.0 * slam_motion::SLACK_ROTATION;
        assert!((poses[0].theta - (0.35 + bound)).abs() < 1e-12, "{poses:?}");
        // A plausible increment is composed as it is and not counted.
        let steady = motion(Some(Pose2::new(0.1, 0.0, 0.36)), 0.2, turn, 0.2);
        let mut poses = [Pose2::IDENTITY];
        t.predict(&steady, &mut poses).unwrap();
        assert_eq!(poses[0], Pose2::IDENTITY.compose(&steady.odometry));
        assert_eq!(t.stats(), vec![("odometry_clamped".to_owned(), 1.0)]);
        // The gates see the clamped motion: a stalled odometry during a measured turn still
        // reaches a rotation gate (0.35 − 0.26 rad).
        let gated = OdometryTracker::new(OdometryParams {
            min_rotation: 0.05,
            ..Default::default()
        });
        assert!(gated.should_process(&motion(Some(Pose2::IDENTITY), 0.2, turn, 0.2)));
    }

    #[test]
    fn factory_builds_a_tracker_from_defaults() {
        let f = &plugins()[0];
        let info = f.info();
        assert_eq!(
            (info.kind, info.name.as_str()),
            (StageKind::Tracker, "odometry")
        );
        assert!(info.params.iter().all(|s| !s.doc.is_empty()));
        let stage = f.create(&ParamValues::defaults(&info.params), 1).unwrap();
        assert!(matches!(stage, Stage::Tracker(_)));
    }
}
