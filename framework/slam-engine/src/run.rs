//! The run: the stages called scan by scan, in the order `docs/architecture.md` draws.
//!
//! [`Run::scan`] is one scan's pass and reads as the list of its phases — predict, match
//! (and retry doubtful matches), fuse, update the store, insert the scan, end the step —
//! each phase a method of its own. [`Run::finish`] turns what the store holds at the end
//! into the run's outputs.

use std::time::Instant;

use rayon::prelude::*;
use slam_core::grid::{TileKey, rasterize};
use slam_core::scan::ScanView;
use slam_core::stages::{
    CellLayout, HypothesisUpdate, MapStore, MatchContext, MatchResult, MotionInput, Observation,
    ScanMatcher, StepInfo,
};
use slam_core::{Pose2, StageKind, StampedPose};
use slam_io::Log;

use crate::between::final_poses;
use crate::guard::{EngineError, ScanAt, guarded, guarded_on, timed};
use crate::odometry::OdometryTrack;
use crate::optimize::optimize_if_requested;
use crate::output::RunOutput;
use crate::retry::{MatchHealth, other_guesses};
use crate::stages::Stages;

/// Called after each scan with (scans done, total).
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// Runs the pipeline over the whole log.
pub fn run(
    log: &Log,
    stages: &mut Stages,
    progress: Option<Progress<'_>>,
) -> Result<RunOutput, EngineError> {
    run_continuing(log, stages, None, progress)
}

/// Runs the pipeline over the whole log, the map store first given `state` (what its
/// `save_state` wrote: `slam run --continue`) right after `init`. The run then starts from the
/// store's pose: the first scan is matched against the loaded map from the saved last pose,
/// and odometry increments move on from there.
pub fn run_continuing(
    log: &Log,
    stages: &mut Stages,
    state: Option<&[u8]>,
    progress: Option<Progress<'_>>,
) -> Result<RunOutput, EngineError> {
    if log.scans.is_empty() {
        return Err(EngineError::new(format!(
            "{}: the log holds no laser scans",
            log.source
        )));
    }
    let odom = OdometryTrack::new(&log.odometry);
    let labels = Labels::of(stages);
    let layout = stages.check_compatibility()?;
    let mut run = Run::start(log, &odom, &labels, stages, &layout, state)?;
    for k in 0..log.scans.len() {
        run.scan(stages, k)?;
        if let Some(p) = progress {
            p(k + 1, log.scans.len());
        }
    }
    run.finish(stages, &layout)
}

/// Each stage's label for errors ("scan matcher plugin `least_squares`"), made once per run.
struct Labels(Vec<String>);

impl Labels {
    fn of(stages: &Stages) -> Self {
        Labels(StageKind::ALL.iter().map(|k| stages.label(*k)).collect())
    }

    fn get(&self, kind: StageKind) -> &str {
        &self.0[StageKind::ALL.iter().position(|x| *x == kind).unwrap_or(0)]
    }
}

/// What the run carries from one processed scan to the next.
#[derive(Clone, Copy)]
struct Previous {
    /// Odometry and acquisition time of the last processed scan.
    odometry: Pose2,
    stamp: f64,
    /// The best hypothesis' motion over the last processed interval, and that interval.
    motion: Pose2,
    dt: f64,
    /// The best hypothesis' pose (the store's frame) and map pose after the last step.
    best: Pose2,
    best_map: Pose2,
}

/// One run in progress: the log, what has been produced so far, and what the next scan's
/// prediction needs.
struct Run<'a> {
    log: &'a Log,
    odom: &'a OdometryTrack<'a>,
    labels: &'a Labels,
    out: RunOutput,
    /// Per scan: whether it was processed, its odometry, and its online pose.
    was_processed: Vec<bool>,
    odometry: Vec<Pose2>,
    online: Vec<StampedPose>,
    previous: Previous,
    /// Processed scans so far: the step number of the next one.
    step: u64,
    health: MatchHealth,
}

impl<'a> Run<'a> {
    /// Initialises the map store (and loads `state` into it). The map frame is the odometry
    /// frame at the first scan, so that a pipeline that never corrects (prediction-only
    /// fusion) reproduces raw odometry exactly.
    fn start(
        log: &'a Log,
        odom: &'a OdometryTrack<'a>,
        labels: &'a Labels,
        stages: &mut Stages,
        layout: &CellLayout,
        state: Option<&[u8]>,
    ) -> Result<Self, EngineError> {
        let start = odom.at(log.scans[0].acquired).unwrap_or(Pose2::IDENTITY);
        let store_label = labels.get(StageKind::MapStore);
        guarded(store_label, || stages.map_store.init(layout, &start))?;
        let (mut best, mut best_map) = (start, start);
        if let Some(bytes) = state {
            let store = &mut stages.map_store;
            (best, best_map) = guarded(store_label, || {
                store.load_state(bytes)?;
                let b = store.best();
                Ok((store.pose(b), store.map_pose(b)))
            })?;
        }
        let n = log.scans.len();
        Ok(Run {
            log,
            odom,
            labels,
            out: RunOutput {
                scans: n,
                ..Default::default()
            },
            was_processed: Vec::with_capacity(n),
            odometry: Vec::with_capacity(n),
            online: Vec::with_capacity(n),
            previous: Previous {
                odometry: start,
                stamp: log.scans[0].acquired,
                motion: Pose2::IDENTITY,
                dt: 0.0,
                best,
                best_map,
            },
            step: 0,
            health: MatchHealth::default(),
        })
    }

    fn label(&self, kind: StageKind) -> &'a str {
        self.labels.get(kind)
    }

    /// Scan `k`'s pass through the stages.
    fn scan(&mut self, stages: &mut Stages, k: usize) -> Result<(), EngineError> {
        let raw = &self.log.scans[k];
        // Errors of stage calls on this scan name it as well as the plugin.
        let at = ScanAt {
            index: k,
            stamp: raw.stamp,
        };
        let (mut scan, counts) = self.log.scan(k);
        // The one place ranges are bounded for every pipeline: a reading (or a declared
        // range_max) of 1e30 m would otherwise grow maps and rays without bound.
        let capped = scan.limit_range(stages.range_limit as f32);
        self.out.beams_invalid += counts.invalid;
        self.out.beams_no_return += counts.no_returns + capped;
        self.out.beams_beyond_range_limit += capped;
        // Odometry and time steps at the time the scan was taken; outputs name it by its stamp.
        let odom_now = self.odom.at(raw.acquired).unwrap_or(Pose2::IDENTITY);
        self.odometry.push(odom_now);
        let motion = MotionInput {
            step: self.step,
            stamp: raw.acquired,
            dt: raw.acquired - self.previous.stamp,
            odometry: self.previous.odometry.between(&odom_now),
            has_odometry: !self.odom.is_empty(),
            previous_motion: self.previous.motion,
            previous_dt: self.previous.dt,
        };
        if k > 0 && !self.should_process(stages, &motion, &at)? {
            self.was_processed.push(false);
            self.online.push(StampedPose {
                stamp: raw.stamp,
                pose: self.previous.best_map.compose(&motion.odometry),
            });
            return Ok(());
        }

        let view = scan.view();
        let before = self.poses(stages, &at)?;
        let mut poses = before.clone();
        let doubted = k > 0 && self.predict(stages, &motion, &mut poses, &at)?;
        let matching = self.matching(stages, &view, &at);
        let mut matches = self.match_hypotheses(&matching, &poses)?;
        self.retry_low_matches(
            stages,
            &matching,
            &motion,
            (&before, &poses),
            doubted,
            &mut matches,
        )?;
        self.health.record(&matches);
        let updates = self.fuse(stages, &poses, &matches, &at)?;
        let info = StepInfo {
            step: self.step,
            scan_index: k as u64,
            stamp: raw.acquired,
        };
        let observed = Observation { scan: view, motion };
        self.update_store(stages, &info, &observed, &updates, &at)?;
        self.insert_scan(stages, &view, &at)?;
        self.end_step(stages, &info, odom_now, &at)
    }

    /// The tracker's gate: whether this scan is worth processing (the first always is).
    fn should_process(
        &mut self,
        stages: &Stages,
        motion: &MotionInput,
        at: &ScanAt,
    ) -> Result<bool, EngineError> {
        let tracker = &stages.tracker;
        let label = self.label(StageKind::Tracker);
        timed(&mut self.out.timings.tracker, || {
            guarded_on(at, label, || Ok(tracker.should_process(motion)))
        })
    }

    /// Every hypothesis' pose as the store holds it now.
    fn poses(&self, stages: &Stages, at: &ScanAt) -> Result<Vec<Pose2>, EngineError> {
        let store = &stages.map_store;
        guarded_on(at, self.label(StageKind::MapStore), || {
            Ok((0..store.hypotheses()).map(|h| store.pose(h)).collect())
        })
    }

    /// Moves every hypothesis by the tracker's motion model; returns whether the interval's
    /// odometry is doubted (the tracker judges it implausible, or an end of it was
    /// interpolated across a gap the robot moved through: the interpolation is a straight
    /// line where the robot may have turned).
    fn predict(
        &mut self,
        stages: &Stages,
        motion: &MotionInput,
        poses: &mut [Pose2],
        at: &ScanAt,
    ) -> Result<bool, EngineError> {
        let tracker = &stages.tracker;
        let label = self.label(StageKind::Tracker);
        let max_gap = stages.retry_after_odometry_gap;
        let gap = max_gap > 0.0
            && [self.previous.stamp, motion.stamp].iter().any(|&t| {
                self.odom
                    .interpolated_across_gap(t, max_gap, slam_core::stages::GAP_MOTION)
            });
        self.health.gaps += u64::from(gap);
        let doubted = gap || guarded_on(at, label, || Ok(tracker.doubts(motion)))?;
        timed(&mut self.out.timings.tracker, || {
            guarded_on(at, label, || tracker.predict(motion, poses))
        })?;
        Ok(doubted)
    }

    /// The scan matcher's calls of this step.
    fn matching<'s>(
        &self,
        stages: &'s Stages,
        view: &'s ScanView<'s>,
        at: &'s ScanAt,
    ) -> Matching<'s>
    where
        'a: 's,
    {
        Matching {
            matcher: &*stages.scan_matcher,
            store: &*stages.map_store,
            store_label: self.label(StageKind::MapStore),
            matcher_label: self.label(StageKind::ScanMatcher),
            view,
            step: self.step,
            at,
        }
    }

    /// Corrects every hypothesis against its own map, in parallel.
    fn match_hypotheses(
        &mut self,
        matching: &Matching<'_>,
        poses: &[Pose2],
    ) -> Result<Vec<Option<MatchResult>>, EngineError> {
        timed(&mut self.out.timings.scan_matcher, || {
            poses
                .par_iter()
                .enumerate()
                .map(|(h, guess)| matching.from(h, guess))
                .collect::<Result<Vec<_>, EngineError>>()
        })
    }

    /// A match far below the usual, or every match of an interval whose odometry the tracker
    /// doubts, is retried from the other motion guesses (`retry.rs`); the best score wins.
    /// `(before, predicted)` are the hypotheses' poses before and after the prediction.
    fn retry_low_matches(
        &mut self,
        stages: &Stages,
        matching: &Matching<'_>,
        motion: &MotionInput,
        (before, predicted): (&[Pose2], &[Pose2]),
        doubted: bool,
        matches: &mut [Option<MatchResult>],
    ) -> Result<(), EngineError> {
        let bar = self.health.bar(stages.retry_below);
        self.health.doubted += u64::from(doubted);
        if !doubted && bar.is_none() {
            return Ok(());
        }
        let low: Vec<(usize, MatchResult)> = matches
            .iter()
            .enumerate()
            .filter_map(|(h, m)| m.map(|m| (h, m)))
            .filter(|(_, m)| doubted || bar.is_some_and(|b| m.score < b))
            .collect();
        let retried: Vec<(usize, MatchResult, bool)> =
            timed(&mut self.out.timings.scan_matcher, || {
                low.par_iter()
                    .map(|&(h, first)| {
                        let mut best = first;
                        for guess in other_guesses(motion, &before[h], &predicted[h]) {
                            match matching.from(h, &guess)? {
                                Some(m) if m.score > best.score => best = m,
                                _ => {}
                            }
                        }
                        Ok((h, best, best.score > first.score))
                    })
                    .collect::<Result<Vec<_>, EngineError>>()
            })?;
        for (h, best, improved) in retried {
            self.health.retried += 1;
            self.health.improved += u64::from(improved);
            self.health.still_low += u64::from(bar.is_some_and(|b| best.score < b));
            matches[h] = Some(best);
        }
        Ok(())
    }

    /// Fuses each hypothesis' prediction with its match into its update.
    fn fuse(
        &mut self,
        stages: &Stages,
        predicted: &[Pose2],
        matches: &[Option<MatchResult>],
        at: &ScanAt,
    ) -> Result<Vec<HypothesisUpdate>, EngineError> {
        let fusion = &stages.fusion;
        let label = self.label(StageKind::Fusion);
        timed(&mut self.out.timings.fusion, || {
            predicted
                .iter()
                .zip(matches)
                .map(|(pred, m)| {
                    let f = guarded_on(at, label, || fusion.fuse(pred, m.as_ref()))?;
                    Ok(HypothesisUpdate {
                        predicted: *pred,
                        pose: f.pose,
                        quality: f.quality,
                        matched: m.is_some(),
                        score: m.map_or(0.0, |m| m.score),
                        log_likelihood: m.map_or(0.0, |m| m.log_likelihood),
                    })
                })
                .collect::<Result<Vec<_>, EngineError>>()
        })
    }

    /// Hands the store the scan and the updates (it may weight, resample, add nodes, close
    /// loops).
    fn update_store(
        &mut self,
        stages: &mut Stages,
        info: &StepInfo,
        observed: &Observation<'_>,
        updates: &[HypothesisUpdate],
        at: &ScanAt,
    ) -> Result<(), EngineError> {
        let store = &mut stages.map_store;
        let label = self.label(StageKind::MapStore);
        timed(&mut self.out.timings.map_store, || {
            guarded_on(at, label, || {
                store.observe(info, observed)?;
                store.update(info, updates)
            })
        })
    }

    /// Adds the scan to every grid the store asks for, in parallel: the cell model says which
    /// tiles each hypothesis' scan touches, the store hands out those grids, the cell model
    /// integrates the scan into each.
    fn insert_scan(
        &mut self,
        stages: &mut Stages,
        view: &ScanView<'_>,
        at: &ScanAt,
    ) -> Result<(), EngineError> {
        let (store_label, cells_label) = (
            self.label(StageKind::MapStore),
            self.label(StageKind::CellModel),
        );
        let cells = &stages.cell_model;
        let store = &mut stages.map_store;
        let t_cells = Instant::now();
        let (n, res, poses) = guarded_on(at, store_label, || {
            let n = store.hypotheses();
            Ok((
                n,
                store.resolution(),
                (0..n).map(|h| store.pose(h)).collect::<Vec<_>>(),
            ))
        })?;
        let footprints: Vec<Vec<TileKey>> = poses
            .par_iter()
            .map(|p| guarded_on(at, cells_label, || Ok(cells.footprint(view, p, res))))
            .collect::<Result<_, _>>()?;
        debug_assert_eq!(footprints.len(), n);
        let mut targets = guarded_on(at, store_label, || store.insertion_targets(&footprints))?;
        targets
            .par_iter_mut()
            .map(|t| {
                guarded_on(at, cells_label, || {
                    cells.integrate(&mut t.grid, view, &t.pose, t.quality)
                })
            })
            .collect::<Result<(), _>>()?;
        drop(targets);
        self.out.timings.cell_model += t_cells.elapsed();
        Ok(())
    }

    /// Closes the step: the store's end of step, the optimisations it asks for, and the best
    /// hypothesis' pose carried to the next scan.
    fn end_step(
        &mut self,
        stages: &mut Stages,
        info: &StepInfo,
        odom_now: Pose2,
        at: &ScanAt,
    ) -> Result<(), EngineError> {
        let label = self.label(StageKind::MapStore);
        let store = &mut stages.map_store;
        timed(&mut self.out.timings.map_store, || {
            guarded_on(at, label, || store.end_step(info))
        })?;
        let labels = self.labels;
        optimize_if_requested(stages, &|k| labels.get(k), &mut self.out)?;

        let store = &stages.map_store;
        let (best, best_map) = guarded_on(at, label, || {
            let b = store.best();
            Ok((store.pose(b), store.map_pose(b)))
        })?;
        self.previous = Previous {
            odometry: odom_now,
            stamp: info.stamp,
            motion: self.previous.best.between(&best),
            dt: info.stamp - self.previous.stamp,
            best,
            best_map,
        };
        self.was_processed.push(true);
        self.online.push(StampedPose {
            stamp: at.stamp,
            pose: best_map,
        });
        self.step += 1;
        Ok(())
    }

    /// After the last scan: the store's finish and last optimisations, then the outputs —
    /// the final trajectory (processed scans from the store, the others blended from their
    /// processed neighbours by odometry: `between.rs`), the map and the statistics.
    fn finish(
        mut self,
        stages: &mut Stages,
        layout: &CellLayout,
    ) -> Result<RunOutput, EngineError> {
        self.out.processed_scans = self.step as usize;
        let label = self.label(StageKind::MapStore);
        let store = &mut stages.map_store;
        timed(&mut self.out.timings.map_store, || {
            guarded(label, || store.finish())
        })?;
        let labels = self.labels;
        optimize_if_requested(stages, &|k| labels.get(k), &mut self.out)?;
        // What the store freed at its finish goes back to the system before the raster and the
        // images of the map are built.
        slam_core::memory::return_freed_memory();

        let store = &mut stages.map_store;
        let best = guarded(label, || Ok(store.best()))?;
        let points = guarded(label, || Ok(store.trajectory(best)))?;
        let mut processed_pose: Vec<Option<Pose2>> = vec![None; self.log.scans.len()];
        for p in &points {
            if let Some(slot) = processed_pose.get_mut(p.scan_index as usize) {
                *slot = Some(p.pose);
            }
        }
        for (k, &processed) in self.was_processed.iter().enumerate() {
            if processed && processed_pose[k].is_none() {
                return Err(EngineError::of_plugin(format!(
                    "{label}: its trajectory has no pose for processed scan {k}"
                )));
            }
            if !processed {
                // A pose the store reports for a scan it was never given is not used.
                processed_pose[k] = None;
            }
        }
        let mut out = self.out;
        let mut trajectory: Vec<StampedPose> = final_poses(&processed_pose, &self.odometry)
            .into_iter()
            .zip(&self.log.scans)
            .map(|(pose, raw)| StampedPose {
                stamp: raw.stamp,
                pose,
            })
            .collect();
        // Scans processed in acquisition order need not be in stamp order; trajectory files are.
        trajectory.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        let mut online = self.online;
        online.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        out.trajectory = trajectory;
        out.trajectory_online = online;

        let defaults = layout.defaults.as_slice();
        let grid = guarded(label, || Ok(store.output_grid(best)))?;
        // A cell still holding every default was never observed.
        out.map = rasterize(&grid, |cell| cell == defaults);
        out.store_stats = guarded(label, || Ok(store.stats()))?;
        out.final_graph = guarded(label, || Ok(store.final_pose_graph(best)))?;
        let tracker = &stages.tracker;
        out.tracker_stats = guarded(self.labels.get(StageKind::Tracker), || Ok(tracker.stats()))?;
        out.match_stats = self.health.stats();
        Ok(out)
    }
}

/// What one step's matches share: the matcher, the store's maps, the scan.
struct Matching<'s> {
    matcher: &'s dyn ScanMatcher,
    store: &'s dyn MapStore,
    store_label: &'s str,
    matcher_label: &'s str,
    view: &'s ScanView<'s>,
    step: u64,
    at: &'s ScanAt,
}

impl Matching<'_> {
    /// Hypothesis `h`'s scan matched against its own map from `guess`; none while the store
    /// gives it no grid (nothing mapped yet). A non-finite pose is the plugin's fault.
    fn from(&self, h: usize, guess: &Pose2) -> Result<Option<MatchResult>, EngineError> {
        let at = self.at;
        let Some(grid) = guarded_on(at, self.store_label, || Ok(self.store.matching_grid(h)))?
        else {
            return Ok(None);
        };
        let ctx = MatchContext {
            step: self.step,
            hypothesis: h as u32,
        };
        let m = guarded_on(at, self.matcher_label, || {
            self.matcher.match_scan(self.view, &grid, guess, &ctx)
        })?;
        if !m.pose.is_finite() {
            return Err(EngineError::of_plugin(format!(
                "{} returned a non-finite pose ({at})",
                self.matcher_label
            )));
        }
        Ok(Some(m))
    }
}
