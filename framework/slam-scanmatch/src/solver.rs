//! Cartographer's `CeresScanMatcher2D` without Ceres: the same residuals (occupied space on the
//! bicubic-interpolated grid, translation and rotation deltas) minimised by Levenberg–Marquardt
//! with analytic Jacobians.

use nalgebra::{Matrix3, Vector3};
use slam_core::grid::{GridView, TILE_SHIFT, TILE_SIDE, TileKey};
use slam_core::{Pose2, normalize_angle};

use crate::dense::floor_i32;
use crate::filter::Point;

/// Probability of a cell, with cells still at the layer default read as `unknown`
/// (Cartographer reads unknown cells as `kMinProbability`).
#[inline]
pub fn probability(grid: &GridView<'_>, unknown: f32, ix: i32, iy: i32) -> f32 {
    let v = grid.get(0, ix, iy);
    if v == grid.defaults()[0] { unknown } else { v }
}

/// Catmull-Rom cubic through p0..p3 at −1, 0, 1, 2 (Ceres' `CubicHermiteSpline`): value and
/// derivative at x ∈ [0, 1].
#[inline]
fn cubic(p: [f64; 4], x: f64) -> (f64, f64) {
    let a = 0.5 * (-p[0] + 3.0 * p[1] - 3.0 * p[2] + p[3]);
    let b = 0.5 * (2.0 * p[0] - 5.0 * p[1] + 4.0 * p[2] - p[3]);
    let c = 0.5 * (-p[0] + p[2]);
    (
        ((a * x + b) * x + c) * x + p[1],
        (3.0 * a * x + 2.0 * b) * x + c,
    )
}

/// The smoothed correspondence cost 1 − p at a world point (Ceres' `BiCubicInterpolator` over
/// cell centres, as `OccupiedSpaceCostFunction2D`), with its gradient in world units.
///
/// The 4 × 4 neighbourhood is read from its tile once when it lies in one tile (four in five
/// points at 32-cell tiles), and the four row splines are computed lane by lane; the float
/// operations are those of [`bicubic_cost_reference`], in its order, so the result is the same
/// bit for bit (a test compares them).
#[inline]
pub fn bicubic_cost(grid: &GridView<'_>, unknown: f32, x: f64, y: f64) -> (f64, f64, f64) {
    let r = grid.resolution();
    let (gx, gy) = (x / r - 0.5, y / r - 0.5);
    // Far or non-finite points: the plain path (`floor_i32` and the ±2 offsets need room).
    if !(gx.abs() < FAST_LIMIT && gy.abs() < FAST_LIMIT) {
        return bicubic_cost_reference(grid, unknown, x, y);
    }
    let (ix, iy) = (floor_i32(gx), floor_i32(gy));
    let (fx, fy) = (ix as f64, iy as f64);
    let (tx, ty) = (gx - fx, gy - fy);
    // p[i][j]: 1 − probability at (ix − 1 + i, iy − 1 + j), column i of row j.
    let mut p = [[0.0f64; 4]; 4];
    let (tx0, ty0) = ((ix - 1) >> TILE_SHIFT, (iy - 1) >> TILE_SHIFT);
    if tx0 == (ix + 2) >> TILE_SHIFT && ty0 == (iy + 2) >> TILE_SHIFT {
        match grid.tile(TileKey { tx: tx0, ty: ty0 }) {
            Some(tile) => {
                let layers = grid.layers() as usize;
                let default = grid.defaults()[0];
                let side = TILE_SIDE as usize;
                let (cx, cy) = (
                    ((ix - 1) & (TILE_SIDE - 1)) as usize,
                    ((iy - 1) & (TILE_SIDE - 1)) as usize,
                );
                for j in 0..4 {
                    let row = (cy + j) * side + cx;
                    for (i, col) in p.iter_mut().enumerate() {
                        let v = tile[(row + i) * layers];
                        col[j] = 1.0 - (if v == default { unknown } else { v }) as f64;
                    }
                }
            }
            None => {
                // A tile never written: every cell reads as unknown.
                p = [[1.0 - unknown as f64; 4]; 4];
            }
        }
    } else {
        for j in 0..4 {
            for (i, col) in p.iter_mut().enumerate() {
                col[j] =
                    1.0 - probability(grid, unknown, ix - 1 + i as i32, iy - 1 + j as i32) as f64;
            }
        }
    }
    // The four row splines in x, lane j = row j (`cubic`'s expressions, lane-wise).
    let [p0, p1, p2, p3] = p;
    let mut rows = [0.0; 4];
    let mut drows = [0.0; 4];
    for j in 0..4 {
        let a = 0.5 * (-p0[j] + 3.0 * p1[j] - 3.0 * p2[j] + p3[j]);
        let b = 0.5 * (2.0 * p0[j] - 5.0 * p1[j] + 4.0 * p2[j] - p3[j]);
        let c = 0.5 * (-p0[j] + p2[j]);
        rows[j] = ((a * tx + b) * tx + c) * tx + p1[j];
        drows[j] = (3.0 * a * tx + 2.0 * b) * tx + c;
    }
    let (v, dvy) = cubic(rows, ty);
    let (dvx, _) = cubic(drows, ty);
    (v, dvx / r, dvy / r)
}

/// Cell coordinates below this (in magnitude) take [`bicubic_cost`]'s fast path.
const FAST_LIMIT: f64 = (1u32 << 30) as f64;

/// [`bicubic_cost`] one cell lookup at a time: the definition the fast path is tested against.
pub fn bicubic_cost_reference(
    grid: &GridView<'_>,
    unknown: f32,
    x: f64,
    y: f64,
) -> (f64, f64, f64) {
    let r = grid.resolution();
    let (gx, gy) = (x / r - 0.5, y / r - 0.5);
    let (fx, fy) = (gx.floor(), gy.floor());
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (gx - fx, gy - fy);
    let mut rows = [0.0; 4];
    let mut drows = [0.0; 4];
    for (j, dy) in (-1..=2).enumerate() {
        let mut p = [0.0; 4];
        for (i, dx) in (-1..=2).enumerate() {
            p[i] = 1.0
                - probability(grid, unknown, ix.saturating_add(dx), iy.saturating_add(dy)) as f64;
        }
        let (v, d) = cubic(p, tx);
        rows[j] = v;
        drows[j] = d;
    }
    let (v, dvy) = cubic(rows, ty);
    let (dvx, _) = cubic(drows, ty);
    (v, dvx / r, dvy / r)
}

/// Weights of the residual blocks (`CeresScanMatcherOptions2D`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LsWeights {
    pub occupied_space: f64,
    pub translation: f64,
    pub rotation: f64,
}

/// Options of a least-squares match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LsOptions {
    pub weights: LsWeights,
    pub max_iterations: u32,
    /// Probability read for unobserved cells.
    pub unknown_probability: f32,
}

/// Outcome of a least-squares match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LsResult {
    pub pose: Pose2,
    pub iterations: u32,
    pub initial_cost: f64,
    pub final_cost: f64,
}

/// Minimises ½‖r‖² over the pose: per point `w_o/√N · (1 − p(T·pᵢ))`, plus
/// `w_t · (t − target_translation)` and `w_r · (θ − θ_initial)`.
pub fn match_least_squares(
    points: &[Point],
    grid: &GridView<'_>,
    target_translation: (f64, f64),
    initial: &Pose2,
    o: &LsOptions,
) -> LsResult {
    let n = points.len().max(1) as f64;
    let w_o = o.weights.occupied_space / n.sqrt();
    let (w_t, w_r) = (o.weights.translation, o.weights.rotation);
    let theta0 = initial.theta;
    // Cost, and optionally normal equations, at a pose (θ unwrapped relative to θ0).
    let eval = |x: f64, y: f64, th: f64, want: bool| -> (f64, Matrix3<f64>, Vector3<f64>) {
        let (s, c) = th.sin_cos();
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        let mut cost = 0.0;
        for &(px, py) in points {
            let wx = x + c * px - s * py;
            let wy = y + s * px + c * py;
            let (v, dx, dy) = bicubic_cost(grid, o.unknown_probability, wx, wy);
            let r = w_o * v;
            cost += r * r;
            if want {
                let dth = dx * (-s * px - c * py) + dy * (c * px - s * py);
                let j = Vector3::new(w_o * dx, w_o * dy, w_o * dth);
                h += j * j.transpose();
                g += j * r;
            }
        }
        let (rx, ry, rt) = (
            w_t * (x - target_translation.0),
            w_t * (y - target_translation.1),
            w_r * (th - theta0),
        );
        cost += rx * rx + ry * ry + rt * rt;
        if want {
            h[(0, 0)] += w_t * w_t;
            h[(1, 1)] += w_t * w_t;
            h[(2, 2)] += w_r * w_r;
            g += Vector3::new(w_t * rx, w_t * ry, w_r * rt);
        }
        (0.5 * cost, h, g)
    };
    let (mut x, mut y, mut th) = (initial.x, initial.y, initial.theta);
    let (mut cost, mut h, mut g) = eval(x, y, th, true);
    let initial_cost = cost;
    let mut lambda = 1e-4;
    let mut iterations = 0;
    while iterations < o.max_iterations {
        iterations += 1;
        let mut a = h;
        for i in 0..3 {
            a[(i, i)] += lambda * h[(i, i)].max(1e-9);
        }
        let Some(step) = a.lu().solve(&(-g)) else {
            break;
        };
        let (nx, ny, nt) = (x + step[0], y + step[1], th + step[2]);
        let (ncost, nh, ng) = eval(nx, ny, nt, true);
        if ncost < cost {
            let rel = (cost - ncost) / cost.max(1e-300);
            (x, y, th, cost, h, g) = (nx, ny, nt, ncost, nh, ng);
            lambda = (lambda / 3.0).max(1e-12);
            // Ceres' function tolerance and parameter tolerance.
            if rel < 1e-6 || step.norm() < 1e-8 {
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    LsResult {
        pose: Pose2::new(x, y, normalize_angle(th)),
        iterations,
        initial_cost,
        final_cost: cost,
    }
}

/// Mean cell probability of the points at a pose (nearest cell): the correlative matchers'
/// score, reported for least-squares matches too.
pub fn mean_probability(points: &[Point], grid: &GridView<'_>, unknown: f32, pose: &Pose2) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let sum: f64 = points
        .iter()
        .map(|&(px, py)| {
            let (wx, wy) = pose.transform_point(px, py);
            let (ix, iy) = grid.world_to_cell(wx, wy);
            probability(grid, unknown, ix, iy) as f64
        })
        .sum();
    sum / points.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_grids::random_grid;
    use slam_core::grid::TiledGrid;

    use crate::test_grids::unit_values;

    fn bits(v: (f64, f64, f64)) -> [u64; 3] {
        [v.0.to_bits(), v.1.to_bits(), v.2.to_bits()]
    }

    /// Points over the written 128 × 128 cells and beyond them (unwritten tiles, outside the
    /// table), on cell centres and tile edges, far and non-finite.
    fn points(r: &mut impl FnMut() -> f64, res: f64) -> Vec<(f64, f64)> {
        let mut pts: Vec<(f64, f64)> = (0..4000)
            .map(|_| ((r() - 0.5) * 220.0 * res, (r() - 0.5) * 220.0 * res))
            .collect();
        for k in -70..70 {
            // Cell centres and the edges of tiles (a tile is 32 cells).
            let c = (k as f64 + 0.5) * res;
            pts.push((c, 32.0 * res));
            pts.push((-32.0 * res - 1e-12, c));
            pts.push((k as f64 * res, (k as f64 - 0.5) * res));
        }
        pts.extend([
            (1e12, 0.0),
            (0.0, -1e12),
            (f64::NAN, 0.0),
            (0.0, f64::INFINITY),
        ]);
        pts
    }

    fn assert_same(grid: &TiledGrid, unknown: f32, pts: &[(f64, f64)]) {
        let view = grid.view();
        for &(x, y) in pts {
            let fast = bicubic_cost(&view, unknown, x, y);
            let plain = bicubic_cost_reference(&view, unknown, x, y);
            assert_eq!(
                bits(fast),
                bits(plain),
                "at ({x}, {y}): {fast:?} vs {plain:?}"
            );
        }
    }

    #[test]
    fn the_tile_read_bicubic_cost_is_the_per_cell_one_bit_for_bit() {
        let mut r = unit_values(11);
        let grid = random_grid(5);
        for unknown in [0.1f32, 0.5, 0.3] {
            assert_same(&grid, unknown, &points(&mut r, grid.view().resolution()));
        }
        // Two layers (layer 0 read at a stride), another resolution.
        let mut g = TiledGrid::new(0.1, vec![0.5, 0.0]);
        let keys: Vec<TileKey> = (-2..2)
            .flat_map(|tx| (-1..3).map(move |ty| TileKey { tx, ty }))
            .collect();
        let mut v = g.view_mut(&keys);
        for iy in -32..96 {
            for ix in -64..64 {
                let c = v.cell_mut(ix, iy).unwrap();
                let u = r();
                c[0] = if u < 0.2 {
                    0.5
                } else {
                    (0.1 + 0.8 * r()) as f32
                };
                c[1] = 7.0;
            }
        }
        assert_same(&g, 0.1, &points(&mut r, 0.1));
    }
}
