//! The linear map from reduced coordinates z to the clusters' weighted mean displacement
//! gradients, vec(F̄_c − I) = S_c z (column-major 3×3 per cluster), and its transpose.
//!
//! Row block c of S is Σ_{t∈c} ŵ_t D_t B (D_t the tet's displacement gradient); it is
//! accumulated per vertex as Σ_a g_ca ⊗ B_a with g_ca = Σ_{t∈c∋a} ŵ_t ∇N_a^t, so each vertex's basis
//! rows are read once per cluster touching it. For a skinning basis S is Kronecker-structured:
//! ∇u_c = Σ_j T_j C_cj with C_cj = Σ_a w_aj [X_a; 1] g_caᵀ (4×3), so only Ĉ (3r × 4m) is stored and
//! both products are one small GEMM each (3× fewer flops and ~9× less memory than dense S, which
//! keeps the step's data in cache).

use crate::cubature::ClusterAverage;
use crate::fem::ElementGeometry;
use crate::mesh::TetMesh;
use crate::subspace::Subspace;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Most clusters per block. Blocks are the unit of parallel work in a step and small enough for
/// a block's map to stay in cache; the r clusters are split into ⌈r/64⌉ blocks of equal size
/// (balanced work; fixed by r alone, so results do not depend on the thread count).
pub const BLOCK: usize = 64;

pub struct GradientMap {
    /// Cluster range of each block.
    pub ranges: Vec<(usize, usize)>,
    pub blocks: Blocks,
}

pub enum Blocks {
    /// Per block of clusters, S_b (9r_b × k).
    Dense { blocks: Vec<Mat<f64>> },
    /// Per block, Ĉ_b (3r_b × 4m) with Ĉ[(3c + s), (4j + c')] = C_cj[c'][s]; z is read as the
    /// 4m × 3 row-major matrix T̂[(4j + c'), r] = T_j[r][c'].
    Skinning { blocks: Vec<Mat<f64>> },
}

impl GradientMap {
    pub fn new(
        mesh: &TetMesh,
        geom: &ElementGeometry,
        basis: &dyn Subspace,
        avg: &ClusterAverage,
    ) -> Self {
        let r = avg.num_clusters();
        let n = mesh.num_vertices();
        let nb = r.div_ceil(BLOCK).max(1);
        // Multiples of 8 rows of clusters keep faer's GEMM on unmasked kernels.
        let size = r.div_ceil(nb).div_ceil(8) * 8;
        let ranges: Vec<(usize, usize)> = (0..nb)
            .map(|b| (b * size, ((b + 1) * size).min(r)))
            .collect();
        match basis.as_skinning() {
            Some(sk) => {
                let m = sk.num_modes();
                let blocks = ranges
                    .par_iter()
                    .map_init(
                        || VertexCoefficients::new(n),
                        |vc, &(lo, hi)| {
                            let mut c = Mat::<f64>::zeros(3 * (hi - lo), 4 * m);
                            for cl in lo..hi {
                                let row = 3 * (cl - lo);
                                vc.gather(mesh, geom, avg, cl, |v, g| {
                                    let xh = sk.homogeneous(v);
                                    for (j, &w) in sk.vertex_weights(v).iter().enumerate() {
                                        for cp in 0..4 {
                                            for s in 0..3 {
                                                c[(row + s, 4 * j + cp)] += g[s] * w * xh[cp];
                                            }
                                        }
                                    }
                                });
                            }
                            c
                        },
                    )
                    .collect();
                GradientMap {
                    ranges,
                    blocks: Blocks::Skinning { blocks },
                }
            }
            None => {
                let k = basis.dim();
                let blocks = ranges
                    .par_iter()
                    .map_init(
                        || (VertexCoefficients::new(n), vec![0.0; 3 * k]),
                        |(vc, rows), &(lo, hi)| {
                            let mut s = Mat::<f64>::zeros(9 * (hi - lo), k);
                            for cl in lo..hi {
                                let base = 9 * (cl - lo);
                                vc.gather(mesh, geom, avg, cl, |v, g| {
                                    basis.vertex_rows(v, rows);
                                    // F[r][s] = Σ_a u_a[r] g_a[s], stored column-major at 3s + r.
                                    for sd in 0..3 {
                                        for rr in 0..3 {
                                            for j in 0..k {
                                                s[(base + 3 * sd + rr, j)] +=
                                                    g[sd] * rows[rr * k + j];
                                            }
                                        }
                                    }
                                });
                            }
                            s
                        },
                    )
                    .collect();
                GradientMap {
                    ranges,
                    blocks: Blocks::Dense { blocks },
                }
            }
        }
    }

    pub fn num_blocks(&self) -> usize {
        self.ranges.len()
    }

    /// grads_b (9 per cluster of block b, column-major 3×3) = S_b z.
    pub fn apply_block(&self, b: usize, z: &[f64], grads: &mut [f64]) {
        match &self.blocks {
            Blocks::Dense { blocks } => faer::linalg::matmul::matmul(
                faer::ColMut::from_slice_mut(grads),
                Accum::Replace,
                blocks[b].as_ref(),
                faer::ColRef::from_slice(z),
                1.0,
                Par::Seq,
            ),
            Blocks::Skinning { blocks } => {
                let c = &blocks[b];
                let t = MatRef::from_row_major_slice(z, c.ncols(), 3);
                let out = MatMut::from_row_major_slice_mut(grads, c.nrows(), 3);
                faer::linalg::matmul::matmul(out, Accum::Replace, c.as_ref(), t, 1.0, Par::Seq);
            }
        }
    }

    /// All clusters' gradients (9r).
    pub fn apply(&self, z: &[f64], grads: &mut [f64]) {
        for (b, &(lo, hi)) in self.ranges.iter().enumerate() {
            self.apply_block(b, z, &mut grads[9 * lo..9 * hi]);
        }
    }

    /// Skinning only: out (4m × 3 row-major, i.e. the z layout) = Ĉ_bᵀ Ŷ_b.
    pub fn skinning_transpose_block(&self, b: usize, y: &[f64], out: &mut [f64]) {
        if let Blocks::Skinning { blocks } = &self.blocks {
            let c = &blocks[b];
            let yr = MatRef::from_row_major_slice(y, c.nrows(), 3);
            let o = MatMut::from_row_major_slice_mut(out, c.ncols(), 3);
            faer::linalg::matmul::matmul(o, Accum::Replace, c.transpose(), yr, 1.0, Par::Seq);
        }
    }
}

/// Per-cluster scratch: the per-vertex coefficients g_ca, with the touched vertices listed so
/// clearing costs only what was used.
struct VertexCoefficients {
    coef: Vec<[f64; 3]>,
    seen: Vec<bool>,
    touched: Vec<u32>,
}

impl VertexCoefficients {
    fn new(n: usize) -> Self {
        VertexCoefficients {
            coef: vec![[0.0; 3]; n],
            seen: vec![false; n],
            touched: Vec::new(),
        }
    }

    /// Calls `f(vertex, g_ca)` for every vertex of cluster `c`, in increasing vertex order.
    fn gather(
        &mut self,
        mesh: &TetMesh,
        geom: &ElementGeometry,
        avg: &ClusterAverage,
        c: usize,
        mut f: impl FnMut(usize, [f64; 3]),
    ) {
        for q in avg.ptr[c]..avg.ptr[c + 1] {
            let t = avg.tets[q] as usize;
            let w = avg.weights[q];
            for (a, &v) in mesh.tets[t].iter().enumerate() {
                let g = geom.grads[t][a];
                if !self.seen[v as usize] {
                    self.seen[v as usize] = true;
                    self.touched.push(v);
                }
                let slot = &mut self.coef[v as usize];
                for d in 0..3 {
                    slot[d] += w * g[d];
                }
            }
        }
        self.touched.sort_unstable();
        for &v in &self.touched {
            f(v as usize, self.coef[v as usize]);
            self.coef[v as usize] = [0.0; 3];
            self.seen[v as usize] = false;
        }
        self.touched.clear();
    }
}
