/*!
Scan matcher `"correlative"`: real-time correlative scan matching (Olson 2009, "Real-time
correlative scan matching") as Cartographer 2D runs it in its local trajectory builder
(`mapping/internal/2d/scan_matching/real_time_correlative_scan_matcher_2d.cc`), on its own.

Every pose of a window around the guess is scored: x and y offsets in whole cells up to
`linear_search_window`, rotations in steps of the angle that moves the scan's farthest point by
about one cell up to `angular_search_window` (Cartographer's `SearchParameters`). A candidate's
score is the mean probability of the grid cells its points fall in, multiplied by
`exp(−(w_t·|Δt| + w_r·|Δθ|)²)`, the penalty for its distance from the guess
(`translation_delta_cost_weight`, `rotation_delta_cost_weight`). The best candidate is the
match; its penalised score is the match's score, and `initial_score` is the mean probability
at the guess (which the guess' own candidate scores, unpenalised).

It is the search `least_squares` runs first when `use_online_correlative_scan_matching = true`,
the same code ([`slam_scanmatch::correlative`]) on the same points: this plugin takes the
cloud filters of `least_squares` under the same keys with the same defaults
([`slam_scanmatch::filter::ScanCloud`]). So the chain `correlative` then `least_squares`
(`[scan_matcher] plugin = "chain"`, docs/architecture.md) is `least_squares` with the online
search, bit for bit, and the search can be chained before any other matcher, or used alone.

The answer lies on the search's lattice: within half a cell and half an angular step of the
best pose of the window. The window is small by default (0.1 m, 20°) because the search is
exhaustive: its cost grows with the square of the linear window; for wide windows use
`branch_and_bound`, which finds the same kind of optimum without scoring every candidate.
Unobserved cells read as `unknown_probability` (Cartographer's `kMinProbability`, 0.1).
*/

use slam_core::capabilities::Capability;
use slam_core::grid::GridView;
use slam_core::stages::{CloudPoint, MatchContext, MatchResult, PreparedMap, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

use slam_scanmatch::correlative::{
    CorrelativeOptions, correlative_search, correlative_search_near,
};
use slam_scanmatch::filter::{AdaptiveVoxel, Point, ScanCloud, cloud_points};
use slam_scanmatch::solver::mean_probability;

slam_core::params! {
    /// Parameters of the `correlative` scan matcher (Cartographer 2D defaults, the keys of
    /// `least_squares`).
    pub struct CorrelativeParams {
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
        /// Window half-width, metres. Default 0.1: `real_time_correlative_scan_matcher.linear_search_window`.
        linear_search_window: f64 = 0.1, range(0.0, 5.0);
        /// Window half-angle, radians. Default 20° (0.349): `angular_search_window`.
        angular_search_window: f64 = 0.349_065_850_398_865_9, range(0.0, 3.15);
        /// Penalty weight of translation. Default 0.1: `translation_delta_cost_weight`.
        translation_delta_cost_weight: f64 = 0.1, range(0.0, 1e6);
        /// Penalty weight of rotation. Default 0.1: `rotation_delta_cost_weight`.
        rotation_delta_cost_weight: f64 = 0.1, range(0.0, 1e6);
        /// Probability read for unobserved cells. Default 0.1: Cartographer's `kMinProbability`.
        unknown_probability: f64 = 0.1, range(0.0, 1.0);
        /// Candidates scoring within this of the best count as good as it, and the one
        /// nearest the guess wins (the guess itself if it is one of them); 0 is Cartographer's
        /// search as it is, ties going to the first candidate.
        score_tolerance: f64 = 0.05, range(0.0, 1.0);
    }
}

/// The `correlative` scan matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct CorrelativeMatcher {
    params: CorrelativeParams,
}

impl CorrelativeMatcher {
    pub fn new(params: CorrelativeParams) -> Result<Self> {
        if params.min_range >= params.max_range {
            return Err(SlamError::new(format!(
                "min_range {} must be below max_range {}",
                params.min_range, params.max_range
            )));
        }
        Ok(CorrelativeMatcher { params })
    }

    pub fn params(&self) -> &CorrelativeParams {
        &self.params
    }

    /// The filtered cloud the matcher scores, in the base frame (as `least_squares`').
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

    pub fn options(&self) -> CorrelativeOptions {
        let p = &self.params;
        CorrelativeOptions {
            linear_search_window: p.linear_search_window,
            angular_search_window: p.angular_search_window,
            translation_delta_cost_weight: p.translation_delta_cost_weight,
            rotation_delta_cost_weight: p.rotation_delta_cost_weight,
            unknown_probability: p.unknown_probability as f32,
        }
    }
}

impl ScanMatcher for CorrelativeMatcher {
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.match_points(&self.points(scan), map, guess)
    }

    /// The cloud as given (no filter); the search reads the grid (it prepares nothing).
    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        _prepared: Option<&PreparedMap>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.match_points(&cloud_points(cloud), map, guess)
    }
}

impl CorrelativeMatcher {
    fn match_points(
        &self,
        points: &[Point],
        map: &GridView<'_>,
        guess: &Pose2,
    ) -> Result<MatchResult> {
        if !guess.is_finite() {
            return Err(SlamError::new(format!("guess is not finite: {guess:?}")));
        }
        let unknown = self.params.unknown_probability as f32;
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
        let o = self.options();
        let (pose, score, evaluations) = match self.params.score_tolerance {
            0.0 => correlative_search(points, map, guess, &o),
            t => correlative_search_near(points, map, guess, &o, t),
        };
        Ok(MatchResult {
            pose,
            score,
            initial_score,
            log_likelihood: 0.0,
            evaluations,
        })
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<CorrelativeParams>(
        StageKind::ScanMatcher,
        "correlative",
        env!("CARGO_PKG_VERSION"),
        "Real-time correlative scan matching (Olson 2009; Cartographer's real-time correlative matcher): exhaustive window search, mean probability with a distance penalty",
        |p, _seed| Ok(Stage::ScanMatcher(Box::new(CorrelativeMatcher::new(p)?))),
    )
    .with_capabilities(&[(Capability::ReportsLikelihood, false)])]
}

#[cfg(test)]
mod tests;
