//! The relaxation solve, rounding and refinement (needs clarabel's PSD cone: feature `sdp`).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT::PSDTriangleConeT,
};
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraphView};
use slam_core::{Pose2, Result, SlamError, normalize_angle};

use crate::SdpSettings;
use slam_core::pose_graph::edge_cost;
use slam_posegraph::certificate::{assemble_q, certify, edge_blocks};
use slam_posegraph::init::translations;
use slam_posegraph::sesync::{chordal_weights, isotropic_graph};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment, validate};
use slam_posegraph::spd::SpdSolver;

/// What one relaxation solve did, beyond the optimizer report.
#[derive(Clone, Debug, PartialEq)]
pub struct SdpOutcome {
    pub poses: Vec<Pose2>,
    /// The relaxation's optimal value (a lower bound on F*, up to the solver's tolerance).
    pub relaxation_bound: f64,
    pub status: String,
    pub solved: bool,
    pub iterations: u32,
    /// Dimension of the PSD cone (3n − 1).
    pub cone_order: usize,
}

/// The `sdp_relaxation` optimizer.
pub struct SdpRelaxation {
    settings: SdpSettings,
}

impl SdpRelaxation {
    pub fn new(settings: SdpSettings) -> Self {
        SdpRelaxation { settings }
    }

    pub fn settings(&self) -> &SdpSettings {
        &self.settings
    }

    /// Solves the relaxation of the graph and rounds it to poses (without refinement).
    pub fn relax(&self, graph: &PoseGraphView<'_>) -> Result<SdpOutcome> {
        let n = graph.poses.len();
        let weighted = chordal_weights(graph.edges.as_slice());
        let edges = weighted.as_slice();
        let anchor = anchor(graph)?;
        check_connected(n, edges)?;
        let dim = 3 * n - 1;
        // Row of node i's coordinate c (0, 1: rotation, 2: translation) in the reduced matrix.
        let row = |i: usize, c: usize| {
            let k = 3 * i + c;
            if k > 2 { k - 1 } else { k }
        };
        let svec = |r: usize, c: usize| {
            let (r, c) = (r.min(c), r.max(c));
            c * (c + 1) / 2 + r
        };
        let m = dim * (dim + 1) / 2;
        // b = svec(Q) with node 0's translation dropped; off-diagonals scaled by √2.
        let mut b = vec![0.0; m];
        let add = |i: usize, j: usize, blk: &[f64; 9], b: &mut Vec<f64>| {
            for (ri, ci) in (0..3).flat_map(|r| (0..3).map(move |c| (r, c))) {
                if (i == 0 && ri == 2) || (j == 0 && ci == 2) {
                    continue;
                }
                let (a, bb) = (row(i, ri), row(j, ci));
                if i == j && a > bb {
                    continue;
                }
                let scale = if a == bb {
                    1.0
                } else {
                    std::f64::consts::SQRT_2
                };
                b[svec(a, bb)] += scale * blk[3 * ri + ci];
            }
        };
        for e in edges {
            let (i, j) = (e.from as usize, e.to as usize);
            let [ii, jj, ij] = edge_blocks(e);
            add(i, i, &ii, &mut b);
            add(j, j, &jj, &mut b);
            if i != j {
                add(i, j, &ij, &mut b);
            } else {
                let sym: [f64; 9] = std::array::from_fn(|x| ij[x] + ij[(x % 3) * 3 + x / 3]);
                add(i, i, &sym, &mut b);
            }
        }
        // Scaled to unit mean diagonal (the information of real graphs reaches 1e6): clarabel's
        // equilibration alone does not keep the interior-point iteration well conditioned.
        let diagonal: Vec<f64> = (0..dim).map(|k| b[svec(k, k)]).collect();
        let scale = diagonal.iter().sum::<f64>() / dim as f64;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(SlamError::new(
                "sdp_relaxation: the graph's weights are all zero",
            ));
        }
        b.iter_mut().for_each(|v| *v /= scale);
        // x = (λ00, λ01, λ11) per node; s = b − A x = svec(Q − blkdiag Λ).
        let mut col_ptr = Vec::with_capacity(3 * n + 1);
        let mut row_idx = Vec::with_capacity(3 * n);
        let mut values = Vec::with_capacity(3 * n);
        col_ptr.push(0);
        for i in 0..n {
            let (r0, r1) = (row(i, 0), row(i, 1));
            for (r, v) in [
                (svec(r0, r0), 1.0),
                (svec(r0, r1), std::f64::consts::SQRT_2),
                (svec(r1, r1), 1.0),
            ] {
                row_idx.push(r);
                values.push(v);
                col_ptr.push(row_idx.len());
            }
        }
        let a = CscMatrix::new(m, 3 * n, col_ptr, row_idx, values);
        let p = CscMatrix::zeros((3 * n, 3 * n));
        let q: Vec<f64> = (0..3 * n)
            .map(|k| if k % 3 == 1 { 0.0 } else { -1.0 })
            .collect();
        let s = &self.settings;
        let settings = DefaultSettings {
            verbose: false,
            max_iter: s.max_iterations,
            tol_gap_abs: s.tolerance,
            tol_gap_rel: s.tolerance,
            tol_feas: s.tolerance,
            max_threads: 1,
            ..DefaultSettings::default()
        };
        let cones = [PSDTriangleConeT(dim)];
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| SlamError::new(format!("sdp_relaxation: clarabel setup: {e}")))?;
        solver.solve();
        let sol = &solver.solution;
        let solved = matches!(sol.status, SolverStatus::Solved);
        if !matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            return Err(SlamError::new(format!(
                "sdp_relaxation: clarabel stopped with status {:?} after {} iterations",
                sol.status, sol.iterations
            )));
        }
        let lambda: Vec<f64> = sol.x.iter().map(|l| l * scale).collect();
        let relaxation_bound = lambda.chunks(3).map(|l| l[0] + l[2]).sum::<f64>();
        let poses = round(graph, edges, &lambda, anchor)?;
        Ok(SdpOutcome {
            poses,
            relaxation_bound,
            status: format!("{:?}", sol.status),
            solved,
            iterations: sol.iterations,
            cone_order: dim,
        })
    }
}

/// The node whose pose is kept: the fixed node, or node 0 if none is.
fn anchor(graph: &PoseGraphView<'_>) -> Result<usize> {
    let fixed: Vec<usize> = (0..graph.fixed.len()).filter(|&i| graph.fixed[i]).collect();
    match fixed.as_slice() {
        [] => Ok(0),
        [a] => Ok(*a),
        _ => Err(SlamError::new(format!(
            "sdp_relaxation: {} nodes are fixed, but the relaxation can hold only one (the gauge)",
            fixed.len()
        ))),
    }
}

fn check_connected(n: usize, edges: &[GraphEdge]) -> Result<()> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        // A root is at most p.len() steps up (path halving only shortens paths).
        for _ in 0..p.len() {
            if p[x] == x {
                break;
            }
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for e in edges {
        let (a, b) = (
            find(&mut parent, e.from as usize),
            find(&mut parent, e.to as usize),
        );
        parent[a] = b;
    }
    let root = find(&mut parent, 0);
    match (0..n).find(|&i| find(&mut parent, i) != root) {
        Some(i) => Err(SlamError::new(format!(
            "sdp_relaxation: node {i} is not connected to node 0 (the relaxation needs a connected graph)"
        ))),
        None => Ok(()),
    }
}

/// Poses from the multipliers Λ: null space of S(Λ), whitened, reflection-fixed, projected onto
/// SO(2), translations by least squares, aligned with the anchor's pose.
fn round(
    graph: &PoseGraphView<'_>,
    edges: &[GraphEdge],
    lambda: &[f64],
    anchor: usize,
) -> Result<Vec<Pose2>> {
    let n = graph.poses.len();
    // S on the full 3n pattern: Q − blkdiag(Λ ⊕ 0).
    let (pattern, mut s) = assemble_q(n, edges);
    let diag = pattern.diagonal();
    let mean_diag = diag.iter().map(|&d| s[d]).sum::<f64>() / diag.len() as f64;
    for i in 0..n {
        let slot = pattern.slot(i, i).expect("diagonal block");
        let l = &lambda[3 * i..3 * i + 3];
        s[pattern.index(i, 0, slot, 0)] -= l[0];
        s[pattern.index(i, 1, slot, 0)] -= l[1];
        s[pattern.index(i, 1, slot, 1)] -= l[2];
    }
    let mut solver = SpdSolver::new(pattern.pattern().clone())?;
    let mut sigma = 1e-10 * mean_diag.max(f64::MIN_POSITIVE);
    let limit = 10.0 * diag.iter().map(|&d| s[d].abs()).fold(0.0, f64::max) + 1.0;
    let not_feasible = || {
        SlamError::new(
            "sdp_relaxation: S(Λ) + σI does not factorise (the multipliers are not dual feasible)",
        )
    };
    if !(limit.is_finite() && sigma.is_finite() && sigma > 0.0) {
        return Err(not_feasible());
    }
    // Tenfold steps from a positive σ pass any finite limit within ~630 steps; the bound
    // makes the end of the loop unconditional.
    let mut factorised = false;
    for _ in 0..700 {
        let mut shifted = s.clone();
        for &d in &diag {
            shifted[d] += sigma;
        }
        if solver.factorize(&shifted) {
            factorised = true;
            break;
        }
        sigma *= 10.0;
        if sigma > limit {
            break;
        }
    }
    if !factorised {
        return Err(not_feasible());
    }
    // Subspace iteration on (S + σI)⁻¹, the translation gauge direction deflated.
    let dim = 3 * n;
    let gauge: Vec<f64> = (0..dim)
        .map(|k| {
            if k % 3 == 2 {
                1.0 / (n as f64).sqrt()
            } else {
                0.0
            }
        })
        .collect();
    let mut basis: [Vec<f64>; 2] = std::array::from_fn(|c| {
        (0..dim)
            .map(|i| 1.0 + ((i * 7919 + c * 104729) % 101) as f64 / 101.0 - 0.5 * c as f64)
            .collect()
    });
    orthonormalize(&mut basis, &gauge);
    for _ in 0..100 {
        let old = basis.clone();
        for v in &mut basis {
            solver.solve(v);
        }
        orthonormalize(&mut basis, &gauge);
        // Converged when the new basis spans the old one (principal angles ~ 0).
        let overlap: f64 = (0..2)
            .map(|a| (0..2).map(|b| dot(&old[a], &basis[b]).powi(2)).sum::<f64>())
            .sum();
        if 2.0 - overlap < 1e-14 {
            break;
        }
    }
    // Rotation rows U (n blocks of 2×2): block i = [[u0[3i], u1[3i]], [u0[3i+1], u1[3i+1]]].
    let blk = |i: usize| {
        [
            [basis[0][3 * i], basis[1][3 * i]],
            [basis[0][3 * i + 1], basis[1][3 * i + 1]],
        ]
    };
    // M = Σ UᵢᵀUᵢ / n, W = M^{-1/2}.
    let mut mm = [[0.0; 2]; 2];
    for i in 0..n {
        let u = blk(i);
        for a in 0..2 {
            for b in 0..2 {
                mm[a][b] += (u[0][a] * u[0][b] + u[1][a] * u[1][b]) / n as f64;
            }
        }
    }
    let w = inverse_sqrt_2x2(mm)?;
    let whitened: Vec<[[f64; 2]; 2]> = (0..n)
        .map(|i| {
            let u = blk(i);
            std::array::from_fn(|r| std::array::from_fn(|c| u[r][0] * w[0][c] + u[r][1] * w[1][c]))
        })
        .collect();
    let negative = whitened
        .iter()
        .filter(|u| u[0][0] * u[1][1] - u[0][1] * u[1][0] < 0.0)
        .count();
    let flip = if 2 * negative > n { -1.0 } else { 1.0 };
    // Block ≈ Rᵢᵀ = [[c, s], [−s, c]]: its nearest such matrix gives θᵢ (up to a global angle).
    let theta: Vec<f64> = whitened
        .iter()
        .map(|u| {
            let (u01, u11) = (flip * u[0][1], flip * u[1][1]);
            let c = 0.5 * (u[0][0] + u11);
            let s = 0.5 * (u01 - u[1][0]);
            s.atan2(c)
        })
        .collect();
    let anchor_pose = graph.poses[anchor];
    let offset = anchor_pose.theta - theta[anchor];
    let theta: Vec<f64> = theta
        .iter()
        .enumerate()
        .map(|(i, t)| {
            if i == anchor {
                anchor_pose.theta
            } else {
                normalize_angle(t + offset)
            }
        })
        .collect();
    let t = translations(n, edges, &theta, anchor, [anchor_pose.x, anchor_pose.y])?;
    Ok((0..n)
        .map(|i| Pose2::new(t[i][0], t[i][1], theta[i]))
        .collect())
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Gram–Schmidt (twice) of the two vectors, orthogonal to the unit vector `gauge`.
fn orthonormalize(basis: &mut [Vec<f64>; 2], gauge: &[f64]) {
    for _ in 0..2 {
        for k in 0..2 {
            let g = dot(&basis[k], gauge);
            basis[k]
                .iter_mut()
                .zip(gauge)
                .for_each(|(x, y)| *x -= g * y);
            if k == 1 {
                let (first, second) = basis.split_at_mut(1);
                let p = dot(&second[0], &first[0]);
                second[0]
                    .iter_mut()
                    .zip(&first[0])
                    .for_each(|(x, y)| *x -= p * y);
            }
            let norm = dot(&basis[k], &basis[k]).sqrt().max(f64::MIN_POSITIVE);
            basis[k].iter_mut().for_each(|x| *x /= norm);
        }
    }
}

/// M^{-1/2} of a symmetric positive-definite 2×2 matrix.
fn inverse_sqrt_2x2(m: [[f64; 2]; 2]) -> Result<[[f64; 2]; 2]> {
    let (a, b, d) = (m[0][0], 0.5 * (m[0][1] + m[1][0]), m[1][1]);
    let mean = 0.5 * (a + d);
    let radius = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let (l1, l2) = (mean + radius, mean - radius);
    if l2.is_nan() || l2 <= 1e-300 {
        return Err(SlamError::new(
            "sdp_relaxation: the recovered rotation subspace is degenerate",
        ));
    }
    // Eigenvector of l1.
    let (vx, vy) = if b.abs() > 1e-300 {
        let (x, y) = (l1 - d, b);
        let r = (x * x + y * y).sqrt();
        (x / r, y / r)
    } else if a >= d {
        (1.0, 0.0)
    } else {
        (0.0, 1.0)
    };
    let (f1, f2) = (1.0 / l1.sqrt(), 1.0 / l2.sqrt());
    // f1 v vᵀ + f2 (I − v vᵀ).
    Ok([
        [f2 + (f1 - f2) * vx * vx, (f1 - f2) * vx * vy],
        [(f1 - f2) * vx * vy, f2 + (f1 - f2) * vy * vy],
    ])
}

fn contract_cost(poses: &[Pose2], edges: &[GraphEdge]) -> Result<f64> {
    edges
        .iter()
        .map(|e| edge_cost(poses, e))
        .sum::<Result<f64>>()
        .map(|c| 0.5 * c)
}

impl Optimizer for SdpRelaxation {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        validate(graph).map_err(|e| SlamError::new(format!("sdp_relaxation: {e}")))?;
        let n = graph.poses.len();
        let edges = graph.edges.as_slice();
        let initial_cost = contract_cost(graph.poses.as_slice(), edges)?;
        if n > self.settings.max_nodes {
            return Err(SlamError::new(format!(
                "sdp_relaxation: the graph has {n} nodes, above max_nodes = {} (the relaxation's time and memory grow steeply with the graph; raise max_nodes or use sparse_pose_adjustment)",
                self.settings.max_nodes
            )));
        }
        if n < 2 || edges.is_empty() {
            return Ok(OptimizeReport {
                poses: graph.poses.to_vec(),
                iterations: 0,
                initial_cost,
                final_cost: initial_cost,
                converged: true,
            });
        }
        let outcome = self.relax(graph)?;
        let mut poses = outcome.poses;
        // The polish only for a rounding the certificate refuses: on a certified rounding it
        // can only add the linear solves' rounding noise. With weights 1e10 (the loop world,
        // F = 2.9e7) one damped step from the certified rounding left S with an eigenvalue of
        // −0.12 < −η and the function tolerance then stopped the polish (docs/pose-graphs.md).
        let rounded_certified = certify(&poses, &chordal_weights(edges), &Default::default())
            .is_ok_and(|c| c.certified);
        if self.settings.refine_iterations > 0 && !rounded_certified {
            // diag(τ, τ, Ω_θθ) with the chordal residual: half the relaxation's objective.
            let mut problem = isotropic_graph(&slam_core::stages::PoseGraph {
                poses: poses.clone(),
                fixed: graph.fixed.to_vec(),
                edges: chordal_weights(edges),
            });
            if !problem.fixed.iter().any(|&f| f) {
                problem.fixed[0] = true;
            }
            let mut lm = SparsePoseAdjustment::new(SpaSettings {
                max_iterations: self.settings.refine_iterations,
                function_tolerance: 1e-12,
                parameter_tolerance: 0.0,
                rotation_error: RotationError::Chordal,
                ..SpaSettings::default()
            });
            poses = lm.optimize(&problem.view())?.poses;
        }
        let final_cost = contract_cost(&poses, edges)?;
        Ok(OptimizeReport {
            poses,
            iterations: outcome.iterations,
            initial_cost,
            final_cost,
            converged: outcome.solved,
        })
    }
}
