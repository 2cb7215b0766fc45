//! Sparse Cholesky (faer) that analyses the pattern once and refactors numerically many times:
//! Newton iterations and time steps change the values of the Hessian, never its pattern.

use crate::error::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::SparseColMatRef;
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky, factorize_symbolic_cholesky};
use faer::{Conj, MatMut, Side};

pub struct SparseCholesky {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    factored: bool,
    factor_scratch: MemBuffer,
    solve_scratch: MemBuffer,
}

impl SparseCholesky {
    /// Symbolic analysis (AMD fill-reducing ordering, elimination tree, supernodes) of `a`'s
    /// pattern; done once per pattern.
    pub fn analyse(a: SparseColMatRef<'_, usize, f64>) -> Result<Self> {
        let symbolic = factorize_symbolic_cholesky(
            a.symbolic(),
            Side::Lower,
            Default::default(),
            Default::default(),
        )
        .map_err(|e| Error::Solver(format!("symbolic Cholesky failed: {e:?}")))?;
        let par = faer::get_global_parallelism();
        let factor_scratch = MemBuffer::try_new(
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        )
        .map_err(|_| Error::Solver("out of memory for the Cholesky workspace".into()))?;
        let solve_scratch = MemBuffer::try_new(symbolic.solve_in_place_scratch::<f64>(1, par))
            .map_err(|_| Error::Solver("out of memory for the Cholesky workspace".into()))?;
        let mut values = Vec::new();
        values.try_reserve_exact(symbolic.len_val()).map_err(|_| {
            Error::Solver(format!(
                "out of memory for a Cholesky factor of {} values",
                symbolic.len_val()
            ))
        })?;
        values.resize(symbolic.len_val(), 0.0);
        Ok(SparseCholesky {
            symbolic,
            values,
            factored: false,
            factor_scratch,
            solve_scratch,
        })
    }

    /// Numeric factorization of `a` (same pattern as at `analyse`). Fails if `a` is not
    /// numerically positive definite.
    pub fn factor(&mut self, a: SparseColMatRef<'_, usize, f64>) -> Result<()> {
        self.factored = false;
        let par = faer::get_global_parallelism();
        self.symbolic
            .factorize_numeric_llt::<f64>(
                &mut self.values,
                a,
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut self.factor_scratch),
                Default::default(),
            )
            .map_err(|e| Error::Solver(format!("matrix is not positive definite ({e:?})")))?;
        self.factored = true;
        Ok(())
    }

    /// Solves A x = b in place.
    pub fn solve_in_place(&mut self, b: &mut [f64]) -> Result<()> {
        if !self.factored {
            return Err(Error::Solver(
                "solve called without a successful factorization".into(),
            ));
        }
        let n = b.len();
        let rhs = MatMut::from_column_major_slice_mut(b, n, 1);
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            rhs,
            faer::get_global_parallelism(),
            MemStack::new(&mut self.solve_scratch),
        );
        Ok(())
    }

    /// Solves A X = B in place for every column of B at once (one pass over the factor per
    /// block of right-hand sides instead of one per column).
    pub fn solve_columns_in_place(&self, b: MatMut<'_, f64>) -> Result<()> {
        let llt = self.factor_ref()?;
        let par = faer::get_global_parallelism();
        let mut mem =
            MemBuffer::try_new(self.symbolic.solve_in_place_scratch::<f64>(b.ncols(), par))
                .map_err(|_| Error::Solver("out of memory for the Cholesky solve".into()))?;
        llt.solve_in_place_with_conj(Conj::No, b, par, MemStack::new(&mut mem));
        Ok(())
    }

    /// The two halves of a solve. With P K Pᵀ = L Lᵀ (P the fill-reducing permutation,
    /// (Px)ᵢ = x_fwd(i)): `lower_half` maps x ← L⁻¹ P x and `upper_half` maps y ← Pᵀ L⁻ᵀ y, so
    /// upper ∘ lower = K⁻¹ and L⁻¹ P B Pᵀ L⁻ᵀ is a symmetric form of K⁻¹B.
    pub fn lower_half(&self, x: MatMut<'_, f64>) -> Result<()> {
        self.half(x, false)
    }

    pub fn upper_half(&self, y: MatMut<'_, f64>) -> Result<()> {
        self.half(y, true)
    }

    fn half(&self, x: MatMut<'_, f64>, upper: bool) -> Result<()> {
        use faer::sparse::linalg::cholesky::{SymbolicCholeskyRaw, simplicial, supernodal};
        use faer::sparse::linalg::triangular_solve;
        if !self.factored {
            return Err(Error::Solver("no successful factorization".into()));
        }
        let mut x = x;
        let (n, k) = (x.nrows(), x.ncols());
        let par = faer::get_global_parallelism();
        // Row i of the factor's ordering is row fwd(i) of the original one.
        let fwd = self.symbolic.perm().map(|p| p.arrays().0);
        let row = |i: usize| fwd.map_or(i, |f| f[i]);
        // The lower half permutes on the way in (w = P x), the upper half on the way out.
        let mut work =
            faer::Mat::<f64>::from_fn(n, k, |i, j| if upper { x[(i, j)] } else { x[(row(i), j)] });
        match self.symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(sym) => {
                let llt = simplicial::SimplicialLltRef::new(sym, &self.values);
                let l = SparseColMatRef::new(llt.symbolic().factor(), llt.values());
                if upper {
                    triangular_solve::solve_lower_triangular_transpose_in_place(
                        l,
                        Conj::No,
                        work.as_mut(),
                        par,
                    );
                } else {
                    triangular_solve::solve_lower_triangular_in_place(
                        l,
                        Conj::No,
                        work.as_mut(),
                        par,
                    );
                }
            }
            SymbolicCholeskyRaw::Supernodal(sym) => {
                let llt = supernodal::SupernodalLltRef::new(sym, &self.values);
                let mut mem =
                    MemBuffer::try_new(self.symbolic.solve_in_place_scratch::<f64>(k, par))
                        .map_err(|_| {
                            Error::Solver("out of memory for the Cholesky solve".into())
                        })?;
                let stack = MemStack::new(&mut mem);
                if upper {
                    llt.l_transpose_solve_with_conj(Conj::No, work.as_mut(), par, stack);
                } else {
                    llt.l_solve_with_conj(Conj::No, work.as_mut(), par, stack);
                }
            }
        }
        for j in 0..k {
            for i in 0..n {
                let r = if upper { row(i) } else { i };
                x[(r, j)] = work[(i, j)];
            }
        }
        Ok(())
    }

    /// The factor, for solves that bring their own workspace (e.g. from parallel operators).
    pub fn factor_ref(&self) -> Result<LltRef<'_, usize, f64>> {
        if !self.factored {
            return Err(Error::Solver("no successful factorization".into()));
        }
        Ok(LltRef::new(&self.symbolic, &self.values))
    }

    /// Workspace needed by one solve with `ncols` right-hand sides.
    pub fn solve_scratch(&self, ncols: usize) -> faer::dyn_stack::StackReq {
        self.symbolic
            .solve_in_place_scratch::<f64>(ncols, faer::get_global_parallelism())
    }

    /// Values stored in the factor L (memory ≈ 8 bytes each).
    pub fn factor_len(&self) -> usize {
        self.symbolic.len_val()
    }
}
