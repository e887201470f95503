//! Cartographer's `RealTimeCorrelativeScanMatcher2D`: an exhaustive search over a small
//! window, every candidate scored by the mean cell probability of its points and penalised
//! for its distance from the guess.

use slam_core::grid::GridView;
use slam_core::{Pose2, normalize_angle};

use crate::filter::Point;
use crate::solver::probability;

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
pub fn correlative_search(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
) -> (Pose2, f64, u32) {
    let res = grid.resolution();
    if points.is_empty() {
        return (*initial, 0.0, 0);
    }
    let step = angular_step(points, res);
    let n_ang = (o.angular_search_window / step).ceil() as i32;
    let n_lin = (o.linear_search_window / res).ceil() as i32;
    let side = (2 * n_lin + 1) as usize;
    let mut best = (*initial, f64::NEG_INFINITY);
    let mut evaluations = 0u32;
    let mut cells: Vec<(i32, i32)> = Vec::with_capacity(points.len());
    let mut sums = vec![0.0f64; side * side];
    for k in -n_ang..=n_ang {
        let dth = k as f64 * step;
        let rotated = Pose2::new(initial.x, initial.y, initial.theta + dth);
        cells.clear();
        cells.extend(points.iter().map(|&(px, py)| {
            let (wx, wy) = rotated.transform_point(px, py);
            grid.world_to_cell(wx, wy)
        }));
        sums.iter_mut().for_each(|s| *s = 0.0);
        for &(cx, cy) in &cells {
            for (j, dy) in (-n_lin..=n_lin).enumerate() {
                for (i, dx) in (-n_lin..=n_lin).enumerate() {
                    sums[j * side + i] +=
                        probability(grid, o.unknown_probability, cx + dx, cy + dy) as f64;
                }
            }
        }
        for (j, dy) in (-n_lin..=n_lin).enumerate() {
            for (i, dx) in (-n_lin..=n_lin).enumerate() {
                evaluations += 1;
                let (tx, ty) = (dx as f64 * res, dy as f64 * res);
                let penalty = (tx.hypot(ty) * o.translation_delta_cost_weight
                    + dth.abs() * o.rotation_delta_cost_weight)
                    .powi(2);
                let score = sums[j * side + i] / points.len() as f64 * (-penalty).exp();
                if score > best.1 {
                    best = (
                        Pose2::new(
                            initial.x + tx,
                            initial.y + ty,
                            normalize_angle(initial.theta + dth),
                        ),
                        score,
                    );
                }
            }
        }
    }
    (best.0, best.1, evaluations)
}
