/*!
An example optimizer plugin written as a third party would write it: it depends only on
`slam-core` (and nalgebra for its linear algebra), and a separate cdylib crate
(`optimizer-example-dylib`) exports it for loading at run time. `docs/writing-a-plugin.md`
walks through it line by line.

`example_dense_lm` minimises `Σ ρ(eᵀ Ω e)` over the free poses of a pose graph with
Levenberg–Marquardt on the dense normal equations: each edge's residual
`e = t2v(Z⁻¹ · (Xᵢ⁻¹ · Xⱼ))` (g2o's `EdgeSE2`) is linearised analytically, robust kernels are
applied by iteratively reweighted least squares (Huber weight `δ/‖e‖_Ω` beyond δ), and a step
is kept only if it lowers the cost, otherwise the damping grows tenfold. Dense Cholesky costs
O((3n)³) per iteration, so the plugin refuses graphs above `max_nodes`: it is a teaching
example and a reference for small graphs, not a back end for long runs.
*/

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use slam_core::capabilities::Capability;
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraphView, RobustKernel};
use slam_core::{
    PluginFactory, Pose2, Result, SlamError, Stage, StageKind, factory, normalize_angle, params,
};

params! {
    /// Parameters of the dense Levenberg–Marquardt optimizer.
    pub struct DenseLmParams {
        /// Iterations (accepted or rejected steps) before giving up.
        max_iterations: u32 = 50, range(1, 10_000);
        /// Converged when a step lowers the cost by less than this fraction of it.
        relative_tolerance: f64 = 1e-9, range(0.0, 1.0);
        /// Initial damping λ, relative to the mean diagonal of the normal matrix.
        initial_lambda: f64 = 1e-4, range(0.0, 1e6);
        /// Largest graph accepted: the dense normal matrix has (3·nodes)² entries.
        max_nodes: u32 = 1000, range(1, 5000);
    }
}

/// Residual and its Jacobians with respect to the two poses, (x, y, θ) each.
fn linearise(xi: &Pose2, xj: &Pose2, z: &Pose2) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let (si, ci) = xi.theta.sin_cos();
    let (sz, cz) = z.theta.sin_cos();
    let (dx, dy) = (xj.x - xi.x, xj.y - xi.y);
    // Xᵢ⁻¹·Xⱼ translation: Rᵢᵀ (tⱼ − tᵢ); then Z⁻¹ applied: R_zᵀ (· − t_z).
    let (ax, ay) = (ci * dx + si * dy, -si * dx + ci * dy);
    let (bx, by) = (ax - z.x, ay - z.y);
    let e = Vector3::new(
        cz * bx + sz * by,
        -sz * bx + cz * by,
        normalize_angle(xj.theta - xi.theta - z.theta),
    );
    // R_zᵀ Rᵢᵀ, and R_zᵀ (dRᵢᵀ/dθᵢ)(tⱼ − tᵢ).
    let rzt = nalgebra::Matrix2::new(cz, sz, -sz, cz);
    let rit = nalgebra::Matrix2::new(ci, si, -si, ci);
    let r = rzt * rit;
    let d_rit = nalgebra::Vector2::new(-si * dx + ci * dy, -ci * dx - si * dy);
    let dth = rzt * d_rit;
    let mut ji = Matrix3::zeros();
    let mut jj = Matrix3::zeros();
    ji.fixed_view_mut::<2, 2>(0, 0).copy_from(&(-r));
    ji[(0, 2)] = dth[0];
    ji[(1, 2)] = dth[1];
    ji[(2, 2)] = -1.0;
    jj.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
    jj[(2, 2)] = 1.0;
    (e, ji, jj)
}

fn information(e: &GraphEdge) -> Matrix3<f64> {
    let [xx, xy, xt, yy, yt, tt] = e.information;
    Matrix3::new(xx, xy, xt, xy, yy, yt, xt, yt, tt)
}

/// Robust cost ρ(s) of a squared whitened residual and its IRLS weight ρ'(s).
fn robust(kernel: &RobustKernel, s: f64) -> (f64, f64) {
    match *kernel {
        RobustKernel::Huber(d) if s > d * d => (2.0 * d * s.sqrt() - d * d, d / s.sqrt()),
        RobustKernel::Cauchy(c) => (c * c * (s / (c * c)).ln_1p(), 1.0 / (1.0 + s / (c * c))),
        RobustKernel::GemanMcClure(c) => {
            let c2 = c * c;
            (c2 * s / (c2 + s), (c2 / (c2 + s)).powi(2))
        }
        _ => (s, 1.0),
    }
}

fn cost(poses: &[Pose2], edges: &[GraphEdge]) -> f64 {
    edges
        .iter()
        .map(|e| {
            let (r, _, _) = linearise(
                &poses[e.from as usize],
                &poses[e.to as usize],
                &e.measurement,
            );
            robust(&e.robust, r.dot(&(information(e) * r))).0
        })
        .sum()
}

fn check(graph: &PoseGraphView<'_>, max_nodes: u32) -> Result<()> {
    let n = graph.poses.len();
    if graph.fixed.len() != n {
        return Err(SlamError::new(format!(
            "the graph has {n} poses but {} fixed flags",
            graph.fixed.len()
        )));
    }
    if n > max_nodes as usize {
        return Err(SlamError::new(format!(
            "the graph has {n} nodes, more than max_nodes = {max_nodes} (dense normal equations)"
        )));
    }
    if let Some(i) = graph.poses.iter().position(|p| !p.is_finite()) {
        return Err(SlamError::new(format!("node {i} has a non-finite pose")));
    }
    for (k, e) in graph.edges.iter().enumerate() {
        if e.from as usize >= n || e.to as usize >= n || e.from == e.to {
            return Err(SlamError::new(format!(
                "edge {k} joins nodes {} and {} of a graph of {n}",
                e.from, e.to
            )));
        }
        if !e.measurement.is_finite() || e.information.iter().any(|v| !v.is_finite()) {
            return Err(SlamError::new(format!(
                "edge {k} has a non-finite measurement or information"
            )));
        }
    }
    Ok(())
}

/// The `example_dense_lm` optimizer.
pub struct DenseLm {
    p: DenseLmParams,
}

impl DenseLm {
    pub fn new(p: DenseLmParams) -> Self {
        DenseLm { p }
    }
}

impl Optimizer for DenseLm {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        check(graph, self.p.max_nodes)?;
        let edges = graph.edges.as_slice();
        let fixed = graph.fixed.as_slice();
        let mut poses = graph.poses.to_vec();
        // Column block of each free node; fixed nodes have none.
        let mut block = vec![usize::MAX; poses.len()];
        let mut free = 0;
        for (i, f) in fixed.iter().enumerate() {
            if !f {
                block[i] = free;
                free += 1;
            }
        }
        let initial_cost = cost(&poses, edges);
        let mut current = initial_cost;
        let mut report = OptimizeReport {
            iterations: 0,
            initial_cost,
            final_cost: initial_cost,
            converged: free == 0 || edges.is_empty(),
            poses: Vec::new(),
        };
        let mut lambda = f64::NAN;
        while !report.converged && report.iterations < self.p.max_iterations {
            report.iterations += 1;
            let mut h = DMatrix::<f64>::zeros(3 * free, 3 * free);
            let mut b = DVector::<f64>::zeros(3 * free);
            for e in edges {
                let (i, j) = (e.from as usize, e.to as usize);
                let (r, ji, jj) = linearise(&poses[i], &poses[j], &e.measurement);
                let omega = information(e);
                let w = robust(&e.robust, r.dot(&(omega * r))).1;
                let wo = omega * w;
                for (a, ja) in [(block[i], &ji), (block[j], &jj)] {
                    if a == usize::MAX {
                        continue;
                    }
                    let g = ja.transpose() * wo * r;
                    b.rows_mut(3 * a, 3)
                        .zip_apply(&g.rows(0, 3), |x, y| *x += y);
                    for (c, jc) in [(block[i], &ji), (block[j], &jj)] {
                        if c != usize::MAX {
                            let hac = ja.transpose() * wo * jc;
                            let mut v = h.view_mut((3 * a, 3 * c), (3, 3));
                            v += hac;
                        }
                    }
                }
            }
            if lambda.is_nan() {
                lambda = self.p.initial_lambda * h.diagonal().mean().max(1e-12);
            }
            let mut damped = h.clone();
            for k in 0..3 * free {
                damped[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let Some(chol) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = chol.solve(&(-&b));
            let mut trial = poses.clone();
            for (i, p) in trial.iter_mut().enumerate() {
                if block[i] != usize::MAX {
                    let s = step.rows(3 * block[i], 3);
                    *p = Pose2::new(p.x + s[0], p.y + s[1], normalize_angle(p.theta + s[2]));
                }
            }
            let c = cost(&trial, edges);
            if c.is_finite() && c < current {
                let gain = (current - c) / current.max(f64::MIN_POSITIVE);
                poses = trial;
                current = c;
                lambda = (lambda / 10.0).max(1e-15);
                report.converged = gain < self.p.relative_tolerance;
            } else {
                lambda *= 10.0;
                // No step lowers the cost any more: a minimum within numerical precision.
                report.converged = lambda > 1e12;
            }
        }
        report.final_cost = current;
        report.poses = poses;
        Ok(report)
    }
}

/// The plugins of this crate: what the host registers when it links or loads it.
pub fn plugins() -> Vec<Box<dyn PluginFactory>> {
    vec![factory::<DenseLmParams>(
        StageKind::Optimizer,
        "example_dense_lm",
        env!("CARGO_PKG_VERSION"),
        "Example: dense Levenberg–Marquardt pose-graph optimizer with Huber IRLS (small graphs)",
        |p, _seed| Ok(Stage::Optimizer(Box::new(DenseLm::new(p)))),
    )
    .with_capabilities(&[(Capability::Optimizes, true)])]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic Jacobians agree with central differences.
    #[test]
    fn jacobians_match_finite_differences() {
        let xi = Pose2::new(0.3, -1.2, 0.7);
        let xj = Pose2::new(2.1, 0.4, -2.5);
        let z = Pose2::new(1.0, 0.5, 2.9);
        let (_, ji, jj) = linearise(&xi, &xj, &z);
        let h = 1e-6;
        for k in 0..3 {
            let bump = |p: &Pose2, s: f64| {
                let mut v = [p.x, p.y, p.theta];
                v[k] += s;
                Pose2::new(v[0], v[1], v[2])
            };
            for (jac, which) in [(&ji, 0), (&jj, 1)] {
                let (a, b) = if which == 0 {
                    (
                        linearise(&bump(&xi, h), &xj, &z).0,
                        linearise(&bump(&xi, -h), &xj, &z).0,
                    )
                } else {
                    (
                        linearise(&xi, &bump(&xj, h), &z).0,
                        linearise(&xi, &bump(&xj, -h), &z).0,
                    )
                };
                let mut d = (a - b) / (2.0 * h);
                d[2] = normalize_angle(a[2] - b[2]) / (2.0 * h);
                for r in 0..3 {
                    assert!(
                        (d[r] - jac[(r, k)]).abs() < 1e-6,
                        "J[{r},{k}] of pose {which}"
                    );
                }
            }
        }
    }

    #[test]
    fn refuses_graphs_above_max_nodes() {
        let poses = vec![Pose2::IDENTITY; 3];
        let fixed = vec![true, false, false];
        let view = PoseGraphView {
            poses: poses.as_slice().into(),
            fixed: fixed.as_slice().into(),
            edges: Default::default(),
        };
        let mut o = DenseLm::new(DenseLmParams {
            max_nodes: 2,
            ..Default::default()
        });
        let e = o.optimize(&view).unwrap_err().to_string();
        assert!(e.contains("max_nodes = 2"), "{e}");
    }
}
