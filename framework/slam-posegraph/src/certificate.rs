//! The Lagrangian-dual optimality certificate of planar pose-graph optimisation.
//!
//! With `Yᵢ = [Rᵢᵀ; tᵢᵀ]` (3×2) stacked into Y (3n×2), SE-Sync's objective is `F = tr(YᵀQY)`,
//! Q the 3n×3n connection Laplacian: per edge κ‖Rⱼᵀ − R̃ᵀRᵢᵀ‖²_F + τ‖tⱼᵀ − tᵢᵀ − t̃ᵀRᵢᵀ‖². The
//! constraints RᵢRᵢᵀ = I have multipliers Λᵢ (2×2 symmetric); at a critical point
//! `Λᵢ = sym((QY)ᵢ^rot Rᵢ)` and `S = Q − blkdiag(Λᵢ ⊕ 0)` satisfies SY = 0. If S ⪰ 0, then
//! `Σ tr Λᵢ` is a lower bound on F over all poses (weak duality), so `F − Σ tr Λᵢ` bounds the
//! suboptimality and a zero gap certifies global optimality (Carlone et al., T-RO 2016;
//! Briales & Gonzalez-Jimenez, RA-L 2017, the homogeneous form; SE-Sync's verification).
//!
//! S ⪰ 0 is tested by sparse Cholesky of `S + δI`, δ = `relative_shift`·mean diag(Q) (it always
//! has the 3-dimensional null space spanned by Y's columns and the translation direction). The
//! smallest eigenvalue is estimated by shift-and-invert power iteration: on (S + δI)⁻¹ when that
//! factorises, else on (S + σI)⁻¹ with σ grown tenfold until it does.

use crate::sesync::kappa_tau;
use crate::spd::{BlockPattern, SpdSolver};
use slam_core::stages::GraphEdge;
use slam_core::{Pose2, Result, SlamError};

/// Tolerances of the certificate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CertificateOptions {
    /// δ as a fraction of the mean diagonal of Q.
    pub relative_shift: f64,
    /// Largest duality gap accepted, relative to max(F, 1).
    pub relative_gap: f64,
}

impl Default for CertificateOptions {
    fn default() -> Self {
        CertificateOptions {
            relative_shift: 1e-10,
            relative_gap: 1e-6,
        }
    }
}

/// The outcome of a certification.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Certificate {
    pub certified: bool,
    /// F at the poses (`tr(YᵀQY)`, summed as squares).
    pub objective: f64,
    /// `Σ tr Λᵢ`: a lower bound on F* when S ⪰ 0.
    pub dual_bound: f64,
    /// `objective − dual_bound`.
    pub gap: f64,
    /// Whether S + δI factorised.
    pub psd: bool,
    /// Estimate of S's smallest eigenvalue.
    pub lambda_min: f64,
    /// δ used.
    pub shift: f64,
}

/// Q's blocks for one edge, row-major 3×3: (i,i), (j,j), (i,j), with node i's rows ordered
/// (Rᵢᵀ's two rows, tᵢᵀ) as in `Yᵢ = [Rᵢᵀ; tᵢᵀ]`.
pub fn edge_blocks(e: &GraphEdge) -> [[f64; 9]; 3] {
    let (kappa, tau) = kappa_tau(&e.information);
    let (s, c) = e.measurement.theta.sin_cos();
    let (tx, ty) = (e.measurement.x, e.measurement.y);
    // Rotation: B = [−R̃ᵀP at i, P at j]; translation: a = [−(t̃, 1) at i, e₃ at j].
    let ii = [
        kappa + tau * tx * tx,
        tau * tx * ty,
        tau * tx,
        tau * tx * ty,
        kappa + tau * ty * ty,
        tau * ty,
        tau * tx,
        tau * ty,
        tau,
    ];
    let jj = [kappa, 0.0, 0.0, 0.0, kappa, 0.0, 0.0, 0.0, tau];
    // κ(−R̃ᵀP)ᵀP = −κPᵀR̃P, and τ·a_i a_jᵀ = −τ (t̃, 1) e₃ᵀ.
    let ij = [
        -kappa * c,
        kappa * s,
        -tau * tx,
        -kappa * s,
        -kappa * c,
        -tau * ty,
        0.0,
        0.0,
        -tau,
    ];
    [ii, jj, ij]
}

/// SE-Sync's Q (3n×3n) of `edges` between `n` nodes, on its block pattern: one 3×3 block per
/// node and per edge, as [`edge_blocks`] gives them. Node indices must be in range.
pub fn assemble_q(n: usize, edges: &[GraphEdge]) -> (BlockPattern, Vec<f64>) {
    let pattern = BlockPattern::new(n, 3, edges.iter().map(|e| (e.from as usize, e.to as usize)));
    let mut q = vec![0.0; pattern.pattern().nnz()];
    for e in edges {
        let (i, j) = (e.from as usize, e.to as usize);
        let [ii, jj, ij] = edge_blocks(e);
        pattern.add_pair(&mut q, i, i, &ii);
        pattern.add_pair(&mut q, j, j, &jj);
        if i != j {
            pattern.add_pair(&mut q, i, j, &ij);
        } else {
            // A self-loop: both blocks on the diagonal (ij + ijᵀ).
            let sym: Vec<f64> = (0..9).map(|x| ij[x] + ij[(x % 3) * 3 + x / 3]).collect();
            pattern.add_pair(&mut q, i, i, &sym);
        }
    }
    (pattern, q)
}

/// Certifies `poses` as a global minimiser of SE-Sync's objective on `edges`.
pub fn certify(
    poses: &[Pose2],
    edges: &[GraphEdge],
    options: &CertificateOptions,
) -> Result<Certificate> {
    let n = poses.len();
    if let Some(e) = edges
        .iter()
        .find(|e| e.from as usize >= n || e.to as usize >= n)
    {
        return Err(SlamError::new(format!(
            "edge {}→{}: node index out of range ({n} nodes)",
            e.from, e.to
        )));
    }
    if n == 0 {
        return Err(SlamError::new("cannot certify an empty graph"));
    }
    let (pattern, q) = assemble_q(n, edges);
    // Y's two columns.
    let mut y = [vec![0.0; 3 * n], vec![0.0; 3 * n]];
    for (i, p) in poses.iter().enumerate() {
        let (s, c) = p.theta.sin_cos();
        let rows = [[c, s], [-s, c], [p.x, p.y]];
        for (r, row) in rows.iter().enumerate() {
            y[0][3 * i + r] = row[0];
            y[1][3 * i + r] = row[1];
        }
    }
    let mut qy = [vec![0.0; 3 * n], vec![0.0; 3 * n]];
    for k in 0..2 {
        pattern.mul_add(&q, &y[k], &mut qy[k]);
    }
    // F as a sum of squares rather than tr(YᵀQY): with the weights of SLAM graphs (1e10 on
    // local constraints) the quadratic form cancels to ±1e-4 at an exact optimum F = 0.
    let objective = crate::sesync::objective(poses, edges)?;
    let diag = pattern.diagonal();
    let mean_diag = diag.iter().map(|&d| q[d]).sum::<f64>() / diag.len() as f64;
    let mut s_vals = q.clone();
    let mut dual_bound = 0.0;
    for (i, p) in poses.iter().enumerate() {
        // G = (QY)ᵢ^rot (2×2), Λ = sym(G Rᵢ).
        let g = [
            [qy[0][3 * i], qy[1][3 * i]],
            [qy[0][3 * i + 1], qy[1][3 * i + 1]],
        ];
        let (s, c) = p.theta.sin_cos();
        let r = [[c, -s], [s, c]];
        let gr = |a: usize, b: usize| g[a][0] * r[0][b] + g[a][1] * r[1][b];
        let (l00, l11, l01) = (gr(0, 0), gr(1, 1), 0.5 * (gr(0, 1) + gr(1, 0)));
        dual_bound += l00 + l11;
        let slot = pattern.slot(i, i).expect("diagonal block");
        s_vals[pattern.index(i, 0, slot, 0)] -= l00;
        s_vals[pattern.index(i, 1, slot, 0)] -= l01;
        s_vals[pattern.index(i, 1, slot, 1)] -= l11;
    }
    let shift = options.relative_shift * mean_diag.max(f64::MIN_POSITIVE);
    let mut solver = SpdSolver::new(pattern.pattern().clone())?;
    let shifted = |sigma: f64| {
        let mut v = s_vals.clone();
        for &d in &diag {
            v[d] += sigma;
        }
        v
    };
    let psd = solver.factorize(&shifted(shift));
    let mut sigma = shift;
    if !psd {
        let limit = 10.0 * diag.iter().map(|&d| q[d].abs()).fold(0.0, f64::max) + 1.0;
        if !(limit.is_finite() && shift.is_finite() && shift > 0.0) {
            return Err(SlamError::new(format!(
                "certificate: the cost matrix is not finite (diagonal bound {limit:e}): a measurement or weight is out of range"
            )));
        }
        // σ grows tenfold from `shift` to `limit`; both are finite, so this bound is never
        // reached before `limit` is passed, but it makes the loop's end unconditional.
        let mut factorised = false;
        for _ in 0..MAX_SHIFT_STEPS {
            sigma *= 10.0;
            if solver.factorize(&shifted(sigma)) {
                factorised = true;
                break;
            }
            if sigma > limit {
                break;
            }
        }
        if !factorised {
            return Err(SlamError::new(
                "certificate: S + σI does not factorise even for σ above its Gershgorin bound",
            ));
        }
    }
    let lambda_min = smallest_eigenvalue(&pattern, &s_vals, &mut solver, n);
    let gap = objective - dual_bound;
    Ok(Certificate {
        certified: psd && gap <= options.relative_gap * objective.max(1.0),
        objective,
        dual_bound,
        gap,
        psd,
        lambda_min,
        shift,
    })
}

/// Tenfold steps of the shift σ at most: from the smallest positive f64 to the largest is
/// about 630 of them.
const MAX_SHIFT_STEPS: usize = 700;

/// Rayleigh quotient of S after power iteration with the factorised (S + σI)⁻¹.
fn smallest_eigenvalue(
    pattern: &BlockPattern,
    s_vals: &[f64],
    solver: &mut SpdSolver,
    n: usize,
) -> f64 {
    let dim = 3 * n;
    // A deterministic start with components along every direction.
    let mut v: Vec<f64> = (0..dim)
        .map(|i| 1.0 + ((i * 7919) % 101) as f64 / 101.0)
        .collect();
    let mut rayleigh = f64::NAN;
    for _ in 0..30 {
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
        let mut sv = vec![0.0; dim];
        pattern.mul_add(s_vals, &v, &mut sv);
        let next: f64 = v.iter().zip(&sv).map(|(a, b)| a * b).sum();
        let converged = (next - rayleigh).abs() <= 1e-9 * next.abs().max(1e-12);
        rayleigh = next;
        if converged {
            break;
        }
        solver.solve(&mut v);
    }
    rayleigh
}
