//! Runs a simulation: samples the true trajectory at scan and odometry times, casts the laser
//! beams and corrupts both sensors with seeded noise.
//!
//! Everything is sequential and driven by two ChaCha8 streams (laser, odometry) seeded from
//! `SimConfig::seed`, with a fixed number of draws per beam and per odometry increment, so the
//! output depends on nothing but the config.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use slam_core::{Pose2, Scan, StampedPose, normalize_angle};
#[cfg(feature = "log")]
use slam_io::{LaserScan, Log, Odometry};

use crate::config::SimConfig;
use crate::error::SimError;
use crate::geom;
use crate::motion::Trajectory;
use crate::raycast::RayCaster;
use crate::world::World;

/// ChaCha stream numbers; fixed forever so that seeds keep meaning the same data.
const LASER_STREAM: u64 = 1;
const ODOM_STREAM: u64 = 2;

/// Tolerance when turning a duration into a sample count, so that e.g. 12.3 s at 10 Hz gives
/// 123 scans despite 12.3·10 rounding to 122.99999999999999.
const COUNT_EPS: f64 = 1e-6;

/// What a simulation produces.
#[cfg(feature = "log")]
#[derive(Clone, Debug)]
pub struct SimOutput {
    /// Scans and odometry as a log reader would return them.
    pub log: Log,
    /// True base pose (world frame) at each scan stamp, one per `log.scans` entry.
    pub ground_truth: Vec<StampedPose>,
    /// The floor plan simulated; its `path` is the path driven.
    pub world: World,
}

/// One simulated laser scan as the sensor read it.
#[derive(Clone, Debug, PartialEq)]
pub struct SimScan {
    pub stamp: f64,
    pub angle_min: f64,
    pub angle_increment: f64,
    pub range_min: f32,
    pub range_max: f32,
    /// One reading per beam; no-returns read `range_max + 1`.
    pub ranges: Vec<f32>,
}

impl SimScan {
    /// The scan as stages see it (beams classified into hits and no-returns), exactly as the
    /// engine builds it from a log's scan with the same readings.
    pub fn to_scan(&self, index: u64, laser_offset: &Pose2) -> Scan {
        Scan::from_readings(
            self.stamp,
            index,
            laser_offset,
            self.angle_min,
            self.angle_increment,
            self.range_min,
            self.range_max,
            &self.ranges,
        )
        .0
    }
}

/// What a simulation's sensors produce, without the log container: what [`simulate`] wraps
/// into a [`slam_io::Log`], and all that stage-level checks need (this part of the crate
/// does not depend on slam-io, whose readers pull in the container formats' libraries).
#[derive(Clone, Debug)]
pub struct SimSensors {
    pub scans: Vec<SimScan>,
    /// Odometry poses, from the start through the first sample at or after the last scan.
    pub odometry: Vec<StampedPose>,
    /// True base pose (world frame) at each scan stamp, one per scan.
    pub ground_truth: Vec<StampedPose>,
    /// The laser's mounting pose on the base.
    pub laser_offset: Pose2,
    /// The floor plan simulated; its `path` is the path driven.
    pub world: World,
}

/// Simulates `cfg`. The odometry frame coincides with the world frame at the start (the first
/// odometry pose is the true start pose), so odometry, ground truth and [`crate::render_world`]
/// share coordinates.
#[cfg(feature = "log")]
pub fn simulate(cfg: &SimConfig) -> Result<SimOutput, SimError> {
    let s = simulate_sensors(cfg)?;
    let log = Log {
        source: format!("simulator:{} seed={}", cfg.world, cfg.seed),
        scans: s
            .scans
            .into_iter()
            .map(|r| LaserScan {
                stamp: r.stamp,
                acquired: r.stamp,
                angle_min: r.angle_min,
                angle_increment: r.angle_increment,
                range_min: r.range_min,
                range_max: r.range_max,
                ranges: r.ranges,
            })
            .collect(),
        odometry: s
            .odometry
            .into_iter()
            .map(|o| Odometry {
                stamp: o.stamp,
                pose: o.pose,
                speed: None,
            })
            .collect(),
        laser_offset: s.laser_offset,
        notes: Vec::new(),
        detections: Vec::new(),
        recorded_poses: Vec::new(),
    };
    Ok(SimOutput {
        log,
        ground_truth: s.ground_truth,
        world: s.world,
    })
}

/// Simulates `cfg`'s sensors: [`simulate`] without the log container.
pub fn simulate_sensors(cfg: &SimConfig) -> Result<SimSensors, SimError> {
    cfg.validate().map_err(SimError::Invalid)?;
    let world = cfg.resolve_world()?;
    let trajectory =
        Trajectory::follow(&world.path, cfg.speed, cfg.max_turn_rate).map_err(SimError::Invalid)?;
    // A given duration D yields D·rate scans on [0, D); running to the path's end includes
    // the last scan time at or before arrival, so the final scan sees (nearly) the end pose.
    let n_scans = match cfg.duration_s {
        Some(d) => (d * cfg.scan_rate_hz + COUNT_EPS).floor() as usize,
        None => (trajectory.end_time * cfg.scan_rate_hz + COUNT_EPS).floor() as usize + 1,
    }
    .max(1);
    // Stamps are computed as start + i/rate (not by accumulating a period) so they do not
    // drift and are reproducible from the config alone.
    let scan_time = |i: usize| i as f64 / cfg.scan_rate_hz;

    let caster = RayCaster::new(&world.walls);
    let mut laser_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    laser_rng.set_stream(LASER_STREAM);
    let laser = LaserModel::new(cfg);

    let mut scans = Vec::with_capacity(n_scans);
    let mut ground_truth = Vec::with_capacity(n_scans);
    for i in 0..n_scans {
        let t = scan_time(i);
        let stamp = cfg.start_stamp + t;
        let base = trajectory.pose_at(t);
        let ranges = laser.scan(
            &caster,
            &geom::compose(&base, &cfg.laser_offset),
            &mut laser_rng,
        );
        scans.push(SimScan {
            stamp,
            angle_min: laser.angle_min,
            angle_increment: laser.angle_increment,
            range_min: laser.range_min,
            range_max: laser.range_max,
            ranges,
        });
        ground_truth.push(StampedPose { stamp, pose: base });
    }

    // Odometry from the start through the first message at or after the last scan, so every
    // scan stamp can be interpolated.
    let last_scan = scan_time(n_scans - 1);
    let n_odom = (last_scan * cfg.odom_rate_hz - COUNT_EPS).ceil().max(0.0) as usize + 1;
    let mut odom_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    odom_rng.set_stream(ODOM_STREAM);
    let odom_dt = 1.0 / cfg.odom_rate_hz;
    let mut odometry = Vec::with_capacity(n_odom);
    let mut prev_true = trajectory.pose_at(0.0);
    let mut odom_pose = prev_true;
    for j in 0..n_odom {
        let t = j as f64 / cfg.odom_rate_hz;
        let true_pose = trajectory.pose_at(t);
        if j > 0 {
            let delta = geom::between(&prev_true, &true_pose);
            let measured = corrupt_increment(cfg, &delta, odom_dt, &mut odom_rng);
            odom_pose = geom::compose(&odom_pose, &measured);
        }
        prev_true = true_pose;
        odometry.push(StampedPose {
            stamp: cfg.start_stamp + t,
            pose: odom_pose,
        });
    }

    Ok(SimSensors {
        scans,
        odometry,
        ground_truth,
        laser_offset: cfg.laser_offset,
        world,
    })
}

/// Applies the odometry error model to one true increment `delta` (base frame) over `dt`.
/// Always draws three normals, so the stream stays aligned whatever the motion.
fn corrupt_increment(cfg: &SimConfig, delta: &Pose2, dt: f64, rng: &mut ChaCha8Rng) -> Pose2 {
    let n: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(rng));
    let dist = geom::hypot(delta.x, delta.y);
    // Variance proportional to the increment (random walk), see `SimConfig::odom_trans_noise`.
    let sigma_t = cfg.odom_trans_noise * dist.sqrt();
    let sigma_r = cfg.odom_rot_noise * delta.theta.abs().sqrt();
    let scale = 1.0 + cfg.odom_scale_error;
    Pose2 {
        x: delta.x * scale + sigma_t * n[0],
        y: delta.y * scale + sigma_t * n[1],
        theta: normalize_angle(delta.theta + sigma_r * n[2] + cfg.odom_heading_drift * dt),
    }
}

/// Beam geometry and noise parameters, precomputed once per simulation.
struct LaserModel {
    angle_min: f64,
    angle_increment: f64,
    range_min: f32,
    range_max: f32,
    no_return: f32,
    /// `(cos, sin)` of each beam angle in the laser frame.
    dirs: Vec<(f64, f64)>,
    noise_std: f64,
    dropout: f64,
}

impl LaserModel {
    fn new(cfg: &SimConfig) -> LaserModel {
        let fov = cfg.fov_deg.to_radians();
        let angle_min = -0.5 * fov;
        let angle_increment = fov / (cfg.beams - 1) as f64;
        let dirs = (0..cfg.beams)
            .map(|i| {
                let (s, c) = geom::sin_cos(angle_min + i as f64 * angle_increment);
                (c, s)
            })
            .collect();
        LaserModel {
            angle_min,
            angle_increment,
            range_min: cfg.range_min as f32,
            range_max: cfg.range_max as f32,
            no_return: (cfg.range_max + 1.0) as f32,
            dirs,
            noise_std: cfg.range_noise_std,
            dropout: cfg.dropout_prob,
        }
    }

    /// Ranges of one scan from laser pose `laser` (world frame).
    fn scan(&self, caster: &RayCaster, laser: &Pose2, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let (s, c) = geom::sin_cos(laser.theta);
        let (lo, hi) = (f64::from(self.range_min), f64::from(self.range_max));
        // Cast a bit past range_max: a wall just beyond it can still read inside it with noise.
        let reach = hi + 6.0 * self.noise_std;
        self.dirs
            .iter()
            .map(|&(bc, bs)| {
                // Two draws per beam whatever happens, keeping the stream aligned.
                let dropped = rng.random::<f64>() < self.dropout;
                let noise: f64 = StandardNormal.sample(rng);
                let d = [c * bc - s * bs, s * bc + c * bs];
                match caster.cast([laser.x, laser.y], d, reach) {
                    Some(t) if !dropped => {
                        let r = t + self.noise_std * noise;
                        if (lo..=hi).contains(&r) {
                            r as f32
                        } else {
                            self.no_return
                        }
                    }
                    _ => self.no_return,
                }
            })
            .collect()
    }
}
