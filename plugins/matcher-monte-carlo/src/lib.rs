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

use std::cmp::Ordering;

use rayon::prelude::*;
use slam_core::capabilities::Capability;
use slam_core::grid::{GridView, TILE_CELLS, TILE_SHIFT, TILE_SIDE, floor_to_cell};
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
    /// Largest speculative batch of candidates ([`BATCH`] by default).
    batch: usize,
    /// Whether batches are scored on all of rayon's threads (the result is the same).
    parallel: bool,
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

/// Layer 0 of a map as the score reads it: the view's tile table, with every tile that was
/// never written pointing at one tile of defaults. A read is then a bounds test, one table
/// load and one cell load: no null test and no layer test, about half the instructions of
/// [`GridView::occupancy`], which bounded the score loop once its cells were cheap to
/// compute. It reads the very same values: a written tile's cell, the default elsewhere.
struct Occupancy {
    table: Vec<*const f32>,
    tile_x0: i32,
    tile_y0: i32,
    tiles_w: u32,
    tiles_h: u32,
    /// log2 of the table's row length.
    row_shift: u32,
    layers: usize,
    default: f32,
    resolution: f64,
    /// The tile of defaults unwritten tiles point at.
    _fill: Vec<f32>,
}

// SAFETY: the table's pointers are only read, and point into the tiles of the view it was
// made from (a `Sync` borrow that outlives the match) or into `_fill`, which it owns.
unsafe impl Sync for Occupancy {}

impl Occupancy {
    /// Costs one pointer per tile of the table, once per match (a match reads thousands of
    /// candidates' worth of cells).
    fn new(map: &GridView<'_>) -> Self {
        let layers = map.layers() as usize;
        let fill: Vec<f32> = map
            .defaults()
            .iter()
            .copied()
            .cycle()
            .take(layers * TILE_CELLS)
            .collect();
        let g = map.geometry();
        // Rows padded to a power of two, so that a slot is a shift and an or, not a
        // multiplication; the padding is never read (the bounds test is on `tiles_w`).
        let row_shift = g.tiles_w.next_power_of_two().trailing_zeros();
        // One pass over the table, row by row (it is built once per match, and on a large
        // map it is a few hundred KiB: written once rather than filled, then overwritten).
        let (w, padded) = (g.tiles_w as usize, 1usize << row_shift);
        let mut table = Vec::with_capacity((g.tiles_h as usize) << row_shift);
        for row in map.tiles().chunks(w.max(1)) {
            table.extend(row.iter().map(|t| {
                if t.is_null() {
                    fill.as_ptr()
                } else {
                    t.as_ptr()
                }
            }));
            table.resize(table.len() + padded - row.len(), fill.as_ptr());
        }
        table.resize((g.tiles_h as usize) << row_shift, fill.as_ptr());
        Occupancy {
            table,
            tile_x0: g.tile_x0,
            tile_y0: g.tile_y0,
            tiles_w: g.tiles_w,
            tiles_h: g.tiles_h,
            row_shift,
            layers,
            default: map.defaults()[0],
            resolution: map.resolution(),
            _fill: fill,
        }
    }

    /// `GridView::occupancy(ix, iy)` of the view this was made from, for cells within
    /// ±`FAR_CELL` (what `floor_to_cell` gives).
    /// `ONE`: the map has one layer (tinySLAM's cells), so a cell's offset needs no
    /// multiplication.
    #[inline(always)]
    fn at<const ONE: bool>(&self, ix: i32, iy: i32) -> f32 {
        // No overflow: |ix >> 5| ≤ 2^25 and the table's origin is within ±2^20 tiles.
        let tx = ((ix >> TILE_SHIFT) - self.tile_x0) as u32;
        let ty = ((iy >> TILE_SHIFT) - self.tile_y0) as u32;
        if tx < self.tiles_w && ty < self.tiles_h {
            let cell = (((iy & (TILE_SIDE - 1)) << TILE_SHIFT) | (ix & (TILE_SIDE - 1))) as usize;
            let offset = if ONE { cell } else { cell * self.layers };
            // SAFETY: the slot is inside the table (tx < w ≤ 2^row_shift, ty < h, table =
            // h·2^row_shift pointers); each pointer is a tile of `layers · TILE_CELLS`
            // values (a tile of the view, which outlives this struct's use in `match_scan`,
            // or `_fill`); cell < TILE_CELLS, and `ONE` only where layers = 1.
            unsafe {
                let tile = *self
                    .table
                    .get_unchecked(((ty as usize) << self.row_shift) | tx as usize);
                *tile.add(offset)
            }
        } else {
            self.default
        }
    }
}

/// The score's end points (base frame) as two arrays, so that a candidate's transform of
/// all of them is one loop the compiler vectorises.
struct Points {
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// Whether the CPU runs the AVX2 build of the score.
    avx2: bool,
}

/// Points scored per block between two checks of the early-rejection bound.
const BLOCK: usize = 32;

/// Slack of the early-rejection bound, in summed occupancy: far above the rounding of a sum
/// of a few thousand values in [0, 1] (≈ 1e-12), far below what separates two scores.
const BOUND_SLACK: f64 = 1e-6;

impl Points {
    fn new(points: &[(f64, f64)]) -> Self {
        Points {
            xs: points.iter().map(|p| p.0).collect(),
            ys: points.iter().map(|p| p.1).collect(),
            #[cfg(target_arch = "x86_64")]
            avx2: std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            avx2: false,
        }
    }

    /// [`mean_occupancy`] of `pose`, the very same sum in the same order, or `None` as soon as
    /// the sum can no longer exceed `beat`: every cell's occupancy is at most 1 (the grid
    /// contract, checked for every cell model by `slam conformance`), so a partial sum plus
    /// one per point still unread bounds the whole. A candidate that is rejected would not
    /// have been better than `beat`, so the search takes the same path; it reads only
    /// what it needs.
    fn mean_occupancy_above(&self, map: &Occupancy, pose: &Pose2, beat: f64) -> Option<f64> {
        self.scores_above(map, &[*pose], beat)[0]
    }

    /// [`Points::mean_occupancy_above`] of `B` poses at once. Each pose's sum runs in the
    /// reference order, but the `B` sums are interleaved: one sum is a chain of dependent
    /// additions (4 cycles each), which is what bounded the score loop once the cells were
    /// cheap to compute; `B` independent chains overlap.
    fn scores_above<const B: usize>(
        &self,
        map: &Occupancy,
        poses: &[Pose2; B],
        beat: f64,
    ) -> [Option<f64>; B] {
        let one = map.layers == 1;
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only where the CPU has AVX2 (`Points::new`).
            return unsafe {
                if one {
                    self.scores_above_avx2::<B, true>(map, poses, beat)
                } else {
                    self.scores_above_avx2::<B, false>(map, poses, beat)
                }
            };
        }
        if one {
            self.scores_above_body::<B, true>(map, poses, beat)
        } else {
            self.scores_above_body::<B, false>(map, poses, beat)
        }
    }

    /// The same code compiled for AVX2: four points per instruction in the transform (the
    /// baseline x86-64 target has two), with exactly the same IEEE operations, so the same
    /// cells and sums.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn scores_above_avx2<const B: usize, const ONE: bool>(
        &self,
        map: &Occupancy,
        poses: &[Pose2; B],
        beat: f64,
    ) -> [Option<f64>; B] {
        self.scores_above_body::<B, ONE>(map, poses, beat)
    }

    #[inline(always)]
    fn scores_above_body<const B: usize, const ONE: bool>(
        &self,
        map: &Occupancy,
        poses: &[Pose2; B],
        beat: f64,
    ) -> [Option<f64>; B] {
        let n = self.xs.len();
        let need = beat * n as f64 - BOUND_SLACK;
        let trig: [(f64, f64); B] = poses.map(|p| p.theta.sin_cos());
        let res = map.resolution;
        // Cell columns and rows apart: the transform stores them without shuffles.
        let mut cx = [[0i32; BLOCK]; B];
        let mut cy = [[0i32; BLOCK]; B];
        // -0.0, as `Iterator::sum` starts: the sign of an all-zero sum matches too.
        let mut sums = [-0.0f64; B];
        let mut alive = [true; B];
        let mut start = 0;
        while start < n {
            let end = (start + BLOCK).min(n);
            let (xs, ys) = (&self.xs[start..end], &self.ys[start..end]);
            for j in 0..B {
                if !alive[j] {
                    continue;
                }
                let (pose, (s, c)) = (&poses[j], trig[j]);
                // The same arithmetic as `mean_occupancy_with`, term for term (no
                // reassociation: the cell of a point on a boundary must not change).
                // `floor_to_cell` reads the same cells as `world_to_cell`'s
                // `floor() as i32` for every finite coordinate (candidates and points are).
                for (((ix, iy), &px), &py) in cx[j].iter_mut().zip(&mut cy[j]).zip(xs).zip(ys) {
                    let x = pose.x + c * px - s * py;
                    let y = pose.y + s * px + c * py;
                    (*ix, *iy) = (floor_to_cell(x / res), floor_to_cell(y / res));
                }
            }
            for i in 0..end - start {
                // A rejected pose's chain goes on over stale cells, unused: cheaper than a
                // branch per read.
                for ((sum, cx), cy) in sums.iter_mut().zip(&cx).zip(&cy) {
                    *sum += map.at::<ONE>(cx[i], cy[i]) as f64;
                }
            }
            start = end;
            if start < n {
                let bound = (n - start) as f64;
                for j in 0..B {
                    // `partial_cmp`: a NaN sum or bar is never rejected here (nor better
                    // than anything, as in the reference).
                    let below = (sums[j] + bound).partial_cmp(&need);
                    alive[j] &= !matches!(below, Some(Ordering::Less | Ordering::Equal));
                }
                if !alive.contains(&true) {
                    break;
                }
            }
        }
        std::array::from_fn(|j| alive[j].then(|| sums[j] / n as f64))
    }
}

/// Candidates scored together (see [`Points::scores_above`]).
const LANES: usize = 4;

/// Stream words one candidate's draws take: three standard normals of two `u64` (two
/// words each) apiece, so candidate k's draws start at word `12 k` of the match's stream.
const WORDS_PER_CANDIDATE: u128 = 12;

/// Candidates one task of a parallel batch draws and scores: one seek of the stream each.
const CHUNK: usize = 32;

/// Batches smaller than this are scored on the calling thread: the fork costs more than it
/// saves.
const PARALLEL_MIN: usize = 2 * CHUNK;

/// Largest speculative batch of the tinySLAM rule (chosen by measurement,
/// docs/performance.md). Its batches are cut where a recentring can first happen, so only
/// an improvement after the failures passed a third drops scored candidates.
pub const BATCH: usize = 256;

/// Largest batch of the slam-constructor rule, where every improvement moves the centre
/// and drops the rest of the batch: small, and so scored on the calling thread.
const BATCH_SLAM_CONSTRUCTOR: usize = 4 * LANES;

/// Candidates drawn and scored speculatively, in sequence order.
#[derive(Default)]
struct Batch {
    cands: Vec<Pose2>,
    scores: Vec<Option<f64>>,
}

/// What scores a match's candidates: the score's inputs and the match's random stream.
struct Scorer<'a> {
    points: &'a [(f64, f64)],
    map: &'a GridView<'a>,
    fast: Option<&'a (Points, Occupancy)>,
    stream: &'a rng::StreamRng,
}

impl Scorer<'_> {
    /// The candidates' mean occupancies where they beat `beat`; `None` where one cannot
    /// (nearest reads: rejected early, see `Points::mean_occupancy_above`).
    fn lanes(&self, q: &[Pose2; LANES], beat: f64) -> [Option<f64>; LANES] {
        match self.fast {
            Some((f, occ)) => f.scores_above(occ, q, beat),
            None => q.map(|q| Some(mean_occupancy_with(self.points, self.map, &q, true))),
        }
    }

    fn one(&self, q: &Pose2, beat: f64) -> Option<f64> {
        match self.fast {
            Some((f, occ)) => f.mean_occupancy_above(occ, q, beat),
            None => Some(mean_occupancy_with(self.points, self.map, q, true)),
        }
    }

    /// Draws candidates `first .. first + n` of the search around `around` with σ
    /// `(sigma_xy, sigma_theta)` and scores them against `beat`, into `batch`. A candidate
    /// depends on its index alone (the stream is sought to its draws), never on which
    /// thread or task scores it, so the batch is the same whatever the thread count.
    fn fill(
        &self,
        batch: &mut Batch,
        first: u64,
        n: usize,
        (around, sigma_xy, sigma_theta): (Pose2, f64, f64),
        beat: f64,
        parallel: bool,
    ) {
        batch.cands.resize(n, around);
        batch.scores.resize(n, None);
        let task = |c: usize, cands: &mut [Pose2], scores: &mut [Option<f64>]| {
            let mut rng = self.stream.clone();
            rng.set_word_pos(u128::from(first + (c * CHUNK) as u64) * WORDS_PER_CANDIDATE);
            for q in cands.iter_mut() {
                let z = [(); 3].map(|_| rng::standard_normal(&mut rng));
                *q = Pose2::new(
                    around.x + sigma_xy * z[0],
                    around.y + sigma_xy * z[1],
                    normalize_angle(around.theta + sigma_theta * z[2]),
                );
            }
            // The walk's best when it reaches a candidate is at least `beat` and every
            // score before it in the batch, so a task may reject against the best score of
            // its own earlier candidates too: a rejection stays one the walk would have
            // counted as a failure, and a kept score is the full score.
            let mut bar = beat;
            for (q, s) in cands.chunks(LANES).zip(scores.chunks_mut(LANES)) {
                // A short last group is padded with its last candidate; the copies'
                // scores are not used.
                let mut lanes = [q[q.len() - 1]; LANES];
                lanes[..q.len()].copy_from_slice(q);
                s.copy_from_slice(&self.lanes(&lanes, bar)[..s.len()]);
                for v in s.iter().flatten() {
                    bar = bar.max(*v);
                }
            }
        };
        let (cands, scores) = (&mut batch.cands[..], &mut batch.scores[..]);
        if parallel && n >= PARALLEL_MIN && rayon::current_num_threads() > 1 {
            cands
                .par_chunks_mut(CHUNK)
                .zip(scores.par_chunks_mut(CHUNK))
                .enumerate()
                .for_each(|(c, (q, s))| task(c, q, s));
        } else {
            for (c, (q, s)) in cands
                .chunks_mut(CHUNK)
                .zip(scores.chunks_mut(CHUNK))
                .enumerate()
            {
                task(c, q, s);
            }
        }
    }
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
            batch: BATCH,
            parallel: true,
        })
    }

    /// The same matcher with batches of at most `batch` candidates (at least 1), scored in
    /// parallel or on the calling thread: the search and its result do not change, only
    /// its speed (for the tests and the benchmarks).
    pub fn with_batches(mut self, batch: usize, parallel: bool) -> Self {
        self.batch = batch.max(1);
        self.parallel = parallel;
        self
    }

    /// How many of the candidates to come the next batch scores: at most `self.batch`, and
    /// none past the earliest point where the search can end or, under the tinySLAM rule,
    /// recentre (an improvement does not count as a failure, so at least that many
    /// candidates are walked before either).
    fn batch_len(&self, failures: u32, attempts: u32, third: u32) -> usize {
        let p = &self.params;
        let mut n = u32::try_from(self.batch).unwrap_or(u32::MAX);
        n = n.min(p.max_failures - failures);
        if p.max_attempts > 0 {
            n = n.min(p.max_attempts - attempts);
        }
        match self.variant {
            Variant::TinySlam if failures <= third => n = n.min(third + 1 - failures),
            Variant::TinySlam => {}
            Variant::SlamConstructor => n = n.min(BATCH_SLAM_CONSTRUCTOR as u32),
        }
        n.max(1) as usize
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
        let stream = rng::stream(self.seed, &[ctx.step, ctx.hypothesis as u64]);
        let fast = (!self.bilinear).then(|| (Points::new(&points), Occupancy::new(map)));
        let search = || {
            let scorer = Scorer {
                points: &points,
                map,
                fast: fast.as_ref(),
                stream: &stream,
            };
            let (mut sigma_xy, mut sigma_theta) = (p.sigma_xy, p.sigma_theta);
            let initial = scorer
                .one(guess, f64::NEG_INFINITY)
                .expect("nothing beats −∞ without a score");
            let (mut best, mut best_score) = (*guess, initial);
            // tinySLAM's `lastbestpos`: the centre candidates are drawn around.
            let (mut centre, mut centre_score) = (*guess, initial);
            let (mut failures, mut attempts) = (0u32, 0u32);
            let third = p.max_failures / 3;
            let go_on = |failures: u32, attempts: u32| {
                failures < p.max_failures && (p.max_attempts == 0 || attempts < p.max_attempts)
            };
            // Candidate k of the search is the centre (or best) plus σ times the k-th
            // standard-normal triple of the stream, whatever happened before it: a batch of the
            // candidates to come is scored speculatively (on all cores), all against the state
            // as it is now, and then walked in sequence order exactly as one candidate at a time
            // would be. Where the walk changes the centre or σ the rest of the batch is dropped
            // and the next batch starts right after the candidate that changed them, so the
            // search takes the path of the serial one bit for bit.
            let mut batch = Batch::default();
            'search: while go_on(failures, attempts) {
                let around = match self.variant {
                    Variant::TinySlam => centre,
                    Variant::SlamConstructor => best,
                };
                let n = self.batch_len(failures, attempts, third);
                scorer.fill(
                    &mut batch,
                    attempts as u64,
                    n,
                    (around, sigma_xy, sigma_theta),
                    best_score,
                    self.parallel,
                );
                for (&cand, &s) in batch.cands.iter().zip(&batch.scores) {
                    if !go_on(failures, attempts) {
                        break 'search;
                    }
                    attempts += 1;
                    // Scored against a bar no higher than the best is now (the best before the
                    // batch, or a better score before it in its task): a candidate that cannot
                    // beat that cannot beat the best either, and one that can is compared here
                    // with the best as it is now.
                    let improved = s.is_some_and(|s| s > best_score);
                    if improved {
                        best = cand;
                        best_score = s.expect("an improvement has a score");
                    } else {
                        failures += 1;
                    }
                    // Whether the candidates still to come in this batch were drawn around the
                    // wrong pose or with the wrong σ.
                    let moved = match self.variant {
                        Variant::TinySlam => {
                            let recentre = failures > third && best_score > centre_score;
                            if recentre {
                                centre = best;
                                centre_score = best_score;
                                failures = 0;
                                sigma_xy *= 0.5;
                                sigma_theta *= 0.5;
                            }
                            recentre
                        }
                        Variant::SlamConstructor => {
                            if improved && failures > third {
                                failures = 0;
                                sigma_xy *= 0.5;
                                sigma_theta *= 0.5;
                            }
                            improved
                        }
                    };
                    if moved {
                        break;
                    }
                }
            }
            MatchResult {
                pose: best,
                score: best_score,
                initial_score: initial,
                log_likelihood: 0.0,
                evaluations: attempts.saturating_add(1),
            }
        };
        // Called from outside rayon's pool (the engine's single hypothesis runs on the
        // calling thread), every parallel batch would be handed to the pool and waited for:
        // two thread wake-ups per batch. Moving the whole search into the pool once per
        // match makes each batch a fork among the pool's threads, which the forking thread
        // finishes alone when the others are busy. With one thread the search stays on the
        // calling thread (and in the hot-path gate's count).
        Ok(
            if self.parallel
                && rayon::current_num_threads() > 1
                && rayon::current_thread_index().is_none()
            {
                rayon::scope(|_| search())
            } else {
                search()
            },
        )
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
