/*!
Tracker `"sampled_odometry"`: GMapping's sampled odometry motion model and update gating
(openslam_gmapping `gridfastslam/motionmodel.cpp`, `MotionModel::drawFromMotion`, and the
gating in `GridSlamProcessor::processScan`, `gridfastslam/gridslamprocessor.cpp`).

**Motion.** For an odometry increment (δx, δy, δθ) in the frame of the previous odometry pose,
each particle draws
`x' = δx + N(srr|δx| + str|δθ| + 0.3·srr|δy|)`,
`y' = δy + N(srr|δy| + str|δθ| + 0.3·srr|δx|)`,
`θ' = δθ + N(stt|δθ| + srt·‖(δx, δy)‖)` and composes it with its pose.
GMapping draws once per *reading*, processed or not, so the noise of an interval between
processed scans is the sum of one draw per scan of the interval. This tracker does the same:
`should_process` (called by the engine for every scan, in order) records the odometry at each
scan, and `predict` draws once per recorded increment.

**Randomness.** Particle h of processed step s draws from the stream (seed, s, h): the same
numbers whatever the thread count or the order of particles.

**Gating.** A scan is processed when the odometry path since the last processed scan is at
least `linear_update` long (sum of per-scan translations, GMapping's `m_linearDistance`), or
its summed absolute rotation reaches `angular_update`, or — if `temporal_update` ≥ 0 — more
than `temporal_update` seconds passed.

**Implausible odometry** (this framework's addition; GMapping trusts every increment): an
interval whose odometry implies a change of speed or turn rate beyond `max_linear_acceleration`
/ `max_angular_acceleration` against the previous corrected interval is clamped to the nearest
plausible increment (`slam_motion::MotionLimits`) and drawn from once. GMapping's gates make it
rare: a stall followed by a catch-up within one processed interval adds up to the true motion.
*/

use std::sync::atomic::{AtomicU64, Ordering};

use std::sync::Mutex;

use slam_core::capabilities::Capability;
use slam_core::rng::{standard_normal, stream};
use slam_core::stages::{MotionInput, Tracker};
use slam_core::{Pose2, Result, SlamError, Stage, StageKind, factory, normalize_angle};
use slam_motion::MotionLimits;

slam_core::params! {
    /// Parameters of the `sampled_odometry` tracker.
    pub struct SampledParams {
        /// Translation noise per metre of translation. Default 0.1: slam_gmapping `srr`.
        srr: f64 = 0.1, range(0.0, 10.0);
        /// Rotation noise (rad) per metre of translation. Default 0.2: slam_gmapping `srt`.
        srt: f64 = 0.2, range(0.0, 10.0);
        /// Translation noise (m) per radian of rotation. Default 0.1: slam_gmapping `str`.
        str: f64 = 0.1, range(0.0, 10.0);
        /// Rotation noise per radian of rotation. Default 0.2: slam_gmapping `stt`.
        stt: f64 = 0.2, range(0.0, 10.0);
        /// Travel that triggers processing, metres. Default 1.0: slam_gmapping `linearUpdate`.
        linear_update: f64 = 1.0, range(0.0, 1000.0);
        /// Summed rotation that triggers processing, radians. Default 0.5: slam_gmapping
        /// `angularUpdate`.
        angular_update: f64 = 0.5, range(0.0, 100.0);
        /// Seconds after which a scan is processed anyway; negative turns it off. Default −1:
        /// slam_gmapping `temporalUpdate`.
        temporal_update: f64 = -1.0, range(-1.0, 1e6);
        /// Draw once per scan of an interval, as GMapping moves its particles at every reading;
        /// false draws once per processed interval.
        per_scan_draws: bool = true;
        /// Largest change of speed between processed intervals the odometry may imply, m/s²;
        /// beyond it the increment is clamped. 0 turns the check off. Default 2.0, as the
        /// `odometry` tracker (this framework's addition).
        max_linear_acceleration: f64 = 2.0, range(0.0, 1000.0);
        /// Largest change of turn rate between processed intervals, rad/s²; 0 turns the check
        /// off. Default 4.0, as the `odometry` tracker.
        max_angular_acceleration: f64 = 4.0, range(0.0, 1000.0);
    }
}

/// Odometry recorded since the last processed scan.
#[derive(Debug, Default)]
struct Pending {
    step: u64,
    /// Odometry since the last processed scan, at each scan seen since (cumulative).
    at_scan: Vec<Pose2>,
}

/// The `sampled_odometry` tracker.
#[derive(Debug)]
pub struct SampledOdometry {
    params: SampledParams,
    seed: u64,
    pending: Mutex<Pending>,
    limits: MotionLimits,
    /// Processed intervals whose odometry broke a limit.
    clamped: AtomicU64,
}

impl SampledOdometry {
    pub fn new(params: SampledParams, seed: u64) -> Self {
        SampledOdometry {
            limits: MotionLimits {
                linear_acceleration: params.max_linear_acceleration,
                angular_acceleration: params.max_angular_acceleration,
            },
            params,
            seed,
            pending: Mutex::new(Pending::default()),
            clamped: AtomicU64::new(0),
        }
    }

    pub fn params(&self) -> &SampledParams {
        &self.params
    }

    /// GMapping's `drawFromMotion`: `pose` moved by a noisy copy of `delta`.
    pub fn draw(&self, pose: &Pose2, delta: &Pose2, rng: &mut slam_core::rng::StreamRng) -> Pose2 {
        let p = &self.params;
        let (ax, ay, at) = (
            delta.x.abs(),
            delta.y.abs(),
            normalize_angle(delta.theta).abs(),
        );
        let sxy = 0.3 * p.srr;
        let mut gauss = |sigma: f64| {
            if sigma == 0.0 {
                0.0
            } else {
                sigma * standard_normal(rng)
            }
        };
        let nx = delta.x + gauss(p.srr * ax + p.str * at + sxy * ay);
        let ny = delta.y + gauss(p.srr * ay + p.str * at + sxy * ax);
        let nt = delta.theta + gauss(p.stt * at + p.srt * (ax * ax + ay * ay).sqrt());
        pose.compose(&Pose2::new(nx, ny, normalize_angle(nt)))
    }

    /// The increments, scan by scan, that make up `motion.odometry`.
    fn increments(&self, motion: &MotionInput) -> Vec<Pose2> {
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        let recorded = std::mem::take(&mut pending.at_scan);
        let usable = self.params.per_scan_draws
            && pending.step == motion.step
            && recorded.last() == Some(&motion.odometry);
        if !usable {
            return vec![motion.odometry];
        }
        let mut prev = Pose2::IDENTITY;
        recorded
            .iter()
            .map(|c| {
                let inc = prev.between(c);
                prev = *c;
                inc
            })
            .collect()
    }
}

impl Tracker for SampledOdometry {
    fn should_process(&self, motion: &MotionInput) -> bool {
        if !motion.has_odometry {
            // `predict` reports the missing odometry.
            return true;
        }
        let p = &self.params;
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        if pending.step != motion.step {
            pending.step = motion.step;
            pending.at_scan.clear();
        }
        pending.at_scan.push(motion.odometry);
        let (mut linear, mut angular, mut prev) = (0.0, 0.0, Pose2::IDENTITY);
        for c in &pending.at_scan {
            let inc = prev.between(c);
            linear += inc.norm();
            angular += normalize_angle(inc.theta).abs();
            prev = *c;
        }
        linear >= p.linear_update
            || angular >= p.angular_update
            || (p.temporal_update >= 0.0 && motion.dt > p.temporal_update)
    }

    fn predict(&self, motion: &MotionInput, poses: &mut [Pose2]) -> Result<()> {
        if !motion.has_odometry {
            return Err(SlamError::new(
                "sampled_odometry samples from odometry, and the log has none",
            ));
        }
        if !motion.odometry.is_finite() {
            return Err(SlamError::new(format!(
                "step {}: the odometry increment {:?} is not finite",
                motion.step, motion.odometry
            )));
        }
        let mut incs = self.increments(motion);
        let judged = self.limits.judge(motion);
        if judged.clamped {
            self.clamped.fetch_add(1, Ordering::Relaxed);
            incs = vec![judged.increment];
        }
        for (h, pose) in poses.iter_mut().enumerate() {
            let mut rng = stream(self.seed, &[motion.step, h as u64]);
            for inc in &incs {
                *pose = self.draw(pose, inc, &mut rng);
            }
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
        motion.has_odometry && self.limits.judge(motion).clamped
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<SampledParams>(
            StageKind::Tracker,
            "sampled_odometry",
            env!("CARGO_PKG_VERSION"),
            "GMapping's odometry motion model: one noisy draw per particle, linear/angular gating",
            |p, seed| Ok(Stage::Tracker(Box::new(SampledOdometry::new(p, seed)))),
        )
        .with_capabilities(&[(Capability::Stochastic, true)]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motion(step: u64, odometry: Pose2, dt: f64) -> MotionInput {
        MotionInput {
            step,
            stamp: 0.0,
            dt,
            odometry,
            has_odometry: true,
            previous_motion: Pose2::IDENTITY,
            previous_dt: 0.0,
        }
    }

    #[test]
    fn draws_have_gmappings_spread() {
        let t = SampledOdometry::new(SampledParams::default(), 3);
        let delta = Pose2::new(0.5, 0.0, 0.2);
        let n = 20_000;
        let mut rng = stream(1, &[]);
        let draws: Vec<Pose2> = (0..n)
            .map(|_| t.draw(&Pose2::IDENTITY, &delta, &mut rng))
            .collect();
        let mean = |f: &dyn Fn(&Pose2) -> f64| draws.iter().map(f).sum::<f64>() / n as f64;
        let std = |f: &dyn Fn(&Pose2) -> f64| {
            let m = mean(f);
            (draws.iter().map(|p| (f(p) - m).powi(2)).sum::<f64>() / n as f64).sqrt()
        };
        // σx = 0.1·0.5 + 0.1·0.2 = 0.07; σy = 0.1·0.2 + 0.03·0.5 = 0.035; σθ = 0.2·0.2 + 0.2·0.5 = 0.14.
        let (sx, sy, st) = (std(&|p| p.x), std(&|p| p.y), std(&|p| p.theta));
        assert!((sx - 0.07).abs() < 0.003, "σx {sx}");
        assert!((sy - 0.035).abs() < 0.002, "σy {sy}");
        assert!((st - 0.14).abs() < 0.005, "σθ {st}");
        assert!((mean(&|p| p.x) - 0.5).abs() < 0.002);
        // No motion, no noise.
        assert_eq!(
            t.draw(&Pose2::new(1.0, 2.0, 0.3), &Pose2::IDENTITY, &mut rng),
            Pose2::new(1.0, 2.0, 0.3)
        );
    }

    #[test]
    fn gates_on_the_summed_path_not_the_net_displacement() {
        let t = SampledOdometry::new(SampledParams::default(), 0);
        // Forward 0.6 m then back 0.5 m: net 0.1 m, path 1.1 m.
        assert!(!t.should_process(&motion(1, Pose2::new(0.6, 0.0, 0.0), 0.1)));
        assert!(t.should_process(&motion(1, Pose2::new(0.1, 0.0, 0.0), 0.2)));
        // A new step starts a new path.
        assert!(!t.should_process(&motion(2, Pose2::new(0.2, 0.0, 0.3), 0.1)));
        assert!(t.should_process(&motion(2, Pose2::new(0.2, 0.0, 0.5), 0.2)));
        let timed = SampledOdometry::new(
            SampledParams {
                temporal_update: 1.0,
                ..Default::default()
            },
            0,
        );
        assert!(!timed.should_process(&motion(1, Pose2::IDENTITY, 1.0)));
        assert!(timed.should_process(&motion(1, Pose2::IDENTITY, 1.5)));
    }

    #[test]
    fn predict_draws_per_scan_from_named_streams() {
        let p = SampledParams {
            linear_update: 10.0,
            ..Default::default()
        };
        let t = SampledOdometry::new(p.clone(), 9);
        let cum = [Pose2::new(0.3, 0.0, 0.1), Pose2::new(0.6, 0.1, 0.2)];
        for c in &cum {
            t.should_process(&motion(4, *c, 0.1));
        }
        let mut poses = vec![Pose2::new(1.0, 1.0, 0.0); 3];
        t.predict(&motion(4, cum[1], 0.1), &mut poses).unwrap();
        // By hand: particle h, stream (9, 4, h), one draw per recorded increment.
        for (h, got) in poses.iter().enumerate() {
            let mut rng = stream(9, &[4, h as u64]);
            let a = t.draw(&Pose2::new(1.0, 1.0, 0.0), &cum[0], &mut rng);
            let b = t.draw(&a, &cum[0].between(&cum[1]), &mut rng);
            assert_eq!(*got, b);
        }
        assert_ne!(poses[0], poses[1], "particles draw independently");
        // Reversed particle order gives the same per-particle poses.
        let t2 = SampledOdometry::new(p, 9);
        for c in &cum {
            t2.should_process(&motion(4, *c, 0.1));
        }
        let mut again = vec![Pose2::new(1.0, 1.0, 0.0); 3];
        t2.predict(&motion(4, cum[1], 0.1), &mut again).unwrap();
        assert_eq!(poses, again);
    }

    #[test]
    fn an_implausible_interval_is_clamped_and_drawn_once() {
        let t = SampledOdometry::new(SampledParams::default(), 2);
        // The previous corrected interval turned 0.1 rad in 0.2 s; this one's odometry jumps
        // 1.5 m sideways in 0.2 s.
        let mut m = motion(3, Pose2::new(0.05, 1.5, 0.0), 0.2);
        m.previous_motion = Pose2::new(0.05, 0.0, 0.1);
        m.previous_dt = 0.2;
        assert!(t.should_process(&m));
        let mut poses = vec![Pose2::IDENTITY; 2];
        t.predict(&m, &mut poses).unwrap();
        let j = MotionLimits {
            linear_acceleration: 2.0,
            angular_acceleration: 4.0,
        }
        .judge(&m);
        assert!(j.clamped && j.increment.y < 0.2, "{j:?}");
        for (h, got) in poses.iter().enumerate() {
            let mut rng = stream(2, &[3, h as u64]);
            assert_eq!(*got, t.draw(&Pose2::IDENTITY, &j.increment, &mut rng));
        }
        assert_eq!(t.stats(), vec![("odometry_clamped".to_owned(), 1.0)]);
    }

    #[test]
    fn without_odometry_predict_is_an_error() {
        let t = SampledOdometry::new(SampledParams::default(), 0);
        let mut m = motion(1, Pose2::IDENTITY, 0.1);
        m.has_odometry = false;
        assert!(t.should_process(&m));
        let err = t.predict(&m, &mut [Pose2::IDENTITY]).unwrap_err();
        assert!(err.to_string().contains("odometry"), "{err}");
    }
}
