//! A certifiable solver that scales: the local solve verified by the sparse certificate, and a
//! Riemannian staircase (Boumal's, as in SE-Sync, Rosen et al. IJRR 2019, Algorithm 1) when
//! the verification finds a negative eigenvalue, or from the start ([`StartMode::Lifted`]).
//!
//! 1. [`StartMode::Local`] (default): sparse pose adjustment on F (chordal heading residual,
//!    tight tolerances) from the given poses, then [`certify`]: on every published benchmark
//!    graph this is certified at once (the rank-2 problem's local optimum is the global one).
//!    [`StartMode::Lifted`]: the given poses lifted to rank `initial_rank` (SE-Sync's r0 = 5)
//!    with zero columns, and step 3 at once.
//! 2. Otherwise (S has a negative eigenvalue: a saddle of the rank-r problem), the rank is
//!    raised: Y (3n×r, node i's rows `Xᵢ` (2×r, orthonormal rows) and translation `pᵢ` (1×r))
//!    gets a zero column, and the step `Y + α·v·e_{r+1}ᵀ` along the eigenvector v of S's
//!    smallest eigenvalue (a descent direction of the lifted problem, SE-Sync's saddle escape)
//!    is line-searched and retracted.
//! 3. The rank-r problem is SE-Sync's simplified one ([`Formulation::Simplified`], Rosen et al.
//!    2019, Sec. 4): `min tr(X Q_R Xᵀ)` over the rotations X ∈ St(2, r)ⁿ, the translations
//!    eliminated (Q_R = A − B·L(W^τ)†·Bᵀ, applied through a Cholesky factor of the anchored
//!    translational Laplacian, never formed). It is solved by the Riemannian trust region with
//!    Steihaug–Toint truncated CG (Absil, Baker & Gallivan 2007), SE-Sync's solver and
//!    defaults: tangent projection `ξ − sym(ξXᵢᵀ)Xᵢ`, polar retraction, Riemannian Hessian
//!    `P_X(2·(Q_R − blkdiag Λ)·V)`, preconditioner SE-Sync's regularised Cholesky factor of the
//!    rotational connection Laplacian (L(W̃^ρ) + λI)⁻¹ with condition number ≤ 1e6. The
//!    explicit formulation (translations free in Y, Q the sparse connection Laplacian) and the
//!    earlier preconditioned Riemannian conjugate gradients stay selectable
//!    ([`Formulation`], [`SubproblemSolver`]).
//! 4. Rounding (SE-Sync's): the two leading right singular vectors V of the stacked `Xᵢ`
//!    (from the r×r Gram matrix, Jacobi eigenvalues), a column flipped if most `XᵢV` have a
//!    negative determinant, each projected onto SO(2); translations by the same factored
//!    solve; a final sparse pose adjustment from there (run until no step lowers F), its
//!    headings given their exact translations by that solve; [`certify`] again; if refused,
//!    step 2 from the rank-r point. Escalation stops at `max_rank`.
//!
//! Deviation from SE-Sync: the certificate is of the rounded, polished rank-2 poses (which is
//! what is returned), not of the rank-r SDP point; F is summed edge by edge at the eliminated
//! translations, not as tr(X Q_R Xᵀ) (KITTI's weights lose 1e-3 absolute in the quadratic
//! form); λ_max for the preconditioner's regularisation is Gershgorin's bound, not a Lanczos
//! estimate (at most a factor ~2 larger).

use crate::certificate::{Certificate, CertificateOptions, assemble_q, certify};
use crate::sesync::{chordal_weights, kappa_tau};
use crate::spa::{RotationError, SpaSettings, SparsePoseAdjustment, spa_cost};
use crate::spd::{BlockPattern, SpdSolver};
use faer::sparse::linalg::matmul::sparse_dense_matmul;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Accum, MatMut, MatRef, Par};
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraph, PoseGraphView};
use slam_core::{Pose2, Result, SlamError, normalize_angle};

/// How the rank-r subproblems are solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SubproblemSolver {
    /// Riemannian trust region with truncated conjugate gradients (Absil, Baker & Gallivan
    /// 2007; SE-Sync's solver).
    TrustRegion,
    /// Preconditioned Riemannian conjugate gradients with Armijo backtracking (the earlier
    /// solver, kept for the paired comparison in docs/pose-graphs.md).
    ConjugateGradient,
}

/// How the rank-r problem holds the translations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Formulation {
    /// SE-Sync's simplified problem (the default): over the rotations only, the translations
    /// eliminated through a factored translational Laplacian.
    Simplified,
    /// The translations kept as free variables in Y (the earlier formulation, kept for the
    /// paired comparison in docs/pose-graphs.md; the CG solver always uses it).
    Explicit,
}

/// Where the staircase starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartMode {
    /// The verified local solve at rank 2; the staircase only when it is not certified.
    Local,
    /// SE-Sync's: the given poses lifted to rank `initial_rank`, the rank-r problem solved,
    /// rounded, polished and certified, the rank raised while that fails.
    Lifted,
}

/// Settings of the trust-region subproblem solver; the defaults are SE-Sync's (`SESyncOpts`
/// and the `TNTParams` it leaves at their defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct TrustRegionSettings {
    /// Stop when the Riemannian gradient's norm is below this (SE-Sync `grad_norm_tol`).
    pub gradient_tolerance: f64,
    /// Stop when the preconditioned gradient's norm is below this
    /// (`preconditioned_grad_norm_tol`).
    pub preconditioned_gradient_tolerance: f64,
    /// Stop when an accepted step lowers F by less than this fraction
    /// (`rel_func_decrease_tol`).
    pub relative_decrease_tolerance: f64,
    /// Stop when an accepted step is shorter than this (`stepsize_tol`).
    pub stepsize_tolerance: f64,
    /// Outer iterations (`max_iterations`).
    pub max_iterations: u32,
    /// Truncated-CG iterations per outer iteration (`max_tCG_iterations`).
    pub max_inner_iterations: u32,
    /// Initial trust-region radius, in the preconditioner's norm (`TNTParams::Delta0`).
    pub initial_radius: f64,
    /// tCG stops when ‖r‖ ≤ ‖r₀‖·min(κ, ‖r₀‖^θ) (`STPCG_kappa`, `STPCG_theta`).
    pub kappa: f64,
    pub theta: f64,
    /// The preconditioner is (Q + λI)⁻¹ with λ = λ_max(Q)/(c − 1), so its condition number
    /// is at most c (`reg_Cholesky_precon_max_condition_number`).
    pub preconditioner_max_condition: f64,
}

impl Default for TrustRegionSettings {
    fn default() -> Self {
        TrustRegionSettings {
            gradient_tolerance: 1e-2,
            preconditioned_gradient_tolerance: 1e-4,
            relative_decrease_tolerance: 1e-7,
            stepsize_tolerance: 1e-3,
            max_iterations: 1000,
            max_inner_iterations: 10000,
            initial_radius: 1.0,
            kappa: 0.1,
            theta: 0.5,
            preconditioner_max_condition: 1e6,
        }
    }
}

/// Settings of the staircase.
#[derive(Clone, Debug, PartialEq)]
pub struct StaircaseSettings {
    /// The local solver's settings (its rotation error is forced to chordal).
    pub spa: SpaSettings,
    /// Highest rank tried (≥ 3).
    pub max_rank: usize,
    /// First rank of [`StartMode::Lifted`] (SE-Sync's `r0`, 5).
    pub initial_rank: usize,
    pub start: StartMode,
    pub solver: SubproblemSolver,
    /// The trust region's formulation of the rank-r problem.
    pub formulation: Formulation,
    pub trust_region: TrustRegionSettings,
    /// Iterations per rank of [`SubproblemSolver::ConjugateGradient`].
    pub max_riemannian_iterations: u32,
    pub certificate: CertificateOptions,
}

impl Default for StaircaseSettings {
    fn default() -> Self {
        StaircaseSettings {
            spa: SpaSettings {
                max_iterations: 500,
                function_tolerance: 1e-12,
                parameter_tolerance: 0.0,
                rotation_error: RotationError::Chordal,
                ..SpaSettings::default()
            },
            max_rank: 10,
            initial_rank: 5,
            start: StartMode::Local,
            solver: SubproblemSolver::TrustRegion,
            formulation: Formulation::Simplified,
            trust_region: TrustRegionSettings::default(),
            max_riemannian_iterations: 5000,
            certificate: CertificateOptions::default(),
        }
    }
}

/// The staircase's result.
#[derive(Clone, Debug, PartialEq)]
pub struct StaircaseOutcome {
    pub report: OptimizeReport,
    pub certificate: Certificate,
    /// Rank at which the certified (or last) poses were rounded: 2 when the local solve was
    /// certified directly.
    pub rank: usize,
    /// Iterations of the rank-r solver, all ranks (trust region: outer iterations).
    pub riemannian_iterations: u32,
    /// Hessian-vector products of the truncated CG, all ranks (0 for the CG solver).
    pub hessian_vector_products: u64,
    /// Levenberg–Marquardt iterations of the local solves (the first and each polish).
    pub local_iterations: u32,
    /// Each rank-r solve, in order.
    pub ranks: Vec<RankStep>,
}

/// One rung of the staircase: what the rank-r point says about the relaxation.
#[derive(Clone, Debug, PartialEq)]
pub struct RankStep {
    pub rank: usize,
    /// F at the rank-r point Y: an upper bound on the semidefinite relaxation's optimum
    /// (YYᵀ is feasible for it), equal to it when S(Y) ⪰ 0.
    pub objective: f64,
    /// The smallest eigenvalue of S(Y) (shift-and-invert estimate), when the next rung
    /// computed it (a negative one is the saddle escape's direction).
    pub min_eigenvalue: Option<f64>,
    /// F of the rounded, polished rank-2 poses.
    pub rounded: f64,
    /// Why the certificate refused them (`None`: certified).
    pub refused: Option<String>,
    /// Eigenvalues of XᵀX (r×r, X the stacked rotation rows), descending: the rank-r point's
    /// spectrum (an exact relaxation's solution has two equal to n and the rest 0).
    pub spectrum: Vec<f64>,
}

/// Y at rank r: per node 3 rows of r entries (2 rotation rows, the translation row).
#[derive(Clone, Debug)]
struct Lifted {
    r: usize,
    y: Vec<f64>,
}

impl Lifted {
    fn from_poses(poses: &[Pose2], r: usize) -> Lifted {
        let mut y = vec![0.0; 3 * r * poses.len()];
        for (i, p) in poses.iter().enumerate() {
            let (s, c) = p.theta.sin_cos();
            let rows = [[c, s], [-s, c], [p.x, p.y]];
            for (k, row) in rows.iter().enumerate() {
                y[(3 * i + k) * r] = row[0];
                y[(3 * i + k) * r + 1] = row[1];
            }
        }
        Lifted { r, y }
    }

    fn row(&self, i: usize, k: usize) -> &[f64] {
        &self.y[(3 * i + k) * self.r..(3 * i + k + 1) * self.r]
    }

    /// With one more (zero) column.
    fn widen(&self) -> Lifted {
        let (r, n3) = (self.r, self.y.len() / self.r);
        let mut y = vec![0.0; n3 * (r + 1)];
        for row in 0..n3 {
            y[row * (r + 1)..row * (r + 1) + r].copy_from_slice(&self.y[row * r..row * r + r]);
        }
        Lifted { r: r + 1, y }
    }

    /// Orthonormalises each node's two rotation rows (polar retraction: (XXᵀ)^(-1/2) X).
    fn retract(&mut self) {
        let r = self.r;
        let n = self.y.len() / (3 * r);
        for i in 0..n {
            let base = 3 * i * r;
            let (a, rest) = self.y[base..base + 2 * r].split_at_mut(r);
            let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(x, y)| x * y).sum::<f64>();
            let (g00, g01, g11) = (dot(a, a), dot(a, rest), dot(rest, rest));
            // (G)^(-1/2) for the 2×2 SPD Gram matrix G: with s = √det, t = √(tr + 2s),
            // √G = (G + sI)/t, and its inverse is (√G)⁻¹ = t·(G + sI)⁻¹.
            let s = (g00 * g11 - g01 * g01).max(0.0).sqrt();
            let t = (g00 + g11 + 2.0 * s).sqrt();
            let (m00, m01, m11) = ((g00 + s) / t, g01 / t, (g11 + s) / t);
            let det = m00 * m11 - m01 * m01;
            if !(det.is_finite() && det > 0.0) {
                continue;
            }
            let (w00, w01, w11) = (m11 / det, -m01 / det, m00 / det);
            for k in 0..r {
                let (u, v) = (a[k], rest[k]);
                a[k] = w00 * u + w01 * v;
                rest[k] = w01 * u + w11 * v;
            }
        }
    }
}

/// The lifted objective and its Euclidean gradient (∂/∂Y), summed from edge residuals.
fn objective_and_gradient(y: &Lifted, edges: &[GraphEdge], grad: Option<&mut [f64]>) -> f64 {
    let r = y.r;
    let mut f = 0.0;
    let mut g = grad;
    if let Some(g) = g.as_deref_mut() {
        g.iter_mut().for_each(|v| *v = 0.0);
    }
    let mut er = vec![0.0; 2 * r];
    let mut et = vec![0.0; r];
    for e in edges {
        let (i, j) = (e.from as usize, e.to as usize);
        let (kappa, tau) = kappa_tau(&e.information);
        let (s, c) = e.measurement.theta.sin_cos();
        // R̃ᵀ = [[c, s], [−s, c]]; Eᵣ = Xⱼ − R̃ᵀXᵢ; eₜ = pⱼ − pᵢ − t̃ᵀXᵢ.
        let (xi0, xi1, pi) = (y.row(i, 0), y.row(i, 1), y.row(i, 2));
        let (xj0, xj1, pj) = (y.row(j, 0), y.row(j, 1), y.row(j, 2));
        let (tx, ty) = (e.measurement.x, e.measurement.y);
        for k in 0..r {
            er[k] = xj0[k] - (c * xi0[k] + s * xi1[k]);
            er[r + k] = xj1[k] - (-s * xi0[k] + c * xi1[k]);
            et[k] = pj[k] - pi[k] - (tx * xi0[k] + ty * xi1[k]);
        }
        f += kappa * er.iter().map(|v| v * v).sum::<f64>()
            + tau * et.iter().map(|v| v * v).sum::<f64>();
        if let Some(g) = g.as_deref_mut() {
            let at = |node: usize, row: usize, k: usize| (3 * node + row) * r + k;
            for k in 0..r {
                // ∂/∂Xⱼ = 2κEᵣ; ∂/∂Xᵢ = −2κR̃Eᵣ − 2τt̃eₜ; ∂/∂pⱼ = 2τeₜ = −∂/∂pᵢ.
                g[at(j, 0, k)] += 2.0 * kappa * er[k];
                g[at(j, 1, k)] += 2.0 * kappa * er[r + k];
                g[at(i, 0, k)] -= 2.0 * (kappa * (c * er[k] - s * er[r + k]) + tau * tx * et[k]);
                g[at(i, 1, k)] -= 2.0 * (kappa * (s * er[k] + c * er[r + k]) + tau * ty * et[k]);
                g[at(j, 2, k)] += 2.0 * tau * et[k];
                g[at(i, 2, k)] -= 2.0 * tau * et[k];
            }
        }
    }
    f
}

/// Projects `d` onto the tangent space at `y`: rotation rows `ξ − sym(ξXᵀ)X`.
fn project(y: &Lifted, d: &mut [f64]) {
    let r = y.r;
    let n = y.y.len() / (3 * r);
    for i in 0..n {
        let x0 = y.row(i, 0).to_vec();
        let x1 = y.row(i, 1).to_vec();
        let base = 3 * i * r;
        let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
        let (d0, d1) = (&d[base..base + r], &d[base + r..base + 2 * r]);
        let m00 = dot(d0, &x0);
        let m11 = dot(d1, &x1);
        let m01 = 0.5 * (dot(d0, &x1) + dot(d1, &x0));
        for k in 0..r {
            let (a, b) = (x0[k], x1[k]);
            d[base + k] -= m00 * a + m01 * b;
            d[base + r + k] -= m01 * a + m11 * b;
        }
    }
}

/// Preconditioned Riemannian conjugate gradients (Polak–Ribière+, the previous direction
/// carried over by tangent projection, Armijo backtracking) on the rank-r problem from `y`.
fn riemannian_descent(
    mut y: Lifted,
    edges: &[GraphEdge],
    precond: &mut SpdSolver,
    max_iterations: u32,
) -> (Lifted, u32) {
    let r = y.r;
    let dim = y.y.len();
    let mut grad = vec![0.0; dim];
    let mut f = objective_and_gradient(&y, edges, Some(&mut grad));
    let mut col = vec![0.0; dim / r];
    let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    // z = P(M⁻¹ P(∇F)), the preconditioned Riemannian gradient.
    let mut precondition = |y: &Lifted, grad: &[f64]| -> (Vec<f64>, Vec<f64>) {
        let mut pg = grad.to_vec();
        project(y, &mut pg);
        let mut z = pg.clone();
        for k in 0..r {
            for (row, v) in col.iter_mut().enumerate() {
                *v = z[row * r + k];
            }
            precond.solve(&mut col);
            for (row, v) in col.iter().enumerate() {
                z[row * r + k] = *v;
            }
        }
        project(y, &mut z);
        (pg, z)
    };
    let (mut pg, mut z) = precondition(&y, &grad);
    let mut d: Vec<f64> = z.iter().map(|v| -v).collect();
    let mut alpha = 1.0;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let mut slope = dot(&pg, &d);
        if slope >= 0.0 {
            // Not a descent direction: restart along the preconditioned gradient.
            d = z.iter().map(|v| -v).collect();
            slope = dot(&pg, &d);
        }
        if slope.is_nan() || slope >= 0.0 || -slope <= 1e-24 * f.max(f64::MIN_POSITIVE) {
            break;
        }
        let mut accepted = None;
        for _ in 0..60 {
            let mut trial = y.clone();
            trial
                .y
                .iter_mut()
                .zip(&d)
                .for_each(|(v, di)| *v += alpha * di);
            trial.retract();
            let ft = objective_and_gradient(&trial, edges, None);
            if ft <= f + 1e-4 * alpha * slope {
                accepted = Some((trial, ft));
                break;
            }
            alpha *= 0.5;
        }
        let Some((next, fnext)) = accepted else { break };
        let decrease = f - fnext;
        y = next;
        f = objective_and_gradient(&y, edges, Some(&mut grad));
        let (pg_new, z_new) = precondition(&y, &grad);
        // β = max(0, ⟨g⁺, z⁺ − P(z)⟩ / ⟨g, z⟩), with z carried to the new tangent space.
        let mut z_old = z.clone();
        project(&y, &mut z_old);
        let denom = dot(&pg, &z);
        let beta = if denom > 0.0 {
            (dot(&pg_new, &z_new) - dot(&pg_new, &z_old)).max(0.0) / denom
        } else {
            0.0
        };
        project(&y, &mut d);
        d.iter_mut()
            .zip(&z_new)
            .for_each(|(di, zi)| *di = beta * *di - zi);
        pg = pg_new;
        z = z_new;
        alpha = (alpha * 2.0).min(1e3);
        if decrease <= 1e-15 * f.max(f64::MIN_POSITIVE) {
            break;
        }
    }
    (y, iterations)
}

fn dot(u: &[f64], v: &[f64]) -> f64 {
    u.iter().zip(v).map(|(a, b)| a * b).sum()
}

/// Q with both triangles, for faer's sparse × dense products.
fn full_matrix(pattern: &BlockPattern, q: &[f64]) -> Result<SparseColMat<usize, f64>> {
    let p = pattern.pattern();
    let mut triplets = Vec::with_capacity(2 * q.len());
    for col in 0..p.n {
        let range = p.col_ptr[col]..p.col_ptr[col + 1];
        for (&row, &v) in p.row_idx[range.clone()].iter().zip(&q[range]) {
            triplets.push(Triplet::new(row, col, v));
            if row != col {
                triplets.push(Triplet::new(col, row, v));
            }
        }
    }
    SparseColMat::try_new_from_triplets(p.n, p.n, &triplets)
        .map_err(|e| SlamError::new(format!("staircase: Q does not assemble: {e:?}")))
}

/// The translations eliminated (SE-Sync's simplified problem, Rosen et al. IJRR 2019, Sec. 4):
/// for rotation rows X the optimal translations are P(X) = −L̃⁻¹·(BᵀX), with B the
/// rotation–translation block of Q and L̃ the translational Laplacian L(W^τ) without one
/// anchor node per connected component (any translation is optimal up to a shift per
/// component, so anchoring gives the same reduced matrix as the pseudo-inverse). L̃ is
/// factored once; Q_R·X = A·X − B·L̃⁻¹·BᵀX = (Q·[X; P(X)])_rot costs two sparse products and
/// one two-triangle solve.
struct Reduction {
    /// Per node: its row in L̃, `None` for the component anchors.
    index: Vec<Option<usize>>,
    laplacian: SpdSolver,
    /// Scratch: Q·W (3n×r) and the right-hand side of the L̃ solve.
    product: Vec<f64>,
    rhs: Vec<f64>,
}

impl Reduction {
    fn new(n: usize, edges: &[GraphEdge]) -> Result<Reduction> {
        let mut index = vec![None; n];
        let roots = crate::certificate::component_roots(n, edges);
        let mut next = 0;
        for (i, slot) in index.iter_mut().enumerate() {
            if roots.binary_search(&i).is_err() {
                *slot = Some(next);
                next += 1;
            }
        }
        let pairs: Vec<(usize, usize)> = edges
            .iter()
            .filter_map(|e| Some((index[e.from as usize]?, index[e.to as usize]?)))
            .collect();
        let pattern = BlockPattern::new(next, 1, pairs);
        let mut values = vec![0.0; pattern.pattern().nnz()];
        for e in edges.iter().filter(|e| e.from != e.to) {
            let tau = kappa_tau(&e.information).1;
            let (a, b) = (index[e.from as usize], index[e.to as usize]);
            for k in [a, b].into_iter().flatten() {
                pattern.add_pair(&mut values, k, k, &[tau]);
            }
            if let (Some(a), Some(b)) = (a, b) {
                pattern.add_pair(&mut values, a, b, &[-tau]);
            }
        }
        let mut laplacian = SpdSolver::new(pattern.pattern().clone())?;
        if next > 0 && !laplacian.factorize(&values) {
            return Err(SlamError::new(
                "staircase: the anchored translational Laplacian does not factorise",
            ));
        }
        Ok(Reduction {
            index,
            laplacian,
            product: Vec::new(),
            rhs: Vec::new(),
        })
    }

    /// Overwrites the translation rows of `w` (3n×r, row-major) with P(X) of its rotation rows.
    fn eliminate(&mut self, q: &SparseColMat<usize, f64>, w: &mut [f64], r: usize) {
        let n = self.index.len();
        for i in 0..n {
            w[(3 * i + 2) * r..(3 * i + 3) * r].fill(0.0);
        }
        self.product.resize(w.len(), 0.0);
        sparse_dense_matmul(
            MatMut::from_row_major_slice_mut(&mut self.product, 3 * n, r),
            Accum::Replace,
            q.as_ref(),
            MatRef::from_row_major_slice(w, 3 * n, r),
            1.0,
            Par::Seq,
        );
        let rows = self.index.iter().flatten().count();
        if rows == 0 {
            return;
        }
        self.rhs.resize(rows * r, 0.0);
        for (i, k) in self.index.iter().enumerate() {
            if let Some(k) = *k {
                for c in 0..r {
                    self.rhs[k * r + c] = -self.product[(3 * i + 2) * r + c];
                }
            }
        }
        self.laplacian.solve_rows(&mut self.rhs, r);
        for (i, k) in self.index.iter().enumerate() {
            if let Some(k) = *k {
                w[(3 * i + 2) * r..(3 * i + 3) * r].copy_from_slice(&self.rhs[k * r..(k + 1) * r]);
            }
        }
    }
}

/// Zeroes the translation rows of a 3n×r block.
fn zero_translations(d: &mut [f64], r: usize) {
    for row in d.chunks_exact_mut(3 * r) {
        row[2 * r..].fill(0.0);
    }
}

/// The rank-r problem's constant data: Q (both triangles), the elimination of the
/// translations, and the regularised Cholesky preconditioner: of (Q + λI) when the translations
/// are explicit, of SE-Sync's L(W̃^ρ) + λI (the rotational connection Laplacian, 2n×2n) when
/// they are eliminated.
struct RankProblem<'a> {
    edges: &'a [GraphEdge],
    q: SparseColMat<usize, f64>,
    precond: SpdSolver,
    reduction: Reduction,
    /// The rank-r problem is over the rotations only (translations always P(X)).
    simplified: bool,
    /// Scratch of the 2n-row preconditioner solve.
    rotation_rows: Vec<f64>,
}

impl RankProblem<'_> {
    /// F at `y` (whose translations are current) and, if asked, its Euclidean gradient, summed
    /// edge by edge; simplified: the gradient of F(X, P(X)), which is the rotation rows of the
    /// full gradient since ∂F/∂P = 0 at P(X).
    fn objective(&self, y: &Lifted, grad: Option<&mut [f64]>) -> f64 {
        match grad {
            Some(g) => {
                let f = objective_and_gradient(y, self.edges, Some(g));
                if self.simplified {
                    zero_translations(g, y.r);
                }
                f
            }
            None => objective_and_gradient(y, self.edges, None),
        }
    }

    /// Sets the translation rows of `y` to P(X) (simplified only).
    fn complete(&mut self, y: &mut Lifted) {
        if self.simplified {
            let r = y.r;
            self.reduction.eliminate(&self.q, &mut y.y, r);
        }
    }

    /// The retraction: polar on each rotation block, then the translations re-eliminated.
    fn retract(&mut self, y: &mut Lifted) {
        y.retract();
        self.complete(y);
    }

    /// The tangent projection (simplified: the translation rows are not variables).
    fn project(&self, y: &Lifted, d: &mut [f64]) {
        project(y, d);
        if self.simplified {
            zero_translations(d, y.r);
        }
    }

    /// M⁻¹ applied column by column, then projected onto the tangent space at `y`
    /// (SE-Sync's `precondition`).
    fn precondition(&mut self, y: &Lifted, v: &[f64]) -> Vec<f64> {
        let r = y.r;
        let mut z = v.to_vec();
        if self.simplified {
            let rows = &mut self.rotation_rows;
            rows.clear();
            for node in z.chunks_exact(3 * r) {
                rows.extend_from_slice(&node[..2 * r]);
            }
            self.precond.solve_rows(rows, r);
            for (node, sol) in z.chunks_exact_mut(3 * r).zip(rows.chunks_exact(2 * r)) {
                node[..2 * r].copy_from_slice(sol);
            }
        } else {
            self.precond.solve_rows(&mut z, r);
        }
        self.project(y, &mut z);
        z
    }

    /// out = α·Q·V (explicit) or α·Q_R·V in the rotation rows (simplified; the translation rows
    /// are then Q's translation rows of [V; P(V)], zero up to the solve's rounding).
    fn q_product(&mut self, v: &[f64], r: usize, out: &mut [f64], alpha: f64) {
        let rows = v.len() / r;
        let mut lifted_v;
        let v_full = if self.simplified {
            lifted_v = v.to_vec();
            self.reduction.eliminate(&self.q, &mut lifted_v, r);
            lifted_v.as_slice()
        } else {
            v
        };
        sparse_dense_matmul(
            MatMut::from_row_major_slice_mut(out, rows, r),
            Accum::Replace,
            self.q.as_ref(),
            MatRef::from_row_major_slice(v_full, rows, r),
            alpha,
            Par::Seq,
        );
    }

    /// The Riemannian Hessian at `y` along the tangent vector `v`:
    /// P_Y(2Q·V − 2·blkdiag(Λᵢ ⊕ 0)·V) = P_Y(2 S(Y)·V), the Euclidean Hessian less the
    /// Weingarten term sym(∇F_i X_iᵀ)·V_i of the Stiefel factors (Absil et al. 2008, eq. 5.15).
    /// Simplified: Q·V is Q_R·V = (Q·[V; P(V)])_rot.
    fn hessian(&mut self, y: &Lifted, lambdas: &[[f64; 3]], v: &[f64], out: &mut [f64]) {
        let r = y.r;
        self.q_product(v, r, out, 2.0);
        for (i, l) in lambdas.iter().enumerate() {
            let base = 3 * i * r;
            for k in 0..r {
                let (a, b) = (v[base + k], v[base + r + k]);
                out[base + k] -= 2.0 * (l[0] * a + l[1] * b);
                out[base + r + k] -= 2.0 * (l[1] * a + l[2] * b);
            }
        }
        self.project(y, out);
    }
}

/// Λᵢ = sym(½∇Fᵢ·Xᵢᵀ) per node, (Λ₀₀, Λ₀₁, Λ₁₁).
fn lambda_blocks(y: &Lifted, grad: &[f64]) -> Vec<[f64; 3]> {
    let r = y.r;
    let n = y.y.len() / (3 * r);
    (0..n)
        .map(|i| {
            let g = |row: usize| &grad[(3 * i + row) * r..(3 * i + row + 1) * r];
            let (x0, x1) = (y.row(i, 0), y.row(i, 1));
            [
                0.5 * dot(g(0), x0),
                0.25 * (dot(g(0), x1) + dot(g(1), x0)),
                0.5 * dot(g(1), x1),
            ]
        })
        .collect()
}

/// Iteration counts of one rank-r solve.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct SolveStats {
    iterations: u32,
    hessian_vector_products: u64,
}

/// Steihaug–Toint truncated preconditioned CG on the trust-region subproblem
/// `min ⟨g, s⟩ + ½⟨s, H s⟩, ‖s‖_M ≤ Δ` (Conn, Gould & Toint 2000, Alg. 7.5.1; the M-norms
/// by their recurrences, as SE-Sync's STPCG). Returns the step, H·step, and the iterations.
fn truncated_cg(
    problem: &mut RankProblem<'_>,
    y: &Lifted,
    lambdas: &[[f64; 3]],
    grad: &[f64],
    delta: f64,
    settings: &TrustRegionSettings,
) -> (Vec<f64>, Vec<f64>, u32, bool) {
    let dim = grad.len();
    let mut s = vec![0.0; dim];
    let mut hs = vec![0.0; dim];
    let mut r = grad.to_vec();
    let mut z = problem.precondition(y, &r);
    let mut d: Vec<f64> = z.iter().map(|v| -v).collect();
    let mut hd = vec![0.0; dim];
    let mut rz = dot(&r, &z);
    let (mut s_m2, mut s_m_d, mut d_m2) = (0.0, 0.0, rz);
    let r0 = dot(&r, &r).sqrt();
    let target = r0 * r0.powf(settings.theta).min(settings.kappa);
    let mut iterations = 0;
    let mut boundary = false;
    while iterations < settings.max_inner_iterations {
        iterations += 1;
        problem.hessian(y, lambdas, &d, &mut hd);
        let curvature = dot(&d, &hd);
        let alpha = rz / curvature;
        let next_m2 = s_m2 + 2.0 * alpha * s_m_d + alpha * alpha * d_m2;
        if curvature.is_nan() || curvature <= 0.0 || next_m2 >= delta * delta || !alpha.is_finite()
        {
            // Negative curvature or leaving the region: go to the boundary along d.
            let tau = if d_m2 > 0.0 {
                (-s_m_d
                    + (s_m_d * s_m_d + d_m2 * (delta * delta - s_m2))
                        .max(0.0)
                        .sqrt())
                    / d_m2
            } else {
                0.0
            };
            for k in 0..dim {
                s[k] += tau * d[k];
                hs[k] += tau * hd[k];
            }
            boundary = true;
            break;
        }
        for k in 0..dim {
            s[k] += alpha * d[k];
            hs[k] += alpha * hd[k];
            r[k] += alpha * hd[k];
        }
        s_m2 = next_m2;
        if dot(&r, &r).sqrt() <= target {
            break;
        }
        z = problem.precondition(y, &r);
        let rz_next = dot(&r, &z);
        let beta = rz_next / rz;
        rz = rz_next;
        s_m_d = beta * (s_m_d + alpha * d_m2);
        d_m2 = rz + beta * beta * d_m2;
        for k in 0..dim {
            d[k] = -z[k] + beta * d[k];
        }
    }
    (s, hs, iterations, boundary)
}

/// The Riemannian trust region with truncated CG (Absil, Baker & Gallivan 2007, Alg. 1;
/// SE-Sync's TNT, its acceptance and radius rules: ρ > 0.05 accepts, ρ < 0.05 shrinks by
/// 0.25, ρ > 0.9 on the boundary grows by 2.5) on the rank-r problem from `y`.
fn trust_region(
    mut y: Lifted,
    problem: &mut RankProblem<'_>,
    settings: &TrustRegionSettings,
) -> (Lifted, SolveStats) {
    const ETA1: f64 = 0.05;
    const ETA2: f64 = 0.9;
    const SHRINK: f64 = 0.25;
    const GROW: f64 = 2.5;
    let dim = y.y.len();
    let mut egrad = vec![0.0; dim];
    let mut f = problem.objective(&y, Some(&mut egrad));
    let mut delta = settings.initial_radius;
    let mut stats = SolveStats::default();
    let mut fresh = true;
    let mut grad = vec![0.0; dim];
    let mut lambdas = Vec::new();
    while stats.iterations < settings.max_iterations {
        if fresh {
            grad.copy_from_slice(&egrad);
            problem.project(&y, &mut grad);
            let gnorm = dot(&grad, &grad).sqrt();
            let pg = problem.precondition(&y, &grad);
            if gnorm < settings.gradient_tolerance
                || dot(&pg, &pg).sqrt() < settings.preconditioned_gradient_tolerance
            {
                break;
            }
            lambdas = lambda_blocks(&y, &egrad);
            fresh = false;
        }
        stats.iterations += 1;
        let (step, hstep, inner, on_boundary) =
            truncated_cg(problem, &y, &lambdas, &grad, delta, settings);
        stats.hessian_vector_products += u64::from(inner);
        let predicted = -(dot(&grad, &step) + 0.5 * dot(&step, &hstep));
        let mut trial = y.clone();
        trial.y.iter_mut().zip(&step).for_each(|(v, s)| *v += s);
        problem.retract(&mut trial);
        let ft = problem.objective(&trial, None);
        let rho = if predicted > 0.0 {
            (f - ft) / predicted
        } else {
            f64::NEG_INFINITY
        };
        if rho < ETA1 {
            delta *= SHRINK;
        } else if rho > ETA2 && on_boundary {
            delta *= GROW;
        }
        if rho > ETA1 {
            let decrease = f - ft;
            let step_norm = dot(&step, &step).sqrt();
            y = trial;
            f = problem.objective(&y, Some(&mut egrad));
            fresh = true;
            if decrease < settings.relative_decrease_tolerance * f.abs()
                || step_norm < settings.stepsize_tolerance
            {
                break;
            }
        } else if delta < 1e-14 * settings.initial_radius {
            break;
        }
    }
    (y, stats)
}

/// The λ-weighted certificate matrix S(Y) = Q − blkdiag(Λᵢ ⊕ 0) at a rank-r point, Λᵢ =
/// sym(Gᵢ Xᵢᵀ) with Gᵢ the rotation rows of ½∇F (= (QY)ᵢ).
fn certificate_matrix(
    pattern: &BlockPattern,
    q: &[f64],
    y: &Lifted,
    edges: &[GraphEdge],
) -> Vec<f64> {
    let r = y.r;
    let n = y.y.len() / (3 * r);
    let mut grad = vec![0.0; y.y.len()];
    objective_and_gradient(y, edges, Some(&mut grad));
    let mut s = q.to_vec();
    for i in 0..n {
        let g = |row: usize| &grad[(3 * i + row) * r..(3 * i + row + 1) * r];
        let dot = |u: &[f64], v: &[f64]| 0.5 * u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
        let (x0, x1) = (y.row(i, 0), y.row(i, 1));
        let l00 = dot(g(0), x0);
        let l11 = dot(g(1), x1);
        let l01 = 0.5 * (dot(g(0), x1) + dot(g(1), x0));
        let slot = pattern.slot(i, i).expect("diagonal block");
        s[pattern.index(i, 0, slot, 0)] -= l00;
        s[pattern.index(i, 1, slot, 0)] -= l01;
        s[pattern.index(i, 1, slot, 1)] -= l11;
    }
    s
}

/// The eigenvector of S's smallest eigenvalue and that eigenvalue (shift-and-invert power
/// iteration, σ grown tenfold until S + σI factorises).
fn lowest_eigenvector(
    pattern: &BlockPattern,
    s: &[f64],
    solver: &mut SpdSolver,
) -> Option<(Vec<f64>, f64)> {
    let diag = pattern.diagonal();
    let max_diag = diag.iter().map(|&d| s[d].abs()).fold(0.0, f64::max);
    let mut sigma = 1e-12 * max_diag.max(f64::MIN_POSITIVE);
    let shifted = |sigma: f64| {
        let mut v = s.to_vec();
        for &d in &diag {
            v[d] += sigma;
        }
        v
    };
    let mut ok = false;
    for _ in 0..700 {
        if solver.factorize(&shifted(sigma)) {
            ok = true;
            break;
        }
        sigma *= 10.0;
        if sigma > 10.0 * max_diag + 1.0 {
            break;
        }
    }
    if !ok {
        return None;
    }
    let dim = diag.len();
    let mut v: Vec<f64> = (0..dim)
        .map(|i| 1.0 + ((i * 7919) % 101) as f64 / 101.0)
        .collect();
    let mut lambda = f64::NAN;
    for _ in 0..200 {
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
        let mut sv = vec![0.0; dim];
        pattern.mul_add(s, &v, &mut sv);
        let next: f64 = v.iter().zip(&sv).map(|(a, b)| a * b).sum();
        let done = (next - lambda).abs() <= 1e-10 * next.abs().max(1e-12);
        lambda = next;
        if done {
            break;
        }
        solver.solve(&mut v);
    }
    Some((v, lambda))
}

/// Eigen-decomposition of a small symmetric matrix (cyclic Jacobi): eigenvalues and the
/// column-major eigenvectors.
fn jacobi_eigen(mut a: Vec<f64>, m: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0; m * m];
    for i in 0..m {
        v[i * m + i] = 1.0;
    }
    for _ in 0..100 {
        let off: f64 = (0..m)
            .flat_map(|p| (0..m).filter(move |&q| q != p).map(move |q| (p, q)))
            .map(|(p, q)| a[p * m + q] * a[p * m + q])
            .sum();
        if off
            <= 1e-30
                * (0..m)
                    .map(|i| a[i * m + i] * a[i * m + i])
                    .sum::<f64>()
                    .max(1e-300)
        {
            break;
        }
        for p in 0..m {
            for q in p + 1..m {
                let apq = a[p * m + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = 0.5 * (a[q * m + q] - a[p * m + p]) / apq;
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..m {
                    let (akp, akq) = (a[k * m + p], a[k * m + q]);
                    a[k * m + p] = c * akp - s * akq;
                    a[k * m + q] = s * akp + c * akq;
                }
                for k in 0..m {
                    let (apk, aqk) = (a[p * m + k], a[q * m + k]);
                    a[p * m + k] = c * apk - s * aqk;
                    a[q * m + k] = s * apk + c * aqk;
                }
                for k in 0..m {
                    let (vkp, vkq) = (v[k * m + p], v[k * m + q]);
                    v[k * m + p] = c * vkp - s * vkq;
                    v[k * m + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..m).map(|i| a[i * m + i]).collect(), v)
}

/// The stacked rotation rows' Gram matrix XᵀX (r×r, row-major).
fn rotation_gram(y: &Lifted) -> Vec<f64> {
    let r = y.r;
    let n = y.y.len() / (3 * r);
    let mut gram = vec![0.0; r * r];
    for i in 0..n {
        for row in 0..2 {
            let x = y.row(i, row);
            for a in 0..r {
                for b in 0..r {
                    gram[a * r + b] += x[a] * x[b];
                }
            }
        }
    }
    gram
}

/// Eigenvalues of XᵀX, descending.
fn rotation_spectrum(y: &Lifted) -> Vec<f64> {
    let mut vals = jacobi_eigen(rotation_gram(y), y.r).0;
    vals.sort_by(|a, b| b.total_cmp(a));
    vals
}

/// SE-Sync's rounding of a rank-r point to headings.
fn round_headings(y: &Lifted) -> Vec<f64> {
    let r = y.r;
    let n = y.y.len() / (3 * r);
    let gram = rotation_gram(y);
    let (vals, vecs) = jacobi_eigen(gram, r);
    let mut order: Vec<usize> = (0..r).collect();
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let col = |k: usize| -> Vec<f64> { (0..r).map(|row| vecs[row * r + order[k]]).collect() };
    let (v0, mut v1) = (col(0), col(1));
    let dot = |u: &[f64], w: &[f64]| u.iter().zip(w).map(|(a, b)| a * b).sum::<f64>();
    // Xᵢ V ≈ Rᵢᵀ·O (2×2); a reflection makes most determinants negative.
    let blocks: Vec<[f64; 4]> = (0..n)
        .map(|i| {
            let (x0, x1) = (y.row(i, 0), y.row(i, 1));
            [dot(x0, &v0), dot(x0, &v1), dot(x1, &v0), dot(x1, &v1)]
        })
        .collect();
    let negative = blocks
        .iter()
        .filter(|b| b[0] * b[3] - b[1] * b[2] < 0.0)
        .count();
    let flip = 2 * negative > n;
    if flip {
        v1.iter_mut().for_each(|x| *x = -*x);
    }
    blocks
        .iter()
        .map(|b| {
            let (b1, b3) = if flip { (-b[1], -b[3]) } else { (b[1], b[3]) };
            // Rᵀ = [[c, s], [−s, c]]: the nearest rotation's angle from the 2×2 block.
            normalize_angle((b1 - b[2]).atan2(b[0] + b3))
        })
        .collect()
}

/// The largest eigenvalue of the symmetric matrix with these upper values, bounded above by
/// Gershgorin's row sums (the preconditioner's regularisation only needs its scale).
fn gershgorin_bound(pattern: &BlockPattern, values: &[f64]) -> f64 {
    let p = pattern.pattern();
    let mut rows = vec![0.0f64; p.n];
    for col in 0..p.n {
        let range = p.col_ptr[col]..p.col_ptr[col + 1];
        for (&row, &v) in p.row_idx[range.clone()].iter().zip(&values[range]) {
            rows[row] += v.abs();
            if row != col {
                rows[col] += v.abs();
            }
        }
    }
    rows.into_iter().fold(0.0, f64::max)
}

/// Poses with these headings and the translations minimising F for them (P(X) by the
/// factored Laplacian), shifted so node `anchor` sits at `at`'s position.
fn translations_for(
    problem: &mut RankProblem<'_>,
    theta: &[f64],
    anchor: usize,
    at: Pose2,
) -> Vec<Pose2> {
    let mut flat = Lifted::from_poses(
        &theta
            .iter()
            .map(|&t| Pose2::new(0.0, 0.0, t))
            .collect::<Vec<_>>(),
        2,
    );
    problem.reduction.eliminate(&problem.q, &mut flat.y, 2);
    let (dx, dy) = (at.x - flat.row(anchor, 2)[0], at.y - flat.row(anchor, 2)[1]);
    (0..theta.len())
        .map(|i| {
            let p = flat.row(i, 2);
            Pose2::new(p[0] + dx, p[1] + dy, theta[i])
        })
        .collect()
}

/// SE-Sync's preconditioner of the simplified problem: the regularised Cholesky factor of
/// L(W̃^ρ) + λI, the rotational connection Laplacian (2n×2n: κ‖Xⱼ − R̃ᵀXᵢ‖² only), λ =
/// λ_max/(c − 1) so the condition number is at most c (λ_max by Gershgorin's bound).
fn rotational_preconditioner(
    n: usize,
    edges: &[GraphEdge],
    max_condition: f64,
) -> Result<SpdSolver> {
    let pattern = BlockPattern::new(n, 2, edges.iter().map(|e| (e.from as usize, e.to as usize)));
    let mut values = vec![0.0; pattern.pattern().nnz()];
    for e in edges.iter().filter(|e| e.from != e.to) {
        let (i, j) = (e.from as usize, e.to as usize);
        let kappa = kappa_tau(&e.information).0;
        let (s, c) = e.measurement.theta.sin_cos();
        let diag = [kappa, 0.0, 0.0, kappa];
        pattern.add_pair(&mut values, i, i, &diag);
        pattern.add_pair(&mut values, j, j, &diag);
        // The (i, j) block of Q's rotation part: −κ·PᵀR̃P (edge_blocks' top-left 2×2).
        pattern.add_pair(
            &mut values,
            i,
            j,
            &[-kappa * c, kappa * s, -kappa * s, -kappa * c],
        );
    }
    let lambda = gershgorin_bound(&pattern, &values) / (max_condition - 1.0).max(1.0);
    for d in pattern.diagonal() {
        values[d] += lambda;
    }
    let mut solver = SpdSolver::new(pattern.pattern().clone())?;
    if !solver.factorize(&values) {
        return Err(SlamError::new(
            "staircase: the regularised rotational connection Laplacian does not factorise",
        ));
    }
    Ok(solver)
}

/// The staircase on `graph` (its poses the start, one fixed node the gauge).
pub fn staircase(
    graph: &PoseGraphView<'_>,
    settings: &StaircaseSettings,
) -> Result<StaircaseOutcome> {
    if settings.max_rank < 3 {
        return Err(SlamError::new(format!(
            "staircase: max_rank {} is below 3",
            settings.max_rank
        )));
    }
    if settings.start == StartMode::Lifted
        && !(2..=settings.max_rank).contains(&settings.initial_rank)
    {
        return Err(SlamError::new(format!(
            "staircase: initial_rank {} is not in 2..=max_rank ({})",
            settings.initial_rank, settings.max_rank
        )));
    }
    let edges = graph.edges.as_slice();
    let weighted = chordal_weights(edges);
    let mut spa = SparsePoseAdjustment::new(SpaSettings {
        rotation_error: RotationError::Chordal,
        ..settings.spa.clone()
    });
    // The polish from a rounded point: that point is already within ~1e-12·F of the optimum
    // in F (the objective is flat along the long chains), so a stop on relative decrease would
    // end it at once, short of the optimum in the poses; it runs until no step lowers F.
    let mut polish = SparsePoseAdjustment::new(SpaSettings {
        rotation_error: RotationError::Chordal,
        function_tolerance: 0.0,
        ..settings.spa.clone()
    });
    let n = graph.poses.len();
    let mut local_iterations = 0;
    let (mut report, mut certificate, mut y, mut solve_first) = match settings.start {
        StartMode::Local => {
            let report = spa.optimize(graph)?;
            local_iterations += report.iterations;
            let certificate = certify(&report.poses, &weighted, &settings.certificate)?;
            let y = Lifted::from_poses(&report.poses, 2);
            (report, certificate, y, false)
        }
        StartMode::Lifted => {
            crate::spa::validate(graph)?;
            let cost = spa_cost(graph.poses.as_slice(), edges, RotationError::Chordal)?;
            let report = OptimizeReport {
                poses: graph.poses.as_slice().to_vec(),
                iterations: 0,
                initial_cost: cost,
                final_cost: cost,
                converged: false,
            };
            let certificate = certify(graph.poses.as_slice(), &weighted, &settings.certificate)?;
            let mut y = Lifted::from_poses(graph.poses.as_slice(), 2);
            while y.r < settings.initial_rank {
                y = y.widen();
            }
            (report, certificate, y, true)
        }
    };
    let initial_cost = report.initial_cost;
    let mut rank = 2;
    let mut stats = SolveStats::default();
    let mut ranks: Vec<RankStep> = Vec::new();
    let outcome = |report: OptimizeReport,
                   certificate: Certificate,
                   rank: usize,
                   stats: SolveStats,
                   local_iterations: u32,
                   ranks: Vec<RankStep>| {
        let mut report = report;
        report.initial_cost = initial_cost;
        report.iterations = local_iterations + stats.iterations;
        StaircaseOutcome {
            report,
            certificate,
            rank,
            riemannian_iterations: stats.iterations,
            hessian_vector_products: stats.hessian_vector_products,
            local_iterations,
            ranks,
        }
    };
    if certificate.certified || n < 2 {
        return Ok(outcome(
            report,
            certificate,
            rank,
            stats,
            local_iterations,
            ranks,
        ));
    }
    let anchor = graph.fixed.iter().position(|&f| f).unwrap_or(0);
    let (pattern, q) = assemble_q(n, &weighted);
    // The CG solver works on the explicit formulation only (kept for the paired comparison).
    let simplified = settings.formulation == Formulation::Simplified
        && settings.solver == SubproblemSolver::TrustRegion;
    let precond = if simplified {
        rotational_preconditioner(
            n,
            &weighted,
            settings.trust_region.preconditioner_max_condition,
        )?
    } else {
        let diag = pattern.diagonal();
        let mut precond_vals = q.clone();
        let regularisation = match settings.solver {
            SubproblemSolver::TrustRegion => {
                gershgorin_bound(&pattern, &q)
                    / (settings.trust_region.preconditioner_max_condition - 1.0).max(1.0)
            }
            // The CG solver's own choice, unchanged: 1e-6 of the mean diagonal.
            SubproblemSolver::ConjugateGradient => {
                1e-6 * diag.iter().map(|&d| q[d]).sum::<f64>() / diag.len() as f64
            }
        };
        for &d in &diag {
            precond_vals[d] += regularisation;
        }
        let mut precond = SpdSolver::new(pattern.pattern().clone())?;
        if !precond.factorize(&precond_vals) {
            return Err(SlamError::new("staircase: Q + λI does not factorise"));
        }
        precond
    };
    let mut problem = RankProblem {
        edges: &weighted,
        q: full_matrix(&pattern, &q)?,
        precond,
        reduction: Reduction::new(n, &weighted)?,
        simplified,
        rotation_rows: Vec::new(),
    };
    problem.complete(&mut y);
    let mut eig_solver = SpdSolver::new(pattern.pattern().clone())?;
    loop {
        if !solve_first {
            let s = certificate_matrix(&pattern, &q, &y, &weighted);
            let Some((v, lambda)) = lowest_eigenvector(&pattern, &s, &mut eig_solver) else {
                break;
            };
            if let Some(last) = ranks.last_mut() {
                last.min_eigenvalue = Some(lambda);
            }
            // At the top rank S(Y) is still estimated: it says whether Y solved the relaxation.
            if lambda >= 0.0 || y.r >= settings.max_rank {
                break;
            }
            // Escape along v in the new column: F changes by α²·vᵀSv < 0 to second order.
            let lifted = y.widen();
            let f0 = problem.objective(&lifted, None);
            let scale = (y.y.iter().map(|v| v * v).sum::<f64>()).sqrt();
            let mut alpha = scale;
            let mut escaped = None;
            for _ in 0..60 {
                let mut trial = lifted.clone();
                let r = trial.r;
                for (row, vi) in v.iter().enumerate() {
                    trial.y[row * r + r - 1] += alpha * vi;
                }
                problem.retract(&mut trial);
                if problem.objective(&trial, None) < f0 {
                    escaped = Some(trial);
                    break;
                }
                alpha *= 0.5;
            }
            let Some(start) = escaped else { break };
            y = start;
        }
        solve_first = false;
        let (solved, its) = match settings.solver {
            SubproblemSolver::TrustRegion => trust_region(y, &mut problem, &settings.trust_region),
            SubproblemSolver::ConjugateGradient => {
                let (solved, its) = riemannian_descent(
                    y,
                    &weighted,
                    &mut problem.precond,
                    settings.max_riemannian_iterations,
                );
                (
                    solved,
                    SolveStats {
                        iterations: its,
                        hessian_vector_products: 0,
                    },
                )
            }
        };
        stats.iterations += its.iterations;
        stats.hessian_vector_products += its.hessian_vector_products;
        y = solved;
        rank = y.r;
        // Round, re-solve the translations, polish at rank 2, certify.
        let theta = round_headings(&y);
        let anchor_pose = graph.poses[anchor];
        let offset = normalize_angle(anchor_pose.theta - theta[anchor]);
        let theta: Vec<f64> = theta.iter().map(|t| normalize_angle(t + offset)).collect();
        // Translations by the same factored solve: P(X) of the rounded rotations.
        let rounded = translations_for(&mut problem, &theta, anchor, anchor_pose);
        let start = PoseGraph {
            poses: rounded,
            fixed: graph.fixed.to_vec(),
            edges: edges.to_vec(),
        };
        let mut polished = polish.optimize(&start.view())?;
        local_iterations += polished.iterations;
        // The polished headings with their exact least-squares translations: LM stops with
        // the translations stationary only to its rounding floor, and the duality gap
        // Σ τ eₜ·(tⱼ − tᵢ) is exactly the translations' stationarity (kitti_07: 1.5e-5 after
        // LM, above its 1.2e-5 tolerance); F can only go down, up to rounding.
        let headings: Vec<f64> = polished.poses.iter().map(|p| p.theta).collect();
        let exact = translations_for(&mut problem, &headings, anchor, graph.poses[anchor]);
        let exact_cost = spa_cost(&exact, edges, RotationError::Chordal)?;
        // (Up to the solve's rounding: kitti_07's exact ones are 3e-13 higher.)
        if exact_cost <= polished.final_cost * (1.0 + 1e-12) {
            polished.poses = exact;
            polished.final_cost = exact_cost;
        }
        let c = certify(&polished.poses, &weighted, &settings.certificate)?;
        ranks.push(RankStep {
            rank: y.r,
            objective: problem.objective(&y, None),
            min_eigenvalue: None,
            rounded: c.objective,
            refused: c.reason(),
            spectrum: rotation_spectrum(&y),
        });
        if c.objective < certificate.objective || c.certified {
            report = polished;
            certificate = c;
        }
        if certificate.certified {
            break;
        }
    }
    Ok(outcome(
        report,
        certificate,
        rank,
        stats,
        local_iterations,
        ranks,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::winding_ring;

    /// The edge-summed gradient is the objective's derivative, and the objective at rank 2 is F.
    #[test]
    fn the_lifted_gradient_is_the_derivative_of_the_objective() {
        let (graph, wound) = winding_ring(7, 3, true);
        let edges = chordal_weights(&graph.edges);
        let mut y = Lifted::from_poses(&wound, 2).widen();
        for (k, v) in y.y.iter_mut().enumerate() {
            *v += 0.01 * ((k * 37 % 13) as f64 - 6.0);
        }
        let mut g = vec![0.0; y.y.len()];
        let f = objective_and_gradient(&y, &edges, Some(&mut g));
        for k in (0..y.y.len()).step_by(5) {
            let h = 1e-6;
            let mut a = y.clone();
            a.y[k] += h;
            let mut b = y.clone();
            b.y[k] -= h;
            let numeric = (objective_and_gradient(&a, &edges, None)
                - objective_and_gradient(&b, &edges, None))
                / (2.0 * h);
            assert!(
                (numeric - g[k]).abs() < 1e-5 * (1.0 + f),
                "{k}: {numeric} vs {}",
                g[k]
            );
        }
        let y2 = Lifted::from_poses(&wound, 2);
        let f2 = objective_and_gradient(&y2, &edges, None);
        let want = crate::sesync::objective(&wound, &edges).unwrap();
        assert!((f2 - want).abs() < 1e-9 * want, "{f2} vs {want}");
    }

    fn rank_problem(edges: &[GraphEdge], n: usize) -> RankProblem<'_> {
        let (pattern, q) = assemble_q(n, edges);
        let mut precond = SpdSolver::new(pattern.pattern().clone()).unwrap();
        let mut vals = q.clone();
        let lambda = gershgorin_bound(&pattern, &q) / (1e6 - 1.0);
        for d in pattern.diagonal() {
            vals[d] += lambda;
        }
        assert!(precond.factorize(&vals));
        RankProblem {
            edges,
            q: full_matrix(&pattern, &q).unwrap(),
            precond,
            reduction: Reduction::new(n, edges).unwrap(),
            simplified: false,
            rotation_rows: Vec::new(),
        }
    }

    fn simplified_problem(edges: &[GraphEdge], n: usize) -> RankProblem<'_> {
        let (pattern, q) = assemble_q(n, edges);
        RankProblem {
            edges,
            q: full_matrix(&pattern, &q).unwrap(),
            precond: rotational_preconditioner(n, edges, 1e6).unwrap(),
            reduction: Reduction::new(n, edges).unwrap(),
            simplified: true,
            rotation_rows: Vec::new(),
        }
    }

    /// Q_R·V = (A − B·C⁺·Bᵀ)·V, the dense formula with C⁺ = (C + J/n)⁻¹ − J/n (C the
    /// connected graph's translational Laplacian, J = 11ᵀ), equals the anchored sparse one.
    #[test]
    fn the_reduced_product_is_the_dense_schur_complement() {
        let (graph, wound) = winding_ring(9, 4, true);
        let edges = chordal_weights(&graph.edges);
        let n = wound.len();
        let (pattern, q) = assemble_q(n, &edges);
        let dense = |row: usize, col: usize| {
            let mut e = vec![0.0; 3 * n];
            e[col] = 1.0;
            let mut out = vec![0.0; 3 * n];
            pattern.mul_add(&q, &e, &mut out);
            out[row]
        };
        let rot: Vec<usize> = (0..3 * n).filter(|k| k % 3 != 2).collect();
        let tr: Vec<usize> = (0..n).map(|i| 3 * i + 2).collect();
        // (C + J/n)⁻¹ by Gauss–Jordan with partial pivoting.
        let mut m: Vec<Vec<f64>> = (0..n)
            .map(|a| {
                let mut row: Vec<f64> = (0..n)
                    .map(|b| dense(tr[a], tr[b]) + 1.0 / n as f64)
                    .collect();
                row.extend((0..n).map(|b| f64::from(u8::from(a == b))));
                row
            })
            .collect();
        for col in 0..n {
            let piv = (col..n)
                .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
                .unwrap();
            m.swap(col, piv);
            let d = m[col][col];
            m[col].iter_mut().for_each(|v| *v /= d);
            for row in 0..n {
                if row != col {
                    let f = m[row][col];
                    let pivot_row = m[col].clone();
                    m[row]
                        .iter_mut()
                        .zip(&pivot_row)
                        .for_each(|(v, p)| *v -= f * p);
                }
            }
        }
        let pinv = |a: usize, b: usize| m[a][n + b] - 1.0 / n as f64;
        let r = 3;
        let v: Vec<f64> = (0..2 * n * r)
            .map(|k| ((k * 31 + 7) % 23) as f64 / 23.0 - 0.5)
            .collect();
        // B·C⁺·Bᵀ·V and A·V, dense.
        let bt_v: Vec<Vec<f64>> = (0..n)
            .map(|t| {
                (0..r)
                    .map(|c| {
                        (0..2 * n)
                            .map(|k| dense(tr[t], rot[k]) * v[k * r + c])
                            .sum()
                    })
                    .collect()
            })
            .collect();
        let mut want = vec![0.0; 2 * n * r];
        for (k, &row) in rot.iter().enumerate() {
            for c in 0..r {
                let av: f64 = (0..2 * n).map(|l| dense(row, rot[l]) * v[l * r + c]).sum();
                let bcb: f64 = (0..n)
                    .map(|t| {
                        dense(row, tr[t]) * (0..n).map(|u| pinv(t, u) * bt_v[u][c]).sum::<f64>()
                    })
                    .sum();
                want[k * r + c] = av - bcb;
            }
        }
        let mut problem = simplified_problem(&edges, n);
        let mut full = vec![0.0; 3 * n * r];
        for i in 0..n {
            for row in 0..2 {
                full[(3 * i + row) * r..(3 * i + row + 1) * r]
                    .copy_from_slice(&v[(2 * i + row) * r..(2 * i + row + 1) * r]);
            }
        }
        let mut got = vec![0.0; 3 * n * r];
        problem.q_product(&full, r, &mut got, 1.0);
        let scale = want.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for i in 0..n {
            for row in 0..2 {
                for c in 0..r {
                    let (g, w) = (got[(3 * i + row) * r + c], want[(2 * i + row) * r + c]);
                    assert!(
                        g.is_finite() && (g - w).abs() <= 1e-10 * scale,
                        "{g} vs {w}"
                    );
                }
            }
            // The translation rows of Q·[V; P(V)] vanish: P(V) is the minimiser.
            for c in 0..r {
                assert!(got[(3 * i + 2) * r + c].abs() <= 1e-10 * scale);
            }
        }
        // And Vᵀ·Q_R·V is the minimum over the translations of the full quadratic form.
        let mut lifted = full.clone();
        problem.reduction.eliminate(&problem.q, &mut lifted, r);
        let quad = |w: &[f64]| {
            let mut out = vec![0.0; w.len()];
            for c in 0..r {
                let col: Vec<f64> = (0..3 * n).map(|k| w[k * r + c]).collect();
                let mut qc = vec![0.0; 3 * n];
                pattern.mul_add(&q, &col, &mut qc);
                for k in 0..3 * n {
                    out[k * r + c] = qc[k];
                }
            }
            dot(w, &out)
        };
        let best = quad(&lifted);
        assert!((best - dot(&v, &want)).abs() <= 1e-10 * best.abs().max(scale));
        let mut other = lifted.clone();
        other[5 * r] += 0.1; // node 1's translation row
        assert!(quad(&other) > best);
    }

    /// The Hessian tests' point: the wound ring of 9 poses lifted to rank 3 and pushed off
    /// the manifold (and off any critical point) by a fixed pattern, not yet retracted; with
    /// its chordal edges and pose count.
    fn off_critical_ring() -> (Vec<GraphEdge>, usize, Lifted) {
        let (graph, wound) = winding_ring(9, 4, true);
        let mut y = Lifted::from_poses(&wound, 2).widen();
        for (k, v) in y.y.iter_mut().enumerate() {
            *v += 0.05 * ((k * 37 % 13) as f64 - 6.0);
        }
        (chordal_weights(&graph.edges), wound.len(), y)
    }

    /// Simplified: the Hessian is the second derivative of F(X, P(X)) along the retraction.
    #[test]
    fn the_simplified_hessian_is_the_second_derivative_of_the_reduced_objective() {
        let (edges, n, mut y) = off_critical_ring();
        let mut problem = simplified_problem(&edges, n);
        problem.retract(&mut y);
        let mut egrad = vec![0.0; y.y.len()];
        let f0 = problem.objective(&y, Some(&mut egrad));
        let lambdas = lambda_blocks(&y, &egrad);
        let mut v: Vec<f64> = (0..y.y.len())
            .map(|k| ((k * 11 + 3) % 17) as f64 / 17.0 - 0.5)
            .collect();
        problem.project(&y, &mut v);
        let mut hv = vec![0.0; v.len()];
        problem.hessian(&y, &lambdas, &v, &mut hv);
        let mut f_at = |t: f64| {
            let mut z = y.clone();
            z.y.iter_mut().zip(&v).for_each(|(a, b)| *a += t * b);
            problem.retract(&mut z);
            problem.objective(&z, None)
        };
        let h = 1e-4;
        let (fp, fm) = (f_at(h), f_at(-h));
        let first = (fp - fm) / (2.0 * h);
        let second = (fp - 2.0 * f0 + fm) / (h * h);
        let exact = dot(&v, &hv);
        assert!(
            (first - dot(&v, &egrad)).abs() <= 1e-5 * f0.max(1.0),
            "{first}"
        );
        assert!(
            (second - exact).abs() <= 1e-4 * exact.abs().max(1.0),
            "finite difference {second} vs Hessian {exact}"
        );
    }

    /// The Riemannian Hessian is symmetric and is the second derivative of F along the polar
    /// retraction (a second-order retraction) at a non-critical rank-3 point.
    #[test]
    fn the_riemannian_hessian_is_the_second_derivative_along_the_retraction() {
        let (edges, n, mut y) = off_critical_ring();
        let mut problem = rank_problem(&edges, n);
        y.retract();
        let mut egrad = vec![0.0; y.y.len()];
        objective_and_gradient(&y, &edges, Some(&mut egrad));
        let lambdas = lambda_blocks(&y, &egrad);
        let tangent = |seed: usize| {
            let mut v: Vec<f64> = (0..y.y.len())
                .map(|k| ((k * seed + 3) % 17) as f64 / 17.0 - 0.5)
                .collect();
            project(&y, &mut v);
            v
        };
        let (u, v) = (tangent(7), tangent(11));
        let (mut hu, mut hv) = (vec![0.0; u.len()], vec![0.0; v.len()]);
        problem.hessian(&y, &lambdas, &u, &mut hu);
        problem.hessian(&y, &lambdas, &v, &mut hv);
        let (a, b) = (dot(&u, &hv), dot(&v, &hu));
        assert!((a - b).abs() <= 1e-9 * a.abs().max(b.abs()), "{a} vs {b}");
        // d²/dt² F(R(Y + tV)) at 0 = ⟨V, Hess V⟩ + ⟨grad, c''(0)⟩, and the polar retraction's
        // c''(0) is normal to the tangent space, so the Riemannian gradient term vanishes.
        let f_at = |t: f64| {
            let mut z = y.clone();
            z.y.iter_mut().zip(&v).for_each(|(a, b)| *a += t * b);
            z.retract();
            objective_and_gradient(&z, &edges, None)
        };
        let h = 1e-4;
        let second = (f_at(h) - 2.0 * f_at(0.0) + f_at(-h)) / (h * h);
        let exact = dot(&v, &hv);
        assert!(
            (second - exact).abs() <= 1e-4 * exact.abs().max(1.0),
            "finite difference {second} vs Hessian {exact}"
        );
    }

    /// From a perturbed rank-3 point the trust region reaches SE-Sync's gradient tolerance in
    /// a few outer iterations, lowering F at every accepted step.
    #[test]
    fn the_trust_region_reaches_the_gradient_tolerance() {
        let (graph, _) = winding_ring(12, 5, false);
        let truth = graph.poses.clone();
        let edges = chordal_weights(&graph.edges);
        let mut problem = rank_problem(&edges, truth.len());
        let mut y = Lifted::from_poses(&truth, 2).widen();
        for (k, v) in y.y.iter_mut().enumerate() {
            *v += 0.2 * ((k * 29 % 11) as f64 - 5.0) / 5.0;
        }
        y.retract();
        let f0 = objective_and_gradient(&y, &edges, None);
        let settings = TrustRegionSettings {
            preconditioned_gradient_tolerance: 0.0,
            relative_decrease_tolerance: 0.0,
            stepsize_tolerance: 0.0,
            ..TrustRegionSettings::default()
        };
        let (solved, stats) = trust_region(y, &mut problem, &settings);
        let mut g = vec![0.0; solved.y.len()];
        let f = objective_and_gradient(&solved, &edges, Some(&mut g));
        project(&solved, &mut g);
        let gnorm = dot(&g, &g).sqrt();
        assert!(f < f0, "{f} vs {f0}");
        assert!(
            gnorm < settings.gradient_tolerance && stats.iterations < 50,
            "|grad| {gnorm} after {stats:?}"
        );
        assert!(stats.hessian_vector_products >= u64::from(stats.iterations));
    }
}
