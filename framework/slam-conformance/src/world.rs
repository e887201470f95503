//! The simulated drive the pipeline-level checks run on, as a log the engine reads.

use slam_core::StampedPose;
use slam_io::Log;
use slam_sim::{SimConfig, simulate};

/// A simulated drive through the built-in office world with its ground truth.
pub(crate) struct Drive {
    pub log: Log,
    pub truth: Vec<StampedPose>,
}

/// `scans` scans of the office drive; `noisy` adds the simulator's default laser and
/// odometry noise (drift included), otherwise ranges are exact and odometry is ground truth.
pub(crate) fn office(scans: usize, noisy: bool, seed: u64) -> Drive {
    let mut cfg = SimConfig {
        seed,
        ..SimConfig::for_world("office")
    };
    if !noisy {
        cfg = cfg.without_noise();
    }
    let out = simulate(&cfg).expect("the built-in office world simulates");
    let mut log = out.log;
    let mut truth = out.ground_truth;
    log.scans.truncate(scans);
    truth.truncate(scans);
    Drive { log, truth }
}
