//! `example_blended_odometry`: the odometry increment blended with the previous corrected
//! motion.

use slam_core::stages::{MotionInput, Tracker};
use slam_core::{Pose2, Result, SlamError, normalize_angle, params};

params! {
    /// Parameters of the blended-odometry tracker.
    pub struct BlendedOdometryParams {
        /// Weight of the odometry increment; the rest goes to the previous interval's corrected
        /// motion, scaled to this interval's length. 1 is plain odometry.
        odometry_weight: f64 = 0.9, range(0.0, 1.0);
        /// Odometry travel after which a scan is processed, metres (tinySLAM's pipeline: 0.2).
        min_travel: f64 = 0.2, range(0.0, 100.0);
        /// Odometry rotation after which a scan is processed, radians (tinySLAM's pipeline: 0.1).
        min_rotation: f64 = 0.1, range(0.0, 10.0);
    }
}

/// The `example_blended_odometry` tracker.
pub struct BlendedOdometry {
    p: BlendedOdometryParams,
}

impl BlendedOdometry {
    pub fn new(p: BlendedOdometryParams) -> Self {
        BlendedOdometry { p }
    }

    /// The previous corrected motion scaled to an interval of `dt` seconds, if there is one.
    fn extrapolated(m: &MotionInput) -> Option<Pose2> {
        (m.previous_dt > 0.0 && m.dt.is_finite() && m.previous_motion.is_finite()).then(|| {
            let s = m.dt / m.previous_dt;
            Pose2::new(
                m.previous_motion.x * s,
                m.previous_motion.y * s,
                normalize_angle(m.previous_motion.theta * s),
            )
        })
    }
}

impl Tracker for BlendedOdometry {
    fn should_process(&self, m: &MotionInput) -> bool {
        if !m.has_odometry || (self.p.min_travel <= 0.0 && self.p.min_rotation <= 0.0) {
            return true;
        }
        m.odometry.x.hypot(m.odometry.y) >= self.p.min_travel
            || normalize_angle(m.odometry.theta).abs() >= self.p.min_rotation
    }

    fn predict(&self, m: &MotionInput, poses: &mut [Pose2]) -> Result<()> {
        let inc = if m.has_odometry {
            if !m.odometry.is_finite() {
                return Err(SlamError::new(format!(
                    "step {}: the odometry increment {:?} is not finite",
                    m.step, m.odometry
                )));
            }
            match Self::extrapolated(m) {
                Some(v) => {
                    let w = self.p.odometry_weight;
                    Pose2::new(
                        w * m.odometry.x + (1.0 - w) * v.x,
                        w * m.odometry.y + (1.0 - w) * v.y,
                        normalize_angle(
                            m.odometry.theta
                                + (1.0 - w) * normalize_angle(v.theta - m.odometry.theta),
                        ),
                    )
                }
                None => m.odometry,
            }
        } else {
            // Without odometry: constant velocity.
            Self::extrapolated(m).unwrap_or(Pose2::IDENTITY)
        };
        for p in poses.iter_mut() {
            *p = p.compose(&inc);
        }
        Ok(())
    }
}
