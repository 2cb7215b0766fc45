//! Turns a scene description into the concrete inputs of a simulator: mesh, per-tet
//! materials, pinned vertices, loads and initial velocities.

use super::{RigSpec, Scene, SelectSpec, spec::Axis};
use crate::body::{Body, BodyBuilder, Leak};
use crate::error::{Error, Location, Result};
use crate::fem::{Material, MaterialField};
use crate::mesh::io::{LoadedMesh, load_mesh};
use crate::mesh::{TetMesh, ValidationOptions, generate, validate};
use crate::rig::animation::pivot_rotation;
use crate::rig::{Animation, Track, fast_cody};
use crate::sim::{Drive, Keyframe};
use faer::Mat;
use std::path::Path;

/// A vertex selection: by coordinate threshold, or a ball.
pub enum Selector {
    Threshold {
        axis: Axis,
        below: Option<f64>,
        above: Option<f64>,
    },
    Ball {
        center: [f64; 3],
        radius: f64,
    },
}

impl Selector {
    /// A validated spec's selection (a ball when it has a centre).
    pub fn from_spec(s: &SelectSpec) -> Self {
        match (s.center, s.radius, s.axis) {
            (Some(center), Some(radius), _) => Selector::Ball { center, radius },
            (_, _, axis) => Selector::Threshold {
                axis: axis.expect("validated: a threshold selection has an axis"),
                below: s.below,
                above: s.above,
            },
        }
    }

    /// Vertices with x_axis ≤ below + tol and x_axis ≥ above − tol, or within the ball (+ tol).
    pub fn select(&self, mesh: &TetMesh) -> Vec<bool> {
        let tol = 1e-9 * mesh.diameter();
        mesh.vertices
            .iter()
            .map(|p| match *self {
                Selector::Threshold { axis, below, above } => {
                    let d = axis.index();
                    below.is_none_or(|b| p[d] <= b + tol) && above.is_none_or(|a| p[d] >= a - tol)
                }
                Selector::Ball { center, radius } => {
                    let d2: f64 = (0..3).map(|d| (p[d] - center[d]).powi(2)).sum();
                    d2.sqrt() <= radius + tol
                }
            })
            .collect()
    }
}

/// Builds the inputs of `scene`. Errors name the scene file, except parse errors inside a mesh
/// or material file, which name that file and line.
pub fn prepare(scene: &Scene) -> Result<Body> {
    prepare_inner(scene).map_err(|e| match e {
        Error::InvalidParameter { name, msg } => Error::Scene {
            file: scene.file.clone(),
            msg: format!("invalid `{name}`: {msg}"),
        },
        e @ (Error::Io { .. } | Error::InvalidMesh { .. } | Error::Unsupported(_)) => {
            Error::Scene {
                file: scene.file.clone(),
                msg: e.to_string(),
            }
        }
        e => e,
    })
}

fn prepare_inner(scene: &Scene) -> Result<Body> {
    let spec = &scene.spec;
    let opts = ValidationOptions {
        reorient: spec.mesh.reorient,
    };
    let (
        LoadedMesh {
            mut mesh, labels, ..
        },
        validation,
    ) = if let Some(p) = &spec.mesh.path {
        load_mesh(&scene.resolve(p), opts)?
    } else {
        let mut mesh = if let Some(b) = spec.mesh.box_ {
            generate::box_mesh(b.size, b.cells)?
        } else if let Some(c) = spec.mesh.cylinder {
            generate::cylinder_mesh(c.radius, c.length, c.cells)?
        } else if let Some(shape) = &spec.mesh.shape {
            let field = crate::shape_space::load_field(&shape.model)?;
            crate::shape_space::LoadedFamily::of_model(&field, &shape.model)?
                .mesh(&shape.beta, shape.cells)?
        } else {
            let t = spec.mesh.tail.expect("validated: one mesh source");
            generate::tail_mesh(t.length, t.base_radius, t.tip_radius, t.curl, t.cells)?
        };
        let report = validate(&mut mesh, opts)?;
        (
            LoadedMesh {
                mesh,
                labels: None,
                tet_locations: None,
            },
            report,
        )
    };
    if spec.mesh.scale != 1.0 {
        let s = spec.mesh.scale;
        mesh.map_vertices(|p| p.map(|c| c * s));
    }
    let (mesh, labels) = carve(scene, mesh, labels)?;
    let materials = materials(scene, &mesh, labels.as_deref())?;

    let n = mesh.num_vertices();
    let mut pinned = vec![false; n];
    for (i, p) in spec.pin.iter().enumerate() {
        let sel = Selector::from_spec(p).select(&mesh);
        if !sel.iter().any(|&s| s) {
            return Err(Error::Scene {
                file: scene.file.clone(),
                msg: format!("pin[{i}] selects no vertex"),
            });
        }
        pinned.iter_mut().zip(sel).for_each(|(a, b)| *a |= b);
    }
    if pinned.iter().all(|&p| p) {
        return Err(Error::Scene {
            file: scene.file.clone(),
            msg: "the pins select every vertex".into(),
        });
    }
    let mut loads = vec![0.0; 3 * n];
    for (i, f) in spec.force.iter().enumerate() {
        let sel = Selector::Threshold {
            axis: f.axis,
            below: f.below,
            above: f.above,
        }
        .select(&mesh);
        let count = sel.iter().filter(|&&s| s).count();
        if count == 0 {
            return Err(Error::Scene {
                file: scene.file.clone(),
                msg: format!("force[{i}] selects no vertex"),
            });
        }
        for (v, _) in sel.iter().enumerate().filter(|(_, s)| **s) {
            for d in 0..3 {
                loads[3 * v + d] += f.total[d] / count as f64;
            }
        }
    }
    let mut velocity = vec![0.0; 3 * n];
    if spec.initial.velocity.is_some() || spec.initial.angular_velocity.is_some() {
        let lin = spec.initial.velocity.unwrap_or([0.0; 3]);
        let w = spec.initial.angular_velocity.unwrap_or([0.0; 3]);
        let c = centroid(&mesh);
        for (v, p) in mesh.vertices.iter().enumerate() {
            let r = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let wxr = [
                w[1] * r[2] - w[2] * r[1],
                w[2] * r[0] - w[0] * r[2],
                w[0] * r[1] - w[1] * r[0],
            ];
            for d in 0..3 {
                velocity[3 * v + d] = lin[d] + wxr[d];
            }
        }
    }
    let materials_youngs = materials.youngs();
    let materials_copy = (spec.actuation.is_some()).then(|| materials.clone());
    let pinned_mask = pinned.clone();
    let mut builder = BodyBuilder::from_loaded(
        LoadedMesh {
            mesh,
            labels,
            tet_locations: None,
        },
        validation,
    )
    .materials(materials)?
    .energy(spec.material.model)
    .pinned(pinned)?
    .loads(loads)?
    .velocity(velocity)?;
    let rig_start = std::time::Instant::now();
    if let Some(r) = &spec.rig {
        let (weights, animation) = read_rig(scene, &mut builder, r)?;
        let leak = if !r.secondary || !r.leak {
            Leak::Off
        } else {
            Leak::DiffusionTime(
                r.leak_time
                    .unwrap_or((r.leak_length * builder.mesh().diameter()).powi(2)),
            )
        };
        builder = builder.rig(weights, Some(animation), leak)?;
    }
    let drives = drives(scene, builder.mesh(), &materials_youngs, &pinned_mask)?;
    builder = builder.drives(drives)?;
    if let Some(a) = &spec.actuation {
        let field = materials_copy.as_ref().expect("kept for the actuation");
        let act = actuation(scene, builder.mesh(), field, a)?;
        builder = builder.actuation(act)?;
    }
    if let Some(c) = &spec.contact {
        let contact = contact(builder.mesh(), c, spec.solve.gravity)?;
        builder = builder.contact(contact)?;
    }
    let mut body = builder.build()?;
    if let Some(r) = &mut body.rig {
        // Reading and carrying the weights as well as what the builder timed (D).
        r.seconds = rig_start.elapsed().as_secs_f64();
    }
    Ok(body)
}

/// The scene's driven vertex sets. A vertex cannot be pinned and driven; the default spring
/// stiffness is 10⁴ × the stiffest E among the driven vertices' tets × those tets' mean edge
/// length (a spring that gives way 10⁻⁴ of what the material around it does).
fn drives(scene: &Scene, mesh: &TetMesh, youngs: &[f64], pinned: &[bool]) -> Result<Vec<Drive>> {
    let err = |msg: String| Error::Scene {
        file: scene.file.clone(),
        msg,
    };
    let mut out = Vec::new();
    for (i, d) in scene.spec.drive.iter().enumerate() {
        let sel = Selector::from_spec(&d.select).select(mesh);
        let vertices: Vec<usize> = (0..sel.len()).filter(|&v| sel[v]).collect();
        if vertices.is_empty() {
            return Err(err(format!("drive[{i}] selects no vertex")));
        }
        let both = vertices.iter().filter(|&&v| pinned[v]).count();
        if both > 0 {
            return Err(err(format!(
                "drive[{i}] selects {both} pinned vertices: a vertex is pinned or driven, not both"
            )));
        }
        let stiffness = match d.stiffness {
            Some(k) => k,
            None => {
                let (mut e_max, mut edges, mut count) = (0.0f64, 0.0, 0usize);
                for (t, tet) in mesh.tets.iter().enumerate() {
                    if !tet.iter().any(|&v| sel[v as usize]) {
                        continue;
                    }
                    e_max = e_max.max(youngs[t]);
                    for a in 0..4 {
                        for b in a + 1..4 {
                            let (p, q) = (
                                mesh.vertices[tet[a] as usize],
                                mesh.vertices[tet[b] as usize],
                            );
                            edges += (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f64>().sqrt();
                            count += 1;
                        }
                    }
                }
                1e4 * e_max * edges / count.max(1) as f64
            }
        };
        let keyframes = d
            .keyframes
            .iter()
            .map(|k| Keyframe {
                time: k.time,
                displacement: k.displacement,
            })
            .collect();
        out.push(Drive::new(
            &format!("drive[{i}]"),
            vertices,
            keyframes,
            d.release,
            stiffness,
        )?);
    }
    Ok(out)
}

/// The scene's rig on the (scaled) mesh: fast_cody weights carried from its surface, or scene
/// bones whose regions fix one-hot weights, harmonic in between (a partition of unity); and its
/// animation.
fn read_rig(
    scene: &Scene,
    builder: &mut BodyBuilder,
    spec: &RigSpec,
) -> Result<(Mat<f64>, Animation)> {
    let frame_dt = spec.frame_dt.unwrap_or(scene.spec.solve.dt);
    if let (Some(rig_file), Some(anim_file)) = (&spec.fast_cody, &spec.animation) {
        let scale = scene.spec.mesh.scale;
        let surface = fast_cody::read_rig(&scene.resolve(rig_file))?;
        let animation = fast_cody::read_animation(
            &scene.resolve(anim_file),
            &surface,
            frame_dt,
            scale,
            spec.looping,
        )?;
        let (mesh, diffusion) = builder.mesh_and_diffusion()?;
        let weights = fast_cody::transfer_weights(mesh, diffusion, &surface, scale)?;
        return Ok((weights, animation));
    }
    let mesh = builder.mesh();
    let n = mesh.num_vertices();
    let b = spec.bone.len();
    let mut fixed = vec![false; n];
    let mut values = Mat::<f64>::zeros(n, b);
    let mut tracks = Vec::with_capacity(b);
    for (k, bone) in spec.bone.iter().enumerate() {
        let mut hits = 0;
        for (v, p) in mesh.vertices.iter().enumerate() {
            if bone.region.contains(*p) {
                if fixed[v] {
                    return Err(Error::Scene {
                        file: scene.file.clone(),
                        msg: format!("rig.bone[{k}].region overlaps another bone's region"),
                    });
                }
                fixed[v] = true;
                values[(v, k)] = 1.0;
                hits += 1;
            }
        }
        if hits == 0 {
            return Err(Error::Scene {
                file: scene.file.clone(),
                msg: format!("rig.bone[{k}].region contains no vertex"),
            });
        }
        tracks.push(Track {
            times: bone.key.iter().map(|k| k.time).collect(),
            poses: bone
                .key
                .iter()
                .map(|k| pivot_rotation(k.rotation, k.translation, bone.pivot))
                .collect(),
            pivot: bone.pivot,
        });
    }
    let (_, diffusion) = builder.mesh_and_diffusion()?;
    let weights = diffusion.diffuse(&fixed, &values, None)?;
    Ok((weights, Animation::new(tracks, spec.looping)?))
}

/// Removes the tets whose centroid lies in a `mesh.carve` box (labels follow their tets).
fn carve(
    scene: &Scene,
    mesh: TetMesh,
    labels: Option<Vec<i32>>,
) -> Result<(TetMesh, Option<Vec<i32>>)> {
    let boxes = &scene.spec.mesh.carve;
    if boxes.is_empty() {
        return Ok((mesh, labels));
    }
    let keep: Vec<bool> = (0..mesh.num_tets())
        .map(|t| {
            let x = mesh.tet_centroid(t);
            !boxes.iter().any(|b| b.contains(x))
        })
        .collect();
    if !keep.iter().any(|&k| k) {
        return Err(Error::Scene {
            file: scene.file.clone(),
            msg: "mesh.carve removes every tet".into(),
        });
    }
    let labels = labels.map(|l| {
        l.into_iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(v, _)| v)
            .collect()
    });
    Ok((mesh.retain_tets(&keep), labels))
}

/// Volume-weighted centroid of the rest shape.
pub fn centroid(mesh: &TetMesh) -> [f64; 3] {
    let mut c = [0.0; 3];
    let mut vol = 0.0;
    for t in 0..mesh.num_tets() {
        let v = mesh.signed_volume(t);
        let p = mesh.tet_corners(t);
        for d in 0..3 {
            c[d] += v * (p[0][d] + p[1][d] + p[2][d] + p[3][d]) / 4.0;
        }
        vol += v;
    }
    c.map(|x| x / vol)
}

fn materials(scene: &Scene, mesh: &TetMesh, labels: Option<&[i32]>) -> Result<MaterialField> {
    let m = &scene.spec.material;
    let base = Material {
        youngs: m.youngs,
        poisson: m.poisson,
        density: m.density,
    };
    let mut field = match &m.per_tet {
        Some(p) => read_per_tet(&scene.resolve(p), mesh.num_tets())?,
        None => MaterialField::uniform(base, mesh.num_tets()),
    };
    for (i, r) in m.region.iter().enumerate() {
        if r.label.is_some() && labels.is_none() {
            return Err(Error::Scene {
                file: scene.file.clone(),
                msg: format!("material.region[{i}] uses `label`, but the mesh has no labels"),
            });
        }
        let mut hits = 0;
        for t in 0..mesh.num_tets() {
            let inside = match (r.box_, r.label) {
                (Some(b), _) => b.contains(mesh.tet_centroid(t)),
                (None, Some(l)) => labels.is_some_and(|ls| ls[t] == l),
                (None, None) => false,
            };
            if inside {
                hits += 1;
                let mat = &mut field.materials[t];
                mat.youngs = r.youngs.unwrap_or(mat.youngs);
                mat.poisson = r.poisson.unwrap_or(mat.poisson);
                mat.density = r.density.unwrap_or(mat.density);
            }
        }
        if hits == 0 {
            return Err(Error::Scene {
                file: scene.file.clone(),
                msg: format!("material.region[{i}] matches no tet"),
            });
        }
    }
    Ok(field)
}

/// One `youngs poisson density` line per tet; `#` starts a comment.
pub fn read_per_tet(path: &Path, num_tets: usize) -> Result<MaterialField> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let err = |line: usize, msg: String| Error::Parse {
        file: path.to_path_buf(),
        at: Location::Line(line),
        msg,
    };
    let mut materials = Vec::with_capacity(num_tets);
    for (i, line) in text.lines().enumerate() {
        let content = line.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let vals: Vec<f64> = content
            .split_ascii_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .map_err(|_| err(i + 1, format!("expected a number, found `{t}`")))
            })
            .collect::<Result<_>>()?;
        if vals.len() != 3 {
            return Err(err(
                i + 1,
                format!(
                    "expected `youngs poisson density`, found {} numbers",
                    vals.len()
                ),
            ));
        }
        let m = Material {
            youngs: vals[0],
            poisson: vals[1],
            density: vals[2],
        }
        .validated("")
        .map_err(|e| err(i + 1, e.to_string()))?;
        if materials.len() == num_tets {
            return Err(err(
                i + 1,
                format!("more lines than the mesh's {num_tets} tets"),
            ));
        }
        materials.push(m);
    }
    if materials.len() != num_tets {
        return Err(Error::Parse {
            file: path.to_path_buf(),
            at: Location::File,
            msg: format!("{} materials for {num_tets} tets", materials.len()),
        });
    }
    Ok(MaterialField { materials })
}

/// The scene's modal actuation: the modes, γ (default μ per tet), the active clusters (k-means
/// on the modes themselves when more than one) and the signal (a gait file, the scene's
/// sinusoids, or by default a travelling wave: amplitude 1, period 0.5 s, phases i/m).
fn actuation(
    scene: &Scene,
    mesh: &TetMesh,
    materials: &MaterialField,
    spec: &super::spec::ActuationSpec,
) -> Result<crate::actuation::Actuation> {
    use crate::actuation::{Signal, Sinusoid, actuation_modes};
    let planar = scene
        .spec
        .subspace
        .as_ref()
        .and_then(|s| s.planar)
        .map(|a| a.index());
    let modes = actuation_modes(mesh, materials, &spec.modes, spec.max_strain, planar)?;
    let nt = mesh.num_tets();
    let stiffness: Vec<f64> = match spec.stiffness {
        Some(g) => vec![g; nt],
        None => materials.lame().iter().map(|l| l.mu).collect(),
    };
    let clusters = if spec.clusters == 1 {
        crate::cubature::Clusters {
            of_tet: vec![0; nt],
            count: 1,
        }
    } else {
        let m = modes.modes.ncols();
        let n = mesh.num_vertices();
        let features: Vec<f64> = (0..n)
            .flat_map(|v| {
                let d = &modes.modes;
                (0..m).flat_map(move |j| (0..3).map(move |c| d[(3 * v + c, j)]))
            })
            .collect();
        let volumes = crate::fem::ElementGeometry::new(mesh)?.volume;
        crate::cubature::cluster_tets(
            mesh,
            &volumes,
            &materials.tet_stiffness(),
            &features,
            3 * m,
            &crate::cubature::KMeansOptions {
                count: spec.clusters,
                ..Default::default()
            },
        )?
    };
    let m = spec.modes.len();
    let signal = if let Some(g) = &spec.gait {
        let s = Signal::read_json(&scene.resolve(g))?;
        if s.num_modes() != m {
            return Err(Error::param(
                "actuation.gait",
                format!(
                    "{} has {} signals for {m} modes",
                    g.display(),
                    s.num_modes()
                ),
            ));
        }
        s
    } else if !spec.signals.is_empty() {
        Signal {
            modes: spec.signals.clone(),
        }
    } else {
        Signal::single(
            (0..m)
                .map(|i| Sinusoid {
                    amplitude: 1.0,
                    period: 0.5,
                    phase: i as f64 / m as f64,
                })
                .collect(),
        )
    };
    Ok(crate::actuation::Actuation {
        modes: modes.modes,
        stiffness,
        clusters,
        signal,
    })
}

/// The scene's ground: normal against gravity and through the lowest vertex unless given.
fn contact(
    mesh: &TetMesh,
    spec: &super::spec::ContactSpec,
    gravity: [f64; 3],
) -> Result<crate::sim::contact::Contact> {
    use crate::sim::contact::{Contact, Plane, contact_points};
    let normal = match spec.normal {
        Some(n) => n,
        None => {
            if gravity.iter().all(|g| *g == 0.0) {
                return Err(Error::param(
                    "contact.normal",
                    "without gravity the floor's normal must be given",
                ));
            }
            gravity.map(|g| -g)
        }
    };
    let direction = Plane::new([0.0; 3], normal)?;
    let point = match spec.point {
        Some(p) => p,
        None => mesh
            .vertices
            .iter()
            .copied()
            .min_by(|a, b| direction.distance(*a).total_cmp(&direction.distance(*b)))
            .ok_or_else(|| Error::param("mesh", "has no vertices"))?,
    };
    let plane = Plane::new(point, normal)?;
    Ok(Contact {
        plane,
        friction: spec.friction,
        vertices: contact_points(mesh, &plane, spec.points)?,
    })
}
