//! Cartographer's `FastCorrelativeScanMatcher2D`
//! (`mapping/internal/2d/scan_matching/fast_correlative_scan_matcher_2d.cc`): a stack of
//! precomputed max-grids and a depth-first branch-and-bound over (rotation, x, y).
//!
//! Level i of the stack holds, at cell (x, y), the maximum over the 2ⁱ × 2ⁱ cells from (x, y)
//! up, as one byte (probability [0.1, 0.9] ↦ 0..=255, as `PrecomputationGrid2D`). A candidate
//! at depth d covers the 2ᵈ × 2ᵈ offsets from its own, so its score on level d bounds every
//! offset below it; level 0 is the grid itself.
//!
//! The sums stop early when they cannot matter: a top-level candidate once the points left,
//! at 255 each, could not lift it above the bar, and a child once its parent's sum over the
//! points left could not (a child's byte never exceeds its parent's). Either way the stopped
//! candidate would have been pruned, so the search finds what the exhaustive one finds.
//!
//! Instead of Cartographer's search over offsets, one rotation at a time, the search runs a
//! branch and bound over rotations as well ([`grouped_search`]): consecutive rotations move
//! each cell by at most one, so one sum on a level whose windows are widened by k cells
//! bounds 2k + 1 rotations at once. Both find the largest score above `min_score` and, among
//! equal scores, the candidate first in (rotation, x, y) order ([`Best`]): the same answer
//! as the exhaustive search, whatever the order the candidates are visited in.

use crate::correlative::angular_step;
use crate::dense::{DenseWindow, floor_i32};
use crate::filter::Point;
use slam_core::grid::GridView;
use slam_core::{Pose2, normalize_angle};

const MIN_P: f32 = 0.1;
const MAX_P: f32 = 0.9;

/// Probability to a precomputation byte (`ComputeCellValue`).
#[inline]
fn to_byte(p: f32) -> u8 {
    ((p.clamp(MIN_P, MAX_P) - MIN_P) * (255.0 / (MAX_P - MIN_P))).round() as u8
}

/// Mean byte to a score (`ToScore`).
#[inline]
fn to_score(sum: u64, n: usize) -> f64 {
    MIN_P as f64 + (sum as f64 / n as f64) * ((MAX_P - MIN_P) as f64 / 255.0)
}

/// One level: a dense byte raster over cells [x0, x0 + w) × [y0, y0 + h).
#[derive(Clone, Debug, Default)]
struct Level {
    x0: i32,
    y0: i32,
    w: i32,
    h: i32,
    /// The bytes, row by row; empty once `pairs` holds them.
    cells: Vec<u8>,
    /// On the levels where most children are scored (see [`FIRST_PAIRED_LEVEL`]), the bytes
    /// packed for scoring four children at once (see [`Pairs`]).
    pairs: Option<Pairs>,
}

/// At each cell (x, y), the bytes of cells (x, y) and (x, y + half), half = 2^level, packed
/// little-endian: a point's four children, (x, y), (x, y + half), (x + half, y) and
/// (x + half, y + half), are two loads `half` apart in one row, one cache line or two,
/// instead of four bytes on two rows. The raster reaches `half` cells below the level's on
/// both axes and `half` beyond it on x, so that a point whose first pair is outside it has
/// all four children outside the level, where each reads the outside byte.
///
/// Measured against packing all four children's bytes into one u32 per cell (one load per
/// point, twice the memory: 308 against 175 MB of stacks on FR079), seven paired FR079 runs:
/// 57.4 against 59.5 s CPU mean, six of seven faster; the plain rasters, four loads a point,
/// 99 MB, took 30 % longer.
#[derive(Clone, Debug, Default)]
struct Pairs {
    x0: i32,
    y0: i32,
    w: i32,
    h: i32,
    packed: Vec<u16>,
    half: u32,
    /// Four outside bytes: the children of every point beyond the raster.
    outside: u32,
}

/// The first level that carries [`Level::pairs`] (every level from it up to the top's child).
/// Measured on the whole of FR079, children scored per level 0..=5: 0.8, 101, 354, 271, 75
/// and 15 million. Level 1 paired too (its bytes read with one bounds check per point either
/// way): 46.2 against 47.0 s CPU, mean of six paired FR079 runs, five of them faster, stacks
/// 175 → 182 MB. Level 0's children are too few to pay for its memory.
const FIRST_PAIRED_LEVEL: usize = 1;

/// How many angular steps a node of the grouped search covers on either side of its middle
/// rotation on level i: 2ⁱ / 4, so that the widened windows are half as wide again as the
/// level's own (level 6: 33 rotations under a 96-cell window; level 2: 3 under 6; levels 1
/// and 0: one). Measured on the first 2500 FR079 scans, candidates scored: 2ⁱ / 8, 431 M;
/// 2ⁱ / 4, 408 M; 2ⁱ / 2, 481 M; the search over offsets alone 463 M (measured when the
/// grouped search found only the best sum and Cartographer's search then ran again from it).
const GROUP_SHIFT: u32 = 2;

fn group_spread(level: usize) -> i32 {
    (1i32 << level) >> GROUP_SHIFT
}

/// Points summed between two checks of the early stop; 16 points of at most 255 also fit the
/// 16-bit lanes of the packed sums.
const CHUNK: usize = 16;

impl Level {
    /// Byte sum of the cells at `cells` shifted by (dx, dy); `outside` beyond the level.
    /// Stops early, returning some sum ≤ `limit`, once the points left (at 255 each) could
    /// not lift the sum above `limit`: such a candidate is pruned whatever its exact sum.
    /// Writes the sum of each [`CHUNK`] of points into `chunks` (complete when the sum is
    /// exact): the bound its children are scored against.
    #[inline]
    fn sum(
        &self,
        cells: &[(i32, i32)],
        (dx, dy): (i32, i32),
        outside: u8,
        limit: u64,
        chunks: &mut [u32],
    ) -> u32 {
        if self.cells.is_empty() {
            // A packed level (only children are scored there, except in tests).
            return self.sum_by_cell(cells, (dx, dy), outside, limit, chunks);
        }
        let (ox, oy) = (dx - self.x0, dy - self.y0);
        sum_chunks(cells, limit, chunks, |chunk| {
            let mut part = 0u32;
            for &(x, y) in chunk {
                part += self.cell((x + ox) as u32, (y + oy) as u32, outside) as u32;
            }
            part
        })
    }

    /// [`Level::sum`] through [`Level::get`], for either layout.
    fn sum_by_cell(
        &self,
        cells: &[(i32, i32)],
        (dx, dy): (i32, i32),
        outside: u8,
        limit: u64,
        chunks: &mut [u32],
    ) -> u32 {
        sum_chunks(cells, limit, chunks, |chunk| {
            chunk
                .iter()
                .map(|&(x, y)| self.get(x + dx, y + dy, outside) as u32)
                .sum()
        })
    }

    /// The byte sums of a candidate's four children, the cells shifted by (dx, dy),
    /// (dx, dy + half), (dx + half, dy) and (dx + half, dy + half), in one pass over the
    /// points (half must be this level's 2^level). A child not in `wanted` may hold any
    /// value. Child c's chunk sums go to `out[c * n .. (c + 1) * n]`, n the number of
    /// chunks.
    ///
    /// Stops early once no wanted child can exceed `limit` (each such sum is then ≤
    /// `limit`); the sums of the children still above it are exact. The bound is the
    /// parent's: a point's byte on the parent's level is the maximum over a window that
    /// holds the child's, so a child's sum over the chunks not yet read is at most the
    /// parent's sum over them.
    ///
    /// Forced inline: with two searches calling it, the compiler kept one out-of-line copy,
    /// and FR079 took 10 % longer (four paired runs, 30.0–34.1 s against 26.4–30.5 s).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn sum4(
        &self,
        cells: &[(i32, i32)],
        at: (i32, i32),
        half: i32,
        wanted: [bool; 4],
        outside: u8,
        limit: u64,
        parent: Parent<'_>,
        out: &mut [u32],
    ) -> [u32; 4] {
        match &self.pairs {
            Some(q) => q.sum4(cells, at, wanted, limit, parent, out),
            None => self.sum4_by_cell(cells, at, half, wanted, outside, limit, parent, out),
        }
    }

    /// [`Level::sum4`] on a level without pairs: four lookups per point.
    #[allow(clippy::too_many_arguments)]
    fn sum4_by_cell(
        &self,
        cells: &[(i32, i32)],
        (dx, dy): (i32, i32),
        half: i32,
        wanted: [bool; 4],
        outside: u8,
        limit: u64,
        parent: Parent<'_>,
        out: &mut [u32],
    ) -> [u32; 4] {
        let (ox, oy) = (dx - self.x0, dy - self.y0);
        let hu = half as u32;
        let (w, h) = (self.w as u32, self.h as u32);
        let bytes = self.cells.as_slice();
        debug_assert_eq!(bytes.len(), (w * h) as usize);
        let at = |lx: u32, ly: u32| self.cell(lx, ly, outside) as u32;
        sum4_chunks(cells, wanted, limit, parent, out, |chunk| {
            let mut part = [0u32; 4];
            for &(x, y) in chunk {
                let (lx, ly) = ((x + ox) as u32, (y + oy) as u32);
                let (lxh, lyh) = (lx.wrapping_add(hu), ly.wrapping_add(hu));
                if lxh < w && lyh < h && lx < lxh && ly < lyh {
                    // All four inside (the usual case): one check for the four loads.
                    let (i, j) = ((ly * w + lx) as usize, (lyh * w + lx) as usize);
                    let hs = hu as usize;
                    // SAFETY: lx < lx + half < w and ly < ly + half < h, so every index is
                    // below w · h = bytes.len().
                    unsafe {
                        part[0] += *bytes.get_unchecked(i) as u32;
                        part[1] += *bytes.get_unchecked(j) as u32;
                        part[2] += *bytes.get_unchecked(i + hs) as u32;
                        part[3] += *bytes.get_unchecked(j + hs) as u32;
                    }
                } else {
                    part[0] += at(lx, ly);
                    part[1] += at(lx, lyh);
                    part[2] += at(lxh, ly);
                    part[3] += at(lxh, lyh);
                }
            }
            part
        })
    }

    /// This level with each window widened by `g` cells on every side: the maximum of the
    /// bytes at (x ± g, y ± g). A window [x, x + 2ⁱ) widened is [x − g, x + 2ⁱ + g), the
    /// union of the windows from x − g and from x + g (for 2g ≤ 2ⁱ).
    fn widened(&self, g: i32, outside: u8) -> Level {
        let extent = (self.x0 - g, self.y0 - g, self.w + 2 * g, self.h + 2 * g);
        self.max_of_four(extent, (-g, g), outside)
    }

    /// Over the cells [x0, x0 + w) × [y0, y0 + h), the maximum of the four bytes at
    /// (x + a, y + b) for a, b ∈ {lo, hi}: a window's maximum as that of four overlapping
    /// windows. Both the stack's next level and the widened levels are built this way.
    fn max_of_four(
        &self,
        (x0, y0, w, h): (i32, i32, i32, i32),
        (lo, hi): (i32, i32),
        outside: u8,
    ) -> Level {
        let mut cells = vec![0u8; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let (ix, iy) = (x0 + x, y0 + y);
                cells[(y * w + x) as usize] = self
                    .get(ix + lo, iy + lo, outside)
                    .max(self.get(ix + hi, iy + lo, outside))
                    .max(self.get(ix + lo, iy + hi, outside))
                    .max(self.get(ix + hi, iy + hi, outside));
            }
        }
        Level {
            x0,
            y0,
            w,
            h,
            cells,
            pairs: None,
        }
    }

    /// Packs the bytes into [`Level::pairs`] for children half = 2^level apart.
    fn with_pairs(mut self, half: i32, outside: u8) -> Self {
        let (x0, y0) = (self.x0 - half, self.y0 - half);
        let (w, h) = (self.w + 2 * half, self.h + half);
        let mut packed = Vec::with_capacity((w * h) as usize);
        for iy in y0..y0 + h {
            for ix in x0..x0 + w {
                packed.push(u16::from_le_bytes([
                    self.get(ix, iy, outside),
                    self.get(ix, iy + half, outside),
                ]));
            }
        }
        self.pairs = Some(Pairs {
            x0,
            y0,
            w,
            h,
            packed,
            half: half as u32,
            outside: u32::from_le_bytes([outside; 4]),
        });
        self.cells = Vec::new();
        self
    }

    /// The byte at (lx, ly) counted from the level's corner, in the `cells` layout;
    /// `outside` beyond the level (negative coordinates wrap to large ones).
    #[inline]
    fn cell(&self, lx: u32, ly: u32, outside: u8) -> u8 {
        let (w, h) = (self.w as u32, self.h as u32);
        if lx < w && ly < h {
            self.cells[(ly * w + lx) as usize]
        } else {
            outside
        }
    }

    /// The byte of cell (ix, iy), from whichever layout holds it.
    #[inline]
    fn get(&self, ix: i32, iy: i32, outside: u8) -> u8 {
        let (x, y) = ((ix - self.x0) as u32, (iy - self.y0) as u32);
        match &self.pairs {
            None => self.cell(x, y, outside),
            Some(_) if x >= self.w as u32 || y >= self.h as u32 => outside,
            // The level lies inside the pairs' raster; a cell is its pair's first byte.
            Some(q) => q.packed[((iy - q.y0) * q.w + (ix - q.x0)) as usize] as u8,
        }
    }
}

impl Pairs {
    /// [`Level::sum4`] with two loads per point, in one row. The children's sums run in two
    /// registers, 0 and 2 in the even bytes' 16-bit lanes, 1 and 3 in the odd ones', and are
    /// added to the totals after each chunk.
    #[inline(always)]
    fn sum4(
        &self,
        cells: &[(i32, i32)],
        (dx, dy): (i32, i32),
        wanted: [bool; 4],
        limit: u64,
        parent: Parent<'_>,
        out: &mut [u32],
    ) -> [u32; 4] {
        const LANES: u32 = 0x00FF_00FF;
        let (ox, oy) = (dx - self.x0, dy - self.y0);
        let (w, h) = (self.w as u32, self.h as u32);
        let half = self.half as usize;
        // Where a point's first pair may lie: its second is `half` further along the row.
        let first_w = w - self.half;
        let packed = self.packed.as_slice();
        debug_assert_eq!(packed.len(), (w * h) as usize);
        // The pairs `half` cells along the row: a point's second load.
        let upper = &packed[half.min(packed.len())..];
        sum4_chunks(cells, wanted, limit, parent, out, |chunk| {
            let (mut even, mut odd) = (0u32, 0u32);
            for &(x, y) in chunk {
                let (lx, ly) = ((x + ox) as u32, (y + oy) as u32);
                let q = if lx < first_w && ly < h {
                    let i = (ly * w + lx) as usize;
                    // SAFETY: lx + half < w and ly < h, so i + half < w · h = packed.len().
                    let (a, b) = unsafe { (*packed.get_unchecked(i), *upper.get_unchecked(i)) };
                    a as u32 | (b as u32) << 16
                } else {
                    self.outside
                };
                even += q & LANES;
                odd += (q >> 8) & LANES;
            }
            [even & 0xFFFF, odd & 0xFFFF, even >> 16, odd >> 16]
        })
    }
}

/// The chunk loop of [`Level::sum`]: `part` sums one chunk; the stop is at 255 per point left.
#[inline(always)]
fn sum_chunks(
    cells: &[(i32, i32)],
    limit: u64,
    chunks: &mut [u32],
    mut part: impl FnMut(&[(i32, i32)]) -> u32,
) -> u32 {
    let mut sum = 0u32;
    let mut left = cells.len() as u64;
    for (chunk, out) in cells.chunks(CHUNK).zip(chunks.iter_mut()) {
        *out = part(chunk);
        sum += *out;
        left -= chunk.len() as u64;
        if sum as u64 + 255 * left <= limit {
            return sum;
        }
    }
    sum
}

/// The chunk loop of [`Level::sum4`]: `part` sums one chunk for the four children; the stop
/// is at the parent's sum over the chunks left.
#[inline(always)]
fn sum4_chunks(
    cells: &[(i32, i32)],
    wanted: [bool; 4],
    limit: u64,
    parent: Parent<'_>,
    out: &mut [u32],
    mut part: impl FnMut(&[(i32, i32)]) -> [u32; 4],
) -> [u32; 4] {
    let n = parent.chunks.len();
    let mut s = [0u32; 4];
    let mut rest = parent.sum;
    for (j, chunk) in cells.chunks(CHUNK).enumerate() {
        let p = part(chunk);
        for c in 0..4 {
            out[c * n + j] = p[c];
            s[c] += p[c];
        }
        rest -= parent.chunks[j] as u64;
        if (0..4).all(|c| !wanted[c] || s[c] as u64 + rest <= limit) {
            return s;
        }
    }
    s
}

/// The candidate whose children are scored: its exact byte sum and its chunk sums.
#[derive(Clone, Copy, Debug)]
struct Parent<'a> {
    sum: u64,
    chunks: &'a [u32],
}

/// The precomputation grids of one submap.
#[derive(Clone, Debug)]
pub struct PrecomputationStack {
    levels: Vec<Level>,
    /// Level i with each window widened by [`group_spread`]`(i)` cells on every side (empty
    /// where that is 0): at a rotation's cells it bounds the rotations within that many
    /// angular steps of it (see [`grouped_search`]).
    widened: Vec<Level>,
    resolution: f64,
    /// Byte of cells outside the grid (the unknown probability).
    outside: u8,
}

impl PrecomputationStack {
    /// Builds `depth` levels from layer 0 of a grid; unobserved cells read as `unknown`.
    pub fn new(grid: &GridView<'_>, unknown: f32, depth: u32) -> Self {
        Self::new_within(grid, unknown, depth, None)
    }

    /// The stack one search from `initial` with options `o` can read, for a matcher that
    /// searches a grid once: level 0 only over the cells a candidate of the window scores
    /// (every rotated, discretised point shifted by up to the window's offsets), and no more
    /// levels than the window uses (2^(depth−1) no wider than the window's 2·n + 1 cells, n
    /// the window's half-width in cells). Branch and bound finds the same pose on this stack
    /// as on the whole grid's: every candidate's exact score reads only those cells, and a
    /// level's maxima over fewer cells still bound every candidate below it.
    pub fn for_search(
        grid: &GridView<'_>,
        unknown: f32,
        depth: u32,
        points: &[Point],
        initial: &Pose2,
        o: &BnbOptions,
    ) -> Self {
        let s = discretize_at(grid.resolution(), points, initial, o);
        let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        for &(x, y) in s.scans.iter().flatten() {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        let bounds = (x0 <= x1).then(|| {
            (
                x0.saturating_sub(s.n_lin),
                y0.saturating_sub(s.n_lin),
                x1.saturating_add(s.n_lin + 1),
                y1.saturating_add(s.n_lin + 1),
            )
        });
        let width = 2 * s.n_lin as i64 + 1;
        let mut useful = 1u32;
        while useful < 31 && (1i64 << (useful - 1)) < width {
            useful += 1;
        }
        Self::new_within(
            grid,
            unknown,
            depth.min(useful),
            bounds.or(Some((0, 0, 0, 0))),
        )
    }

    /// [`PrecomputationStack::new`] over the written cells inside `bounds` (x0, y0, x1, y1,
    /// exclusive ends) only, or all of them.
    fn new_within(
        grid: &GridView<'_>,
        unknown: f32,
        depth: u32,
        bounds: Option<(i32, i32, i32, i32)>,
    ) -> Self {
        let outside = to_byte(unknown);
        let resolution = grid.resolution();
        let written = grid
            .written_bounds()
            .and_then(|(bx0, by0, bx1, by1)| match bounds {
                None => Some((bx0, by0, bx1, by1)),
                Some((x0, y0, x1, y1)) => {
                    let b = (bx0.max(x0), by0.max(y0), bx1.min(x1), by1.min(y1));
                    (b.0 < b.2 && b.1 < b.3).then_some(b)
                }
            });
        let Some((bx0, by0, bx1, by1)) = written else {
            return PrecomputationStack {
                levels: Vec::new(),
                widened: Vec::new(),
                resolution,
                outside,
            };
        };
        let (w, h) = (bx1 - bx0, by1 - by0);
        let dense = DenseWindow::new(grid, unknown, bx0, by0, bx1, by1);
        let cells: Vec<u8> = dense.cells[..(w * h) as usize]
            .iter()
            .map(|&p| to_byte(p))
            .collect();
        let mut levels = vec![Level {
            x0: bx0,
            y0: by0,
            w,
            h,
            cells,
            pairs: None,
        }];
        for i in 1..depth.max(1) {
            let prev = levels.last().expect("level 0 exists");
            let half = 1i32 << (i - 1);
            // Window [x, x + 2ⁱ) is two windows of 2ⁱ⁻¹: from x and from x + 2ⁱ⁻¹.
            let extent = (prev.x0 - half, prev.y0 - half, prev.w + half, prev.h + half);
            let next = prev.max_of_four(extent, (0, half), outside);
            levels.push(next);
        }
        let top = levels.len() - 1;
        let widened = levels
            .iter()
            .enumerate()
            .map(|(i, level)| match group_spread(i) {
                0 => Level::default(),
                g if i == top => level.widened(g, outside),
                g => level.widened(g, outside).with_pairs(1 << i, outside),
            })
            .collect();
        // Children are scored on every level but the top.
        for (i, level) in levels
            .iter_mut()
            .enumerate()
            .take(top)
            .skip(FIRST_PAIRED_LEVEL)
        {
            *level = std::mem::take(level).with_pairs(1 << i, outside);
        }
        PrecomputationStack {
            levels,
            widened,
            resolution,
            outside,
        }
    }

    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    /// The score branch and bound gives the points at `pose` itself: the mean of their cells'
    /// bytes on level 0, as a probability (cells outside the stack read as the unknown
    /// probability). A search from `pose` scores this for its own candidate, so its answer
    /// never scores below it.
    pub fn score(&self, points: &[Point], pose: &Pose2) -> f64 {
        if points.is_empty() {
            return 0.0;
        }
        let res = self.resolution;
        let cells: Vec<(i32, i32)> = points
            .iter()
            .map(|&(px, py)| {
                let (x, y) = pose.transform_point(px, py);
                (floor_i32(x / res), floor_i32(y / res))
            })
            .collect();
        let sum = match self.levels.first() {
            Some(level) => cells
                .iter()
                .map(|&(x, y)| level.get(x, y, self.outside) as u64)
                .sum(),
            None => self.outside as u64 * cells.len() as u64,
        };
        to_score(sum, points.len())
    }

    /// Bytes held, for the run report.
    pub fn bytes(&self) -> usize {
        self.levels
            .iter()
            .chain(&self.widened)
            .map(|l| l.cells.len() + l.pairs.as_ref().map_or(0, |q| 2 * q.packed.len()))
            .sum()
    }

    /// A candidate's byte sum on `level`, exact when it exceeds `limit`, and its chunk sums
    /// (see [`Level::sum`]).
    #[inline]
    fn sum(
        &self,
        level: usize,
        cells: &[(i32, i32)],
        at: (i32, i32),
        limit: u64,
        chunks: &mut [u32],
    ) -> u64 {
        self.levels[level].sum(cells, at, self.outside, limit, chunks) as u64
    }
}

/// Search window and acceptance of a branch-and-bound match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BnbOptions {
    pub linear_search_window: f64,
    pub angular_search_window: f64,
    pub min_score: f64,
}

/// The rotated, discretised scans of a search (`GenerateRotatedScans` + `DiscretizeScans`).
struct Search {
    step: f64,
    n_ang: i32,
    n_lin: i32,
    scans: Vec<Vec<(i32, i32)>>,
    /// Whether no point's cell moves by more than one on either axis from one rotation to
    /// the next, so that rotations k steps apart lie within k cells of each other: what the
    /// grouped search relies on. The angular step makes it so (the farthest point moves by
    /// less than a cell); it is measured, not assumed.
    steps_within_a_cell: bool,
}

fn discretize(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
) -> Search {
    discretize_at(stack.resolution, points, initial, o)
}

fn discretize_at(res: f64, points: &[Point], initial: &Pose2, o: &BnbOptions) -> Search {
    let step = angular_step(points, res);
    let n_ang = (o.angular_search_window / step).ceil() as i32;
    let n_lin = (o.linear_search_window / res).ceil() as i32;
    let scans: Vec<Vec<(i32, i32)>> = (-n_ang..=n_ang)
        .map(|k| {
            let p = Pose2::new(initial.x, initial.y, initial.theta + k as f64 * step);
            points
                .iter()
                .map(|&(px, py)| {
                    let (x, y) = p.transform_point(px, py);
                    (floor_i32(x / res), floor_i32(y / res))
                })
                .collect()
        })
        .collect();
    let steps_within_a_cell = scans.windows(2).all(|w| {
        w[0].iter()
            .zip(&w[1])
            .all(|(a, b)| (a.0 - b.0).abs() <= 1 && (a.1 - b.1).abs() <= 1)
    });
    Search {
        step,
        n_ang,
        n_lin,
        scans,
        steps_within_a_cell,
    }
}

/// A candidate: rotated scan index, offsets in cells, and its score as a byte sum.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Candidate {
    scan: usize,
    dx: i32,
    dy: i32,
    sum: u64,
    /// Where its chunk sums start in the search's [`Chunks`] (valid while its parent's
    /// children are searched).
    chunks: usize,
}

/// The chunk sums of the candidates a search holds, as a stack: the top level's first, then
/// four children's per level of the branch being searched.
struct Chunks {
    /// Chunks per candidate.
    n: usize,
    sums: Vec<u32>,
    /// A top-level candidate's chunk sums while it is scored, before it is kept or dropped.
    scratch: Vec<u32>,
}

/// Sorts by score, best first; ties in (scan, dx, dy) order so the search is deterministic.
fn sort_candidates(c: &mut [Candidate]) {
    c.sort_by(|a, b| {
        b.sum
            .cmp(&a.sum)
            .then(a.scan.cmp(&b.scan))
            .then(a.dx.cmp(&b.dx))
            .then(a.dy.cmp(&b.dy))
    });
}

/// The result of a match: the pose and its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BnbMatch {
    pub pose: Pose2,
    pub score: f64,
}

fn to_pose(s: &Search, initial: &Pose2, res: f64, scan: usize, dx: i32, dy: i32) -> Pose2 {
    let k = scan as i32 - s.n_ang;
    Pose2::new(
        initial.x + dx as f64 * res,
        initial.y + dy as f64 * res,
        normalize_angle(initial.theta + k as f64 * s.step),
    )
}

/// Branch and bound around `initial` (grid frame): the best pose whose score exceeds
/// `min_score`, or None.
pub fn match_bnb(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
) -> Option<BnbMatch> {
    search_bnb(stack, points, initial, o).0
}

/// [`match_bnb`], and how many candidates it scored, also when none exceeded `min_score`.
pub fn search_bnb(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
) -> (Option<BnbMatch>, u64) {
    search(stack, points, initial, o, Rotations::Grouped)
}

/// Whether branch and bound bounds groups of rotations ([`grouped_search`]) or runs
/// Cartographer's search over offsets alone ([`plain_search`]): the second where a rotation
/// step moves a cell by more than one, and in tests.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Rotations {
    Grouped,
    #[cfg_attr(not(test), allow(dead_code))]
    OneByOne,
}

/// Window scales of [`search_bnb_nearest`]'s second search, smallest first: the guess alone,
/// then 1/64 of the window up to half of it.
const NEAREST_SCALES: [f64; 7] = [0.0, 1.0 / 64.0, 1.0 / 32.0, 1.0 / 16.0, 0.125, 0.25, 0.5];

/// [`search_bnb`] for a matcher that searches around a guess: the best score of the window,
/// and among the poses that score within `tolerance` of it, one near `initial` rather than
/// the first in (rotation, x, y) order. Such poses are looked for in windows around
/// `initial` scaled by 0 (the initial pose alone), 1/64, 1/32, …, 1/2 of the window (linear
/// and angular alike), the smallest that holds one deciding; in it the best pose wins, ties
/// going to the smallest key as in [`search_bnb`]. With `tolerance` 0 only exact ties move.
///
/// Where a scan fits many poses alike (a corridor, the wide walls of a blended map, a score
/// quantised to bytes), [`search_bnb`] returns the window's corner among them: right for loop
/// closure, which has no guess to prefer, but a step along the corridor for a local matcher
/// at every scan. The evaluations count every search.
pub fn search_bnb_nearest(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
    tolerance: f64,
) -> (Option<BnbMatch>, u64) {
    let (found, mut evaluations) = search_above(
        stack,
        points,
        initial,
        o,
        Rotations::Grouped,
        min_sum(o, points.len()),
    );
    let Some((best, sum)) = found else {
        return (None, evaluations);
    };
    let slack =
        (tolerance.max(0.0) * 255.0 / (MAX_P - MIN_P) as f64 * points.len() as f64).floor() as u64;
    // A pose within the tolerance beats this (and min_score: it never drops below).
    let bar = (sum - 1)
        .saturating_sub(slack)
        .max(min_sum(o, points.len()));
    for f in NEAREST_SCALES {
        let inner = BnbOptions {
            linear_search_window: o.linear_search_window * f,
            angular_search_window: o.angular_search_window * f,
            min_score: o.min_score,
        };
        let (near, n) = search_above(stack, points, initial, &inner, Rotations::Grouped, bar);
        evaluations += n;
        if let Some((m, _)) = near {
            return (Some(m), evaluations);
        }
    }
    (Some(best), evaluations)
}

/// `min_score` as a byte sum over `n` points, which a candidate must beat strictly.
fn min_sum(o: &BnbOptions, n: usize) -> u64 {
    (((o.min_score - MIN_P as f64) * 255.0 / (MAX_P - MIN_P) as f64) * n as f64)
        .max(0.0)
        .floor() as u64
}

fn search(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
    rotations: Rotations,
) -> (Option<BnbMatch>, u64) {
    let (found, evaluations) = search_above(
        stack,
        points,
        initial,
        o,
        rotations,
        min_sum(o, points.len()),
    );
    (found.map(|(m, _)| m), evaluations)
}

/// The search for the best candidate whose byte sum beats `min_sum`: the match and its sum.
fn search_above(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
    rotations: Rotations,
    min_sum: u64,
) -> (Option<(BnbMatch, u64)>, u64) {
    if points.is_empty() || stack.depth() == 0 {
        return (None, 0);
    }
    let s = discretize(stack, points, initial, o);
    let n = points.len();
    let mut best = Best {
        sum: min_sum,
        key: None,
    };
    let mut chunks = Chunks {
        n: n.div_ceil(CHUNK),
        sums: Vec::new(),
        scratch: vec![0; n.div_ceil(CHUNK)],
    };
    let mut evaluations = 0u64;
    if rotations == Rotations::Grouped && s.steps_within_a_cell {
        grouped_search(stack, &s, &mut best, &mut chunks, &mut evaluations);
    } else {
        plain_search(stack, &s, &mut best, &mut chunks, &mut evaluations);
    }
    let found = best.key.map(|(scan, dx, dy)| {
        let m = BnbMatch {
            pose: to_pose(&s, initial, stack.resolution, scan, dx, dy),
            score: to_score(best.sum, n),
        };
        (m, best.sum)
    });
    (found, evaluations)
}

/// A candidate's place in the order that breaks ties: rotated scan index, then dx, then dy,
/// the order [`match_exhaustive`] enumerates them in.
type Key = (usize, i32, i32);

/// The best candidate found so far: its byte sum and key, or `min_sum` and None.
///
/// Ties go to the smallest key. Cartographer returns the first candidate of equal score
/// that its depth-first order reaches, an order that rests on an unstable sort and is
/// therefore unspecified among ties; the smallest key is a rule that any search order
/// reaches, the exhaustive one included. So a node whose bound only equals the best sum
/// is still searched if the smallest key it covers is below the best's.
#[derive(Clone, Copy, Debug)]
struct Best {
    sum: u64,
    key: Option<Key>,
}

impl Best {
    /// Whether a node with bound `sum`, covering keys from `first` up, may hold a better
    /// candidate.
    #[inline]
    fn may_improve(&self, sum: u64, first: Key) -> bool {
        sum > self.sum || (sum == self.sum && self.key.is_some_and(|k| first < k))
    }

    /// The bar children are scored against: a child at or below it cannot improve. Exact
    /// sums are needed down to the best sum itself once a candidate is held (a tie with a
    /// smaller key wins).
    #[inline]
    fn bar(&self) -> u64 {
        match self.key {
            Some(_) => self.sum - 1,
            None => self.sum,
        }
    }

    #[inline]
    fn offer(&mut self, sum: u64, key: Key) {
        if self.may_improve(sum, key) {
            *self = Best {
                sum,
                key: Some(key),
            };
        }
    }
}

/// Cartographer's search (`FastCorrelativeScanMatcher2D::BranchAndBound`): every rotation's
/// top-level candidates, then depth first over offsets, children in order of their bounds.
fn plain_search(
    stack: &PrecomputationStack,
    s: &Search,
    best: &mut Best,
    chunks: &mut Chunks,
    evaluations: &mut u64,
) {
    let top = stack.depth() - 1;
    let mut candidates = Vec::new();
    for scan in 0..s.scans.len() {
        let level = &stack.levels[top];
        score_top(
            stack,
            level,
            s,
            scan,
            best,
            chunks,
            evaluations,
            |dx, dy, sum, at| {
                candidates.push(Candidate {
                    scan,
                    dx,
                    dy,
                    sum,
                    chunks: at,
                })
            },
        );
    }
    sort_candidates(&mut candidates);
    branch(stack, s, &candidates, top, best, chunks, evaluations);
}

/// Scores on `level` (the top level, or the top widened) the cells of rotated scan `scan`
/// at every top-level offset of the search window: every 2^top cells from −n_lin up to n_lin
/// on both axes, dy varying fastest, as Cartographer enumerates them. Candidates at or below
/// the best sum are never expanded; `keep(dx, dy, sum, chunk offset)` receives the others,
/// their chunk sums pushed onto `chunks`. Shared by both searches, as [`score_children`] is.
#[allow(clippy::too_many_arguments)]
fn score_top(
    stack: &PrecomputationStack,
    level: &Level,
    s: &Search,
    scan: usize,
    best: &Best,
    chunks: &mut Chunks,
    evaluations: &mut u64,
    mut keep: impl FnMut(i32, i32, u64, usize),
) {
    let stride = 1usize << (stack.depth() - 1);
    let axis = || (-s.n_lin..=s.n_lin).step_by(stride);
    let cells = &s.scans[scan];
    for dx in axis() {
        for dy in axis() {
            *evaluations += 1;
            let limit = best.sum;
            let sum = level.sum(cells, (dx, dy), stack.outside, limit, &mut chunks.scratch);
            if sum as u64 > limit {
                let at = chunks.sums.len();
                chunks.sums.extend_from_slice(&chunks.scratch);
                keep(dx, dy, sum as u64, at);
            }
        }
    }
}

/// A node of the grouped search: the rotated scans lo..=hi (each within `mid`'s spread on
/// its level, see [`group_spread`]) at the offsets of a level's window from (dx, dy), and
/// its bound: the byte sum of `mid`'s cells on the widened level (or, for one scan, on the
/// level itself).
#[derive(Clone, Copy, Debug)]
struct GroupNode {
    lo: usize,
    hi: usize,
    mid: usize,
    dx: i32,
    dy: i32,
    sum: u64,
    chunks: usize,
}

fn sort_group_nodes(c: &mut [GroupNode]) {
    c.sort_unstable_by(|a, b| {
        b.sum
            .cmp(&a.sum)
            .then(a.lo.cmp(&b.lo))
            .then(a.dx.cmp(&b.dx))
            .then(a.dy.cmp(&b.dy))
    });
}

/// Branch and bound over rotations as well as offsets. A node covers up to 2 · spread + 1
/// rotations; rotations k steps apart lie within k cells of each other
/// ([`Search::steps_within_a_cell`]), so the middle rotation's sum on the level widened by
/// the spread bounds them all. A node's children halve its rotations and its offsets. Every
/// child's region per point lies inside its parent's, so children stop early against their
/// parent's chunks as in [`branch`]. The answer is the plain search's: both find the largest
/// sum and, among equal sums, the smallest key ([`Best`]). Searches where nothing beats
/// `min_score` (most of them on FR079 and Intel) prune the most here.
fn grouped_search(
    stack: &PrecomputationStack,
    s: &Search,
    best: &mut Best,
    chunks: &mut Chunks,
    evaluations: &mut u64,
) {
    let top = stack.depth() - 1;
    let g = group_spread(top) as usize;
    let last = s.scans.len() - 1;
    let mut nodes = Vec::new();
    let mut lo = 0;
    while lo <= last {
        let hi = (lo + 2 * g).min(last);
        let mid = (lo + g).min(hi);
        let level = if lo == hi {
            &stack.levels[top]
        } else {
            &stack.widened[top]
        };
        score_top(
            stack,
            level,
            s,
            mid,
            best,
            chunks,
            evaluations,
            |dx, dy, sum, at| {
                nodes.push(GroupNode {
                    lo,
                    hi,
                    mid,
                    dx,
                    dy,
                    sum,
                    chunks: at,
                })
            },
        );
        lo = hi + 1;
    }
    sort_group_nodes(&mut nodes);
    grouped_branch(stack, s, &nodes, top, best, chunks, evaluations);
}

/// The rotation groups of a node's children, one level down (spread `g` there): its two
/// halves, each with the middle nearest its parent's that keeps the half within `g`; or,
/// where `g` is 0, its single rotations (at most three: the spread halves level by level).
fn split_rotations(c: &GroupNode, g: i32) -> ([(usize, usize, usize); 3], usize) {
    let mut parts = [(c.lo, c.lo, c.lo); 3];
    if c.lo == c.hi {
        return (parts, 1);
    }
    if g == 0 {
        let n = c.hi - c.lo + 1;
        assert!(n <= 3, "a group of {n} rotations split into single ones");
        for (k, part) in parts.iter_mut().enumerate().take(n) {
            *part = (c.lo + k, c.lo + k, c.lo + k);
        }
        return (parts, n);
    }
    let g = g as usize;
    let mut k = 0;
    if c.mid > c.lo {
        parts[k] = (
            c.lo,
            c.mid - 1,
            c.mid.saturating_sub(g).clamp(c.lo, c.mid - 1),
        );
        k += 1;
    }
    parts[k] = (c.mid, c.hi, (c.mid + g).min(c.hi));
    (parts, k + 1)
}

/// Scores on `level` (one below the parent's) the children of a candidate at (dx, dy) with
/// byte sum `sum` and chunk sums at `parent_chunks`, the cells of one rotated scan: the four
/// offsets of half the parent's window inside the search window, in (dx, dy) order as
/// Cartographer generates them. Their chunk sums are appended to `chunks`, and `keep(dx, dy,
/// sum, chunk offset)` receives each child above `bar`. Shared by [`branch`] and
/// [`grouped_branch`]; inlined into both, as the children's sums are.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn score_children(
    stack: &PrecomputationStack,
    level: &Level,
    cells: &[(i32, i32)],
    (dx, dy, sum, parent_chunks): (i32, i32, u64, usize),
    depth: usize,
    n_lin: i32,
    bar: u64,
    chunks: &mut Chunks,
    evaluations: &mut u64,
    mut keep: impl FnMut(i32, i32, u64, usize),
) {
    let half = 1i32 << (depth - 1);
    let (x_in, y_in) = (dx + half <= n_lin, dy + half <= n_lin);
    let wanted = [true, y_in, x_in, x_in && y_in];
    let n = chunks.n;
    let at = chunks.sums.len();
    chunks.sums.resize(at + 4 * n, 0);
    let (held, out) = chunks.sums.split_at_mut(at);
    let parent = Parent {
        sum,
        chunks: &held[parent_chunks..parent_chunks + n],
    };
    let sums = level.sum4(
        cells,
        (dx, dy),
        half,
        wanted,
        stack.outside,
        bar,
        parent,
        out,
    );
    for (i, (ox, oy)) in [(0, 0), (0, half), (half, 0), (half, half)]
        .into_iter()
        .enumerate()
    {
        if wanted[i] {
            *evaluations += 1;
            if sums[i] as u64 > bar {
                keep(dx + ox, dy + oy, sums[i] as u64, at + i * n);
            }
        }
    }
}

fn grouped_branch(
    stack: &PrecomputationStack,
    s: &Search,
    nodes: &[GroupNode],
    depth: usize,
    best: &mut Best,
    chunks: &mut Chunks,
    evaluations: &mut u64,
) {
    for &c in nodes {
        if c.sum < best.sum {
            break;
        }
        if !best.may_improve(c.sum, (c.lo, c.dx, c.dy)) {
            continue;
        }
        if depth == 0 {
            // A single rotation on level 0: the exact sum.
            best.offer(c.sum, (c.lo, c.dx, c.dy));
            continue;
        }
        let base = chunks.sums.len();
        let (parts, n_parts) = split_rotations(&c, group_spread(depth - 1));
        let mut children = [c; 12];
        let mut k = 0;
        for &(lo, hi, mid) in &parts[..n_parts] {
            let level = if lo == hi {
                &stack.levels[depth - 1]
            } else {
                &stack.widened[depth - 1]
            };
            let parent = (c.dx, c.dy, c.sum, c.chunks);
            score_children(
                stack,
                level,
                &s.scans[mid],
                parent,
                depth,
                s.n_lin,
                best.bar(),
                chunks,
                evaluations,
                |dx, dy, sum, at| {
                    children[k] = GroupNode {
                        lo,
                        hi,
                        mid,
                        dx,
                        dy,
                        sum,
                        chunks: at,
                    };
                    k += 1;
                },
            );
        }
        let children = &mut children[..k];
        sort_group_nodes(children);
        grouped_branch(stack, s, children, depth - 1, best, chunks, evaluations);
        chunks.sums.truncate(base);
    }
}

/// Cartographer's depth-first search over offsets, one rotated scan per candidate, children
/// in order of their bounds.
fn branch(
    stack: &PrecomputationStack,
    s: &Search,
    candidates: &[Candidate],
    depth: usize,
    best: &mut Best,
    chunks: &mut Chunks,
    evaluations: &mut u64,
) {
    for &c in candidates {
        if c.sum < best.sum {
            break;
        }
        if !best.may_improve(c.sum, (c.scan, c.dx, c.dy)) {
            continue;
        }
        if depth == 0 {
            best.offer(c.sum, (c.scan, c.dx, c.dy));
            continue;
        }
        let base = chunks.sums.len();
        // Only the children above the bar are searched (a pruned one could not win), so only
        // they are kept and sorted.
        let mut children = [c; 4];
        let mut k = 0;
        let parent = (c.dx, c.dy, c.sum, c.chunks);
        let level = &stack.levels[depth - 1];
        score_children(
            stack,
            level,
            &s.scans[c.scan],
            parent,
            depth,
            s.n_lin,
            best.bar(),
            chunks,
            evaluations,
            |dx, dy, sum, at| {
                children[k] = Candidate {
                    scan: c.scan,
                    dx,
                    dy,
                    sum,
                    chunks: at,
                };
                k += 1;
            },
        );
        let children = &mut children[..k];
        sort_candidates(children);
        branch(stack, s, children, depth - 1, best, chunks, evaluations);
        chunks.sums.truncate(base);
    }
}

/// Scores every candidate of the window on level 0: what branch and bound must agree with.
/// Returns every pose of the best score in the order of their keys ([`Key`]); the first is
/// the one branch and bound returns.
pub fn match_exhaustive(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
) -> Option<(Vec<Pose2>, f64)> {
    if points.is_empty() || stack.depth() == 0 {
        return None;
    }
    let s = discretize(stack, points, initial, o);
    let mut scratch = vec![0u32; points.len().div_ceil(CHUNK)];
    let mut best_sum = 0u64;
    let mut best: Vec<Pose2> = Vec::new();
    for (scan, cells) in s.scans.iter().enumerate() {
        for dx in -s.n_lin..=s.n_lin {
            for dy in -s.n_lin..=s.n_lin {
                let sum = stack.sum(0, cells, (dx, dy), 0, &mut scratch);
                if sum > best_sum {
                    best_sum = sum;
                    best.clear();
                }
                if sum == best_sum {
                    best.push(to_pose(&s, initial, stack.resolution, scan, dx, dy));
                }
            }
        }
    }
    let score = to_score(best_sum, points.len());
    (score > o.min_score).then_some((best, score))
}

#[cfg(test)]
impl PrecomputationStack {
    /// Test access to the children sums of a level, scored against their parent on the level
    /// above, with the children's chunk sums.
    pub(crate) fn children_sums_for_test(
        &self,
        level: usize,
        cells: &[(i32, i32)],
        at: (i32, i32),
        wanted: [bool; 4],
        limit: u64,
    ) -> ([u32; 4], Vec<u32>) {
        let n = cells.len().div_ceil(CHUNK);
        let mut chunks = vec![0; n];
        let sum = self.sum(level + 1, cells, at, 0, &mut chunks);
        let parent = Parent {
            sum,
            chunks: &chunks,
        };
        let mut out = vec![0; 4 * n];
        let sums = self.levels[level].sum4(
            cells,
            at,
            1 << level,
            wanted,
            self.outside,
            limit,
            parent,
            &mut out,
        );
        (sums, out)
    }

    /// Test access to a single candidate's sum on a level.
    pub(crate) fn candidate_sum_for_test(
        &self,
        level: usize,
        cells: &[(i32, i32)],
        at: (i32, i32),
        limit: u64,
    ) -> u64 {
        let mut chunks = vec![0; cells.len().div_ceil(CHUNK)];
        self.sum(level, cells, at, limit, &mut chunks)
    }
}

#[cfg(test)]
/// Test access to the search without rotation groups (Cartographer's), and to whether a
/// search's consecutive rotations stay within a cell of each other.
pub(crate) fn search_one_by_one_for_test(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
) -> (Option<BnbMatch>, u64) {
    search(stack, points, initial, o, Rotations::OneByOne)
}

#[cfg(test)]
pub(crate) fn steps_within_a_cell_for_test(
    stack: &PrecomputationStack,
    points: &[Point],
    initial: &Pose2,
    o: &BnbOptions,
) -> bool {
    discretize(stack, points, initial, o).steps_within_a_cell
}

#[cfg(test)]
mod tests;
