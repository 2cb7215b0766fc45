//! The builder API: a body to simulate, made from plain arrays (vertices, tets, per-tet
//! materials, pin indices, rig weights) with no scene file, and every stage built from it:
//! eigenmode or POD subspaces, clusters, the reduced and the full-space simulators. Scene files
//! are one client of this API ([`crate::scene::prepare`] fills a [`BodyBuilder`]); the Python
//! package is another.
//!
//! ```
//! use romflex::body::{Body, Leak};
//! use romflex::fem::Material;
//! use romflex::sim::{MassKind, SimConfig};
//! use romflex::subspace::ModeKind;
//!
//! let mesh = romflex::mesh::generate::box_mesh([1.0, 0.2, 0.2], [10, 2, 2]).unwrap();
//! let pins: Vec<usize> = (0..mesh.num_vertices()).filter(|&v| mesh.vertices[v][0] == 0.0).collect();
//! let body = Body::builder(mesh.vertices.clone(), mesh.tets.clone())
//!     .unwrap()
//!     .material(Material { youngs: 1e5, poisson: 0.3, density: 1e3 })
//!     .unwrap()
//!     .pin(&pins)
//!     .unwrap()
//!     .build()
//!     .unwrap();
//! let modes = body.eigenmodes(ModeKind::Skinning, 4, MassKind::Lumped, None).unwrap();
//! let clusters = body.clusters(&modes, 10, 0).unwrap();
//! let mut sim = body.reduced_sim(modes.basis.clone(), &clusters, SimConfig::default()).unwrap();
//! sim.step().unwrap();
//! assert!(sim.positions().iter().all(|x| x.is_finite()));
//! # let _ = Leak::Off;
//! ```

use crate::actuation::Actuation;
use crate::cubature::{Clusters, KMeansOptions, basis_features, cluster_tets, tet_features};
use crate::error::{Error, Result};
use crate::fem::{ElasticModel, ElementGeometry, EnergyModel, Material, MaterialField, mass};
use crate::mesh::io::LoadedMesh;
use crate::mesh::{TetMesh, ValidationOptions, ValidationReport, validate};
use crate::rig::diffusion::Diffusion;
use crate::rig::{Animation, IDENTITY, Rig, Track};
use crate::sim::contact::Contact;
use crate::sim::input::check_vector;
use crate::sim::mixed::{Cubature, CubatureKind, Formulation, MixedSim};
use crate::sim::{Drive, FullSpaceSim, MassKind, ReducedSim, SimConfig};
use crate::subspace::cache::{CacheFormat, compute_modes_cached};
use crate::subspace::constrained::ConstrainedBasis;
use crate::subspace::{
    DenseBasis, ModeKind, ModeOptions, Modes, RigOrthogonality, Subspace, compute_modes, pod::pod,
};
use faer::Mat;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Everything a simulator of this body reads: the mesh, per-tet materials and energy, pinned
/// vertices, constant loads, the initial velocity and the rig.
pub struct Body {
    pub mesh: TetMesh,
    /// Per-tet labels of the mesh file (MEDIT), when it had any.
    pub labels: Option<Vec<i32>>,
    pub materials: MaterialField,
    pub energy: EnergyModel,
    pub pinned: Vec<bool>,
    /// Flat 3n external loads (without gravity).
    pub loads: Vec<f64>,
    /// Flat 3n initial velocity (with a rig, added to the rig's own).
    pub velocity: Vec<f64>,
    pub validation: ValidationReport,
    pub rig: Option<BodyRig>,
    /// Vertex sets driven by prescribed displacements (the full-space and mixed integrators).
    pub drives: Vec<Drive>,
    /// Modal actuation (the local-global reduced integrator).
    pub actuation: Option<Actuation>,
    /// Ground contact (the local-global reduced integrator).
    pub contact: Option<Contact>,
}

/// The body's rig, and the momentum-leak weights D of its secondary motion (one per vertex).
pub struct BodyRig {
    pub rig: Rig,
    pub leak: Vec<f64>,
    /// Seconds spent preparing the rig (weights carried to the mesh, D).
    pub seconds: f64,
}

/// How the secondary motion leaks momentum into the rig (fast_cody's D).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Leak {
    /// D = I: every vertex's secondary motion is orthogonal to the rig.
    Off,
    /// D from a heat-diffusion step of this time (length² units): the surface leaks, the
    /// interior near the bones does not.
    DiffusionTime(f64),
}

/// A subspace with its clustering features and how long it took.
pub struct BuiltSubspace {
    pub basis: Arc<dyn Subspace>,
    /// Per-vertex features for k-means (n × `feature_dim`, row-major).
    pub features: Vec<f64>,
    pub feature_dim: usize,
    pub seconds: f64,
    pub from_cache: bool,
}

impl BuiltSubspace {
    /// The subspace with no motion along `axis` (0, 1, 2): the basis's rows of that component
    /// zeroed (dense), so the body moves in the plane orthogonal to it — a thin slab as a 2D
    /// body. Columns that moved only along the axis vanish; the reduced integrator drops them.
    pub fn planar(self, axis: usize) -> BuiltSubspace {
        let mut columns = self.basis.to_dense();
        let n = columns.nrows() / 3;
        for v in 0..n {
            columns.row_mut(3 * v + axis).fill(0.0);
        }
        BuiltSubspace {
            basis: Arc::new(DenseBasis { columns }),
            ..self
        }
    }
}

/// How a subspace holds the pinned vertices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PinHandling {
    /// The modes vanish there (Dirichlet in the eigenproblem).
    #[default]
    Basis,
    /// The free body's modes, constrained linearly at the pins (a few pins only).
    Constraint,
}

/// Fills a [`Body`] stage by stage; [`BodyBuilder::build`] checks that the stages agree.
pub struct BodyBuilder {
    mesh: TetMesh,
    labels: Option<Vec<i32>>,
    validation: ValidationReport,
    materials: Option<MaterialField>,
    energy: EnergyModel,
    pinned: Vec<bool>,
    loads: Vec<f64>,
    velocity: Vec<f64>,
    rig: Option<(Mat<f64>, Option<Animation>, Leak)>,
    rig_seconds: f64,
    diffusion: Option<Diffusion>,
    drives: Vec<Drive>,
    actuation: Option<Actuation>,
    contact: Option<Contact>,
}

impl Body {
    /// A builder over the mesh (V, T), validated: inverted or degenerate tets are an error, and
    /// so is a vertex no tet uses (validation would renumber the others, and every per-vertex
    /// array the caller passes after would then be misread).
    pub fn builder(vertices: Vec<[f64; 3]>, tets: Vec<[u32; 4]>) -> Result<BodyBuilder> {
        let mesh = TetMesh::new(vertices, tets)?;
        let mut used = vec![false; mesh.num_vertices()];
        mesh.tets
            .iter()
            .flatten()
            .for_each(|&v| used[v as usize] = true);
        if let Some(v) = used.iter().position(|&u| !u) {
            return Err(Error::param(
                "T",
                format!(
                    "vertex {v} is used by no tet ({} such vertices); remove them first",
                    used.iter().filter(|&&u| !u).count()
                ),
            ));
        }
        BodyBuilder::from_mesh(mesh, ValidationOptions::default())
    }

    /// The full-space reference simulator, rig and initial velocity set.
    pub fn full_space_sim(&self, config: SimConfig) -> Result<FullSpaceSim> {
        let mut sim = FullSpaceSim::new(
            &self.mesh,
            self.energy,
            self.materials.lame(),
            &self.materials.density(),
            &self.pinned,
            Some(&self.loads),
            config,
        )?;
        if let Some(r) = &self.rig {
            sim.set_rig(&self.mesh, &r.rig, &r.leak)?;
        }
        sim.set_drives(self.drives.clone())?;
        if let Some(a) = &self.actuation {
            sim.set_actuation(&self.mesh, a)?;
        }
        if let Some(c) = &self.contact {
            sim.set_contact(&self.mesh, c.clone())?;
        }
        sim.set_velocity(&self.velocity)?;
        Ok(sim)
    }

    /// The reduced simulator on `basis` and `clusters`, rig and initial velocity set.
    pub fn reduced_sim(
        &self,
        basis: Arc<dyn Subspace>,
        clusters: &Clusters,
        config: SimConfig,
    ) -> Result<ReducedSim> {
        if !self.drives.is_empty() {
            return Err(Error::param(
                "drive",
                "the local-global reduced integrator has no drives yet: use integrator = \"mfem\" or \"reduced-fem\"",
            ));
        }
        let mut sim = ReducedSim::new(
            &self.mesh,
            &self.materials.lame(),
            &self.materials.density(),
            basis,
            clusters,
            Some(&self.loads),
            Some(&self.pinned),
            self.rig.as_ref().map(|r| &r.rig),
            self.actuation.as_ref(),
            config,
        )?;
        if let Some(c) = &self.contact {
            sim.set_contact(c.clone())?;
        }
        if self.velocity.iter().any(|&v| v != 0.0) {
            sim.set_velocity(&self.velocity)?;
        }
        Ok(sim)
    }

    /// The mixed-FEM integrator (or its standard reduced FEM baseline) in `sub`, sampling the
    /// energy at `clusters` as `cubature` says.
    pub fn mixed_sim(
        &self,
        sub: &BuiltSubspace,
        clusters: &Clusters,
        cubature: CubatureKind,
        formulation: Formulation,
        config: SimConfig,
    ) -> Result<MixedSim> {
        if self.rig.is_some() {
            return Err(Error::param(
                "rig",
                "the mixed integrator does not simulate rigs yet",
            ));
        }
        let geom = ElementGeometry::new(&self.mesh)?;
        let avg = match cubature {
            CubatureKind::Representative => {
                let features = tet_features(&self.mesh, &sub.features, sub.feature_dim);
                clusters.representatives(&features, sub.feature_dim, &geom.volume)?
            }
            CubatureKind::Averaged => clusters.averaging_operator(&geom.volume)?,
        };
        let points = Cubature::new(
            &self.mesh,
            &geom,
            sub.basis.as_ref(),
            &avg,
            &self.materials.lame(),
        )?;
        let mut sim = MixedSim::new(
            &self.mesh,
            self.energy,
            &self.materials.density(),
            sub.basis.clone(),
            points,
            Some(&self.loads),
            Some(&self.pinned),
            formulation,
            config,
        )?;
        sim.set_drives(self.drives.clone())?;
        if self.velocity.iter().any(|&v| v != 0.0) {
            sim.set_velocity(&self.velocity)?;
        }
        Ok(sim)
    }

    /// `built` with, per drive, its static response appended: the rest-state linear
    /// elasticity displacement that moves the driven vertices by a unit step along x, y and z
    /// with the pins held (K_ff u_f = −K_fD e_c), M-orthogonalized against the basis. A
    /// subspace of low-frequency modes holds a prescribed pull poorly and stores too much
    /// energy for it (the pegasus slingshot: 4× the full model's at release with 12 skinning
    /// modes); these three directions per drive are the pull's own shape. The features for
    /// clustering stay the basis's.
    pub fn with_drive_response(&self, built: BuiltSubspace) -> Result<BuiltSubspace> {
        if self.drives.is_empty() {
            return Ok(built);
        }
        let t = Instant::now();
        let n = self.mesh.num_vertices();
        let geom = Arc::new(ElementGeometry::new(&self.mesh)?);
        let lame = self.materials.lame();
        let model = ElasticModel::new(&self.mesh, geom.clone(), EnergyModel::Linear, lame.clone());
        let dof_mass = self.dof_mass_on(&geom);
        let base = built.basis.to_dense();
        let mut columns: Vec<Vec<f64>> = Vec::new();
        for drive in &self.drives {
            let mut fixed = self.pinned.clone();
            drive.vertices.iter().for_each(|&v| fixed[v] = true);
            let dofs = crate::linalg::DofMap::from_pinned(&fixed);
            let pattern = crate::linalg::Pattern::new(&self.mesh.tets, dofs);
            let k = crate::fem::model::stiffness_matrix(
                &self.mesh,
                geom.clone(),
                lame.clone(),
                &pattern,
            );
            let mut chol = crate::linalg::SparseCholesky::analyse(k.as_faer())?;
            chol.factor(k.as_faer())?;
            for c in 0..3 {
                let mut u = vec![0.0; 3 * n];
                drive.vertices.iter().for_each(|&v| u[3 * v + c] = 1.0);
                // K u_D at the free DOFs: the gradient of the linear energy at X + u_D.
                let x: Vec<f64> = self
                    .mesh
                    .vertices
                    .iter()
                    .flatten()
                    .zip(&u)
                    .map(|(x, d)| x + d)
                    .collect();
                let (_, grads) = model.element_gradients(&x)?;
                let mut rhs: Vec<f64> =
                    pattern.assemble_vector(&grads).iter().map(|g| -g).collect();
                chol.solve_in_place(&mut rhs)?;
                pattern.dofs.scatter_into(&rhs, &mut u);
                columns.push(u);
            }
        }
        // M-orthogonalize against the basis (and each other), then scale to unit M-norm.
        let bt_m_b = {
            let mb = Mat::<f64>::from_fn(base.nrows(), base.ncols(), |i, j| {
                dof_mass[i] * base[(i, j)]
            });
            base.transpose() * &mb
        };
        let llt = bt_m_b.llt(faer::Side::Lower).map_err(|_| {
            Error::Solver("the basis is rank deficient in the mass inner product".into())
        })?;
        let m_dot = |a: &[f64], b: &[f64]| -> f64 {
            a.iter()
                .zip(b)
                .zip(&dof_mass)
                .map(|((a, b), m)| a * b * m)
                .sum()
        };
        let mut kept: Vec<Vec<f64>> = Vec::new();
        for mut col in columns {
            let mc: Vec<f64> = col.iter().zip(&dof_mass).map(|(a, m)| a * m).collect();
            let before = m_dot(&col, &col).sqrt();
            let btmc = base.transpose() * faer::ColRef::from_slice(&mc);
            let coef = faer::linalg::solvers::Solve::solve(&llt, btmc);
            let in_span = &base * &coef;
            col.iter_mut()
                .zip(in_span.iter())
                .for_each(|(a, b)| *a -= b);
            for prev in &kept {
                let d = m_dot(&col, prev);
                col.iter_mut().zip(prev).for_each(|(a, b)| *a -= d * b);
            }
            let norm = m_dot(&col, &col).sqrt();
            // A direction the basis already holds (to 1e-6 of its size) adds nothing.
            if norm > 1e-6 * before {
                col.iter_mut().for_each(|a| *a /= norm);
                kept.push(col);
            }
        }
        let (rows, k0) = (base.nrows(), base.ncols());
        let columns = Mat::<f64>::from_fn(rows, k0 + kept.len(), |i, j| {
            if j < k0 {
                base[(i, j)]
            } else {
                kept[j - k0][i]
            }
        });
        Ok(BuiltSubspace {
            basis: Arc::new(DenseBasis { columns }),
            features: built.features,
            feature_dim: built.feature_dim,
            seconds: built.seconds + t.elapsed().as_secs_f64(),
            from_cache: built.from_cache,
        })
    }

    /// `count` eigenmodes of `kind` with the body's pins (and, when rigged, orthogonal to the
    /// rig), read from or written to `cache` (a directory and format) when given.
    pub fn eigenmodes(
        &self,
        kind: ModeKind,
        count: usize,
        mass: MassKind,
        cache: Option<(&Path, CacheFormat)>,
    ) -> Result<BuiltSubspace> {
        self.eigenmodes_with(kind, count, mass, cache, PinHandling::Basis)
    }

    /// [`Body::eigenmodes`], the pins built into the modes or, with
    /// [`PinHandling::Constraint`], the free body's modes held at the pins by linear
    /// constraints ([`ConstrainedBasis`]).
    pub fn eigenmodes_with(
        &self,
        kind: ModeKind,
        count: usize,
        mass: MassKind,
        cache: Option<(&Path, CacheFormat)>,
        pins: PinHandling,
    ) -> Result<BuiltSubspace> {
        let t0 = Instant::now();
        let pinned = self.pinned.iter().any(|&p| p);
        let (m, from_cache) = match pins {
            PinHandling::Constraint if pinned => {
                self.modes_pinned(kind, count, mass, cache, None)?
            }
            _ => self.modes(kind, count, mass, cache)?,
        };
        self.subspace_of_modes(
            &m,
            pins == PinHandling::Constraint && pinned,
            t0,
            from_cache,
        )
    }

    /// Modes as a subspace ready for clustering: the skinning or displacement basis of `m`,
    /// held at the pins by constraints when `constrain`, timed from `t0`.
    fn subspace_of_modes(
        &self,
        m: &Modes,
        constrain: bool,
        t0: Instant,
        from_cache: bool,
    ) -> Result<BuiltSubspace> {
        let n = self.mesh.num_vertices();
        let (features, feature_dim) = m.cluster_features(n);
        let mut basis: Arc<dyn Subspace> = match m.kind {
            ModeKind::Skinning => Arc::new(m.skinning_basis(&self.mesh)),
            ModeKind::Displacement => Arc::new(m.displacement_basis(n)),
        };
        if constrain {
            basis = Arc::new(ConstrainedBasis::new(basis, &self.pinned)?);
        }
        Ok(BuiltSubspace {
            basis,
            features,
            feature_dim,
            seconds: t0.elapsed().as_secs_f64(),
            from_cache,
        })
    }

    /// The skinning subspace of a trained shape-space field at `beta` on this body's mesh: the
    /// field's Ritz pairs in its span (no eigensolve), the first `count` of them (0: all),
    /// held at the pins by constraints, since the field's functions are the free body's. Not
    /// for rigged bodies: their modes must be orthogonal to the rig (kind = "skinning").
    pub fn shape_space(
        &self,
        field: &crate::shape_space::ShapeFieldWeights,
        beta: &[f64],
        count: usize,
        transfer: crate::shape_space::Transfer,
    ) -> Result<BuiltSubspace> {
        let t0 = Instant::now();
        if self.rig.is_some() {
            return Err(Error::param(
                "subspace.kind",
                "a shape-space field gives free-body modes; a rig needs kind = \"skinning\"",
            ));
        }
        if count > field.functions {
            return Err(Error::param(
                "subspace.modes",
                format!("the field has {} functions, not {count}", field.functions),
            ));
        }
        let mut fm =
            crate::shape_space::field_modes(field, &self.mesh, &self.materials, beta, transfer)?
                .modes;
        if count != 0 && count < field.functions {
            fm.pairs.values.truncate(count);
            fm.pairs.residuals.truncate(count);
            fm.pairs.vectors = fm.pairs.vectors.subcols(0, count).to_owned();
        }
        self.subspace_of_modes(&fm, self.pinned.iter().any(|&p| p), t0, false)
    }

    /// The eigenpairs behind [`Body::eigenmodes`] (values, vectors on the free vertices), and
    /// whether they came from the cache.
    pub fn modes(
        &self,
        kind: ModeKind,
        count: usize,
        mass: MassKind,
        cache: Option<(&Path, CacheFormat)>,
    ) -> Result<(Modes, bool)> {
        let pinned = self.pinned.iter().any(|&p| p).then(|| self.pinned.clone());
        self.modes_pinned(kind, count, mass, cache, pinned)
    }

    fn modes_pinned(
        &self,
        kind: ModeKind,
        count: usize,
        mass: MassKind,
        cache: Option<(&Path, CacheFormat)>,
        pinned: Option<Vec<bool>>,
    ) -> Result<(Modes, bool)> {
        let opts = ModeOptions {
            kind,
            mass,
            count,
            pinned,
            rig: self.rig.as_ref().map(|r| RigOrthogonality {
                handle_weights: r.rig.weights.clone(),
                leak_weight: r.leak.clone(),
            }),
        };
        match cache {
            Some((dir, format)) => {
                compute_modes_cached(&self.mesh, &self.materials, &opts, dir, format)
            }
            None => Ok((compute_modes(&self.mesh, &self.materials, &opts)?, false)),
        }
    }

    /// The mass-orthonormal POD basis of `count` modes of `snapshots` (3n × s displacements)
    /// and of the `vibration_modes` lowest displacement eigenmodes (rig-orthogonal with a rig;
    /// `cache` as for [`Body::eigenmodes`]), complementary to the rig when there is one
    /// ([`Body::rig_orthogonal`]).
    ///
    /// Why the eigenmodes: POD of other motions holds the forced shapes of a rig's motion
    /// (best fits of 6–8 % with 64 vectors on the quadruped trot), but in the subspace spanned
    /// by POD vectors alone the free jiggle oscillates at Rayleigh–Ritz frequencies above the
    /// true ones, and the phase error accumulates over the run (Galerkin error 3–4× the best
    /// fit). With the lowest eigenmodes in the span those vibrations keep their own
    /// frequencies: POD 48 + 16 has Galerkin error 0.15 where POD 64 has 0.24.
    pub fn pod_subspace(
        &self,
        snapshots: &Mat<f64>,
        count: usize,
        vibration_modes: usize,
        cache: Option<(&Path, CacheFormat)>,
    ) -> Result<BuiltSubspace> {
        let t0 = Instant::now();
        let mut columns = pod(snapshots, &self.dof_mass()?, count)?.basis.columns;
        if vibration_modes > 0 {
            let (modes, _) = self.modes(
                ModeKind::Displacement,
                vibration_modes,
                MassKind::Lumped,
                cache,
            )?;
            let extra = modes.displacement_basis(self.mesh.num_vertices()).columns;
            columns = faer::concat![[columns, extra]];
        }
        let basis = self.rig_orthogonal(DenseBasis { columns })?;
        let mut built = self.subspace_from(Arc::new(basis));
        built.seconds = t0.elapsed().as_secs_f64();
        Ok(built)
    }

    /// `basis` made complementary to the rig: its columns' part in range(D M J) (lumped M) is
    /// removed, so that every displacement it spans satisfies the constraint Jᵀ M D u = 0 of
    /// complementary dynamics, and the result is M-orthonormalized again. Eigenmodes are built
    /// so and POD of rigged full-space runs is so up to roundoff; a trained field is only
    /// approximately so, and its rig-parallel part would let the secondary motion undo the rig.
    /// Without a rig the basis is returned as it is.
    pub fn rig_orthogonal(&self, basis: DenseBasis) -> Result<DenseBasis> {
        let Some(r) = &self.rig else {
            return Ok(basis);
        };
        let dof_mass = self.dof_mass()?;
        let lumped = |v: &[f64]| v.iter().zip(&dof_mass).map(|(x, m)| m * x).collect();
        let q = crate::rig::constraint_range(&self.mesh.vertices, &r.rig.weights, &r.leak, lumped)
            .ok_or_else(|| Error::param("rig", "the rig constraint vanishes"))?;
        let b = &basis.columns;
        let projected = b - &q * (q.transpose() * b);
        let k = b.ncols();
        pod(&projected, &dof_mass, k).map(|p| p.basis).map_err(|e| {
            Error::param(
                "subspace",
                format!("the basis is (nearly) inside the rig's span: {e}"),
            )
        })
    }

    /// Any basis (a trained field, a user's own) made ready for clustering.
    pub fn subspace_from(&self, basis: Arc<dyn Subspace>) -> BuiltSubspace {
        let t0 = Instant::now();
        let (features, feature_dim) = basis_features(basis.as_ref());
        BuiltSubspace {
            basis,
            features,
            feature_dim,
            seconds: t0.elapsed().as_secs_f64(),
            from_cache: false,
        }
    }

    /// `count` clusters of the tets by k-means on the subspace's features.
    pub fn clusters(&self, sub: &BuiltSubspace, count: usize, seed: u64) -> Result<Clusters> {
        let volumes: Vec<f64> = (0..self.mesh.num_tets())
            .map(|t| self.mesh.signed_volume(t))
            .collect();
        cluster_tets(
            &self.mesh,
            &volumes,
            &self.materials.tet_stiffness(),
            &sub.features,
            sub.feature_dim,
            &KMeansOptions {
                count,
                seed,
                max_iters: 100,
            },
        )
    }

    /// Lumped mass per DOF (3 per vertex): the inner product of POD and neural bases.
    pub fn dof_mass(&self) -> Result<Vec<f64>> {
        Ok(self.dof_mass_on(&ElementGeometry::new(&self.mesh)?))
    }

    fn dof_mass_on(&self, geom: &ElementGeometry) -> Vec<f64> {
        let vm = mass::lumped_vertex_masses(&self.mesh, geom, &self.materials.density());
        vm.iter().flat_map(|&m| [m; 3]).collect()
    }

    /// The body's energy on the whole mesh: ½vᵀMv (lumped) + Σ vol Ψ(F) − f·u, f the loads
    /// plus `gravity` on the lumped masses. One yardstick for every run, since a reduced run's
    /// own energy is its clustered cubature's, not this one.
    pub fn energy_meter(&self, gravity: [f64; 3]) -> Result<EnergyMeter> {
        let geom = Arc::new(ElementGeometry::new(&self.mesh)?);
        let vertex_mass = mass::lumped_vertex_masses(&self.mesh, &geom, &self.materials.density());
        Ok(EnergyMeter {
            dof_mass: self.dof_mass_on(&geom),
            loads: mass::external_forces(&vertex_mass, gravity, Some(&self.loads))?,
            model: ElasticModel::new(&self.mesh, geom, self.energy, self.materials.lame()),
            rest: self.mesh.vertices.iter().flatten().copied().collect(),
        })
    }
}

/// Measures any run's energy with the body's full-space model ([`Body::energy_meter`]).
pub struct EnergyMeter {
    model: ElasticModel,
    dof_mass: Vec<f64>,
    rest: Vec<f64>,
    loads: Vec<f64>,
}

/// One state's energy, split.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Energy {
    pub kinetic: f64,
    pub elastic: f64,
    /// −f·u of the constant loads and gravity.
    pub potential: f64,
}

impl Energy {
    pub fn total(&self) -> f64 {
        self.kinetic + self.elastic + self.potential
    }
}

impl EnergyMeter {
    /// The energy at positions `x` and velocities `v` (flat 3n); an error if `x` inverts a tet
    /// beyond what the energy model accepts or holds a non-finite value.
    pub fn measure(&self, x: &[f64], v: &[f64]) -> Result<Energy> {
        check_vector("x", x, self.rest.len())?;
        check_vector("v", v, self.rest.len())?;
        let kinetic = 0.5
            * v.iter()
                .zip(&self.dof_mass)
                .map(|(v, m)| m * v * v)
                .sum::<f64>();
        let potential = -x
            .iter()
            .zip(&self.rest)
            .zip(&self.loads)
            .map(|((x, r), f)| f * (x - r))
            .sum::<f64>();
        Ok(Energy {
            kinetic,
            elastic: self.model.energy(x)?,
            potential,
        })
    }
}

impl BodyBuilder {
    /// A builder over a mesh, validated with `opts`.
    pub fn from_mesh(mut mesh: TetMesh, opts: ValidationOptions) -> Result<Self> {
        let validation = validate(&mut mesh, opts)?;
        Ok(Self::from_loaded(
            LoadedMesh {
                mesh,
                labels: None,
                tet_locations: None,
            },
            validation,
        ))
    }

    /// A builder over a mesh that a reader has loaded and validated already.
    pub fn from_loaded(loaded: LoadedMesh, validation: ValidationReport) -> Self {
        let n = loaded.mesh.num_vertices();
        BodyBuilder {
            labels: loaded.labels,
            mesh: loaded.mesh,
            validation,
            materials: None,
            // The reduced integrator's energy, so both simulators of a body agree by default.
            energy: EnergyModel::Arap,
            pinned: vec![false; n],
            loads: vec![0.0; 3 * n],
            velocity: vec![0.0; 3 * n],
            rig: None,
            rig_seconds: 0.0,
            diffusion: None,
            drives: Vec::new(),
            actuation: None,
            contact: None,
        }
    }

    pub fn mesh(&self) -> &TetMesh {
        &self.mesh
    }

    /// One material for every tet.
    pub fn material(self, m: Material) -> Result<Self> {
        let m = m.validated("material")?;
        let field = MaterialField::uniform(m, self.mesh.num_tets());
        self.materials(field)
    }

    /// One material per tet (each validated).
    pub fn materials(mut self, field: MaterialField) -> Result<Self> {
        if field.materials.len() != self.mesh.num_tets() {
            return Err(Error::param(
                "materials",
                format!(
                    "{} materials for {} tets",
                    field.materials.len(),
                    self.mesh.num_tets()
                ),
            ));
        }
        for (t, m) in field.materials.iter().enumerate() {
            m.validated(&format!("material of tet {t}"))?;
        }
        self.materials = Some(field);
        Ok(self)
    }

    pub fn energy(mut self, energy: EnergyModel) -> Self {
        self.energy = energy;
        self
    }

    /// Pins these vertices (added to any pinned before).
    pub fn pin(mut self, vertices: &[usize]) -> Result<Self> {
        let n = self.mesh.num_vertices();
        if let Some(&v) = vertices.iter().find(|&&v| v >= n) {
            return Err(Error::param(
                "pins",
                format!("vertex {v} does not exist (the mesh has {n})"),
            ));
        }
        vertices.iter().for_each(|&v| self.pinned[v] = true);
        Ok(self)
    }

    /// Pins by a per-vertex mask (replacing earlier pins).
    pub fn pinned(mut self, mask: Vec<bool>) -> Result<Self> {
        if mask.len() != self.mesh.num_vertices() {
            return Err(Error::param(
                "pins",
                format!(
                    "mask of {} for {} vertices",
                    mask.len(),
                    self.mesh.num_vertices()
                ),
            ));
        }
        self.pinned = mask;
        Ok(self)
    }

    /// Constant external loads, flat 3n newtons (gravity comes from the simulator's config).
    pub fn loads(mut self, flat: Vec<f64>) -> Result<Self> {
        check_vector("loads", &flat, 3 * self.mesh.num_vertices())?;
        self.loads = flat;
        Ok(self)
    }

    /// Initial velocity, flat 3n m/s.
    pub fn velocity(mut self, flat: Vec<f64>) -> Result<Self> {
        check_vector("velocity", &flat, 3 * self.mesh.num_vertices())?;
        self.velocity = flat;
        Ok(self)
    }

    /// Vertex sets driven by prescribed displacements ([`Drive`]); none may be pinned (checked
    /// by [`BodyBuilder::build`]).
    pub fn drives(mut self, drives: Vec<Drive>) -> Result<Self> {
        let n = self.mesh.num_vertices();
        crate::sim::drive::check_vertices(
            &drives,
            |v| v < n,
            &format!("does not exist (the mesh has {n})"),
        )?;
        self.drives = drives;
        Ok(self)
    }

    /// Modal actuation ([`Actuation`], e.g. from [`crate::actuation::actuation_modes`]).
    pub fn actuation(mut self, actuation: Actuation) -> Result<Self> {
        actuation.validate(self.mesh.num_vertices(), self.mesh.num_tets())?;
        self.actuation = Some(actuation);
        Ok(self)
    }

    /// Ground contact; the body must start outside the ground.
    pub fn contact(mut self, contact: Contact) -> Result<Self> {
        contact.validate(&self.mesh)?;
        self.contact = Some(contact);
        Ok(self)
    }

    /// A rig with n × b LBS `weights`. With an `animation` the bones follow it; without, they
    /// stay at their rest pose until a step is given a live pose
    /// ([`crate::sim::StepInput::rig`]).
    pub fn rig(
        mut self,
        weights: Mat<f64>,
        animation: Option<Animation>,
        leak: Leak,
    ) -> Result<Self> {
        if let Leak::DiffusionTime(t) = leak
            && !(t.is_finite() && t > 0.0)
        {
            return Err(Error::param(
                "rig.leak_time",
                format!("must be positive and finite, got {t}"),
            ));
        }
        self.rig = Some((weights, animation, leak));
        Ok(self)
    }

    /// The mesh and its heat-diffusion operator (built on first use, then shared by weight
    /// transfer and the momentum leak).
    pub fn mesh_and_diffusion(&mut self) -> Result<(&TetMesh, &Diffusion)> {
        if self.diffusion.is_none() {
            let t = Instant::now();
            self.diffusion = Some(Diffusion::new(&self.mesh)?);
            self.rig_seconds += t.elapsed().as_secs_f64();
        }
        Ok((&self.mesh, self.diffusion.as_ref().expect("built above")))
    }

    /// Checks that the stages agree and builds the body (the momentum leak D included).
    pub fn build(mut self) -> Result<Body> {
        let materials = self
            .materials
            .take()
            .ok_or_else(|| Error::param("materials", "no material was given"))?;
        if self.pinned.iter().all(|&p| p) {
            return Err(Error::param("pins", "every vertex is pinned"));
        }
        for (i, d) in self.drives.iter().enumerate() {
            let both = d.vertices.iter().filter(|&&v| self.pinned[v]).count();
            if both > 0 {
                return Err(Error::param(
                    format!("drive[{i}]"),
                    format!(
                        "selects {both} pinned vertices: a vertex is pinned or driven, not both"
                    ),
                ));
            }
        }
        if self.rig.is_some() && self.actuation.is_some() {
            return Err(Error::param(
                "actuation",
                "a body is either rigged or actuated, not both",
            ));
        }
        if self.rig.is_some() && !self.drives.is_empty() {
            return Err(Error::param(
                "drive",
                "drives and a rig together are not supported",
            ));
        }
        let rig = match self.rig.take() {
            None => None,
            Some((weights, animation, leak)) => {
                let t = Instant::now();
                let bones = weights.ncols();
                let animation = match animation {
                    Some(a) => a,
                    None => still(bones)?,
                };
                let rig = Rig::new(&self.mesh, weights, animation)?;
                let n = self.mesh.num_vertices();
                let leak = match leak {
                    Leak::Off => vec![1.0; n],
                    Leak::DiffusionTime(time) => {
                        let (mesh, diffusion) = self.mesh_and_diffusion()?;
                        diffusion.momentum_leak(mesh, time)?
                    }
                };
                Some(BodyRig {
                    rig,
                    leak,
                    seconds: self.rig_seconds + t.elapsed().as_secs_f64(),
                })
            }
        };
        Ok(Body {
            mesh: self.mesh,
            labels: self.labels,
            materials,
            energy: self.energy,
            pinned: self.pinned,
            loads: self.loads,
            velocity: self.velocity,
            validation: self.validation,
            rig,
            drives: self.drives,
            actuation: self.actuation,
            contact: self.contact,
        })
    }
}

/// An animation that holds every bone at its rest pose: the rig of a body driven live.
fn still(bones: usize) -> Result<Animation> {
    let tracks = (0..bones)
        .map(|_| Track {
            times: vec![0.0],
            poses: vec![IDENTITY],
            pivot: [0.0; 3],
        })
        .collect();
    Animation::new(tracks, false)
}
