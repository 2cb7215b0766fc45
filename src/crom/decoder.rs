//! Decoders bound to one mesh: the displacement of vertex v for a latent q, and ∂u_v/∂q.
//! The latent integrator and the projection only see this trait, so a nonlinear CROM decoder
//! and a linear basis (u = B q, LiCROM's and the eigenmodes' form) run through one code path —
//! which is how the latent dynamics are checked against the linear reduced integrator.

use crate::error::{Error, Result};
use faer::Mat;
use romflex_training::{CromWeights, DecodeScratch};

/// u_v(q) for the vertices of one mesh.
pub trait LatentDecoder: Send + Sync {
    /// r.
    fn latent_dim(&self) -> usize;
    fn num_vertices(&self) -> usize;
    /// u_v(q); when `jacobian` is given (3 × r, row-major) also ∂u_v/∂q.
    fn displacement(
        &self,
        v: usize,
        q: &[f64],
        jacobian: Option<&mut [f64]>,
        scratch: &mut DecodeScratch,
    ) -> [f64; 3];

    /// Moves (q, q̇) to another chart of the same state where the decoder has one that is
    /// better conditioned, after each latent step; the decoded positions and velocities do
    /// not change (to roundoff). Returns whether it moved them. Most decoders have one chart:
    /// nothing to do.
    fn recenter(&self, _q: &mut [f64], _qdot: &mut [f64]) -> bool {
        false
    }

    /// u at each of `vertices` and, when `jacobians` is given (3 × r per vertex, row-major,
    /// vertex-major), ∂u/∂q: what a latent step evaluates at its stencil. Per vertex in
    /// parallel by default; decoders with a faster batched form override it.
    fn decode_many(
        &self,
        vertices: &[usize],
        q: &[f64],
        jacobians: Option<&mut [f64]>,
    ) -> Vec<[f64; 3]> {
        use rayon::prelude::*;
        let r = q.len();
        let mut u = vec![[0.0; 3]; vertices.len()];
        match jacobians {
            Some(jac) => u
                .par_iter_mut()
                .zip(jac.par_chunks_mut(3 * r))
                .zip(vertices.par_iter())
                .for_each_init(DecodeScratch::default, |scratch, ((u, j), &v)| {
                    *u = self.displacement(v, q, Some(j), scratch);
                }),
            None => u.par_iter_mut().zip(vertices.par_iter()).for_each_init(
                DecodeScratch::default,
                |scratch, (u, &v)| {
                    *u = self.displacement(v, q, None, scratch);
                },
            ),
        }
        u
    }
}

/// A trained CROM decoder g(X, q) at a mesh's rest vertices; pinned vertices decode to zero
/// (they are held at rest, as eigenmode bases hold them by zero rows).
pub struct NeuralDecoder {
    weights: CromWeights,
    rest: Vec<[f64; 3]>,
    pinned: Vec<bool>,
    /// The layers in f64 for the batched evaluation: W (inputs × outputs) and b.
    layers: Vec<(Mat<f64>, Vec<f64>)>,
}

impl NeuralDecoder {
    pub fn new(weights: CromWeights, rest: Vec<[f64; 3]>, pinned: Option<&[bool]>) -> Result<Self> {
        weights
            .validate()
            .map_err(|e| Error::param("model", e.to_string()))?;
        let pinned = pin_flags(pinned, rest.len())?;
        let layers = weights
            .decoder
            .iter()
            .map(|l| {
                (
                    Mat::from_fn(l.inputs, l.outputs, |i, o| {
                        l.weight[i * l.outputs + o] as f64
                    }),
                    l.bias.iter().map(|&b| b as f64).collect(),
                )
            })
            .collect();
        Ok(NeuralDecoder {
            weights,
            rest,
            pinned,
            layers,
        })
    }

    pub fn weights(&self) -> &CromWeights {
        &self.weights
    }
}

impl LatentDecoder for NeuralDecoder {
    fn latent_dim(&self) -> usize {
        self.weights.latent
    }

    fn num_vertices(&self) -> usize {
        self.rest.len()
    }

    fn displacement(
        &self,
        v: usize,
        q: &[f64],
        jacobian: Option<&mut [f64]>,
        scratch: &mut DecodeScratch,
    ) -> [f64; 3] {
        if self.pinned[v] {
            if let Some(j) = jacobian {
                j.fill(0.0);
            }
            return [0.0; 3];
        }
        self.weights.decode(self.rest[v], q, jacobian, scratch)
    }

    /// The whole stencil as dense products, one per layer (faer, multithreaded): the values
    /// H (S × w) and the r tangents stacked below them (r·S × w) go through each layer as one
    /// (1 + r)·S-row matrix product. In the first layer every vertex shares the latent's part
    /// of the input, so its tangents are the rows of W_q, not a product. Same numbers as
    /// [`CromWeights::decode`] to roundoff.
    fn decode_many(
        &self,
        vertices: &[usize],
        q: &[f64],
        jacobians: Option<&mut [f64]>,
    ) -> Vec<[f64; 3]> {
        let w = &self.weights;
        let (s, r) = (vertices.len(), w.latent);
        let with_t = jacobians.is_some();
        let blocks = if with_t { 1 + r } else { 1 };
        let act = w.activation;
        let last = self.layers.len() - 1;
        // Layer 0: z = x̂ W_x + (q W_q + b); tangent j of z: row j of W_q.
        let (w0, b0) = &self.layers[0];
        let n0 = w0.ncols();
        let shared: Vec<f64> = (0..n0)
            .map(|o| b0[o] + (0..r).map(|j| q[j] * w0[(3 + j, o)]).sum::<f64>())
            .collect();
        let mut h = Mat::<f64>::zeros(blocks * s, n0);
        for (i, &v) in vertices.iter().enumerate() {
            let x = self.rest[v];
            let xhat: [f64; 3] = std::array::from_fn(|d| (x[d] - w.center[d]) * w.scale);
            for o in 0..n0 {
                let z = shared[o] + (0..3).map(|d| xhat[d] * w0[(d, o)]).sum::<f64>();
                if last == 0 {
                    h[(i, o)] = z;
                    for j in 0..r.min(blocks - 1) {
                        h[((1 + j) * s + i, o)] = w0[(3 + j, o)];
                    }
                } else if with_t {
                    let (value, slope) = act.apply_and_slope(z);
                    h[(i, o)] = value;
                    for j in 0..blocks - 1 {
                        h[((1 + j) * s + i, o)] = slope * w0[(3 + j, o)];
                    }
                } else {
                    h[(i, o)] = act.apply(z);
                }
            }
        }
        for (l, (wl, bl)) in self.layers.iter().enumerate().skip(1) {
            let mut z = Mat::<f64>::zeros(blocks * s, wl.ncols());
            faer::linalg::matmul::matmul(
                z.as_mut(),
                faer::Accum::Replace,
                h.as_ref(),
                wl.as_ref(),
                1.0,
                faer::Par::rayon(0),
            );
            for o in 0..wl.ncols() {
                for i in 0..s {
                    z[(i, o)] += bl[o];
                }
            }
            if l < last {
                for o in 0..wl.ncols() {
                    let mut col = z.col_mut(o);
                    for i in 0..s {
                        if with_t {
                            let (value, slope) = act.apply_and_slope(col[i]);
                            col[i] = value;
                            for j in 0..blocks - 1 {
                                col[(1 + j) * s + i] *= slope;
                            }
                        } else {
                            col[i] = act.apply(col[i]);
                        }
                    }
                }
            }
            h = z;
        }
        let su = w.displacement_scale;
        if let Some(jac) = jacobians {
            for i in 0..s {
                let pinned = self.pinned[vertices[i]];
                for c in 0..3 {
                    for j in 0..r {
                        jac[3 * r * i + c * r + j] = if pinned {
                            0.0
                        } else {
                            su * h[((1 + j) * s + i, c)]
                        };
                    }
                }
            }
        }
        (0..s)
            .map(|i| {
                if self.pinned[vertices[i]] {
                    [0.0; 3]
                } else {
                    std::array::from_fn(|c| su * h[(i, c)])
                }
            })
            .collect()
    }
}

/// One pin flag per vertex (none given: nothing pinned); a count that is not `n` is an error.
pub(crate) fn pin_flags(pinned: Option<&[bool]>, n: usize) -> Result<Vec<bool>> {
    match pinned {
        Some(p) if p.len() != n => Err(Error::param(
            "pins",
            format!("{} pin flags for {n} vertices", p.len()),
        )),
        Some(p) => Ok(p.to_vec()),
        None => Ok(vec![false; n]),
    }
}

/// A linear subspace as a decoder: u = B q with B the 3n × r basis (rows 3v..3v+3 for vertex v).
pub struct LinearDecoder {
    basis: Mat<f64>,
}

impl LinearDecoder {
    pub fn new(basis: Mat<f64>) -> Result<Self> {
        if !basis.nrows().is_multiple_of(3) || basis.ncols() == 0 {
            return Err(Error::param(
                "subspace",
                format!(
                    "a linear decoder needs a 3n × r basis with r ≥ 1, got {} × {}",
                    basis.nrows(),
                    basis.ncols()
                ),
            ));
        }
        Ok(LinearDecoder { basis })
    }
}

impl LatentDecoder for LinearDecoder {
    fn latent_dim(&self) -> usize {
        self.basis.ncols()
    }

    fn num_vertices(&self) -> usize {
        self.basis.nrows() / 3
    }

    fn displacement(
        &self,
        v: usize,
        q: &[f64],
        jacobian: Option<&mut [f64]>,
        _scratch: &mut DecodeScratch,
    ) -> [f64; 3] {
        let r = q.len();
        let mut u = [0.0; 3];
        for (c, uc) in u.iter_mut().enumerate() {
            let row = 3 * v + c;
            *uc = (0..r).map(|j| self.basis[(row, j)] * q[j]).sum();
        }
        if let Some(jac) = jacobian {
            for c in 0..3 {
                for j in 0..r {
                    jac[c * r + j] = self.basis[(3 * v + c, j)];
                }
            }
        }
        u
    }
}

/// The decoded displacement of every vertex (flat 3n), through [`LatentDecoder::decode_many`].
pub fn decode_all(decoder: &dyn LatentDecoder, q: &[f64]) -> Vec<f64> {
    let all: Vec<usize> = (0..decoder.num_vertices()).collect();
    decoder
        .decode_many(&all, q, None)
        .into_iter()
        .flatten()
        .collect()
}

/// Adds one vertex's term to weighted normal equations in q: `jtj` += w JᵀJ (lower triangle)
/// and `rhs` += Jᵀ `residual`, J its 3 × r Jacobian (row-major). The projection, the latent
/// velocity fit and the latent step's inertia all assemble through it.
pub fn add_normal_term(
    jacobian: &[f64],
    weight: f64,
    residual: [f64; 3],
    jtj: &mut Mat<f64>,
    rhs: &mut [f64],
) {
    let r = rhs.len();
    for c in 0..3 {
        let row = &jacobian[c * r..(c + 1) * r];
        for a in 0..r {
            rhs[a] += row[a] * residual[c];
            for b in 0..=a {
                jtj[(a, b)] += weight * row[a] * row[b];
            }
        }
    }
}
