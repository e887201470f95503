//! The simulated world the checks measure against.

use slam_core::grid::TiledGrid;
use slam_core::stages::CellModel;
use slam_core::{Pose2, StampedPose};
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

/// A grid built by `cells` from the given scans of `drive` at their true poses.
pub(crate) fn true_map(
    cells: &dyn CellModel,
    drive: &Drive,
    scans: impl Iterator<Item = usize>,
    resolution: f64,
) -> Result<TiledGrid, String> {
    let layout = cells.layout();
    let mut grid = TiledGrid::new(resolution, layout.defaults.clone());
    for k in scans {
        let s = drive.log.scan(k).0;
        let pose: Pose2 = drive.truth[k].pose;
        let keys = cells.footprint(&s.view(), &pose, resolution);
        let mut view = grid.view_mut(&keys);
        cells
            .integrate(&mut view, &s.view(), &pose, 1.0)
            .map_err(|e| e.to_string())?;
    }
    Ok(grid)
}
