/*!
Tracker `"odometry_model"`: the odometry motion model of Thrun, Burgard & Fox, *Probabilistic
Robotics* § 5.4 (`sample_motion_model_odometry`), as ROS amcl's `diff` model implements it
(navigation/amcl `sensors/amcl_odom.cpp`), with amcl's defaults and update gating.

**Motion.** An odometry increment is split into a rotation towards the direction of travel
δrot1, a translation δtrans and a second rotation δrot2. Each particle draws
`δ̂rot1 = δrot1 − N(√(α1·δrot1² + α2·δtrans²))`,
`δ̂trans = δtrans − N(√(α3·δtrans² + α4·δrot1² + α4·δrot2²))`,
`δ̂rot2 = δrot2 − N(√(α1·δrot2² + α2·δtrans²))` and moves by them. As amcl does, the rotations
in the noise terms are taken modulo a half turn (driving backwards is not a half-turn
rotation), and δrot1 is 0 below 1 cm of travel.

GMapping's `sampled_odometry` (plugins/tracker-sampled) draws x, y and θ noise in the base
frame with srr/srt/str/stt; it is a different parametrisation, not the alpha1..4 model AMCL
is tuned with, hence a tracker of its own.

**Gating.** amcl updates its filter when the odometry moved more than `update_min_d` along x
or y or turned more than `update_min_a` since the last update (default 0.2 m, π/6).

**Randomness.** Particle h of processed step s draws from the stream (seed, s, h).
*/

use slam_core::capabilities::Capability;
use slam_core::rng::{standard_normal, stream};
use slam_core::stages::{MotionInput, Tracker};
use slam_core::{Pose2, Result, SlamError, Stage, StageKind, factory, normalize_angle};

slam_core::params! {
    /// Parameters of the `odometry_model` tracker.
    pub struct OdometryModelParams {
        /// Rotation noise from rotation. Default 0.2: amcl `odom_alpha1`.
        alpha1: f64 = 0.2, range(0.0, 10.0);
        /// Rotation noise from translation. Default 0.2: amcl `odom_alpha2`.
        alpha2: f64 = 0.2, range(0.0, 10.0);
        /// Translation noise from translation. Default 0.2: amcl `odom_alpha3`.
        alpha3: f64 = 0.2, range(0.0, 10.0);
        /// Translation noise from rotation. Default 0.2: amcl `odom_alpha4`.
        alpha4: f64 = 0.2, range(0.0, 10.0);
        /// Travel along x or y (m) that triggers an update. Default 0.2: amcl `update_min_d`.
        update_min_d: f64 = 0.2, range(0.0, 100.0);
        /// Rotation (rad) that triggers an update. Default π/6: amcl `update_min_a`.
        update_min_a: f64 = 0.5235987755982988, range(0.0, 10.0);
    }
}

/// The `odometry_model` tracker.
#[derive(Debug)]
pub struct OdometryModel {
    params: OdometryModelParams,
    seed: u64,
}

/// The angle modulo a half turn, smallest magnitude (amcl's `min(|a|, |π − a|)`).
fn half_turn(a: f64) -> f64 {
    let a = normalize_angle(a);
    a.abs().min(normalize_angle(a - std::f64::consts::PI).abs())
}

impl OdometryModel {
    pub fn new(params: OdometryModelParams, seed: u64) -> Self {
        OdometryModel { params, seed }
    }

    /// One draw of `pose` moved by the increment `delta` (base frame at `pose`).
    pub fn draw(&self, pose: &Pose2, delta: &Pose2, rng: &mut slam_core::rng::StreamRng) -> Pose2 {
        let p = &self.params;
        let trans = delta.x.hypot(delta.y);
        let rot1 = if trans < 0.01 {
            0.0
        } else {
            delta.y.atan2(delta.x)
        };
        let rot2 = normalize_angle(delta.theta - rot1);
        let (n1, n2) = (half_turn(rot1), half_turn(rot2));
        let mut gauss = |var: f64| {
            if var <= 0.0 {
                0.0
            } else {
                var.sqrt() * standard_normal(rng)
            }
        };
        let rot1_hat = rot1 - gauss(p.alpha1 * n1 * n1 + p.alpha2 * trans * trans);
        let trans_hat = trans - gauss(p.alpha3 * trans * trans + p.alpha4 * (n1 * n1 + n2 * n2));
        let rot2_hat = rot2 - gauss(p.alpha1 * n2 * n2 + p.alpha2 * trans * trans);
        let heading = pose.theta + rot1_hat;
        Pose2::new(
            pose.x + trans_hat * heading.cos(),
            pose.y + trans_hat * heading.sin(),
            normalize_angle(pose.theta + rot1_hat + rot2_hat),
        )
    }
}

impl Tracker for OdometryModel {
    fn should_process(&self, motion: &MotionInput) -> bool {
        let d = &motion.odometry;
        !motion.has_odometry
            || d.x.abs() > self.params.update_min_d
            || d.y.abs() > self.params.update_min_d
            || normalize_angle(d.theta).abs() > self.params.update_min_a
    }

    fn predict(&self, motion: &MotionInput, poses: &mut [Pose2]) -> Result<()> {
        if !motion.has_odometry {
            return Err(SlamError::new(
                "odometry_model samples from odometry, and the log has none",
            ));
        }
        if !motion.odometry.is_finite() {
            return Err(SlamError::new(format!(
                "step {}: the odometry increment {:?} is not finite",
                motion.step, motion.odometry
            )));
        }
        for (h, pose) in poses.iter_mut().enumerate() {
            let mut rng = stream(self.seed, &[motion.step, h as u64]);
            *pose = self.draw(pose, &motion.odometry, &mut rng);
        }
        Ok(())
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<OdometryModelParams>(
            StageKind::Tracker,
            "odometry_model",
            env!("CARGO_PKG_VERSION"),
            "Probabilistic Robotics' odometry motion model (amcl diff, alpha1..4), amcl's update gating",
            |p, seed| Ok(Stage::Tracker(Box::new(OdometryModel::new(p, seed)))),
        )
        .with_capabilities(&[(Capability::Stochastic, true)]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motion(step: u64, odometry: Pose2) -> MotionInput {
        MotionInput {
            step,
            stamp: 0.0,
            dt: 0.1,
            odometry,
            has_odometry: true,
            previous_motion: Pose2::IDENTITY,
            previous_dt: 0.1,
        }
    }

    #[test]
    fn draws_have_the_models_spread() {
        let t = OdometryModel::new(OdometryModelParams::default(), 1);
        // Straight ahead 1 m: rot1 = rot2 = 0, σ_trans = √0.2, σ_rot1 = σ_rot2 = √0.2.
        let n = 20_000;
        let mut rng = stream(3, &[]);
        let d: Vec<Pose2> = (0..n)
            .map(|_| t.draw(&Pose2::IDENTITY, &Pose2::new(1.0, 0.0, 0.0), &mut rng))
            .collect();
        let mean_r = d.iter().map(|p| p.x.hypot(p.y)).sum::<f64>() / n as f64;
        let sd_r = (d
            .iter()
            .map(|p| (p.x.hypot(p.y) - mean_r).powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        let sd_t = (d.iter().map(|p| p.theta.powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean_r - 1.0).abs() < 0.02, "{mean_r}");
        // |trans_hat| folds the few negative draws; σ √0.2 = 0.447.
        assert!((sd_r - 0.447).abs() < 0.03, "{sd_r}");
        // θ = rot1_hat + rot2_hat: σ √0.4 = 0.632.
        assert!((sd_t - 0.632).abs() < 0.02, "{sd_t}");
        // No motion, no noise.
        let p = Pose2::new(1.0, 2.0, 0.5);
        assert_eq!(t.draw(&p, &Pose2::IDENTITY, &mut rng), p);
    }

    #[test]
    fn backwards_driving_is_not_a_half_turn_of_noise() {
        let p = OdometryModelParams {
            alpha2: 0.0,
            alpha3: 0.0,
            alpha4: 0.0,
            ..Default::default()
        };
        let t = OdometryModel::new(p, 1);
        let mut rng = stream(4, &[]);
        for _ in 0..100 {
            let q = t.draw(&Pose2::IDENTITY, &Pose2::new(-0.5, 0.0, 0.0), &mut rng);
            assert!(
                (q.x + 0.5).abs() < 1e-9 && q.y.abs() < 1e-9 && q.theta.abs() < 1e-9,
                "{q:?}"
            );
        }
    }

    #[test]
    fn gates_and_draws_from_named_streams() {
        let t = OdometryModel::new(OdometryModelParams::default(), 9);
        assert!(!t.should_process(&motion(1, Pose2::new(0.15, 0.1, 0.3))));
        assert!(t.should_process(&motion(1, Pose2::new(0.0, -0.25, 0.0))));
        assert!(t.should_process(&motion(1, Pose2::new(0.0, 0.0, 0.6))));
        let mut poses = vec![Pose2::new(1.0, 1.0, 0.0); 3];
        t.predict(&motion(4, Pose2::new(0.3, 0.0, 0.1)), &mut poses)
            .unwrap();
        for (h, got) in poses.iter().enumerate() {
            let mut rng = stream(9, &[4, h as u64]);
            assert_eq!(
                *got,
                t.draw(
                    &Pose2::new(1.0, 1.0, 0.0),
                    &Pose2::new(0.3, 0.0, 0.1),
                    &mut rng
                )
            );
        }
        assert_ne!(poses[0], poses[1]);
        let mut m = motion(1, Pose2::IDENTITY);
        m.has_odometry = false;
        assert!(
            t.predict(&m, &mut poses)
                .unwrap_err()
                .to_string()
                .contains("odometry")
        );
    }
}
