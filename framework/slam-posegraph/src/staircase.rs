//! A certifiable solver that scales: the local solve verified by the sparse certificate, and a
//! Riemannian staircase (Boumal's, as in SE-Sync, Rosen et al. IJRR 2019, Algorithm 1) when
//! the verification finds a negative eigenvalue.
//!
//! 1. Sparse pose adjustment on F (chordal heading residual, tight tolerances) from the given
//!    poses, then [`certify`]: on every published benchmark graph this is certified at once
//!    (the rank-2 problem's local optimum is the global one), and costs one sparse Cholesky
//!    per LM iteration plus two for the certificate.
//! 2. Otherwise (S has a negative eigenvalue: a saddle of the rank-2 problem), the rank is
//!    raised: Y (3n×r, node i's rows `Xᵢ` (2×r, orthonormal rows) and translation `pᵢ` (1×r)) gets a
//!    zero column, and the step `Y + α·v·e_{r+1}ᵀ` along the eigenvector v of S's smallest
//!    eigenvalue (a descent direction of the lifted problem, SE-Sync's saddle escape) is
//!    line-searched and retracted. The rank-(r+1) problem
//!    `min Σ κ‖Xⱼ − R̃ᵀXᵢ‖²_F + τ‖pⱼ − pᵢ − t̃ᵀXᵢ‖²` is then solved by preconditioned Riemannian
//!    gradient descent on the product of Stiefel manifolds (tangent projection
//!    `ξ − sym(ξXᵢᵀ)Xᵢ`, polar retraction, Polak–Ribière+ conjugate directions carried over
//!    by projection, Armijo backtracking, preconditioner (Q + δI)⁻¹ by sparse Cholesky,
//!    SE-Sync's choice of preconditioner).
//! 3. Rounding (SE-Sync's): the two leading right singular vectors V of the stacked `Xᵢ`
//!    (from the r×r Gram matrix, Jacobi eigenvalues), a column flipped if most `XᵢV` have a
//!    negative determinant, each projected onto SO(2); translations by linear least squares;
//!    a final sparse pose adjustment from there; [`certify`] again. Escalation stops at
//!    `max_rank`.
//!
//! Deviation from SE-Sync: the rank-r subproblems use preconditioned conjugate gradients, not
//! the truncated-Newton trust region; they are only solved when the rank-2 verification
//! fails (never on the benchmark graphs), and the certificate is of the rounded, polished
//! rank-2 poses, not of the rank-r SDP point.

use crate::certificate::{Certificate, CertificateOptions, assemble_q, certify};
use crate::init;
use crate::sesync::{chordal_weights, kappa_tau};
use crate::spa::{RotationError, SpaSettings, SparsePoseAdjustment};
use crate::spd::{BlockPattern, SpdSolver};
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraph, PoseGraphView};
use slam_core::{Pose2, Result, SlamError, normalize_angle};

/// Settings of the staircase.
#[derive(Clone, Debug, PartialEq)]
pub struct StaircaseSettings {
    /// The local solver's settings (its rotation error is forced to chordal).
    pub spa: SpaSettings,
    /// Highest rank tried (≥ 3).
    pub max_rank: usize,
    /// Riemannian gradient iterations per rank.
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
            max_rank: 6,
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

/// SE-Sync's rounding of a rank-r point to headings.
fn round_headings(y: &Lifted) -> Vec<f64> {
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
    let edges = graph.edges.as_slice();
    let weighted = chordal_weights(edges);
    let mut spa = SparsePoseAdjustment::new(SpaSettings {
        rotation_error: RotationError::Chordal,
        ..settings.spa.clone()
    });
    let mut report = spa.optimize(graph)?;
    let initial_cost = report.initial_cost;
    let mut certificate = certify(&report.poses, &weighted, &settings.certificate)?;
    let mut rank = 2;
    let n = report.poses.len();
    if certificate.certified || n < 2 {
        return Ok(StaircaseOutcome {
            report,
            certificate,
            rank,
        });
    }
    let anchor = graph.fixed.iter().position(|&f| f).unwrap_or(0);
    let (pattern, q) = assemble_q(n, &weighted);
    let diag = pattern.diagonal();
    let mean_diag = diag.iter().map(|&d| q[d]).sum::<f64>() / diag.len() as f64;
    let mut precond_vals = q.clone();
    for &d in &diag {
        precond_vals[d] += 1e-6 * mean_diag;
    }
    let mut precond = SpdSolver::new(pattern.pattern().clone())?;
    if !precond.factorize(&precond_vals) {
        return Err(SlamError::new("staircase: Q + δI does not factorise"));
    }
    let mut eig_solver = SpdSolver::new(pattern.pattern().clone())?;
    let mut y = Lifted::from_poses(&report.poses, 2);
    let mut iterations = report.iterations;
    while y.r < settings.max_rank && !certificate.certified {
        let s = certificate_matrix(&pattern, &q, &y, &weighted);
        let Some((v, lambda)) = lowest_eigenvector(&pattern, &s, &mut eig_solver) else {
            break;
        };
        if lambda >= 0.0 {
            break;
        }
        // Escape along v in the new column: F changes by α²·vᵀSv < 0 to second order.
        let mut lifted = y.widen();
        let f0 = objective_and_gradient(&lifted, &weighted, None);
        let scale = (y.y.iter().map(|v| v * v).sum::<f64>()).sqrt();
        let mut alpha = scale;
        let mut escaped = None;
        for _ in 0..60 {
            let mut trial = lifted.clone();
            let r = trial.r;
            for (row, vi) in v.iter().enumerate() {
                trial.y[row * r + r - 1] += alpha * vi;
            }
            trial.retract();
            if objective_and_gradient(&trial, &weighted, None) < f0 {
                escaped = Some(trial);
                break;
            }
            alpha *= 0.5;
        }
        let Some(start) = escaped else { break };
        lifted = start;
        let (solved, its) = riemannian_descent(
            lifted,
            &weighted,
            &mut precond,
            settings.max_riemannian_iterations,
        );
        iterations += its;
        y = solved;
        rank = y.r;
        // Round, re-solve the translations, polish at rank 2, certify.
        let theta = round_headings(&y);
        let anchor_pose = graph.poses[anchor];
        let offset = normalize_angle(anchor_pose.theta - theta[anchor]);
        let theta: Vec<f64> = theta.iter().map(|t| normalize_angle(t + offset)).collect();
        let xy = init::translations(n, edges, &theta, anchor, [anchor_pose.x, anchor_pose.y])?;
        let rounded: Vec<Pose2> = theta
            .iter()
            .zip(&xy)
            .map(|(t, p)| Pose2::new(p[0], p[1], *t))
            .collect();
        let start = PoseGraph {
            poses: rounded,
            fixed: graph.fixed.to_vec(),
            edges: edges.to_vec(),
        };
        let polished = spa.optimize(&start.view())?;
        iterations += polished.iterations;
        let c = certify(&polished.poses, &weighted, &settings.certificate)?;
        if c.objective < certificate.objective || c.certified {
            report = polished;
            certificate = c;
        }
    }
    report.initial_cost = initial_cost;
    report.iterations = iterations;
    Ok(StaircaseOutcome {
        report,
        certificate,
        rank,
    })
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
}
