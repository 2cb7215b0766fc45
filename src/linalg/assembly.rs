//! Block-sparse assembly of per-tet 12×12 element matrices and 12-vectors.
//!
//! Every FEM matrix here has one 3×3 block per pair of vertices that share a tet, so the
//! pattern is built once from the topology and each tet knows where its 16 blocks live.
//! Assembly is a *gather*: element matrices are computed in parallel, then each vertex column
//! sums its incident tets' blocks in a fixed order. Each output entry is owned by one task and
//! summed in the same order whatever the thread count, so results are bit-identical for 1 or N
//! threads (a scatter with atomics or per-thread buffers would not be).
//!
//! Layout: the three columns 3j, 3j+1, 3j+2 of free vertex j are contiguous in the value array
//! and each holds, for every neighbour i of j (sorted), the three rows 3i..3i+2.

use super::ordering::{FillOrdering, nested_dissection, use_nested_dissection};
use crate::error::Result;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;
use std::sync::{Arc, OnceLock};

pub type ElementMatrix = SMatrix<f64, 12, 12>;
pub type ElementVector = SVector<f64, 12>;

/// Which mesh vertices are unknowns. Pinned (Dirichlet) vertices are eliminated, not penalized.
#[derive(Debug, Clone)]
pub struct DofMap {
    /// Mesh vertex → free vertex index, or `u32::MAX` when pinned.
    pub free_index: Vec<u32>,
    /// Free vertex index → mesh vertex.
    pub free_vertices: Vec<u32>,
}

impl DofMap {
    pub fn all_free(n: usize) -> Self {
        DofMap {
            free_index: (0..n as u32).collect(),
            free_vertices: (0..n as u32).collect(),
        }
    }

    /// `pinned[v]` marks eliminated vertices.
    pub fn from_pinned(pinned: &[bool]) -> Self {
        let mut free_index = vec![u32::MAX; pinned.len()];
        let mut free_vertices = Vec::new();
        for (v, &p) in pinned.iter().enumerate() {
            if !p {
                free_index[v] = free_vertices.len() as u32;
                free_vertices.push(v as u32);
            }
        }
        DofMap {
            free_index,
            free_vertices,
        }
    }

    pub fn num_free(&self) -> usize {
        self.free_vertices.len()
    }

    /// Free DOFs (3 per free vertex).
    pub fn num_dofs(&self) -> usize {
        3 * self.free_vertices.len()
    }

    /// Gathers the free DOFs of a full 3n vector.
    pub fn restrict(&self, full: &[f64]) -> Vec<f64> {
        self.free_vertices
            .iter()
            .flat_map(|&v| (0..3).map(move |d| full[3 * v as usize + d]))
            .collect()
    }

    /// Writes free DOFs back into a full 3n vector (pinned entries untouched).
    pub fn scatter_into(&self, free: &[f64], full: &mut [f64]) {
        for (i, &v) in self.free_vertices.iter().enumerate() {
            full[3 * v as usize..3 * v as usize + 3].copy_from_slice(&free[3 * i..3 * i + 3]);
        }
    }
}

/// The block sparsity pattern of FEM matrices on one mesh and DOF map, built once.
#[derive(Debug)]
pub struct Pattern {
    pub dofs: DofMap,
    /// Offsets into `neighbours` for each free vertex (CSR of the vertex graph).
    vptr: Vec<usize>,
    neighbours: Vec<u32>,
    /// Per tet, for corner pair (a, b) at `4a + b`: the position of row vertex a in column
    /// vertex b's neighbour list (global index into `neighbours`), or `u32::MAX` if either is pinned.
    slots: Vec<[u32; 16]>,
    /// Per free vertex, its incident (tet, local corner) pairs in tet order.
    inc_ptr: Vec<usize>,
    incidences: Vec<(u32, u8)>,
    /// The DOF-level (3n × 3n) structure, built on first use: vertex-level (scalar) operators
    /// such as skinning eigenmodes' H_w never need it.
    dof_level: OnceLock<DofStructure>,
}

/// CSC structure of the 3n × 3n matrices and where each DOF's diagonal entry lives.
#[derive(Debug)]
struct DofStructure {
    symbolic: SymbolicSparseColMat<usize>,
    /// Value index of each free DOF's diagonal entry.
    diag: Vec<usize>,
}

impl Pattern {
    /// The pattern of a tet connectivity (corner indices into `dofs`' vertices): all it needs
    /// of a mesh, so operators on other cell sets (a submesh, cubature tets) can have one too.
    pub fn new(tets: &[[u32; 4]], dofs: DofMap) -> Arc<Self> {
        let nf = dofs.num_free();
        // Tets with corners renumbered to free indices (u32::MAX for pinned corners).
        let free_tets: Vec<[u32; 4]> = tets
            .par_iter()
            .map(|t| t.map(|v| dofs.free_index[v as usize]))
            .collect();

        // Incidence lists (counting sort, tet order within each vertex).
        let mut inc_ptr = vec![0usize; nf + 1];
        for t in &free_tets {
            for &v in t.iter().filter(|&&v| v != u32::MAX) {
                inc_ptr[v as usize + 1] += 1;
            }
        }
        for i in 0..nf {
            inc_ptr[i + 1] += inc_ptr[i];
        }
        let mut fill = inc_ptr.clone();
        let mut incidences = vec![(0u32, 0u8); inc_ptr[nf]];
        for (ti, t) in free_tets.iter().enumerate() {
            for (c, &v) in t.iter().enumerate() {
                if v != u32::MAX {
                    incidences[fill[v as usize]] = (ti as u32, c as u8);
                    fill[v as usize] += 1;
                }
            }
        }

        // Each free vertex's sorted free neighbours, from its incident tets (parallel, local).
        let lists: Vec<Vec<u32>> = (0..nf)
            .into_par_iter()
            .map(|j| {
                let mut l: Vec<u32> = incidences[inc_ptr[j]..inc_ptr[j + 1]]
                    .iter()
                    .flat_map(|&(t, _)| free_tets[t as usize])
                    .filter(|&v| v != u32::MAX)
                    .collect();
                l.sort_unstable();
                l.dedup();
                l
            })
            .collect();
        let mut vptr = Vec::with_capacity(nf + 1);
        vptr.push(0usize);
        for l in &lists {
            vptr.push(vptr[vptr.len() - 1] + l.len());
        }
        let neighbours: Vec<u32> = lists.into_iter().flatten().collect();

        let slots: Vec<[u32; 16]> = free_tets
            .par_iter()
            .map(|t| {
                let mut s = [u32::MAX; 16];
                for a in 0..4 {
                    for b in 0..4 {
                        let (ra, cb) = (t[a], t[b]);
                        if ra != u32::MAX && cb != u32::MAX {
                            let list = &neighbours[vptr[cb as usize]..vptr[cb as usize + 1]];
                            let p = list.binary_search(&ra).expect("neighbour in pattern");
                            s[4 * a + b] = (vptr[cb as usize] + p) as u32;
                        }
                    }
                }
                s
            })
            .collect();

        Arc::new(Pattern {
            dofs,
            vptr,
            neighbours,
            slots,
            inc_ptr,
            incidences,
            dof_level: OnceLock::new(),
        })
    }

    /// The 3n × 3n CSC structure: column 3j+d holds rows 3i..3i+2 of every neighbour i of j.
    fn dof_structure(&self) -> &DofStructure {
        self.dof_level.get_or_init(|| {
            let (vptr, neighbours) = (&self.vptr, &self.neighbours);
            let nf = self.dofs.num_free();
            let n = 3 * nf;
            let mut col_ptr = Vec::with_capacity(n + 1);
            col_ptr.push(0usize);
            for j in 0..nf {
                let deg = vptr[j + 1] - vptr[j];
                for _ in 0..3 {
                    col_ptr.push(col_ptr[col_ptr.len() - 1] + 3 * deg);
                }
            }
            let mut row_idx = vec![0usize; 9 * neighbours.len()];
            let mut chunks: Vec<&mut [usize]> = Vec::with_capacity(nf);
            let mut rest = row_idx.as_mut_slice();
            for j in 0..nf {
                let (head, tail) = rest.split_at_mut(9 * (vptr[j + 1] - vptr[j]));
                chunks.push(head);
                rest = tail;
            }
            chunks.into_par_iter().enumerate().for_each(|(j, out)| {
                let list = &neighbours[vptr[j]..vptr[j + 1]];
                let rows = list
                    .iter()
                    .flat_map(|&i| (0..3).map(move |r| 3 * i as usize + r));
                for (o, r) in out
                    .iter_mut()
                    .zip(rows.clone().chain(rows.clone()).chain(rows))
                {
                    *o = r;
                }
            });
            let diag: Vec<usize> = (0..n)
                .map(|c| {
                    let (j, d) = (c / 3, c % 3);
                    let p = neighbours[vptr[j]..vptr[j + 1]]
                        .binary_search(&(j as u32))
                        .expect("vertex is its own neighbour");
                    col_ptr[c] + 3 * p + d
                })
                .collect();
            // new_checked validates the (sorted, in-range) structure built above.
            let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
            DofStructure { symbolic, diag }
        })
    }

    pub fn num_dofs(&self) -> usize {
        self.dofs.num_dofs()
    }

    pub fn nnz(&self) -> usize {
        9 * self.neighbours.len()
    }

    /// The fill-reducing ordering for matrices on this pattern with `per_vertex` unknowns per
    /// free vertex (1: vertex-level operators, 3: DOF-level): nested dissection of the vertex
    /// graph, expanded to the unknowns, when [`use_nested_dissection`]; `None` (AMD) otherwise.
    /// Ordering the vertex graph is `per_vertex` times less work for METIS than ordering the
    /// matrix, and it depends only on the mesh, so it can run while values are assembled.
    pub fn fill_ordering(&self, per_vertex: usize) -> Result<Option<FillOrdering>> {
        let nf = self.dofs.num_free();
        if !use_nested_dissection(per_vertex * nf) {
            return Ok(None);
        }
        let vertices = nested_dissection(nf, |j| {
            self.neighbours[self.vptr[j]..self.vptr[j + 1]]
                .iter()
                .map(|&i| i as usize)
        })?;
        Ok(Some(vertices.expand(per_vertex)))
    }

    pub fn symbolic(&self) -> &SymbolicSparseColMat<usize> {
        &self.dof_structure().symbolic
    }

    /// Assembles Σ_t A_t from element matrices `elem(t)` (rows/cols ordered corner-major:
    /// 3a + i). Entries for pinned corners are dropped (eliminated DOFs).
    pub fn assemble_matrix(
        self: &Arc<Self>,
        num_tets: usize,
        elem: impl Fn(usize) -> ElementMatrix + Sync,
    ) -> BlockMatrix {
        let elements: Vec<ElementMatrix> = (0..num_tets).into_par_iter().map(&elem).collect();
        self.gather_matrix(&elements)
    }

    /// Sums precomputed element matrices into a new matrix.
    pub fn gather_matrix(self: &Arc<Self>, elements: &[ElementMatrix]) -> BlockMatrix {
        let mut values = vec![0.0; self.nnz()];
        self.gather_matrix_into(elements, &mut values);
        BlockMatrix {
            pattern: Arc::clone(self),
            values,
        }
    }

    /// Sums element matrices into `values` (overwritten), reusing its allocation.
    pub fn gather_matrix_into(&self, elements: &[ElementMatrix], values: &mut [f64]) {
        assert_eq!(
            elements.len(),
            self.slots.len(),
            "one element matrix per tet"
        );
        assert_eq!(values.len(), self.nnz());
        let nf = self.dofs.num_free();
        // Split the values into one contiguous chunk per free vertex column group.
        let mut chunks: Vec<&mut [f64]> = Vec::with_capacity(nf);
        let mut rest = values;
        for j in 0..nf {
            let len = 9 * (self.vptr[j + 1] - self.vptr[j]);
            let (head, tail) = rest.split_at_mut(len);
            chunks.push(head);
            rest = tail;
        }
        chunks.into_par_iter().enumerate().for_each(|(j, out)| {
            out.fill(0.0);
            let base = self.vptr[j];
            let deg = self.vptr[j + 1] - base;
            for &(t, b) in &self.incidences[self.inc_ptr[j]..self.inc_ptr[j + 1]] {
                let (t, b) = (t as usize, b as usize);
                let ke = &elements[t];
                for a in 0..4 {
                    let slot = self.slots[t][4 * a + b];
                    if slot == u32::MAX {
                        continue;
                    }
                    let p = slot as usize - base;
                    for d in 0..3 {
                        let col = &mut out[3 * d * deg + 3 * p..3 * d * deg + 3 * p + 3];
                        for (r, c) in col.iter_mut().enumerate() {
                            *c += ke[(3 * a + r, 3 * b + d)];
                        }
                    }
                }
            }
        });
    }

    /// Assembles a vertex-level (scalar, free vertices × free vertices) matrix Σ_t X_t from 4×4
    /// element matrices `elem(t)` on the same vertex graph: 9× less work and memory than the
    /// block path for operators of the form X ⊗ I₃ (Laplacians, mass).
    pub fn assemble_scalar(
        &self,
        num_tets: usize,
        elem: impl Fn(usize) -> [[f64; 4]; 4] + Sync,
    ) -> faer::sparse::SparseColMat<usize, f64> {
        assert_eq!(num_tets, self.slots.len(), "one element matrix per tet");
        let elements: Vec<[[f64; 4]; 4]> = (0..num_tets).into_par_iter().map(&elem).collect();
        let nf = self.dofs.num_free();
        let mut values = vec![0.0; self.neighbours.len()];
        let mut chunks: Vec<&mut [f64]> = Vec::with_capacity(nf);
        let mut rest = values.as_mut_slice();
        for j in 0..nf {
            let (head, tail) = rest.split_at_mut(self.vptr[j + 1] - self.vptr[j]);
            chunks.push(head);
            rest = tail;
        }
        chunks.into_par_iter().enumerate().for_each(|(j, out)| {
            let base = self.vptr[j];
            for &(t, b) in &self.incidences[self.inc_ptr[j]..self.inc_ptr[j + 1]] {
                let (t, b) = (t as usize, b as usize);
                for a in 0..4 {
                    let slot = self.slots[t][4 * a + b];
                    if slot != u32::MAX {
                        out[slot as usize - base] += elements[t][a][b];
                    }
                }
            }
        });
        let row_idx: Vec<usize> = self.neighbours.iter().map(|&i| i as usize).collect();
        let sym = SymbolicSparseColMat::new_checked(nf, nf, self.vptr.clone(), None, row_idx);
        faer::sparse::SparseColMat::new(sym, values)
    }

    /// Assembles Σ_t v_t into a free-DOF vector from element vectors `elem(t)`.
    pub fn assemble_vector(&self, elements: &[ElementVector]) -> Vec<f64> {
        assert_eq!(
            elements.len(),
            self.slots.len(),
            "one element vector per tet"
        );
        let nf = self.dofs.num_free();
        let mut out = vec![0.0; 3 * nf];
        out.par_chunks_mut(3).enumerate().for_each(|(j, o)| {
            for &(t, b) in &self.incidences[self.inc_ptr[j]..self.inc_ptr[j + 1]] {
                let e = &elements[t as usize];
                for d in 0..3 {
                    o[d] += e[3 * b as usize + d];
                }
            }
        });
        out
    }
}

/// y = A x for a symmetric CSC matrix holding both triangles, computed as Aᵀx so each output
/// is one column's dot product: parallel, no write conflicts, bit-identical for any thread count.
pub fn symmetric_mul(a: SparseColMatRef<'_, usize, f64>, x: &[f64]) -> Vec<f64> {
    let (cp, ri, v) = (a.symbolic().col_ptr(), a.symbolic().row_idx(), a.val());
    (0..a.ncols())
        .into_par_iter()
        .map(|c| (cp[c]..cp[c + 1]).map(|k| v[k] * x[ri[k]]).sum())
        .collect()
}

/// Adds `d[i]` to each diagonal entry of a square CSC matrix whose pattern holds its
/// diagonal (every matrix assembled on a [`Pattern`] does).
pub fn add_to_diagonal(a: &mut faer::sparse::SparseColMat<usize, f64>, d: &[f64]) {
    assert_eq!(a.nrows(), d.len(), "one diagonal value per row");
    let col_ptr = a.symbolic().col_ptr().to_vec();
    let rows = a.symbolic().row_idx().to_vec();
    let values = a.val_mut();
    for (j, &dj) in d.iter().enumerate() {
        let slot = (col_ptr[j]..col_ptr[j + 1])
            .find(|&s| rows[s] == j)
            .expect("a stored diagonal entry");
        values[slot] += dj;
    }
}

/// A square sparse matrix on a [`Pattern`] (free DOFs only).
#[derive(Debug, Clone)]
pub struct BlockMatrix {
    pub pattern: Arc<Pattern>,
    pub values: Vec<f64>,
}

impl BlockMatrix {
    pub fn as_faer(&self) -> SparseColMatRef<'_, usize, f64> {
        SparseColMatRef::new(self.pattern.symbolic().as_ref(), &self.values)
    }

    pub fn nrows(&self) -> usize {
        self.pattern.num_dofs()
    }

    /// Adds `d[i]` to each diagonal entry (lumped mass, regularization).
    pub fn add_diagonal(&mut self, d: &[f64]) {
        for (&slot, &v) in self.pattern.dof_structure().diag.iter().zip(d) {
            self.values[slot] += v;
        }
    }

    /// self += s · other (same pattern).
    pub fn add_scaled(&mut self, s: f64, other: &BlockMatrix) {
        assert!(
            Arc::ptr_eq(&self.pattern, &other.pattern),
            "matrices on different patterns"
        );
        self.values
            .par_iter_mut()
            .zip(other.values.par_iter())
            .for_each(|(a, b)| *a += s * b);
    }

    pub fn diagonal(&self) -> Vec<f64> {
        self.pattern
            .dof_structure()
            .diag
            .iter()
            .map(|&s| self.values[s])
            .collect()
    }

    /// y = A x (see [`symmetric_mul`]).
    pub fn mul_vec(&self, x: &[f64]) -> Vec<f64> {
        symmetric_mul(self.as_faer(), x)
    }

    /// |A|·|x| (entrywise absolute values): bounds how rounding in x propagates through A.
    pub fn abs_mul_vec(&self, x: &[f64]) -> Vec<f64> {
        let sym = self.pattern.symbolic();
        let (cp, ri) = (sym.col_ptr(), sym.row_idx());
        (0..self.nrows())
            .into_par_iter()
            .map(|c| {
                (cp[c]..cp[c + 1])
                    .map(|k| (self.values[k] * x[ri[k]]).abs())
                    .sum()
            })
            .collect()
    }

    /// The vertex-level matrix of block traces, H[i][k] = Σ_d A[3i+d, 3k+d] (free vertices):
    /// for the rest stiffness this is the skinning-eigenmode operator H_w = Σ_d P_dᵀ K P_d.
    pub fn block_traces(&self) -> faer::sparse::SparseColMat<usize, f64> {
        let p = &self.pattern;
        let nf = p.dofs.num_free();
        let col_ptr: Vec<usize> = p.vptr.clone();
        let row_idx: Vec<usize> = p.neighbours.iter().map(|&i| i as usize).collect();
        let values: Vec<f64> = (0..nf)
            .into_par_iter()
            .flat_map_iter(|j| {
                let (base, deg) = (p.vptr[j], p.vptr[j + 1] - p.vptr[j]);
                (0..deg).map(move |q| {
                    (0..3)
                        .map(|d| self.values[9 * base + 3 * d * deg + 3 * q + d])
                        .sum::<f64>()
                })
            })
            .collect();
        let sym = SymbolicSparseColMat::new_checked(nf, nf, col_ptr, None, row_idx);
        faer::sparse::SparseColMat::new(sym, values)
    }

    /// Dense copy for tests on small problems.
    pub fn to_dense(&self) -> faer::Mat<f64> {
        self.as_faer().to_dense()
    }
}
