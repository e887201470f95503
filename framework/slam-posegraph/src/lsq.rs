//! Sparse linear least squares over blocks of unknowns, some of them known (anchored):
//! minimise `Σ w‖Σₖ Aₖxₖ − c‖²` through the normal equations and sparse Cholesky.

use crate::spd::{BlockPattern, SpdSolver};
use slam_core::{Result, SlamError};

/// One residual term `w‖Σₖ Aₖ x_{node k} − c‖²`, `Aₖ` b×b row-major.
pub struct Term<'a> {
    pub blocks: &'a [(usize, [f64; 4])],
    pub c: [f64; 2],
    pub weight: f64,
}

/// Solves for every node's 2-vector, nodes with `known[i] = Some(x)` held at x.
pub fn solve_2d(known: &[Option<[f64; 2]>], terms: &[Term<'_>]) -> Result<Vec<[f64; 2]>> {
    let mut var = vec![None; known.len()];
    let mut nv = 0;
    for (v, k) in var.iter_mut().zip(known) {
        if k.is_none() {
            *v = Some(nv);
            nv += 1;
        }
    }
    let pairs = terms.iter().flat_map(|t| {
        let var = &var;
        t.blocks
            .iter()
            .flat_map(move |a| t.blocks.iter().filter_map(move |b| var[a.0].zip(var[b.0])))
    });
    let pattern = BlockPattern::new(nv, 2, pairs);
    let mut h = vec![0.0; pattern.pattern().nnz()];
    let mut rhs = vec![0.0; 2 * nv];
    let t2 = |a: &[f64; 4]| [a[0], a[2], a[1], a[3]];
    let mul = |a: &[f64; 4], b: &[f64; 4]| {
        [
            a[0] * b[0] + a[1] * b[2],
            a[0] * b[1] + a[1] * b[3],
            a[2] * b[0] + a[3] * b[2],
            a[2] * b[1] + a[3] * b[3],
        ]
    };
    for t in terms {
        // c' = c − Σ_known Aₖxₖ.
        let mut c = t.c;
        for (node, a) in t.blocks {
            if let Some(x) = known[*node] {
                c[0] -= a[0] * x[0] + a[1] * x[1];
                c[1] -= a[2] * x[0] + a[3] * x[1];
            }
        }
        for (ni, ai) in t.blocks {
            let Some(vi) = var[*ni] else { continue };
            let at = t2(ai);
            rhs[2 * vi] += t.weight * (at[0] * c[0] + at[1] * c[1]);
            rhs[2 * vi + 1] += t.weight * (at[2] * c[0] + at[3] * c[1]);
            for (nj, aj) in t.blocks {
                let Some(vj) = var[*nj] else { continue };
                if vi <= vj {
                    let blk = mul(&at, aj).map(|v| v * t.weight);
                    pattern.add_pair(&mut h, vi, vj, &blk);
                }
            }
        }
    }
    let mut solver = SpdSolver::new(pattern.pattern().clone())?;
    if nv > 0 && !solver.factorize(&h) {
        return Err(SlamError::new(
            "the linear system is singular: is every node connected to the anchor node?",
        ));
    }
    if nv > 0 {
        solver.solve(&mut rhs);
    }
    Ok(known
        .iter()
        .zip(&var)
        .map(|(k, v)| match (k, v) {
            (Some(x), _) => *x,
            (None, Some(i)) => [rhs[2 * i], rhs[2 * i + 1]],
            (None, None) => unreachable!("every node is known or a variable"),
        })
        .collect())
}
