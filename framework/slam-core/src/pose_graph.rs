//! The pose-graph residual and cost every optimiser shares, and the checks they rely on.
//!
//! The edge error is the usual pose-graph residual `e = t2v(Z⁻¹ · (Xᵢ⁻¹ · Xⱼ))`: the translation
//! and wrapped heading of the discrepancy between measured and current relative pose (g2o's
//! `EdgeSE2::computeError`). An edge's cost is `ρ(eᵀ Ω e)`, ρ the edge's robust kernel (identity
//! for `RobustKernel::None`, Huber, Cauchy or Geman–McClure on the whitened norm otherwise); [`graph_cost`] is their sum,
//! without the ½ of the optimizer contract's `½ Σ ρ(eᵀ Ω e)` (so g2o's χ² for robust-free edges).
//! The optimizer plugins (`none`, `sparse_pose_adjustment`, `sdp_relaxation`), SE-Sync's
//! objective (`slam_posegraph::sesync`) and the conformance checks all read a graph through these.

use crate::stages::{GraphEdge, PoseGraphView, RobustKernel};
use crate::{Pose2, Result, SlamError, normalize_angle};

/// Residual of `edge` at `poses`: (dx, dy, dθ) of `measurement⁻¹ · (from⁻¹ · to)`, dθ in (−π, π].
pub fn edge_error(poses: &[Pose2], edge: &GraphEdge) -> Result<[f64; 3]> {
    let get = |i: u32| {
        poses.get(i as usize).ok_or_else(|| {
            SlamError::new(format!(
                "edge {}→{}: node {i} is not in the graph ({} poses)",
                edge.from,
                edge.to,
                poses.len()
            ))
        })
    };
    let (from, to) = (get(edge.from)?, get(edge.to)?);
    let e = edge.measurement.inverse().compose(&from.between(to));
    Ok([e.x, e.y, normalize_angle(e.theta)])
}

/// `eᵀ Ω e` with Ω given by its upper triangle (xx, xy, xθ, yy, yθ, θθ).
pub fn whitened_sq(e: &[f64; 3], info: &[f64; 6]) -> f64 {
    let [xx, xy, xt, yy, yt, tt] = *info;
    let [x, y, t] = *e;
    xx * x * x + yy * y * y + tt * t * t + 2.0 * (xy * x * y + xt * x * t + yt * y * t)
}

/// Robust loss of a squared whitened residual `s`. Huber with scale δ on the residual norm:
/// `s` inside δ, `2δ√s − δ²` beyond (g2o's `RobustKernelHuber`, continuous with slope-matched tails).
/// Cauchy with scale c: `c² ln(1 + s/c²)` (Ceres's `CauchyLoss` with b = c², GTSAM's
/// `mEstimator::Cauchy` without its ½). Geman–McClure with scale c: `c² s/(c² + s)` (GTSAM's
/// `mEstimator::GemanMcClure` without its ½; Geman & McClure 1987), which tends to c².
pub fn robust_loss(kernel: &RobustKernel, s: f64) -> f64 {
    match *kernel {
        RobustKernel::None => s,
        RobustKernel::Huber(delta) => {
            if s <= delta * delta {
                s
            } else {
                2.0 * delta * s.sqrt() - delta * delta
            }
        }
        RobustKernel::Cauchy(c) => c * c * (s / (c * c)).ln_1p(),
        RobustKernel::GemanMcClure(c) => c * c * s / (c * c + s),
    }
}

/// The IRLS weight ρ'(s) of [`robust_loss`]: 1, `min(1, δ/√s)` for Huber, `1/(1 + s/c²)` for
/// Cauchy, `c⁴/(c² + s)²` for Geman–McClure. An optimiser that scales each edge's information by it in the normal equations
/// has the exact gradient of `½ Σ ρ(eᵀΩe)`.
pub fn robust_weight(kernel: &RobustKernel, s: f64) -> f64 {
    match *kernel {
        RobustKernel::None => 1.0,
        RobustKernel::Huber(delta) => {
            if s <= delta * delta {
                1.0
            } else {
                delta / s.sqrt()
            }
        }
        RobustKernel::Cauchy(c) => 1.0 / (1.0 + s / (c * c)),
        RobustKernel::GemanMcClure(c) => {
            let c2 = c * c;
            (c2 / (c2 + s)).powi(2)
        }
    }
}

/// Cost contribution of one edge: `ρ(eᵀ Ω e)`.
pub fn edge_cost(poses: &[Pose2], edge: &GraphEdge) -> Result<f64> {
    let e = edge_error(poses, edge)?;
    Ok(robust_loss(
        &edge.robust,
        whitened_sq(&e, &edge.information),
    ))
}

/// Total cost of a graph at its current poses.
pub fn graph_cost(graph: &PoseGraphView<'_>) -> Result<f64> {
    let poses = graph.poses.as_slice();
    graph
        .edges
        .as_slice()
        .iter()
        .map(|e| edge_cost(poses, e))
        .sum()
}

/// Checks what every optimiser relies on: one fixed flag per pose, finite poses, edges between
/// existing nodes with finite measurements and information.
pub fn validate_graph(graph: &PoseGraphView<'_>) -> Result<()> {
    let n = graph.poses.len();
    if graph.fixed.len() != n {
        return Err(SlamError::new(format!(
            "pose graph has {n} poses but {} fixed flags",
            graph.fixed.len()
        )));
    }
    if let Some(i) = graph.poses.iter().position(|p| !p.is_finite()) {
        return Err(SlamError::new(format!(
            "pose graph node {i} has a non-finite pose"
        )));
    }
    for (k, e) in graph.edges.iter().enumerate() {
        if e.from as usize >= n || e.to as usize >= n {
            return Err(SlamError::new(format!(
                "edge {k} ({}→{}) names a node outside the graph ({n} poses)",
                e.from, e.to
            )));
        }
        if !e.measurement.is_finite() || e.information.iter().any(|v| !v.is_finite()) {
            return Err(SlamError::new(format!(
                "edge {k} ({}→{}) has a non-finite measurement or information",
                e.from, e.to
            )));
        }
    }
    Ok(())
}

/// A small graph whose edge errors are known by hand, for the tests of this module and of the
/// optimizer plugins (one fixture, so their expected figures agree).
#[doc(hidden)]
pub mod fixtures {
    use crate::Pose2;
    use crate::stages::{GraphEdge, PoseGraph, RobustKernel};
    use std::f64::consts::FRAC_PI_2;

    pub fn edge(
        from: u32,
        to: u32,
        m: Pose2,
        information: [f64; 6],
        robust: RobustKernel,
    ) -> GraphEdge {
        GraphEdge {
            from,
            to,
            measurement: m,
            information,
            robust,
        }
    }

    /// Three nodes on a square's corners; two odometry edges and one loop edge, each off by a
    /// known amount.
    pub fn square_graph() -> PoseGraph {
        let poses = vec![
            Pose2::new(0.0, 0.0, 0.0),
            Pose2::new(1.0, 0.0, FRAC_PI_2),
            Pose2::new(1.0, 1.0, FRAC_PI_2),
        ];
        let id = [1.0, 0.0, 0.0, 1.0, 0.0, 1.0];
        let edges = vec![
            // Relative 0→1 is (1, 0, π/2); measured (0.9, 0.1, π/2): e = (−0.1, −0.1, 0).
            edge(
                0,
                1,
                Pose2::new(0.9, 0.1, FRAC_PI_2),
                id,
                RobustKernel::None,
            ),
            // Relative 1→2 is (1, 0, 0) in node 1's frame; measured (1, 0, 0.2): e = (0, 0, −0.2).
            // Ω = diag(4, 4, 25) whitens to 25·0.04 = 1.
            edge(
                1,
                2,
                Pose2::new(1.0, 0.0, 0.2),
                [4.0, 0.0, 0.0, 4.0, 0.0, 25.0],
                RobustKernel::None,
            ),
            // Relative 0→2 is (1, 1, π/2); measured exactly, with a cross term that must not matter.
            edge(
                0,
                2,
                Pose2::new(1.0, 1.0, FRAC_PI_2),
                [2.0, 0.5, 0.1, 3.0, 0.2, 1.0],
                RobustKernel::Huber(0.1),
            ),
        ];
        PoseGraph {
            poses,
            fixed: vec![true, false, false],
            edges,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::fixtures::{edge, square_graph as graph};
    use super::*;

    #[test]
    fn edge_errors_match_hand_computation() {
        let g = graph();
        let e0 = edge_error(&g.poses, &g.edges[0]).unwrap();
        // Z⁻¹·(X₀⁻¹X₁) = (R(−π/2)·((1, 0) − (0.9, 0.1)), 0) = (−0.1, −0.1, 0).
        assert!(
            (e0[0] + 0.1).abs() < 1e-12 && (e0[1] + 0.1).abs() < 1e-12 && e0[2].abs() < 1e-12,
            "{e0:?}"
        );
        let e1 = edge_error(&g.poses, &g.edges[1]).unwrap();
        assert!(
            e1[0].abs() < 1e-12 && e1[1].abs() < 1e-12 && (e1[2] + 0.2).abs() < 1e-12,
            "{e1:?}"
        );
        let e2 = edge_error(&g.poses, &g.edges[2]).unwrap();
        assert!(e2.iter().all(|v| v.abs() < 1e-12), "{e2:?}");
    }

    #[test]
    fn heading_error_wraps_and_huber_caps_growth() {
        let poses = [Pose2::new(0.0, 0.0, 3.1), Pose2::new(0.0, 0.0, -3.1)];
        let e = edge(
            0,
            1,
            Pose2::IDENTITY,
            [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
            RobustKernel::None,
        );
        let err = edge_error(&poses, &e).unwrap();
        assert!(
            (err[2] - (std::f64::consts::TAU - 6.2)).abs() < 1e-12,
            "{err:?}"
        );
        // Huber: quadratic inside δ, linear beyond, continuous at δ.
        let k = RobustKernel::Huber(1.0);
        assert_eq!(robust_loss(&k, 0.25), 0.25);
        assert_eq!(robust_loss(&k, 1.0), 1.0);
        assert!((robust_loss(&k, 9.0) - 5.0).abs() < 1e-12);
    }

    /// Cauchy: ≈ s for small s, logarithmic growth, and its weight is the loss's derivative.
    #[test]
    fn cauchy_loss_and_weights_are_consistent() {
        let k = RobustKernel::Cauchy(2.0);
        assert!((robust_loss(&k, 1e-6) - 1e-6).abs() < 1e-12);
        assert!((robust_loss(&k, 4.0) - 4.0 * 2f64.ln()).abs() < 1e-12);
        assert!(robust_loss(&k, 1e6) < 60.0);
        let gm = RobustKernel::GemanMcClure(2.0);
        for kernel in [RobustKernel::None, RobustKernel::Huber(1.5), k, gm] {
            for s in [0.1, 1.0, 3.0, 50.0] {
                let h = 1e-6 * s;
                let numeric =
                    (robust_loss(&kernel, s + h) - robust_loss(&kernel, s - h)) / (2.0 * h);
                let w = robust_weight(&kernel, s);
                assert!(
                    (numeric - w).abs() < 1e-6,
                    "{kernel:?} at {s}: {numeric} vs {w}"
                );
            }
        }
    }

    /// Geman–McClure: ≈ s for small s, c²/2 at s = c², bounded by c², and its weight falls
    /// as 1/s² (a far edge pulls less than a near one, unlike Cauchy's 1/s).
    #[test]
    fn geman_mcclure_is_bounded_and_redescending() {
        let k = RobustKernel::GemanMcClure(2.0);
        assert!((robust_loss(&k, 1e-6) - 1e-6).abs() < 1e-12);
        assert!((robust_loss(&k, 4.0) - 2.0).abs() < 1e-12);
        assert!(robust_loss(&k, 1e12) < 4.0 && robust_loss(&k, 1e12) > 3.999);
        assert!((robust_weight(&k, 4.0) - 0.25).abs() < 1e-12);
        // The influence ρ'(s)·√s peaks at s = c²/3 and then decreases.
        let influence = |s: f64| robust_weight(&k, s) * s.sqrt();
        assert!(influence(100.0) < influence(4.0 / 3.0));
        assert!(robust_weight(&k, 100.0) < robust_weight(&RobustKernel::Cauchy(2.0), 100.0));
    }

    #[test]
    fn graph_cost_sums_edge_costs_and_bad_graphs_are_refused() {
        let g = graph();
        // 0.01 + 0.01 (edge 0) + 1.0 (edge 1) + 0 (edge 2), no ½.
        assert!((graph_cost(&g.view()).unwrap() - 1.02).abs() < 1e-12);
        validate_graph(&g.view()).unwrap();
        let mut bad = graph();
        bad.edges[0].to = 7;
        assert!(validate_graph(&bad.view()).is_err());
        assert!(graph_cost(&bad.view()).is_err());
        let mut bad = graph();
        bad.fixed.pop();
        assert!(validate_graph(&bad.view()).is_err());
        let mut bad = graph();
        bad.poses[1].x = f64::NAN;
        assert!(validate_graph(&bad.view()).is_err());
    }
}
