use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::{Duration, Instant};

use rayon::prelude::*;
use slam_core::grid::{Raster, TileKey, rasterize};
use slam_core::params::ParamValues;
use slam_core::stages::{
    CellLayout, CellModel, Fusion, HypothesisUpdate, MapStore, MatchContext, MatchResult,
    MotionInput, Observation, OptimizeReport, Optimizer, PoseGraph, ScanMatcher, StepInfo, Tracker,
};
use slam_core::{Pose2, SlamError, Stage, StageKind, StampedPose};
use slam_io::Log;

use crate::between::final_poses;
use crate::odometry::OdometryTrack;
use crate::retry::{MatchHealth, other_guesses};
use slam_posegraph::certificate::{Certificate, CertificateOptions, certify};
use slam_posegraph::sesync::chordal_weights;

/// The six constructed stages of a pipeline, with the names of their plugins.
pub struct Stages {
    pub tracker: Box<dyn Tracker>,
    pub scan_matcher: Box<dyn ScanMatcher>,
    pub cell_model: Box<dyn CellModel>,
    pub fusion: Box<dyn Fusion>,
    pub map_store: Box<dyn MapStore>,
    pub optimizer: Box<dyn Optimizer>,
    /// Plugin name per stage, in [`StageKind::ALL`] order, for error messages.
    pub plugin_names: [String; 6],
    /// `[optimizer] certify`: certify every optimisation's result (see [`OptimizationCertificate`]).
    pub certify: bool,
    /// `[optimizer] fallback`: the plugin's name and instance, run when a result is not certified.
    pub fallback: Option<(String, Box<dyn Optimizer>)>,
    /// `[scan_matcher] retry_below`: a match scoring below this fraction of the run's recent
    /// median best score is retried from other motion guesses (`retry.rs`); 0 turns it off.
    pub retry_below: f64,
    /// `[scan_matcher] retry_after_odometry_gap` (s): an interval with an end interpolated
    /// across a longer odometry gap is doubted and retried like an implausible increment;
    /// 0 turns it off.
    pub retry_after_odometry_gap: f64,
    /// `[scan_matcher] range_limit` (m): the run's range cap, applied to every scan before
    /// any stage sees it ([`slam_core::Scan::limit_range`]).
    pub range_limit: f64,
}

impl Stages {
    /// Sorts constructed stages into their slots; `names` are the plugins' names in
    /// [`StageKind::ALL`] order.
    pub fn assemble(stages: Vec<Stage>, plugin_names: [String; 6]) -> Result<Stages, EngineError> {
        let (mut tr, mut sm, mut cm, mut fu, mut ms, mut op) = (None, None, None, None, None, None);
        for s in stages {
            match s {
                Stage::Tracker(x) => tr = Some(x),
                Stage::ScanMatcher(x) => sm = Some(x),
                Stage::CellModel(x) => cm = Some(x),
                Stage::Fusion(x) => fu = Some(x),
                Stage::MapStore(x) => ms = Some(x),
                Stage::Optimizer(x) => op = Some(x),
            }
        }
        let missing = |k: StageKind| EngineError::new(format!("the pipeline has no {k} stage"));
        Ok(Stages {
            tracker: tr.ok_or_else(|| missing(StageKind::Tracker))?,
            scan_matcher: sm.ok_or_else(|| missing(StageKind::ScanMatcher))?,
            cell_model: cm.ok_or_else(|| missing(StageKind::CellModel))?,
            fusion: fu.ok_or_else(|| missing(StageKind::Fusion))?,
            map_store: ms.ok_or_else(|| missing(StageKind::MapStore))?,
            optimizer: op.ok_or_else(|| missing(StageKind::Optimizer))?,
            plugin_names,
            certify: false,
            fallback: None,
            retry_below: slam_core::stages::RETRY_BELOW_DEFAULT,
            retry_after_odometry_gap: slam_core::stages::RETRY_AFTER_ODOMETRY_GAP_DEFAULT,
            range_limit: slam_core::scan::MAX_RANGE_DEFAULT,
        })
    }

    /// Applies the host's own keys of the `[scan_matcher]` table
    /// (`slam_pipeline::host_keys`): `retry_below`, `retry_after_odometry_gap`, `range_limit`.
    pub fn apply_scan_matcher_keys(&mut self, host: &ParamValues) -> Result<(), String> {
        let limit = host.get::<f64>("range_limit", slam_core::scan::MAX_RANGE_DEFAULT)?;
        if !(limit.is_finite() && limit > 0.0) {
            return Err(format!(
                "[scan_matcher] range_limit = {limit}: must be a positive number of metres"
            ));
        }
        self.range_limit = limit;
        self.retry_below =
            host.get::<f64>("retry_below", slam_core::stages::RETRY_BELOW_DEFAULT)?;
        self.retry_after_odometry_gap = host.get::<f64>(
            "retry_after_odometry_gap",
            slam_core::stages::RETRY_AFTER_ODOMETRY_GAP_DEFAULT,
        )?;
        Ok(())
    }

    /// Checks that the stages fit together: the cell layout starts with occupancy and has
    /// every layer the scan matcher reads. Returns the layout.
    pub fn check_compatibility(&self) -> Result<CellLayout, EngineError> {
        let layout: CellLayout = guarded(&self.label(StageKind::CellModel), || {
            Ok(self.cell_model.layout())
        })?;
        if layout.names.first().map(String::as_str) != Some("occupancy")
            || layout.names.len() != layout.defaults.len()
        {
            return Err(EngineError::new(format!(
                "{}: a cell layout must start with the `occupancy` layer and give one default per layer",
                self.label(StageKind::CellModel)
            )));
        }
        let missing: Vec<String> = guarded(&self.label(StageKind::ScanMatcher), || {
            Ok(self.scan_matcher.required_layers())
        })?
        .into_iter()
        .filter(|l| !layout.has(l))
        .collect();
        if !missing.is_empty() {
            return Err(EngineError::new(format!(
                "{} needs cell layer(s) {} that {} does not provide (it has: {})",
                self.label(StageKind::ScanMatcher),
                missing.join(", "),
                self.label(StageKind::CellModel),
                layout.names.join(", ")
            )));
        }
        Ok(layout)
    }

    fn label(&self, kind: StageKind) -> String {
        let i = StageKind::ALL.iter().position(|k| *k == kind).unwrap_or(0);
        format!("{kind} plugin `{}`", self.plugin_names[i])
    }
}

/// An error of a run: which plugin failed on which scan, or what was wrong with the input.
#[derive(Clone, Debug, PartialEq)]
pub struct EngineError {
    pub message: String,
    /// Whether a plugin failed: a stage call returned an error, panicked, or returned what
    /// its contract rules out (the message names the plugin). Callers report it apart from
    /// bad input (`slam` exits with its own code).
    pub plugin_failed: bool,
}

impl EngineError {
    pub fn new(message: impl Into<String>) -> Self {
        EngineError {
            message: message.into(),
            plugin_failed: false,
        }
    }

    pub fn of_plugin(message: impl Into<String>) -> Self {
        EngineError {
            message: message.into(),
            plugin_failed: true,
        }
    }
}

impl fmt::Display for EngineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for EngineError {}

/// Runs one stage call, turning an error or a panic into an error that names the plugin.
pub fn guarded<T>(label: &str, f: impl FnOnce() -> Result<T, SlamError>) -> Result<T, EngineError> {
    let _in = crate::crash::InPlugin::enter(label);
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(EngineError::of_plugin(format!("{label}: {e}"))),
        Err(p) => Err(EngineError::of_plugin(format!(
            "{label} panicked: {}",
            slam_core::error::panic_message(&*p)
        ))),
    }
}

/// Which scan a stage call is on, for its error; formatted only when there is one.
#[derive(Clone, Copy, Debug)]
pub struct ScanAt {
    pub index: usize,
    pub stamp: f64,
}

impl fmt::Display for ScanAt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "scan {}, stamp {:.6}", self.index, self.stamp)
    }
}

/// [`guarded`] for a call on one scan: the error also says which (`at`).
pub fn guarded_on<T>(
    at: &ScanAt,
    label: &str,
    f: impl FnOnce() -> Result<T, SlamError>,
) -> Result<T, EngineError> {
    guarded(label, f).map_err(|mut e| {
        e.message = format!("{} ({at})", e.message);
        e
    })
}

/// Wall time spent in each stage.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub tracker: Duration,
    pub scan_matcher: Duration,
    pub fusion: Duration,
    pub map_store: Duration,
    pub cell_model: Duration,
    pub optimizer: Duration,
}

impl StageTimings {
    pub fn by_stage(&self) -> [(StageKind, Duration); 6] {
        [
            (StageKind::Tracker, self.tracker),
            (StageKind::ScanMatcher, self.scan_matcher),
            (StageKind::CellModel, self.cell_model),
            (StageKind::Fusion, self.fusion),
            (StageKind::MapStore, self.map_store),
            (StageKind::Optimizer, self.optimizer),
        ]
    }
}

/// What a run produced.
#[derive(Clone, Debug, Default)]
pub struct RunOutput {
    /// One pose per input scan, at the scan's stamp, of the robot base.
    pub trajectory: Vec<StampedPose>,
    /// One pose per input scan as known when that scan was processed.
    pub trajectory_online: Vec<StampedPose>,
    pub map: Option<Raster>,
    pub scans: usize,
    pub processed_scans: usize,
    pub beams_invalid: usize,
    pub beams_no_return: usize,
    /// Readings that were hits by the scan's own `range_max` but at or beyond the run's range
    /// cap (`Stages::range_limit`): counted among `beams_no_return` too.
    pub beams_beyond_range_limit: usize,
    pub optimizations: Vec<OptimizeReport>,
    /// One per optimisation when `[optimizer] certify` (or `fallback`) is set.
    pub certificates: Vec<OptimizationCertificate>,
    pub timings: StageTimings,
    pub store_stats: Vec<(String, f64)>,
    /// The tracker's statistics (e.g. odometry increments it judged implausible).
    pub tracker_stats: Vec<(String, f64)>,
    /// Matches retried from other motion guesses because they scored far below the usual.
    pub match_stats: Vec<(String, f64)>,
    /// The best hypothesis' pose graph at the end (`MapStore::final_pose_graph`), for stores
    /// that keep one.
    pub final_graph: Option<PoseGraph>,
}

/// The optimality certificate of one optimisation's result
/// ([`slam_posegraph::certificate::certify`] on the graph's cost with the chordal heading
/// residual and isotropic translation weights, [`slam_posegraph::sesync::chordal_weights`]).
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizationCertificate {
    /// Index into [`RunOutput::optimizations`].
    pub optimization: usize,
    pub nodes: usize,
    pub edges: usize,
    /// The configured optimizer's result.
    pub local: Certificate,
    pub certify_seconds: f64,
    pub fallback: Option<FallbackOutcome>,
}

/// What the `[optimizer] fallback` plugin did for a result that was not certified.
#[derive(Clone, Debug, PartialEq)]
pub struct FallbackOutcome {
    pub plugin: String,
    /// Whether its result replaced the local one (it is certified, or has a lower objective).
    pub used: bool,
    /// Its result's certificate, or why it has none (e.g. the plugin refused the graph).
    pub certificate: std::result::Result<Certificate, String>,
    pub seconds: f64,
}

impl OptimizationCertificate {
    /// The certificate of the result that was applied.
    pub fn applied(&self) -> &Certificate {
        match &self.fallback {
            Some(FallbackOutcome {
                used: true,
                certificate: Ok(c),
                ..
            }) => c,
            _ => &self.local,
        }
    }
}

fn certificate_of(
    poses: &[Pose2],
    edges: &[slam_core::stages::GraphEdge],
    label: &str,
) -> Result<Certificate, EngineError> {
    certify(
        poses,
        &chordal_weights(edges),
        &CertificateOptions::default(),
    )
    .map_err(|e| EngineError::new(format!("{label}: certificate: {e}")))
}

/// Called after each scan with (scans done, total).
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

fn timed<T>(acc: &mut Duration, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let v = f();
    *acc += t.elapsed();
    v
}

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
    let labels: Vec<String> = StageKind::ALL.iter().map(|k| stages.label(*k)).collect();
    let label =
        |k: StageKind| labels[StageKind::ALL.iter().position(|x| *x == k).unwrap_or(0)].as_str();

    let mut out = RunOutput {
        scans: log.scans.len(),
        ..Default::default()
    };
    let layout = stages.check_compatibility()?;

    // The map frame is the odometry frame at the first scan, so that a pipeline that never
    // corrects (prediction-only fusion) reproduces raw odometry exactly.
    let odom_at = |stamp: f64| odom.at(stamp).unwrap_or(Pose2::IDENTITY);
    let start = odom_at(log.scans[0].acquired);
    guarded(label(StageKind::MapStore), || {
        stages.map_store.init(&layout, &start)
    })?;
    let (mut last_best, mut last_best_map) = (start, start);
    if let Some(bytes) = state {
        let store = &mut stages.map_store;
        (last_best, last_best_map) = guarded(label(StageKind::MapStore), || {
            store.load_state(bytes)?;
            let b = store.best();
            Ok((store.pose(b), store.map_pose(b)))
        })?;
    }

    // Per scan: whether it was processed, its odometry, and its online pose.
    let mut was_processed: Vec<bool> = Vec::with_capacity(log.scans.len());
    let mut odometry: Vec<Pose2> = Vec::with_capacity(log.scans.len());
    let mut online: Vec<StampedPose> = Vec::with_capacity(log.scans.len());
    let mut last_odom = start;
    let mut last_stamp = log.scans[0].acquired;
    let mut previous_motion = Pose2::IDENTITY;
    let mut previous_dt = 0.0;
    let mut step: u64 = 0;
    let mut health = MatchHealth::default();

    for (k, raw) in log.scans.iter().enumerate() {
        // Errors of stage calls on this scan name it as well as the plugin.
        let at = ScanAt {
            index: k,
            stamp: raw.stamp,
        };
        let (mut scan, counts) = log.scan(k);
        // The one place ranges are bounded for every pipeline: a reading (or a declared
        // range_max) of 1e30 m would otherwise grow maps and rays without bound.
        let capped = scan.limit_range(stages.range_limit as f32);
        out.beams_invalid += counts.invalid;
        out.beams_no_return += counts.no_returns + capped;
        out.beams_beyond_range_limit += capped;
        // Odometry and time steps at the time the scan was taken; outputs name it by its stamp.
        let odom_now = odom_at(raw.acquired);
        odometry.push(odom_now);
        let motion = MotionInput {
            step,
            stamp: raw.acquired,
            dt: raw.acquired - last_stamp,
            odometry: last_odom.between(&odom_now),
            has_odometry: !odom.is_empty(),
            previous_motion,
            previous_dt,
        };
        let process = k == 0 || {
            let tracker = &stages.tracker;
            timed(&mut out.timings.tracker, || {
                guarded_on(&at, label(StageKind::Tracker), || {
                    Ok(tracker.should_process(&motion))
                })
            })?
        };
        if !process {
            was_processed.push(false);
            online.push(StampedPose {
                stamp: raw.stamp,
                pose: last_best_map.compose(&motion.odometry),
            });
            if let Some(p) = progress {
                p(k + 1, log.scans.len());
            }
            continue;
        }

        let view = scan.view();
        let store = &mut stages.map_store;
        let n = guarded_on(&at, label(StageKind::MapStore), || Ok(store.hypotheses()))?;
        let mut poses: Vec<Pose2> = guarded_on(&at, label(StageKind::MapStore), || {
            Ok((0..n).map(|h| store.pose(h)).collect())
        })?;
        let before = poses.clone();
        let mut doubted = false;
        if k > 0 {
            let tracker = &stages.tracker;
            // An end of the interval interpolated across a gap in the odometry that the robot
            // moved through is doubted too: the interpolation is a straight line where the
            // robot may have turned.
            let max_gap = stages.retry_after_odometry_gap;
            let gap = max_gap > 0.0
                && [last_stamp, raw.acquired].iter().any(|&t| {
                    odom.interpolated_across_gap(t, max_gap, slam_core::stages::GAP_MOTION)
                });
            health.gaps += u64::from(gap);
            doubted = gap
                || guarded_on(&at, label(StageKind::Tracker), || {
                    Ok(tracker.doubts(&motion))
                })?;
            timed(&mut out.timings.tracker, || {
                guarded_on(&at, label(StageKind::Tracker), || {
                    tracker.predict(&motion, &mut poses)
                })
            })?;
        }

        // Correct every hypothesis against its own map, in parallel.
        let matcher = &stages.scan_matcher;
        let store_ref: &dyn MapStore = &**store;
        let matches: Vec<Option<MatchResult>> = timed(&mut out.timings.scan_matcher, || {
            poses
                .par_iter()
                .enumerate()
                .map(|(h, guess)| {
                    let grid = guarded_on(&at, label(StageKind::MapStore), || {
                        Ok(store_ref.matching_grid(h))
                    })?;
                    match grid {
                        None => Ok(None),
                        Some(grid) => {
                            let ctx = MatchContext {
                                step,
                                hypothesis: h as u32,
                            };
                            guarded_on(&at, label(StageKind::ScanMatcher), || {
                                matcher.match_scan(&view, &grid, guess, &ctx)
                            })
                            .map(Some)
                        }
                    }
                })
                .collect::<Result<Vec<_>, EngineError>>()
        })?;
        let finite = |m: &MatchResult| {
            if m.pose.is_finite() {
                Ok(())
            } else {
                Err(EngineError::of_plugin(format!(
                    "{} returned a non-finite pose ({at})",
                    label(StageKind::ScanMatcher)
                )))
            }
        };
        for m in matches.iter().flatten() {
            finite(m)?;
        }
        let mut matches = matches;
        // A match far below the usual, or every match of an interval whose odometry the
        // tracker doubts, is retried from the other motion guesses (retry.rs).
        let bar = health.bar(stages.retry_below);
        health.doubted += u64::from(doubted);
        if doubted || bar.is_some() {
            let low: Vec<usize> = (0..matches.len())
                .filter(|&h| {
                    matches[h].is_some_and(|m| doubted || bar.is_some_and(|b| m.score < b))
                })
                .collect();
            let retried: Vec<(usize, MatchResult, bool)> =
                timed(&mut out.timings.scan_matcher, || {
                    low.par_iter()
                        .map(|&h| {
                            let first = matches[h].expect("a low match is a match");
                            let grid = guarded_on(&at, label(StageKind::MapStore), || {
                                Ok(store_ref.matching_grid(h))
                            })?;
                            let Some(grid) = grid else {
                                return Ok((h, first, false));
                            };
                            let ctx = MatchContext {
                                step,
                                hypothesis: h as u32,
                            };
                            let mut best = first;
                            for guess in other_guesses(&motion, &before[h], &poses[h]) {
                                let m = guarded_on(&at, label(StageKind::ScanMatcher), || {
                                    matcher.match_scan(&view, &grid, &guess, &ctx)
                                })?;
                                finite(&m)?;
                                if m.score > best.score {
                                    best = m;
                                }
                            }
                            Ok((h, best, best.score > first.score))
                        })
                        .collect::<Result<Vec<_>, EngineError>>()
                })?;
            for (h, best, improved) in retried {
                health.retried += 1;
                health.improved += u64::from(improved);
                health.still_low += u64::from(bar.is_some_and(|b| best.score < b));
                matches[h] = Some(best);
            }
        }
        health.record(&matches);

        let fusion = &stages.fusion;
        let updates: Vec<HypothesisUpdate> = timed(&mut out.timings.fusion, || {
            poses
                .iter()
                .zip(&matches)
                .map(|(pred, m)| {
                    let f = guarded_on(&at, label(StageKind::Fusion), || {
                        fusion.fuse(pred, m.as_ref())
                    })?;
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
        })?;

        let info = StepInfo {
            step,
            scan_index: k as u64,
            stamp: raw.acquired,
        };
        let store = &mut stages.map_store;
        let observed = Observation { scan: view, motion };
        timed(&mut out.timings.map_store, || {
            guarded_on(&at, label(StageKind::MapStore), || {
                store.observe(&info, &observed)?;
                store.update(&info, &updates)
            })
        })?;

        // Add the scan to every grid the store asks for, in parallel.
        let cells = &stages.cell_model;
        let t_cells = Instant::now();
        let (n, res, poses) = guarded_on(&at, label(StageKind::MapStore), || {
            let n = store.hypotheses();
            Ok((
                n,
                store.resolution(),
                (0..n).map(|h| store.pose(h)).collect::<Vec<_>>(),
            ))
        })?;
        let footprints: Vec<Vec<TileKey>> = poses
            .par_iter()
            .map(|p| {
                guarded_on(&at, label(StageKind::CellModel), || {
                    Ok(cells.footprint(&view, p, res))
                })
            })
            .collect::<Result<_, _>>()?;
        debug_assert_eq!(footprints.len(), n);
        let mut targets = guarded_on(&at, label(StageKind::MapStore), || {
            store.insertion_targets(&footprints)
        })?;
        targets
            .par_iter_mut()
            .map(|t| {
                guarded_on(&at, label(StageKind::CellModel), || {
                    cells.integrate(&mut t.grid, &view, &t.pose, t.quality)
                })
            })
            .collect::<Result<(), _>>()?;
        drop(targets);
        out.timings.cell_model += t_cells.elapsed();

        timed(&mut out.timings.map_store, || {
            guarded_on(&at, label(StageKind::MapStore), || store.end_step(&info))
        })?;
        optimize_if_requested(stages, &label, &mut out)?;

        let store = &stages.map_store;
        let (best_pose, best_map_pose) = guarded_on(&at, label(StageKind::MapStore), || {
            let b = store.best();
            Ok((store.pose(b), store.map_pose(b)))
        })?;
        previous_motion = last_best.between(&best_pose);
        last_best_map = best_map_pose;
        previous_dt = raw.acquired - last_stamp;
        last_best = best_pose;
        last_odom = odom_now;
        last_stamp = raw.acquired;
        was_processed.push(true);
        online.push(StampedPose {
            stamp: raw.stamp,
            pose: best_map_pose,
        });
        step += 1;
        if let Some(p) = progress {
            p(k + 1, log.scans.len());
        }
    }
    out.processed_scans = step as usize;

    let store = &mut stages.map_store;
    timed(&mut out.timings.map_store, || {
        guarded(label(StageKind::MapStore), || store.finish())
    })?;
    optimize_if_requested(stages, &label, &mut out)?;

    // Final trajectory: processed scans from the store (after any optimisation), the others
    // blended from their processed neighbours by odometry (`between.rs`).
    let store = &mut stages.map_store;
    let best = guarded(label(StageKind::MapStore), || Ok(store.best()))?;
    let points = guarded(label(StageKind::MapStore), || Ok(store.trajectory(best)))?;
    let mut processed_pose: Vec<Option<Pose2>> = vec![None; log.scans.len()];
    for p in &points {
        if let Some(slot) = processed_pose.get_mut(p.scan_index as usize) {
            *slot = Some(p.pose);
        }
    }
    for (k, &processed) in was_processed.iter().enumerate() {
        if processed && processed_pose[k].is_none() {
            return Err(EngineError::of_plugin(format!(
                "{}: its trajectory has no pose for processed scan {k}",
                label(StageKind::MapStore)
            )));
        }
        if !processed {
            // A pose the store reports for a scan it was never given is not used.
            processed_pose[k] = None;
        }
    }
    let mut trajectory: Vec<StampedPose> = final_poses(&processed_pose, &odometry)
        .into_iter()
        .zip(&log.scans)
        .map(|(pose, raw)| StampedPose {
            stamp: raw.stamp,
            pose,
        })
        .collect();
    // Scans processed in acquisition order need not be in stamp order; trajectory files are.
    trajectory.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    online.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    out.trajectory = trajectory;
    out.trajectory_online = online;

    let defaults = layout.defaults.clone();
    let grid = guarded(label(StageKind::MapStore), || Ok(store.output_grid(best)))?;
    // A cell still holding every default was never observed.
    out.map = rasterize(&grid, |cell| cell == defaults.as_slice());
    out.store_stats = guarded(label(StageKind::MapStore), || Ok(store.stats()))?;
    out.final_graph = guarded(label(StageKind::MapStore), || {
        Ok(store.final_pose_graph(best))
    })?;
    let tracker = &stages.tracker;
    out.tracker_stats = guarded(label(StageKind::Tracker), || Ok(tracker.stats()))?;
    out.match_stats = health.stats();
    Ok(out)
}

/// Optimises every pose graph the store hands out now: one per hypothesis at most (a store
/// whose hypotheses carry graphs hands them out one after the other; each report is applied
/// before the next graph is asked for).
fn optimize_if_requested<'l>(
    stages: &mut Stages,
    label: &dyn Fn(StageKind) -> &'l str,
    out: &mut RunOutput,
) -> Result<(), EngineError> {
    let store = &stages.map_store;
    let most = guarded(label(StageKind::MapStore), || Ok(store.hypotheses()))?.max(1);
    for _ in 0..most {
        if !optimize_one(stages, label, out)? {
            break;
        }
    }
    Ok(())
}

/// Optimises the store's next pose graph, if it hands one out; whether it did.
fn optimize_one<'l>(
    stages: &mut Stages,
    label: &dyn Fn(StageKind) -> &'l str,
    out: &mut RunOutput,
) -> Result<bool, EngineError> {
    let store = &mut stages.map_store;
    let Some(graph) = timed(&mut out.timings.map_store, || {
        guarded(label(StageKind::MapStore), || Ok(store.pose_graph()))
    })?
    else {
        return Ok(false);
    };
    let optimizer = &mut stages.optimizer;
    let mut report = timed(&mut out.timings.optimizer, || {
        guarded(label(StageKind::Optimizer), || {
            optimizer.optimize(&graph.view())
        })
    })?;
    if report.poses.len() != graph.poses.len() {
        return Err(EngineError::of_plugin(format!(
            "{} returned {} poses for a graph of {}",
            label(StageKind::Optimizer),
            report.poses.len(),
            graph.poses.len()
        )));
    }
    if (stages.certify || stages.fallback.is_some()) && !graph.poses.is_empty() {
        let t = Instant::now();
        let opt_label = label(StageKind::Optimizer);
        let local = certificate_of(&report.poses, &graph.edges, opt_label)?;
        let certify_seconds = t.elapsed().as_secs_f64();
        let mut fallback = None;
        if let Some((name, alt)) = stages.fallback.as_mut().filter(|_| !local.certified) {
            let t = Instant::now();
            let alt_label = format!("optimizer plugin `{name}` (fallback)");
            let tried = timed(&mut out.timings.optimizer, || {
                guarded(&alt_label, || alt.optimize(&graph.view()))
            });
            let (certificate, alt_report) = match tried {
                Ok(r) if r.poses.len() == graph.poses.len() => (
                    Ok(certificate_of(&r.poses, &graph.edges, &alt_label)?),
                    Some(r),
                ),
                Ok(r) => (
                    Err(format!(
                        "returned {} poses for a graph of {}",
                        r.poses.len(),
                        graph.poses.len()
                    )),
                    None,
                ),
                Err(e) => (Err(e.to_string()), None),
            };
            let used =
                matches!(&certificate, Ok(c) if c.certified || c.objective < local.objective);
            if let (true, Some(r)) = (used, alt_report) {
                report = r;
            }
            fallback = Some(FallbackOutcome {
                plugin: name.clone(),
                used,
                certificate,
                seconds: t.elapsed().as_secs_f64(),
            });
        }
        out.certificates.push(OptimizationCertificate {
            optimization: out.optimizations.len(),
            nodes: graph.poses.len(),
            edges: graph.edges.len(),
            local,
            certify_seconds,
            fallback,
        });
    }
    let store = &mut stages.map_store;
    timed(&mut out.timings.map_store, || {
        guarded(label(StageKind::MapStore), || {
            store.apply_optimization(&report)
        })
    })?;
    out.optimizations.push(report);
    Ok(true)
}
