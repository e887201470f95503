//! The relations metric of Kümmerle et al. 2009, in both published implementations
//! (definitions in `shared/reference/metrics.md` §2).
//!
//! For a relation (t1, t2, δ*) and estimated poses p1 ≈ x(t1), p2 ≈ x(t2), with the estimate's
//! relative motion δ = p1⁻¹·p2 (taken as written, also when t1 > t2):
//!
//! - [`RelationsVariant::Freiburg`] (the benchmark's `metricEvaluator`): p1, p2 are the
//!   trajectory poses nearest in time (linear search, first minimum; no interpolation),
//!   accepted when |Δt| ≤ `max_time_diff` (0.1 s). Error = component-wise difference
//!   δ − δ*, angle wrapped to (−π, π]: translational √(dx² + dy²), rotational |dψ|.
//! - [`RelationsVariant::Cartographer`] (`compute_relations_metrics`): p1, p2 are interpolated
//!   at t1, t2 (linear in position, shorter arc in heading). Error pose
//!   E = δ·δ*⁻¹: translational ‖t(E)‖, rotational |angle(E)|.
//!
//! Aggregation (both): every relation weighs the same; abs and squared translational (m, m²)
//! and rotational (deg, deg²) errors, each as mean ± sample std (n − 1), min, max.
//!
//! With a `sensor_offset` o (the laser's mounting on the robot), p1 and p2 are first moved
//! to the laser, p·o: the relations are motions of the laser, trajectories of the base.
//!
//! Endpoints without a pose "near" them are *unmatched*: for Freiburg, no pose within
//! `max_time_diff`; for Cartographer, a stamp more than `max_time_diff` outside the
//! trajectory's time span (inside it the tool interpolates across any gap). Both tools use
//! such endpoints anyway (nearest pose / clamping to the end pose, with a warning); here they
//! are skipped by default ([`UnmatchedPolicy`]) so that N counts only real matches, and
//! always counted.
//!
//! A pose within `snap_tolerance` (1e-5 s) of a stamp is taken as that scan's pose by the
//! Cartographer variant instead of being interpolated, because some relations files print
//! stamps with only 5 decimals (metrics.md §2.4).

use std::fmt;

use serde::{Deserialize, Serialize};
use slam_core::{Pose2, StampedPose, normalize_angle};

use crate::relations::Relation;
use crate::stats::{SampleStats, fmt_num};

/// Which reference implementation of the relations metric to follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RelationsVariant {
    /// Freiburg `metricEvaluator`: nearest pose, component-wise difference.
    Freiburg,
    /// Cartographer `compute_relations_metrics`: interpolated poses, composed error.
    Cartographer,
}

impl RelationsVariant {
    fn describe(&self) -> &'static str {
        match self {
            RelationsVariant::Freiburg => {
                "Freiburg metricEvaluator: nearest pose, component-wise difference"
            }
            RelationsVariant::Cartographer => {
                "Cartographer compute_relations_metrics: interpolated poses, E = (p1^-1 p2) d*^-1"
            }
        }
    }
}

/// What to do with a relation that has an unmatched endpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnmatchedPolicy {
    /// Leave it out of the statistics (it is still counted in `n_unmatched`).
    #[default]
    Skip,
    /// Use it with the nearest (Freiburg) or clamped (Cartographer) pose, as both reference
    /// tools do.
    UseNearest,
}

/// Relations-metric settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RelationsOptions {
    /// Seconds; metricEvaluator's `g_MaxTimeRelationToSlam` = 0.1.
    pub max_time_diff: f64,
    /// Seconds; Cartographer variant only (see the module doc). Default 1e-5.
    pub snap_tolerance: f64,
    pub unmatched: UnmatchedPolicy,
    /// The frame the relations are motions of, relative to the trajectory's frame: each
    /// looked-up pose p is evaluated as p·`sensor_offset`. The benchmark's relations are
    /// motions of the laser (its logs' laser poses), trajectories are of the robot base, so
    /// this is the log's laser mounting offset. Identity by default.
    #[serde(default)]
    pub sensor_offset: Pose2,
}

impl Default for RelationsOptions {
    fn default() -> Self {
        RelationsOptions {
            max_time_diff: 0.1,
            snap_tolerance: 1e-5,
            unmatched: UnmatchedPolicy::Skip,
            sensor_offset: Pose2::default(),
        }
    }
}

/// The error of one relation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RelationError {
    pub t1: f64,
    pub t2: f64,
    /// The estimate's motion p1⁻¹·p2 (NaN when the trajectory is empty).
    pub estimated: Pose2,
    /// Metres.
    pub translational: f64,
    /// |angle|, radians, in [0, π].
    pub rotational: f64,
    /// Both endpoints had a pose near them (or were corrected by odometry).
    pub matched: bool,
    /// An endpoint was moved along odometry (Freiburg with an odometry log).
    pub odometry_corrected: bool,
}

/// Aggregated relations metric.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RelationsReport {
    pub variant: RelationsVariant,
    pub options: RelationsOptions,
    /// Relations given.
    pub n_relations: usize,
    /// Relations in the statistics (= the `n` of each statistic).
    pub n_used: usize,
    /// Relations with at least one endpoint without a pose near it.
    pub n_unmatched: usize,
    /// Relations with an endpoint corrected along odometry (Freiburg, odometry given).
    pub n_odometry_corrected: usize,
    /// ‖·‖, metres.
    pub translation_abs: SampleStats,
    /// ‖·‖², m².
    pub translation_sq: SampleStats,
    /// |·|, degrees.
    pub rotation_abs: SampleStats,
    /// |·|², deg².
    pub rotation_sq: SampleStats,
}

/// Trajectory poses sorted by stamp (stable, so equal stamps keep their input order, which
/// reproduces the tool's "first minimum" on a time-ordered log). Non-finite stamps are dropped.
struct Timeline {
    stamps: Vec<f64>,
    poses: Vec<Pose2>,
}

impl Timeline {
    fn new(traj: &[StampedPose]) -> Self {
        let mut v: Vec<&StampedPose> = traj.iter().filter(|p| p.stamp.is_finite()).collect();
        v.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        Timeline {
            stamps: v.iter().map(|p| p.stamp).collect(),
            poses: v.iter().map(|p| p.pose).collect(),
        }
    }

    /// Index of the pose nearest in time, earlier one on a tie; None when empty.
    fn nearest(&self, t: f64) -> Option<usize> {
        if self.stamps.is_empty() {
            return None;
        }
        // First index with stamp ≥ t; the nearest is it or the last one before it. Among
        // equal stamps the first is taken, as the tool's strict `<` linear search does.
        let k = self.stamps.partition_point(|&s| s < t);
        let before = k
            .checked_sub(1)
            .map(|i| self.stamps.partition_point(|&s| s < self.stamps[i]));
        Some(match (before, (k < self.stamps.len()).then_some(k)) {
            (Some(a), Some(b)) => {
                if self.stamps[b] - t < t - self.stamps[a] {
                    b
                } else {
                    a
                }
            }
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => unreachable!(),
        })
    }

    /// Freiburg lookup: (pose, matched, odometry-corrected).
    fn freiburg(
        &self,
        t: f64,
        opts: &RelationsOptions,
        odometry: Option<&Timeline>,
    ) -> Option<(Pose2, bool, bool)> {
        let i = self.nearest(t)?;
        let pose = self.poses[i];
        if (self.stamps[i] - t).abs() <= opts.max_time_diff {
            return Some((pose, true, false));
        }
        // metricEvaluator with `-o`: slam(t_s) · odo(t_s)⁻¹ · odo(t), nearest odometry samples.
        if let Some(odo) = odometry
            && let (Some(a), Some(b)) = (odo.nearest(self.stamps[i]), odo.nearest(t))
        {
            let corrected = pose.compose(&odo.poses[a].between(&odo.poses[b]));
            return Some((corrected, true, true));
        }
        Some((pose, false, false))
    }

    /// Cartographer lookup: (pose, matched).
    fn cartographer(&self, t: f64, opts: &RelationsOptions) -> Option<(Pose2, bool)> {
        let i = self.nearest(t)?;
        if (self.stamps[i] - t).abs() <= opts.snap_tolerance {
            return Some((self.poses[i], true));
        }
        let (first, last) = (self.stamps[0], *self.stamps.last().unwrap());
        if t <= first {
            return Some((self.poses[0], first - t <= opts.max_time_diff));
        }
        if t >= last {
            return Some((*self.poses.last().unwrap(), t - last <= opts.max_time_diff));
        }
        // first < t < last: bracket it with a strictly later pose.
        let k = self.stamps.partition_point(|&s| s <= t);
        let (ta, tb) = (self.stamps[k - 1], self.stamps[k]);
        let u = (t - ta) / (tb - ta);
        Some((self.poses[k - 1].interpolate(&self.poses[k], u), true))
    }
}

/// Per-relation errors (every relation, matched or not).
pub fn relation_errors(
    traj: &[StampedPose],
    rels: &[Relation],
    variant: RelationsVariant,
    opts: &RelationsOptions,
) -> Vec<RelationError> {
    errors_impl(traj, None, rels, variant, opts)
}

fn errors_impl(
    traj: &[StampedPose],
    odometry: Option<&[StampedPose]>,
    rels: &[Relation],
    variant: RelationsVariant,
    opts: &RelationsOptions,
) -> Vec<RelationError> {
    let timeline = Timeline::new(traj);
    let odo = odometry.map(Timeline::new);
    rels.iter()
        .map(|r| {
            let lookup = |t: f64| match variant {
                RelationsVariant::Freiburg => timeline.freiburg(t, opts, odo.as_ref()),
                RelationsVariant::Cartographer => {
                    timeline.cartographer(t, opts).map(|(p, m)| (p, m, false))
                }
            };
            let (Some((p1, m1, c1)), Some((p2, m2, c2))) = (lookup(r.t1), lookup(r.t2)) else {
                let nan = f64::NAN;
                return RelationError {
                    t1: r.t1,
                    t2: r.t2,
                    estimated: Pose2::new(nan, nan, nan),
                    translational: nan,
                    rotational: nan,
                    matched: false,
                    odometry_corrected: false,
                };
            };
            let estimated = p1
                .compose(&opts.sensor_offset)
                .between(&p2.compose(&opts.sensor_offset));
            let (translational, rotational) = match variant {
                RelationsVariant::Freiburg => {
                    // getAngles() yields yaw = atan2(m10, m00), i.e. wrapped, for both
                    // matrices; the difference is wrapped again.
                    let dx = estimated.x - r.motion.x;
                    let dy = estimated.y - r.motion.y;
                    let dpsi = normalize_angle(
                        normalize_angle(estimated.theta) - normalize_angle(r.motion.theta),
                    );
                    (dx.hypot(dy), dpsi.abs())
                }
                RelationsVariant::Cartographer => {
                    let e = estimated.compose(&r.motion.inverse());
                    (e.norm(), normalize_angle(e.theta).abs())
                }
            };
            RelationError {
                t1: r.t1,
                t2: r.t2,
                estimated,
                translational,
                rotational,
                matched: m1 && m2,
                odometry_corrected: c1 || c2,
            }
        })
        .collect()
}

/// Evaluates a trajectory against relations.
pub fn evaluate_relations(
    traj: &[StampedPose],
    rels: &[Relation],
    variant: RelationsVariant,
    opts: &RelationsOptions,
) -> RelationsReport {
    aggregate(&errors_impl(traj, None, rels, variant, opts), variant, opts)
}

/// Freiburg variant with metricEvaluator's `-o` odometry log: an endpoint farther than
/// `max_time_diff` from every trajectory pose is moved from the nearest trajectory pose along
/// the odometry, slam(t_s)·(odo(t_s)⁻¹·odo(t)), using the odometry samples nearest t_s and t.
pub fn evaluate_relations_with_odometry(
    traj: &[StampedPose],
    odometry: &[StampedPose],
    rels: &[Relation],
    opts: &RelationsOptions,
) -> RelationsReport {
    let variant = RelationsVariant::Freiburg;
    aggregate(
        &errors_impl(traj, Some(odometry), rels, variant, opts),
        variant,
        opts,
    )
}

/// Aggregates per-relation errors into a report, applying the unmatched policy.
pub fn aggregate(
    errors: &[RelationError],
    variant: RelationsVariant,
    opts: &RelationsOptions,
) -> RelationsReport {
    let used: Vec<&RelationError> = errors
        .iter()
        .filter(|e| {
            e.translational.is_finite()
                && (e.matched || opts.unmatched == UnmatchedPolicy::UseNearest)
        })
        .collect();
    let t: Vec<f64> = used.iter().map(|e| e.translational).collect();
    let r: Vec<f64> = used.iter().map(|e| e.rotational.to_degrees()).collect();
    let sq = |v: &[f64]| v.iter().map(|x| x * x).collect::<Vec<f64>>();
    RelationsReport {
        variant,
        options: *opts,
        n_relations: errors.len(),
        n_used: used.len(),
        n_unmatched: errors.iter().filter(|e| !e.matched).count(),
        n_odometry_corrected: errors.iter().filter(|e| e.odometry_corrected).count(),
        translation_abs: SampleStats::from_values(&t),
        translation_sq: SampleStats::from_values(&sq(&t)),
        rotation_abs: SampleStats::from_values(&r),
        rotation_sq: SampleStats::from_values(&sq(&r)),
    }
}

impl fmt::Display for RelationsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Relations metric ({})", self.variant.describe())?;
        writeln!(
            f,
            "relations {}, used {}, unmatched {} (max |dt| {} s, {}){}",
            self.n_relations,
            self.n_used,
            self.n_unmatched,
            self.options.max_time_diff,
            match self.options.unmatched {
                UnmatchedPolicy::Skip => "unmatched skipped",
                UnmatchedPolicy::UseNearest => "unmatched used with nearest pose",
            },
            if self.n_odometry_corrected > 0 {
                format!(", odometry-corrected {}", self.n_odometry_corrected)
            } else {
                String::new()
            }
        )?;
        let o = self.options.sensor_offset;
        if o != Pose2::default() {
            writeln!(
                f,
                "poses moved to the laser: p * ({}, {}, {} rad)",
                o.x, o.y, o.theta
            )?;
        }
        writeln!(
            f,
            "{:<26}{:>14}{:>14}{:>14}{:>14}",
            "", "mean", "std", "min", "max"
        )?;
        for (label, s) in [
            ("abs. translational (m)", &self.translation_abs),
            ("sq. translational (m^2)", &self.translation_sq),
            ("abs. rotational (deg)", &self.rotation_abs),
            ("sq. rotational (deg^2)", &self.rotation_sq),
        ] {
            writeln!(
                f,
                "{:<26}{:>14}{:>14}{:>14}{:>14}",
                label,
                fmt_num(s.mean, 5),
                fmt_num(s.std, 5),
                fmt_num(s.min, 5),
                fmt_num(s.max, 5)
            )?;
        }
        Ok(())
    }
}
