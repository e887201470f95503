/*!
Scan matcher `"least_squares"`: Cartographer 2D's local scan matching
(`mapping/internal/2d/local_trajectory_builder_2d.cc`, `ScanMatch`).

1. The scan's returns within [`min_range`, `max_range`] are voxel-filtered (`voxel_filter_size`,
   2.5 cm) and then adaptively voxel-filtered (`adaptive_voxel_filter`: 0.5 m, 200 points, 50 m),
   as `AddAccumulatedRangeData` prepares the cloud for matching ([`slam_scanmatch::filter`]).
2. Optionally (`use_online_correlative_scan_matching`) the real-time correlative matcher
   searches a 0.1 m / 20° window around the guess ([`slam_scanmatch::correlative`],
   `real_time_correlative_scan_matcher_2d.cc`).
3. The least-squares matcher refines the pose on the bicubic-smoothed grid with the
   occupied-space, translation-delta (towards the guess: the tracker's prediction, also when
   it runs after another matcher in a chain, `ScanMatcher::match_scan_from`) and
   rotation-delta residuals
   (`ceres_scan_matcher_2d.cc`; 1 / 10 / 40, 20 iterations), solved by Levenberg–Marquardt
   with analytic Jacobians ([`slam_scanmatch::solver`]).

Unobserved cells (still at the cell model's layer default) read as `unknown_probability`
(Cartographer's `kMinProbability`, 0.1), so the matchers work on any cell model's layer 0.
The algorithms are the library `slam-scanmatch`, which the submap store's loop closure shares;
this crate is the plugin: its parameters, the filtered cloud and the order of the steps.
*/

use slam_core::capabilities::Capability;
use slam_core::grid::GridView;
use slam_core::stages::{CloudPoint, MatchContext, MatchResult, PreparedMap, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

use slam_scanmatch::correlative::{CorrelativeOptions, correlative_search};
use slam_scanmatch::filter::{AdaptiveVoxel, Point, ScanCloud, cloud_points};
use slam_scanmatch::solver::{LsOptions, LsWeights, match_least_squares, mean_probability};

slam_core::params! {
    /// Parameters of the `least_squares` scan matcher (Cartographer 2D defaults).
    pub struct LeastSquaresParams {
        /// Returns closer than this are not matched, metres. Default 0: `min_range`.
        min_range: f64 = 0.0, range(0.0, 100.0);
        /// Returns farther than this are not matched, metres. Default 30: `max_range`.
        max_range: f64 = 30.0, range(0.1, 1000.0);
        /// Voxel edge of the first filter, metres. Default 0.025: `voxel_filter_size`.
        voxel_filter_size: f64 = 0.025, range(0.0, 1.0);
        /// Adaptive voxel filter: largest edge, metres. Default 0.5:
        /// `adaptive_voxel_filter.max_length`.
        adaptive_max_length: f64 = 0.5, range(0.0, 10.0);
        /// Adaptive voxel filter: points to keep at least. Default 200: `min_num_points`.
        adaptive_min_num_points: u32 = 200, range(1, 100000);
        /// Adaptive voxel filter: points farther are dropped, metres. Default 50: `max_range`.
        adaptive_max_range: f64 = 50.0, range(0.1, 1000.0);
        /// Run the real-time correlative search before least squares. Default false:
        /// `use_online_correlative_scan_matching`.
        use_online_correlative_scan_matching: bool = false;
        /// Correlative window half-width, metres. Default 0.1: `linear_search_window`.
        linear_search_window: f64 = 0.1, range(0.0, 5.0);
        /// Correlative window half-angle, radians. Default 20° (0.349): `angular_search_window`.
        angular_search_window: f64 = 0.349_065_850_398_865_9, range(0.0, 3.15);
        /// Correlative penalty weight of translation. Default 0.1: `translation_delta_cost_weight`.
        translation_delta_cost_weight: f64 = 0.1, range(0.0, 1e6);
        /// Correlative penalty weight of rotation. Default 0.1: `rotation_delta_cost_weight`.
        rotation_delta_cost_weight: f64 = 0.1, range(0.0, 1e6);
        /// Weight of the occupied-space residuals. Default 1: `occupied_space_weight`.
        occupied_space_weight: f64 = 1.0, range(0.0, 1e6);
        /// Weight of the translation-delta residual. Default 10: `translation_weight`.
        translation_weight: f64 = 10.0, range(0.0, 1e6);
        /// Weight of the rotation-delta residual. Default 40: `rotation_weight`.
        rotation_weight: f64 = 40.0, range(0.0, 1e6);
        /// Solver iterations at most. Default 20: `ceres_solver_options.max_num_iterations`.
        max_iterations: u32 = 20, range(1, 1000);
        /// Probability read for unobserved cells. Default 0.1: Cartographer's `kMinProbability`.
        unknown_probability: f64 = 0.1, range(0.0, 1.0);
    }
}

/// The `least_squares` scan matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct LeastSquaresMatcher {
    params: LeastSquaresParams,
}

impl LeastSquaresMatcher {
    pub fn new(params: LeastSquaresParams) -> Result<Self> {
        if params.min_range >= params.max_range {
            return Err(SlamError::new(format!(
                "min_range {} must be below max_range {}",
                params.min_range, params.max_range
            )));
        }
        Ok(LeastSquaresMatcher { params })
    }

    pub fn params(&self) -> &LeastSquaresParams {
        &self.params
    }

    /// The filtered cloud the matcher uses, in the base frame.
    pub fn points(&self, scan: &ScanView<'_>) -> Vec<Point> {
        let p = &self.params;
        ScanCloud {
            min_range: p.min_range,
            max_range: p.max_range,
            voxel_filter_size: p.voxel_filter_size,
            adaptive: AdaptiveVoxel {
                max_length: p.adaptive_max_length,
                min_num_points: p.adaptive_min_num_points as usize,
                max_range: p.adaptive_max_range,
            },
        }
        .points(scan)
    }

    pub fn ls_options(&self) -> LsOptions {
        let p = &self.params;
        LsOptions {
            weights: LsWeights {
                occupied_space: p.occupied_space_weight,
                translation: p.translation_weight,
                rotation: p.rotation_weight,
            },
            max_iterations: p.max_iterations,
            unknown_probability: p.unknown_probability as f32,
        }
    }
}

impl LeastSquaresMatcher {
    /// The match from `guess` with the translation residual towards `prediction`'s
    /// translation (Cartographer's `target_translation`); both are the guess when the
    /// matcher runs alone.
    fn solve(
        &self,
        points: &[Point],
        map: &GridView<'_>,
        prediction: &Pose2,
        guess: &Pose2,
    ) -> Result<MatchResult> {
        for (what, pose) in [("guess", guess), ("prediction", prediction)] {
            if !pose.is_finite() {
                return Err(SlamError::new(format!("{what} is not finite: {pose:?}")));
            }
        }
        let p = &self.params;
        let unknown = p.unknown_probability as f32;
        let initial_score = mean_probability(points, map, unknown, guess);
        if points.is_empty() {
            return Ok(MatchResult {
                pose: *guess,
                score: initial_score,
                initial_score,
                log_likelihood: 0.0,
                evaluations: 0,
            });
        }
        let mut start = *guess;
        let mut evaluations = 0;
        if p.use_online_correlative_scan_matching {
            let (pose, _, n) = correlative_search(
                points,
                map,
                guess,
                &CorrelativeOptions {
                    linear_search_window: p.linear_search_window,
                    angular_search_window: p.angular_search_window,
                    translation_delta_cost_weight: p.translation_delta_cost_weight,
                    rotation_delta_cost_weight: p.rotation_delta_cost_weight,
                    unknown_probability: unknown,
                },
            );
            start = pose;
            evaluations += n;
        }
        let target = (prediction.x, prediction.y);
        let r = match_least_squares(points, map, target, &start, &self.ls_options());
        Ok(MatchResult {
            pose: r.pose,
            score: mean_probability(points, map, unknown, &r.pose),
            initial_score,
            log_likelihood: 0.0,
            evaluations: evaluations + r.iterations,
        })
    }
}

impl ScanMatcher for LeastSquaresMatcher {
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.solve(&self.points(scan), map, guess, guess)
    }

    /// The cloud as given (no filter), anchored at `guess`: a loop closure's refinement, held
    /// towards the search's pose as Cartographer's constraint builder holds it.
    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        _prepared: Option<&PreparedMap>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.solve(&cloud_points(cloud), map, guess, guess)
    }

    /// In a chain: the search starts where the step before ended, the translation residual
    /// still pulls towards the prediction, as `use_online_correlative_scan_matching` has it
    /// (so `correlative` then `least_squares` is `least_squares` with the online search).
    fn match_scan_from(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        prediction: &Pose2,
        start: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.solve(&self.points(scan), map, prediction, start)
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<LeastSquaresParams>(
        StageKind::ScanMatcher,
        "least_squares",
        env!("CARGO_PKG_VERSION"),
        "Cartographer 2D local matching: adaptive voxel filter, optional real-time correlative search, least squares on the bicubic grid",
        |p, _seed| Ok(Stage::ScanMatcher(Box::new(LeastSquaresMatcher::new(p)?))),
    )
    .with_capabilities(&[(Capability::ReportsLikelihood, false)])]
}

#[cfg(test)]
mod tests;
