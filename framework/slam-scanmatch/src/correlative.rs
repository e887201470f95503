//! Cartographer's `RealTimeCorrelativeScanMatcher2D`: an exhaustive search over a small
//! window, every candidate scored by the mean cell probability of its points and penalised
//! for its distance from the guess.

use slam_core::grid::GridView;
use slam_core::{Pose2, normalize_angle};

use crate::dense::{DenseWindow, PADDING, floor_i32};
use crate::filter::Point;

/// Angular step of a correlative search: the rotation that moves the farthest point by one
/// cell, with Cartographer's safety margin (`SearchParameters`).
pub fn angular_step(points: &[Point], resolution: f64) -> f64 {
    let max_range = points
        .iter()
        .map(|p| p.0.hypot(p.1))
        .fold(resolution, f64::max);
    (1.0 - 1e-3) * (1.0 - resolution * resolution / (2.0 * max_range * max_range)).acos()
}

/// Options of the real-time correlative search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorrelativeOptions {
    pub linear_search_window: f64,
    pub angular_search_window: f64,
    pub translation_delta_cost_weight: f64,
    pub rotation_delta_cost_weight: f64,
    pub unknown_probability: f32,
}

/// The best candidate pose and its (penalised) score, and how many candidates were scored.
///
/// As `RealTimeCorrelativeScanMatcher2D`: the scan is rotated and discretised once per angle
/// (`GenerateRotatedScans`, `DiscretizeScans`), and every (angle, x offset, y offset)
/// candidate is the sum of the dense window's probabilities at the discretised points shifted
/// by whole cells; the penalty then multiplies the mean.
pub fn correlative_search(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
) -> (Pose2, f64, u32) {
    let mut best = (*initial, f64::NEG_INFINITY);
    let evaluations = score_window(points, grid, initial, o, |_, pose, score| {
        if score > best.1 {
            best = (pose(), score);
        }
    });
    if evaluations == 0 {
        return (*initial, 0.0, 0);
    }
    (best.0, best.1, evaluations)
}

/// Window scales of [`correlative_search_near`], smallest first: the initial pose alone,
/// then 1/64 of the window up to the whole (as `branch_and_bound::search_bnb_nearest`).
const NEAR_SCALES: [f64; 8] = [
    0.0,
    1.0 / 64.0,
    1.0 / 32.0,
    1.0 / 16.0,
    0.125,
    0.25,
    0.5,
    1.0,
];

/// [`correlative_search`] for a matcher that trusts its guess on near ties: among the
/// candidates that score within `tolerance` of the best, the best of the smallest window
/// around `initial` that holds one, the window scaled by 0 (the initial pose alone), 1/64,
/// 1/32, …, 1/2, 1 (linear and angular alike, in whole cells and angular steps, rounded up).
/// Ties within it go to the first candidate, as in [`correlative_search`]; with `tolerance`
/// 0 only exact ties of the best score move towards `initial`.
pub fn correlative_search_near(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
    tolerance: f64,
) -> (Pose2, f64, u32) {
    let tolerance = tolerance.max(0.0);
    let Some((step, n_ang, n_lin)) = window_of(points, grid.resolution(), o) else {
        return (*initial, 0.0, 0);
    };
    let limits: Vec<(i32, i32)> = NEAR_SCALES
        .iter()
        .map(|f| {
            (
                ((f * o.angular_search_window / step).ceil() as i32).min(n_ang),
                ((f * o.linear_search_window / grid.resolution()).ceil() as i32).min(n_lin),
            )
        })
        .collect();
    // The best candidate first reached at each scale (inside its window, outside the ones
    // before), and the best overall.
    let mut by_scale: Vec<(Pose2, f64)> = vec![(*initial, f64::NEG_INFINITY); NEAR_SCALES.len()];
    let mut top = f64::NEG_INFINITY;
    let evaluations = score_window(points, grid, initial, o, |(k, dx, dy), pose, score| {
        top = top.max(score);
        let j = limits
            .iter()
            .position(|&(a, l)| k.abs() <= a && dx.abs() <= l && dy.abs() <= l)
            .unwrap_or(NEAR_SCALES.len() - 1);
        if score > by_scale[j].1 {
            by_scale[j] = (pose(), score);
        }
    });
    let mut best = (*initial, f64::NEG_INFINITY);
    for &(pose, score) in &by_scale {
        if score > best.1 {
            best = (pose, score);
        }
        if best.1 >= top - tolerance {
            break;
        }
    }
    (best.0, best.1, evaluations)
}

/// The angular step and the window's half-widths in steps and cells; None without points.
fn window_of(points: &[Point], res: f64, o: &CorrelativeOptions) -> Option<(f64, i32, i32)> {
    if points.is_empty() {
        return None;
    }
    let step = angular_step(points, res);
    let n_ang = (o.angular_search_window / step).ceil() as i32;
    let n_lin = (o.linear_search_window / res).ceil() as i32;
    Some((step, n_ang, n_lin))
}

/// Scores every candidate of the window: `visit((k, dx, dy), pose, score)` in (rotation, y,
/// x) order, `pose()` building the candidate's pose. Returns the number of candidates.
fn score_window(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
    mut visit: impl FnMut((i32, i32, i32), &dyn Fn() -> Pose2, f64),
) -> u32 {
    let res = grid.resolution();
    let Some((step, n_ang, n_lin)) = window_of(points, res, o) else {
        return 0;
    };
    let side = (2 * n_lin + 1) as usize;
    // Discretised scans, one per angle.
    let n_scans = (2 * n_ang + 1) as usize;
    let mut cells: Vec<(i32, i32)> = Vec::with_capacity(points.len() * n_scans);
    let (mut bx0, mut by0, mut bx1, mut by1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
    for k in -n_ang..=n_ang {
        let (s, c) = (initial.theta + k as f64 * step).sin_cos();
        for &(px, py) in points {
            let cx = floor_i32((initial.x + c * px - s * py) / res);
            let cy = floor_i32((initial.y + s * px + c * py) / res);
            (bx0, by0, bx1, by1) = (bx0.min(cx), by0.min(cy), bx1.max(cx), by1.max(cy));
            cells.push((cx, cy));
        }
    }
    // The window: every shifted point, clipped to the written part of the grid (beyond it
    // every cell reads as unknown).
    let (mut x0, mut y0, mut x1, mut y1) =
        (bx0 - n_lin, by0 - n_lin, bx1 + n_lin + 1, by1 + n_lin + 1);
    if let Some((wx0, wy0, wx1, wy1)) = grid.written_bounds() {
        (x0, y0, x1, y1) = (x0.max(wx0), y0.max(wy0), x1.min(wx1), y1.min(wy1));
    } else {
        (x1, y1) = (x0, y0);
    }
    let window = DenseWindow::new(grid, o.unknown_probability, x0, y0, x1, y1);
    let mut evaluations = 0u32;
    let mut sums = vec![0.0f32; side * side];
    // Translation part of the penalty, per offset.
    let translation_penalty: Vec<f64> = (-n_lin..=n_lin)
        .flat_map(|dy| {
            (-n_lin..=n_lin).map(move |dx| {
                (dx as f64 * res).hypot(dy as f64 * res) * o.translation_delta_cost_weight
            })
        })
        .collect();
    for (scan, k) in (-n_ang..=n_ang).enumerate() {
        let dth = k as f64 * step;
        let scan_cells = &cells[scan * points.len()..(scan + 1) * points.len()];
        match side {
            1 => offset_sums::<1>(&window, scan_cells, &mut sums),
            3 => offset_sums::<3>(&window, scan_cells, &mut sums),
            5 => offset_sums::<5>(&window, scan_cells, &mut sums),
            7 => offset_sums::<7>(&window, scan_cells, &mut sums),
            _ => offset_sums_any(&window, scan_cells, side, &mut sums),
        }
        let rotation_penalty = dth.abs() * o.rotation_delta_cost_weight;
        for (j, dy) in (-n_lin..=n_lin).enumerate() {
            for (i, dx) in (-n_lin..=n_lin).enumerate() {
                evaluations += 1;
                let (tx, ty) = (dx as f64 * res, dy as f64 * res);
                let penalty = (translation_penalty[j * side + i] + rotation_penalty).powi(2);
                let score = sums[j * side + i] as f64 / points.len() as f64 * (-penalty).exp();
                let pose = || {
                    Pose2::new(
                        initial.x + tx,
                        initial.y + ty,
                        normalize_angle(initial.theta + dth),
                    )
                };
                visit((k, dx, dy), &pose, score);
            }
        }
    }
    evaluations
}

/// Sums over the points of the window at every offset of an `S` × `S` square whose corner
/// (offset −(S−1)/2 in x and y) is the point's cell, into `sums` (row-major, y then x).
/// Eight lanes cover a row (S ≤ 8), so a point's row is one short vector add into
/// accumulators held in registers; the window's padding keeps the last row's load in bounds.
fn offset_sums<const S: usize>(window: &DenseWindow, cells: &[(i32, i32)], sums: &mut [f32]) {
    const LANES: usize = PADDING;
    let half = (S / 2) as i32;
    let (w, h) = (window.w, window.h);
    let mut lanes = [[0.0f32; LANES]; S];
    let mut edge = [[0.0f32; S]; S];
    for &(cx, cy) in cells {
        let (lx, ly) = (cx - half - window.x0, cy - half - window.y0);
        if lx >= 0 && ly >= 0 && lx as usize + S <= w && ly as usize + S <= h {
            let base = ly as usize * w + lx as usize;
            for (j, acc) in lanes.iter_mut().enumerate() {
                let at = base + j * w;
                let row: &[f32; LANES] = window.cells[at..at + LANES]
                    .try_into()
                    .expect("eight lanes");
                for (a, v) in acc.iter_mut().zip(row) {
                    *a += v;
                }
            }
        } else {
            for (j, row) in edge.iter_mut().enumerate() {
                for (i, e) in row.iter_mut().enumerate() {
                    *e += window.get(cx - half + i as i32, cy - half + j as i32);
                }
            }
        }
    }
    for (j, (acc, e)) in lanes.iter().zip(&edge).enumerate() {
        for i in 0..S {
            sums[j * S + i] = acc[i] + e[i];
        }
    }
}

/// [`offset_sums`] for any square side.
fn offset_sums_any(window: &DenseWindow, cells: &[(i32, i32)], side: usize, sums: &mut [f32]) {
    let half = (side / 2) as i32;
    sums.iter_mut().for_each(|s| *s = 0.0);
    for &(cx, cy) in cells {
        for j in 0..side {
            for i in 0..side {
                sums[j * side + i] += window.get(cx - half + i as i32, cy - half + j as i32);
            }
        }
    }
}
