//! `example_beta_cells`: occupancy as the posterior mean of a Beta prior on a cell's hit and
//! miss counts.

use slam_core::grid::{GridViewMut, cells_on_segment};
use slam_core::stages::{CellLayout, CellModel};
use slam_core::{Pose2, Result, ScanView, SlamError, params};

params! {
    /// Parameters of the Beta-count cell model.
    pub struct BetaCellsParams {
        /// Pseudo-counts of the symmetric Beta prior (as many hits as misses): the weight of
        /// "unknown" against what was seen. 1 is the uniform prior, a never-seen cell reads 0.5.
        prior: f64 = 1.0, range(0.01, 100.0);
        /// Hit plus miss count at which a cell's counts stop growing (both are scaled down to
        /// keep the ratio), so that a cell seen free a thousand times can still become a wall.
        max_count: f64 = 20.0, range(1.0, 1e6);
    }
}

/// Layer indices (layer 0 is occupancy).
const HITS: usize = 1;
const MISSES: usize = 2;

/// The `example_beta_cells` cell model.
pub struct BetaCells {
    p: BetaCellsParams,
}

impl BetaCells {
    pub fn new(p: BetaCellsParams) -> Self {
        BetaCells { p }
    }

    fn add(&self, cell: &mut [f32], hit: bool, weight: f32) {
        let (mut h, mut m) = (f64::from(cell[HITS]), f64::from(cell[MISSES]));
        if hit {
            h += f64::from(weight);
        } else {
            m += f64::from(weight);
        }
        let n = h + m;
        if n > self.p.max_count {
            let s = self.p.max_count / n;
            (h, m) = (h * s, m * s);
        }
        let a = self.p.prior;
        cell[HITS] = h as f32;
        cell[MISSES] = m as f32;
        cell[0] = ((h + a) / (h + m + 2.0 * a)) as f32;
    }
}

impl CellModel for BetaCells {
    fn layout(&self) -> CellLayout {
        CellLayout {
            names: vec!["occupancy".into(), "hits".into(), "misses".into()],
            defaults: vec![0.5, 0.0, 0.0],
        }
    }

    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        quality: f32,
    ) -> Result<()> {
        if grid.layers() != 3 {
            return Err(SlamError::new(format!(
                "example_beta_cells needs a grid of its 3 layers, this one has {}",
                grid.layers()
            )));
        }
        if !pose.is_finite() {
            return Err(SlamError::new(format!(
                "cannot insert a scan at a non-finite pose {pose:?}"
            )));
        }
        let weight = quality.clamp(0.0, 1.0);
        if weight == 0.0 {
            return Ok(());
        }
        let res = grid.resolution();
        let (ox, oy) = scan.origin_in_world(pose);
        let (s, c) = pose.theta.sin_cos();
        for b in scan.beams() {
            // The beam's end in the world frame, computed as `slam_core::grid::scan_footprint`
            // traces the beam: the cells written then lie in the tiles the footprint declared
            // (an end point rounded differently can fall into the next tile, which is not
            // writable).
            let (dx, dy) = (
                c * f64::from(b.dir_x) - s * f64::from(b.dir_y),
                s * f64::from(b.dir_x) + c * f64::from(b.dir_y),
            );
            let (wx, wy) = (ox + f64::from(b.range) * dx, oy + f64::from(b.range) * dy);
            // A no-return's ray ends at range_max: all of it is free, its end is no wall.
            cells_on_segment(res, ox, oy, wx, wy, |ix, iy, last| {
                // Cells outside the writable footprint are left alone.
                if let Some(cell) = grid.cell_mut(ix, iy) {
                    self.add(cell, last && b.hit, weight);
                }
            });
        }
        Ok(())
    }
}
