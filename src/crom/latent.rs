//! Latent-space implicit Euler for a decoder u(q) (CROM's online dynamics, in f64, no burn):
//!
//!   q_{n+1} = argmin_q  Σ_v m̃_v/(2h²) |u_v(q) − ũ_v|² − Σ_v (m̃_v g + f_v)·u_v(q)
//!                      + Σ_t w_t vol_t Ψ(F_t(q)),     ũ_v = u_v(q_n) + h ∂u_v/∂q q̇_n,
//!
//! evaluated only on a cubature of sample tets (weights w_t) and the vertices they touch (the
//! decode stencil, lumped masses m̃ of the sample tets scaled by their weights), so a step costs
//! O(stencil · decoder) whatever the mesh size. Each Gauss–Newton iteration takes the
//! full-space Newton step of implicit Euler *at the stencil* (inertia, forces and PSD-projected
//! element Hessians there) and projects it onto the decoder's tangent space in that Hessian's
//! metric, (JᵀHJ) Δq = −Jᵀ∇Φ, then an Armijo line search on Φ; the iteration cap is the
//! scene's. q̇_{n+1} = (q_{n+1} − q_n)/h.
//!
//! Why not CROM's literal "step the stencil, then project the positions back": that projection
//! is not variational (it does not minimize the step's energy over the manifold), and for a
//! *linear* decoder it differs from Galerkin reduced implicit Euler. Projecting the Newton step
//! in H's metric is the Gauss–Newton method on the latent objective (Fulton et al. 2019's
//! latent-space dynamics); with a linear decoder and every tet sampled it is exactly the
//! reduced implicit Euler of the linear subspace, which is what the tests check.

use super::decoder::{LatentDecoder, add_normal_term};
use super::projection::{ProjectionOptions, project};
use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::{ElementGeometry, EnergyModel, Lame, MassKind};
use crate::linalg::dense::solve_spd;
use crate::mesh::TetMesh;
use crate::sim::SimConfig;
use faer::Mat;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use romflex_training::DecodeScratch;
use std::collections::HashMap;
use std::sync::Arc;

/// Sample tets per parallel work item (fixed, so sums are reproducible).
const CHUNK: usize = 64;

/// The tets the latent step evaluates, each with a weight multiplying its own volume.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentCubature {
    pub tets: Vec<u32>,
    pub weights: Vec<f64>,
}

impl LatentCubature {
    /// Every tet with weight 1: exact integration (for checks and small meshes).
    pub fn every_tet(num_tets: usize) -> Self {
        LatentCubature {
            tets: (0..num_tets as u32).collect(),
            weights: vec![1.0; num_tets],
        }
    }

    /// One tet per cluster, the member nearest its feature centroid, carrying the cluster's
    /// volume ([`Clusters::representatives`], the mixed integrator's cubature).
    pub fn representatives(
        clusters: &Clusters,
        tet_features: &[f64],
        feature_dim: usize,
        volume: &[f64],
    ) -> Result<Self> {
        let rep = clusters.representatives(tet_features, feature_dim, volume)?;
        let weights = rep
            .tets
            .iter()
            .zip(&rep.totals)
            .map(|(&t, &total)| total / volume[t as usize])
            .collect();
        Ok(LatentCubature {
            tets: rep.tets,
            weights,
        })
    }
}

/// What one latent step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LatentStepStats {
    pub iterations: usize,
    pub converged: bool,
}

/// One sample tet in stencil-local vertex indices.
#[derive(Debug, Clone)]
struct SampleTet {
    corners: [usize; 4],
    grads: [Vector3<f64>; 4],
    /// w_t · vol_t.
    weight: f64,
    lame: Lame,
}

pub struct LatentSim {
    decoder: Arc<dyn LatentDecoder>,
    energy: EnergyModel,
    config: SimConfig,
    /// Global vertex ids of the stencil.
    stencil: Vec<usize>,
    /// m̃_v per stencil vertex.
    mass: Vec<f64>,
    /// m̃_v g + f_v per stencil vertex (constant external force).
    force: Vec<[f64; 3]>,
    tets: Vec<SampleTet>,
    /// Rest positions of every vertex (flat 3n), for full-resolution output.
    rest: Vec<f64>,
    q: Vec<f64>,
    qdot: Vec<f64>,
    /// The stencil after a step: u(q_n) and the chord (u(q_n) − u(q_{n−1}))/h, the velocity
    /// implicit Euler carries, as in full space. The next step starts from it without decoding
    /// q_n again. None after the latent or velocity was set (then J q̇ is the velocity).
    last_step: Option<StencilMotion>,
    time: f64,
}

/// The stencil's displacements at the end of a step and its chord velocity over the step.
struct StencilMotion {
    u: Vec<[f64; 3]>,
    velocity: Vec<[f64; 3]>,
}

/// The stencil's displacements and 3 × r Jacobians at one latent.
struct Decoded {
    u: Vec<[f64; 3]>,
    jac: Vec<f64>,
}

impl LatentSim {
    /// `loads` are constant nodal forces (flat 3n); vertices carrying one join the stencil, so
    /// their work is exact.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mesh: &TetMesh,
        geometry: &ElementGeometry,
        lame: &[Lame],
        density: &[f64],
        energy: EnergyModel,
        loads: Option<&[f64]>,
        decoder: Arc<dyn LatentDecoder>,
        cubature: &LatentCubature,
        config: SimConfig,
    ) -> Result<Self> {
        config.validate()?;
        let (n, nt) = (mesh.num_vertices(), mesh.num_tets());
        if decoder.num_vertices() != n {
            return Err(Error::param(
                "subspace",
                format!(
                    "the decoder has {} vertices, the mesh {n}",
                    decoder.num_vertices()
                ),
            ));
        }
        if lame.len() != nt || density.len() != nt {
            return Err(Error::param(
                "latent simulation",
                "materials or densities do not match the mesh",
            ));
        }
        if config.mass != MassKind::Lumped {
            return Err(Error::param(
                "solve.mass",
                "latent dynamics integrate inertia on the sample tets' lumped masses: use lumped",
            ));
        }
        if config.rayleigh_alpha != 0.0 || config.rayleigh_beta != 0.0 {
            return Err(Error::param(
                "solve.rayleigh_alpha",
                "latent dynamics have no Rayleigh damping yet",
            ));
        }
        if cubature.tets.is_empty() || cubature.tets.len() != cubature.weights.len() {
            return Err(Error::param(
                "cubature",
                "needs ≥ 1 sample tet and one weight per tet",
            ));
        }
        if let Some(loads) = loads
            && loads.len() != 3 * n
        {
            return Err(Error::param("loads", "need 3 per vertex"));
        }
        let mut local: HashMap<usize, usize> = HashMap::new();
        let mut stencil = Vec::new();
        let mut mass = Vec::new();
        let mut index = |v: usize, stencil: &mut Vec<usize>, mass: &mut Vec<f64>| -> usize {
            *local.entry(v).or_insert_with(|| {
                stencil.push(v);
                mass.push(0.0);
                stencil.len() - 1
            })
        };
        let mut tets = Vec::with_capacity(cubature.tets.len());
        for (&t, &w) in cubature.tets.iter().zip(&cubature.weights) {
            let t = t as usize;
            if t >= nt || !(w.is_finite() && w > 0.0) {
                return Err(Error::param(
                    "cubature",
                    format!("sample tet {t} with weight {w}: need a tet of the mesh and w > 0"),
                ));
            }
            let corners = mesh.tets[t].map(|v| index(v as usize, &mut stencil, &mut mass));
            let vol = geometry.volume[t];
            for &c in &corners {
                mass[c] += w * density[t] * vol / 4.0;
            }
            tets.push(SampleTet {
                corners,
                grads: geometry.grads[t],
                weight: w * vol,
                lame: lame[t],
            });
        }
        if let Some(loads) = loads {
            for v in 0..n {
                if loads[3 * v..3 * v + 3].iter().any(|&f| f != 0.0) {
                    index(v, &mut stencil, &mut mass);
                }
            }
        }
        let force = stencil
            .iter()
            .zip(&mass)
            .map(|(&v, &m)| {
                std::array::from_fn(|c| m * config.gravity[c] + loads.map_or(0.0, |l| l[3 * v + c]))
            })
            .collect();
        let r = decoder.latent_dim();
        let mut sim = LatentSim {
            decoder,
            energy,
            config,
            stencil,
            mass,
            force,
            tets,
            rest: mesh.vertices.iter().flatten().copied().collect(),
            q: vec![0.0; r],
            qdot: vec![0.0; r],
            last_step: None,
            time: 0.0,
        };
        // Start at the latent of the rest state (a decoder need not give u = 0 at q = 0).
        sim.q = sim.project_stencil(&vec![[0.0; 3]; sim.stencil.len()], &vec![0.0; r])?;
        Ok(sim)
    }

    pub fn latent(&self) -> &[f64] {
        &self.q
    }

    pub fn latent_velocity(&self) -> &[f64] {
        &self.qdot
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Global ids of the vertices a step decodes.
    pub fn stencil(&self) -> &[usize] {
        &self.stencil
    }

    pub fn set_latent(&mut self, q: &[f64], qdot: &[f64]) -> Result<()> {
        let r = self.decoder.latent_dim();
        if q.len() != r || qdot.len() != r || q.iter().chain(qdot).any(|x| !x.is_finite()) {
            return Err(Error::param(
                "latent",
                format!("need {r} finite latents and velocities"),
            ));
        }
        self.q = q.to_vec();
        self.qdot = qdot.to_vec();
        self.last_step = None;
        Ok(())
    }

    /// Sets q̇ from a full-space velocity `v` (flat 3n): the least-squares latent velocity at
    /// the stencil in the mass norm, (JᵀMJ) q̇ = JᵀM v.
    pub fn set_velocity(&mut self, v: &[f64]) -> Result<()> {
        let r = self.q.len();
        if v.len() != 3 * self.decoder.num_vertices() || v.iter().any(|x| !x.is_finite()) {
            return Err(Error::param(
                "initial.velocity",
                "need 3 finite values per vertex",
            ));
        }
        let d = self.decode(&self.q, true);
        let mut jtj = Mat::<f64>::zeros(r, r);
        let mut rhs = vec![0.0; r];
        for (i, (&g, &m)) in self.stencil.iter().zip(&self.mass).enumerate() {
            let residual = std::array::from_fn(|c| m * v[3 * g + c]);
            add_normal_term(
                &d.jac[3 * r * i..3 * r * (i + 1)],
                m,
                residual,
                &mut jtj,
                &mut rhs,
            );
        }
        self.qdot = solve_spd(jtj, &rhs)?;
        self.last_step = None;
        Ok(())
    }

    /// The displacement of every vertex (flat 3n): the only full-resolution work, done when
    /// asked.
    pub fn displacement(&self) -> Vec<f64> {
        super::decoder::decode_all(self.decoder.as_ref(), &self.q)
    }

    /// Positions of every vertex (flat 3n).
    pub fn positions(&self) -> Vec<f64> {
        let mut x = self.displacement();
        x.iter_mut().zip(&self.rest).for_each(|(x, r)| *x += r);
        x
    }

    /// Velocities of every vertex, ∂u/∂q q̇ (flat 3n).
    pub fn velocities(&self) -> Vec<f64> {
        let r = self.q.len();
        let decoder = self.decoder.as_ref();
        let mut v = vec![0.0; self.rest.len()];
        v.par_chunks_mut(3).enumerate().for_each_init(
            || (DecodeScratch::default(), vec![0.0; 3 * r]),
            |(scratch, jac), (i, out)| {
                decoder.displacement(i, &self.q, Some(jac), scratch);
                for c in 0..3 {
                    out[c] = (0..r).map(|k| jac[c * r + k] * self.qdot[k]).sum();
                }
            },
        );
        v
    }

    /// The latent model's own energy: kinetic ½|∂u/∂q q̇|² and the loads' potential on the
    /// stencil's masses, elastic on the sample tets.
    pub fn total_energy(&self) -> Result<f64> {
        let r = self.q.len();
        let d = self.decode(&self.q, true);
        let mut e = 0.0;
        for (i, (m, f)) in self.mass.iter().zip(&self.force).enumerate() {
            let j = &d.jac[3 * r * i..3 * r * (i + 1)];
            for c in 0..3 {
                let v: f64 = (0..r).map(|k| j[c * r + k] * self.qdot[k]).sum();
                e += 0.5 * m * v * v - f[c] * d.u[i][c];
            }
        }
        let elastic = self.elastic_energy(&d.u).ok_or_else(|| {
            Error::Solver("a sample tet's energy is undefined (inverted?)".into())
        })?;
        Ok(e + elastic)
    }

    fn project_stencil(&self, targets: &[[f64; 3]], q0: &[f64]) -> Result<Vec<f64>> {
        let p = project(
            self.decoder.as_ref(),
            &self.stencil,
            &self
                .mass
                .iter()
                .map(|m| m.max(f64::MIN_POSITIVE))
                .collect::<Vec<_>>(),
            targets,
            q0,
            ProjectionOptions::default(),
        )?;
        Ok(p.q)
    }

    fn decode(&self, q: &[f64], jacobians: bool) -> Decoded {
        let r = q.len();
        let mut jac = if jacobians {
            vec![0.0; 3 * r * self.stencil.len()]
        } else {
            Vec::new()
        };
        let u = self
            .decoder
            .decode_many(&self.stencil, q, jacobians.then_some(jac.as_mut_slice()));
        Decoded { u, jac }
    }

    fn deformation_gradient(tet: &SampleTet, u: &[[f64; 3]]) -> Matrix3<f64> {
        // F = I + Σ_a u_a g_aᵀ (rest positions contribute the identity).
        let mut f = Matrix3::identity();
        for a in 0..4 {
            f += Vector3::from(u[tet.corners[a]]) * tet.grads[a].transpose();
        }
        f
    }

    /// Φ at decoded displacements `u` (None where a tet's energy is undefined).
    fn objective(&self, u: &[[f64; 3]], target: &[[f64; 3]]) -> Option<f64> {
        let h2 = self.config.dt * self.config.dt;
        let mut phi = 0.0;
        for ((ui, ti), (m, f)) in u.iter().zip(target).zip(self.mass.iter().zip(&self.force)) {
            for c in 0..3 {
                phi += m / (2.0 * h2) * (ui[c] - ti[c]).powi(2) - f[c] * ui[c];
            }
        }
        let total = phi + self.elastic_energy(u)?;
        total.is_finite().then_some(total)
    }

    /// Σ_t w_t vol_t Ψ(F_t) over the sample tets at decoded displacements `u` (None where a
    /// tet's energy is undefined). Fixed chunks, summed in order: the total does not depend on
    /// the thread count or on work stealing, so line-search decisions are reproducible.
    fn elastic_energy(&self, u: &[[f64; 3]]) -> Option<f64> {
        let parts: Vec<Option<f64>> = self
            .tets
            .par_chunks(CHUNK)
            .map(|chunk| {
                chunk.iter().try_fold(0.0, |acc, t| {
                    let f = Self::deformation_gradient(t, u);
                    self.energy
                        .density(&f, t.lame)
                        .map(|psi| acc + t.weight * psi)
                })
            })
            .collect();
        parts.into_iter().sum()
    }

    /// ∇Φ and the Gauss–Newton matrix JᵀHJ (lower triangle) at `d`.
    fn gradient_and_hessian(
        &self,
        d: &Decoded,
        target: &[[f64; 3]],
    ) -> Result<(Vec<f64>, Mat<f64>)> {
        let r = self.q.len();
        let h2 = self.config.dt * self.config.dt;
        let mut grad = vec![0.0; r];
        let mut hess = Mat::<f64>::zeros(r, r);
        for (i, (m, f)) in self.mass.iter().zip(&self.force).enumerate() {
            let residual = std::array::from_fn(|c| m / h2 * (d.u[i][c] - target[i][c]) - f[c]);
            let j = &d.jac[3 * r * i..3 * r * (i + 1)];
            add_normal_term(j, m / h2, residual, &mut hess, &mut grad);
        }
        type Acc = (Vec<f64>, Vec<f64>);
        let zero = || -> Acc { (vec![0.0; r], vec![0.0; r * r]) };
        let parts: Vec<Result<Acc>> = self
            .tets
            .par_chunks(CHUNK)
            .map(|chunk| {
                chunk
                    .iter()
                    .try_fold(zero(), |(mut g, mut hm), t| -> Result<Acc> {
                        let f = Self::deformation_gradient(t, &d.u);
                        let bad = || {
                            Error::Solver("a sample tet's energy is undefined (inverted?)".into())
                        };
                        let (_, p) = self.energy.density_and_stress(&f, t.lame).ok_or_else(bad)?;
                        let h9 = self.energy.hessian(&f, t.lame, true).ok_or_else(bad)?;
                        // D = ∂vec(F)/∂q (9 × r, vec index i + 3j): ∂F_ij/∂q_k = Σ_a J_a[i, k] g_a[j].
                        let mut dmat = vec![0.0; 9 * r];
                        for a in 0..4 {
                            let ja = &d.jac[3 * r * t.corners[a]..3 * r * (t.corners[a] + 1)];
                            for i in 0..3 {
                                for jj in 0..3 {
                                    let gaj = t.grads[a][jj];
                                    let row = &mut dmat[(i + 3 * jj) * r..(i + 3 * jj + 1) * r];
                                    for k in 0..r {
                                        row[k] += ja[i * r + k] * gaj;
                                    }
                                }
                            }
                        }
                        for e in 0..9 {
                            let pe = p[(e % 3, e / 3)] * t.weight;
                            for k in 0..r {
                                g[k] += dmat[e * r + k] * pe;
                            }
                        }
                        // H9 D, then Dᵀ (H9 D), lower triangle.
                        let mut hd = vec![0.0; 9 * r];
                        for e in 0..9 {
                            for e2 in 0..9 {
                                let h = h9[(e, e2)] * t.weight;
                                if h != 0.0 {
                                    for k in 0..r {
                                        hd[e * r + k] += h * dmat[e2 * r + k];
                                    }
                                }
                            }
                        }
                        for e in 0..9 {
                            for a in 0..r {
                                let da = dmat[e * r + a];
                                if da != 0.0 {
                                    for b in 0..=a {
                                        hm[a * r + b] += da * hd[e * r + b];
                                    }
                                }
                            }
                        }
                        Ok((g, hm))
                    })
            })
            .collect();
        for part in parts {
            let (eg, eh) = part?;
            for a in 0..r {
                grad[a] += eg[a];
                for b in 0..=a {
                    hess[(a, b)] += eh[a * r + b];
                }
            }
        }
        Ok((grad, hess))
    }

    /// One implicit Euler step in the latent space.
    pub fn step(&mut self) -> Result<LatentStepStats> {
        let h = self.config.dt;
        let r = self.q.len();
        // ũ = u(q_n) + h v_n at the stencil, v_n the last step's chord (u(q_n) − u(q_{n−1}))/h,
        // the velocity full-space implicit Euler carries: J(q_n) q̇_n, the tangent at the end
        // of the step, differs from it by O(h) where the decoder curves (a rotation: the
        // tangent overshoots the arc), a different and more damped integrator. After the latent
        // or the velocity was set there is no chord, and J q̇ is the velocity. For a linear
        // decoder the two are equal.
        let (start, target): (Vec<[f64; 3]>, Vec<[f64; 3]>) = match &self.last_step {
            // Cloned, not taken: a step that fails leaves the state it started from.
            Some(last) => {
                let target = last
                    .u
                    .iter()
                    .zip(&last.velocity)
                    .map(|(u, v)| std::array::from_fn(|c| u[c] + h * v[c]))
                    .collect();
                (last.u.clone(), target)
            }
            None => {
                let start = self.decode(&self.q, true);
                let target = (0..self.stencil.len())
                    .map(|i| {
                        let j = &start.jac[3 * r * i..3 * r * (i + 1)];
                        std::array::from_fn(|c| {
                            start.u[i][c]
                                + h * (0..r).map(|k| j[c * r + k] * self.qdot[k]).sum::<f64>()
                        })
                    })
                    .collect();
                (start.u, target)
            }
        };
        let mut q: Vec<f64> = self
            .q
            .iter()
            .zip(&self.qdot)
            .map(|(a, b)| a + h * b)
            .collect();
        let mut d = self.decode(&q, true);
        let mut phi = self
            .objective(&d.u, &target)
            .ok_or_else(|| Error::Solver("the latent step's predictor is undefined".into()))?;
        let mut stats = LatentStepStats::default();
        let mut first_decrement = None;
        while stats.iterations < self.config.max_newton_iters {
            stats.iterations += 1;
            let (grad, hess) = self.gradient_and_hessian(&d, &target)?;
            let neg: Vec<f64> = grad.iter().map(|g| -g).collect();
            let step = solve_spd(hess, &neg)?;
            let decrement: f64 = step.iter().zip(&neg).map(|(a, b)| a * b).sum();
            // Not a descent direction (or NaN): nothing left to gain.
            if decrement.is_nan() || decrement <= 0.0 {
                stats.converged = true;
                break;
            }
            let first = *first_decrement.get_or_insert(decrement);
            if decrement <= self.config.newton_tol * first {
                stats.converged = true;
                break;
            }
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..30 {
                let trial: Vec<f64> = q.iter().zip(&step).map(|(a, s)| a + alpha * s).collect();
                let dt = self.decode(&trial, false);
                // Armijo, and a strict decrease: where 1e-4·α·decrement is below Φ's last
                // digit the test alone accepts steps that change nothing, and the iteration
                // idled to its cap (one step at tol 1e-11 on the cantilever). Such a step now
                // ends in the converged-at-roundoff branch below.
                if let Some(v) = self.objective(&dt.u, &target)
                    && v <= phi - 1e-4 * alpha * decrement
                    && v < phi
                {
                    accepted = Some((trial, v));
                    break;
                }
                alpha *= 0.5;
            }
            let Some((trial, v)) = accepted else {
                // No decrease along a descent direction: converged if the predicted decrease
                // is below the roundoff of Φ itself, a failed step otherwise.
                stats.converged = decrement <= 1e3 * f64::EPSILON * phi.abs();
                break;
            };
            q = trial;
            phi = v;
            d = self.decode(&q, true);
        }
        if q.iter().any(|x| !x.is_finite()) {
            return Err(Error::Solver("the latent step diverged".into()));
        }
        self.qdot = q.iter().zip(&self.q).map(|(a, b)| (a - b) / h).collect();
        let velocity =
            d.u.iter()
                .zip(&start)
                .map(|(a, b)| std::array::from_fn(|c| (a[c] - b[c]) / h))
                .collect();
        self.q = q;
        // In a new chart the next step decodes its start there, as every step did before the
        // stencil was kept: the same positions to roundoff, and the same digits as then.
        let u = match self.decoder.recenter(&mut self.q, &mut self.qdot) {
            true => self.decode(&self.q, false).u,
            false => d.u,
        };
        self.last_step = Some(StencilMotion { u, velocity });
        self.time += h;
        Ok(stats)
    }
}
