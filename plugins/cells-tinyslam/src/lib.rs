/*!
Grid cell models of tinySLAM and of its improved variant.

- [`TinySlamBlend`] (`"tinyslam_blend"`): tinySLAM's map update (`ts_map_update` and
  `ts_map_laser_ray` in openslam_tinyslam `CoreSLAM.c`, the same code as BreezySLAM's
  `map_update` / `map_laser_ray` in `c/coreslam.c`). Every cell on a Bresenham ray is blended,
  `p ← (1 − α)·p + α·target`, toward a "V" wall profile `hole_width` wide around the hit.
- [`MeanProbability`] (`"mean_probability"`): slam-constructor's `MeanProbabilityCell`
  (`src/core/maps/naive_grid_cells.h`) fed by its `WallDistanceBlurringScanAdder`
  (`src/core/maps/grid_map_scan_adders.h`), the cell of Huletski et al. 2016's improved tinySLAM.

tinySLAM stores 0 = obstacle … 65500 = free in uint16 pixels; the framework stores the occupancy
probability `p = 1 − value / 65500`. The blend is affine, so it carries over exactly.

Both models trace their rays once more in `footprint`, with the very same arithmetic, so the
footprint holds exactly the tiles `integrate` writes.
*/

use slam_core::grid::{GridViewMut, TILE_SHIFT, TILE_SIDE, TileKey, cells_on_segment};
use slam_core::rounding::floor_to_i32;
use slam_core::scan::Beam;
use slam_core::stages::{CellLayout, CellModel};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory, normalize_angle};

/// A cell's coordinates within its tile are the low `TILE_SHIFT` bits of its own.
const TILE_MASK: i32 = TILE_SIDE - 1;

slam_core::params! {
    /// Parameters of the `tinyslam_blend` cell model.
    pub struct BlendParams {
        /// Blend rate α of a hit ray (unitless, of 1), multiplied by fusion's insertion
        /// quality. Default 50/256 ≈ 0.195: tinySLAM's `ts_map_update(…, 50, …)` call in
        /// `ts_iterative_map_building`, BreezySLAM's `map_quality = 50` (of 256).
        quality: f64 = 50.0 / 256.0, range(0.0, 1.0);
        /// Width of the "V" wall profile, metres: the ray ramps from free at hole_width/2
        /// before the hit to occupied at the hit and back to free hole_width/2 past it; hits
        /// closer than hole_width/2 are dropped. Default 0.6: tinySLAM's test programs'
        /// `hole_width` of 600 mm, BreezySLAM's `hole_width_mm = 600`.
        hole_width: f64 = 0.6, range(0.0, 10.0);
        /// Where a no-return ray ends, metres; 0 means at the scan's `range_max`. tinySLAM puts
        /// no-detection points at `distance_no_detection` (4000 mm for its URG-04LX), which is
        /// that laser's `range_max`, hence the default 0.
        no_return_range: f64 = 0.0, range(0.0, 1000.0);
        /// Rays traced per beam, step/span apart and centred on the beam (step: the median
        /// angle between consecutive beams), all with the beam's range. Default 3: tinySLAM
        /// builds its mapping scan with `ts_build_scan(…, 3)` (BreezySLAM `scan_init(span = 3)`);
        /// 1 traces each beam once.
        span: u32 = 3, range(1, 16);
    }
}

slam_core::params! {
    /// Parameters of the `mean_probability` cell model.
    pub struct MeanParams {
        /// Occupancy probability observed in a hit's cell. Default 0.95: slam-constructor's
        /// `tiny_slam_base.properties` (`slam/occupancy_estimator/base_occupied/prob`).
        occupied_prob: f64 = 0.95, range(0.5, 1.0);
        /// Occupancy probability observed in the cells a ray crosses. Default 0.01:
        /// slam-constructor's `tiny_slam_base.properties` (`…/base_empty/prob`).
        empty_prob: f64 = 0.01, range(0.0, 0.5);
        /// Wall blur, metres: ray cells closer than this to the hit's cell observe
        /// `occupied_prob · (1 − d²/blur²)` instead of `empty_prob` (only when the beam is longer
        /// than the blur). Negative: range-scaled, blur = |blur| · range² (range in metres).
        /// Default 0.5: slam-constructor's `tiny_slam_base.properties` (`slam/mapping/blur`).
        blur: f64 = 0.5, range(-10.0, 10.0);
        /// Beams longer than this are not inserted, metres; 0 = no limit. Default 0:
        /// slam-constructor's `slam/mapping/max_range` default (infinity).
        max_range: f64 = 0.0, range(0.0, 1000.0);
        /// Length of the free ray traced for a no-return beam, metres; 0 = the scan's
        /// `range_max`. A no-return says only that nothing was hit; tracing it to a far
        /// `range_max` (80 m in the benchmark logs) clears walls it passes through, e.g. where
        /// glass gives no echo. Cartographer's `missing_data_ray_length` is 5 m.
        no_return_range: f64 = 0.0, range(0.0, 1000.0);
    }
}

/// The cell of a world point: the same arithmetic as `GridGeometry::world_to_cell`.
#[inline]
fn cell_of(x: f64, y: f64, res: f64) -> (i32, i32) {
    (floor_to_i32(x / res), floor_to_i32(y / res))
}

#[inline]
fn tile_of(ix: i32, iy: i32) -> TileKey {
    TileKey {
        tx: ix >> TILE_SHIFT,
        ty: iy >> TILE_SHIFT,
    }
}

/// Collects the tiles of visited cells. Consecutive cells mostly share a tile, and the rays
/// of one scan fan out over the same tiles near the laser: a small table of recently seen
/// tiles keeps most repeats out of the list, which is sorted and deduplicated at the end
/// (the same set either way, so the same footprint).
struct TileCollector {
    keys: Vec<TileKey>,
    last: TileKey,
    seen: [TileKey; SEEN],
}

const SEEN: usize = 64;

impl TileCollector {
    fn new() -> Self {
        // A key no cell has (|ix| < 2^31 gives |tx| < 2^26), so the table starts empty.
        let none = TileKey {
            tx: i32::MIN,
            ty: i32::MIN,
        };
        TileCollector {
            keys: Vec::new(),
            last: none,
            seen: [none; SEEN],
        }
    }

    #[inline]
    fn visit(&mut self, ix: i32, iy: i32) {
        let k = tile_of(ix, iy);
        if k == self.last {
            return;
        }
        self.last = k;
        let slot = (k.tx.wrapping_mul(7) ^ k.ty) as usize % SEEN;
        if self.seen[slot] != k {
            self.seen[slot] = k;
            self.keys.push(k);
        }
    }

    fn finish(mut self) -> Vec<TileKey> {
        self.keys.sort_unstable();
        self.keys.dedup();
        self.keys
    }
}

/// Bresenham from cell `c1` to cell `c2` as tinySLAM's `ts_map_laser_ray` walks it: one cell
/// per step of the major axis. Calls `visit(ix, iy, k, n, h)` for k = 0..=n, where h counts the
/// major-axis steps from the hit cell `p` to the end (tinySLAM's `derrorv`).
fn bresenham(
    c1: (i32, i32),
    c2: (i32, i32),
    p: (i32, i32),
    mut visit: impl FnMut(i32, i32, i64, i64, i64),
) {
    let (dx, dy) = ((c2.0 - c1.0).abs() as i64, (c2.1 - c1.1).abs() as i64);
    let sx = if c2.0 > c1.0 { 1 } else { -1 };
    let sy = if c2.1 > c1.1 { 1 } else { -1 };
    // tinySLAM takes x as the major axis only when dx > dy.
    let x_major = dx > dy;
    let (n, m) = if x_major { (dx, dy) } else { (dy, dx) };
    let h = if x_major {
        (p.0 - c2.0).abs()
    } else {
        (p.1 - c2.1).abs()
    } as i64;
    let mut error = 2 * m - n;
    let (horiz, diago) = (2 * m, 2 * (m - n));
    let (mut x, mut y) = c1;
    for k in 0..=n {
        visit(x, y, k, n, h);
        if x_major {
            x += sx;
        } else {
            y += sy;
        }
        if error > 0 {
            if x_major {
                y += sy;
            } else {
                x += sx;
            }
            error += diago;
        } else {
            error += horiz;
        }
    }
}

/// Target occupancy of tinySLAM's "V" profile at step `k` of `n`, with `h` steps from the hit
/// to the end of the extended ray: free (0) until h steps before the hit, a linear ramp to
/// occupied (1) at the hit (step n − h), and back down to free at the end.
#[inline]
fn v_profile(k: i64, n: i64, h: i64) -> f64 {
    if h == 0 {
        // A hole narrower than a cell: only the hit cell is occupied (tinySLAM would divide
        // by zero here, BreezySLAM aborts).
        return if k == n { 1.0 } else { 0.0 };
    }
    let d = (k - n + h).abs();
    // `(1 − d/h).max(0)` without the division where it gives 0 (d ≥ h: d/h ≥ 1 exactly),
    // which is most of a ray: the same value bit for bit, a division per cell less.
    if d >= h {
        0.0
    } else {
        1.0 - d as f64 / h as f64
    }
}

/// Angular step between consecutive beams (median of the signed differences), for spreading
/// interpolated rays; 0 when it cannot be told.
fn beam_step(beams: &[Beam]) -> f64 {
    if beams.len() < 2 {
        return 0.0;
    }
    let mut d: Vec<f64> = beams
        .windows(2)
        .map(|w| {
            let a0 = (w[0].dir_y as f64).atan2(w[0].dir_x as f64);
            let a1 = (w[1].dir_y as f64).atan2(w[1].dir_x as f64);
            normalize_angle(a1 - a0)
        })
        .collect();
    d.sort_unstable_by(f64::total_cmp);
    d[d.len() / 2]
}

// ---------------------------------------------------------------- tinyslam_blend

/// tinySLAM's blended cell: one `occupancy` layer.
#[derive(Clone, Debug, PartialEq)]
pub struct TinySlamBlend {
    params: BlendParams,
}

impl TinySlamBlend {
    pub fn new(params: BlendParams) -> Self {
        TinySlamBlend { params }
    }

    pub fn params(&self) -> &BlendParams {
        &self.params
    }

    /// Every ray `integrate` traces, as the cells of its Bresenham line's ends and of its
    /// hit: `ray(start, end, hit cell, hit)` (`hit` false for a no-return).
    fn rays(
        &self,
        scan: &ScanView<'_>,
        pose: &Pose2,
        res: f64,
        mut ray: impl FnMut((i32, i32), (i32, i32), (i32, i32), bool),
    ) {
        let p = &self.params;
        let half = p.hole_width / 2.0;
        let (ox, oy) = scan.origin_in_world(pose);
        let c1 = cell_of(ox, oy, res);
        let span = p.span.max(1);
        let beams = scan.beams();
        // tinySLAM's `ts_build_scan` lays span·N rays evenly over the field of view, so the
        // rays of a beam sit around it, step/span apart. They are centred on the beam here:
        // rays only ahead of it (angle_i + j·step/span) would turn the map by a third of a
        // step against the matching scan at every insertion, and single-hypothesis mapping
        // turns that into a steady rotational drift.
        let sub = if span > 1 {
            beam_step(beams) / span as f64
        } else {
            0.0
        };
        let mid = (span - 1) as f64 / 2.0;
        let rot: Vec<(f64, f64)> = (0..span)
            .map(|j| (pose.theta + (j as f64 - mid) * sub).sin_cos())
            .collect();
        for b in beams {
            let range = if b.hit {
                // `ts_build_scan` keeps a hit only when its distance exceeds hole_width/2.
                if (b.range as f64) <= half {
                    continue;
                }
                b.range as f64
            } else if p.no_return_range > 0.0 {
                p.no_return_range
            } else {
                b.range as f64
            };
            if !(range.is_finite() && range > 0.0) {
                continue;
            }
            for &(s, c) in &rot {
                let (dx, dy) = (
                    c * b.dir_x as f64 - s * b.dir_y as f64,
                    s * b.dir_x as f64 + c * b.dir_y as f64,
                );
                let cp = cell_of(ox + range * dx, oy + range * dy, res);
                // `ts_map_update` extends every ray, no-returns included, by hole_width/2.
                let ext = range + half;
                let c2 = cell_of(ox + ext * dx, oy + ext * dy, res);
                ray(c1, c2, cp, b.hit);
            }
        }
    }
}

impl CellModel for TinySlamBlend {
    fn layout(&self) -> CellLayout {
        // tinySLAM initialises pixels to (TS_OBSTACLE + TS_NO_OBSTACLE) / 2: p = 0.5.
        CellLayout {
            names: vec!["occupancy".into()],
            defaults: vec![0.5],
        }
    }

    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        let mut tiles = TileCollector::new();
        self.rays(scan, pose, resolution, |c1, c2, cp, _| {
            bresenham(c1, c2, cp, |ix, iy, _, _, _| tiles.visit(ix, iy));
        });
        tiles.finish()
    }

    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> Result<()> {
        if grid.layers() < 1 {
            return Err(SlamError::new("tinyslam_blend needs an occupancy layer"));
        }
        if !pose.is_finite() {
            return Err(SlamError::new(format!(
                "cannot insert a scan at a non-finite pose {pose:?}"
            )));
        }
        let alpha = (self.params.quality * quality as f64).clamp(0.0, 1.0);
        // TS_NO_OBSTACLE points are integrated with quality / 4.
        let alpha_free = alpha / 4.0;
        let res = grid.resolution();
        let layers = grid.layers() as usize;
        // A ray at a time: first its cells' addresses (one tile lookup per tile the ray
        // crosses, each cell prefetched), then the blends in the ray's order. The map is far
        // larger than the caches (Intel: 9330 tiles, 36 MiB) and each cell of a long ray sits
        // on its own cache line, so the blends otherwise wait for one miss after another.
        // Within a ray every cell is visited once (Bresenham steps the major axis each time),
        // and rays are blended one after another as before: every cell sees the same
        // updates in the same order, bit for bit.
        let mut cells: Vec<(*mut f32, f64)> = Vec::new();
        self.rays(scan, pose, res, |c1, c2, cp, hit| {
            cells.clear();
            let mut key = tile_of(c1.0, c1.1);
            let mut tile = grid.tile_ptr_mut(key);
            bresenham(c1, c2, cp, |ix, iy, k, n, h| {
                let here = tile_of(ix, iy);
                if here != key {
                    key = here;
                    tile = grid.tile_ptr_mut(key);
                }
                // Cells outside the writable footprint are skipped: the store chose not to
                // let this scan change them.
                if tile.is_null() {
                    return;
                }
                let i = (((iy & TILE_MASK) << TILE_SHIFT) | (ix & TILE_MASK)) as usize * layers;
                // SAFETY: a writable tile holds layers·TILE_CELLS values and i < that.
                let cell = unsafe { tile.add(i) };
                prefetch(cell);
                // No-returns carry TS_NO_OBSTACLE, for which the ramp increment is 0.
                cells.push((cell, if hit { v_profile(k, n, h) } else { 0.0 }));
            });
            let a = if hit { alpha } else { alpha_free };
            for &(cell, target) in &cells {
                // SAFETY: `cell` points into a tile of `grid`, which this call borrows
                // mutably, and no reference to it is alive.
                unsafe {
                    let p = (1.0 - a) * *cell as f64 + a * target;
                    *cell = p.clamp(0.0, 1.0) as f32;
                }
            }
        });
        Ok(())
    }
}

/// Asks for the cache line of a cell about to be blended.
#[inline(always)]
fn prefetch(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint; it does not fault, whatever the address.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

// ---------------------------------------------------------------- mean_probability

/// The improved variant's mean-probability cell: layers `occupancy` and `weight_sum`.
///
/// `weight_sum` counts the observations (slam-constructor's `_n`; each has weight 1), and the
/// insertion quality q pulls an observation toward 0.5 before it is averaged in:
/// `p_obs = 0.5 + (p − 0.5)·q`, `occupancy ← (occupancy·(n − 1) + p_obs) / n`.
#[derive(Clone, Debug, PartialEq)]
pub struct MeanProbability {
    params: MeanParams,
}

impl MeanProbability {
    pub fn new(params: MeanParams) -> Self {
        MeanProbability { params }
    }

    pub fn params(&self) -> &MeanParams {
        &self.params
    }

    /// Walks every beam `integrate` inserts. `visit(ix, iy, observed occupancy)`.
    fn trace(
        &self,
        scan: &ScanView<'_>,
        pose: &Pose2,
        res: f64,
        mut visit: impl FnMut(i32, i32, f64),
    ) {
        let p = &self.params;
        let (ox, oy) = scan.origin_in_world(pose);
        let (s, c) = pose.theta.sin_cos();
        let robot = cell_of(ox, oy, res);
        for b in scan.beams() {
            let mut range = b.range as f64;
            if !b.hit && p.no_return_range > 0.0 {
                range = range.min(p.no_return_range);
            }
            if !(range.is_finite() && range >= 0.0) || (p.max_range > 0.0 && range > p.max_range) {
                continue;
            }
            let (dx, dy) = (
                c * b.dir_x as f64 - s * b.dir_y as f64,
                s * b.dir_x as f64 + c * b.dir_y as f64,
            );
            let (ex, ey) = (ox + range * dx, oy + range * dy);
            let obst = cell_of(ex, ey, res);
            let sq = |a: (i32, i32), b: (i32, i32)| {
                let (u, v) = ((a.0 - b.0) as f64, (a.1 - b.1) as f64);
                u * u + v * v
            };
            let obst_dist_sq = sq(robot, obst);
            // `blur_cell_dist`: in cells; no wall, no blur.
            let hole = if !b.hit {
                0.0
            } else if p.blur >= 0.0 {
                p.blur / res
            } else {
                -p.blur / res * range * range
            };
            let hole_sq = hole * hole;
            cells_on_segment(res, ox, oy, ex, ey, |ix, iy, last| {
                let obs = if last {
                    if b.hit { p.occupied_prob } else { p.empty_prob }
                } else {
                    let d_sq = sq((ix, iy), obst);
                    if d_sq < hole_sq && hole_sq < obst_dist_sq {
                        p.occupied_prob * (1.0 - d_sq / hole_sq)
                    } else {
                        p.empty_prob
                    }
                };
                visit(ix, iy, obs);
            });
        }
    }
}

impl CellModel for MeanProbability {
    fn layout(&self) -> CellLayout {
        CellLayout {
            names: vec!["occupancy".into(), "weight_sum".into()],
            defaults: vec![0.5, 0.0],
        }
    }

    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        let mut tiles = TileCollector::new();
        self.trace(scan, pose, resolution, |ix, iy, _| tiles.visit(ix, iy));
        tiles.finish()
    }

    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> Result<()> {
        if grid.layers() < 2 {
            return Err(SlamError::new(format!(
                "mean_probability needs the layers occupancy and weight_sum, the grid has {}",
                grid.layers()
            )));
        }
        if !pose.is_finite() {
            return Err(SlamError::new(format!(
                "cannot insert a scan at a non-finite pose {pose:?}"
            )));
        }
        let q = (quality as f64).clamp(0.0, 1.0);
        let res = grid.resolution();
        self.trace(scan, pose, res, |ix, iy, obs| {
            if let Some(cell) = grid.cell_mut(ix, iy) {
                let n = cell[1] as f64 + 1.0;
                let that = 0.5 + (obs - 0.5) * q;
                let p = (cell[0] as f64 * (n - 1.0) + that) / n;
                cell[0] = p.clamp(0.0, 1.0) as f32;
                cell[1] = n as f32;
            }
        });
        Ok(())
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<BlendParams>(
            StageKind::CellModel,
            "tinyslam_blend",
            env!("CARGO_PKG_VERSION"),
            "tinySLAM's cell: blend toward a hole-width V wall profile along Bresenham rays",
            |p, _seed| Ok(Stage::CellModel(Box::new(TinySlamBlend::new(p)))),
        ),
        factory::<MeanParams>(
            StageKind::CellModel,
            "mean_probability",
            env!("CARGO_PKG_VERSION"),
            "slam-constructor's mean-probability cell with wall blur (improved tinySLAM)",
            |p, _seed| Ok(Stage::CellModel(Box::new(MeanProbability::new(p)))),
        ),
    ]
}

#[cfg(test)]
mod tests;
