/*!
Scan matcher `"branch_and_bound"`: Cartographer 2D's fast correlative scan matcher
(`mapping/internal/2d/scan_matching/fast_correlative_scan_matcher_2d.cc`; Hess et al. 2016,
Sec. V) as a local matcher that any pipeline can use.

For each match the matcher builds a stack of precomputed max-grids from the map it is given
(`PrecomputationGrid2D`, `branch_and_bound_depth` levels) and runs the depth-first branch and
bound over rotations and offsets of the window around the guess (`linear_search_window`,
`angular_search_window`; angular step from the scan's extent as in every correlative search).
The match is the pose of the window with the highest score, the mean probability of the cells
the scan's points fall in (quantised to bytes as Cartographer's stack holds them), if it
exceeds `min_score`. When no pose does, the guess is returned with its own score: the match
is poor rather than failed, and fusion, the map store and the engine's low-match statistics
see it as such. `initial_score` is the guess' score on the same scale, `evaluations` the
candidates scored (on every level). The algorithm is [`slam_scanmatch::branch_and_bound`],
which the `submap_graph` store's loop closure runs too; it finds the same pose as scoring every
candidate of the window (its tests check that).

**How it differs from Cartographer's use.** Cartographer builds the stack once per finished
submap and keeps it (its cost is that of a few passes over the submap), and searches it for
loop closure: a node against a finished submap in a 7 m / 30° window with `min_score` 0.55
(the constraint builder's defaults, which this plugin takes), or a whole submap for global
localisation. Its local matching is the real-time correlative search and least squares
(`least_squares`). Here the map changes with every scan, so each match builds its own stack,
over only the cells the window can reach (the scan's rotated points swept over the window)
and with no more levels than the window uses; the answer is the same as on a stack of the
whole map. That cost, a few passes over the scan's extent plus the window, is what a match
pays beyond the search itself.

Two things follow from using it locally. There is no penalty for distance from the guess: a
wide window finds the best-scoring place within it, which is what recovers a guess that is far
off (an odometry catch-up, a kidnapped robot) and what can jump to an aliased place in a
repetitive building, so keep the window as small as the expected error allows. And the answer
lies on the search's lattice (whole cells from the guess, multiples of the angular step): chain
a refining matcher after it (`[scan_matcher] plugin = "chain"`, e.g. `branch_and_bound` then
`least_squares`; docs/architecture.md).

The scan's cloud is filtered as `least_squares` filters it, under the same keys and defaults
([`slam_scanmatch::filter::ScanCloud`]), so a chain of the two matches the same points.
Unobserved cells read as `unknown_probability` (Cartographer's `kMinProbability`, 0.1).
*/

use slam_core::capabilities::Capability;
use slam_core::grid::GridView;
use slam_core::stages::{CloudPoint, MatchContext, MatchResult, PreparedMap, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

use slam_scanmatch::branch_and_bound::{
    BnbOptions, PrecomputationStack, search_bnb, search_bnb_nearest,
};
use slam_scanmatch::filter::{AdaptiveVoxel, Point, ScanCloud, cloud_points};

slam_core::params! {
    /// Parameters of the `branch_and_bound` scan matcher: the window and acceptance of
    /// Cartographer's constraint builder, the cloud filters of its local trajectory builder.
    pub struct BranchAndBoundParams {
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
        /// Window half-width, metres. Default 7:
        /// `constraint_builder.fast_correlative_scan_matcher.linear_search_window`.
        linear_search_window: f64 = 7.0, range(0.0, 100.0);
        /// Window half-angle, radians. Default 30° (0.5236): `angular_search_window`.
        angular_search_window: f64 = std::f64::consts::FRAC_PI_6, range(0.0, 3.15);
        /// Precomputation levels (at most those the window uses are built). Default 7:
        /// `branch_and_bound_depth`.
        branch_and_bound_depth: u32 = 7, range(1, 16);
        /// A pose must score above this to be the match; otherwise the guess is returned.
        /// Default 0.55: `constraint_builder.min_score`.
        min_score: f64 = 0.55, range(0.1, 0.9);
        /// Probability read for unobserved cells. Default 0.1: Cartographer's `kMinProbability`.
        unknown_probability: f64 = 0.1, range(0.0, 1.0);
        /// Poses scoring within this of the best count as good as it, and the one nearest
        /// the guess wins (the guess itself if it is one of them); 0 is Cartographer's search
        /// as it is, ties going to the first pose in (rotation, x, y) order.
        score_tolerance: f64 = 0.02, range(0.0, 1.0);
    }
}

/// The `branch_and_bound` scan matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct BranchAndBoundMatcher {
    params: BranchAndBoundParams,
}

impl BranchAndBoundMatcher {
    pub fn new(params: BranchAndBoundParams) -> Result<Self> {
        if params.min_range >= params.max_range {
            return Err(SlamError::new(format!(
                "min_range {} must be below max_range {}",
                params.min_range, params.max_range
            )));
        }
        Ok(BranchAndBoundMatcher { params })
    }

    pub fn params(&self) -> &BranchAndBoundParams {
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

    pub fn options(&self) -> BnbOptions {
        let p = &self.params;
        BnbOptions {
            linear_search_window: p.linear_search_window,
            angular_search_window: p.angular_search_window,
            min_score: p.min_score,
        }
    }
}

impl BranchAndBoundMatcher {
    /// The stack that covers the whole map, as a loop closure prepares it once per map.
    fn full_stack(&self, map: &GridView<'_>) -> PrecomputationStack {
        let p = &self.params;
        PrecomputationStack::new(map, p.unknown_probability as f32, p.branch_and_bound_depth)
    }

    /// Matches `points` on `stack`, or on a stack built for this one search.
    fn match_points(
        &self,
        points: &[Point],
        map: &GridView<'_>,
        stack: Option<&PrecomputationStack>,
        guess: &Pose2,
    ) -> Result<MatchResult> {
        if !guess.is_finite() {
            return Err(SlamError::new(format!("guess is not finite: {guess:?}")));
        }
        let p = &self.params;
        let o = self.options();
        let own;
        let stack = match stack {
            Some(s) => s,
            None => {
                own = PrecomputationStack::for_search(
                    map,
                    p.unknown_probability as f32,
                    p.branch_and_bound_depth,
                    points,
                    guess,
                    &o,
                );
                &own
            }
        };
        let initial_score = stack.score(points, guess);
        let (found, evaluations) = match p.score_tolerance {
            0.0 => search_bnb(stack, points, guess, &o),
            t => search_bnb_nearest(stack, points, guess, &o, t),
        };
        // Nothing beat min_score, the guess included: its score is reported no higher than
        // min_score, so that a gate at min_score (a loop closure's) refuses it whatever the
        // rounding of the two sums.
        let (pose, score) = found.map_or((*guess, initial_score.min(p.min_score)), |m| {
            (m.pose, m.score)
        });
        Ok(MatchResult {
            pose,
            score,
            initial_score,
            log_likelihood: 0.0,
            evaluations: evaluations.min(u32::MAX as u64) as u32,
        })
    }
}

impl ScanMatcher for BranchAndBoundMatcher {
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.match_points(&self.points(scan), map, None, guess)
    }

    /// The stack of the whole map, `branch_and_bound_depth` levels: what Cartographer builds
    /// once per finished submap.
    fn prepare(&self, map: &GridView<'_>) -> Result<Option<PreparedMap>> {
        let stack = self.full_stack(map);
        let bytes = stack.bytes();
        Ok(Some(PreparedMap::new(stack, bytes)))
    }

    /// The cloud as given (no filter), on the prepared stack or, unprepared, on a stack built
    /// for this search: the same pose and score either way.
    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        prepared: Option<&PreparedMap>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let stack = match prepared {
            None => None,
            Some(p) => Some(p.downcast_ref::<PrecomputationStack>().ok_or_else(|| {
                SlamError::new("the prepared map is not a branch_and_bound precomputation stack")
            })?),
        };
        self.match_points(&cloud_points(cloud), map, stack, guess)
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<BranchAndBoundParams>(
        StageKind::ScanMatcher,
        "branch_and_bound",
        env!("CARGO_PKG_VERSION"),
        "Cartographer's fast correlative scan matcher (multi-resolution branch and bound over a wide window, its loop-closure search) as a local matcher; the guess when nothing beats min_score",
        |p, _seed| Ok(Stage::ScanMatcher(Box::new(BranchAndBoundMatcher::new(p)?))),
    )
    .with_capabilities(&[(Capability::ReportsLikelihood, false)])]
}

#[cfg(test)]
mod tests;
