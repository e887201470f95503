/*!
Grid cell model `"hit_mean"`: GMapping's `PointAccumulator` cell (openslam_gmapping
`include/gmapping/scanmatcher/smmap.h`) filled as `ScanMatcher::registerScan` /
`computeActiveArea` do with `generateMap` on (`scanmatcher/scanmatcher.cpp`).

A cell counts the beams that ended in it (`hits`, GMapping's `n`), the beams that crossed or
ended in it (`visits`), and the sum of the hit points (`hit_sum_x`, `hit_sum_y`), so that the
hill-climbing matcher can compare a beam end with the *mean* hit position of a cell rather
than with its centre. Layer 0 is `occupancy = hits / visits`.

Insertion, per beam of range r (GMapping's rules):
- beams with r > `max_range` (by default the scan's `range_max` − 0.01, the ROS wrapper's
  `maxRange`) are ignored; so are the scan's no-returns, whose range is `range_max`;
- the ray is traced from the laser's cell to the end cell (Bresenham, GMapping's
  `GridLineTraversal`), every cell but the last gets a visit;
- if r < `max_urange` the end cell gets a hit at the end point; otherwise the ray is cut at
  `max_urange` and its last cell gets nothing (free space only, no hit).

Hit sums are kept relative to the cell's centre so that f32 keeps millimetre precision however
far the cell is from the origin; the mean hit of a cell is `centre + hit_sum / hits`.
*/

use slam_core::grid::{GridViewMut, TILE_SHIFT, TileKey};
use slam_core::stages::{CellLayout, CellModel};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

/// Layer indices of the `hit_mean` layout (layer 0 is occupancy).
pub const HITS: usize = 1;
pub const VISITS: usize = 2;
pub const HIT_SUM_X: usize = 3;
pub const HIT_SUM_Y: usize = 4;
/// Number of layers.
pub const LAYERS: usize = 5;
/// Layer names, in layer order.
pub const LAYER_NAMES: [&str; LAYERS] = ["occupancy", "hits", "visits", "hit_sum_x", "hit_sum_y"];

slam_core::params! {
    /// Parameters of the `hit_mean` cell model.
    pub struct HitMeanParams {
        /// Usable range, metres (GMapping `maxUrange`): longer beams mark free space up to this
        /// distance and no hit. Default 80: slam_gmapping's `maxUrange`.
        max_urange: f64 = 80.0, range(0.01, 1000.0);
        /// Beams longer than this are ignored, metres (GMapping `maxRange`); 0 means the scan's
        /// `range_max` − 0.01, slam_gmapping's default when `maxRange` is unset.
        max_range: f64 = 0.0, range(0.0, 1000.0);
        /// Trace free space along each beam (GMapping's `generateMap` on). Default true: the
        /// mapping of `registerScan`/`computeActiveArea` that GMapping's papers describe; false
        /// stores hits only, as slam_gmapping's particles do between map rebuilds.
        free_space: bool = true;
    }
}

/// The `hit_mean` cell model.
#[derive(Clone, Debug, PartialEq)]
pub struct HitMean {
    params: HitMeanParams,
}

#[inline]
fn cell_of(x: f64, y: f64, res: f64) -> (i32, i32) {
    ((x / res).floor() as i32, (y / res).floor() as i32)
}

/// Integer Bresenham from `a` to `b`, both included, in order from `a`.
#[inline]
fn bresenham(a: (i32, i32), b: (i32, i32), mut visit: impl FnMut(i32, i32, bool)) {
    let (dx, dy) = ((b.0 - a.0).abs(), -(b.1 - a.1).abs());
    let (sx, sy) = (
        if a.0 < b.0 { 1 } else { -1 },
        if a.1 < b.1 { 1 } else { -1 },
    );
    let (mut x, mut y) = a;
    let mut err = dx + dy;
    loop {
        let last = x == b.0 && y == b.1;
        visit(x, y, last);
        if last {
            return;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// What `integrate` does to a cell.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Touch {
    Free,
    /// A hit at this world point.
    Hit(f64, f64),
}

impl HitMean {
    pub fn new(params: HitMeanParams) -> Self {
        HitMean { params }
    }

    pub fn params(&self) -> &HitMeanParams {
        &self.params
    }

    /// The `maxRange` in force for a scan.
    pub fn max_range(&self, scan: &ScanView<'_>) -> f64 {
        if self.params.max_range > 0.0 {
            self.params.max_range
        } else {
            scan.range_max as f64 - 0.01
        }
    }

    /// Walks every cell the scan changes. `visit(ix, iy, touch)`.
    fn trace(
        &self,
        scan: &ScanView<'_>,
        pose: &Pose2,
        res: f64,
        mut visit: impl FnMut(i32, i32, Touch),
    ) {
        let p = &self.params;
        let max_range = self.max_range(scan);
        let (ox, oy) = scan.origin_in_world(pose);
        let c0 = cell_of(ox, oy, res);
        let (s, c) = pose.theta.sin_cos();
        for b in scan.beams() {
            let r = b.range as f64;
            let usable = b.hit && r.is_finite() && r > 0.0 && r <= max_range;
            if !usable {
                continue;
            }
            let (dx, dy) = (
                c * b.dir_x as f64 - s * b.dir_y as f64,
                s * b.dir_x as f64 + c * b.dir_y as f64,
            );
            let hit = r < p.max_urange;
            let d = r.min(p.max_urange);
            let (hx, hy) = (ox + d * dx, oy + d * dy);
            let c1 = cell_of(hx, hy, res);
            if !p.free_space {
                if hit {
                    visit(c1.0, c1.1, Touch::Hit(hx, hy));
                }
                continue;
            }
            bresenham(c0, c1, |ix, iy, last| {
                if !last {
                    visit(ix, iy, Touch::Free);
                } else if hit {
                    visit(ix, iy, Touch::Hit(hx, hy));
                }
            });
        }
    }
}

impl CellModel for HitMean {
    fn layout(&self) -> CellLayout {
        // An unknown cell has no visits; its occupancy reads 0.5 for matchers that only know
        // probabilities (GMapping itself reads −1, which the hill-climbing matcher derives
        // from `visits`).
        CellLayout {
            names: LAYER_NAMES.iter().map(|s| s.to_string()).collect(),
            defaults: vec![0.5, 0.0, 0.0, 0.0, 0.0],
        }
    }

    fn footprint(&self, scan: &ScanView<'_>, pose: &Pose2, resolution: f64) -> Vec<TileKey> {
        let mut keys: Vec<TileKey> = Vec::new();
        self.trace(scan, pose, resolution, |ix, iy, _| {
            let k = TileKey {
                tx: ix >> TILE_SHIFT,
                ty: iy >> TILE_SHIFT,
            };
            if keys.last() != Some(&k) {
                keys.push(k);
            }
        });
        keys.sort_unstable();
        keys.dedup();
        keys
    }

    fn integrate(
        &self,
        grid: &mut GridViewMut<'_>,
        scan: &ScanView<'_>,
        pose: &Pose2,
        _quality: f32,
    ) -> Result<()> {
        if grid.layers() as usize != LAYERS {
            return Err(SlamError::new(format!(
                "hit_mean needs a grid of its {LAYERS} layers ({}), this one has {}",
                LAYER_NAMES.join(", "),
                grid.layers()
            )));
        }
        if !pose.is_finite() {
            return Err(SlamError::new(format!(
                "cannot insert a scan at a non-finite pose {pose:?}"
            )));
        }
        let res = grid.resolution();
        self.trace(scan, pose, res, |ix, iy, touch| {
            // Cells outside the writable footprint are left alone: the store chose not to let
            // this scan change them.
            let Some(cell) = grid.cell_mut(ix, iy) else {
                return;
            };
            cell[VISITS] += 1.0;
            if let Touch::Hit(hx, hy) = touch {
                cell[HITS] += 1.0;
                cell[HIT_SUM_X] += (hx - (ix as f64 + 0.5) * res) as f32;
                cell[HIT_SUM_Y] += (hy - (iy as f64 + 0.5) * res) as f32;
            }
            cell[0] = cell[HITS] / cell[VISITS];
        });
        Ok(())
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<HitMeanParams>(
        StageKind::CellModel,
        "hit_mean",
        env!("CARGO_PKG_VERSION"),
        "GMapping's cell: hits / visits and the mean hit point, rays traced as registerScan",
        |p, _seed| Ok(Stage::CellModel(Box::new(HitMean::new(p)))),
    )]
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::grid::TiledGrid;
    use slam_core::scan::{Beam, Scan};

    fn scan(beams: Vec<Beam>) -> Scan {
        Scan {
            stamp: 0.0,
            index: 0,
            origin_x: 0.0,
            origin_y: 0.0,
            range_max: 50.0,
            beams,
        }
    }

    fn beam(angle: f64, range: f32, hit: bool) -> Beam {
        Beam {
            dir_x: angle.cos() as f32,
            dir_y: angle.sin() as f32,
            range,
            hit,
        }
    }

    fn insert(model: &HitMean, grid: &mut TiledGrid, s: &Scan, pose: &Pose2) {
        let fp = model.footprint(&s.view(), pose, grid.geometry().resolution);
        model
            .integrate(&mut grid.view_mut(&fp), &s.view(), pose, 1.0)
            .unwrap();
    }

    #[test]
    fn a_beam_marks_free_cells_and_accumulates_its_hit() {
        let m = HitMean::new(HitMeanParams::default());
        let mut g = TiledGrid::new(0.1, m.layout().defaults);
        let s = scan(vec![beam(0.0, 1.03, true)]);
        let pose = Pose2::new(0.05, 0.05, 0.0);
        insert(&m, &mut g, &s, &pose);
        insert(&m, &mut g, &s, &pose);
        let v = g.view();
        // End point x = 1.08: cell 10. Cells 0..=9 are free, visited twice, never hit.
        for ix in 0..10 {
            let c = v.cell(ix, 0).unwrap();
            assert_eq!((c[0], c[HITS], c[VISITS]), (0.0, 0.0, 2.0), "cell {ix}");
        }
        let c = v.cell(10, 0).unwrap();
        assert_eq!((c[0], c[HITS], c[VISITS]), (1.0, 2.0, 2.0));
        // Mean hit = centre (1.05, 0.05) + sum / hits = (1.08, 0.05).
        let mx = 1.05 + c[HIT_SUM_X] as f64 / c[HITS] as f64;
        let my = 0.05 + c[HIT_SUM_Y] as f64 / c[HITS] as f64;
        assert!(
            (mx - 1.08).abs() < 1e-6 && my.abs() - 0.05 < 1e-6,
            "{mx} {my}"
        );
        assert_eq!(v.get(0, 11, 0), 0.5, "nothing past the hit");
    }

    #[test]
    fn long_beams_are_cut_at_the_usable_range_and_no_returns_ignored() {
        let m = HitMean::new(HitMeanParams {
            max_urange: 2.0,
            ..Default::default()
        });
        let mut g = TiledGrid::new(0.1, m.layout().defaults);
        let s = scan(vec![
            beam(0.0, 5.0, true),
            beam(std::f64::consts::FRAC_PI_2, 50.0, false),
        ]);
        insert(&m, &mut g, &s, &Pose2::new(0.05, 0.05, 0.0));
        let v = g.view();
        assert_eq!(v.cell(5, 0).unwrap()[VISITS], 1.0);
        // The cut cell (x = 2.05 → cell 20) is neither visited nor hit, nothing beyond.
        assert_eq!(v.get(VISITS as u32, 20, 0), 0.0);
        assert_eq!(v.get(VISITS as u32, 30, 0), 0.0);
        let hits: f32 = (0..60).map(|i| v.get(HITS as u32, i, 0)).sum();
        assert_eq!(hits, 0.0, "no hit beyond the usable range");
        assert_eq!(v.get(VISITS as u32, 0, 5), 0.0, "no-returns are ignored");
    }

    #[test]
    fn hits_only_mode_and_max_range() {
        let m = HitMean::new(HitMeanParams {
            free_space: false,
            max_range: 3.0,
            ..Default::default()
        });
        let mut g = TiledGrid::new(0.1, m.layout().defaults);
        let s = scan(vec![beam(0.0, 1.0, true), beam(1.0, 4.0, true)]);
        insert(&m, &mut g, &s, &Pose2::new(0.05, 0.05, 0.0));
        let v = g.view();
        assert_eq!(v.get(HITS as u32, 10, 0), 1.0);
        assert_eq!(v.get(VISITS as u32, 5, 0), 0.0, "no free space traced");
        let visits: f32 = (-50..50)
            .flat_map(|i| (-50..50).map(move |j| (i, j)))
            .map(|(i, j)| v.get(VISITS as u32, i, j))
            .sum();
        assert_eq!(visits, 1.0, "the beam beyond max_range is ignored");
    }

    #[test]
    fn footprint_covers_every_written_tile() {
        let m = HitMean::new(HitMeanParams::default());
        let s = scan(
            (0..90)
                .map(|i| beam(i as f64 * 0.07, 3.0 + (i % 7) as f32, true))
                .collect(),
        );
        let pose = Pose2::new(-0.3, 1.2, 0.4);
        let fp = m.footprint(&s.view(), &pose, 0.05);
        let mut all = TiledGrid::new(0.05, m.layout().defaults);
        let keys: Vec<TileKey> = (-10..10)
            .flat_map(|x| (-10..10).map(move |y| TileKey { tx: x, ty: y }))
            .collect();
        m.integrate(&mut all.view_mut(&keys), &s.view(), &pose, 1.0)
            .unwrap();
        let v = all.view();
        for k in keys {
            let touched = (0..32)
                .any(|i| (0..32).any(|j| v.get(VISITS as u32, k.tx * 32 + i, k.ty * 32 + j) > 0.0));
            assert_eq!(touched, fp.contains(&k), "tile {k:?}");
        }
    }

    #[test]
    fn wrong_grid_is_an_error() {
        let m = HitMean::new(HitMeanParams::default());
        let mut g = TiledGrid::new(0.1, vec![0.5]);
        let s = scan(vec![beam(0.0, 1.0, true)]);
        let err = m
            .integrate(
                &mut g.view_mut(&[TileKey { tx: 0, ty: 0 }]),
                &s.view(),
                &Pose2::IDENTITY,
                1.0,
            )
            .unwrap_err();
        assert!(err.to_string().contains("hit_mean needs"), "{err}");
    }
}
