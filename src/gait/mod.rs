//! Gait optimization for modal actuation: rollouts of a signal in the reduced integrator, the
//! reference's objective (forward travel of the centre of mass × alignment), and CMA-ES over
//! the sinusoids' amplitudes, periods and phases (the `cmaes` crate; rollouts of a generation
//! in parallel with rayon, each rollout on one thread).

pub mod scene;
pub mod search;

pub use search::{
    GaitSpace, GenerationRecord, Maximum, OptimizeOptions, OptimizeReport, maximize, optimize,
};

use crate::actuation::Signal;
use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::{ElementGeometry, mass};
use crate::mesh::TetMesh;
use crate::sim::active::ActiveMaps;
use crate::sim::{ReducedSim, ReducedState};
use faer::Mat;
use nalgebra::Vector3;
use std::sync::Mutex;
use std::time::Instant;

/// Sees the simulation after each step of a rollout (step number from 1).
pub type Observer<'a> = &'a mut dyn FnMut(usize, &ReducedSim) -> Result<()>;

/// What one rollout did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Rollout {
    /// Centre of mass after each step (the first entry: at rest, before the first step).
    pub com: Vec<[f64; 3]>,
    /// Travel of the centre of mass along the forward direction (m).
    pub displacement: f64,
    /// Its travel sideways (along up × forward, m).
    pub lateral: f64,
    /// min over the run of min(d·R d, u·R u), clipped at 0: 1 while the body keeps heading and
    /// up, 0 once it has turned 90° or flipped (R: the polar rotation of the volume-weighted
    /// mean deformation gradient).
    pub alignment: f64,
    /// (displacement − lateral_penalty · |lateral|) × alignment (maximized).
    pub objective: f64,
    pub unconverged_steps: usize,
    /// Contact points below the ground, summed over steps (how much the body touched it).
    pub contacts: usize,
    pub seconds: f64,
}

/// Rollouts of one actuated body: a prototype simulation at its initial state, and the
/// reduced maps to its centre of mass and mean rotation.
pub struct Walker {
    prototype: ReducedSim,
    initial: ReducedState,
    /// Simulations ready for the next rollout (one per thread that ran one).
    pool: Mutex<Vec<ReducedSim>>,
    /// c(z) = rest + C z.
    com_rows: Mat<f64>,
    com_rest: Vector3<f64>,
    /// Σ_t V_t F_t(z) as a one-cluster "active" map with no modes.
    orientation: ActiveMaps,
    pub direction: Vector3<f64>,
    pub up: Vector3<f64>,
    pub steps: usize,
    /// Cost of a metre of sideways travel in metres of forward travel (0: the reference's
    /// objective, which ignores it).
    pub lateral_penalty: f64,
}

impl Walker {
    /// `sim` must be actuated and at its initial state; `direction` (forward) and `up` need not
    /// be unit length.
    pub fn new(
        mesh: &TetMesh,
        density: &[f64],
        mut sim: ReducedSim,
        direction: [f64; 3],
        up: [f64; 3],
        steps: usize,
    ) -> Result<Self> {
        if sim.activation().is_empty() {
            return Err(Error::param("gait", "the simulation is not actuated"));
        }
        if steps == 0 {
            return Err(Error::param("gait.steps", "must be ≥ 1"));
        }
        let unit = |v: [f64; 3], name: &str| {
            let v = Vector3::from(v);
            let n = v.norm();
            if n.is_finite() && n > 0.0 {
                Ok(v / n)
            } else {
                Err(Error::param(name, "must be finite and non-zero"))
            }
        };
        let (direction, up) = (unit(direction, "gait.direction")?, unit(up, "gait.up")?);
        sim.set_parallel(false);
        let basis = sim.basis().clone();
        let (n, k) = (mesh.num_vertices(), basis.dim());
        let geom = ElementGeometry::new(mesh)?;
        let masses = mass::lumped_vertex_masses(mesh, &geom, density);
        let total: f64 = masses.iter().sum();
        let mut com_rows = Mat::<f64>::zeros(3, k);
        let mut com_rest = Vector3::zeros();
        let mut rows = vec![0.0; 3 * k];
        for v in 0..n {
            let s = masses[v] / total;
            basis.vertex_rows(v, &mut rows);
            for d in 0..3 {
                com_rest[d] += s * mesh.vertices[v][d];
                let mut dst = com_rows.row_mut(d);
                for j in 0..k {
                    dst[j] += s * rows[d * k + j];
                }
            }
        }
        let one = Clusters {
            of_tet: vec![0; mesh.num_tets()],
            count: 1,
        };
        let orientation = ActiveMaps::new(
            mesh,
            &geom,
            basis.as_ref(),
            &Mat::zeros(3 * n, 0),
            &geom.volume,
            &one,
            k,
            &|a: &[f64], b: &mut [f64]| b.copy_from_slice(a),
        )?;
        Ok(Walker {
            initial: sim.state(),
            prototype: sim,
            pool: Mutex::new(Vec::new()),
            com_rows,
            com_rest,
            orientation,
            direction,
            up,
            steps,
            lateral_penalty: 0.0,
        })
    }

    fn com(&self, z: &[f64]) -> [f64; 3] {
        let mut c = [0.0; 3];
        for (d, cd) in c.iter_mut().enumerate() {
            *cd = self.com_rest[d]
                + self
                    .com_rows
                    .row(d)
                    .iter()
                    .zip(z)
                    .map(|(a, b)| a * b)
                    .sum::<f64>();
        }
        c
    }

    /// Runs `signal` from the initial state for `self.steps` steps. `observe` sees the
    /// simulation after every step (for frames; `None` to skip).
    pub fn rollout_observed(
        &self,
        signal: &Signal,
        mut observe: Option<Observer<'_>>,
    ) -> Result<Rollout> {
        let t0 = Instant::now();
        let taken = self.pool.lock().expect("pool lock").pop();
        let mut sim = match taken {
            Some(s) => s,
            None => self.prototype.clone(),
        };
        sim.set_state(&self.initial)?;
        sim.set_signal(signal.clone())?;
        let mut orientation = self.orientation.clone();
        let mut com = Vec::with_capacity(self.steps + 1);
        com.push(self.com(sim.coordinates()));
        let mut alignment = 1.0f64;
        let (mut unconverged, mut contacts) = (0, 0);
        let result = (|| -> Result<()> {
            for step in 1..=self.steps {
                let stats = sim.step()?;
                unconverged += usize::from(!stats.converged);
                contacts += stats.contacts;
                let z = sim.coordinates();
                com.push(self.com(z));
                orientation.fit_rotations(z)?;
                let rot = orientation.rotations()[0];
                let a = self
                    .direction
                    .dot(&(rot * self.direction))
                    .min(self.up.dot(&(rot * self.up)));
                alignment = alignment.min(a);
                if let Some(obs) = observe.as_deref_mut() {
                    obs(step, &sim)?;
                }
            }
            Ok(())
        })();
        self.pool.lock().expect("pool lock").push(sim);
        result?;
        let alignment = alignment.max(0.0);
        let (first, last) = (com[0], com[com.len() - 1]);
        let along =
            |axis: &Vector3<f64>| (0..3).map(|d| (last[d] - first[d]) * axis[d]).sum::<f64>();
        let displacement = along(&self.direction);
        let lateral = along(&self.up.cross(&self.direction));
        Ok(Rollout {
            com,
            displacement,
            lateral,
            alignment,
            objective: (displacement - self.lateral_penalty * lateral.abs()) * alignment,
            unconverged_steps: unconverged,
            contacts,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    pub fn rollout(&self, signal: &Signal) -> Result<Rollout> {
        self.rollout_observed(signal, None)
    }

    pub fn num_modes(&self) -> usize {
        self.prototype.activation().len()
    }

    /// The body's length along the forward direction (for "body lengths travelled").
    pub fn length_along(mesh: &TetMesh, direction: [f64; 3]) -> f64 {
        let d = Vector3::from(direction).normalize();
        let proj = mesh.vertices.iter().map(|v| Vector3::from(*v).dot(&d));
        let (lo, hi) = proj.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p), hi.max(p))
        });
        hi - lo
    }
}
