//! Linear subspaces u = B z of the displacement field, built from eigenmodes, skinning
//! eigenmodes or snapshots. Every integrator consumes them through [`Subspace`], which never
//! needs the dense 3n × k matrix: a basis hands out the three rows of one vertex at a time, and
//! the reduced operators BᵀAB are accumulated from those rows chunk by chunk.

pub mod cache;
pub mod constrained;
pub mod modes;
pub mod pod;

pub use modes::{ModeKind, ModeOptions, Modes, RigOrthogonality, compute_modes};

use faer::sparse::SparseColMatRef;
use faer::{Accum, Mat, Par};
use rayon::prelude::*;

/// Vertices per parallel work item. Fixed (not derived from the thread count) so that every
/// reduction sums its partial results in the same order on any number of threads.
const CHUNK: usize = 256;

/// A linear displacement subspace of dimension `dim()` over `num_vertices()` vertices.
pub trait Subspace: Send + Sync {
    fn dim(&self) -> usize;
    fn num_vertices(&self) -> usize;
    /// Rows 3i, 3i+1, 3i+2 of B, row-major (`out.len() == 3 * dim()`).
    fn vertex_rows(&self, i: usize, out: &mut [f64]);

    /// u = B z into a flat 3n slice.
    fn apply_into(&self, z: &[f64], u: &mut [f64]) {
        let k = self.dim();
        u.par_chunks_mut(3 * CHUNK).enumerate().for_each_init(
            || vec![0.0; 3 * k],
            |rows, (c, out)| {
                for (l, ui) in out.chunks_mut(3).enumerate() {
                    self.vertex_rows(c * CHUNK + l, rows);
                    for d in 0..3 {
                        ui[d] = dot(&rows[d * k..(d + 1) * k], z);
                    }
                }
            },
        );
    }

    fn apply(&self, z: &[f64]) -> Vec<f64> {
        let mut u = vec![0.0; 3 * self.num_vertices()];
        self.apply_into(z, &mut u);
        u
    }

    /// Bᵀ f for a flat 3n vector f.
    fn apply_transpose(&self, f: &[f64]) -> Vec<f64> {
        let (n, k) = (self.num_vertices(), self.dim());
        let partials: Vec<Vec<f64>> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let mut acc = vec![0.0; k];
                let mut rows = vec![0.0; 3 * k];
                for i in c * CHUNK..((c + 1) * CHUNK).min(n) {
                    self.vertex_rows(i, &mut rows);
                    for d in 0..3 {
                        let fi = f[3 * i + d];
                        acc.iter_mut()
                            .zip(&rows[d * k..(d + 1) * k])
                            .for_each(|(a, r)| *a += r * fi);
                    }
                }
                acc
            })
            .collect();
        sum_in_order(partials, k)
    }

    /// Bᵀ (L ⊗ I₃) B for a symmetric vertex-level operator L (n × n): the reduced form of a
    /// lumped or consistent mass, or of a vector Laplacian such as the ARAP stiffness.
    fn project_vertex_operator(&self, l: SparseColMatRef<'_, usize, f64>) -> Mat<f64> {
        project_rows(l, 3, self.dim(), |i, out| self.vertex_rows(i, out))
    }

    /// Bᵀ (L ⊗ I₃) Q for another subspace Q on the same vertices (e.g. a rig Jacobian): the
    /// coupling of two subspaces through a symmetric vertex-level operator L.
    fn project_cross(&self, l: SparseColMatRef<'_, usize, f64>, other: &dyn Subspace) -> Mat<f64> {
        let fa = |i: usize, out: &mut [f64]| self.vertex_rows(i, out);
        let fb = |i: usize, out: &mut [f64]| other.vertex_rows(i, out);
        project_row_pair(l, 3, (self.dim(), &fa), (other.dim(), &fb))
    }

    /// The skinning structure, when the basis has it: integrators then work with the 4 × 3
    /// per-mode blocks of the deformation-gradient map instead of its dense 9 × 12m rows.
    fn as_skinning(&self) -> Option<&SkinningBasis> {
        None
    }

    /// The scalar basis B̂ when this one moves the three components alike, B = B̂ ⊗ I₃
    /// (u_i[r] = Σ_a b̂_i[a] z[3a + r]): skinning bases and their pin-constrained forms. The
    /// deformation-gradient map then has 3× fewer columns per component, and the mixed step
    /// assembles its k × k system from 3 × 3 blocks at half the flops.
    fn as_componentwise(&self) -> Option<&dyn ScalarBasis> {
        None
    }

    /// The dense 3n × dim matrix (materialized on request only: tests and small problems).
    fn to_dense(&self) -> Mat<f64> {
        let (n, k) = (self.num_vertices(), self.dim());
        let mut b = Mat::<f64>::zeros(3 * n, k);
        let mut rows = vec![0.0; 3 * k];
        for i in 0..n {
            self.vertex_rows(i, &mut rows);
            for d in 0..3 {
                for j in 0..k {
                    b[(3 * i + d, j)] = rows[d * k + j];
                }
            }
        }
        b
    }
}

/// The scalar rows b̂_i of a basis B = B̂ ⊗ I₃ ([`Subspace::as_componentwise`]).
pub trait ScalarBasis: Sync {
    /// The width of b̂_i: the subspace's dimension over 3.
    fn scalar_dim(&self) -> usize;
    /// b̂_i (`out.len() == scalar_dim()`).
    fn scalar_row(&self, i: usize, out: &mut [f64]);
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn sum_in_order(partials: Vec<Vec<f64>>, k: usize) -> Vec<f64> {
    let mut out = vec![0.0; k];
    for p in partials {
        out.iter_mut().zip(p).for_each(|(o, v)| *o += v);
    }
    out
}

/// Σ_a R_aᵀ Σ_b L_ab R_b, where vertex a owns `per_vertex` rows R_a of length `width`, written by
/// `fill`, symmetrized (L is symmetric, so any asymmetry is roundoff).
fn project_rows(
    l: SparseColMatRef<'_, usize, f64>,
    per_vertex: usize,
    width: usize,
    fill: impl Fn(usize, &mut [f64]) + Sync,
) -> Mat<f64> {
    let out = project_row_pair(l, per_vertex, (width, &fill), (width, &fill));
    Mat::from_fn(width, width, |i, j| 0.5 * (out[(i, j)] + out[(j, i)]))
}

/// Writes the rows a vertex owns into a buffer.
type RowFill<'a> = dyn Fn(usize, &mut [f64]) + Sync + 'a;

/// Σ_a R_aᵀ Σ_b L_ab Q_b for two row families (R of width `a.0` filled by `a.1`, Q likewise).
/// Vertices are taken in fixed chunks; each chunk stacks its R rows and the L-images of the Q
/// rows and adds one GEMM, and the chunk results are summed in order (deterministic on any
/// thread count).
fn project_row_pair(
    l: SparseColMatRef<'_, usize, f64>,
    per_vertex: usize,
    a: (usize, &RowFill),
    b: (usize, &RowFill),
) -> Mat<f64> {
    let n = l.ncols();
    let ((wa, fill_a), (wb, fill_b)) = (a, b);
    let partials: Vec<Mat<f64>> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let range = c * CHUNK..((c + 1) * CHUNK).min(n);
            let rows_n = per_vertex * range.len();
            let mut own = Mat::<f64>::zeros(rows_n, wa);
            let mut image = Mat::<f64>::zeros(rows_n, wb);
            let mut buf_a = vec![0.0; per_vertex * wa];
            let mut buf_b = vec![0.0; per_vertex * wb];
            for (local, v) in range.clone().enumerate() {
                fill_a(v, &mut buf_a);
                for r in 0..per_vertex {
                    for j in 0..wa {
                        own[(per_vertex * local + r, j)] = buf_a[r * wa + j];
                    }
                }
                let rows = l.row_idx_of_col(v);
                let vals = l.val_of_col(v);
                for (u, &luv) in rows.zip(vals) {
                    fill_b(u, &mut buf_b);
                    for r in 0..per_vertex {
                        for j in 0..wb {
                            image[(per_vertex * local + r, j)] += luv * buf_b[r * wb + j];
                        }
                    }
                }
            }
            let mut part = Mat::<f64>::zeros(wa, wb);
            faer::linalg::matmul::matmul(
                part.as_mut(),
                Accum::Replace,
                own.transpose(),
                image.as_ref(),
                1.0,
                Par::Seq,
            );
            part
        })
        .collect();
    let mut out = Mat::<f64>::zeros(wa, wb);
    for p in partials {
        out += p;
    }
    out
}

/// An explicit basis: columns are 3n displacement fields (displacement modes, POD).
#[derive(Debug, Clone)]
pub struct DenseBasis {
    pub columns: Mat<f64>,
}

impl Subspace for DenseBasis {
    fn dim(&self) -> usize {
        self.columns.ncols()
    }
    fn num_vertices(&self) -> usize {
        self.columns.nrows() / 3
    }
    fn vertex_rows(&self, i: usize, out: &mut [f64]) {
        let k = self.columns.ncols();
        for d in 0..3 {
            for j in 0..k {
                out[d * k + j] = self.columns[(3 * i + d, j)];
            }
        }
    }
    fn apply_into(&self, z: &[f64], u: &mut [f64]) {
        let zc = faer::ColRef::from_slice(z);
        let uc = faer::ColMut::from_slice_mut(u);
        faer::linalg::matmul::matmul(
            uc,
            Accum::Replace,
            self.columns.as_ref(),
            zc,
            1.0,
            Par::rayon(0),
        );
    }
    fn apply_transpose(&self, f: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.dim()];
        faer::linalg::matmul::matmul(
            faer::ColMut::from_slice_mut(&mut out),
            Accum::Replace,
            self.columns.transpose(),
            faer::ColRef::from_slice(f),
            1.0,
            Par::Seq,
        );
        out
    }
    fn to_dense(&self) -> Mat<f64> {
        self.columns.clone()
    }
}

/// Where a skinning basis's affine maps act: X̄ = [(X − c)/s; 1]. The span of w ⊗ X̄ does not
/// depend on (c, s), but its conditioning does: with raw coordinates a mesh far from the origin
/// or in small units makes the constant and linear parts of X̄ nearly parallel, and the reduced
/// matrices lose digits to that.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub center: [f64; 3],
    /// 1/s.
    pub inv_scale: f64,
}

impl Frame {
    /// Raw coordinates (a rig's p is written in them).
    pub const IDENTITY: Frame = Frame {
        center: [0.0; 3],
        inv_scale: 1.0,
    };

    /// Centred at the points' mean, scaled by their largest distance from it.
    pub fn fit(points: &[[f64; 3]]) -> Self {
        let n = points.len().max(1) as f64;
        let center: [f64; 3] =
            std::array::from_fn(|d| points.iter().map(|p| p[d]).sum::<f64>() / n);
        let radius = points
            .iter()
            .map(|p| (0..3).map(|d| (p[d] - center[d]).powi(2)).sum::<f64>())
            .fold(0.0f64, f64::max)
            .sqrt();
        Frame {
            center,
            inv_scale: if radius > 0.0 && radius.is_finite() {
                1.0 / radius
            } else {
                1.0
            },
        }
    }

    /// [(X − c)/s; 1].
    #[inline]
    pub fn homogeneous(&self, p: [f64; 3]) -> [f64; 4] {
        let s = self.inv_scale;
        [
            (p[0] - self.center[0]) * s,
            (p[1] - self.center[1]) * s,
            (p[2] - self.center[2]) * s,
            1.0,
        ]
    }
}

/// Skinning-eigenmode subspace: per-vertex weights W (n × m) lifted by linear blend skinning,
/// u_i = Σ_j w_ij T_j X̄_i with T_j a 3×4 affine matrix acting on X̄ = [(X − c)/s; 1] (see
/// [`Frame`]): 12 DOFs per mode. Stores only W (row-major, so one vertex's weights are
/// contiguous) and the rest positions; z holds the T_j column-major, T_j[r][c] = z[12 j + 3 c + r].
#[derive(Debug, Clone)]
pub struct SkinningBasis {
    rest: Vec<[f64; 3]>,
    weights: Vec<f64>,
    modes: usize,
    frame: Frame,
}

impl SkinningBasis {
    /// A basis whose modes act in the mesh's own centred, scaled frame ([`Frame::fit`]): what
    /// eigenmode subspaces use.
    pub fn normalized(rest: Vec<[f64; 3]>, weights: &Mat<f64>) -> Self {
        let frame = Frame::fit(&rest);
        Self::with_frame(rest, weights, frame)
    }

    /// `weights`: n × m, one row per rest vertex; raw coordinates X̄ = [X; 1] (a rig, whose p
    /// are the bones' world transforms minus the identity).
    pub fn new(rest: Vec<[f64; 3]>, weights: &Mat<f64>) -> Self {
        Self::with_frame(rest, weights, Frame::IDENTITY)
    }

    pub fn with_frame(rest: Vec<[f64; 3]>, weights: &Mat<f64>, frame: Frame) -> Self {
        assert_eq!(rest.len(), weights.nrows(), "one weight row per vertex");
        let m = weights.ncols();
        let mut w = vec![0.0; rest.len() * m];
        for i in 0..rest.len() {
            for j in 0..m {
                w[i * m + j] = weights[(i, j)];
            }
        }
        SkinningBasis {
            rest,
            weights: w,
            modes: m,
            frame,
        }
    }

    pub fn frame(&self) -> Frame {
        self.frame
    }

    pub fn num_modes(&self) -> usize {
        self.modes
    }

    /// The weights of vertex i (length m).
    pub fn vertex_weights(&self, i: usize) -> &[f64] {
        &self.weights[i * self.modes..(i + 1) * self.modes]
    }

    /// X̄_i = [(X_i − c)/s; 1].
    #[inline]
    pub fn homogeneous(&self, i: usize) -> [f64; 4] {
        self.frame.homogeneous(self.rest[i])
    }
}

/// z[12j + 3c + r] = T_j[r][c] is z[3a + r] with a = 4j + c, and b̂_i[4j + c] = w_ij X̄_i[c].
impl ScalarBasis for SkinningBasis {
    fn scalar_dim(&self) -> usize {
        4 * self.modes
    }
    fn scalar_row(&self, i: usize, out: &mut [f64]) {
        let xh = self.homogeneous(i);
        for (j, &w) in self.vertex_weights(i).iter().enumerate() {
            for c in 0..4 {
                out[4 * j + c] = w * xh[c];
            }
        }
    }
}

impl Subspace for SkinningBasis {
    fn dim(&self) -> usize {
        12 * self.modes
    }
    fn as_skinning(&self) -> Option<&SkinningBasis> {
        Some(self)
    }
    fn as_componentwise(&self) -> Option<&dyn ScalarBasis> {
        Some(self)
    }
    fn num_vertices(&self) -> usize {
        self.rest.len()
    }
    fn vertex_rows(&self, i: usize, out: &mut [f64]) {
        let k = self.dim();
        out[..3 * k].fill(0.0);
        let xh = self.homogeneous(i);
        for (j, &w) in self.vertex_weights(i).iter().enumerate() {
            for c in 0..4 {
                for r in 0..3 {
                    out[r * k + 12 * j + 3 * c + r] = w * xh[c];
                }
            }
        }
    }
    /// Per chunk of vertices: the blended affine maps A = W_chunk T (one GEMM, m × 12 with T
    /// the z entries as rows), then u_i = A_i [X_i; 1]. Weights are read once, contiguously.
    fn apply_into(&self, z: &[f64], u: &mut [f64]) {
        let m = self.modes;
        let t = faer::MatRef::from_row_major_slice(z, m, 12);
        u.par_chunks_mut(3 * CHUNK).enumerate().for_each_init(
            || Mat::<f64>::zeros(CHUNK, 12),
            |a, (c, out)| {
                let len = out.len() / 3;
                let w = faer::MatRef::from_row_major_slice(
                    &self.weights[c * CHUNK * m..(c * CHUNK + len) * m],
                    len,
                    m,
                );
                faer::linalg::matmul::matmul(
                    a.as_mut().subrows_mut(0, len),
                    Accum::Replace,
                    w,
                    t,
                    1.0,
                    Par::Seq,
                );
                for (l, ui) in out.chunks_mut(3).enumerate() {
                    let xh = self.homogeneous(c * CHUNK + l);
                    for r in 0..3 {
                        ui[r] = a[(l, r)] * xh[0]
                            + a[(l, 3 + r)] * xh[1]
                            + a[(l, 6 + r)] * xh[2]
                            + a[(l, 9 + r)];
                    }
                }
            },
        );
    }
    fn apply_transpose(&self, f: &[f64]) -> Vec<f64> {
        let (n, k) = (self.rest.len(), self.dim());
        let partials: Vec<Vec<f64>> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let mut acc = vec![0.0; k];
                for i in c * CHUNK..((c + 1) * CHUNK).min(n) {
                    let xh = self.homogeneous(i);
                    for (j, &w) in self.vertex_weights(i).iter().enumerate() {
                        for cc in 0..4 {
                            for r in 0..3 {
                                acc[12 * j + 3 * cc + r] += w * xh[cc] * f[3 * i + r];
                            }
                        }
                    }
                }
                acc
            })
            .collect();
        sum_in_order(partials, k)
    }
    /// Bᵀ(L⊗I₃)B = Y ⊗ I₃ with Y = ΦᵀLΦ and Φ's row i = w_i ⊗ [X_i; 1] (4m wide): the
    /// projection works on n × 4m scalars instead of 3n × 12m.
    fn project_vertex_operator(&self, l: SparseColMatRef<'_, usize, f64>) -> Mat<f64> {
        let m = self.modes;
        let y = project_rows(l, 1, 4 * m, |i, out| {
            let xh = self.homogeneous(i);
            for (j, &w) in self.vertex_weights(i).iter().enumerate() {
                for c in 0..4 {
                    out[4 * j + c] = w * xh[c];
                }
            }
        });
        let k = self.dim();
        let mut out = Mat::<f64>::zeros(k, k);
        for a in 0..4 * m {
            for b in 0..4 * m {
                let v = y[(a, b)];
                let (ia, ib) = (12 * (a / 4) + 3 * (a % 4), 12 * (b / 4) + 3 * (b % 4));
                for r in 0..3 {
                    out[(ia + r, ib + r)] = v;
                }
            }
        }
        out
    }
}
