//! The checks on the framework's own plugins of every kind (they pass, and give the same
//! measurements through the ABI adapters), and on deliberately broken plugins (each fails
//! the check that measures what it breaks).

use std::sync::atomic::{AtomicU64, Ordering};

use slam_core::grid::{GridView, GridViewMut, TileKey};
use slam_core::stages::{
    CellLayout, CellModel, Fused, Fusion, HypothesisUpdate, InsertionTarget, MapStore, MatchResult,
    MotionInput, StepInfo, Tracker, TrajectoryPoint,
};
use slam_core::{PluginFactory, Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

use slam_conformance_core::{ConformanceReport, Factories, Outcome, check_plugin};

slam_core::params! {
    /// No parameters.
    pub struct NoParams {}
}

/// How a test plugin is built.
type Make = fn(NoParams, u64) -> Result<Stage>;

fn builtins() -> Vec<Box<dyn PluginFactory>> {
    let mut v = Vec::new();
    v.extend(tracker_odometry::plugins());
    v.extend(tracker_sampled::plugins());
    v.extend(fusion_basic::plugins());
    v.extend(mapstore_single::plugins());
    v.extend(mapstore_particles::plugins());
    v.extend(mapstore_submaps::plugins());
    v.extend(matcher_monte_carlo::plugins());
    v.extend(optimizer_none::plugins());
    v
}

/// The reference cell models a check builds maps with.
fn cells() -> Vec<Box<dyn PluginFactory>> {
    let mut v = cells_tinyslam::plugins();
    v.extend(cells_odds::plugins());
    v.extend(cells_hit_mean::plugins());
    v
}

fn details(r: &ConformanceReport) -> Vec<String> {
    r.checks.iter().map(|c| c.detail.clone()).collect()
}

#[test]
fn the_framework_plugins_of_every_kind_conform_linked_and_through_the_abi() {
    let linked = Factories::new(builtins()).with_companions(cells());
    let abi = Factories::new(builtins())
        .with_companions(cells())
        .through_abi();
    for (kind, name) in [
        (StageKind::Tracker, "odometry"),
        (StageKind::Tracker, "sampled_odometry"),
        (StageKind::ScanMatcher, "monte_carlo"),
        (StageKind::CellModel, "tinyslam_blend"),
        (StageKind::CellModel, "mean_probability"),
        (StageKind::CellModel, "probability_odds"),
        (StageKind::CellModel, "hit_mean"),
        (StageKind::Fusion, "matcher_pose"),
        (StageKind::Fusion, "prediction_only"),
        (StageKind::MapStore, "single"),
        (StageKind::MapStore, "particles"),
        (StageKind::MapStore, "submap_graph"),
    ] {
        let a = check_plugin(&linked, kind, name);
        println!("{a}");
        assert!(a.passed(), "{a}");
        assert!(a.checks.len() >= 4, "{a}");
        let b = check_plugin(&abi, kind, name);
        assert_eq!(details(&a), details(&b), "{kind} {name} through the ABI");
    }
}

/// Checks `plugin` (with the framework's plugins as companions) and returns the report.
fn check(plugin: Box<dyn PluginFactory>) -> ConformanceReport {
    let info = plugin.info();
    let mut v = vec![plugin];
    v.extend(builtins());
    let r = check_plugin(
        &Factories::new(v).with_companions(cells()),
        info.kind,
        &info.name,
    );
    println!("{r}");
    r
}

fn assert_fails(r: &ConformanceReport, check: &str) {
    assert_eq!(
        r.outcome(check),
        Some(Outcome::Failed),
        "`{check}` should fail:\n{r}"
    );
}

// ---------------------------------------------------------------- trackers

/// Odometry composition with a fault.
struct BadTracker {
    fault: &'static str,
    seed: u64,
    calls: AtomicU64,
}

impl Tracker for BadTracker {
    fn predict(&self, m: &MotionInput, poses: &mut [Pose2]) -> Result<()> {
        // Shared by every instance: what a draw from call order, not the seed, amounts to.
        static CALLS: AtomicU64 = AtomicU64::new(0);
        let calls = CALLS.fetch_add(1, Ordering::Relaxed) + self.calls.load(Ordering::Relaxed);
        if self.fault == "panics" && !m.odometry.is_finite() {
            panic!("NaN odometry");
        }
        for (h, p) in poses.iter_mut().enumerate() {
            let mut rng = slam_core::rng::stream(self.seed, &[m.step, h as u64]);
            let n = slam_core::rng::standard_normal(&mut rng);
            let d = m.odometry.x.hypot(m.odometry.y);
            let inc = match self.fault {
                "biased" => Pose2::new(m.odometry.x + 0.3, m.odometry.y, m.odometry.theta),
                // Noise that shrinks as the motion grows.
                "shrinking" => Pose2::new(
                    m.odometry.x + 0.02 / (d + 0.05) * n,
                    m.odometry.y,
                    m.odometry.theta,
                ),
                // Noise from call order, not from the seed.
                "unseeded" => Pose2::new(
                    m.odometry.x + 0.01 * ((calls * 3 + h as u64) % 7) as f64,
                    m.odometry.y,
                    m.odometry.theta,
                ),
                _ => m.odometry,
            };
            *p = p.compose(&inc);
        }
        Ok(())
    }
}

fn bad_tracker(fault: &'static str) -> Box<dyn PluginFactory> {
    let name = match fault {
        "panics" => "bad_panics",
        "silent" => "bad_silent",
        "biased" => "bad_biased",
        "shrinking" => "bad_shrinking",
        _ => "bad_unseeded",
    };
    let make: Make = match fault {
        "panics" => |_, seed| Ok(Stage::Tracker(Box::new(bt("panics", seed)))),
        "silent" => |_, seed| Ok(Stage::Tracker(Box::new(bt("silent", seed)))),
        "biased" => |_, seed| Ok(Stage::Tracker(Box::new(bt("biased", seed)))),
        "shrinking" => |_, seed| Ok(Stage::Tracker(Box::new(bt("shrinking", seed)))),
        _ => |_, seed| Ok(Stage::Tracker(Box::new(bt("unseeded", seed)))),
    };
    factory::<NoParams>(StageKind::Tracker, name, "0", "broken", make)
}

fn bt(fault: &'static str, seed: u64) -> BadTracker {
    BadTracker {
        fault,
        seed,
        calls: AtomicU64::new(0),
    }
}

#[test]
fn broken_trackers_fail_the_checks_of_what_they_break() {
    assert_fails(&check(bad_tracker("panics")), "bad odometry is an error");
    // NaN in, NaN out, no error: the run would go on with a lost pose.
    assert_fails(&check(bad_tracker("silent")), "bad odometry is an error");
    assert_fails(
        &check(bad_tracker("biased")),
        "predictions scatter around odometry",
    );
    assert_fails(
        &check(bad_tracker("shrinking")),
        "spread grows with motion, follows seed",
    );
    assert_fails(
        &check(bad_tracker("unseeded")),
        "same seed, same predictions",
    );
}

// ---------------------------------------------------------------- cell models

/// Occupancy 0.5 unknown; a fault in how beams are written.
struct BadCells {
    fault: &'static str,
    calls: AtomicU64,
}

impl CellModel for BadCells {
    fn layout(&self) -> CellLayout {
        CellLayout {
            names: vec!["occupancy".into()],
            defaults: vec![0.5],
        }
    }

    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        if self.fault == "narrow" {
            // Only the tile of the sensor: the beams leave it.
            let (x, y) = scan.origin_in_world(pose);
            let side = resolution * 32.0;
            return vec![TileKey {
                tx: (x / side).floor() as i32,
                ty: (y / side).floor() as i32,
            }];
        }
        slam_core::grid::scan_footprint(scan, pose, resolution, 0.0, 0.0)
    }

    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        _quality: f32,
    ) -> Result<()> {
        // Shared by every instance: what a draw from call order, not the seed, amounts to.
        static CALLS: AtomicU64 = AtomicU64::new(0);
        let calls = CALLS.fetch_add(1, Ordering::Relaxed) + self.calls.load(Ordering::Relaxed);
        let (free, hit) = match self.fault {
            "inverted" => (0.9, 0.1),
            "noisy" => (0.2 + 0.01 * (calls % 2) as f32, 0.8),
            _ => (0.2, 0.8),
        };
        let (ox, oy) = scan.origin_in_world(pose);
        let res = grid.resolution();
        let (s, c) = pose.theta.sin_cos();
        // Free space first, then the hits, so that no ray clears another beam's wall.
        for pass in [false, true] {
            for b in scan.hits() {
                let (dx, dy) = (
                    c * f64::from(b.dir_x) - s * f64::from(b.dir_y),
                    s * f64::from(b.dir_x) + c * f64::from(b.dir_y),
                );
                let (wx, wy) = (ox + f64::from(b.range) * dx, oy + f64::from(b.range) * dy);
                slam_core::grid::cells_on_segment(res, ox, oy, wx, wy, |ix, iy, last| {
                    if let Some(cell) = grid.cell_mut(ix, iy)
                        && last == pass
                    {
                        cell[0] = if last { hit } else { free };
                    }
                });
            }
        }
        Ok(())
    }
}

fn bad_cells(fault: &'static str) -> Box<dyn PluginFactory> {
    let (name, make): (&'static str, Make) = match fault {
        "inverted" => ("bad_inverted", |_, _| {
            Ok(Stage::CellModel(Box::new(bc("inverted"))))
        }),
        "narrow" => ("bad_narrow", |_, _| {
            Ok(Stage::CellModel(Box::new(bc("narrow"))))
        }),
        "noisy" => ("bad_noisy", |_, _| {
            Ok(Stage::CellModel(Box::new(bc("noisy"))))
        }),
        _ => ("bad_none", |_, _| {
            Ok(Stage::CellModel(Box::new(bc("none"))))
        }),
    };
    factory::<NoParams>(StageKind::CellModel, name, "0", "broken", make)
}

fn bc(fault: &'static str) -> BadCells {
    BadCells {
        fault,
        calls: AtomicU64::new(0),
    }
}

#[test]
fn broken_cell_models_fail_the_checks_of_what_they_break() {
    // The plain model conforms: the faults below are what fails.
    let fine = check(bad_cells("none"));
    assert!(fine.passed(), "{fine}");
    assert_fails(
        &check(bad_cells("inverted")),
        "marks beams free, end points occupied",
    );
    assert_fails(&check(bad_cells("narrow")), "writes only its footprint");
    assert_fails(&check(bad_cells("noisy")), "same input, same cells");
}

// ---------------------------------------------------------------- fusion

struct BadFusion(&'static str);

impl Fusion for BadFusion {
    fn fuse(&self, prediction: &Pose2, matched: Option<&MatchResult>) -> Result<Fused> {
        let pose = match (self.0, matched) {
            ("origin", None) => Pose2::IDENTITY,
            ("overshoot", Some(m)) => Pose2::new(
                2.0 * m.pose.x - prediction.x,
                2.0 * m.pose.y - prediction.y,
                m.pose.theta,
            ),
            (_, Some(m)) => m.pose,
            (_, None) => *prediction,
        };
        Ok(Fused { pose, quality: 1.0 })
    }
}

fn bad_fusion(fault: &'static str) -> Box<dyn PluginFactory> {
    let (name, make): (&'static str, Make) = match fault {
        "origin" => ("bad_origin", |_, _| {
            Ok(Stage::Fusion(Box::new(BadFusion("origin"))))
        }),
        _ => ("bad_overshoot", |_, _| {
            Ok(Stage::Fusion(Box::new(BadFusion("overshoot"))))
        }),
    };
    factory::<NoParams>(StageKind::Fusion, name, "0", "broken", make)
}

#[test]
fn broken_fusions_fail_the_checks_of_what_they_break() {
    assert_fails(&check(bad_fusion("origin")), "no match: the prediction");
    assert_fails(
        &check(bad_fusion("overshoot")),
        "between prediction and match",
    );
}

// ---------------------------------------------------------------- map stores

/// The `single` store with a fault.
struct BadStore {
    inner: mapstore_single::SingleMapStore,
    fault: &'static str,
}

impl MapStore for BadStore {
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()> {
        self.inner.init(layout, start)
    }
    fn hypotheses(&self) -> usize {
        self.inner.hypotheses()
    }
    fn pose(&self, h: usize) -> Pose2 {
        let p = self.inner.pose(h);
        if self.fault == "drifting" {
            return Pose2::new(p.x + 0.01, p.y, p.theta);
        }
        p
    }
    fn resolution(&self) -> f64 {
        self.inner.resolution()
    }
    fn matching_grid(&self, h: usize) -> Option<GridView<'_>> {
        self.inner.matching_grid(h)
    }
    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        if self.fault == "panics" && updates.iter().any(|u| !u.pose.is_finite()) {
            panic!("a NaN pose");
        }
        if self.fault == "forgetful" && step.step == 3 {
            return Ok(());
        }
        self.inner.update(step, updates)
    }
    fn insertion_targets(&mut self, f: &[Vec<TileKey>]) -> Result<Vec<InsertionTarget<'_>>> {
        if self.fault == "nowhere" {
            return Err(SlamError::new("no grid"));
        }
        self.inner.insertion_targets(f)
    }
    fn trajectory(&self, h: usize) -> Vec<TrajectoryPoint> {
        self.inner.trajectory(h)
    }
    fn output_grid(&mut self, h: usize) -> GridView<'_> {
        self.inner.output_grid(h)
    }
}

fn bad_store(fault: &'static str) -> Box<dyn PluginFactory> {
    fn s(fault: &'static str) -> Result<Stage> {
        Ok(Stage::MapStore(Box::new(BadStore {
            inner: mapstore_single::SingleMapStore::new(Default::default()),
            fault,
        })))
    }
    let (name, make): (&'static str, Make) = match fault {
        "drifting" => ("bad_drifting", |_, _| s("drifting")),
        "panics" => ("bad_panics", |_, _| s("panics")),
        "forgetful" => ("bad_forgetful", |_, _| s("forgetful")),
        _ => ("bad_nowhere", |_, _| s("nowhere")),
    };
    factory::<NoParams>(StageKind::MapStore, name, "0", "broken", make)
}

#[test]
fn broken_map_stores_fail_the_checks_of_what_they_break() {
    let r = check(bad_store("drifting"));
    assert_fails(&r, "poses follow the updates");
    assert_fails(&r, "insertion targets fit");
    assert_fails(&check(bad_store("panics")), "refuses bad updates");
    assert_fails(
        &check(bad_store("forgetful")),
        "one trajectory pose per scan",
    );
    assert_fails(&check(bad_store("nowhere")), "drives a simulated run");
}
