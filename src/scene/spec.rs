//! The serde description of a scene file. Unknown keys are errors (a typo must not be ignored).

use crate::error::{Error, Result, require_finite, require_positive};
use crate::fem::{EnergyModel, Material};
use crate::sim::{MassKind, SimConfig};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub mesh: MeshSpec,
    pub material: MaterialSpec,
    #[serde(default)]
    pub pin: Vec<SelectSpec>,
    #[serde(default)]
    pub force: Vec<ForceSpec>,
    /// Vertex sets driven by a prescribed displacement, then released.
    #[serde(default)]
    pub drive: Vec<DriveSpec>,
    #[serde(default)]
    pub initial: InitialSpec,
    #[serde(default)]
    pub solve: SolveSpec,
    #[serde(default)]
    pub output: OutputSpec,
    /// The subspace of the reduced integrator (read only when `solve.integrator = "reduced"`).
    pub subspace: Option<SubspaceSpec>,
    /// An animated rig: the body follows it, with secondary motion (complementary dynamics).
    pub rig: Option<RigSpec>,
    /// Modal actuation: free-body modes driven by sinusoids (the reduced integrator).
    pub actuation: Option<ActuationSpec>,
    /// A ground plane with friction (the reduced integrator).
    pub contact: Option<ContactSpec>,
    /// `romflex optimize`: what a gait is scored on and searched over.
    pub gait: Option<GaitSpec>,
}

/// `[actuation]`: which free-body displacement modes act as muscles and how they are driven.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuationSpec {
    /// Indices of the free body's displacement modes, the rigid ones skipped (0 = the lowest
    /// deforming mode).
    pub modes: Vec<usize>,
    /// Each mode is scaled so that amplitude 1 strains its most strained tet by this much
    /// (Frobenius norm of ∇D).
    #[serde(default = "default_max_strain")]
    pub max_strain: f64,
    /// The active stiffness γ (Pa); default: the material's shear modulus μ, per tet.
    pub stiffness: Option<f64>,
    /// Active clusters (each fits one rotation of its target); default 1, as the reference.
    #[serde(default = "one_usize")]
    pub clusters: usize,
    /// Per mode, its sinusoids (amplitude, period in seconds, phase in periods).
    #[serde(default)]
    pub signals: Vec<Vec<crate::actuation::Sinusoid>>,
    /// A JSON signal file (what `romflex optimize` writes); replaces `signals`.
    pub gait: Option<PathBuf>,
}

fn default_max_strain() -> f64 {
    0.3
}

/// `[contact]`: a ground plane, Coulomb friction and how many boundary points touch it.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSpec {
    /// A point of the plane; default: the body's lowest vertex along the normal.
    pub point: Option<[f64; 3]>,
    /// The plane's normal (out of the ground); default: against gravity.
    pub normal: Option<[f64; 3]>,
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// Contact points, farthest-point sampled on the boundary.
    #[serde(default = "default_contact_points")]
    pub points: usize,
}

fn default_friction() -> f64 {
    0.8
}

fn default_contact_points() -> usize {
    64
}

/// `[gait]`: the objective (forward travel of the centre of mass × alignment) and the search
/// box of `romflex optimize`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaitSpec {
    /// Forward direction.
    pub direction: [f64; 3],
    /// Steps per rollout; default: solve.steps.
    pub steps: Option<usize>,
    /// Periods searched, seconds.
    #[serde(default = "default_period_range")]
    pub period_range: [f64; 2],
    /// Metres of forward travel a metre of sideways travel costs (default 0, the reference's
    /// objective: sideways travel is free).
    #[serde(default)]
    pub lateral_penalty: f64,
}

fn default_period_range() -> [f64; 2] {
    [0.2, 1.0]
}

/// A rig from a fast_cody / rigrats JSON pair, or bones given here. Its animation drives the
/// body; the simulation adds the secondary motion the rig cannot make (J ᵀ M D u^c = 0).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSpec {
    /// Rig JSON: surface vertices `V`, weights `W`, rest bone transforms `p0` (file units;
    /// `mesh.scale` applies to it too).
    pub fast_cody: Option<PathBuf>,
    /// Animation JSON: `P`, per frame and bone the world transform [R | t].
    pub animation: Option<PathBuf>,
    /// Seconds per animation frame (default `solve.dt`: one frame per step, as fast_cody).
    pub frame_dt: Option<f64>,
    /// Repeat the animation (the last frame blends back into the first; a cycle whose root
    /// travels, like a swim, then jumps back at the wrap).
    #[serde(default, rename = "loop")]
    pub looping: bool,
    /// Bones defined in the scene (instead of `fast_cody`).
    #[serde(default)]
    pub bone: Vec<BoneSpec>,
    /// Momentum-leak weight D = 1 − (diffused boundary indicator); false: D = I.
    #[serde(default = "yes")]
    pub leak: bool,
    /// Diffusion length of D, as a fraction of the mesh diameter.
    #[serde(default = "default_leak_length")]
    pub leak_length: f64,
    /// The diffusion time of D itself, in the mesh's units squared (fast_cody's
    /// `1e-3` on its unit-height meshes), instead of (leak_length × diameter)².
    pub leak_time: Option<f64>,
    /// false: play the rig alone (no secondary motion, nothing else is built).
    #[serde(default = "yes")]
    pub secondary: bool,
}

fn default_leak_length() -> f64 {
    0.05
}

/// A bone: the vertices inside `region` follow it alone; weights elsewhere are harmonic.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoneSpec {
    pub region: AabbSpec,
    /// The point the keys' rotations turn about.
    #[serde(default)]
    pub pivot: [f64; 3],
    pub key: Vec<KeySpec>,
}

/// The bone's transform at `time`: rotation (axis × angle, radians) about the pivot, then
/// translation.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeySpec {
    pub time: f64,
    #[serde(default)]
    pub rotation: [f64; 3],
    #[serde(default)]
    pub translation: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SubspaceKind {
    Skinning,
    Displacement,
    Pod,
    /// A trained neural field (`model`), evaluated at this mesh's vertices.
    Neural,
    /// A trained shape-space field (`model`) at parameters `beta`: its functions on this mesh
    /// are the skinning weights, with no eigensolve (`modes` of them, the lowest Ritz pairs;
    /// omitted: all). Pins are held by constraints (the field's functions are the free body's).
    #[serde(rename = "shape_space")]
    ShapeSpace,
    /// A trained CROM decoder (`model`): nonlinear in its latent, run by the latent-space
    /// integrator on `clusters` sample tets (`modes` is the model's r).
    Crom,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubspaceSpec {
    pub kind: SubspaceKind,
    /// Skinning: weight functions (12 DOFs each); displacement and POD: basis vectors;
    /// neural: the field's k (may be omitted). `"auto"` (skinning, displacement): `romflex
    /// tune` chooses the modes and clusters for `target_error` before the run.
    #[serde(default)]
    pub modes: ModeCount,
    /// With `modes = "auto"`: the trajectory error the chosen subspace must meet on a short
    /// full-space reference (`tune_steps` steps of this scene); default 0.05.
    pub target_error: Option<f64>,
    /// With `modes = "auto"`: also require the median step to take at most this long.
    pub budget_ms: Option<f64>,
    /// With `modes = "auto"`: the length of the reference run (default: min(solve.steps, 60)).
    pub tune_steps: Option<usize>,
    /// `mfem` / `reduced-fem`: where the energy is sampled ("representative": one tet per
    /// cluster carrying its volume, the default; "averaged": the cluster's mean F).
    pub cubature: Option<crate::sim::mixed::CubatureKind>,
    /// Eigenmodes: "basis" (the pins built into the modes, the default) or "constraint" (the
    /// free body's modes held at the pins by linear constraints, for a few pins: a stiff part
    /// at a single pin can then turn about it).
    #[serde(default)]
    pub pins: crate::body::PinHandling,
    /// With drives (mfem / reduced-fem): append each drive's static response, three
    /// directions, to the basis (default true).
    pub drive_response: Option<bool>,
    /// Hold the motion in a plane: the basis's component along this axis is removed (a thin
    /// slab moving as a 2D body; the reduced integrator).
    pub planar: Option<Axis>,
    /// Neural and shape_space: the trained field written by `romflex train` (relative to the
    /// scene file).
    pub model: Option<PathBuf>,
    /// Shape_space: the family parameters of this mesh's shape.
    pub beta: Option<Vec<f64>>,
    /// Shape_space: how the field reaches the mesh: "nodal" (its vertex values, the default)
    /// or "projection" (the P1 functions nearest it in the energy norm; for meshes with slivers).
    pub transfer: Option<crate::shape_space::Transfer>,
    #[serde(default = "default_clusters")]
    pub clusters: usize,
    /// Seed of the k-means++ cluster seeding.
    #[serde(default)]
    pub seed: u64,
    /// Directory of the eigenmode cache (skinning, displacement).
    pub cache: Option<PathBuf>,
    /// How cache entries are stored: "native" or "h5" (feature `hdf5`).
    #[serde(default)]
    pub cache_format: crate::subspace::cache::CacheFormat,
    /// POD: steps of the full-space run on this scene whose displacements are the snapshots
    /// (default: `solve.steps`).
    pub snapshot_steps: Option<usize>,
    /// POD: training scenes on the same mesh (and rig) whose full-space runs are the snapshots,
    /// instead of this scene's own run, so that the subspace is tested out of sample (relative
    /// to this scene file; each runs for its own `solve.steps`).
    #[serde(default)]
    pub snapshot_scenes: Vec<PathBuf>,
    /// POD: the lowest displacement eigenmodes (rig-orthogonal with a rig) added to the POD
    /// vectors, so that the free vibrations keep their frequencies (see
    /// [`crate::body::Body::pod_subspace`]); default 0.
    #[serde(default)]
    pub vibration_modes: usize,
}

fn default_clusters() -> usize {
    100
}

/// `subspace.modes`: a count, or `"auto"` (chosen by [`crate::tune`] before a run).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeCount {
    Count(usize),
    Auto,
}

impl Default for ModeCount {
    /// No count given (a neural field's k is read from its file).
    fn default() -> Self {
        ModeCount::Count(0)
    }
}

impl ModeCount {
    /// The count; an error for `"auto"`, which a run resolves first ([`crate::tune::resolve_auto`]).
    pub fn count(self) -> Result<usize> {
        match self {
            ModeCount::Count(m) => Ok(m),
            ModeCount::Auto => Err(Error::param(
                "subspace.modes",
                "\"auto\" is chosen by tune before a run (romflex::tune::resolve_auto)",
            )),
        }
    }
}

impl Serialize for ModeCount {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            ModeCount::Count(m) => s.serialize_u64(*m as u64),
            ModeCount::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> Deserialize<'de> for ModeCount {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = ModeCount;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a mode count or \"auto\"")
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<ModeCount, E> {
                usize::try_from(v)
                    .map(ModeCount::Count)
                    .map_err(|_| E::custom(format!("{v} modes is too many")))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<ModeCount, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("a mode count cannot be negative ({v})")))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<ModeCount, E> {
                match v {
                    "auto" => Ok(ModeCount::Auto),
                    _ => Err(E::custom(format!(
                        "expected a mode count or \"auto\", got \"{v}\""
                    ))),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    Full,
    /// Local-global clustered ARAP (Fast Complementary Dynamics).
    Reduced,
    /// Subspace mixed FEM ([`crate::sim::mixed`]).
    Mfem,
    /// Standard reduced FEM, Newton on Ψ(F(z)) on the mixed integrator's cubature (its baseline).
    ReducedFem,
}

impl Integrator {
    /// The mixed integrator's formulation, for the two that share its cubature.
    pub fn mixed_formulation(self) -> Option<crate::sim::mixed::Formulation> {
        use crate::sim::mixed::Formulation;
        match self {
            Integrator::Mfem => Some(Formulation::Mixed),
            Integrator::ReducedFem => Some(Formulation::Standard),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSpec {
    /// A mesh file (.mesh, .msh, .node/.ele), relative to the scene file.
    pub path: Option<PathBuf>,
    #[serde(rename = "box")]
    pub box_: Option<BoxSpec>,
    pub cylinder: Option<CylinderSpec>,
    /// A tapered, curled cylinder along x (the demo's tail).
    pub tail: Option<TailSpec>,
    /// A member of a trained shape-space field's family, meshed by the crate.
    pub shape: Option<ShapeMeshSpec>,
    /// Flip inverted tets instead of rejecting the mesh.
    #[serde(default)]
    pub reorient: bool,
    /// Uniform scale applied to the rest positions after loading.
    #[serde(default = "one")]
    pub scale: f64,
    /// Tets whose centroid lies in any of these boxes (after scaling) are removed: holes and
    /// cuts in a shape, e.g. to test a neural subspace on a changed geometry.
    #[serde(default)]
    pub carve: Vec<AabbSpec>,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub size: [f64; 3],
    pub cells: [usize; 3],
}

/// `[mesh.shape]`: the member β of the family a shape-space model was trained on.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeMeshSpec {
    /// The model file (relative to the scene file); its family is what gets meshed.
    pub model: PathBuf,
    pub beta: Vec<f64>,
    /// Cells along the member's longest side.
    pub cells: usize,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderSpec {
    pub radius: f64,
    pub length: f64,
    /// [cells along the axis, cells across the radius]
    pub cells: [usize; 2],
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TailSpec {
    pub length: f64,
    pub base_radius: f64,
    pub tip_radius: f64,
    /// Radians the centreline turns upwards (+z) over the length.
    #[serde(default)]
    pub curl: f64,
    /// [cells along the axis, cells across the radius]
    pub cells: [usize; 2],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    pub model: EnergyModel,
    pub youngs: f64,
    pub poisson: f64,
    pub density: f64,
    /// A text file with one `youngs poisson density` line per tet (overrides the defaults).
    pub per_tet: Option<PathBuf>,
    /// Region rules applied in order after `per_tet`.
    #[serde(default)]
    pub region: Vec<RegionSpec>,
}

/// Tets whose centroid lies in the box, or whose file label equals `label`, get the given values.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    #[serde(rename = "box")]
    pub box_: Option<AabbSpec>,
    pub label: Option<i32>,
    pub youngs: Option<f64>,
    pub poisson: Option<f64>,
    pub density: Option<f64>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AabbSpec {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl AabbSpec {
    /// Whether p lies in the box (boundary included).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|d| self.min[d] <= p[d] && p[d] <= self.max[d])
    }

    /// Finite corners with min ≤ max; `ctx` names the box in errors.
    pub fn validate(&self, ctx: &str) -> Result<()> {
        for d in 0..3 {
            require_finite(&format!("{ctx}.min"), self.min[d])?;
            require_finite(&format!("{ctx}.max"), self.max[d])?;
            if self.min[d] > self.max[d] {
                return Err(Error::param(ctx, "min must not exceed max"));
            }
        }
        Ok(())
    }
}

/// Vertices with coordinate `axis` ≤ `below` and/or ≥ `above` (plus a tolerance of 1e-9 of the
/// mesh size, so `below = 0.0` catches the face at 0 exactly).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectSpec {
    pub axis: Option<Axis>,
    pub below: Option<f64>,
    pub above: Option<f64>,
    /// Or a ball: the vertices within `radius` of `center` (after `mesh.scale`).
    pub center: Option<[f64; 3]>,
    pub radius: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl SelectSpec {
    /// A ball (`center`, `radius`) or a half-space (`axis`, `below`/`above`); `ctx` names it.
    pub fn validate(&self, ctx: &str) -> Result<()> {
        let p = self;
        match (p.center, p.radius) {
            (Some(c), Some(r)) => {
                if p.axis.is_some() || p.below.is_some() || p.above.is_some() {
                    return Err(Error::param(
                        ctx,
                        "a ball (center, radius) or a half-space (axis, below/above), not both",
                    ));
                }
                for (d, v) in c.iter().enumerate() {
                    require_finite(&format!("{ctx}.center[{d}]"), *v)?;
                }
                require_positive(&format!("{ctx}.radius"), r)?;
            }
            (None, None) => {
                if p.axis.is_none() {
                    return Err(Error::param(ctx, "needs `axis` (or `center` and `radius`)"));
                }
                check_select(ctx, p.below, p.above)?;
            }
            _ => {
                return Err(Error::param(ctx, "a ball needs both `center` and `radius`"));
            }
        }
        Ok(())
    }
}

impl Axis {
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// A vertex set pulled by stiff springs toward rest + a displacement interpolated between
/// keyframes (seconds), removed after `release` (default: the last keyframe's time).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSpec {
    pub select: SelectSpec,
    pub keyframes: Vec<KeyframeSpec>,
    pub release: Option<f64>,
    /// Spring stiffness per vertex, N/m (default: 10⁴ × the largest Young's modulus among the
    /// driven vertices' tets × the mean edge length of those tets, so the springs give way
    /// 10⁻⁴ of what the body does).
    pub stiffness: Option<f64>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeSpec {
    pub time: f64,
    pub displacement: [f64; 3],
}

/// A constant force: `total` newtons spread evenly over the selected vertices.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceSpec {
    pub axis: Axis,
    pub below: Option<f64>,
    pub above: Option<f64>,
    pub total: [f64; 3],
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialSpec {
    /// Uniform initial velocity (m/s).
    pub velocity: Option<[f64; 3]>,
    /// Initial spin (rad/s) about the centroid of the rest shape.
    pub angular_velocity: Option<[f64; 3]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SolveKind {
    Dynamic,
    Static,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolveSpec {
    #[serde(default = "dynamic")]
    pub kind: SolveKind,
    #[serde(default = "default_dt")]
    pub dt: f64,
    #[serde(default = "default_steps")]
    pub steps: usize,
    #[serde(default = "default_gravity")]
    pub gravity: [f64; 3],
    #[serde(default = "lumped")]
    pub mass: MassKind,
    #[serde(default)]
    pub rayleigh_alpha: f64,
    #[serde(default)]
    pub rayleigh_beta: f64,
    /// Newton decrement tolerance, relative to the first iterate of each solve.
    #[serde(default = "default_tol")]
    pub tol: f64,
    #[serde(default = "default_iters")]
    pub max_iters: usize,
    #[serde(default = "full")]
    pub integrator: Integrator,
    /// Anderson acceleration depth of the reduced local-global iteration (0 = plain).
    #[serde(default = "default_anderson")]
    pub anderson: usize,
    /// Reduced: finish a step by Newton when local-global would not converge within the cap.
    #[serde(default = "yes")]
    pub newton_finish: bool,
    /// Reduced: "constant" (one rotation per cluster) or "linear" (a rotation varying linearly
    /// over each cluster, for clusters that bend; [`crate::sim::rotation_field`]).
    #[serde(default)]
    pub cluster_rotations: crate::sim::ClusterRotations,
    /// mfem: the step's system matrix, "auto" (the default), "exact" or "incremental"
    /// ([`crate::sim::mixed::MixedHessian`]).
    #[serde(default)]
    pub mfem_hessian: crate::sim::mixed::MixedHessian,
}

fn yes() -> bool {
    true
}

fn default_anderson() -> usize {
    5
}

fn full() -> Integrator {
    Integrator::Full
}

fn dynamic() -> SolveKind {
    SolveKind::Dynamic
}
fn default_dt() -> f64 {
    0.01
}
fn default_steps() -> usize {
    100
}
fn default_gravity() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}
fn lumped() -> MassKind {
    MassKind::Lumped
}
fn default_tol() -> f64 {
    1e-8
}
fn default_iters() -> usize {
    50
}

impl Default for SolveSpec {
    fn default() -> Self {
        toml::from_str("").expect("all solve fields have defaults")
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputFormat {
    Vtu,
    Obj,
    Mesh,
    H5,
    /// One PNG picture per written frame (the software renderer).
    Png,
    /// One animated GIF of the written frames.
    Gif,
    /// One glTF binary (`motion.glb`) of the boundary surface, frames as morph targets.
    Gltf,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Output directory, relative to the current directory.
    #[serde(default = "default_dir")]
    pub dir: PathBuf,
    #[serde(default = "default_formats")]
    pub formats: Vec<OutputFormat>,
    /// Write a frame every this many steps (frame 0 and the last step are always written).
    #[serde(default = "one_usize")]
    pub every: usize,
    /// Pictures and glTF show this OBJ surface (with texture coordinates; in the mesh file's
    /// units, scaled with it) carried by the tet mesh, instead of the mesh's boundary.
    pub surface: Option<PathBuf>,
    /// The PNG the `surface` is painted with (in glTF).
    pub texture: Option<PathBuf>,
}

fn default_dir() -> PathBuf {
    PathBuf::from("out")
}
fn default_formats() -> Vec<OutputFormat> {
    vec![OutputFormat::Vtu]
}
fn one_usize() -> usize {
    1
}

impl Default for OutputSpec {
    fn default() -> Self {
        toml::from_str("").expect("all output fields have defaults")
    }
}

fn check_select(ctx: &str, below: Option<f64>, above: Option<f64>) -> Result<()> {
    if below.is_none() && above.is_none() {
        return Err(Error::param(ctx, "needs `below` or `above`"));
    }
    for (k, v) in [("below", below), ("above", above)] {
        if let Some(v) = v {
            require_finite(&format!("{ctx}.{k}"), v)?;
        }
    }
    Ok(())
}

impl SceneSpec {
    /// `[actuation]`, `[contact]` and `[gait]`: values, and the integrator they need.
    fn validate_locomotion(&self) -> Result<()> {
        if let Some(a) = &self.actuation {
            if a.modes.is_empty() {
                return Err(Error::param("actuation.modes", "choose at least one mode"));
            }
            require_positive("actuation.max_strain", a.max_strain)?;
            if let Some(g) = a.stiffness {
                require_positive("actuation.stiffness", g)?;
            }
            if a.clusters == 0 {
                return Err(Error::param("actuation.clusters", "must be ≥ 1"));
            }
            if !a.signals.is_empty() && a.signals.len() != a.modes.len() {
                return Err(Error::param(
                    "actuation.signals",
                    format!("{} signals for {} modes", a.signals.len(), a.modes.len()),
                ));
            }
            crate::actuation::Signal {
                modes: a.signals.clone(),
            }
            .validate("actuation.signals")?;
        }
        if let Some(c) = &self.contact {
            require_finite("contact.friction", c.friction)?;
            if c.friction < 0.0 {
                return Err(Error::param("contact.friction", "must be ≥ 0"));
            }
            if c.points == 0 {
                return Err(Error::param("contact.points", "must be ≥ 1"));
            }
            for (name, v) in [("contact.point", c.point), ("contact.normal", c.normal)] {
                if let Some(v) = v {
                    for x in v {
                        require_finite(name, x)?;
                    }
                }
            }
        }
        if let Some(g) = &self.gait {
            let len = g.direction.iter().map(|d| d * d).sum::<f64>().sqrt();
            if !(len.is_finite() && len > 0.0) {
                return Err(Error::param(
                    "gait.direction",
                    "must be finite and non-zero",
                ));
            }
            let [lo, hi] = g.period_range;
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo) {
                return Err(Error::param(
                    "gait.period_range",
                    format!("must be 0 < min ≤ max seconds, got [{lo}, {hi}]"),
                ));
            }
            if g.steps == Some(0) {
                return Err(Error::param("gait.steps", "must be ≥ 1"));
            }
            require_finite("gait.lateral_penalty", g.lateral_penalty)?;
            if g.lateral_penalty < 0.0 {
                return Err(Error::param("gait.lateral_penalty", "must be ≥ 0"));
            }
            if self.actuation.is_none() {
                return Err(Error::param("gait", "a gait needs an [actuation] section"));
            }
        }
        let needs_reduced = self.actuation.is_some() || self.contact.is_some();
        if needs_reduced && self.solve.integrator != Integrator::Reduced {
            return Err(Error::param(
                "solve.integrator",
                "[actuation] and [contact] run in the local-global reduced integrator \
                 (integrator = \"reduced\")",
            ));
        }
        if needs_reduced && (self.rig.is_some() || !self.drive.is_empty()) {
            return Err(Error::param(
                "actuation",
                "[actuation] and [contact] do not combine with a rig or drives",
            ));
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<()> {
        let m = &self.mesh;
        let sources = m.path.is_some() as u8
            + m.box_.is_some() as u8
            + m.cylinder.is_some() as u8
            + m.tail.is_some() as u8
            + m.shape.is_some() as u8;
        if sources != 1 {
            return Err(Error::param(
                "mesh",
                "give exactly one of `path`, `box`, `cylinder`, `tail` or `shape`",
            ));
        }
        if m.shape.as_ref().is_some_and(|s| s.cells == 0) {
            return Err(Error::param("mesh.shape.cells", "must be ≥ 1"));
        }
        require_positive("mesh.scale", m.scale)?;
        for (i, b) in m.carve.iter().enumerate() {
            b.validate(&format!("mesh.carve[{i}]"))?;
        }
        Material {
            youngs: self.material.youngs,
            poisson: self.material.poisson,
            density: self.material.density,
        }
        .validated("material.")?;
        for (i, r) in self.material.region.iter().enumerate() {
            let ctx = format!("material.region[{i}]");
            if r.box_.is_some() == r.label.is_some() {
                return Err(Error::param(&ctx, "give exactly one of `box` or `label`"));
            }
            if let Some(b) = r.box_ {
                b.validate(&format!("{ctx}.box"))?;
            }
            Material {
                youngs: r.youngs.unwrap_or(self.material.youngs),
                poisson: r.poisson.unwrap_or(self.material.poisson),
                density: r.density.unwrap_or(self.material.density),
            }
            .validated(&format!("{ctx}."))?;
        }
        for (i, p) in self.pin.iter().enumerate() {
            p.validate(&format!("pin[{i}]"))?;
        }
        for (i, d) in self.drive.iter().enumerate() {
            let ctx = format!("drive[{i}]");
            d.select.validate(&format!("{ctx}.select"))?;
            if d.keyframes.is_empty() {
                return Err(Error::param(
                    format!("{ctx}.keyframes"),
                    "needs at least one keyframe",
                ));
            }
            for (j, k) in d.keyframes.iter().enumerate() {
                require_finite(&format!("{ctx}.keyframes[{j}].time"), k.time)?;
                for (c, v) in k.displacement.iter().enumerate() {
                    require_finite(&format!("{ctx}.keyframes[{j}].displacement[{c}]"), *v)?;
                }
            }
            if let Some(r) = d.release {
                require_finite(&format!("{ctx}.release"), r)?;
            }
            if let Some(k) = d.stiffness {
                require_positive(&format!("{ctx}.stiffness"), k)?;
            }
        }
        for (i, f) in self.force.iter().enumerate() {
            check_select(&format!("force[{i}]"), f.below, f.above)?;
            for (d, v) in f.total.iter().enumerate() {
                require_finite(&format!("force[{i}].total[{d}]"), *v)?;
            }
        }
        for (name, v) in [
            ("initial.velocity", self.initial.velocity),
            ("initial.angular_velocity", self.initial.angular_velocity),
        ] {
            if let Some(v) = v {
                for x in v {
                    require_finite(name, x)?;
                }
            }
        }
        self.validate_locomotion()?;
        self.sim_config().validate()?;
        if self.solve.kind == SolveKind::Dynamic && self.solve.steps == 0 {
            return Err(Error::param("solve.steps", "must be ≥ 1"));
        }
        if self.solve.kind == SolveKind::Static && self.pin.is_empty() {
            return Err(Error::param(
                "pin",
                "a static solve needs at least one [[pin]]",
            ));
        }
        if self.solve.integrator == Integrator::Reduced && !self.rig_only() {
            let Some(sub) = &self.subspace else {
                return Err(Error::param(
                    "subspace",
                    "the reduced integrator needs a [subspace] section",
                ));
            };
            // CROM's latent integrator evaluates any energy on its sample tets.
            if self.material.model != EnergyModel::Arap && sub.kind != SubspaceKind::Crom {
                return Err(Error::param(
                    "material.model",
                    "the reduced integrator simulates ARAP (set model = \"arap\")",
                ));
            }
            if self.solve.kind == SolveKind::Static {
                return Err(Error::param(
                    "solve.kind",
                    "the reduced integrator is dynamic only",
                ));
            }
            if self.solve.rayleigh_beta != 0.0 {
                return Err(Error::param(
                    "solve.rayleigh_beta",
                    "the reduced integrator supports mass-proportional damping only",
                ));
            }
            let trained = matches!(
                sub.kind,
                SubspaceKind::Neural | SubspaceKind::ShapeSpace | SubspaceKind::Crom
            );
            match sub.modes {
                ModeCount::Count(0) if !trained => {
                    return Err(Error::param("subspace.modes", "must be ≥ 1"));
                }
                ModeCount::Auto
                    if !matches!(
                        sub.kind,
                        SubspaceKind::Skinning | SubspaceKind::Displacement
                    ) =>
                {
                    return Err(Error::param(
                        "subspace.modes",
                        "\"auto\" chooses eigenmode subspaces (skinning or displacement)",
                    ));
                }
                _ => {}
            }
            let auto = sub.modes == ModeCount::Auto;
            for (name, given) in [
                ("subspace.target_error", sub.target_error),
                ("subspace.budget_ms", sub.budget_ms),
                ("subspace.tune_steps", sub.tune_steps.map(|s| s as f64)),
            ] {
                if let Some(v) = given {
                    if !auto {
                        return Err(Error::param(name, "is read only with modes = \"auto\""));
                    }
                    require_positive(name, v)?;
                }
            }
            if sub.model.is_some() != trained {
                return Err(Error::param(
                    "subspace.model",
                    "kind = \"neural\", \"shape_space\" and \"crom\" need a model file, and only they take one",
                ));
            }
            if sub.beta.is_some() != (sub.kind == SubspaceKind::ShapeSpace) {
                return Err(Error::param(
                    "subspace.beta",
                    "kind = \"shape_space\" needs the shape's parameters, and only it takes them",
                ));
            }
            if sub.transfer.is_some() && sub.kind != SubspaceKind::ShapeSpace {
                return Err(Error::param(
                    "subspace.transfer",
                    "only kind = \"shape_space\" carries a field onto the mesh",
                ));
            }
            if sub.clusters == 0 {
                return Err(Error::param("subspace.clusters", "must be ≥ 1"));
            }
            if sub.snapshot_steps.is_some() && sub.kind != SubspaceKind::Pod {
                return Err(Error::param(
                    "subspace.snapshot_steps",
                    "applies to kind = \"pod\" only",
                ));
            }
            if sub.cache_format == crate::subspace::cache::CacheFormat::H5
                && !cfg!(feature = "hdf5")
            {
                return Err(Error::param(
                    "subspace.cache_format",
                    "`h5` needs romflex built with the `hdf5` feature",
                ));
            }
            if sub.pins == crate::body::PinHandling::Constraint
                && (self.rig.is_some()
                    || !matches!(
                        sub.kind,
                        SubspaceKind::Skinning
                            | SubspaceKind::Displacement
                            | SubspaceKind::ShapeSpace
                    ))
            {
                return Err(Error::param(
                    "subspace.pins",
                    "\"constraint\" applies to eigenmode subspaces without a rig",
                ));
            }
            if sub.snapshot_steps == Some(0) {
                return Err(Error::param("subspace.snapshot_steps", "must be ≥ 1"));
            }
        }
        if let Some(formulation) = self.solve.integrator.mixed_formulation() {
            let name = format!("{formulation:?}").to_lowercase();
            let sub = self.subspace.as_ref().ok_or_else(|| {
                Error::param(
                    "subspace",
                    format!("the {name} integrator needs a [subspace]"),
                )
            })?;
            if !matches!(
                sub.kind,
                SubspaceKind::Skinning | SubspaceKind::Displacement
            ) {
                return Err(Error::param(
                    "subspace.kind",
                    "mfem and reduced-fem run in eigenmode subspaces (skinning or displacement)",
                ));
            }
            if matches!(sub.modes, ModeCount::Count(0) | ModeCount::Auto) {
                return Err(Error::param(
                    "subspace.modes",
                    "mfem and reduced-fem need a mode count ≥ 1",
                ));
            }
            if sub.clusters == 0 {
                return Err(Error::param("subspace.clusters", "must be ≥ 1"));
            }
            if self.rig.is_some() {
                return Err(Error::param(
                    "rig",
                    "mfem and reduced-fem do not simulate rigs yet (use integrator = \"reduced\")",
                ));
            }
            if self.material.model == EnergyModel::Linear {
                return Err(Error::param(
                    "material.model",
                    "mixed FEM needs a nonlinear energy of the stretch",
                ));
            }
            if self.solve.kind == SolveKind::Static || self.solve.rayleigh_beta != 0.0 {
                return Err(Error::param(
                    "solve",
                    "mfem and reduced-fem are dynamic, with mass-proportional damping only",
                ));
            }
        } else if self.subspace.as_ref().is_some_and(|s| s.cubature.is_some()) {
            return Err(Error::param(
                "subspace.cubature",
                "is read by integrator = \"mfem\" or \"reduced-fem\" only",
            ));
        }
        if self.drive.is_empty()
            && self
                .subspace
                .as_ref()
                .is_some_and(|s| s.drive_response.is_some())
        {
            return Err(Error::param(
                "subspace.drive_response",
                "is read only when the scene has a [[drive]]",
            ));
        }
        if let Some(rig) = &self.rig {
            self.validate_rig(rig)?;
        }
        if self.output.surface.is_some() != self.output.texture.is_some() {
            return Err(Error::param(
                "output.surface",
                "a render surface and its texture are given together",
            ));
        }
        if self.output.every == 0 {
            return Err(Error::param("output.every", "must be ≥ 1"));
        }
        if self.output.formats.contains(&OutputFormat::H5) && !cfg!(feature = "hdf5") {
            return Err(Error::param(
                "output.formats",
                "`h5` needs romflex built with the `hdf5` feature",
            ));
        }
        Ok(())
    }

    /// The scene plays a rig without secondary motion: no integrator runs.
    pub fn rig_only(&self) -> bool {
        self.rig.as_ref().is_some_and(|r| !r.secondary)
    }

    fn validate_rig(&self, rig: &RigSpec) -> Result<()> {
        match (&rig.fast_cody, &rig.animation, rig.bone.is_empty()) {
            (Some(_), Some(_), true) => {}
            (None, None, false) => {}
            (Some(_), None, _) | (None, Some(_), _) => {
                return Err(Error::param(
                    "rig",
                    "`fast_cody` and `animation` go together",
                ));
            }
            _ => {
                return Err(Error::param(
                    "rig",
                    "give either `fast_cody` + `animation` or [[rig.bone]] entries",
                ));
            }
        }
        if let Some(f) = rig.frame_dt {
            require_positive("rig.frame_dt", f)?;
        }
        require_positive("rig.leak_length", rig.leak_length)?;
        if let Some(t) = rig.leak_time {
            require_positive("rig.leak_time", t)?;
        }
        for (i, b) in rig.bone.iter().enumerate() {
            let ctx = format!("rig.bone[{i}]");
            for d in 0..3 {
                require_finite(&format!("{ctx}.region"), b.region.min[d])?;
                require_finite(&format!("{ctx}.region"), b.region.max[d])?;
                require_finite(&format!("{ctx}.pivot"), b.pivot[d])?;
            }
            if b.key.is_empty() {
                return Err(Error::param(&ctx, "needs at least one [[rig.bone.key]]"));
            }
            for (j, k) in b.key.iter().enumerate() {
                let kc = format!("{ctx}.key[{j}]");
                require_finite(&format!("{kc}.time"), k.time)?;
                for d in 0..3 {
                    require_finite(&format!("{kc}.rotation"), k.rotation[d])?;
                    require_finite(&format!("{kc}.translation"), k.translation[d])?;
                }
                if j > 0 && k.time <= b.key[j - 1].time {
                    return Err(Error::param(&kc, "key times must increase"));
                }
            }
        }
        if !self.pin.is_empty() {
            return Err(Error::param(
                "pin",
                "a rigged body is driven by its rig: pins are not supported with [rig]",
            ));
        }
        if self.solve.kind == SolveKind::Static {
            return Err(Error::param("solve.kind", "a rig needs a dynamic solve"));
        }
        if rig.secondary && self.solve.mass != MassKind::Lumped {
            return Err(Error::param(
                "solve.mass",
                "complementary dynamics uses the lumped mass (the rig-orthogonal modes are \
                 orthogonal in it)",
            ));
        }
        if rig.secondary
            && self.solve.integrator == Integrator::Reduced
            && self.subspace.as_ref().is_some_and(|s| {
                !matches!(
                    s.kind,
                    SubspaceKind::Skinning | SubspaceKind::Displacement | SubspaceKind::Pod
                )
            })
        {
            return Err(Error::param(
                "subspace.kind",
                "a rig's secondary motion lives in rig-orthogonal eigenmodes (kind = \
                 \"skinning\" or \"displacement\") or in POD of complementary motion (kind = \
                 \"pod\")",
            ));
        }
        Ok(())
    }

    pub fn sim_config(&self) -> SimConfig {
        let s = &self.solve;
        SimConfig {
            dt: s.dt,
            gravity: s.gravity,
            mass: s.mass,
            rayleigh_alpha: s.rayleigh_alpha,
            rayleigh_beta: s.rayleigh_beta,
            newton_tol: s.tol,
            max_newton_iters: s.max_iters,
            anderson_depth: s.anderson,
            newton_finish: s.newton_finish,
            cluster_rotations: s.cluster_rotations,
        }
    }
}
