/*!
Map store plugin `"single"`: one hypothesis on one tiled grid, as tinySLAM (one `ts_map_t`) and
slam-constructor's `SingleStateHypothesisLaserScanGridWorld` keep their world. A scan, once
inserted, stays where it was inserted.

The store records the trajectory (one point per processed scan) and the insertion quality of
each scan; it matches against its grid as soon as one scan has been inserted.

Its saved state (`slam run --save-state`, docs/saved-state.md) is the grid, the last pose and
the trajectory; `--continue` goes on mapping into that grid from that pose.
*/

use slam_core::capabilities::Capability;
use slam_core::grid::{GridState, GridView, TileKey, TiledGrid};
use slam_core::stages::{
    CellLayout, HypothesisUpdate, InsertionTarget, MapStore, StepInfo, TrajectoryPoint,
};
use slam_core::{Pose2, Result, SlamError, Stage, StageKind, factory};

slam_core::params! {
    /// Parameters of the `single` map store.
    pub struct SingleParams {
        /// Grid cell side, metres. Default 0.05: tinySLAM's 1 cm (`TS_MAP_SCALE`) would make the
        /// benchmark logs' 50–80 m ranges cost thousands of cells per beam, and slam-constructor's
        /// tiny preset uses 0.1 m (`slam/map/meters_per_cell`), coarse for tinySLAM's 1-cell
        /// score; 5 cm is what this project's benchmark runs use, as does slam-constructor's
        /// experimental vinySLAM preset.
        resolution: f64 = 0.05, range(0.01, 1.0);
    }
}

/// The `single` map store.
#[derive(Debug)]
pub struct SingleMapStore {
    resolution: f64,
    grid: TiledGrid,
    initialised: bool,
    /// Whether a scan has been handed out for insertion; until then there is nothing to match.
    inserted: bool,
    pose: Pose2,
    quality: f32,
    trajectory: Vec<TrajectoryPoint>,
    /// The trajectory of the runs a loaded state holds, before this run's.
    previous: Vec<TrajectoryPoint>,
    qualities: Vec<f32>,
    matched_scans: usize,
}

/// What `save_state` writes (store format [`STATE_VERSION`]).
#[derive(serde::Serialize, serde::Deserialize)]
struct SingleState {
    grid: GridState,
    pose: Pose2,
    /// Every run's trajectory, the saved ones first.
    trajectory: Vec<TrajectoryPoint>,
}

const STATE_TAG: &str = "single";
const STATE_VERSION: u32 = 1;

impl SingleMapStore {
    pub fn new(params: SingleParams) -> Self {
        SingleMapStore {
            resolution: params.resolution,
            // A placeholder until `init` brings the cell model's layout, so views never panic.
            grid: TiledGrid::new(params.resolution, vec![0.5]),
            initialised: false,
            inserted: false,
            pose: Pose2::IDENTITY,
            quality: 1.0,
            trajectory: Vec::new(),
            previous: Vec::new(),
            qualities: Vec::new(),
            matched_scans: 0,
        }
    }

    /// Insertion quality of each processed scan, parallel to the trajectory.
    pub fn qualities(&self) -> &[f32] {
        &self.qualities
    }

    /// The grid itself (for tests, benchmarks and tools).
    pub fn grid(&self) -> &TiledGrid {
        &self.grid
    }
}

impl MapStore for SingleMapStore {
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()> {
        if layout.defaults.is_empty() || layout.defaults.len() != layout.names.len() {
            return Err(SlamError::new(format!(
                "cell layout needs one default per layer and at least the occupancy layer (names {:?}, defaults {:?})",
                layout.names, layout.defaults
            )));
        }
        if !start.is_finite() {
            return Err(SlamError::new(format!(
                "start pose is not finite: {start:?}"
            )));
        }
        self.grid = TiledGrid::new(self.resolution, layout.defaults.clone());
        self.initialised = true;
        self.inserted = false;
        self.pose = *start;
        self.quality = 1.0;
        self.trajectory.clear();
        self.previous.clear();
        self.qualities.clear();
        self.matched_scans = 0;
        Ok(())
    }

    fn hypotheses(&self) -> usize {
        1
    }

    /// The only pose (any index names the single hypothesis).
    fn pose(&self, _hypothesis: usize) -> Pose2 {
        self.pose
    }

    fn resolution(&self) -> f64 {
        self.resolution
    }

    fn matching_grid(&self, hypothesis: usize) -> Option<GridView<'_>> {
        (hypothesis == 0 && self.inserted).then(|| self.grid.view())
    }

    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        if !self.initialised {
            return Err(SlamError::new(
                "the single map store was updated before init",
            ));
        }
        let [u] = updates else {
            return Err(SlamError::new(format!(
                "the single map store takes one update per step, got {}",
                updates.len()
            )));
        };
        if !u.pose.is_finite() {
            return Err(SlamError::new(format!(
                "step {}: pose is not finite: {:?}",
                step.step, u.pose
            )));
        }
        self.pose = u.pose;
        self.quality = u.quality;
        self.trajectory.push(TrajectoryPoint {
            scan_index: step.scan_index,
            stamp: step.stamp,
            pose: u.pose,
        });
        self.qualities.push(u.quality);
        self.matched_scans += u.matched as usize;
        Ok(())
    }

    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>> {
        if !self.initialised {
            return Err(SlamError::new(
                "the single map store was asked for insertion targets before init",
            ));
        }
        let [fp] = footprints else {
            return Err(SlamError::new(format!(
                "the single map store takes one footprint, got {}",
                footprints.len()
            )));
        };
        self.inserted |= !fp.is_empty();
        Ok(vec![InsertionTarget {
            hypothesis: 0,
            pose: self.pose,
            quality: self.quality,
            grid: self.grid.view_mut(fp),
        }])
    }

    fn trajectory(&self, hypothesis: usize) -> Vec<TrajectoryPoint> {
        if hypothesis != 0 {
            return Vec::new();
        }
        self.trajectory.clone()
    }

    fn output_grid(&mut self, _hypothesis: usize) -> GridView<'_> {
        self.grid.view()
    }

    fn save_state(&self) -> Result<Vec<u8>> {
        let mut trajectory = self.previous.clone();
        trajectory.extend_from_slice(&self.trajectory);
        slam_state::encode_store(
            STATE_TAG,
            STATE_VERSION,
            &SingleState {
                grid: self.grid.to_state(),
                pose: self.pose,
                trajectory,
            },
        )
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<()> {
        if !self.initialised {
            return Err(SlamError::new(
                "the single map store was given a state before init",
            ));
        }
        let state: SingleState = slam_state::decode_store(STATE_TAG, STATE_VERSION, bytes)?;
        check_grid(&state.grid, self.resolution, self.grid.defaults())?;
        if !state.pose.is_finite() {
            return Err(SlamError::new(format!(
                "the saved pose is not finite: {:?}",
                state.pose
            )));
        }
        self.grid = TiledGrid::from_state(&state.grid)
            .map_err(|e| SlamError::new(format!("the saved grid: {e}")))?;
        self.inserted = self.grid.allocated_tiles() > 0;
        self.pose = state.pose;
        self.previous = state.trajectory;
        Ok(())
    }

    fn stats(&self) -> Vec<(String, f64)> {
        let n = self.qualities.len();
        let mean_quality = if n == 0 {
            0.0
        } else {
            self.qualities.iter().map(|&q| q as f64).sum::<f64>() / n as f64
        };
        vec![
            (
                "allocated_tiles".to_owned(),
                self.grid.allocated_tiles() as f64,
            ),
            ("processed_scans".to_owned(), n as f64),
            // Tiles the grid's bound refused (slam_core::grid::MAX_TABLE_TILES).
            ("refused_tiles".to_owned(), self.grid.refused_tiles() as f64),
            ("matched_scans".to_owned(), self.matched_scans as f64),
            ("mean_insertion_quality".to_owned(), mean_quality),
        ]
    }
}

/// Refuses a saved grid of another resolution or another cell model's layers than the
/// store's.
fn check_grid(grid: &GridState, resolution: f64, defaults: &[f32]) -> Result<()> {
    if grid.resolution != resolution {
        return Err(SlamError::new(format!(
            "the saved grid has {} m cells; this store's resolution is {resolution} m",
            grid.resolution
        )));
    }
    if grid.defaults != defaults {
        return Err(SlamError::new(format!(
            "the saved grid's cells hold the layers {:?} (defaults), this pipeline's cell model {:?}",
            grid.defaults, defaults
        )));
    }
    Ok(())
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<SingleParams>(
        StageKind::MapStore,
        "single",
        env!("CARGO_PKG_VERSION"),
        "One hypothesis on one tiled grid (tinySLAM, slam-constructor's single-hypothesis world)",
        |p, _seed| Ok(Stage::MapStore(Box::new(SingleMapStore::new(p)))),
    )
    .with_capabilities(&[
        (Capability::KeepsHypotheses, false),
        (Capability::NeedsStochasticTracker, false),
        (Capability::NeedsLikelihood, false),
        (Capability::SubmitsPoseGraphs, false),
        (Capability::ClosesLoops, false),
    ])]
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::params::ParamValues;

    fn layout() -> CellLayout {
        CellLayout {
            names: vec!["occupancy".into(), "weight_sum".into()],
            defaults: vec![0.5, 0.0],
        }
    }

    fn update(pose: Pose2, quality: f32, matched: bool) -> HypothesisUpdate {
        HypothesisUpdate {
            predicted: pose,
            pose,
            quality,
            matched,
            score: 0.5,
            log_likelihood: 0.0,
        }
    }

    fn step(i: u64) -> StepInfo {
        StepInfo {
            step: i,
            scan_index: 10 + 2 * i,
            stamp: 0.1 * i as f64,
        }
    }

    #[test]
    fn records_trajectory_and_quality_and_hands_out_one_target() {
        let mut s = SingleMapStore::new(SingleParams::default());
        let start = Pose2::new(1.0, 2.0, 0.3);
        s.init(&layout(), &start).unwrap();
        assert_eq!(
            (s.hypotheses(), s.pose(0), s.resolution()),
            (1, start, 0.05)
        );
        assert!(
            s.matching_grid(0).is_none(),
            "nothing to match against before the first insertion"
        );

        let p0 = Pose2::new(1.1, 2.0, 0.3);
        s.update(&step(0), &[update(p0, 0.6, false)]).unwrap();
        assert!(
            s.matching_grid(0).is_none(),
            "an update alone inserts nothing"
        );
        let key = TileKey { tx: 0, ty: 1 };
        {
            let mut targets = s.insertion_targets(&[vec![key]]).unwrap();
            assert_eq!(targets.len(), 1);
            let t = &mut targets[0];
            assert_eq!((t.hypothesis, t.pose, t.quality), (0, p0, 0.6));
            assert_eq!(t.grid.layers(), 2);
            t.grid.cell_mut(3, 40).unwrap()[0] = 0.9;
        }
        let g = s.matching_grid(0).expect("matchable after insertion");
        assert_eq!(
            (g.get(0, 3, 40), g.get(1, 3, 40), g.get(0, 500, 500)),
            (0.9, 0.0, 0.5)
        );

        let p1 = Pose2::new(1.3, 2.1, 0.35);
        s.update(&step(1), &[update(p1, 0.9, true)]).unwrap();
        assert_eq!(s.pose(0), p1);
        let tr = s.trajectory(0);
        assert_eq!(tr.len(), 2);
        assert_eq!(
            tr[0],
            TrajectoryPoint {
                scan_index: 10,
                stamp: 0.0,
                pose: p0
            }
        );
        assert_eq!(
            tr[1],
            TrajectoryPoint {
                scan_index: 12,
                stamp: 0.1,
                pose: p1
            }
        );
        assert_eq!(s.qualities(), [0.6, 0.9]);
        let stats = s.stats();
        assert!(stats.contains(&("allocated_tiles".to_owned(), 1.0)));
        assert!(stats.contains(&("matched_scans".to_owned(), 1.0)));
        assert_eq!(s.output_grid(0).get(0, 3, 40), 0.9);
    }

    #[test]
    fn wrong_counts_are_errors_not_panics() {
        let mut s = SingleMapStore::new(SingleParams::default());
        assert!(
            s.update(&step(0), &[update(Pose2::IDENTITY, 1.0, false)])
                .is_err(),
            "before init"
        );
        s.init(&layout(), &Pose2::IDENTITY).unwrap();
        let two = [
            update(Pose2::IDENTITY, 1.0, false),
            update(Pose2::IDENTITY, 1.0, false),
        ];
        assert!(s.update(&step(0), &two).is_err());
        assert!(s.update(&step(0), &[]).is_err());
        assert!(s.insertion_targets(&[vec![], vec![]]).is_err());
        assert!(s.trajectory(0).is_empty(), "failed updates record nothing");
        let bad = CellLayout {
            names: vec!["occupancy".into()],
            defaults: vec![],
        };
        assert!(s.init(&bad, &Pose2::IDENTITY).is_err());
    }

    #[test]
    fn init_resets_and_uses_the_layout_defaults() {
        let mut s = SingleMapStore::new(SingleParams { resolution: 0.1 });
        s.init(&layout(), &Pose2::IDENTITY).unwrap();
        s.update(&step(0), &[update(Pose2::IDENTITY, 1.0, false)])
            .unwrap();
        s.insertion_targets(&[vec![TileKey { tx: 0, ty: 0 }]])
            .unwrap();
        let l = CellLayout {
            names: vec!["occupancy".into()],
            defaults: vec![0.25],
        };
        s.init(&l, &Pose2::new(5.0, 0.0, 0.0)).unwrap();
        assert!(s.matching_grid(0).is_none());
        assert!(s.trajectory(0).is_empty());
        let g = s.output_grid(0);
        assert_eq!((g.layers(), g.get(0, 1, 1), g.resolution()), (1, 0.25, 0.1));
    }

    #[test]
    fn factory_builds_the_store() {
        let f = &plugins()[0];
        let info = f.info();
        assert_eq!(
            (info.kind, info.name.as_str()),
            (StageKind::MapStore, "single")
        );
        assert_eq!(
            (info.params[0].min, info.params[0].max),
            (Some(0.01), Some(1.0))
        );
        assert!(matches!(
            f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
            Stage::MapStore(_)
        ));
    }
}
