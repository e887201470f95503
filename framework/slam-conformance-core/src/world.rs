//! The simulated world the checks measure against: the simulator's office drive, as scans
//! and ground truth (no log container, no readers).

use slam_core::grid::TiledGrid;
use slam_core::stages::CellModel;
use slam_core::{Pose2, Scan, StampedPose};
use slam_sim::{SimConfig, SimScan, simulate_sensors};

/// A simulated drive through the built-in office world with its ground truth.
pub struct Drive {
    /// The readings of each scan.
    pub readings: Vec<SimScan>,
    /// Each scan as stages see it (index = position in the drive).
    pub scans: Vec<Scan>,
    /// True base pose at each scan.
    pub truth: Vec<StampedPose>,
    pub laser_offset: Pose2,
}

impl Drive {
    pub fn scan(&self, k: usize) -> &Scan {
        &self.scans[k]
    }
}

/// `scans` scans of the office drive; `noisy` adds the simulator's default laser and
/// odometry noise (drift included), otherwise ranges are exact.
pub fn office(scans: usize, noisy: bool, seed: u64) -> Drive {
    let mut cfg = SimConfig {
        seed,
        ..SimConfig::for_world("office")
    };
    if !noisy {
        cfg = cfg.without_noise();
    }
    let out = simulate_sensors(&cfg).expect("the built-in office world simulates");
    let mut readings = out.scans;
    let mut truth = out.ground_truth;
    readings.truncate(scans);
    truth.truncate(scans);
    let scans = readings
        .iter()
        .enumerate()
        .map(|(k, r)| r.to_scan(k as u64, &out.laser_offset))
        .collect();
    Drive {
        readings,
        scans,
        truth,
        laser_offset: out.laser_offset,
    }
}

/// A grid built by `cells` from the given scans of `drive` at their true poses.
pub fn true_map(
    cells: &dyn CellModel,
    drive: &Drive,
    scans: impl Iterator<Item = usize>,
    resolution: f64,
) -> Result<TiledGrid, String> {
    let layout = cells.layout();
    let mut grid = TiledGrid::new(resolution, layout.defaults.clone());
    for k in scans {
        let s = drive.scan(k);
        let pose: Pose2 = drive.truth[k].pose;
        let keys = cells.footprint(&s.view(), &pose, resolution);
        let mut view = grid.view_mut(&keys);
        cells
            .integrate(&mut view, &s.view(), &pose, 1.0)
            .map_err(|e| e.to_string())?;
    }
    Ok(grid)
}
