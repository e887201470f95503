/*!
Grid cell model `"probability_odds"`: Cartographer 2D's probability grid and its range-data
inserter (`mapping/2d/probability_grid_range_data_inserter_2d.cc`, `mapping/probability_values.cc`).

- A cell holds an occupancy probability in [`min_probability`, `max_probability`] (0.1 / 0.9,
  `kMinProbability` / `kMaxProbability`), quantised to Cartographer's 32767 levels (a uint16 with
  15 value bits; level 0 is "unknown", here the layer default 0.5).
- A hit multiplies the cell's odds by odds(`hit_probability`) (0.55), a miss by
  odds(`miss_probability`) (0.49); an unknown cell takes p_hit / p_miss. Both updates are lookup
  tables from level to level, as `ComputeLookupTableToApplyCorrespondenceCostOdds` builds them.
- Each cell changes at most once per scan, and hits win: hits are applied first and mark their
  cells (Cartographer's `kUpdateMarker`), then the free rays (`insert_free_space`) skip marked
  cells; the marks are removed at the end (`FinishUpdate`).
- Returns beyond `max_range` (30 m) become misses of `missing_data_ray_length` (5 m), as
  `LocalTrajectoryBuilder2D::AddRangeData` turns them; no-return beams are treated the same way.
  Rays are traced through every cell the segment crosses (`RayToPixelMask` at sub-pixel
  precision gives that set).
*/

use std::cell::Cell;

use slam_core::grid::{GridViewMut, TileKey, cells_on_segment, tiles_on_segment};
use slam_core::rounding::round_to_i64;
use slam_core::stages::{CellLayout, CellModel};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

slam_core::params! {
    /// Parameters of the `probability_odds` cell model.
    pub struct OddsParams {
        /// Probability a hit observes. Default 0.55: Cartographer 2D
        /// `probability_grid_range_data_inserter.hit_probability`.
        hit_probability: f64 = 0.55, range(0.5, 0.99);
        /// Probability a free ray observes. Default 0.49: `miss_probability`.
        miss_probability: f64 = 0.49, range(0.01, 0.5);
        /// Lower clamp of the cell probability. Default 0.1: `kMinProbability`.
        min_probability: f64 = 0.1, range(0.001, 0.5);
        /// Upper clamp of the cell probability. Default 0.9: `kMaxProbability`.
        max_probability: f64 = 0.9, range(0.5, 0.999);
        /// Whether rays mark the cells they cross as free. Default true: `insert_free_space`.
        insert_free_space: bool = true;
        /// Returns closer than this are dropped, metres. Default 0: trajectory_builder_2d `min_range`.
        min_range: f64 = 0.0, range(0.0, 100.0);
        /// Returns farther than this become misses, metres. Default 30: `max_range`.
        max_range: f64 = 30.0, range(0.1, 1000.0);
        /// Length of the free ray of a return beyond `max_range` and of a no-return beam,
        /// metres. Default 5: `missing_data_ray_length`.
        missing_data_ray_length: f64 = 5.0, range(0.0, 1000.0);
        /// Whether no-return beams (readings at or beyond the scan's `range_max`) are inserted
        /// as free rays of `missing_data_ray_length`. Default true (see docs/cartographer.md:
        /// cartographer_ros drops such readings before they reach the inserter).
        no_return_rays: bool = true;
    }
}

/// Number of value levels (Cartographer's 15-bit values 1..=32767; 0 is unknown).
const LEVELS: usize = 32767;
/// Held by a cell while a scan is inserted: marks it as already changed (`kUpdateMarker`).
const MARKER: f32 = -1.0;

/// Cartographer's odds cell model.
#[derive(Clone, Debug)]
pub struct ProbabilityOdds {
    params: OddsParams,
    /// `level_value[q]`: the probability of level q (index 0 unused).
    level_value: Vec<f32>,
    /// Level after a hit, indexed by level (0 = unknown).
    hit_table: Vec<u16>,
    miss_table: Vec<u16>,
}

/// Probability ↔ odds.
#[inline]
pub fn odds(p: f64) -> f64 {
    p / (1.0 - p)
}

#[inline]
pub fn probability_from_odds(o: f64) -> f64 {
    o / (1.0 + o)
}

/// The layer default: what an unobserved cell reads.
pub const UNKNOWN: f32 = 0.5;

impl ProbabilityOdds {
    pub fn new(params: OddsParams) -> Result<Self> {
        let p = &params;
        if p.min_probability >= p.max_probability {
            return Err(SlamError::new(format!(
                "min_probability {} must be below max_probability {}",
                p.min_probability, p.max_probability
            )));
        }
        let (lo, hi) = (p.min_probability, p.max_probability);
        let level_value: Vec<f32> = (0..=LEVELS)
            .map(|q| {
                if q == 0 {
                    UNKNOWN
                } else {
                    (lo + (q - 1) as f64 * (hi - lo) / (LEVELS - 1) as f64) as f32
                }
            })
            .collect();
        let to_level = |prob: f64| -> u16 {
            let c = prob.clamp(lo, hi);
            let mut q = ((c - lo) * ((LEVELS - 1) as f64 / (hi - lo))).round() as usize + 1;
            // The level that reads exactly as the unknown default would look unobserved:
            // take its neighbour (2.4e-5 away).
            if level_value[q] == UNKNOWN {
                if prob >= 0.5 {
                    q += 1;
                } else {
                    q -= 1;
                }
            }
            q as u16
        };
        let table = |obs: f64| -> Vec<u16> {
            (0..=LEVELS)
                .map(|q| {
                    if q == 0 {
                        to_level(obs)
                    } else {
                        to_level(probability_from_odds(
                            odds(level_value[q] as f64) * odds(obs),
                        ))
                    }
                })
                .collect()
        };
        let hit_table = table(p.hit_probability);
        let miss_table = table(p.miss_probability);
        Ok(ProbabilityOdds {
            params,
            level_value,
            hit_table,
            miss_table,
        })
    }

    pub fn params(&self) -> &OddsParams {
        &self.params
    }

    /// Level of a stored probability (0 for the unknown default).
    #[inline]
    pub fn level_of(&self, p: f32) -> u16 {
        if p == UNKNOWN {
            return 0;
        }
        let (lo, hi) = (self.params.min_probability, self.params.max_probability);
        let q = round_to_i64((p as f64 - lo) * ((LEVELS - 1) as f64 / (hi - lo))) + 1;
        q.clamp(1, LEVELS as i64) as u16
    }

    /// Probability after applying a hit (or miss) to a cell holding `p`.
    pub fn apply(&self, p: f32, hit: bool) -> f32 {
        let t = if hit {
            &self.hit_table
        } else {
            &self.miss_table
        };
        self.level_value[t[self.level_of(p) as usize] as usize]
    }

    /// Calls `visit(end x, end y, is a return)` for every ray of the scan, in beam order.
    fn rays(&self, scan: &ScanView<'_>, pose: &Pose2, mut visit: impl FnMut(f64, f64, bool)) {
        let p = &self.params;
        let (ox, oy) = scan.origin_in_world(pose);
        let (s, c) = pose.theta.sin_cos();
        for b in scan.beams() {
            let r = b.range as f64;
            if !r.is_finite() || r < 0.0 {
                continue;
            }
            let (dx, dy) = (
                c * b.dir_x as f64 - s * b.dir_y as f64,
                s * b.dir_x as f64 + c * b.dir_y as f64,
            );
            if b.hit && r >= p.min_range && r <= p.max_range {
                visit(ox + r * dx, oy + r * dy, true);
            } else if (b.hit && r > p.max_range) || (!b.hit && p.no_return_rays) {
                let l = p.missing_data_ray_length;
                visit(ox + l * dx, oy + l * dy, false);
            }
        }
    }

    /// Walks every cell `integrate` changes: hit cells first (`visit(ix, iy, true)`), then
    /// the cells of the free rays (`visit(ix, iy, false)`), in the order they are applied.
    fn trace(
        &self,
        scan: &ScanView<'_>,
        pose: &Pose2,
        res: f64,
        mut visit: impl FnMut(i32, i32, bool),
    ) {
        let (ox, oy) = scan.origin_in_world(pose);
        let mut rays = RAYS.take();
        rays.clear();
        self.rays(scan, pose, |x, y, ret| rays.push((x, y, ret)));
        for &(x, y, ret) in &rays {
            if ret {
                let (ix, iy) = cell_of(x, y, res);
                visit(ix, iy, true);
            }
        }
        if self.params.insert_free_space {
            for &(x, y, _) in &rays {
                cells_on_segment(res, ox, oy, x, y, |ix, iy, _| visit(ix, iy, false));
            }
        }
        RAYS.set(rays);
    }
}

thread_local! {
    /// The changed cells of this thread's last insertion, kept for the next one: a scan
    /// changes thousands of cells, and the two active submaps are filled on two threads.
    static CHANGED: Cell<Vec<(i32, i32, f32)>> = const { Cell::new(Vec::new()) };
    /// The rays of this thread's last insertion.
    static RAYS: Cell<Vec<(f64, f64, bool)>> = const { Cell::new(Vec::new()) };
}

#[inline]
fn cell_of(x: f64, y: f64, res: f64) -> (i32, i32) {
    ((x / res).floor() as i32, (y / res).floor() as i32)
}

impl CellModel for ProbabilityOdds {
    fn layout(&self) -> CellLayout {
        CellLayout {
            names: vec!["occupancy".into()],
            defaults: vec![UNKNOWN],
        }
    }

    /// The tiles the rays cross, traced at tile granularity (32× fewer steps than the cells;
    /// a tile boundary is a cell boundary, so the cells `integrate` visits lie in these tiles).
    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        let mut keys: Vec<TileKey> = Vec::new();
        let (ox, oy) = scan.origin_in_world(pose);
        self.rays(scan, pose, |x, y, _| {
            tiles_on_segment(resolution, ox, oy, x, y, &mut keys);
        });
        keys.sort_unstable();
        keys.dedup();
        keys
    }

    /// Inserts the scan; the insertion quality is not used (Cartographer has none).
    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        _quality: f32,
    ) -> Result<()> {
        if grid.layers() < 1 {
            return Err(SlamError::new("probability_odds needs an occupancy layer"));
        }
        if !pose.is_finite() {
            return Err(SlamError::new(format!(
                "cannot insert a scan at a non-finite pose {pose:?}"
            )));
        }
        let res = grid.resolution();
        // Changed cells hold the marker until the scan is done; their new values wait here.
        let mut changed = CHANGED.take();
        changed.clear();
        self.trace(scan, pose, res, |ix, iy, hit| {
            if let Some(cell) = grid.cell_mut(ix, iy)
                && cell[0] != MARKER
            {
                changed.push((ix, iy, self.apply(cell[0], hit)));
                cell[0] = MARKER;
            }
        });
        for &(ix, iy, p) in &changed {
            if let Some(cell) = grid.cell_mut(ix, iy) {
                cell[0] = p;
            }
        }
        CHANGED.set(changed);
        Ok(())
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<OddsParams>(
        StageKind::CellModel,
        "probability_odds",
        env!("CARGO_PKG_VERSION"),
        "Cartographer 2D probability grid: odds updates with hit/miss tables, clamped, once per scan",
        |p, _seed| Ok(Stage::CellModel(Box::new(ProbabilityOdds::new(p)?))),
    )]
}

#[cfg(test)]
mod tests;
