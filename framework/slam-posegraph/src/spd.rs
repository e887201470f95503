//! Sparse symmetric positive-definite solves on faer's supernodal Cholesky, with the symbolic
//! factorisation (AMD ordering, elimination tree, supernodes) computed once per sparsity pattern
//! and reused for every numeric factorisation on it.
//!
//! Everything runs with `Par::Seq`: results are then bit-identical whatever the thread pool.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use slam_core::{Result, SlamError};

/// The upper triangle of a symmetric n×n matrix in compressed-column form (rows sorted).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UpperPattern {
    pub n: usize,
    pub col_ptr: Vec<usize>,
    pub row_idx: Vec<usize>,
}

impl UpperPattern {
    /// The values a matrix on this pattern needs.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        SymbolicSparseColMatRef::new_checked(self.n, self.n, &self.col_ptr, None, &self.row_idx)
    }
}

/// The upper-triangular pattern of a symmetric matrix made of `b`×`b` blocks, with a block on
/// the diagonal and one per coupled pair, and where each block's entries go.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BlockPattern {
    b: usize,
    /// Per block column k: the sorted block rows m ≤ k it holds (k last).
    rows: Vec<Vec<usize>>,
    pattern: UpperPattern,
}

impl BlockPattern {
    /// `n` blocks of size `b`; `pairs` the coupled blocks (either order, repeats and
    /// self-pairs allowed).
    pub fn new(n: usize, b: usize, pairs: impl IntoIterator<Item = (usize, usize)>) -> Self {
        let mut rows: Vec<Vec<usize>> = (0..n).map(|k| vec![k]).collect();
        for (i, j) in pairs {
            if i != j {
                rows[i.max(j)].push(i.min(j));
            }
        }
        for list in &mut rows {
            list.sort_unstable();
            list.dedup();
        }
        let mut col_ptr = Vec::with_capacity(b * n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for (k, list) in rows.iter().enumerate() {
            for c in 0..b {
                for &m in &list[..list.len() - 1] {
                    row_idx.extend(b * m..b * m + b);
                }
                row_idx.extend(b * k..=b * k + c);
                col_ptr.push(row_idx.len());
            }
        }
        BlockPattern {
            b,
            rows,
            pattern: UpperPattern {
                n: b * n,
                col_ptr,
                row_idx,
            },
        }
    }

    pub fn pattern(&self) -> &UpperPattern {
        &self.pattern
    }

    pub fn block_size(&self) -> usize {
        self.b
    }

    /// Where block (m, k), m ≤ k, sits among block column k's blocks; `None` if not coupled.
    pub fn slot(&self, m: usize, k: usize) -> Option<usize> {
        self.rows[k].binary_search(&m).ok()
    }

    /// Value index of scalar entry (b·m + r, b·k + c) with m the `slot`-th block row of column k.
    pub fn index(&self, k: usize, c: usize, slot: usize, r: usize) -> usize {
        self.pattern.col_ptr[self.b * k + c] + self.b * slot + r
    }

    /// Value indices of the diagonal entries, in order.
    pub fn diagonal(&self) -> Vec<usize> {
        (0..self.pattern.n)
            .map(|i| self.pattern.col_ptr[i + 1] - 1)
            .collect()
    }

    /// Adds block `blk` (row-major b×b) at block row `m`, block column `k` (m ≤ k, coupled);
    /// on the diagonal only its upper triangle is used.
    pub fn add(&self, values: &mut [f64], m: usize, k: usize, slot: usize, blk: &[f64]) {
        let b = self.b;
        debug_assert_eq!(self.rows[k][slot], m);
        let rows = |c: usize| if m == k { c + 1 } else { b };
        for c in 0..b {
            let base = self.index(k, c, slot, 0);
            for r in 0..rows(c) {
                values[base + r] += blk[r * b + c];
            }
        }
    }

    /// Adds a block given for (i, j) in either order: transposed when i > j.
    pub fn add_pair(&self, values: &mut [f64], i: usize, j: usize, blk: &[f64]) {
        let (m, k) = (i.min(j), i.max(j));
        let slot = self.slot(m, k).expect("block pair not in the pattern");
        if i <= j {
            self.add(values, m, k, slot, blk);
        } else {
            let b = self.b;
            let t: Vec<f64> = (0..b * b).map(|x| blk[(x % b) * b + x / b]).collect();
            self.add(values, m, k, slot, &t);
        }
    }

    /// y += A·x for the symmetric matrix with these upper values.
    pub fn mul_add(&self, values: &[f64], x: &[f64], y: &mut [f64]) {
        let p = &self.pattern;
        for col in 0..p.n {
            let range = p.col_ptr[col]..p.col_ptr[col + 1];
            for (&row, &v) in p.row_idx[range.clone()].iter().zip(&values[range]) {
                y[row] += v * x[col];
                if row != col {
                    y[col] += v * x[row];
                }
            }
        }
    }
}

/// A reusable sparse Cholesky solver for matrices on one [`UpperPattern`].
pub struct SpdSolver {
    pattern: UpperPattern,
    symbolic: SymbolicCholesky<usize>,
    factor: Vec<f64>,
    factor_ok: bool,
    factor_buf: MemBuffer,
    solve_buf: MemBuffer,
    /// Scratch of [`SpdSolver::solve_rows`], for its column count.
    block_buf: Option<(usize, MemBuffer)>,
}

impl SpdSolver {
    /// Analyses the pattern (the expensive, pattern-only step).
    pub fn new(pattern: UpperPattern) -> Result<Self> {
        let symbolic = factorize_symbolic_cholesky(
            pattern.symbolic(),
            Side::Upper,
            SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|e| SlamError::new(format!("sparse Cholesky analysis failed: {e:?}")))?;
        let factor_buf = MemBuffer::new(
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        );
        let solve_buf = MemBuffer::new(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
        Ok(SpdSolver {
            factor: vec![0.0; symbolic.len_val()],
            pattern,
            symbolic,
            factor_ok: false,
            factor_buf,
            solve_buf,
            block_buf: None,
        })
    }

    pub fn pattern(&self) -> &UpperPattern {
        &self.pattern
    }

    /// Factorises the matrix with these values on the pattern; `false` if it is not
    /// numerically positive definite.
    pub fn factorize(&mut self, values: &[f64]) -> bool {
        assert_eq!(
            values.len(),
            self.pattern.nnz(),
            "values do not fit the pattern"
        );
        let a = SparseColMatRef::new(self.pattern.symbolic(), values);
        self.factor_ok = self
            .symbolic
            .factorize_numeric_llt(
                &mut self.factor,
                a,
                Side::Upper,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut self.factor_buf),
                Default::default(),
            )
            .is_ok();
        self.factor_ok
    }

    /// Overwrites `rhs` with A⁻¹·rhs for the last successfully factorised A.
    pub fn solve(&mut self, rhs: &mut [f64]) {
        assert!(self.factor_ok, "solve without a successful factorisation");
        let n = self.pattern.n;
        let llt = LltRef::new(&self.symbolic, &self.factor);
        llt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            Par::Seq,
            MemStack::new(&mut self.solve_buf),
        );
    }
}

impl SpdSolver {
    /// Overwrites the n×k row-major block `rhs` with A⁻¹·rhs (all k columns in one pass over
    /// the factor).
    pub fn solve_rows(&mut self, rhs: &mut [f64], k: usize) {
        assert!(self.factor_ok, "solve without a successful factorisation");
        let n = self.pattern.n;
        assert_eq!(rhs.len(), n * k, "block does not fit the pattern");
        if self.block_buf.as_ref().is_none_or(|(cols, _)| *cols != k) {
            let scratch = self.symbolic.solve_in_place_scratch::<f64>(k, Par::Seq);
            self.block_buf = Some((k, MemBuffer::new(scratch)));
        }
        let (_, buf) = self.block_buf.as_mut().expect("just set");
        let llt = LltRef::new(&self.symbolic, &self.factor);
        llt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_row_major_slice_mut(rhs, n, k),
            Par::Seq,
            MemStack::new(buf),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_small_spd_system_and_rejects_an_indefinite_one() {
        // A = [[4, 1, 0], [1, 3, 1], [0, 1, 2]], upper triangle by columns.
        let pattern = UpperPattern {
            n: 3,
            col_ptr: vec![0, 1, 3, 5],
            row_idx: vec![0, 0, 1, 1, 2],
        };
        let mut s = SpdSolver::new(pattern).unwrap();
        assert!(s.factorize(&[4.0, 1.0, 3.0, 1.0, 2.0]));
        let mut x = [5.0, 5.0, 3.0]; // A·(1, 1, 1)
        s.solve(&mut x);
        assert!(x.iter().all(|v| (v - 1.0).abs() < 1e-12), "{x:?}");
        // Two right-hand sides, row-major: columns A·(1, 1, 1) and A·(1, −1, 2).
        let mut block = [5.0, 3.0, 5.0, 0.0, 3.0, 3.0];
        s.solve_rows(&mut block, 2);
        let want = [1.0, 1.0, 1.0, -1.0, 1.0, 2.0];
        assert!(
            block.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{block:?}"
        );
        assert!(!s.factorize(&[4.0, 1.0, 3.0, 1.0, -2.0]));
    }
}
