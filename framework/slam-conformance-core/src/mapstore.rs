//! Checks of a map store, driven through a simulated run as the engine drives it (update,
//! footprints, insertion targets, end of step, pose graphs, finish) with the true poses as
//! every hypothesis' match: it keeps the hypotheses it starts with, its poses follow the
//! updates, its insertion targets fit its hypotheses, its trajectory has one pose per processed
//! scan at the poses it was given, its output map shows the walls, the same run gives the same
//! store, and bad updates are errors.

use slam_core::grid::{GridView, rasterize};
use slam_core::stages::{
    CellLayout, CellModel, HypothesisUpdate, MapStore, MotionInput, Observation, OptimizeReport,
    StepInfo, TrajectoryPoint,
};
use slam_core::{Pose2, Stage, StageKind};

use crate::report::{Check, no_panic, pose_bits};
use crate::world::{Drive, office};
use crate::{Plugins, build, cells_for};

/// Scans of the noise-free office drive, every [`STRIDE`]th processed.
const SCANS: usize = 121;
const STRIDE: usize = 2;
/// Processed scans whose end points the output map must show occupied.
const LAST: usize = 5;
/// Fraction of those end points that must read above the default occupancy.
const WALL_FRACTION: f64 = 0.8;
/// Trajectory error tolerated against the poses the store was given, metres.
const POSE_TOLERANCE: f64 = 1e-6;

fn map_store(plugins: &dyn Plugins, name: &str) -> Result<Box<dyn MapStore>, String> {
    match build(plugins, StageKind::MapStore, name, 1)? {
        Stage::MapStore(s) => Ok(s),
        _ => unreachable!("build checks the kind"),
    }
}

/// What a drive measured.
#[derive(Default)]
struct Record {
    /// `hypotheses()` before each step.
    counts: Vec<usize>,
    /// Steps at which a pose after `update` matched none of the updates' poses.
    poses_astray: Vec<(usize, usize, Pose2)>,
    /// Problems with insertion targets, by step.
    target_problems: Vec<String>,
    targets: usize,
    /// Whether a matching grid was offered from the step after the first insertion on.
    matching_grid_missing: Option<usize>,
    graphs: usize,
    processed: Vec<StepInfo>,
    trajectory: Vec<TrajectoryPoint>,
    /// Output map as bits, and the measured fraction of occupied end points.
    map_bits: Option<Vec<u32>>,
    walls: (usize, usize),
    stats: Vec<(String, f64)>,
}

fn ok<T>(what: &str, r: Result<slam_core::Result<T>, String>) -> Result<T, String> {
    match r {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(format!("{what}: error: {e}")),
        Err(p) => Err(format!("{what}: {p}")),
    }
}

fn hypotheses(store: &dyn MapStore) -> Result<usize, String> {
    no_panic(|| store.hypotheses()).map_err(|p| format!("hypotheses(): {p}"))
}

fn poses(store: &dyn MapStore, n: usize) -> Result<Vec<Pose2>, String> {
    no_panic(|| (0..n).map(|h| store.pose(h)).collect()).map_err(|p| format!("pose(): {p}"))
}

fn optimize_all(store: &mut dyn MapStore, rec: &mut Record) -> Result<(), String> {
    let most = hypotheses(store)?.max(1);
    for _ in 0..most {
        let Some(g) = no_panic(|| store.pose_graph()).map_err(|p| format!("pose_graph(): {p}"))?
        else {
            break;
        };
        rec.graphs += 1;
        // The graph as given: what an optimizer that finds nothing to improve returns.
        let report = OptimizeReport {
            poses: g.poses.clone(),
            iterations: 0,
            initial_cost: 0.0,
            final_cost: 0.0,
            converged: true,
        };
        ok(
            "apply_optimization",
            no_panic(|| store.apply_optimization(&report)),
        )?;
    }
    Ok(())
}

fn occupancy_bits(view: &GridView<'_>) -> Vec<u32> {
    rasterize(view, |_| false)
        .map(|r| {
            let mut b = vec![r.width as u32, r.height as u32];
            b.extend(r.cells.iter().map(|c| c.to_bits()));
            b
        })
        .unwrap_or_default()
}

/// Drives `store` through `drive` as the engine would.
fn run(
    store: &mut dyn MapStore,
    cells: &dyn CellModel,
    layout: &CellLayout,
    drive: &Drive,
) -> Result<Record, String> {
    let mut rec = Record::default();
    ok(
        "init",
        no_panic(|| store.init(layout, &drive.truth[0].pose)),
    )?;
    let mut inserted_at = None;
    let mut last_k = 0;
    for (step, k) in (0..drive.scans.len()).step_by(STRIDE).enumerate() {
        let scan = drive.scan(k).view();
        let n = hypotheses(store)?;
        rec.counts.push(n);
        let before = poses(store, n)?;
        let increment = drive.truth[last_k].pose.between(&drive.truth[k].pose);
        let offered = no_panic(|| (0..n).map(|h| store.matching_grid(h).is_some()).collect())
            .map_err(|p| format!("matching_grid(): {p}"))?;
        let offered: Vec<bool> = offered;
        if inserted_at.is_some_and(|s| s < step) && !offered.iter().all(|o| *o) {
            rec.matching_grid_missing.get_or_insert(step);
        }
        let updates: Vec<HypothesisUpdate> = before
            .iter()
            .zip(&offered)
            .map(|(p, m)| {
                let predicted = if step == 0 { *p } else { p.compose(&increment) };
                HypothesisUpdate {
                    predicted,
                    pose: predicted,
                    quality: 1.0,
                    matched: *m,
                    score: if *m { 0.9 } else { 0.0 },
                    log_likelihood: 0.0,
                }
            })
            .collect();
        let info = StepInfo {
            step: step as u64,
            scan_index: k as u64,
            stamp: drive.truth[k].stamp,
        };
        let observation = Observation {
            scan,
            motion: MotionInput {
                step: step as u64,
                stamp: drive.truth[k].stamp,
                dt: drive.truth[k].stamp - drive.truth[last_k].stamp,
                odometry: increment,
                has_odometry: true,
                previous_motion: Pose2::IDENTITY,
                previous_dt: 0.0,
            },
        };
        ok(
            &format!("observe (step {step})"),
            no_panic(|| store.observe(&info, &observation)),
        )?;
        ok(
            &format!("update (step {step})"),
            no_panic(|| store.update(&info, &updates)),
        )?;
        rec.processed.push(info);
        let n2 = hypotheses(store)?;
        let after = poses(store, n2)?;
        for (h, p) in after.iter().enumerate() {
            let near = updates.iter().any(|u| {
                (u.pose.x - p.x).abs() <= POSE_TOLERANCE
                    && (u.pose.y - p.y).abs() <= POSE_TOLERANCE
                    && slam_core::normalize_angle(u.pose.theta - p.theta).abs() <= POSE_TOLERANCE
            });
            if !near {
                rec.poses_astray.push((step, h, *p));
            }
        }
        let resolution =
            no_panic(|| store.resolution()).map_err(|p| format!("resolution(): {p}"))?;
        let footprints = no_panic(|| {
            after
                .iter()
                .map(|p| cells.footprint(&scan, p, resolution))
                .collect::<Vec<_>>()
        })
        .map_err(|p| format!("the cell model's footprint: {p}"))?;
        let layers = layout.names.len() as u32;
        {
            let mut targets = ok(
                &format!("insertion_targets (step {step})"),
                no_panic(|| store.insertion_targets(&footprints)),
            )?;
            for t in targets.iter_mut() {
                let h = t.hypothesis as usize;
                let problem = if h >= n2 {
                    Some(format!("a target for hypothesis {h} of {n2}"))
                } else if pose_bits(&t.pose) != pose_bits(&after[h]) {
                    Some(format!(
                        "a target for hypothesis {h} at {:?}, which is at {:?}",
                        t.pose, after[h]
                    ))
                } else if t.grid.resolution() != resolution || t.grid.layers() != layers {
                    Some(format!(
                        "a grid of {} m and {} layers (store: {resolution} m, layout: {layers})",
                        t.grid.resolution(),
                        t.grid.layers()
                    ))
                } else if !(0.0..=1.0).contains(&t.quality) {
                    Some(format!("a target of quality {}", t.quality))
                } else {
                    None
                };
                if let Some(p) = problem {
                    rec.target_problems.push(format!("step {step}: {p}"));
                    continue;
                }
                ok(
                    "the cell model's integrate",
                    no_panic(|| cells.integrate(&mut t.grid, &scan, &t.pose, t.quality)),
                )?;
                rec.targets += 1;
            }
            if !targets.is_empty() && inserted_at.is_none() {
                inserted_at = Some(step);
            }
        }
        ok(
            &format!("end_step (step {step})"),
            no_panic(|| store.end_step(&info)),
        )?;
        optimize_all(store, &mut rec)?;
        last_k = k;
    }
    ok("finish", no_panic(|| store.finish()))?;
    optimize_all(store, &mut rec)?;
    let best = no_panic(|| store.best()).map_err(|p| format!("best(): {p}"))?;
    rec.trajectory =
        no_panic(|| store.trajectory(best)).map_err(|p| format!("trajectory(): {p}"))?;
    rec.stats = no_panic(|| store.stats()).map_err(|p| format!("stats(): {p}"))?;
    let default = layout.defaults[0];
    let ends: Vec<(f64, f64)> = rec
        .processed
        .iter()
        .rev()
        .take(LAST)
        .flat_map(|s| {
            let k = s.scan_index as usize;
            let (v, pose) = (drive.scan(k).view(), drive.truth[k].pose);
            v.hits()
                .map(|b| {
                    let (x, y) = v.end_point(b);
                    pose.transform_point(f64::from(x), f64::from(y))
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let (bits, walls) = no_panic(|| {
        let view = store.output_grid(best);
        let occupied = ends
            .iter()
            .filter(|(x, y)| {
                let (ix, iy) = view.world_to_cell(*x, *y);
                view.get(0, ix, iy) > default
            })
            .count();
        (
            (!view.is_empty()).then(|| occupancy_bits(&view)),
            (occupied, ends.len()),
        )
    })
    .map_err(|p| format!("output_grid(): {p}"))?;
    rec.map_bits = bits;
    rec.walls = walls;
    Ok(rec)
}

pub(crate) fn checks(plugins: &dyn Plugins, name: &str) -> Vec<Check> {
    const RUNS: &str = "drives a simulated run";
    let mut store = match map_store(plugins, name) {
        Ok(s) => s,
        Err(e) => return vec![Check::fail("builds", e)],
    };
    let Some((cells_name, cells)) = cells_for(plugins, &[]) else {
        return vec![Check::skip(RUNS, "no cell model is available to map with")];
    };
    let layout = cells.layout();
    let drive = office(SCANS, false, 0);
    let rec = match run(&mut *store, &*cells, &layout, &drive) {
        Ok(r) => r,
        Err(e) => return vec![Check::fail(RUNS, e)],
    };
    let steps = rec.processed.len();
    let mut out = vec![Check::pass(
        RUNS,
        format!(
            "{steps} processed scans of the noise-free office drive, every hypothesis matched at \
             its pose ⊕ the true motion, mapped by `{cells_name}`; {} insertions, {} pose graphs \
             (returned unchanged)",
            rec.targets, rec.graphs
        ),
    )];
    out.push(keeps_hypotheses(&rec));
    out.push(match rec.poses_astray.first() {
        None => Check::pass(
            "poses follow the updates",
            "after every update each hypothesis is at one of the poses it was given",
        ),
        Some((step, h, p)) => Check::fail(
            "poses follow the updates",
            format!(
                "step {step}: hypothesis {h} is at {p:?}, none of the poses of the update \
                 ({} such cases)",
                rec.poses_astray.len()
            ),
        ),
    });
    out.push(targets_fit(&rec));
    out.push(trajectory(&rec, &drive));
    out.push(maps_the_drive(&rec, layout.defaults[0]));
    out.push(deterministic(plugins, name, &rec, &*cells, &layout, &drive));
    out.push(bad_updates(plugins, name, &layout, &drive));
    out
}

fn keeps_hypotheses(rec: &Record) -> Check {
    const NAME: &str = "keeps its hypotheses";
    let first = rec.counts[0];
    let (lo, hi) = (
        rec.counts.iter().min().copied().unwrap_or(0),
        rec.counts.iter().max().copied().unwrap_or(0),
    );
    Check::expect(
        NAME,
        lo >= 1 && lo == hi,
        if lo == 0 {
            "a step began with no hypothesis".to_owned()
        } else if lo == hi {
            format!(
                "{first} hypothes{} throughout",
                if first == 1 { "is" } else { "es" }
            )
        } else {
            format!(
                "the number of hypotheses changed from {first} to between {lo} and {hi} \
                 (resampling replaces hypotheses, it does not change their number)"
            )
        },
    )
}

fn targets_fit(rec: &Record) -> Check {
    const NAME: &str = "insertion targets fit";
    if let Some(p) = rec.target_problems.first() {
        return Check::fail(
            NAME,
            format!("{p} ({} such targets)", rec.target_problems.len()),
        );
    }
    if rec.targets == 0 {
        return Check::fail(NAME, "no scan was ever handed out for insertion");
    }
    if let Some(s) = rec.matching_grid_missing {
        return Check::fail(
            NAME,
            format!("step {s}: a hypothesis had no matching grid after scans were inserted"),
        );
    }
    Check::pass(
        NAME,
        format!(
            "{} targets, each for an existing hypothesis at its pose, on grids of the store's \
             resolution and the layout's layers; matching grids offered from then on",
            rec.targets
        ),
    )
}

fn trajectory(rec: &Record, drive: &Drive) -> Check {
    const NAME: &str = "one trajectory pose per scan";
    let t = &rec.trajectory;
    if t.len() != rec.processed.len() {
        return Check::fail(
            NAME,
            format!(
                "{} trajectory poses for {} processed scans",
                t.len(),
                rec.processed.len()
            ),
        );
    }
    for (p, s) in t.iter().zip(&rec.processed) {
        if p.scan_index != s.scan_index || p.stamp.to_bits() != s.stamp.to_bits() {
            return Check::fail(
                NAME,
                format!(
                    "pose for scan {} at {} s where scan {} at {} s was processed",
                    p.scan_index, p.stamp, s.scan_index, s.stamp
                ),
            );
        }
    }
    let worst = t
        .iter()
        .map(|p| {
            let truth = drive.truth[p.scan_index as usize].pose;
            (p.pose.x - truth.x).hypot(p.pose.y - truth.y)
        })
        .fold(
            0.0f64,
            |a, e| if e.is_nan() { f64::INFINITY } else { a.max(e) },
        );
    Check::expect(
        NAME,
        worst <= 1e-3,
        format!(
            "{} poses, scan indices and stamps as processed; largest distance from the poses it \
             was given {worst:.2e} m (at most 1 mm)",
            t.len()
        ),
    )
}

fn maps_the_drive(rec: &Record, default: f32) -> Check {
    const NAME: &str = "maps the drive";
    let Some(bits) = &rec.map_bits else {
        return Check::fail(NAME, "the output grid is empty");
    };
    let (occupied, total) = rec.walls;
    let f = if total == 0 {
        0.0
    } else {
        occupied as f64 / total as f64
    };
    Check::expect(
        NAME,
        f >= WALL_FRACTION,
        format!(
            "output grid {}×{} cells; {:.1} % of the {total} end points of the last {LAST} \
             scans read above the default occupancy {default} (must reach {:.0} %)",
            bits.first().unwrap_or(&0),
            bits.get(1).unwrap_or(&0),
            100.0 * f,
            100.0 * WALL_FRACTION
        ),
    )
}

fn deterministic(
    plugins: &dyn Plugins,
    name: &str,
    rec: &Record,
    cells: &dyn CellModel,
    layout: &CellLayout,
    drive: &Drive,
) -> Check {
    const NAME: &str = "same input, same store";
    let mut again = match map_store(plugins, name) {
        Ok(s) => s,
        Err(e) => return Check::fail(NAME, e),
    };
    let other = match run(&mut *again, cells, layout, drive) {
        Ok(r) => r,
        Err(e) => return Check::fail(NAME, format!("the second run: {e}")),
    };
    let traj =
        |r: &Record| -> Vec<[u64; 3]> { r.trajectory.iter().map(|p| pose_bits(&p.pose)).collect() };
    let same =
        traj(rec) == traj(&other) && rec.map_bits == other.map_bits && rec.stats == other.stats;
    Check::expect(
        NAME,
        same,
        if same {
            "a second instance with the same seed, driven alike: bit-identical trajectory, \
             output map and statistics"
        } else {
            "a second instance with the same seed, driven alike, ended with a different \
             trajectory, map or statistics"
        },
    )
}

fn bad_updates(plugins: &dyn Plugins, name: &str, layout: &CellLayout, drive: &Drive) -> Check {
    const NAME: &str = "refuses bad updates";
    let start = drive.truth[0].pose;
    let info = StepInfo {
        step: 0,
        scan_index: 0,
        stamp: drive.truth[0].stamp,
    };
    let update = |pose: Pose2| HypothesisUpdate {
        predicted: pose,
        pose,
        quality: 1.0,
        matched: false,
        score: 0.0,
        log_likelihood: 0.0,
    };
    let mut notes = Vec::new();
    for what in ["a NaN pose", "one update too many"] {
        let mut s = match map_store(plugins, name) {
            Ok(s) => s,
            Err(e) => return Check::fail(NAME, e),
        };
        if let Err(e) = ok("init", no_panic(|| s.init(layout, &start))) {
            return Check::fail(NAME, e);
        }
        let n = match hypotheses(&*s) {
            Ok(n) => n,
            Err(e) => return Check::fail(NAME, e),
        };
        let updates: Vec<HypothesisUpdate> = if what == "a NaN pose" {
            (0..n)
                .map(|_| update(Pose2::new(f64::NAN, start.y, start.theta)))
                .collect()
        } else {
            (0..=n).map(|_| update(start)).collect()
        };
        match no_panic(|| s.update(&info, &updates)) {
            Err(p) => return Check::fail(NAME, format!("{what}: {p}")),
            Ok(Ok(())) => {
                return Check::fail(NAME, format!("{what}: accepted without an error"));
            }
            Ok(Err(e)) => notes.push(format!("{what}: \"{e}\"")),
        }
    }
    Check::pass(NAME, notes.join("; "))
}
