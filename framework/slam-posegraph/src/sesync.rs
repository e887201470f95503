//! SE-Sync's objective (Rosen et al., IJRR 2019, Problem 1, eq. 12) and g2o's χ².
//!
//! `F = Σ κ‖Rⱼ − RᵢR̃ᵢⱼ‖²_F + τ‖tⱼ − tᵢ − Rᵢt̃ᵢⱼ‖²`, no ½, with κ and τ taken from the g2o
//! information as SE-Sync's `read_g2o_file` does: `τ = 2 / tr((Ω_tt)⁻¹)`, `κ = Ω_θθ`, the
//! cross terms ignored. Since `‖Rⱼ − RᵢR̃‖²_F = 4(1 − cos eθ) = 2(2 sin(eθ/2))²`, F is the g2o χ²
//! of the isotropic information diag(τ, τ, 2κ) with the heading residual `2 sin(eθ/2)`:
//! [`isotropic_graph`] builds that graph, which the `sparse_pose_adjustment` optimizer minimises
//! with `rotation_error = "chordal"` (its cost is then F/2).

use slam_core::stages::{GraphEdge, PoseGraph};
use slam_core::{Pose2, Result};

use slam_core::pose_graph::{edge_error, whitened_sq};

/// (κ, τ) of an edge's g2o information.
pub fn kappa_tau(information: &[f64; 6]) -> (f64, f64) {
    let [xx, xy, _, yy, _, tt] = *information;
    let trace_inv = (xx + yy) / (xx * yy - xy * xy);
    let tau = if trace_inv.is_finite() && trace_inv > 0.0 {
        2.0 / trace_inv
    } else {
        0.0
    };
    (tt, tau)
}

/// SE-Sync's objective F at `poses`.
pub fn objective(poses: &[Pose2], edges: &[GraphEdge]) -> Result<f64> {
    let mut f = 0.0;
    for e in edges {
        let r = edge_error(poses, e)?;
        let (kappa, tau) = kappa_tau(&e.information);
        f += tau * (r[0] * r[0] + r[1] * r[1]) + 4.0 * kappa * (1.0 - r[2].cos());
    }
    Ok(f)
}

/// g2o's χ² = Σ eᵀΩe (no ½, no robust kernel) at `poses`.
pub fn chi2(poses: &[Pose2], edges: &[GraphEdge]) -> Result<f64> {
    edges
        .iter()
        .map(|e| Ok(whitened_sq(&edge_error(poses, e)?, &e.information)))
        .sum()
}

/// The graph whose edges carry SE-Sync's isotropic weights, diag(τ, τ, 2κ).
pub fn isotropic_graph(graph: &PoseGraph) -> PoseGraph {
    let mut g = graph.clone();
    for e in &mut g.edges {
        let (kappa, tau) = kappa_tau(&e.information);
        e.information = [tau, 0.0, 0.0, tau, 0.0, 2.0 * kappa];
    }
    g
}

/// The edges re-weighted so that SE-Sync's F on them (as [`kappa_tau`] reads weights: information
/// diag(τ, τ, Ω_θθ/2)) is the graph's own cost with the chordal heading residual and isotropic
/// translation weight: `Σ τ‖tⱼ − tᵢ − Rᵢt̃‖² + Ω_θθ (2 sin(eθ/2))²`, τ = 2 / tr(Ω_tt⁻¹). That is
/// twice what `sparse_pose_adjustment` minimises with `rotation_error = "chordal"` on isotropic
/// information, and on [`isotropic_graph`]'s edges diag(τ, τ, 2κ) it is F of the original file.
/// The optimizers and the pipeline's certificate use this reading of a graph.
pub fn chordal_weights(edges: &[GraphEdge]) -> Vec<GraphEdge> {
    edges
        .iter()
        .map(|e| {
            let (_, tau) = kappa_tau(&e.information);
            GraphEdge {
                information: [tau, 0.0, 0.0, tau, 0.0, 0.5 * e.information[5]],
                ..*e
            }
        })
        .collect()
}
