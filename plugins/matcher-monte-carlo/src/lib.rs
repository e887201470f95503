/*!
Scan matcher plugin `"monte_carlo"`: tinySLAM's Monte-Carlo (random-mutation hill-climbing)
search.

**Score.** tinySLAM's `ts_distance_scan_to_map` (openslam_tinyslam `CoreSLAM.c`; BreezySLAM
`distance_scan_to_map`) sums the map value at the cell of every obstacle end point and scales
by the point count; lower is better, 0 = obstacle. Here layer 0 is the occupancy probability
`p = 1 − value / 65500`, so the same quantity, turned round, is the **mean occupancy at the hit
end points** (each rounded to its cell); higher is better, in [0, 1]. No-return beams are
ignored, as tinySLAM skips `TS_NO_OBSTACLE` points.

**Search** (`variant = "tinyslam"`: `ts_monte_carlo_search` in `CoreSLAM_random.c`, BreezySLAM
`rmhc_position_search`). Candidates are drawn around a *centre*, initially the guess:
x, y ~ N(centre, σ_xy), θ ~ N(centre, σ_θ), in the world frame. A candidate better than the best
so far becomes the best; otherwise the failure counter grows. Whenever the counter exceeds
`max_failures / 3` (integer division) and the best improved since the centre was last set, the
centre moves to the best, both σ halve and the counter restarts. The search ends when the
counter reaches `max_failures`.

`variant = "slam_constructor"` follows slam-constructor's `GaussianPoseEnumerator` with
`PoseEnumerationScanMatcher` (`src/core/scan_matchers/monte_carlo_scan_matcher.h`,
`pose_enumeration_scan_matcher.h`), the matcher
of the improved tinySLAM: candidates are drawn around the best pose itself; an improvement after
more than `max_failures / 3` failures halves both σ and restarts the counter; the search ends at
`max_failures` failures or `max_attempts` candidates.

Every draw comes from `rng::stream(seed, [step, hypothesis])`, so a match is a pure function of
its inputs.
*/

use slam_core::capabilities::Capability;
use slam_core::grid::GridView;
use slam_core::rng;
use slam_core::stages::{MatchContext, MatchResult, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory, normalize_angle};

slam_core::params! {
    /// Parameters of the `monte_carlo` scan matcher.
    pub struct MonteCarloParams {
        /// Initial standard deviation of the x and y perturbations, metres. Default 0.1:
        /// tinySLAM's test programs (`ts_state_init(…, 100 mm, …)`) and BreezySLAM's
        /// `RMHC_SLAM(sigma_xy_mm = 100)`. slam-constructor's tiny preset uses 0.2.
        sigma_xy: f64 = 0.1, range(0.0, 10.0);
        /// Initial standard deviation of the heading perturbation, radians. Default 20° =
        /// 0.349 rad: tinySLAM's tests and BreezySLAM's `sigma_theta_degrees = 20`.
        /// slam-constructor's tiny preset uses 0.1 rad.
        sigma_theta: f64 = 20.0f64.to_radians(), range(0.0, 3.2);
        /// Failed candidates that end the search (σ halve after more than a third of them).
        /// Default 1000: tinySLAM's `ts_monte_carlo_search(…, stop = 1000, …)` call and
        /// BreezySLAM's `max_search_iter = 1000`. slam-constructor's tiny preset uses 20
        /// (`slam/scmtch/MC/dispersion/failed_attempts_limit`).
        max_failures: u32 = 1000, range(0, 1_000_000);
        /// Candidates after which the search ends, improving or not; 0 = no limit. Default 0:
        /// tinySLAM and BreezySLAM have no such limit; slam-constructor's tiny preset uses 100
        /// (`slam/scmtch/MC/attempts_limit`).
        max_attempts: u32 = 0, range(0, 10_000_000);
        /// Hits farther than this are left out of the score, metres; 0 = no limit. Default 0:
        /// tinySLAM scores every obstacle point (slam-constructor's `sp_max_usable_range` is
        /// unlimited by default too).
        max_range: f64 = 0.0, range(0.0, 1000.0);
        /// Hits at or closer than this are left out of the score, metres. Default 0.3:
        /// tinySLAM's `ts_build_scan` keeps only points beyond hole_width/2 = 300 mm (BreezySLAM
        /// `scan_update` likewise); slam-constructor keeps all (set 0).
        min_range: f64 = 0.3, range(0.0, 1000.0);
        /// Search rule: "tinyslam" (`ts_monte_carlo_search` / `rmhc_position_search`) or
        /// "slam_constructor" (`GaussianPoseEnumerator`). Default "tinyslam".
        variant: String = "tinyslam".to_string(), one_of("tinyslam", "slam_constructor");
        /// How the map is read at a hit point: "nearest" (the value of the point's cell) or
        /// "bilinear" (interpolated between the four surrounding cell centres). Default
        /// "nearest": tinySLAM and slam-constructor read the cell.
        interpolation: String = "nearest".to_string(), one_of("nearest", "bilinear");
    }
}

/// Which search rule a matcher follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    TinySlam,
    SlamConstructor,
}

/// The `monte_carlo` scan matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct MonteCarloMatcher {
    params: MonteCarloParams,
    variant: Variant,
    bilinear: bool,
    seed: u64,
}

/// Mean occupancy of `map` at the cells of `points` (base-frame end points) seen from `pose`.
pub fn mean_occupancy(points: &[(f64, f64)], map: &GridView<'_>, pose: &Pose2) -> f64 {
    mean_occupancy_with(points, map, pose, false)
}

/// Mean occupancy of `map` at `points` seen from `pose`, each read from its cell or, with
/// `bilinear`, interpolated between cell centres.
pub fn mean_occupancy_with(
    points: &[(f64, f64)],
    map: &GridView<'_>,
    pose: &Pose2,
    bilinear: bool,
) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let read = |x: f64, y: f64| {
        if bilinear {
            map.occupancy_bilinear(x, y)
        } else {
            let (ix, iy) = map.world_to_cell(x, y);
            map.occupancy(ix, iy) as f64
        }
    };
    let (s, c) = pose.theta.sin_cos();
    let sum: f64 = points
        .iter()
        .map(|&(px, py)| read(pose.x + c * px - s * py, pose.y + s * px + c * py))
        .sum();
    sum / points.len() as f64
}

impl MonteCarloMatcher {
    pub fn new(params: MonteCarloParams, seed: u64) -> Result<Self> {
        let variant = match params.variant.as_str() {
            "tinyslam" => Variant::TinySlam,
            "slam_constructor" => Variant::SlamConstructor,
            v => return Err(SlamError::new(format!("unknown monte_carlo variant {v:?}"))),
        };
        let bilinear = params.interpolation == "bilinear";
        Ok(MonteCarloMatcher {
            params,
            variant,
            bilinear,
            seed,
        })
    }

    pub fn params(&self) -> &MonteCarloParams {
        &self.params
    }

    /// End points (base frame) of the hits the score uses.
    pub fn score_points(&self, scan: &ScanView<'_>) -> Vec<(f64, f64)> {
        let (min, max) = (self.params.min_range, self.params.max_range);
        scan.hits()
            .filter(|b| {
                let r = b.range as f64;
                r.is_finite() && r > min && (max <= 0.0 || r <= max)
            })
            // In f64 rather than through the f32 `ScanView::end_point`: no rounding is added.
            .map(|b| {
                let r = b.range as f64;
                (
                    scan.origin_x as f64 + r * b.dir_x as f64,
                    scan.origin_y as f64 + r * b.dir_y as f64,
                )
            })
            .collect()
    }
}

impl ScanMatcher for MonteCarloMatcher {
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        if !guess.is_finite() {
            return Err(SlamError::new(format!(
                "monte_carlo: the guess is not finite: {guess:?}"
            )));
        }
        let points = self.score_points(scan);
        if points.is_empty() {
            // Nothing to score (tinySLAM would return its 2·10⁹ "no point" distance): keep
            // the guess.
            return Ok(MatchResult {
                pose: *guess,
                score: 0.0,
                initial_score: 0.0,
                log_likelihood: 0.0,
                evaluations: 0,
            });
        }
        let p = &self.params;
        let mut rng = rng::stream(self.seed, &[ctx.step, ctx.hypothesis as u64]);
        let score = |q: &Pose2| mean_occupancy_with(&points, map, q, self.bilinear);
        let (mut sigma_xy, mut sigma_theta) = (p.sigma_xy, p.sigma_theta);
        let initial = score(guess);
        let (mut best, mut best_score) = (*guess, initial);
        // tinySLAM's `lastbestpos`: the centre candidates are drawn around.
        let (mut centre, mut centre_score) = (*guess, initial);
        let (mut failures, mut attempts) = (0u32, 0u32);
        let third = p.max_failures / 3;
        while failures < p.max_failures && (p.max_attempts == 0 || attempts < p.max_attempts) {
            let around = match self.variant {
                Variant::TinySlam => centre,
                Variant::SlamConstructor => best,
            };
            // Draw order x, y, θ, as both references.
            let cand = Pose2::new(
                around.x + sigma_xy * rng::standard_normal(&mut rng),
                around.y + sigma_xy * rng::standard_normal(&mut rng),
                normalize_angle(around.theta + sigma_theta * rng::standard_normal(&mut rng)),
            );
            attempts += 1;
            let s = score(&cand);
            let improved = s > best_score;
            if improved {
                best = cand;
                best_score = s;
            } else {
                failures += 1;
            }
            match self.variant {
                Variant::TinySlam => {
                    if failures > third && best_score > centre_score {
                        centre = best;
                        centre_score = best_score;
                        failures = 0;
                        sigma_xy *= 0.5;
                        sigma_theta *= 0.5;
                    }
                }
                Variant::SlamConstructor => {
                    if improved && failures > third {
                        failures = 0;
                        sigma_xy *= 0.5;
                        sigma_theta *= 0.5;
                    }
                }
            }
        }
        Ok(MatchResult {
            pose: best,
            score: best_score,
            initial_score: initial,
            log_likelihood: 0.0,
            evaluations: attempts.saturating_add(1),
        })
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<MonteCarloParams>(
        StageKind::ScanMatcher,
        "monte_carlo",
        env!("CARGO_PKG_VERSION"),
        "tinySLAM's Monte-Carlo search: Gaussian perturbations, σ halving, mean occupancy at hits",
        |p, seed| {
            Ok(Stage::ScanMatcher(Box::new(MonteCarloMatcher::new(
                p, seed,
            )?)))
        },
    )
    .with_capabilities(&[(Capability::ReportsLikelihood, false)])]
}

#[cfg(test)]
mod tests;
