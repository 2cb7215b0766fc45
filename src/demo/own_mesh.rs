//! `romflex demo --mesh FILE`: the demo's comparison on the user's own tet mesh. The mesh is
//! scaled to unit length along its longest axis and given the tail's two-bone rig: bone 0 holds
//! the first 8 % of that axis, bone 1 (the last 28 %) turns about the centre of the held end.
//! The scored motion whips bone 1 about the mesh's thinnest axis three times and stops, as the
//! tail demo does; POD trains on a different motion (a sway about both other axes). The neural
//! row needs the `train` feature: the field is then trained here, on the sway and a flick.
//!
//! The scenes are written into the output folder, so the comparison can be rerun or edited
//! (`romflex simulate out/scored.toml`, `romflex train out/train.toml`).

use super::{Case, SceneText};
use crate::error::{Error, Result};
use crate::io::render::View;
use crate::mesh::TetMesh;
use std::path::Path;

#[cfg(feature = "train")]
/// LiCROM epochs when the demo trains the field itself (the shipped tail field had 1500).
const EPOCHS: usize = 600;

/// The mesh's axes by extent (longest, middle, thinnest), its scaled bounding box, the scale.
struct Frame {
    long: usize,
    middle: usize,
    thin: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    scale: f64,
}

fn frame_of(mesh: &TetMesh, file: &Path) -> Result<Frame> {
    let (lo, hi) = mesh.bounding_box();
    let extent = [0, 1, 2].map(|d| hi[d] - lo[d]);
    let mut axes = [0usize, 1, 2];
    axes.sort_by(|&a, &b| extent[b].total_cmp(&extent[a]));
    let [long, middle, thin] = axes;
    if !(extent[thin] > 0.0 && extent[long].is_finite()) {
        return Err(Error::Scene {
            file: file.to_path_buf(),
            msg: format!("the mesh is flat or not finite (extent {extent:?})"),
        });
    }
    let scale = 1.0 / extent[long];
    Ok(Frame {
        long,
        middle,
        thin,
        lo: lo.map(|v| v * scale),
        hi: hi.map(|v| v * scale),
        scale,
    })
}

/// A rotation vector of `angle` about axis `axis`, as scene text.
fn rotation(axis: usize, angle: f64) -> String {
    let mut r = [0.0; 3];
    r[axis] = angle;
    format!("[{:.3}, {:.3}, {:.3}]", r[0], r[1], r[2])
}

fn point(p: [f64; 3]) -> String {
    format!("[{:.6}, {:.6}, {:.6}]", p[0], p[1], p[2])
}

/// A scene of the rigged mesh whose moving bone follows `keys` (time, rotation text).
fn scene_text(
    mesh: &Path,
    f: &Frame,
    integrator: &str,
    steps: usize,
    keys: &[(f64, String)],
) -> String {
    let path = toml::Value::String(mesh.display().to_string());
    // Regions reach 1 (the scaled length) beyond the box on every other side.
    let region = |from: f64, to: f64| {
        let (mut min, mut max) = (f.lo.map(|v| v - 1.0), f.hi.map(|v| v + 1.0));
        min[f.long] = from;
        max[f.long] = to;
        format!("{{ min = {}, max = {} }}", point(min), point(max))
    };
    let base = f.lo[f.long];
    let mut pivot = [0, 1, 2].map(|d| 0.5 * (f.lo[d] + f.hi[d]));
    pivot[f.long] = base;
    let keys: Vec<String> = keys
        .iter()
        .map(|(t, r)| format!("  {{ time = {t}, rotation = {r} }},"))
        .collect();
    format!(
        r#"# Written by `romflex demo --mesh`: the mesh scaled to unit length, a two-bone rig.
[mesh]
path = {path}
scale = {scale}

[material]
model = "arap"
youngs = 2e4
poisson = 0.3
density = 1000.0

[rig]
leak = true

[[rig.bone]]
region = {held}
key = [{{ time = 0.0 }}]

[[rig.bone]]
region = {moving}
pivot = {pivot}
key = [
{keys}
]

[subspace]
kind = "skinning"
modes = 12
clusters = 60

[solve]
integrator = "{integrator}"
dt = 0.01
steps = {steps}
gravity = [0.0, 0.0, 0.0]
max_iters = 30
tol = 1e-8
"#,
        scale = f.scale,
        held = region(base - 1.0, base + 0.08),
        moving = region(base + 0.72, f.hi[f.long] + 1.0),
        pivot = point(pivot),
        keys = keys.join("\n"),
    )
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// The demo's case for `mesh`, its scenes written into `out`; with `neural` (and the `train`
/// feature) the neural field is trained here (`progress` hears the stages).
pub fn case(mesh: &Path, out: &Path, neural: bool, mut progress: impl FnMut(&str)) -> Result<Case> {
    let loaded = crate::mesh::io::read_mesh(mesh)?;
    let f = frame_of(&loaded.mesh, mesh)?;
    let mesh = std::fs::canonicalize(mesh).map_err(|e| Error::io(mesh, e))?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let k = |t: f64, axis: usize, angle: f64| (t, rotation(axis, angle));
    let whip = [
        k(0.0, f.thin, 0.0),
        k(0.3, f.thin, 0.7),
        k(0.6, f.thin, -0.7),
        k(0.9, f.thin, 0.7),
        k(1.2, f.thin, 0.0),
    ];
    let sway = [
        k(0.0, f.middle, 0.0),
        k(0.25, f.middle, -0.6),
        k(0.5, f.middle, 0.5),
        k(0.8, f.thin, 0.5),
        k(1.2, f.thin, 0.0),
    ];
    let flick = [
        k(0.0, f.thin, 0.0),
        k(0.15, f.thin, -0.4),
        k(0.3, f.thin, 0.4),
        k(0.5, f.middle, 0.3),
        k(0.7, f.thin, 0.0),
    ];
    let scene = |name: &str, integrator: &str, steps: usize, keys: &[(f64, String)]| {
        let path = out.join(name);
        let text = scene_text(&mesh, &f, integrator, steps, keys);
        write(&path, &text).map(|_| SceneText { text, path })
    };
    let scored = scene("scored.toml", "reduced", 200, &whip)?;
    let pod_training = scene("pod_training.toml", "full", 120, &sway)?;
    scene("flick.toml", "full", 120, &flick)?;
    let field = match neural {
        true => trained_field(out, &mut progress)?,
        false => None,
    };
    Ok(Case {
        shape: format!("{} (scaled to unit length), two-bone rig", mesh.display()),
        scored,
        pod_training,
        pod_modes: 16,
        field,
        view: View {
            up_axis: f.thin,
            azimuth_deg: -35.0,
            elevation_deg: 50.0,
            width: 360,
            height: 300,
        },
    })
}

/// Without the `train` feature the demo has no neural row.
#[cfg(not(feature = "train"))]
fn trained_field(_: &Path, progress: &mut impl FnMut(&str)) -> Result<Option<(String, String)>> {
    progress("no neural row: training the field needs `--features train`");
    Ok(None)
}

/// With the `train` feature: a LiCROM field trained on the sway and the flick (out/train.toml,
/// out/field.json).
#[cfg(feature = "train")]
fn trained_field(out: &Path, progress: &mut impl FnMut(&str)) -> Result<Option<(String, String)>> {
    let config = out.join("train.toml");
    write(
        &config,
        &format!(
            r#"# Written by `romflex demo --mesh`: the neural row's LiCROM field.
[data]
scenes = ["pod_training.toml", "flick.toml"]
every = 2

[network]
k = 16
width = 64
depth = 3
activation = {{ kind = "siren", omega0 = 5.0 }}

[schedule]
epochs = {EPOCHS}
batch_points = 512
batch_frames = 40
learning_rate = 3e-3
final_learning_rate = 1e-5
seed = 1

[output]
model = "field.json"
loss_plot = "field_loss.png"
"#
        ),
    )?;
    let job = crate::neural::train::TrainJob::load(&config)?;
    let report = job.run(false, &mut *progress, |_| {})?;
    let model = report.model;
    let json = std::fs::read_to_string(&model).map_err(|e| Error::io(&model, e))?;
    let name = format!(
        "{} (k = 16, {EPOCHS} epochs on the sway and the flick, trained here in {:.0} s)",
        model.display(),
        report.training_s
    );
    Ok(Some((json, name)))
}
