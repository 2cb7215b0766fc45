//! Full-space implicit Euler as energy minimization (the ground truth for reduced models):
//!
//!   x_{n+1} = argmin ½h⁻²‖x − x̃‖²_M + E(x) − fᵀx + ½h⁻¹‖x − x_n‖²_D,   x̃ = x_n + h v_n,
//!
//! with D = αM + βK₀ (Rayleigh damping, optional). Static equilibrium is the same minimization
//! without the inertia and damping terms. Newton with PSD-projected element Hessians, backtracking
//! (Armijo) line search, and convergence on the Newton decrement. Pinned vertices are eliminated;
//! the sparse Cholesky's symbolic analysis is done once and reused by every iteration and step.
//!
//! **Complementary dynamics** (with a rig, [`FullSpaceSim::set_rig`]): x = X + J p(t) + u^c with
//! the rig part prescribed and the secondary motion constrained by Cᵀu^c = 0, C = D M J (the
//! rig's momentum, leak-weighted, is not the secondary motion's to change). Each Newton step
//! solves the KKT system by the range-space method: d₀ = −H⁻¹g, Y = H⁻¹C (12 solves per bone
//! with the same factor), d = d₀ − Y (CᵀY)⁻¹ Cᵀd₀, which is the minimizer of the Newton model
//! on the constraint set, so the line search and the decrement work unchanged.

use super::active::TetActive;
use super::drive::{Drive, Springs};
use super::input::{StepInput, check_vector};
use crate::error::{Error, Result};
pub use crate::fem::MassKind;
use crate::fem::{ElasticModel, ElementGeometry, EnergyModel, Lame, mass, stiffness_matrix};
use crate::linalg::assembly::ElementMatrix;
use crate::linalg::{BlockMatrix, DofMap, Pattern, SparseCholesky};
use crate::mesh::TetMesh;
use crate::rig::{Animation, Rig};
use crate::subspace::{SkinningBasis, Subspace};
use faer::Mat;
use rayon::prelude::*;
use std::sync::Arc;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    pub dt: f64,
    pub gravity: [f64; 3],
    pub mass: MassKind,
    /// Rayleigh damping D = αM + βK₀.
    pub rayleigh_alpha: f64,
    pub rayleigh_beta: f64,
    /// Stop Newton when the decrement has fallen by this factor (relative to the step's first).
    pub newton_tol: f64,
    pub max_newton_iters: usize,
    /// Reduced integrator only: Anderson acceleration depth of the local-global iteration
    /// (0 = plain local-global).
    pub anderson_depth: usize,
    /// Reduced integrator only: switch a step from local-global to Newton on the same
    /// clusters when local-global's rate says it would not converge within the cap
    /// ([`crate::sim::newton_finish`]).
    pub newton_finish: bool,
    /// Reduced integrator only: one rotation per cluster, or one varying linearly over it
    /// ([`crate::sim::rotation_field`]).
    pub cluster_rotations: super::ClusterRotations,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            dt: 0.01,
            gravity: [0.0, 0.0, -9.81],
            mass: MassKind::Lumped,
            rayleigh_alpha: 0.0,
            rayleigh_beta: 0.0,
            newton_tol: 1e-8,
            max_newton_iters: 50,
            anderson_depth: 5,
            newton_finish: true,
            cluster_rotations: super::ClusterRotations::Constant,
        }
    }
}

impl SimConfig {
    pub fn validate(&self) -> Result<()> {
        crate::error::require_positive("solve.dt", self.dt)?;
        for (d, g) in self.gravity.iter().enumerate() {
            crate::error::require_finite(&format!("solve.gravity[{d}]"), *g)?;
        }
        for (name, v) in [
            ("solve.rayleigh_alpha", self.rayleigh_alpha),
            ("solve.rayleigh_beta", self.rayleigh_beta),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::param(
                    name,
                    format!("must be finite and ≥ 0, got {v}"),
                ));
            }
        }
        if !(self.newton_tol.is_finite() && self.newton_tol > 0.0 && self.newton_tol < 1.0) {
            return Err(Error::param(
                "solve.tol",
                format!("must lie in (0, 1), got {}", self.newton_tol),
            ));
        }
        if self.max_newton_iters == 0 {
            return Err(Error::param("solve.max_iters", "must be ≥ 1"));
        }
        Ok(())
    }
}

/// What one Newton solve did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    pub newton_iters: usize,
    pub line_search_halvings: usize,
    /// Newton decrement λ = sqrt(gᵀH⁻¹g) at the last iterate.
    pub final_decrement: f64,
    pub converged: bool,
    /// Contact points pushed out of the ground, and the contact rounds (Newton solves) taken.
    pub contacts: usize,
    pub contact_rounds: usize,
    /// Seconds spent assembling gradients and Hessians, and in sparse Cholesky (factor + solve).
    pub assembly_s: f64,
    pub linear_solve_s: f64,
}

/// A full-space simulation's state: what [`FullSpaceSim::state`] returns and
/// [`FullSpaceSim::set_state`] takes (serializable, so a run can be saved and continued).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FullState {
    pub time: f64,
    /// Flat 3n positions and velocities (pinned entries at rest).
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    /// The rig coordinates p_n, when rigged.
    pub rig: Option<Vec<f64>>,
}

enum Inertia {
    Lumped(Vec<f64>),
    Consistent(BlockMatrix),
}

pub struct FullSpaceSim {
    pub config: SimConfig,
    pub model: ElasticModel,
    pattern: Arc<Pattern>,
    /// Lumped vertex masses (also the row sums of the consistent mass).
    pub vertex_mass: Vec<f64>,
    inertia: Inertia,
    damping: Option<BlockMatrix>,
    /// Positions and velocities, flat 3n (pinned entries hold their prescribed values).
    pub x: Vec<f64>,
    pub v: Vec<f64>,
    /// Constant external force (gravity + loads), flat 3n.
    pub f_ext: Vec<f64>,
    /// The force of the step being solved on the free DOFs: f_ext plus the step's own forces.
    load: Vec<f64>,
    /// The state before the first step, for [`FullSpaceSim::reset`].
    initial: Option<FullState>,
    chol: Option<SparseCholesky>,
    hessian: BlockMatrix,
    element_buffer: Vec<ElementMatrix>,
    rest: Vec<f64>,
    rig: Option<FullRig>,
    /// Driven vertex sets (penalty springs toward a prescribed displacement).
    drives: Vec<Drive>,
    /// The springs of the step being solved (empty when no drive is active).
    springs: Springs,
    /// Modal actuation, tet by tet, with its constant Gauss–Newton Hessian.
    active: Option<(TetActive, BlockMatrix)>,
    /// Ground contact (penalty springs toward the projection targets, see [`FullSpaceSim::set_contact`]).
    contact: Option<FullContact>,
    pub time: f64,
}

/// The full-space contact: the contact vertices' free indices and their penalty stiffness.
struct FullContact {
    contact: super::contact::Contact,
    free: Vec<usize>,
    /// Per contact vertex: 10⁴ × (m/h² + its stiffness diagonal at rest).
    stiffness: Vec<f64>,
    /// Axis of the normal when only the normal is constrained (frictionless).
    normal_axis: Option<usize>,
    /// Targets that move less than this (10⁻⁷ × the mesh's extent) have settled.
    settle: f64,
}

/// Contact rounds per step at most (each a warm-started Newton solve).
const CONTACT_ROUNDS: usize = 12;

/// The rig of a complementary-dynamics run: J, the constraint C = D M J (as an orthonormal
/// basis of its range), the animation that drives it and the current rig coordinates.
struct FullRig {
    jacobian: SkinningBasis,
    constraint: Mat<f64>,
    animation: Animation,
    p: Vec<f64>,
    /// J ṗ(0): the body's velocity at t = 0 before any secondary motion.
    rig_velocity: Vec<f64>,
}

impl FullSpaceSim {
    /// `pinned[v]` fixes vertex v at its rest position; `loads` is a flat 3n force added to gravity.
    pub fn new(
        mesh: &TetMesh,
        energy: EnergyModel,
        lame: Vec<Lame>,
        density: &[f64],
        pinned: &[bool],
        loads: Option<&[f64]>,
        config: SimConfig,
    ) -> Result<Self> {
        config.validate()?;
        let n = mesh.num_vertices();
        if pinned.len() != n || density.len() != mesh.num_tets() || lame.len() != mesh.num_tets() {
            return Err(Error::param(
                "simulation",
                "pins, densities or materials do not match the mesh",
            ));
        }
        let geometry = Arc::new(ElementGeometry::new(mesh)?);
        let dofs = DofMap::from_pinned(pinned);
        if dofs.num_free() == 0 {
            return Err(Error::param(
                "pin",
                "every vertex is pinned: nothing to simulate",
            ));
        }
        let pattern = Pattern::new(&mesh.tets, dofs);
        let vertex_mass = mass::lumped_vertex_masses(mesh, &geometry, density);
        let inertia = match config.mass {
            MassKind::Lumped => Inertia::Lumped(vertex_mass.clone()),
            MassKind::Consistent => {
                Inertia::Consistent(mass::consistent_mass(&pattern, &geometry, density))
            }
        };
        let damping = if config.rayleigh_alpha > 0.0 || config.rayleigh_beta > 0.0 {
            let mut d = stiffness_matrix(mesh, Arc::clone(&geometry), lame.clone(), &pattern);
            d.values.iter_mut().for_each(|v| *v *= config.rayleigh_beta);
            let m: Vec<f64> = pattern
                .dofs
                .free_vertices
                .iter()
                .flat_map(|&v| [vertex_mass[v as usize]; 3])
                .collect();
            match &inertia {
                Inertia::Lumped(_) => d.add_diagonal(
                    &m.iter()
                        .map(|x| x * config.rayleigh_alpha)
                        .collect::<Vec<_>>(),
                ),
                Inertia::Consistent(mc) => d.add_scaled(config.rayleigh_alpha, mc),
            }
            Some(d)
        } else {
            None
        };
        let f_ext = mass::external_forces(&vertex_mass, config.gravity, loads)?;
        let load = pattern.dofs.restrict(&f_ext);
        let x: Vec<f64> = mesh.vertices.iter().flatten().copied().collect();
        let rest = x.clone();
        let model = ElasticModel::new(mesh, geometry, energy, lame);
        let hessian = BlockMatrix {
            values: vec![0.0; pattern.nnz()],
            pattern: Arc::clone(&pattern),
        };
        Ok(FullSpaceSim {
            config,
            model,
            pattern,
            vertex_mass,
            inertia,
            damping,
            v: vec![0.0; x.len()],
            x,
            load,
            f_ext,
            initial: None,
            chol: None,
            hessian,
            element_buffer: Vec::new(),
            rest,
            drives: Vec::new(),
            springs: Springs::default(),
            active: None,
            contact: None,
            rig: None,
            time: 0.0,
        })
    }

    /// Modal actuation: the active energy of [`crate::sim::active`] evaluated tet by tet (the
    /// reference for the reduced integrator's). Not with a rig.
    pub fn set_actuation(
        &mut self,
        mesh: &TetMesh,
        actuation: &crate::actuation::Actuation,
    ) -> Result<()> {
        if self.rig.is_some() {
            return Err(Error::param(
                "actuation",
                "a body is either rigged or actuated, not both",
            ));
        }
        let active = TetActive::new(mesh, &self.model.geometry, actuation)?;
        let hessian = self.pattern.gather_matrix(&active.element_hessians());
        self.active = Some((active, hessian));
        Ok(())
    }

    /// Ground contact with the reduced integrator's rule ([`crate::sim::contact`]), enforced by
    /// penalty springs: each step solves without contact, takes as tentative positions the
    /// Newton step from the solution with the contact springs removed (its linearized
    /// unconstrained motion), gives every contact point below the plane its target (on the
    /// plane, its slide shortened by μ × depth or stuck) and solves again with stiff springs
    /// (10⁴ × the vertex's own inertia and stiffness) toward the targets, until the targets
    /// settle. Frictionless contact constrains the normal only and needs an axis-aligned normal.
    pub fn set_contact(&mut self, mesh: &TetMesh, contact: super::contact::Contact) -> Result<()> {
        if self.rig.is_some() {
            return Err(Error::param(
                "contact",
                "contact with a rig is not supported",
            ));
        }
        contact.validate(mesh)?;
        let normal_axis = if contact.friction == 0.0 {
            let n = contact.plane.normal;
            let axis = (0..3).find(|&d| n[d].abs() == 1.0).ok_or_else(|| {
                Error::param(
                    "contact.normal",
                    "frictionless full-space contact needs an axis-aligned normal",
                )
            })?;
            Some(axis)
        } else {
            None
        };
        let dofs = &self.pattern.dofs;
        let h = self.config.dt;
        let lame = self.model.lame.clone();
        let k = stiffness_matrix(mesh, self.model.geometry.clone(), lame, &self.pattern).diagonal();
        let mut free = Vec::with_capacity(contact.vertices.len());
        let mut stiffness = Vec::with_capacity(contact.vertices.len());
        for &v in &contact.vertices {
            let f = dofs.free_index[v];
            if f == u32::MAX {
                return Err(Error::param(
                    "contact.points",
                    format!("vertex {v} is pinned"),
                ));
            }
            let f = f as usize;
            let kmax = (0..3).map(|d| k[3 * f + d]).fold(0.0f64, f64::max);
            free.push(f);
            stiffness.push(1e4 * (self.vertex_mass[v] / (h * h) + kmax));
        }
        let extent = mesh.diameter();
        self.contact = Some(FullContact {
            contact,
            free,
            stiffness,
            normal_axis,
            settle: 1e-7 * extent,
        });
        Ok(())
    }

    /// The contact springs for tentative free positions `y_t` from the step's start `xn`, added
    /// to `springs`; returns how many points are below the plane.
    fn contact_springs(&self, y_t: &[f64], xn: &[f64], springs: &mut Springs) -> usize {
        let Some(fc) = &self.contact else { return 0 };
        let plane = fc.contact.plane;
        let n = nalgebra::Vector3::from(plane.normal);
        let mu = fc.contact.friction;
        let mut active = 0;
        for (c, &f) in fc.free.iter().enumerate() {
            let p = nalgebra::Vector3::new(y_t[3 * f], y_t[3 * f + 1], y_t[3 * f + 2]);
            let depth = -plane.distance(p.into());
            if depth <= 0.0 {
                continue;
            }
            active += 1;
            let p0 = nalgebra::Vector3::new(xn[3 * f], xn[3 * f + 1], xn[3 * f + 2]);
            let d = p - p0;
            let slide = d - n * n.dot(&d);
            let keep = super::contact::kept_slide(slide.norm(), depth, mu);
            let target = p + n * depth + (keep - 1.0) * slide;
            match fc.normal_axis {
                Some(a) => {
                    springs.dofs.push(3 * f + a);
                    springs.target.push(target[a]);
                    springs.stiffness.push(fc.stiffness[c]);
                }
                None => {
                    for a in 0..3 {
                        springs.dofs.push(3 * f + a);
                        springs.target.push(target[a]);
                        springs.stiffness.push(fc.stiffness[c]);
                    }
                }
            }
        }
        active
    }

    /// Solves the step's contact rounds from the unconstrained solution `y`.
    fn solve_contact(
        &mut self,
        y: &mut Vec<f64>,
        x_tilde: &[f64],
        xn: &[f64],
        stats: &mut StepStats,
    ) -> Result<()> {
        let drive_springs = self.springs.clone();
        let settle = self.contact.as_ref().map_or(0.0, |c| c.settle);
        let mut y_t = y.clone();
        let mut last: Option<Springs> = None;
        for _ in 0..CONTACT_ROUNDS {
            let mut springs = drive_springs.clone();
            stats.contacts = self.contact_springs(&y_t, xn, &mut springs);
            if stats.contacts == 0 && last.is_none() {
                return Ok(());
            }
            let settled = last.as_ref().is_some_and(|l| {
                l.dofs == springs.dofs
                    && l.target
                        .iter()
                        .zip(&springs.target)
                        .all(|(a, b)| (a - b).abs() <= settle)
            });
            if settled {
                break;
            }
            self.springs = springs.clone();
            let s = self.minimize(y, Some((x_tilde, xn)))?;
            stats.newton_iters += s.newton_iters;
            stats.converged &= s.converged;
            stats.contact_rounds += 1;
            last = Some(springs);
            // The tentative motion: one Newton step from the solution without the contact.
            self.springs = drive_springs.clone();
            y_t.clone_from(y);
            let cap = std::mem::replace(&mut self.config.max_newton_iters, 1);
            let r = self.minimize(&mut y_t, Some((x_tilde, xn)));
            self.config.max_newton_iters = cap;
            r?;
        }
        self.springs = drive_springs;
        Ok(())
    }

    /// Replaces the actuation signal.
    pub fn set_signal(&mut self, signal: crate::actuation::Signal) -> Result<()> {
        let Some((active, _)) = &mut self.active else {
            return Err(Error::param(
                "actuation.signal",
                "the simulation is not actuated",
            ));
        };
        signal.check_for(active.activation().len())?;
        active.set_signal(signal);
        Ok(())
    }

    /// Drives vertex sets by prescribed displacements ([`Drive`]); a driven vertex must be free.
    pub fn set_drives(&mut self, drives: Vec<Drive>) -> Result<()> {
        let free = &self.pattern.dofs.free_index;
        super::drive::check_vertices(
            &drives,
            |v| v < free.len() && free[v] != u32::MAX,
            "is pinned or does not exist",
        )?;
        if self.rig.is_some() && !drives.is_empty() {
            return Err(Error::param(
                "drive",
                "drives and a rig together are not supported",
            ));
        }
        self.drives = drives;
        Ok(())
    }

    /// Turns the run into complementary dynamics on `rig` with momentum-leak weights `leak` (D,
    /// one per vertex; all ones for D = I). The body starts at the rig's pose at t = 0, at rest.
    pub fn set_rig(&mut self, mesh: &TetMesh, rig: &Rig, leak: &[f64]) -> Result<()> {
        let n = self.x.len() / 3;
        let jacobian = rig.jacobian(mesh);
        if jacobian.num_vertices() != n || leak.len() != n {
            return Err(Error::param("rig", "the rig does not match the mesh"));
        }
        if self.pattern.dofs.num_free() != n {
            return Err(Error::param(
                "pin",
                "pins and a rig together are not supported (the rig drives the body)",
            ));
        }
        if leak.iter().any(|d| !(d.is_finite() && *d >= 0.0)) {
            return Err(Error::param(
                "rig.leak",
                "D must be finite and non-negative",
            ));
        }
        let p = rig.animation.coordinates_at(0.0)?;
        // The rig acts on every vertex (no pins), so free DOFs are all DOFs here.
        let constraint = crate::rig::constraint_range(&mesh.vertices, &rig.weights, leak, |v| {
            self.mass_times(v)
        })
        .ok_or_else(|| {
            Error::param(
                "rig",
                "the rig constraint vanishes (D is zero wherever the rig acts)",
            )
        })?;
        let ur = jacobian.apply(&p);
        for i in 0..self.x.len() {
            self.x[i] = self.rest[i] + ur[i];
        }
        // The body starts moving with the rig (its secondary motion at rest).
        let rig_velocity = jacobian.apply(&rig.animation.initial_velocity(self.config.dt)?);
        self.v.copy_from_slice(&rig_velocity);
        self.rig = Some(FullRig {
            jacobian,
            constraint,
            animation: rig.animation.clone(),
            p,
            rig_velocity,
        });
        Ok(())
    }

    /// The secondary motion u^c = x − X − J p (the whole displacement without a rig).
    pub fn secondary_displacement(&self) -> Vec<f64> {
        let mut u = self.displacement();
        if let Some(rig) = &self.rig {
            let ur = rig.jacobian.apply(&rig.p);
            u.iter_mut().zip(&ur).for_each(|(a, b)| *a -= b);
        }
        u
    }

    /// An orthonormal basis of the range of the constraint matrix D M J, when rigged.
    pub fn rig_constraint(&self) -> Option<&Mat<f64>> {
        self.rig.as_ref().map(|r| &r.constraint)
    }

    pub fn dofs(&self) -> &DofMap {
        &self.pattern.dofs
    }

    /// Sets initial velocities (flat 3n); pinned vertices keep zero velocity. With a rig, `v`
    /// is added to the rig's own velocity J ṗ(0).
    pub fn set_velocity(&mut self, v: &[f64]) -> Result<()> {
        if v.len() != self.v.len() || v.iter().any(|x| !x.is_finite()) {
            return Err(Error::param(
                "initial velocity",
                "must be finite, 3 per vertex",
            ));
        }
        match &self.rig {
            Some(rig) => self.v.copy_from_slice(&rig.rig_velocity),
            None => self.v.fill(0.0),
        }
        for &fv in &self.pattern.dofs.free_vertices {
            let i = 3 * fv as usize;
            for d in 0..3 {
                self.v[i + d] += v[i + d];
            }
        }
        Ok(())
    }

    fn mass_times(&self, y: &[f64]) -> Vec<f64> {
        // y is a free-DOF vector.
        match &self.inertia {
            Inertia::Lumped(m) => {
                let fv = &self.pattern.dofs.free_vertices;
                y.par_iter()
                    .enumerate()
                    .map(|(i, yi)| m[fv[i / 3] as usize] * yi)
                    .collect()
            }
            Inertia::Consistent(mc) => mc.mul_vec(y),
        }
    }

    /// Kinetic + elastic + external-potential energy of the current state (conserved by exact
    /// dynamics without damping; implicit Euler only dissipates it).
    pub fn total_energy(&self) -> Result<f64> {
        let vf = self.pattern.dofs.restrict(&self.v);
        let kinetic = 0.5 * dot(&vf, &self.mass_times(&vf));
        let work: f64 = self
            .f_ext
            .iter()
            .zip(self.x.iter().zip(&self.rest))
            .map(|(f, (x, r))| f * (x - r))
            .sum();
        let active = match &self.active {
            Some((a, _)) => a.energy(&self.x)?,
            None => 0.0,
        };
        Ok(kinetic + self.model.energy(&self.x)? + active - work)
    }

    /// Displacement u = x − X (flat 3n).
    pub fn displacement(&self) -> Vec<f64> {
        self.x.iter().zip(&self.rest).map(|(x, r)| x - r).collect()
    }

    /// One implicit Euler step of length `config.dt`, the rig following its animation.
    pub fn step(&mut self) -> Result<StepStats> {
        self.step_with(StepInput::default())
    }

    /// One implicit Euler step with a live rig pose and/or extra forces (see [`StepInput`]).
    pub fn step_with(&mut self, input: StepInput) -> Result<StepStats> {
        let n3 = self.x.len();
        input.validate(self.rig.as_ref().map(|r| r.p.len()), n3)?;
        if self.initial.is_none() {
            self.initial = Some(self.state());
        }
        let h = self.config.dt;
        if let Some((active, _)) = &mut self.active {
            active.set_time(self.time + h);
        }
        self.springs = Springs::at(
            &self.drives,
            &self.pattern.dofs.free_index,
            &self.rest,
            self.time + h,
            h,
        );
        self.load = match input.forces {
            Some(extra) => {
                let total: Vec<f64> = self.f_ext.iter().zip(extra).map(|(a, b)| a + b).collect();
                self.pattern.dofs.restrict(&total)
            }
            None => self.pattern.dofs.restrict(&self.f_ext),
        };
        let dofs = &self.pattern.dofs;
        let xn = dofs.restrict(&self.x);
        let vn = dofs.restrict(&self.v);
        let x_tilde: Vec<f64> = xn.iter().zip(&vn).map(|(x, v)| x + h * v).collect();
        let (mut y, p_next) = match &self.rig {
            // Start on the constraint set: the previous secondary motion on the new rig pose.
            Some(rig) => {
                let pn = match input.rig {
                    Some(p) => p.to_vec(),
                    None => rig.animation.coordinates_at(self.time + h)?,
                };
                let dp: Vec<f64> = pn.iter().zip(&rig.p).map(|(a, b)| a - b).collect();
                let du = rig.jacobian.apply(&dp);
                (xn.iter().zip(&du).map(|(x, d)| x + d).collect(), Some(pn))
            }
            None => (x_tilde.clone(), None),
        };
        let mut stats = self.minimize(&mut y, Some((&x_tilde, &xn)))?;
        if self.contact.is_some() {
            self.solve_contact(&mut y, &x_tilde, &xn, &mut stats)?;
        }
        if let (Some(rig), Some(pn)) = (&mut self.rig, p_next) {
            rig.p = pn;
        }
        let dofs = &self.pattern.dofs;
        let v_new: Vec<f64> = y.iter().zip(&xn).map(|(a, b)| (a - b) / h).collect();
        dofs.scatter_into(&y, &mut self.x);
        dofs.scatter_into(&v_new, &mut self.v);
        self.time += h;
        Ok(stats)
    }

    /// Everything the next step depends on (positions, velocities, rig coordinates, time), so
    /// that [`FullSpaceSim::set_state`] continues a run bit for bit.
    pub fn state(&self) -> FullState {
        FullState {
            time: self.time,
            positions: self.x.clone(),
            velocities: self.v.clone(),
            rig: self.rig.as_ref().map(|r| r.p.clone()),
        }
    }

    /// Restores a state taken from this simulation (or one of the same mesh, pins and rig).
    /// Pinned vertices must sit at their rest positions, at rest.
    pub fn set_state(&mut self, state: &FullState) -> Result<()> {
        let n3 = self.x.len();
        check_vector("state.positions", &state.positions, n3)?;
        check_vector("state.velocities", &state.velocities, n3)?;
        if !state.time.is_finite() {
            return Err(Error::param("state.time", "must be finite"));
        }
        match (&self.rig, &state.rig) {
            (Some(r), Some(p)) => check_vector("state.rig", p, r.p.len())?,
            (None, None) => {}
            _ => {
                return Err(Error::param(
                    "state.rig",
                    "rig coordinates are given exactly when the simulation has a rig",
                ));
            }
        }
        let free = &self.pattern.dofs.free_index;
        for v in (0..n3 / 3).filter(|&v| free[v] == u32::MAX) {
            let i = 3 * v;
            let moved = (0..3).any(|d| {
                state.positions[i + d] != self.rest[i + d] || state.velocities[i + d] != 0.0
            });
            if moved {
                return Err(Error::param(
                    "state.positions",
                    format!("pinned vertex {v} must stay at rest"),
                ));
            }
        }
        self.time = state.time;
        self.x.copy_from_slice(&state.positions);
        self.v.copy_from_slice(&state.velocities);
        if let (Some(r), Some(p)) = (&mut self.rig, &state.rig) {
            r.p.clone_from(p);
        }
        Ok(())
    }

    /// Back to the state before the first step (initial velocities included).
    pub fn reset(&mut self) -> Result<()> {
        match self.initial.clone() {
            Some(s) => self.set_state(&s),
            None => Ok(()),
        }
    }

    /// Static equilibrium under the external forces, from the current positions; needs pins
    /// (otherwise the problem has rigid-motion null space and no unique minimizer).
    pub fn solve_static(&mut self) -> Result<StepStats> {
        if self.pattern.dofs.num_free() == self.x.len() / 3 {
            return Err(Error::param(
                "pin",
                "a static solve needs at least one pinned vertex",
            ));
        }
        self.load = self.pattern.dofs.restrict(&self.f_ext);
        let mut y = self.pattern.dofs.restrict(&self.x);
        let stats = self.minimize(&mut y, None)?;
        self.pattern.dofs.scatter_into(&y, &mut self.x);
        self.v.fill(0.0);
        Ok(stats)
    }

    /// Φ at free positions `y`, and the sum of its terms' magnitudes (the scale of Φ's
    /// roundoff). `inertia` = (x̃, x_n) for a dynamic step, None for statics.
    fn objective(
        &self,
        y: &[f64],
        inertia: Option<(&[f64], &[f64])>,
        full: &mut [f64],
    ) -> Result<(f64, f64)> {
        self.pattern.dofs.scatter_into(y, full);
        let mut elastic = self.model.energy(full)?;
        if let Some((active, _)) = &self.active {
            elastic += active.energy(full)?;
        }
        let f = &self.load;
        let work = dot(f, y);
        let springs = self.springs.energy(y);
        let mut phi = elastic - work + springs;
        let mut magnitude = elastic.abs() + work.abs() + springs;
        if let Some((x_tilde, xn)) = inertia {
            let h = self.config.dt;
            let r: Vec<f64> = y.iter().zip(x_tilde).map(|(a, b)| a - b).collect();
            let kinetic = 0.5 / (h * h) * dot(&r, &self.mass_times(&r));
            phi += kinetic;
            magnitude += kinetic;
            if let Some(d) = &self.damping {
                let s: Vec<f64> = y.iter().zip(xn).map(|(a, b)| a - b).collect();
                let damp = 0.5 / h * dot(&s, &d.mul_vec(&s));
                phi += damp;
                magnitude += damp;
            }
        }
        Ok((phi, magnitude))
    }

    fn minimize(
        &mut self,
        y: &mut Vec<f64>,
        inertia: Option<(&[f64], &[f64])>,
    ) -> Result<StepStats> {
        let h = self.config.dt;
        let mut full = self.x.clone();
        let mut stats = StepStats::default();
        let f = self.load.clone();
        let mut first_decrement = None;
        let mut project = false;
        let mut phi_noise;
        let (mut phi, mut phi_magnitude) = self.objective(y, inertia, &mut full)?;
        for iter in 0..self.config.max_newton_iters {
            stats.newton_iters = iter + 1;
            // Gradient and projected Hessian of Φ on the free DOFs.
            self.pattern.dofs.scatter_into(y, &mut full);
            let (_, mut grads) = self.model.element_gradients(&full)?;
            if let Some((active, _)) = &mut self.active {
                active.add_element_gradients(&full, &mut grads)?;
            }
            let mut g = self.pattern.assemble_vector(&grads);
            // |terms| summed into g: the scale of its roundoff error.
            let abs_grads: Vec<_> = grads.iter().map(|e| e.abs()).collect();
            let mut g_abs = self.pattern.assemble_vector(&abs_grads);
            g.iter_mut().zip(&f).for_each(|(g, f)| *g -= f);
            g_abs.iter_mut().zip(&f).for_each(|(a, f)| *a += f.abs());
            self.springs.add_gradient(y, &mut g, &mut g_abs);
            if let Some((x_tilde, xn)) = inertia {
                let r: Vec<f64> = y.iter().zip(x_tilde).map(|(a, b)| a - b).collect();
                let mr = self.mass_times(&r);
                for ((g, a), m) in g.iter_mut().zip(g_abs.iter_mut()).zip(&mr) {
                    *g += m / (h * h);
                    *a += (m / (h * h)).abs();
                }
                if let Some(d) = &self.damping {
                    let s: Vec<f64> = y.iter().zip(xn).map(|(a, b)| a - b).collect();
                    let ds = d.mul_vec(&s);
                    for ((g, a), v) in g.iter_mut().zip(g_abs.iter_mut()).zip(&ds) {
                        *g += v / h;
                        *a += (v / h).abs();
                    }
                }
            }
            if g.iter().any(|v| !v.is_finite()) {
                return Err(Error::Solver(format!(
                    "non-finite gradient at Newton iteration {iter}"
                )));
            }
            let mut dir: Vec<f64> = g.iter().map(|v| -v).collect();
            if let Some(rig) = &self.rig {
                // At a constrained optimum g = Cλ ≠ 0, so −H⁻¹g stays O(1) while the projected
                // step → 0, and the projection below would cancel catastrophically (a decrement
                // floor far above roundoff). Removing g's range(C) part first changes only λ,
                // not the step.
                remove_range(&rig.constraint, &mut dir);
            }
            // The exact Hessian converges quadratically; when it is not positive definite the
            // PSD-projected one (always SPD with inertia or pins) is used for the rest of the solve.
            let t = std::time::Instant::now();
            self.assemble_hessian(&full, project, inertia.is_some())?;
            stats.assembly_s += t.elapsed().as_secs_f64();
            let t = std::time::Instant::now();
            if !project && self.factor().is_err() {
                project = true;
                let ta = std::time::Instant::now();
                self.assemble_hessian(&full, true, inertia.is_some())?;
                stats.assembly_s += ta.elapsed().as_secs_f64();
            }
            if project {
                self.factor_regularized()?;
            }
            self.chol
                .as_mut()
                .expect("factored above")
                .solve_in_place(&mut dir)?;
            if !project && self.active.is_some() {
                self.rotation_correction(&full, &mut dir)?;
            }
            if self.rig.is_some() {
                self.project_on_constraint(&mut dir)?;
            }
            stats.linear_solve_s += t.elapsed().as_secs_f64();
            // Roundoff floor of the gradient: the summed terms' magnitudes plus the rounding of
            // the positions themselves propagated through the Hessian (|H|·|y|). A decrement
            // below the floor's decrement Σ noiseᵢ²/Hᵢᵢ carries no information.
            let h_abs_y = self.hessian.abs_mul_vec(y);
            let noise2: f64 = g_abs
                .iter()
                .zip(&h_abs_y)
                .zip(self.hessian.diagonal())
                .map(|((a, hy), d)| {
                    (ROUNDOFF_FACTOR * f64::EPSILON * (a + hy)).powi(2) / d.max(f64::MIN_POSITIVE)
                })
                .sum();
            // Roundoff of Φ itself, for the line search below: δΦ ≈ ε Σ |gᵢ terms|·|yᵢ|.
            phi_noise = ROUNDOFF_FACTOR
                * f64::EPSILON
                * (phi_magnitude + dot_abs(&g_abs, y) + dot_abs(&h_abs_y, y));
            let slope = dot(&g, &dir); // = −λ²
            let decrement = (-slope).max(0.0).sqrt();
            stats.final_decrement = decrement;
            let first = *first_decrement.get_or_insert(decrement);
            if decrement <= self.config.newton_tol * first || decrement * decrement <= noise2 {
                stats.converged = true;
                break;
            }
            // Backtracking line search (Armijo) on Φ — unless the predicted decrease is below
            // Φ's own roundoff, where comparing Φ values is noise and the (PSD-Hessian) Newton
            // step is taken in full.
            let resolvable = -slope > phi_noise;
            let mut alpha = 1.0;
            let mut trial: Vec<f64>;
            loop {
                trial = y.iter().zip(&dir).map(|(a, d)| a + alpha * d).collect();
                let (phi_trial, mag) = self
                    .objective(&trial, inertia, &mut full)
                    .unwrap_or((f64::INFINITY, f64::INFINITY));
                if phi_trial <= phi + 1e-4 * alpha * slope || (!resolvable && phi_trial.is_finite())
                {
                    phi = phi_trial;
                    phi_magnitude = mag;
                    break;
                }
                alpha *= 0.5;
                stats.line_search_halvings += 1;
                if alpha < 1e-12 {
                    // No decrease possible at working precision: the current iterate is kept,
                    // and the step is reported unconverged (the decrement test was not met).
                    stats.converged = false;
                    return Ok(stats);
                }
            }
            *y = trial;
        }
        Ok(stats)
    }

    /// The exact Newton step with the active rotations' Hessian term −Uᵀ K U
    /// ([`TetActive::rotation_hessian`]) by Woodbury on the factored Gauss–Newton Hessian H:
    /// d ← d + Z (K⁻¹ − U Z)⁻¹ U d, Z = H⁻¹Uᵀ (3 solves per active cluster). Where the exact
    /// Hessian is not positive definite (K⁻¹ − U Z is not), the Gauss–Newton step stays.
    fn rotation_correction(&mut self, full: &[f64], dir: &mut [f64]) -> Result<()> {
        let Some((active, _)) = &self.active else {
            return Ok(());
        };
        let Some((u, ks)) = active.rotation_hessian(full)? else {
            return Ok(());
        };
        let fv = &self.pattern.dofs.free_vertices;
        let (nf, rr) = (3 * fv.len(), u.nrows());
        let u_free = Mat::<f64>::from_fn(rr, nf, |i, j| u[(i, 3 * fv[j / 3] as usize + j % 3)]);
        let chol = self.chol.as_mut().expect("factored before the step");
        let mut z = Mat::<f64>::zeros(nf, rr);
        let mut col = vec![0.0; nf];
        for i in 0..rr {
            col.iter_mut()
                .zip(u_free.row(i).iter())
                .for_each(|(c, v)| *c = *v);
            chol.solve_in_place(&mut col)?;
            z.col_mut(i).iter_mut().zip(&col).for_each(|(a, b)| *a = *b);
        }
        let mut m = -(&u_free * &z);
        for (d, k) in ks.iter().enumerate() {
            let Some(k_inv) = k.try_inverse() else {
                return Ok(());
            };
            for i in 0..3 {
                for j in 0..3 {
                    m[(3 * d + i, 3 * d + j)] += k_inv[(i, j)];
                }
            }
        }
        let m = Mat::<f64>::from_fn(rr, rr, |i, j| 0.5 * (m[(i, j)] + m[(j, i)]));
        let Ok(llt) = m.llt(faer::Side::Lower) else {
            return Ok(());
        };
        let ud = &u_free * faer::ColRef::from_slice(dir);
        let step = &z * faer::linalg::solvers::Solve::solve(&llt, ud);
        dir.iter_mut().zip(step.iter()).for_each(|(d, s)| *d += s);
        Ok(())
    }

    /// d ← d − Y (CᵀY)⁻¹ Cᵀd with Y = H⁻¹C (the current factor): the Newton step restricted to
    /// Cᵀd = 0.
    fn project_on_constraint(&mut self, dir: &mut [f64]) -> Result<()> {
        use faer::linalg::solvers::Solve;
        let (rig, chol) = (
            self.rig.as_ref().expect("called with a rig"),
            self.chol.as_mut().expect("factored"),
        );
        let c = &rig.constraint;
        let cols = c.ncols();
        let mut y = c.clone();
        chol.solve_columns_in_place(y.as_mut())?;
        let s = crate::linalg::dense::mul_seq(c.transpose(), y.as_ref());
        let ctd = Mat::<f64>::from_fn(cols, 1, |j, _| {
            c.col(j).iter().zip(dir.iter()).map(|(a, b)| a * b).sum()
        });
        let lambda = s
            .llt(faer::Side::Lower)
            .map_err(|_| {
                Error::Solver(
                    "the rig constraint is rank deficient (bones whose weights are dependent on this mesh)"
                        .into(),
                )
            })?
            .solve(&ctd);
        let corr = crate::linalg::dense::mul_seq(y.as_ref(), lambda.as_ref());
        dir.iter_mut()
            .zip(corr.col(0).iter())
            .for_each(|(d, c)| *d -= c);
        Ok(())
    }

    /// Assembles the Hessian of Φ at `full` into `self.hessian`.
    fn assemble_hessian(&mut self, full: &[f64], project: bool, dynamic: bool) -> Result<()> {
        let h = self.config.dt;
        self.element_buffer
            .resize(self.model.num_tets(), ElementMatrix::zeros());
        self.model
            .element_hessians_into(full, project, &mut self.element_buffer)?;
        self.pattern
            .gather_matrix_into(&self.element_buffer, &mut self.hessian.values);
        if dynamic {
            match &self.inertia {
                Inertia::Lumped(m) => {
                    let fv = &self.pattern.dofs.free_vertices;
                    let diag: Vec<f64> = (0..3 * fv.len())
                        .map(|i| m[fv[i / 3] as usize] / (h * h))
                        .collect();
                    self.hessian.add_diagonal(&diag);
                }
                Inertia::Consistent(mc) => self.hessian.add_scaled(1.0 / (h * h), mc),
            }
            if let Some(d) = &self.damping {
                self.hessian.add_scaled(1.0 / h, d);
            }
        }
        if let Some((_, k)) = &self.active {
            self.hessian.add_scaled(1.0, k);
        }
        if !self.springs.is_empty() {
            let diag = self
                .springs
                .diagonal(3 * self.pattern.dofs.free_vertices.len());
            self.hessian.add_diagonal(&diag);
        }
        Ok(())
    }

    /// Numeric factorization of the current Hessian (symbolic analysis on first use).
    fn factor(&mut self) -> Result<()> {
        if self.chol.is_none() {
            let fill = self.pattern.fill_ordering(3)?;
            self.chol = Some(SparseCholesky::analyse_ordered(
                self.hessian.as_faer(),
                fill.as_ref(),
            )?);
        }
        self.chol
            .as_mut()
            .expect("analysed above")
            .factor(self.hessian.as_faer())
    }

    /// Factors a projected Hessian, which is PSD but can be singular in statics (e.g. a fully
    /// compressed element); then a tiny diagonal shift relative to its largest entry is added.
    fn factor_regularized(&mut self) -> Result<()> {
        if self.factor().is_ok() {
            return Ok(());
        }
        let diag = self.hessian.diagonal();
        let scale = diag
            .iter()
            .fold(0.0f64, |a, b| a.max(b.abs()))
            .max(f64::MIN_POSITIVE);
        self.hessian.add_diagonal(&vec![1e-10 * scale; diag.len()]);
        self.factor().map_err(|e| {
            Error::Solver(format!(
                "Newton Hessian is singular even after regularization: {e}"
            ))
        })
    }

    /// Free DOF pattern (for benchmarks and diagnostics).
    pub fn pattern(&self) -> &Arc<Pattern> {
        &self.pattern
    }
}

/// v ← v − C Cᵀ v for C with orthonormal columns (the Euclidean projection onto null(Cᵀ)).
fn remove_range(c: &Mat<f64>, v: &mut [f64]) {
    let ctv = c.transpose() * faer::ColRef::from_slice(v);
    let cc = c * &ctv;
    v.iter_mut().zip(cc.iter()).for_each(|(a, b)| *a -= b);
}

/// Roundoff in the gradient is taken as this many ulps of the summed magnitudes; a decrement
/// below that level carries no information, so Newton stops there.
const ROUNDOFF_FACTOR: f64 = 64.0;

fn dot_abs(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x * y).abs()).sum()
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Sequential: a fixed order keeps results bit-identical across thread counts.
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
