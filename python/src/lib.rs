//! `romflex._native`: the Python face of romflex's builder API (`romflex::body`). numpy in,
//! numpy out; every argument is checked here and a bad one raises `ValueError` naming it; long
//! work (eigensolves, precomputes, steps) runs with the GIL released.
//!
//! Conventions follow fast_cody where a fast_cody user would look for them: vertices `V`
//! (n × 3), tets `T` (m × 4), skinning weights `W` (n × b), rig transforms per bone (b × 3 × 4)
//! relative to the rest pose, or fast_cody's flat 12b layout, and `lbs_jacobian` in its layout.

mod convert;
mod sim;

use convert::{err, floats2, indices1, indices2, per_tet, vertices};
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::prelude::*;
use romflex::body::{Body, BodyBuilder, Leak};
use romflex::fem::{Material, MaterialField};
use romflex::sim::MassKind;
use romflex::subspace::{ModeKind, Modes, cache::CacheFormat};
use std::path::PathBuf;

/// (vectors, eigenvalues) of the mode functions, as numpy arrays.
type ModePair<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);
/// (V, T) of a mesh, as numpy arrays.
type MeshArrays<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<i64>>);

/// Reads a tet mesh file (Gmsh .msh 2.2/4.1, MEDIT .mesh, TetGen .node/.ele, VTU) as it is
/// stored: (V float64 n × 3, T int64 m × 4), no vertex renumbered.
#[pyfunction]
fn read_mesh<'py>(py: Python<'py>, path: PathBuf) -> PyResult<MeshArrays<'py>> {
    let loaded = py
        .detach(|| romflex::mesh::io::read_mesh(&path))
        .map_err(err)?;
    let m = loaded.mesh;
    let v = numpy::ndarray::Array2::from_shape_fn((m.vertices.len(), 3), |(i, d)| m.vertices[i][d]);
    let t = numpy::ndarray::Array2::from_shape_fn((m.tets.len(), 4), |(i, c)| m.tets[i][c] as i64);
    Ok((v.into_pyarray(py), t.into_pyarray(py)))
}

/// Material and mesh arguments shared by every function that builds a body.
pub(crate) struct BodyArgs<'a, 'py> {
    pub v: &'a Bound<'py, PyAny>,
    pub t: &'a Bound<'py, PyAny>,
    pub youngs: &'a Bound<'py, PyAny>,
    pub poisson: &'a Bound<'py, PyAny>,
    pub density: &'a Bound<'py, PyAny>,
    pub pinned: Option<&'a Bound<'py, PyAny>>,
    pub rig_weights: Option<&'a Bound<'py, PyAny>>,
    pub leak_time: Option<f64>,
}

impl BodyArgs<'_, '_> {
    /// The body the arguments describe (the same builder Rust callers and scenes use), its rig
    /// at rest until driven.
    pub fn build(&self, initial_pose: Option<romflex::rig::Animation>) -> PyResult<Body> {
        let builder = self.builder()?;
        let builder = match self.rig_weights {
            Some(w) => {
                let n = builder.mesh().num_vertices();
                let (rows, cols, data) = floats2(w, "rig_weights", None)?;
                if rows != n {
                    return Err(convert::value_error(format!(
                        "rig_weights must have one row per vertex ({n}), got {rows}"
                    )));
                }
                let weights = faer::Mat::from_fn(rows, cols, |i, j| data[i * cols + j]);
                let leak = match self.leak_time {
                    Some(t) => Leak::DiffusionTime(t),
                    None => Leak::Off,
                };
                builder.rig(weights, initial_pose, leak).map_err(err)?
            }
            None => {
                if self.leak_time.is_some() {
                    return Err(convert::value_error(
                        "leak_time applies to a rig: give rig_weights too",
                    ));
                }
                builder
            }
        };
        builder.build().map_err(err)
    }

    fn builder(&self) -> PyResult<BodyBuilder> {
        let v = vertices(self.v, "V")?;
        let n = v.len();
        let t = indices2(self.t, "T", n)?;
        let nt = t.len();
        let youngs = per_tet(self.youngs, "youngs", nt)?;
        let poisson = per_tet(self.poisson, "poisson", nt)?;
        let density = per_tet(self.density, "density", nt)?;
        let materials = MaterialField {
            materials: (0..nt)
                .map(|i| Material {
                    youngs: youngs[i],
                    poisson: poisson[i],
                    density: density[i],
                })
                .collect(),
        };
        let mut b = Body::builder(v, t)
            .map_err(err)?
            .materials(materials)
            .map_err(err)?;
        if let Some(p) = self.pinned {
            b = b.pin(&indices1(p, "pinned", n)?).map_err(err)?;
        }
        Ok(b)
    }
}

fn mass_kind(mass: &str) -> PyResult<MassKind> {
    match mass {
        "lumped" => Ok(MassKind::Lumped),
        "consistent" => Ok(MassKind::Consistent),
        _ => Err(convert::value_error(format!(
            "mass must be \"lumped\" or \"consistent\", got {mass:?}"
        ))),
    }
}

/// Eigenpairs of `kind` for the body the arguments describe, with the GIL released.
fn eigenpairs(
    py: Python<'_>,
    args: &BodyArgs,
    kind: ModeKind,
    m: usize,
    mass: &str,
    cache_dir: Option<PathBuf>,
) -> PyResult<(Body, Modes)> {
    let mass = mass_kind(mass)?;
    let body = args.build(None)?;
    let modes = py
        .detach(|| {
            body.modes(
                kind,
                m,
                mass,
                cache_dir.as_deref().map(|d| (d, CacheFormat::Native)),
            )
        })
        .map_err(err)?
        .0;
    Ok((body, modes))
}

/// Skinning eigenmodes H_w W = M_w W Λ (H_w the sum of the linear-elastic stiffness's diagonal
/// blocks, M_w the lumped mass): returns (W float64 n × m, eigenvalues float64 m). With
/// `rig_weights` the modes are orthogonal to the rig (complementary dynamics; `leak_time` gives
/// the momentum-leak D, None for D = I). For uniform material, H_w = (4μ + λ) L with L the
/// cotangent Laplacian ∫∇φ·∇φ, so with youngs = 0.5, poisson = 0, density = 1 the operator is
/// fast_cody's `laplacian_eigenmodes` one (L, igl's barycentric mass).
#[pyfunction]
#[pyo3(signature = (V, T, m, *, youngs=None, poisson=None, density=None, pinned=None, rig_weights=None, leak_time=None, mass="lumped", cache_dir=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn skinning_eigenmodes<'py>(
    py: Python<'py>,
    V: &Bound<'py, PyAny>,
    T: &Bound<'py, PyAny>,
    m: usize,
    youngs: Option<&Bound<'py, PyAny>>,
    poisson: Option<&Bound<'py, PyAny>>,
    density: Option<&Bound<'py, PyAny>>,
    pinned: Option<&Bound<'py, PyAny>>,
    rig_weights: Option<&Bound<'py, PyAny>>,
    leak_time: Option<f64>,
    mass: &str,
    cache_dir: Option<PathBuf>,
) -> PyResult<ModePair<'py>> {
    let defaults = convert::Defaults::new(py);
    let args = BodyArgs {
        v: V,
        t: T,
        youngs: youngs.unwrap_or(&defaults.youngs),
        poisson: poisson.unwrap_or(&defaults.poisson),
        density: density.unwrap_or(&defaults.density),
        pinned,
        rig_weights,
        leak_time,
    };
    let (body, modes) = eigenpairs(py, &args, ModeKind::Skinning, m, mass, cache_dir)?;
    let w = modes.vertex_weights(body.mesh.num_vertices());
    Ok((
        convert::mat_to_numpy(py, &w),
        modes.pairs.values.clone().into_pyarray(py),
    ))
}

/// Displacement modes K U = M U Λ (linear elasticity, lumped or consistent mass): returns
/// (U float64 3n × m, interleaved x, y, z per vertex, eigenvalues float64 m).
#[pyfunction]
#[pyo3(signature = (V, T, m, *, youngs=None, poisson=None, density=None, pinned=None, mass="lumped", cache_dir=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn displacement_modes<'py>(
    py: Python<'py>,
    V: &Bound<'py, PyAny>,
    T: &Bound<'py, PyAny>,
    m: usize,
    youngs: Option<&Bound<'py, PyAny>>,
    poisson: Option<&Bound<'py, PyAny>>,
    density: Option<&Bound<'py, PyAny>>,
    pinned: Option<&Bound<'py, PyAny>>,
    mass: &str,
    cache_dir: Option<PathBuf>,
) -> PyResult<ModePair<'py>> {
    let defaults = convert::Defaults::new(py);
    let args = BodyArgs {
        v: V,
        t: T,
        youngs: youngs.unwrap_or(&defaults.youngs),
        poisson: poisson.unwrap_or(&defaults.poisson),
        density: density.unwrap_or(&defaults.density),
        pinned,
        rig_weights: None,
        leak_time: None,
    };
    let (body, modes) = eigenpairs(py, &args, ModeKind::Displacement, m, mass, cache_dir)?;
    let basis = modes.displacement_basis(body.mesh.num_vertices());
    Ok((
        convert::mat_to_numpy(py, &basis.columns),
        modes.pairs.values.clone().into_pyarray(py),
    ))
}

/// Skinning clusters: k-means of the tets on the skinning weights W divided by their
/// eigenvalues squared (fast_cody's `skinning_clusters` features, l = 2), in romflex's
/// connected, volume-weighted k-means. `stiffness` (one value per tet, e.g. 4μ + λ) keeps
/// every cluster within one stiffness band (materials within 10× of each other); None: one
/// material. Returns one label per tet (int64).
#[pyfunction]
#[pyo3(signature = (V, T, W, E, k, *, seed=0, stiffness=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn skinning_clusters<'py>(
    py: Python<'py>,
    V: &Bound<'py, PyAny>,
    T: &Bound<'py, PyAny>,
    W: &Bound<'py, PyAny>,
    E: &Bound<'py, PyAny>,
    k: usize,
    seed: u64,
    stiffness: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let v = vertices(V, "V")?;
    let n = v.len();
    let t = indices2(T, "T", n)?;
    let (rows, m, w) = floats2(W, "W", None)?;
    if rows != n {
        return Err(convert::value_error(format!(
            "W must have one row per vertex ({n}), got {rows}"
        )));
    }
    let e = convert::floats1(E, "E", Some(m))?;
    let mesh = romflex::mesh::TetMesh::new(v, t).map_err(err)?;
    let stiffness = match stiffness {
        Some(s) => convert::floats1(s, "stiffness", Some(mesh.num_tets()))?,
        None => vec![1.0; mesh.num_tets()],
    };
    let labels = py
        .detach(|| {
            let vectors = faer::Mat::from_fn(n, m, |i, j| w[i * m + j]);
            let free: Vec<u32> = (0..n as u32).collect();
            let modes =
                Modes::from_stored(ModeKind::Skinning, e, vectors, vec![0.0; m], 0.0, &free, n);
            let (features, dim) = modes.cluster_features(n);
            let volumes: Vec<f64> = (0..mesh.num_tets())
                .map(|t| mesh.signed_volume(t))
                .collect();
            romflex::cubature::cluster_tets(
                &mesh,
                &volumes,
                &stiffness,
                &features,
                dim,
                &romflex::cubature::KMeansOptions {
                    count: k,
                    seed,
                    max_iters: 100,
                },
            )
        })
        .map_err(err)?;
    Ok(labels
        .of_tet
        .iter()
        .map(|&c| c as i64)
        .collect::<Vec<_>>()
        .into_pyarray(py))
}

/// The linear-blend-skinning Jacobian J (3n × 12b, dense float64) in fast_cody's layout:
/// x = J p with p the bones' 3 × 4 transforms flattened as p[4b·r + 4k + c] = T_k[r, c], rows
/// ordered x of every vertex, then y, then z (fast_cody's `lbs_jacobian`).
#[pyfunction]
#[allow(non_snake_case)]
fn lbs_jacobian<'py>(
    py: Python<'py>,
    V: &Bound<'py, PyAny>,
    W: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let v = vertices(V, "V")?;
    let n = v.len();
    let (rows, b, w) = floats2(W, "W", None)?;
    if rows != n {
        return Err(convert::value_error(format!(
            "W must have one row per vertex ({n}), got {rows}"
        )));
    }
    let j = numpy::ndarray::Array2::from_shape_fn((3 * n, 12 * b), |(row, col)| {
        let (d, i) = (row / n, row % n);
        let (r, rest) = (col / (4 * b), col % (4 * b));
        let (k, c) = (rest / 4, rest % 4);
        if r != d {
            return 0.0;
        }
        let xh = if c == 3 { 1.0 } else { v[i][c] };
        w[i * b + k] * xh
    });
    Ok(j.into_pyarray(py))
}

/// Reads a fast_cody / rigrats rig JSON file: a dict with the render surface `V` (s × 3) and
/// `F` (triangles, int64; empty when the file has none), the surface weights `W` (s × b) and
/// the bones' rest transforms `p0` (b × 3 × 4), all in the file's units.
#[pyfunction]
fn read_rig<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let rig = py
        .detach(|| romflex::rig::fast_cody::read_rig(&path))
        .map_err(err)?;
    let d = pyo3::types::PyDict::new(py);
    let (s, b) = (rig.vertices.len(), rig.rest.len());
    let v = numpy::ndarray::Array2::from_shape_fn((s, 3), |(i, c)| rig.vertices[i][c]);
    let f = numpy::ndarray::Array2::from_shape_fn((rig.faces.len(), 3), |(i, c)| {
        i64::from(rig.faces[i][c])
    });
    let p0 = numpy::ndarray::Array3::from_shape_fn((b, 3, 4), |(k, r, c)| rig.rest[k][r][c]);
    d.set_item("V", v.into_pyarray(py))?;
    d.set_item("F", f.into_pyarray(py))?;
    d.set_item("W", convert::mat_to_numpy(py, &rig.weights))?;
    d.set_item("p0", p0.into_pyarray(py))?;
    Ok(d)
}

/// The boundary triangles of a tet mesh (outward oriented), int64 f × 3.
#[pyfunction]
#[allow(non_snake_case)]
fn boundary_faces<'py>(
    py: Python<'py>,
    V: &Bound<'py, PyAny>,
    T: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let v = vertices(V, "V")?;
    let t = indices2(T, "T", v.len())?;
    let mesh = romflex::mesh::TetMesh::new(v, t).map_err(err)?;
    let faces = romflex::mesh::boundary_faces(&mesh);
    let f =
        numpy::ndarray::Array2::from_shape_fn((faces.len(), 3), |(i, c)| i64::from(faces[i][c]));
    Ok(f.into_pyarray(py))
}

/// Points (a render surface, markers) embedded in a tet mesh: `apply(X)` moves them with the
/// tets they sit in (barycentric interpolation of the n × 3 positions X; points outside take
/// their nearest tet, clamped).
#[pyclass(module = "romflex._native")]
struct SurfaceMap {
    map: romflex::mesh::transfer::BarycentricMap,
    num_vertices: usize,
}

#[pymethods]
impl SurfaceMap {
    #[new]
    #[allow(non_snake_case)]
    fn new(
        py: Python<'_>,
        V: &Bound<'_, PyAny>,
        T: &Bound<'_, PyAny>,
        points: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let v = vertices(V, "V")?;
        let t = indices2(T, "T", v.len())?;
        let p = vertices(points, "points")?;
        let mesh = romflex::mesh::TetMesh::new(v, t).map_err(err)?;
        let map = py
            .detach(|| romflex::mesh::transfer::BarycentricMap::new(&mesh, &p))
            .map_err(err)?;
        Ok(SurfaceMap {
            map,
            num_vertices: mesh.num_vertices(),
        })
    }

    /// The embedded points' positions (s × 3) for mesh positions X (n × 3).
    #[allow(non_snake_case)]
    fn apply<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (rows, _, x) = floats2(X, "X", Some(3))?;
        if rows != self.num_vertices {
            return Err(convert::value_error(format!(
                "X must have one row per mesh vertex ({}), got {rows}",
                self.num_vertices
            )));
        }
        let out = self.map.map_positions(&x);
        convert::points_to_numpy(py, out.into_iter().flatten().collect())
    }

    /// Points that lay outside the mesh when the map was built.
    #[getter]
    fn outside(&self) -> usize {
        self.map.outside
    }
}

/// Trains a neural (LiCROM) field from a `romflex train` config TOML (snapshots, network,
/// schedule, output), with the GIL released; returns the run's report as a dict (the JSON of
/// `romflex train --json`). Needs the package built with the `train` feature
/// (`MATURIN_PEP517_ARGS="--features train" pip install ./python`).
#[pyfunction]
#[pyo3(signature = (config, *, resume=false))]
fn train<'py>(py: Python<'py>, config: PathBuf, resume: bool) -> PyResult<Bound<'py, PyAny>> {
    #[cfg(feature = "train")]
    {
        let report = py
            .detach(|| {
                let job = romflex::neural::train::TrainJob::load(&config)?;
                job.run(resume, |_| {}, |_| {})
            })
            .map_err(err)?;
        let json = serde_json::to_string(&report).expect("the report serializes");
        py.import("json")?.call_method1("loads", (json,))
    }
    #[cfg(not(feature = "train"))]
    {
        let _ = (py, config, resume);
        Err(pyo3::exceptions::PyNotImplementedError::new_err(
            "romflex was built without training: reinstall with \
             MATURIN_PEP517_ARGS=\"--features train\" pip install ./python",
        ))
    }
}

/// A trained neural field (from `romflex train` or `romflex.train`) evaluated at the points
/// V (n × 3): its displacement basis, 3n × k (interleaved x, y, z per point), mass-orthonormal
/// on the tet mesh (V, T) as `Sim(kind="neural")` uses it.
#[pyfunction]
#[pyo3(signature = (path, V, T, *, density=None, pinned=None))]
#[allow(non_snake_case)]
fn load_field<'py>(
    py: Python<'py>,
    path: PathBuf,
    V: &Bound<'py, PyAny>,
    T: &Bound<'py, PyAny>,
    density: Option<&Bound<'py, PyAny>>,
    pinned: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let defaults = convert::Defaults::new(py);
    let args = BodyArgs {
        v: V,
        t: T,
        youngs: &defaults.youngs,
        poisson: &defaults.poisson,
        density: density.unwrap_or(&defaults.density),
        pinned,
        rig_weights: None,
        leak_time: None,
    };
    let body = args.build(None)?;
    let basis = py
        .detach(|| -> romflex::Result<_> {
            let field = romflex::neural::FieldWeights::load(&path)?;
            let pins = body.pinned.iter().any(|&p| p).then_some(&body.pinned[..]);
            romflex::neural::neural_basis(&field, &body.mesh.vertices, &body.dof_mass()?, pins)
        })
        .map_err(err)?;
    Ok(convert::mat_to_numpy(py, &basis.columns))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(skinning_eigenmodes, m)?)?;
    m.add_function(wrap_pyfunction!(displacement_modes, m)?)?;
    m.add_function(wrap_pyfunction!(skinning_clusters, m)?)?;
    m.add_function(wrap_pyfunction!(lbs_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(read_rig, m)?)?;
    m.add_function(wrap_pyfunction!(boundary_faces, m)?)?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(load_field, m)?)?;
    m.add("HAS_TRAIN", cfg!(feature = "train"))?;
    m.add_class::<sim::Sim>()?;
    m.add_class::<SurfaceMap>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
