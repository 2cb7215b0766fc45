//! The linear map from reduced coordinates z to the clusters' weighted mean displacement
//! gradients, vec(F̄_c − I) = S_c z (column-major 3×3 per cluster), and its transpose.
//!
//! Row block c of S is Σ_{t∈c} ŵ_t D_t B (D_t the tet's displacement gradient); it is
//! accumulated per vertex as Σ_a g_ca ⊗ B_a with g_ca = Σ_{t∈c∋a} ŵ_t ∇N_a^t, so each vertex's basis
//! rows are read once per cluster touching it. For a skinning basis S is Kronecker-structured:
//! ∇u_c = Σ_j T_j C_cj with C_cj = Σ_a w_aj [X_a; 1] g_caᵀ (4×3), so only Ĉ (3r × 4m) is stored
//! (3× fewer flops and ~9× less memory than dense S, which keeps the step's data in cache), and a
//! local step runs cluster by cluster through one fused kernel (see [`GradientMap::local_block`]).

use crate::cubature::ClusterAverage;
use crate::error::Result;
use crate::fem::ElementGeometry;
use crate::linalg::dense::{gemv_seq, mul_seq};
use crate::mesh::TetMesh;
use crate::subspace::{ScalarBasis, Subspace};
use faer::{Accum, Mat, MatMut, MatRef, Par};
use multiversion::multiversion;
use rayon::prelude::*;

/// Most clusters per block. Blocks are the unit of parallel work in a step and small enough for
/// a block's map to stay in cache; the r clusters are split into ⌈r/64⌉ blocks of equal size
/// (balanced work; fixed by r alone, so results do not depend on the thread count).
pub const BLOCK: usize = 64;

#[derive(Clone)]
pub struct GradientMap {
    /// Cluster range of each block.
    pub ranges: Vec<(usize, usize)>,
    pub blocks: Blocks,
}

#[derive(Clone)]
pub enum Blocks {
    /// Per block of clusters, S_b (9r_b × k).
    Dense { blocks: Vec<Mat<f64>> },
    /// Per block, Ĉ_b (3r_b × 4m, row-major: a cluster's three rows are contiguous) with
    /// Ĉ[(3c + s), (4j + c')] = C_cj[c'][s]; `width` = 4m (Ĉ T's column count after
    /// [`GradientMap::in_coordinates`]). z is the 4m × 3 row-major matrix
    /// T̂[(4j + c'), r] = T_j[r][c'], read by columns (see [`to_columns`]).
    Skinning { width: usize, blocks: Vec<Vec<f64>> },
}

/// The cluster ranges of the blocks: ⌈r/64⌉ of equal size.
fn block_ranges(r: usize) -> Vec<(usize, usize)> {
    let nb = r.div_ceil(BLOCK).max(1);
    // Multiples of 8 rows of clusters keep faer's GEMM on unmasked kernels.
    let size = r.div_ceil(nb).div_ceil(8) * 8;
    (0..nb)
        .map(|b| (b * size, ((b + 1) * size).min(r)))
        .collect()
}

impl GradientMap {
    pub fn new(
        mesh: &TetMesh,
        geom: &ElementGeometry,
        basis: &dyn Subspace,
        avg: &ClusterAverage,
    ) -> Self {
        let n = mesh.num_vertices();
        let ranges = block_ranges(avg.num_clusters());
        match basis.as_skinning() {
            Some(sk) => {
                let width = 4 * sk.num_modes();
                let blocks = ranges
                    .par_iter()
                    .map_init(
                        || VertexCoefficients::new(n),
                        |vc, &(lo, hi)| {
                            let mut c = vec![0.0; 3 * (hi - lo) * width];
                            for cl in lo..hi {
                                let row = 3 * (cl - lo);
                                vc.gather(mesh, geom, avg, cl, |v, g| {
                                    let xh = sk.homogeneous(v);
                                    for (j, &w) in sk.vertex_weights(v).iter().enumerate() {
                                        for cp in 0..4 {
                                            for s in 0..3 {
                                                c[(row + s) * width + 4 * j + cp] +=
                                                    g[s] * w * xh[cp];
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
                    blocks: Blocks::Skinning { width, blocks },
                }
            }
            None => Self::dense(mesh, geom, basis, avg),
        }
    }

    /// The map with dense blocks S_b (9r_b × k) whatever the basis, for callers that need
    /// every row of S (the mixed integrator's Hessians).
    pub fn dense(
        mesh: &TetMesh,
        geom: &ElementGeometry,
        basis: &dyn Subspace,
        avg: &ClusterAverage,
    ) -> Self {
        let r = avg.num_clusters();
        let n = mesh.num_vertices();
        let ranges = block_ranges(r);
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
                                        s[(base + 3 * sd + rr, j)] += g[sd] * rows[rr * k + j];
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

    /// The dense blocks S_b (empty for a skinning map, which stores only Ĉ).
    pub fn dense_blocks(&self) -> &[Mat<f64>] {
        match &self.blocks {
            Blocks::Dense { blocks } => blocks,
            Blocks::Skinning { .. } => &[],
        }
    }

    pub fn num_blocks(&self) -> usize {
        self.ranges.len()
    }

    pub fn is_skinning(&self) -> bool {
        matches!(self.blocks, Blocks::Skinning { .. })
    }

    /// The map in coordinates z = T x: S T (for skinning Ĉ T, T acting on the 4m axis).
    pub fn in_coordinates(self, t: MatRef<'_, f64>) -> Self {
        let blocks = match self.blocks {
            Blocks::Dense { blocks } => Blocks::Dense {
                blocks: blocks.iter().map(|s| mul_seq(s.as_ref(), t)).collect(),
            },
            Blocks::Skinning { width, blocks } => Blocks::Skinning {
                width: t.ncols(),
                blocks: blocks
                    .iter()
                    .map(|c| {
                        let rows = c.len() / width;
                        let mut out = vec![0.0; rows * t.ncols()];
                        faer::linalg::matmul::matmul(
                            MatMut::from_row_major_slice_mut(&mut out, rows, t.ncols()),
                            Accum::Replace,
                            MatRef::from_row_major_slice(c, rows, width),
                            t,
                            1.0,
                            Par::Seq,
                        );
                        out
                    })
                    .collect(),
            },
        };
        GradientMap {
            ranges: self.ranges,
            blocks,
        }
    }

    /// grads_b (9 per cluster of block b, column-major 3×3) = S_b x; a skinning map reads x by
    /// columns (see [`to_columns`]).
    pub fn apply_block(&self, b: usize, x: &[f64], grads: &mut [f64]) {
        match &self.blocks {
            Blocks::Dense { blocks } => gemv_seq(blocks[b].as_ref(), x, grads),
            Blocks::Skinning { width, blocks } => gradient_block(&blocks[b], *width, x, grads),
        }
    }

    /// All clusters' gradients (9r).
    pub fn apply(&self, x: &[f64], grads: &mut [f64]) {
        for (b, &(lo, hi)) in self.ranges.iter().enumerate() {
            self.apply_block(b, x, &mut grads[9 * lo..9 * hi]);
        }
    }

    /// out = S_bᵀ y_b, with y_b the block's 9 values per cluster (column-major 3×3, the layout
    /// of its gradients); a skinning map writes out by columns.
    pub fn transpose_block(&self, b: usize, y: &[f64], out: &mut [f64]) {
        match &self.blocks {
            Blocks::Dense { blocks } => gemv_seq(blocks[b].transpose(), y, out),
            Blocks::Skinning { width, blocks } => {
                out.fill(0.0);
                transpose_block(&blocks[b], *width, y, out);
            }
        }
    }

    /// out = S_cᵀ y for one cluster c (y its 9 values, column-major 3×3), in x's layout (by
    /// columns for a skinning map): one cluster's rank-one terms, as the Newton finish's
    /// Hessian factor needs them.
    pub fn transpose_cluster(&self, c: usize, y: &[f64; 9], out: &mut [f64]) {
        let b = self.ranges.partition_point(|&(_, hi)| hi <= c);
        let lo = self.ranges[b].0;
        match &self.blocks {
            Blocks::Dense { blocks } => {
                let rows = blocks[b].subrows(9 * (c - lo), 9);
                gemv_seq(rows.transpose(), y, out);
            }
            Blocks::Skinning { width, blocks } => {
                let w = *width;
                let rows = &blocks[b][3 * (c - lo) * w..3 * (c - lo + 1) * w];
                for r in 0..3 {
                    let o = &mut out[r * w..(r + 1) * w];
                    o.fill(0.0);
                    for s in 0..3 {
                        let ys = y[3 * s + r];
                        o.iter_mut()
                            .zip(&rows[s * w..(s + 1) * w])
                            .for_each(|(o, c)| *o += c * ys);
                    }
                }
            }
        }
    }

    /// The local step of block b: for each group of `group` consecutive clusters (rows; 1, or
    /// [`super::rotation_field::ROWS`] for a cluster with its moments) their gradients
    /// g = S_c x, replaced in place by `visit`(first row of the group in the block, g) with
    /// the weighted rotation residuals y, and `out` = S_bᵀ y_b. `scratch` holds 9 values per
    /// row of the block. A skinning map runs it fused, group by group, so that a group's rows
    /// of Ĉ are read from memory once per iteration, not twice.
    pub fn local_block(
        &self,
        b: usize,
        x: &[f64],
        scratch: &mut [f64],
        out: &mut [f64],
        group: usize,
        visit: &mut dyn FnMut(usize, &mut [f64]) -> Result<()>,
    ) -> Result<()> {
        match &self.blocks {
            Blocks::Dense { .. } => {
                self.apply_block(b, x, scratch);
                for (c, g) in scratch.chunks_exact_mut(9 * group).enumerate() {
                    visit(group * c, g)?;
                }
                self.transpose_block(b, scratch, out);
                Ok(())
            }
            Blocks::Skinning { width, blocks } => {
                out.fill(0.0);
                local_block(&blocks[b], *width, x, out, group, visit)
            }
        }
    }
}

/// For a componentwise basis B̂ ⊗ I₃ ([`Subspace::as_componentwise`]), the clusters' scalar
/// gradient maps X̂ (k/3 × 3r, column-major): column 3c + s holds ĝ_c[·][s] = Σ_a b̂_a g_ca[s],
/// so that F̄_c[i][s] = δ_is + Σ_j z[3j + i] ĝ_c[j][s]. A third of the dense map's columns per
/// component, and no zeros.
pub fn scalar_gradients(
    mesh: &TetMesh,
    geom: &ElementGeometry,
    scalar: &dyn ScalarBasis,
    avg: &ClusterAverage,
) -> Mat<f64> {
    let (n, kh, r) = (mesh.num_vertices(), scalar.scalar_dim(), avg.num_clusters());
    let columns: Vec<Vec<f64>> = (0..r)
        .into_par_iter()
        .map_init(
            || (VertexCoefficients::new(n), vec![0.0; kh]),
            |(vc, row), c| {
                let mut cols = vec![0.0; 3 * kh];
                vc.gather(mesh, geom, avg, c, |v, g| {
                    scalar.scalar_row(v, row);
                    for s in 0..3 {
                        for (x, &b) in cols[s * kh..(s + 1) * kh].iter_mut().zip(row.iter()) {
                            *x += g[s] * b;
                        }
                    }
                });
                cols
            },
        )
        .collect();
    Mat::from_fn(kh, 3 * r, |a, j| columns[j / 3][(j % 3) * kh + a])
}

/// The 4m × 3 row-major z of a skinning basis, column by column (out[r·4m + j] = z[3j + r]): the
/// kernels below then run along contiguous rows of Ĉ and columns of T̂.
pub fn to_columns(z: &[f64], out: &mut [f64]) {
    let width = z.len() / 3;
    for (j, zj) in z.chunks_exact(3).enumerate() {
        for r in 0..3 {
            out[r * width + j] = zj[r];
        }
    }
}

// The skinning kernels are written by hand: these products have three columns, a shape on which
// a general GEMM spends most of its time in dispatch and packing, and fusing them with the
// per-cluster rotation (which no BLAS can do) halves the memory traffic. They are compiled for
// AVX-512, AVX2 + FMA and NEON besides the baseline and picked at run time (`multiversion`);
// fused multiply-adds are used where the target has them (they halve the instruction count of
// these throughput-bound loops), so the last bits may differ between CPUs, never between runs
// or thread counts on one machine.

/// Lanes of the independent partial sums in [`cluster_gradient`] (one AVX-512 register).
const LANES: usize = 8;

/// A cluster's gradient g[3s + r] = Ĉ_c row s · T̂ column r (`rows`: its 3 rows of `width`).
/// Nine sums of LANES independent lanes each, written out so that the compiler keeps them in
/// vector registers (no float reassociation is needed for that).
#[inline(always)]
fn cluster_gradient<const FMA: bool>(rows: &[f64], width: usize, t: &[f64]) -> [f64; 9] {
    let (c0, c) = rows.split_at(width);
    let (c1, c2) = c.split_at(width);
    let (t0, t) = t.split_at(width);
    let (t1, t2) = t.split_at(width);
    let (x0, _) = c0.as_chunks::<LANES>();
    let (x1, _) = c1.as_chunks::<LANES>();
    let (x2, _) = c2.as_chunks::<LANES>();
    let (y0, _) = t0.as_chunks::<LANES>();
    let (y1, _) = t1.as_chunks::<LANES>();
    let (y2, _) = t2.as_chunks::<LANES>();
    let mut acc = [[0.0f64; LANES]; 9];
    for q in 0..x0.len() {
        let (a0, a1, a2) = (&x0[q], &x1[q], &x2[q]);
        let (b0, b1, b2) = (&y0[q], &y1[q], &y2[q]);
        for l in 0..LANES {
            acc[0][l] = madd::<FMA>(a0[l], b0[l], acc[0][l]);
            acc[1][l] = madd::<FMA>(a0[l], b1[l], acc[1][l]);
            acc[2][l] = madd::<FMA>(a0[l], b2[l], acc[2][l]);
            acc[3][l] = madd::<FMA>(a1[l], b0[l], acc[3][l]);
            acc[4][l] = madd::<FMA>(a1[l], b1[l], acc[4][l]);
            acc[5][l] = madd::<FMA>(a1[l], b2[l], acc[5][l]);
            acc[6][l] = madd::<FMA>(a2[l], b0[l], acc[6][l]);
            acc[7][l] = madd::<FMA>(a2[l], b1[l], acc[7][l]);
            acc[8][l] = madd::<FMA>(a2[l], b2[l], acc[8][l]);
        }
    }
    let full = x0.len() * LANES;
    let (c, t) = ([c0, c1, c2], [t0, t1, t2]);
    let mut g = [0.0; 9];
    for s in 0..3 {
        for r in 0..3 {
            let mut sum: f64 = acc[3 * s + r].iter().sum();
            for j in full..width {
                sum = madd::<FMA>(c[s][j], t[r][j], sum);
            }
            g[3 * s + r] = sum;
        }
    }
    g
}

/// out column r += Σ_s y[3s + r] · Ĉ_c row s.
#[inline(always)]
fn accumulate_transpose<const FMA: bool>(
    rows: &[f64],
    width: usize,
    y: &[f64; 9],
    out: &mut [f64],
) {
    let (c0, c) = rows.split_at(width);
    let (c1, c2) = c.split_at(width);
    for (r, o) in out.chunks_exact_mut(width).enumerate() {
        let (y0, y1, y2) = (y[r], y[3 + r], y[6 + r]);
        for (((o, a0), a1), a2) in o.iter_mut().zip(c0).zip(c1).zip(c2) {
            *o = madd::<FMA>(y2, *a2, madd::<FMA>(y1, *a1, madd::<FMA>(y0, *a0, *o)));
        }
    }
}

/// a·b + c, fused where the target has FMA.
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn gradient_block(block: &[f64], width: usize, t: &[f64], grads: &mut [f64]) {
    const FMA: bool = multiversion::target::target_cfg_f!(target_feature = "fma");
    for (rows, g) in block.chunks_exact(3 * width).zip(grads.chunks_exact_mut(9)) {
        g.copy_from_slice(&cluster_gradient::<FMA>(rows, width, t));
    }
}

#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn transpose_block(block: &[f64], width: usize, y: &[f64], out: &mut [f64]) {
    const FMA: bool = multiversion::target::target_cfg_f!(target_feature = "fma");
    for (rows, yc) in block.chunks_exact(3 * width).zip(y.chunks_exact(9)) {
        accumulate_transpose::<FMA>(rows, width, yc.try_into().unwrap(), out);
    }
}

#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn local_block(
    block: &[f64],
    width: usize,
    t: &[f64],
    out: &mut [f64],
    group: usize,
    visit: &mut dyn FnMut(usize, &mut [f64]) -> Result<()>,
) -> Result<()> {
    const FMA: bool = multiversion::target::target_cfg_f!(target_feature = "fma");
    let mut g = [0.0; 9 * MAX_GROUP];
    let g = &mut g[..9 * group];
    for (c, rows) in block.chunks_exact(3 * width * group).enumerate() {
        for (row, gc) in rows.chunks_exact(3 * width).zip(g.chunks_exact_mut(9)) {
            gc.copy_from_slice(&cluster_gradient::<FMA>(row, width, t));
        }
        visit(group * c, g)?;
        for (row, yc) in rows.chunks_exact(3 * width).zip(g.chunks_exact(9)) {
            accumulate_transpose::<FMA>(row, width, yc.try_into().unwrap(), out);
        }
    }
    Ok(())
}

/// The largest group [`GradientMap::local_block`] takes.
const MAX_GROUP: usize = super::rotation_field::ROWS;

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
