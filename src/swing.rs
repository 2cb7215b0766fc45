//! `romflex swing SCENE`: the physics a heterogeneous pendulum shows, for mixed FEM against
//! standard reduced FEM (and, optionally, full space) on the same scene. Per run: the swing's
//! amplitude per half-swing (the angle of the pin-to-centre-of-mass line from the direction of
//! gravity, at its peaks), the peak angular momentum |L| about the pin, the change of kinetic +
//! gravitational energy, the stiff part's best-fit (Kabsch) rotation from rest, and time per step.
//! Locking shows as amplitudes that decay and a stiff part that barely turns.

use crate::bench::space_time_difference;
use crate::body::Body;
use crate::error::{Error, Result};
use crate::linalg::small::polar_rotation;
use crate::run::{Simulator, build_simulator};
use crate::scene::{Integrator, Scene, SolveKind, prepare};
use faer::Mat;
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;
use std::time::Instant;

/// Steps on either side over which a peak of the swing angle must be the largest.
const PEAK_WINDOW: usize = 10;

/// Newton iterations allowed to the full-space run, whatever the scene caps the reduced ones
/// at (2–3 in mixed-FEM scenes): it is the ground truth, so its steps must converge.
const FULL_SPACE_ITERS: usize = 50;

#[derive(Debug, Clone, Serialize)]
pub struct SwingRun {
    pub integrator: Integrator,
    pub dim: usize,
    pub cubature_points: usize,
    pub precompute_s: f64,
    pub ms_per_step: f64,
    pub unconverged_steps: usize,
    /// The release angle, then the swing angle's peaks (degrees).
    pub amplitudes_deg: Vec<f64>,
    pub peak_angular_momentum: f64,
    /// (KE + gravitational PE) at the end minus at the start, over the start's PE drop scale
    /// m g ℓ (ℓ the pin-to-centre-of-mass distance at rest).
    pub energy_change: f64,
    /// Largest best-fit rotation of the stiff part from rest (degrees).
    pub stiff_rotation_deg: f64,
    /// Against the full-space run when one was made (secondary = whole motion here).
    pub trajectory_error: Option<f64>,
    pub angle_deg: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SwingReport {
    pub vertices: usize,
    pub tets: usize,
    pub steps: usize,
    pub dt: f64,
    pub stiff_vertices: usize,
    pub runs: Vec<SwingRun>,
}

/// What every run is measured with: lumped masses, the pin, gravity, the stiff part.
struct Meter {
    mass: Vec<f64>,
    pin: Vector3<f64>,
    down: Vector3<f64>,
    g: f64,
    stiff: Vec<usize>,
    rest: Vec<Vector3<f64>>,
}

fn vec3(x: &[f64], v: usize) -> Vector3<f64> {
    Vector3::new(x[3 * v], x[3 * v + 1], x[3 * v + 2])
}

impl Meter {
    fn new(body: &Body, dof_mass: &[f64], gravity: [f64; 3]) -> Result<Self> {
        let n = body.mesh.num_vertices();
        let pinned: Vec<usize> = (0..n).filter(|&v| body.pinned[v]).collect();
        if pinned.is_empty() {
            return Err(Error::param("pin", "a swing needs a pinned pivot"));
        }
        let g = Vector3::from(gravity);
        if g.norm() == 0.0 {
            return Err(Error::param("solve.gravity", "a swing needs gravity"));
        }
        let rest: Vec<Vector3<f64>> = body.mesh.vertices.iter().map(|&p| p.into()).collect();
        let pin = pinned.iter().map(|&v| rest[v]).sum::<Vector3<f64>>() / pinned.len() as f64;
        let youngs = body.materials.youngs();
        let e_max = youngs.iter().copied().fold(0.0, f64::max);
        let e_min = youngs.iter().copied().fold(f64::INFINITY, f64::min);
        let mut in_stiff = vec![false; n];
        if e_max > e_min {
            for (t, tet) in body.mesh.tets.iter().enumerate() {
                if youngs[t] == e_max {
                    tet.iter().for_each(|&v| in_stiff[v as usize] = true);
                }
            }
        }
        Ok(Meter {
            mass: (0..n).map(|v| dof_mass[3 * v]).collect(),
            pin,
            down: g.normalize(),
            g: g.norm(),
            stiff: (0..n).filter(|&v| in_stiff[v]).collect(),
            rest,
        })
    }

    fn com(&self, x: &[f64]) -> Vector3<f64> {
        let m: f64 = self.mass.iter().sum();
        self.mass
            .iter()
            .enumerate()
            .map(|(v, &mv)| vec3(x, v) * mv)
            .sum::<Vector3<f64>>()
            / m
    }

    /// Degrees between the pin-to-COM line and gravity.
    fn angle(&self, x: &[f64]) -> f64 {
        let d = self.com(x) - self.pin;
        (d.normalize().dot(&self.down))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    fn angular_momentum(&self, x: &[f64], v: &[f64]) -> f64 {
        let l: Vector3<f64> = (0..self.mass.len())
            .map(|i| (vec3(x, i) - self.pin).cross(&vec3(v, i)) * self.mass[i])
            .sum();
        l.norm()
    }

    /// KE + PE with PE = −m g·(x − pin) along gravity.
    fn energy(&self, x: &[f64], v: &[f64]) -> f64 {
        (0..self.mass.len())
            .map(|i| {
                let m = self.mass[i];
                0.5 * m * vec3(v, i).norm_squared()
                    - m * self.g * (vec3(x, i) - self.pin).dot(&self.down)
            })
            .sum()
    }

    /// The stiff part's best-fit rotation from rest (degrees; 0 without a stiff part).
    fn stiff_rotation(&self, x: &[f64]) -> f64 {
        if self.stiff.len() < 3 {
            return 0.0;
        }
        let w: f64 = self.stiff.iter().map(|&v| self.mass[v]).sum();
        let c0 = self
            .stiff
            .iter()
            .map(|&v| self.rest[v] * self.mass[v])
            .sum::<Vector3<f64>>()
            / w;
        let c = self
            .stiff
            .iter()
            .map(|&v| vec3(x, v) * self.mass[v])
            .sum::<Vector3<f64>>()
            / w;
        let mut h = Matrix3::zeros();
        for &v in &self.stiff {
            h += (vec3(x, v) - c) * (self.rest[v] - c0).transpose() * self.mass[v];
        }
        polar_rotation(&h).map_or(0.0, |r| {
            ((r.trace() - 1.0) / 2.0)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        })
    }
}

/// The release angle and every peak of `angle` (a local maximum over ±[`PEAK_WINDOW`] steps).
fn amplitudes(angle: &[f64]) -> Vec<f64> {
    let mut out = vec![angle[0]];
    for i in 1..angle.len() {
        let lo = i.saturating_sub(PEAK_WINDOW);
        let hi = (i + PEAK_WINDOW + 1).min(angle.len());
        if i + PEAK_WINDOW < angle.len()
            && angle[lo..hi].iter().all(|&a| a <= angle[i])
            && angle[i] > angle[i - 1]
        {
            out.push(angle[i]);
        }
    }
    out
}

/// Runs `scene` with each of `integrators` (its own `[solve]` otherwise; full space with at
/// least [`FULL_SPACE_ITERS`] Newton iterations), `steps` steps each.
pub fn swing(scene: &Scene, integrators: &[Integrator], steps: usize) -> Result<SwingReport> {
    let body = prepare(scene)?;
    let dof_mass = body.dof_mass()?;
    let meter = Meter::new(&body, &dof_mass, scene.spec.solve.gravity)?;
    let dt = scene.spec.solve.dt;
    let n3 = 3 * body.mesh.num_vertices();
    let mut runs = Vec::new();
    let mut full_frames: Option<Mat<f64>> = None;
    let mut frames_of = Vec::new();
    for &integrator in integrators {
        let mut sc = scene.clone();
        sc.spec.solve.integrator = integrator;
        if integrator == Integrator::Full {
            sc.spec.solve.max_iters = sc.spec.solve.max_iters.max(FULL_SPACE_ITERS);
        }
        sc.spec.validate()?;
        let t0 = Instant::now();
        let (mut sim, sub) = build_simulator(&sc, &body)?;
        let precompute_s = t0.elapsed().as_secs_f64();
        let x0 = sim.positions().into_owned();
        let (l0, e0) = (
            meter.com(&x0) - meter.pin,
            meter.energy(&x0, &sim.velocities()),
        );
        let drop_scale: f64 = meter.mass.iter().sum::<f64>() * meter.g * l0.norm();
        let mut frames = Mat::<f64>::zeros(n3, steps);
        let (mut angle, mut times) = (vec![meter.angle(&x0)], Vec::with_capacity(steps));
        let (mut peak_l, mut stiff, mut unconverged) = (0.0f64, 0.0f64, 0);
        let mut energy = e0;
        for s in 0..steps {
            let t = Instant::now();
            unconverged += usize::from(!sim.step(SolveKind::Dynamic)?.converged);
            times.push(t.elapsed().as_secs_f64());
            let (x, v) = (sim.positions().into_owned(), sim.velocities().into_owned());
            angle.push(meter.angle(&x));
            peak_l = peak_l.max(meter.angular_momentum(&x, &v));
            stiff = stiff.max(meter.stiff_rotation(&x));
            energy = meter.energy(&x, &v);
            let u = sim.displacement();
            for i in 0..n3 {
                frames[(i, s)] = u[i];
            }
        }
        times.sort_by(f64::total_cmp);
        if integrator == Integrator::Full {
            full_frames = Some(frames.clone());
        }
        let (dim, points) = match (&sim, &sub) {
            (Simulator::Full(_), _) => (0, 0),
            (_, Some(r)) => (r.dim, r.clusters),
            _ => (0, 0),
        };
        frames_of.push(frames);
        runs.push(SwingRun {
            integrator,
            dim,
            cubature_points: points,
            precompute_s,
            ms_per_step: 1e3 * times[times.len() / 2],
            unconverged_steps: unconverged,
            amplitudes_deg: amplitudes(&angle),
            peak_angular_momentum: peak_l,
            energy_change: (energy - e0) / drop_scale,
            stiff_rotation_deg: stiff,
            trajectory_error: None,
            angle_deg: angle,
        });
    }
    if let Some(full) = &full_frames {
        for (run, frames) in runs.iter_mut().zip(&frames_of) {
            run.trajectory_error = Some(space_time_difference(frames, full, full, &dof_mass));
        }
    }
    Ok(SwingReport {
        vertices: body.mesh.num_vertices(),
        tets: body.mesh.num_tets(),
        steps,
        dt,
        stiff_vertices: meter.stiff.len(),
        runs,
    })
}
