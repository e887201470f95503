/*!
Scan matcher `"gmapping_hill_climb"`: GMapping's greedy scan matcher (openslam_gmapping
`scanmatcher/scanmatcher.cpp`, `ScanMatcher::optimize`, and the inline `score` /
`likelihoodAndScore` of `include/gmapping/scanmatcher/scanmatcher.h`).

**Score.** For every used beam (a hit no longer than `max_urange`, one of every `lskip` + 1),
the end point is compared with the *mean hit position* of the cells of a
(2·`kernel_size` + 1)² window around its cell. A window cell counts when it is "full"
(occupancy > `fullness_threshold`, GMapping's `m_fullnessThreshold` 0.1) while the cell one
step back along the beam (√2 cells, `m_freeCellRatio`) is not; unknown cells read −1, as
GMapping's `PointAccumulator`, so they count as not full. With d the distance to the nearest
counted mean, the score adds `exp(−d²/sigma)`; the log-likelihood adds `−d²/lsigma`, or
`−0.5/lsigma` (`nullLikelihood`) when no cell counted.

**Search.** From the guess, try the six moves +x, −x, −y, +y, +θ, −θ (world axes) with steps
`lstep` / `astep`, move to the best improving one; when none improves, halve both steps;
stop when nothing improves and the steps were halved `iterations` times. If the best score is
not above `min_score` the guess is kept (GMapping's `scanMatch`). `log_likelihood` is then
taken at the returned pose, for the particle weights.

**Recovery (off by default; not in GMapping).** A climb is greedy: started too far off in
heading it settles on a wrong local maximum, with few beams matched. With
`recovery_score_ratio` > 0, a climb whose score ends below that fraction of the used beams is
followed by a heading search: the score at guess ± k·`recovery_step` within
`recovery_rotation`, a second climb from the best of those headings, and the higher-scoring
of the two climbs is the result. A climb that ends above the fraction is returned untouched.

**Cells.** The matcher reads the layers of the `hit_mean` cell model (`hits`, `visits`,
`hit_sum_x`, `hit_sum_y` relative to the cell centre) at the positions that model gives them,
and declares them in `required_layers` so a pipeline with another cell model is refused.
*/

use slam_core::capabilities::Capability;
use slam_core::grid::{GridView, TILE_SHIFT, TILE_SIDE, TileKey};
use slam_core::stages::{MatchContext, MatchResult, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory, normalize_angle};

/// Layer positions of the `hit_mean` cell model.
const HITS: usize = 1;
const VISITS: usize = 2;
const HIT_SUM_X: usize = 3;
const HIT_SUM_Y: usize = 4;
const LAYERS: u32 = 5;
/// GMapping's `m_freeCellRatio`: the free cell is √2 cells back along the beam.
const FREE_CELL_RATIO: f64 = std::f64::consts::SQRT_2;
/// GMapping's `ScanMatcher::nullLikelihood`.
const NULL_LIKELIHOOD: f64 = -0.5;

slam_core::params! {
    /// Parameters of the `gmapping_hill_climb` scan matcher.
    pub struct HillClimbParams {
        /// Score kernel, m² (GMapping divides d² by it: `exp(−d²/sigma)`). Default 0.05:
        /// slam_gmapping `sigma`.
        sigma: f64 = 0.05, range(1e-6, 100.0);
        /// Half-width of the window searched for the nearest full cell, cells. Default 1:
        /// slam_gmapping `kernelSize`.
        kernel_size: u32 = 1, range(0, 10);
        /// Initial translation step, metres. Default 0.05: slam_gmapping `lstep`.
        lstep: f64 = 0.05, range(1e-6, 10.0);
        /// Initial rotation step, radians. Default 0.05: slam_gmapping `astep`.
        astep: f64 = 0.05, range(1e-6, 3.2);
        /// Step halvings before the search stops. Default 5: slam_gmapping `iterations`.
        iterations: u32 = 5, range(0, 100);
        /// Likelihood divisor, m² (`−d²/lsigma`). Default 0.075: slam_gmapping `lsigma`.
        lsigma: f64 = 0.075, range(1e-6, 100.0);
        /// Beams skipped between used beams (GMapping `likelihoodSkip`, used by score and
        /// likelihood alike). Default 0: slam_gmapping `lskip`.
        lskip: u32 = 0, range(0, 1000);
        /// Longest beam used, metres (GMapping `maxUrange`). Default 80: slam_gmapping.
        max_urange: f64 = 80.0, range(0.01, 1000.0);
        /// The corrected pose is kept only if its score exceeds this. Default 0: slam_gmapping
        /// `minimumScore`.
        min_score: f64 = 0.0, range(0.0, 1e9);
        /// Occupancy above which a cell is full, below which it is free. Default 0.1:
        /// GMapping's hard-coded `m_fullnessThreshold`.
        fullness_threshold: f64 = 0.1, range(0.0, 1.0);
        /// Recovery: when the climb ends below this fraction of the used beams, the score is
        /// taken at headings guess ± k·`recovery_step` within `recovery_rotation`, a second
        /// climb starts from the best of them, and the higher of the two climbs is kept.
        /// Default 0 (off): GMapping has no recovery.
        recovery_score_ratio: f64 = 0.0, range(0.0, 1.0);
        /// Half-width of the recovery's heading search, radians.
        recovery_rotation: f64 = 0.4, range(0.0, 3.2);
        /// Heading spacing of the recovery's search, radians.
        recovery_step: f64 = 0.05, range(1e-4, 1.0);
    }
}

/// `x.floor() as i32` without the libm call (the same result for |x| < 2³¹).
#[inline(always)]
fn floor_i32(x: f64) -> i32 {
    let t = x as i32;
    t - ((x < t as f64) as i32)
}

/// Cell reads with a one-tile cache: the kernel windows of a beam almost always lie in one
/// tile, so most reads skip the tile-table lookup.
struct Cells<'a> {
    map: &'a GridView<'a>,
    layers: usize,
    cached: std::cell::Cell<(i32, i32, Option<&'a [f32]>)>,
}

impl<'a> Cells<'a> {
    fn new(map: &'a GridView<'a>) -> Self {
        Cells {
            map,
            layers: map.layers() as usize,
            cached: std::cell::Cell::new((i32::MIN, i32::MIN, None)),
        }
    }

    #[inline(always)]
    fn get(&self, ix: i32, iy: i32) -> Option<&'a [f32]> {
        let (tx, ty) = (ix >> TILE_SHIFT, iy >> TILE_SHIFT);
        let (ctx, cty, mut tile) = self.cached.get();
        if (tx, ty) != (ctx, cty) {
            tile = self.map.tile(TileKey { tx, ty });
            self.cached.set((tx, ty, tile));
        }
        let mask = TILE_SIDE - 1;
        let at = ((iy & mask) * TILE_SIDE + (ix & mask)) as usize * self.layers;
        tile.map(|t| &t[at..at + self.layers])
    }
}

/// The `gmapping_hill_climb` scan matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct HillClimbMatcher {
    params: HillClimbParams,
}

/// A used beam: direction in the base frame and range.
#[derive(Clone, Copy, Debug)]
struct UsedBeam {
    dx: f64,
    dy: f64,
    r: f64,
}

/// Score and log-likelihood of a pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    pub score: f64,
    pub log_likelihood: f64,
    /// Beams that found a full cell.
    pub matched_beams: u32,
}

impl HillClimbMatcher {
    pub fn new(params: HillClimbParams) -> Self {
        HillClimbMatcher { params }
    }

    pub fn params(&self) -> &HillClimbParams {
        &self.params
    }

    fn used_beams(&self, scan: &ScanView<'_>) -> Vec<UsedBeam> {
        let period = self.params.lskip as usize + 1;
        scan.beams()
            .iter()
            .enumerate()
            .filter(|(i, b)| {
                // GMapping's skip counter uses the last beam of every `lskip + 1`.
                (i + 1) % period == 0
                    && b.hit
                    && b.range > 0.0
                    && (b.range as f64) <= self.params.max_urange
            })
            .map(|(_, b)| UsedBeam {
                dx: b.dir_x as f64,
                dy: b.dir_y as f64,
                r: b.range as f64,
            })
            .collect()
    }

    /// GMapping's `likelihoodAndScore` of `pose`.
    fn evaluate(
        &self,
        beams: &[UsedBeam],
        origin: (f64, f64),
        map: &GridView<'_>,
        pose: &Pose2,
    ) -> Evaluation {
        let p = &self.params;
        let res = map.resolution();
        let inv_res = 1.0 / res;
        let free_delta = res * FREE_CELL_RATIO;
        let full = p.fullness_threshold as f32;
        let k = p.kernel_size as i32;
        let (inv_sigma, inv_lsigma) = (1.0 / p.sigma, 1.0 / p.lsigma);
        let (lx, ly) = pose.transform_point(origin.0, origin.1);
        let (s, c) = pose.theta.sin_cos();
        let cells = Cells::new(map);
        let mut e = Evaluation {
            score: 0.0,
            log_likelihood: 0.0,
            matched_beams: 0,
        };
        for b in beams {
            let (wx, wy) = (c * b.dx - s * b.dy, s * b.dx + c * b.dy);
            let (hx, hy) = (lx + b.r * wx, ly + b.r * wy);
            let (ix, iy) = (floor_i32(hx * inv_res), floor_i32(hy * inv_res));
            let (fx, fy) = (
                floor_i32((hx - free_delta * wx) * inv_res) - ix,
                floor_i32((hy - free_delta * wy) * inv_res) - iy,
            );
            let mut best = f64::INFINITY;
            for xx in -k..=k {
                for yy in -k..=k {
                    let (cx, cy) = (ix + xx, iy + yy);
                    // GMapping's cell value is hits / visits, −1 when never visited: an
                    // unknown cell is neither full nor a blocker of the free cell.
                    let Some(cell) = cells.get(cx, cy) else {
                        continue;
                    };
                    if cell[VISITS] <= 0.0 || cell[0] <= full {
                        continue;
                    }
                    if cells
                        .get(cx + fx, cy + fy)
                        .is_some_and(|f| f[VISITS] > 0.0 && f[0] >= full)
                    {
                        continue;
                    }
                    let n = cell[HITS] as f64;
                    let mx = (cx as f64 + 0.5) * res + cell[HIT_SUM_X] as f64 / n;
                    let my = (cy as f64 + 0.5) * res + cell[HIT_SUM_Y] as f64 / n;
                    let d2 = (hx - mx) * (hx - mx) + (hy - my) * (hy - my);
                    best = best.min(d2);
                }
            }
            if best.is_finite() {
                e.score += (-inv_sigma * best).exp();
                e.log_likelihood -= inv_lsigma * best;
                e.matched_beams += 1;
            } else {
                e.log_likelihood += NULL_LIKELIHOOD * inv_lsigma;
            }
        }
        e
    }

    /// Score and likelihood of a scan at a pose (for tests and tools).
    pub fn evaluate_pose(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        pose: &Pose2,
    ) -> Evaluation {
        let beams = self.used_beams(scan);
        self.evaluate(
            &beams,
            (scan.origin_x as f64, scan.origin_y as f64),
            map,
            pose,
        )
    }
}

/// GMapping's `ScanMatcher::optimize`, move for move, from `start` (whose score is
/// `start_score`): the pose reached, its score and the scores computed.
fn climb(
    score: &impl Fn(&Pose2) -> f64,
    start: Pose2,
    start_score: f64,
    p: &HillClimbParams,
) -> (Pose2, f64, u32) {
    let mut evaluations = 0u32;
    let mut current = start;
    let mut current_score = start_score;
    let mut best_score = -1.0;
    let (mut ldelta, mut adelta) = (p.lstep, p.astep);
    let mut refinement = 0u32;
    // The pose the search last moved away from, with its score: the opposite move of the
    // next round lands on it again, and its score need not be computed twice.
    let mut previous: Option<(Pose2, f64)> = None;
    let same = |a: &Pose2, b: &Pose2| {
        a.x.to_bits() == b.x.to_bits()
            && a.y.to_bits() == b.y.to_bits()
            && a.theta.to_bits() == b.theta.to_bits()
    };
    loop {
        if best_score >= current_score {
            refinement += 1;
            ldelta *= 0.5;
            adelta *= 0.5;
        }
        best_score = current_score;
        let mut best_local = current;
        for (mx, my, mt) in [
            (ldelta, 0.0, 0.0),
            (-ldelta, 0.0, 0.0),
            (0.0, -ldelta, 0.0),
            (0.0, ldelta, 0.0),
            (0.0, 0.0, adelta),
            (0.0, 0.0, -adelta),
        ] {
            let local = Pose2 {
                x: current.x + mx,
                y: current.y + my,
                theta: current.theta + mt,
            };
            let s = match previous {
                Some((pose, s)) if same(&pose, &local) => s,
                _ => {
                    evaluations += 1;
                    score(&local)
                }
            };
            if s > current_score {
                current_score = s;
                best_local = local;
            }
        }
        if !same(&best_local, &current) {
            previous = Some((current, best_score));
        }
        current = best_local;
        if !(current_score > best_score || refinement < p.iterations) {
            break;
        }
    }
    (current, best_score, evaluations)
}

impl ScanMatcher for HillClimbMatcher {
    fn required_layers(&self) -> Vec<String> {
        ["hits", "visits", "hit_sum_x", "hit_sum_y"]
            .map(String::from)
            .to_vec()
    }

    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        if map.layers() != LAYERS {
            return Err(SlamError::new(format!(
                "gmapping_hill_climb reads the {LAYERS} layers of the hit_mean cell model, the grid has {}",
                map.layers()
            )));
        }
        if !guess.is_finite() {
            return Err(SlamError::new(format!(
                "the guess is not finite: {guess:?}"
            )));
        }
        let p = &self.params;
        let beams = self.used_beams(scan);
        let origin = (scan.origin_x as f64, scan.origin_y as f64);
        let score = |pose: &Pose2| self.evaluate(&beams, origin, map, pose).score;

        let initial_score = score(guess);
        // GMapping's search.
        let (mut current, mut best_score, mut evaluations) =
            climb(&score, *guess, initial_score, p);
        evaluations += 1;
        // The recovery (not in GMapping): a climb that matched under the fraction of its
        // beams settled on a wrong maximum; climb again from the best nearby heading.
        if p.recovery_score_ratio > 0.0 && best_score < p.recovery_score_ratio * beams.len() as f64
        {
            let steps = (p.recovery_rotation / p.recovery_step + 1e-9).floor() as i32;
            let mut start: Option<(Pose2, f64)> = None;
            for k in (-steps..=steps).filter(|&k| k != 0) {
                let local = Pose2 {
                    theta: guess.theta + k as f64 * p.recovery_step,
                    ..*guess
                };
                evaluations += 1;
                let s = score(&local);
                if start.is_none_or(|(_, best)| s > best) {
                    start = Some((local, s));
                }
            }
            if let Some((start, start_score)) = start {
                let (pose, s, n) = climb(&score, start, start_score, p);
                evaluations += n;
                if s > best_score {
                    (current, best_score) = (pose, s);
                }
            }
        }
        let pose = if best_score > p.min_score {
            Pose2::new(current.x, current.y, normalize_angle(current.theta))
        } else {
            *guess
        };
        let at_pose = self.evaluate(&beams, origin, map, &pose);
        Ok(MatchResult {
            pose,
            score: best_score,
            initial_score,
            log_likelihood: at_pose.log_likelihood,
            evaluations: evaluations + 1,
        })
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<HillClimbParams>(
            StageKind::ScanMatcher,
            "gmapping_hill_climb",
            env!("CARGO_PKG_VERSION"),
            "GMapping's greedy six-move search with step halving on the mean-hit score",
            |p, _seed| Ok(Stage::ScanMatcher(Box::new(HillClimbMatcher::new(p)))),
        )
        .with_capabilities(&[(Capability::ReportsLikelihood, true)]),
    ]
}

#[cfg(test)]
mod tests;
