//! `example_keyframes`: one hypothesis on one grid, scans inserted only at keyframes.

use slam_core::grid::{GridView, TileKey, TiledGrid};
use slam_core::stages::{
    CellLayout, HypothesisUpdate, InsertionTarget, MapStore, StepInfo, TrajectoryPoint,
};
use slam_core::{Pose2, Result, SlamError, normalize_angle, params};

params! {
    /// Parameters of the keyframe map store.
    pub struct KeyframesParams {
        /// Grid cell side, metres.
        resolution: f64 = 0.05, range(0.01, 1.0);
        /// Travel from the last keyframe after which a scan is inserted, metres.
        min_travel: f64 = 0.3, range(0.0, 100.0);
        /// Rotation from the last keyframe after which a scan is inserted, radians.
        min_rotation: f64 = 0.2, range(0.0, 10.0);
    }
}

/// The `example_keyframes` map store.
pub struct Keyframes {
    p: KeyframesParams,
    grid: TiledGrid,
    initialised: bool,
    pose: Pose2,
    quality: f32,
    /// The pose of the last inserted scan.
    keyframe: Option<Pose2>,
    /// Whether this step's scan is a keyframe.
    insert: bool,
    trajectory: Vec<TrajectoryPoint>,
    keyframes: usize,
}

impl Keyframes {
    pub fn new(p: KeyframesParams) -> Self {
        Keyframes {
            grid: TiledGrid::new(p.resolution, vec![0.5]),
            p,
            initialised: false,
            pose: Pose2::IDENTITY,
            quality: 1.0,
            keyframe: None,
            insert: false,
            trajectory: Vec::new(),
            keyframes: 0,
        }
    }
}

impl MapStore for Keyframes {
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()> {
        if layout.defaults.is_empty() || layout.defaults.len() != layout.names.len() {
            return Err(SlamError::new(format!(
                "the cell layout needs one default per layer (names {:?}, defaults {:?})",
                layout.names, layout.defaults
            )));
        }
        if !start.is_finite() {
            return Err(SlamError::new(format!(
                "start pose {start:?} is not finite"
            )));
        }
        *self = Keyframes::new(self.p.clone());
        self.grid = TiledGrid::new(self.p.resolution, layout.defaults.clone());
        self.initialised = true;
        self.pose = *start;
        Ok(())
    }

    fn hypotheses(&self) -> usize {
        1
    }

    fn pose(&self, _hypothesis: usize) -> Pose2 {
        self.pose
    }

    fn resolution(&self) -> f64 {
        self.p.resolution
    }

    fn matching_grid(&self, hypothesis: usize) -> Option<GridView<'_>> {
        (hypothesis == 0 && self.keyframe.is_some()).then(|| self.grid.view())
    }

    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        if !self.initialised {
            return Err(SlamError::new("example_keyframes was updated before init"));
        }
        let [u] = updates else {
            return Err(SlamError::new(format!(
                "example_keyframes keeps one hypothesis and got {} updates",
                updates.len()
            )));
        };
        if !u.pose.is_finite() {
            return Err(SlamError::new(format!(
                "step {}: the pose {:?} is not finite",
                step.step, u.pose
            )));
        }
        self.pose = u.pose;
        self.quality = u.quality;
        self.insert = match self.keyframe {
            None => true,
            Some(k) => {
                let d = k.between(&u.pose);
                d.x.hypot(d.y) >= self.p.min_travel
                    || normalize_angle(d.theta).abs() >= self.p.min_rotation
            }
        };
        self.trajectory.push(TrajectoryPoint {
            scan_index: step.scan_index,
            stamp: step.stamp,
            pose: u.pose,
        });
        Ok(())
    }

    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>> {
        let [fp] = footprints else {
            return Err(SlamError::new(format!(
                "example_keyframes takes one footprint, got {}",
                footprints.len()
            )));
        };
        if !self.insert {
            return Ok(Vec::new());
        }
        self.insert = false;
        self.keyframe = Some(self.pose);
        self.keyframes += 1;
        Ok(vec![InsertionTarget {
            hypothesis: 0,
            pose: self.pose,
            quality: self.quality,
            grid: self.grid.view_mut(fp),
        }])
    }

    fn trajectory(&self, hypothesis: usize) -> Vec<TrajectoryPoint> {
        if hypothesis == 0 {
            self.trajectory.clone()
        } else {
            Vec::new()
        }
    }

    fn output_grid(&mut self, _hypothesis: usize) -> GridView<'_> {
        self.grid.view()
    }

    fn stats(&self) -> Vec<(String, f64)> {
        vec![
            ("processed_scans".into(), self.trajectory.len() as f64),
            ("keyframes".into(), self.keyframes as f64),
            ("allocated_tiles".into(), self.grid.allocated_tiles() as f64),
        ]
    }
}
