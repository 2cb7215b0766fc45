//! `romflex.Sim`: a body, its subspace and clusters, and one of the two integrators, stepped
//! from Python with the rig pose of each frame (fast_cody's `fast_cd_sim.step(p, state)`, with
//! the state kept inside and readable/settable as a dict of numpy arrays).

use crate::BodyArgs;
use crate::convert::{
    err, floats1, floats2, points_to_numpy, rig_pose, rig_transforms, value_error,
};
use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use romflex::rig::{Animation, Track};
use romflex::sim::{FullSpaceSim, FullState, ReducedSim, ReducedState, SimConfig, StepInput};
use romflex::subspace::ModeKind;
use romflex::subspace::cache::CacheFormat;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

enum Engine {
    Reduced(Box<ReducedSim>),
    Full(Box<FullSpaceSim>),
}

/// A simulation stepped frame by frame. `kind` picks the subspace ("skinning", "displacement",
/// "neural" with a trained `model`) of the reduced integrator, or "full" for the full-space
/// reference. With `rig_weights` (n × b) the motion is complementary dynamics on a rig whose
/// bones start at `p0` (b × 3 × 4, relative to rest; identity when None) and are driven by the
/// `p` given to each `step`.
#[pyclass(module = "romflex._native")]
pub struct Sim {
    engine: Engine,
    bones: usize,
    num_vertices: usize,
    precompute_s: f64,
    kind: String,
    /// Seconds the last step took inside Rust (GIL released), to measure the binding's own cost.
    last_step_s: f64,
}

/// Bones held at `p0` (b × 3 × 4 transforms) from t = 0: a live rig's starting pose.
fn held_pose(p0: Option<&Bound<'_, PyAny>>, bones: usize) -> PyResult<Option<Animation>> {
    let Some(p0) = p0 else {
        return Ok(None);
    };
    let tracks = rig_transforms(p0, "p0", bones)?
        .into_iter()
        .map(|t| Track {
            times: vec![0.0],
            poses: vec![t],
            pivot: [0.0; 3],
        })
        .collect();
    Animation::new(tracks, false).map(Some).map_err(err)
}

#[pymethods]
impl Sim {
    #[new]
    #[pyo3(signature = (V, T, *, youngs=None, poisson=None, density=None, pinned=None,
        rig_weights=None, p0=None, leak_time=None, kind="skinning", modes=16, clusters=100,
        dt=0.01, gravity=(0.0, 0.0, 0.0), max_iters=30, tol=1e-8, seed=0, cache_dir=None,
        model=None))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        V: &Bound<'_, PyAny>,
        T: &Bound<'_, PyAny>,
        youngs: Option<&Bound<'_, PyAny>>,
        poisson: Option<&Bound<'_, PyAny>>,
        density: Option<&Bound<'_, PyAny>>,
        pinned: Option<&Bound<'_, PyAny>>,
        rig_weights: Option<&Bound<'_, PyAny>>,
        p0: Option<&Bound<'_, PyAny>>,
        leak_time: Option<f64>,
        kind: &str,
        modes: usize,
        clusters: usize,
        dt: f64,
        gravity: (f64, f64, f64),
        max_iters: usize,
        tol: f64,
        seed: u64,
        cache_dir: Option<PathBuf>,
        model: Option<PathBuf>,
    ) -> PyResult<Self> {
        let t0 = Instant::now();
        // fast_cody's defaults: μ = 1e4 in its ½μ‖F − R‖² ARAP is E = 1e4 here (ν = 0), ρ = 1e3.
        let e = pyo3::types::PyFloat::new(py, 1e4).into_any();
        let nu = pyo3::types::PyFloat::new(py, 0.0).into_any();
        let rho = pyo3::types::PyFloat::new(py, 1e3).into_any();
        let args = BodyArgs {
            v: V,
            t: T,
            youngs: youngs.unwrap_or(&e),
            poisson: poisson.unwrap_or(&nu),
            density: density.unwrap_or(&rho),
            pinned,
            rig_weights,
            leak_time,
        };
        let bones = match rig_weights {
            Some(w) => floats2(w, "rig_weights", None)?.1,
            None if p0.is_some() => return Err(value_error("p0 needs rig_weights")),
            None => 0,
        };
        let body = args.build(held_pose(p0, bones)?)?;
        let config = SimConfig {
            dt,
            gravity: [gravity.0, gravity.1, gravity.2],
            newton_tol: tol,
            max_newton_iters: max_iters,
            ..Default::default()
        };
        let num_vertices = body.mesh.num_vertices();
        let engine = py
            .detach(|| -> romflex::Result<Engine> {
                let mode_kind = match kind {
                    "full" => {
                        return Ok(Engine::Full(Box::new(body.full_space_sim(config)?)));
                    }
                    "skinning" => Some(ModeKind::Skinning),
                    "displacement" => Some(ModeKind::Displacement),
                    "neural" => None,
                    other => {
                        return Err(romflex::Error::param(
                            "kind",
                            format!(
                                "{other:?} is not one of \"skinning\", \"displacement\", \
                                 \"neural\", \"full\""
                            ),
                        ));
                    }
                };
                let sub = match mode_kind {
                    Some(mk) => body.eigenmodes(
                        mk,
                        modes,
                        config.mass,
                        cache_dir.as_deref().map(|d| (d, CacheFormat::Native)),
                    )?,
                    None => {
                        let path = model.as_deref().ok_or_else(|| {
                            romflex::Error::param("model", "kind=\"neural\" needs a model file")
                        })?;
                        let field = romflex_training_field(path)?;
                        let pins = body.pinned.iter().any(|&p| p).then_some(&body.pinned[..]);
                        let basis = romflex::neural::neural_basis(
                            &field,
                            &body.mesh.vertices,
                            &body.dof_mass()?,
                            pins,
                        )?;
                        body.subspace_from(Arc::new(basis))
                    }
                };
                let cl = body.clusters(&sub, clusters, seed)?;
                Ok(Engine::Reduced(Box::new(body.reduced_sim(
                    sub.basis.clone(),
                    &cl,
                    config,
                )?)))
            })
            .map_err(err)?;
        Ok(Sim {
            engine,
            bones,
            num_vertices,
            precompute_s: t0.elapsed().as_secs_f64(),
            kind: kind.to_string(),
            last_step_s: 0.0,
        })
    }

    /// One implicit Euler step. `p`: the rig pose at the end of the step ((b, 3, 4) transforms
    /// relative to rest, or fast_cody's flat 12b layout); None keeps the rig where it is.
    /// `forces`: n × 3 newtons acting during this step. Returns (iterations, converged).
    #[pyo3(signature = (p=None, forces=None))]
    fn step(
        &mut self,
        py: Python<'_>,
        p: Option<&Bound<'_, PyAny>>,
        forces: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<(usize, bool)> {
        let pose = match p {
            Some(_) if self.bones == 0 => {
                return Err(value_error("p: this simulation has no rig"));
            }
            Some(p) => Some(rig_pose(p, "p", self.bones)?),
            None => None,
        };
        let f = match forces {
            Some(f) => {
                let (rows, _, v) = floats2(f, "forces", Some(3))?;
                if rows != self.num_vertices {
                    return Err(value_error(format!(
                        "forces must have one row per vertex ({}), got {rows}",
                        self.num_vertices
                    )));
                }
                Some(v)
            }
            None => None,
        };
        let input = StepInput {
            rig: pose.as_deref(),
            forces: f.as_deref(),
        };
        let engine = &mut self.engine;
        let (result, seconds) = py.detach(|| {
            let t = Instant::now();
            let r = match engine {
                Engine::Reduced(s) => s.step_with(input).map(|st| (st.iterations, st.converged)),
                Engine::Full(s) => s.step_with(input).map(|st| (st.newton_iters, st.converged)),
            };
            (r, t.elapsed().as_secs_f64())
        });
        self.last_step_s = seconds;
        result.map_err(err)
    }

    /// Seconds the last `step` spent in Rust: what a Python caller measures beyond it is the
    /// binding's own cost (argument checks, the GIL hand-off).
    #[getter]
    fn last_step_s(&self) -> f64 {
        self.last_step_s
    }

    /// Positions (n × 3), rig motion included.
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        let x = match &self.engine {
            Engine::Reduced(s) => s.positions(),
            Engine::Full(s) => s.x.clone(),
        };
        points_to_numpy(py, x)
    }

    /// Velocities (n × 3).
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        let v = match &self.engine {
            Engine::Reduced(s) => s.velocities(),
            Engine::Full(s) => s.v.clone(),
        };
        points_to_numpy(py, v)
    }

    /// The secondary (complementary) motion alone, n × 3: positions − rest − J p.
    fn secondary_displacement<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        let u = match &self.engine {
            Engine::Reduced(s) => s.secondary_displacement(),
            Engine::Full(s) => s.secondary_displacement(),
        };
        points_to_numpy(py, u)
    }

    /// Reduced coordinates z (u = B z) of the reduced integrator; None for "full".
    #[getter]
    fn z<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        match &self.engine {
            Engine::Reduced(s) => Some(s.coordinates().to_vec().into_pyarray(py)),
            Engine::Full(_) => None,
        }
    }

    /// Sets the reduced coordinates and velocities (z, ż), keeping time and rig.
    fn set_coordinates(&mut self, z: &Bound<'_, PyAny>, zdot: &Bound<'_, PyAny>) -> PyResult<()> {
        match &mut self.engine {
            Engine::Reduced(s) => {
                let k = s.dim();
                let (z, zd) = (floats1(z, "z", Some(k))?, floats1(zdot, "zdot", Some(k))?);
                s.set_coordinates(&z, &zd).map_err(err)
            }
            Engine::Full(_) => Err(value_error("z: the full-space simulation has no subspace")),
        }
    }

    #[getter]
    fn time(&self) -> f64 {
        match &self.engine {
            Engine::Reduced(s) => s.time,
            Engine::Full(s) => s.time,
        }
    }

    /// Reduced dimension (0 for "full").
    #[getter]
    fn dim(&self) -> usize {
        match &self.engine {
            Engine::Reduced(s) => s.dim(),
            Engine::Full(_) => 0,
        }
    }

    #[getter]
    fn num_clusters(&self) -> usize {
        match &self.engine {
            Engine::Reduced(s) => s.num_clusters(),
            Engine::Full(_) => 0,
        }
    }

    /// Seconds the constructor took (eigenmodes, clusters, reduced matrices).
    #[getter]
    fn precompute_s(&self) -> f64 {
        self.precompute_s
    }

    #[getter]
    fn kind(&self) -> String {
        self.kind.clone()
    }

    /// Everything the next step depends on, as a dict of numpy arrays and numbers (picklable);
    /// setting it continues the run bit for bit.
    #[getter]
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        match &self.engine {
            Engine::Reduced(s) => {
                let st = s.state();
                d.set_item("kind", "reduced")?;
                d.set_item("time", st.time)?;
                d.set_item("modal", st.modal.into_pyarray(py))?;
                d.set_item("modal_velocity", st.modal_velocity.into_pyarray(py))?;
                let rot: Vec<f64> = st.rotations.iter().flatten().copied().collect();
                d.set_item("rotations", rot.into_pyarray(py))?;
                if let Some((p, pd)) = st.rig {
                    d.set_item("rig", p.into_pyarray(py))?;
                    d.set_item("rig_velocity", pd.into_pyarray(py))?;
                }
                if !st.active_rotations.is_empty() {
                    let act: Vec<f64> = st.active_rotations.iter().flatten().copied().collect();
                    d.set_item("active_rotations", act.into_pyarray(py))?;
                }
                if !st.rotation_gradients.is_empty() {
                    let g: Vec<f64> = st.rotation_gradients.iter().flatten().copied().collect();
                    d.set_item("rotation_gradients", g.into_pyarray(py))?;
                }
            }
            Engine::Full(s) => {
                let st = s.state();
                d.set_item("kind", "full")?;
                d.set_item("time", st.time)?;
                d.set_item("positions", st.positions.into_pyarray(py))?;
                d.set_item("velocities", st.velocities.into_pyarray(py))?;
                if let Some(p) = st.rig {
                    d.set_item("rig", p.into_pyarray(py))?;
                }
            }
        }
        Ok(d)
    }

    #[setter]
    fn set_state(&mut self, state: &Bound<'_, PyDict>) -> PyResult<()> {
        let item = |key: &str| -> PyResult<Bound<'_, PyAny>> {
            state
                .get_item(key)?
                .ok_or_else(|| value_error(format!("state has no {key:?}")))
        };
        let vector = |key: &str| -> PyResult<Vec<f64>> {
            floats1(&item(key)?, &format!("state[{key:?}]"), None)
        };
        let optional = |key: &str| -> PyResult<Option<Vec<f64>>> {
            match state.get_item(key)? {
                Some(v) if !v.is_none() => Ok(Some(floats1(&v, &format!("state[{key:?}]"), None)?)),
                _ => Ok(None),
            }
        };
        let kind: String = item("kind")?.extract()?;
        let time: f64 = item("time")?.extract()?;
        match (&mut self.engine, kind.as_str()) {
            (Engine::Reduced(s), "reduced") => {
                let rot = vector("rotations")?;
                if rot.len() % 9 != 0 {
                    return Err(value_error(
                        "state[\"rotations\"] must hold 9 numbers per cluster",
                    ));
                }
                let active = optional("active_rotations")?.unwrap_or_default();
                if active.len() % 9 != 0 {
                    return Err(value_error(
                        "state[\"active_rotations\"] must hold 9 numbers per active cluster",
                    ));
                }
                let gradients = optional("rotation_gradients")?.unwrap_or_default();
                if gradients.len() % 9 != 0 {
                    return Err(value_error(
                        "state[\"rotation_gradients\"] must hold 9 numbers per cluster",
                    ));
                }
                let rig = match (optional("rig")?, optional("rig_velocity")?) {
                    (Some(p), Some(pd)) => Some((p, pd)),
                    (None, None) => None,
                    _ => return Err(value_error("state needs both \"rig\" and \"rig_velocity\"")),
                };
                s.set_state(&ReducedState {
                    time,
                    modal: vector("modal")?,
                    modal_velocity: vector("modal_velocity")?,
                    rotations: rot
                        .chunks_exact(9)
                        .map(|c| std::array::from_fn(|i| c[i]))
                        .collect(),
                    rig,
                    active_rotations: active
                        .chunks_exact(9)
                        .map(|c| std::array::from_fn(|i| c[i]))
                        .collect(),
                    rotation_gradients: gradients
                        .chunks_exact(9)
                        .map(|c| std::array::from_fn(|i| c[i]))
                        .collect(),
                })
                .map_err(err)
            }
            (Engine::Full(s), "full") => s
                .set_state(&FullState {
                    time,
                    positions: vector("positions")?,
                    velocities: vector("velocities")?,
                    rig: optional("rig")?,
                })
                .map_err(err),
            (_, other) => Err(value_error(format!(
                "state[\"kind\"] = {other:?} does not match this {} simulation",
                self.kind
            ))),
        }
    }

    /// Back to the state before the first step.
    fn reset(&mut self) -> PyResult<()> {
        match &mut self.engine {
            Engine::Reduced(s) => s.reset(),
            Engine::Full(s) => s.reset(),
        }
        .map_err(err)
    }

    fn __repr__(&self) -> String {
        format!(
            "romflex.Sim(kind={:?}, vertices={}, dim={}, clusters={}, bones={}, t={})",
            self.kind,
            self.num_vertices,
            self.dim(),
            self.num_clusters(),
            self.bones,
            self.time()
        )
    }
}

/// A trained neural field's weights (no burn needed to evaluate them).
fn romflex_training_field(
    path: &std::path::Path,
) -> romflex::Result<romflex::neural::FieldWeights> {
    Ok(romflex::neural::FieldWeights::load(path)?)
}
