//! Sparse Cholesky (faer) that analyses the pattern once and refactors numerically many times:
//! Newton iterations and time steps change the values of the Hessian, never its pattern.

use super::ordering::{self, FillOrdering};
use crate::error::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::SparseColMatRef;
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::{Conj, MatMut, Par, Side};

pub struct SparseCholesky {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    factored: bool,
    factor_scratch: MemBuffer,
    solve_scratch: MemBuffer,
}

impl SparseCholesky {
    /// Symbolic analysis (fill-reducing ordering, elimination tree, supernodes) of `a`'s
    /// pattern; done once per pattern. The ordering is [`ordering::for_matrix`]'s: nested
    /// dissection on large problems, AMD on small ones.
    pub fn analyse(a: SparseColMatRef<'_, usize, f64>) -> Result<Self> {
        Self::analyse_ordered(a, ordering::for_matrix(a.symbolic())?.as_ref())
    }

    /// [`analyse`](Self::analyse) with a given fill-reducing ordering (`None`: AMD), e.g. one
    /// computed from the mesh while the matrix was being assembled.
    pub fn analyse_ordered(
        a: SparseColMatRef<'_, usize, f64>,
        fill: Option<&FillOrdering>,
    ) -> Result<Self> {
        if fill.is_some_and(|f| f.len() != a.nrows()) {
            return Err(Error::Solver(
                "fill-reducing ordering does not match the matrix".into(),
            ));
        }
        let ordering = match fill {
            Some(f) => SymmetricOrdering::Custom(f.perm()),
            None => SymmetricOrdering::Amd,
        };
        let symbolic =
            factorize_symbolic_cholesky(a.symbolic(), Side::Lower, ordering, Default::default())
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

    /// Solves A X = B in place for every column of B (one pass over the factor per chunk of
    /// right-hand sides instead of one per column; chunks run on separate cores).
    pub fn solve_columns_in_place(&self, b: MatMut<'_, f64>) -> Result<()> {
        let llt = self.factor_ref()?;
        in_column_chunks(b, &|chunk, par| {
            let mut mem = MemBuffer::try_new(
                self.symbolic
                    .solve_in_place_scratch::<f64>(chunk.ncols(), par),
            )
            .map_err(|_| Error::Solver("out of memory for the Cholesky solve".into()))?;
            llt.solve_in_place_with_conj(Conj::No, chunk, par, MemStack::new(&mut mem));
            Ok(())
        })
    }

    /// The two halves of a solve. With P K Pᵀ = L Lᵀ (P the fill-reducing permutation,
    /// (Px)ᵢ = x_fwd(i)): `lower_half` maps x ← L⁻¹ P x and `upper_half` maps y ← Pᵀ L⁻ᵀ y, so
    /// upper ∘ lower = K⁻¹ and L⁻¹ P B Pᵀ L⁻ᵀ is a symmetric form of K⁻¹B.
    pub fn lower_half(&self, x: MatMut<'_, f64>) -> Result<()> {
        in_column_chunks(x, &|chunk, par| self.half(chunk, false, par))
    }

    pub fn upper_half(&self, y: MatMut<'_, f64>) -> Result<()> {
        in_column_chunks(y, &|chunk, par| self.half(chunk, true, par))
    }

    fn half(&self, x: MatMut<'_, f64>, upper: bool, par: Par) -> Result<()> {
        use faer::sparse::linalg::cholesky::{SymbolicCholeskyRaw, simplicial, supernodal};
        use faer::sparse::linalg::triangular_solve;
        if !self.factored {
            return Err(Error::Solver("no successful factorization".into()));
        }
        let mut x = x;
        let (n, k) = (x.nrows(), x.ncols());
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

    fn factor_ref(&self) -> Result<LltRef<'_, usize, f64>> {
        if !self.factored {
            return Err(Error::Solver("no successful factorization".into()));
        }
        Ok(LltRef::new(&self.symbolic, &self.values))
    }

    /// Values stored in the factor L (memory ≈ 8 bytes each).
    pub fn factor_len(&self) -> usize {
        self.symbolic.len_val()
    }
}

/// Applies a triangular-solve kernel to `b`, its columns split into one chunk per rayon thread,
/// each chunk with the sequential kernel; a single column gets faer's parallel kernel. Why:
/// faer's parallel sparse triangular solve is slower than its sequential one on several
/// right-hand sides (4 columns of a 269 MB factor: 0.40 s vs 0.11 s on 2 cores), while
/// independent chunks on separate cores raise the throughput when memory bandwidth allows.
fn in_column_chunks(
    b: MatMut<'_, f64>,
    kernel: &(dyn Fn(MatMut<'_, f64>, Par) -> Result<()> + Sync),
) -> Result<()> {
    fn split(
        b: MatMut<'_, f64>,
        pieces: usize,
        kernel: &(dyn Fn(MatMut<'_, f64>, Par) -> Result<()> + Sync),
    ) -> Result<()> {
        let k = b.ncols();
        if pieces <= 1 || k <= 1 {
            return kernel(b, Par::Seq);
        }
        let left_pieces = pieces / 2;
        let (left, right) = b.split_at_col_mut(k * left_pieces / pieces);
        let (l, r) = rayon::join(
            || split(left, left_pieces, kernel),
            || split(right, pieces - left_pieces, kernel),
        );
        l.and(r)
    }
    match b.ncols() {
        0 => Ok(()),
        1 => kernel(b, faer::get_global_parallelism()),
        k => split(b, rayon::current_num_threads().min(k), kernel),
    }
}
