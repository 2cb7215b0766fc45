//! The software renderer and the glTF export: a triangle lands on exactly the pixels whose
//! centres it covers, a cube's silhouette has its area, nearer surfaces hide farther ones,
//! pictures survive PNG and GIF; glTF files re-read (by the `gltf` crate) to the written
//! positions and pass the Khronos validator; a scene writes all three.

mod common;

use romflex::io::gltf::{MAX_TARGETS, SurfaceAnimation, glb_bytes, kept_frames};
use romflex::io::render::{Camera, Canvas, Image, View, render_frames, save_gif};
use std::path::{Path, PathBuf};

/// Looking down −z at the xy plane, one pixel per unit, origin at the picture's centre.
fn plan_camera(size: usize) -> Camera {
    Camera {
        center: [0.0; 3],
        right: [1.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        scale: 1.0,
        width: size,
        height: size,
    }
}

const WHITE: [u8; 3] = [255, 255, 255];

#[test]
fn a_triangle_covers_exactly_the_pixel_centres_inside_it() {
    let cam = plan_camera(10);
    let mut canvas = Canvas::new(&cam, WHITE);
    // Screen corners (0, 0), (10, 0), (0, 10): pixel (i, j) has its centre inside iff i + j ≤ 9.
    let x = [[-5.0, 5.0, 0.0], [5.0, 5.0, 0.0], [-5.0, -5.0, 0.0]];
    canvas.draw(&cam, &x, &[[0, 1, 2]], Some(&[[1.0, 0.0, 0.0]; 3]));
    for j in 0..10 {
        for i in 0..10 {
            let inked = canvas.image.pixel(i, j) != WHITE;
            assert_eq!(inked, i + j <= 9, "pixel ({i}, {j})");
        }
    }
    // Red, shaded: the light is not behind the face, so some red shows and no other channel.
    let p = canvas.image.pixel(0, 0);
    assert!(p[0] > 100 && p[1] == 0 && p[2] == 0, "{p:?}");
}

fn cube_surface() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let mesh = romflex::mesh::generate::box_mesh([1.0, 1.0, 1.0], [3, 3, 3]).unwrap();
    let s = romflex::output::Surface::of(&mesh);
    let x: Vec<[f64; 3]> = s.vertices.iter().map(|&v| mesh.vertices[v]).collect();
    (x, s.faces)
}

fn inked(image: &Image) -> usize {
    (0..image.height)
        .flat_map(|y| (0..image.width).map(move |x| (x, y)))
        .filter(|&(x, y)| image.pixel(x, y) != WHITE)
        .count()
}

#[test]
fn a_cube_silhouette_has_the_area_of_its_projection() {
    let (x, faces) = cube_surface();
    // Face on: an 80 × 80 square (margin 0.1 of 100 pixels on each side).
    let cam = Camera::fit(&x, 2, 0.0, 0.0, 100, 100, 0.1).unwrap();
    assert!((cam.scale - 80.0).abs() < 1e-9, "{}", cam.scale);
    let mut canvas = Canvas::new(&cam, WHITE);
    canvas.draw(&cam, &x, &faces, None);
    assert_eq!(inked(&canvas.image), 6400);
    // Along a body diagonal: a regular hexagon of area √3 (unit cube) times scale².
    let elevation = (1.0f64 / 2.0f64.sqrt()).atan().to_degrees();
    let cam = Camera::fit(&x, 2, 45.0, elevation, 200, 200, 0.1).unwrap();
    let mut canvas = Canvas::new(&cam, WHITE);
    canvas.draw(&cam, &x, &faces, None);
    let want = 3f64.sqrt() * cam.scale * cam.scale;
    // Pixels the outline crosses can go either way: at most its length in pixels.
    let perimeter = 6.0 * (2.0f64 / 3.0).sqrt() * cam.scale;
    let got = inked(&canvas.image) as f64;
    assert!(
        (got - want).abs() < 0.5 * perimeter,
        "{got} vs {want} (perimeter {perimeter})"
    );
}

#[test]
fn nearer_surfaces_hide_farther_ones_in_any_drawing_order() {
    let cam = plan_camera(8);
    let quad = |z: f64| {
        vec![
            [-4.0, -4.0, z],
            [4.0, -4.0, z],
            [4.0, 4.0, z],
            [-4.0, 4.0, z],
        ]
    };
    let faces = [[0u32, 1, 2], [0, 2, 3]];
    for order in [[0.0, 1.0], [1.0, 0.0]] {
        let mut canvas = Canvas::new(&cam, WHITE);
        for z in order {
            // z = 1 is nearer the viewer (who looks down −z); it is green.
            let c = if z == 1.0 {
                [0.0, 1.0, 0.0]
            } else {
                [1.0, 0.0, 0.0]
            };
            canvas.draw(&cam, &quad(z), &faces, Some(&[c; 4]));
        }
        for y in 0..8 {
            for x in 0..8 {
                let p = canvas.image.pixel(x, y);
                assert!(
                    p[1] > 0 && p[0] == 0,
                    "order {order:?}, pixel ({x}, {y}) = {p:?}"
                );
            }
        }
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("romflex-render-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Surface frames, faces and times.
type Animation = (Vec<Vec<[f64; 3]>>, Vec<[u32; 3]>, Vec<f64>);

/// A cube's surface swaying: frame k shears it by 0.1·sin(k).
fn swaying_cube(frames: usize) -> Animation {
    let (x, faces) = cube_surface();
    let frames: Vec<Vec<[f64; 3]>> = (0..frames)
        .map(|k| {
            let s = 0.1 * (k as f64).sin();
            x.iter().map(|p| [p[0] + s * p[2], p[1], p[2]]).collect()
        })
        .collect();
    let times = (0..frames.len()).map(|k| 0.04 * k as f64).collect();
    (frames, faces, times)
}

#[test]
fn pictures_survive_png_and_gif() {
    let dir = temp_dir("png");
    let (frames, faces, _) = swaying_cube(4);
    let view = View {
        width: 64,
        height: 48,
        ..View::default()
    };
    let pics = render_frames(&frames, &faces, None, view).unwrap();
    assert_eq!(pics.len(), 4);
    assert_ne!(pics[0], pics[1], "the motion shows");
    let png = dir.join("f.png");
    pics[1].save_png(&png).unwrap();
    let back = image::open(&png).unwrap().to_rgb8();
    assert_eq!(back.as_raw(), &pics[1].rgb);
    let gif = dir.join("m.gif");
    save_gif(&gif, &pics, 40).unwrap();
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(&gif).unwrap(),
    ))
    .unwrap();
    use image::AnimationDecoder;
    assert_eq!(decoder.into_frames().count(), 4);
    let side = Image::beside(&pics[..2]).unwrap();
    assert_eq!((side.width, side.height), (128, 48));
    assert_eq!(side.pixel(64 + 10, 20), pics[1].pixel(10, 20));
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn gltf_files_reread_to_the_written_positions_and_validate() {
    let dir = temp_dir("gltf");
    let (frames, faces, times) = swaying_cube(6);
    let path = dir.join("motion.glb");
    let anim = SurfaceAnimation {
        faces: &faces,
        frames: &frames,
        times: &times,
        color: [0.8, 0.8, 0.8, 1.0],
        texture: None,
    };
    std::fs::write(&path, glb_bytes(&anim).unwrap()).unwrap();
    let (doc, buffers, _) = gltf::import(&path).unwrap();
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let base: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    assert_eq!(idx, faces.iter().flatten().copied().collect::<Vec<_>>());
    let targets: Vec<_> = reader.read_morph_targets().collect();
    assert_eq!(targets.len(), frames.len());
    for (k, (pos, _, _)) in targets.into_iter().enumerate() {
        let d: Vec<[f32; 3]> = pos.unwrap().collect();
        for (v, p) in frames[k].iter().enumerate() {
            for c in 0..3 {
                let got = base[v][c] + d[v][c];
                assert!((got as f64 - p[c]).abs() < 1e-6, "frame {k} vertex {v}");
            }
        }
    }
    let anim_doc = doc.animations().next().unwrap();
    let channel = anim_doc.channels().next().unwrap();
    let r = channel.reader(|b| Some(&buffers[b.index()]));
    let t: Vec<f32> = r.read_inputs().unwrap().collect();
    assert_eq!(t.len(), frames.len());
    assert!((t[5] - 0.2).abs() < 1e-6);
    common::validate_gltf(&[&path]);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn long_runs_keep_evenly_spaced_frames() {
    let k = kept_frames(1000);
    assert_eq!(k.len(), MAX_TARGETS);
    assert_eq!((k[0], *k.last().unwrap()), (0, 999));
    assert!(k.windows(2).all(|w| w[1] > w[0] && w[1] - w[0] <= 6));
    assert_eq!(kept_frames(7), (0..7).collect::<Vec<_>>());
}

#[test]
fn a_scene_writes_png_gif_and_gltf() {
    let dir = temp_dir("scene");
    let text = format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.2, 0.2], cells = [8, 2, 2] }}
[material]
model = "arap"
youngs = 1e4
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "full"
dt = 0.01
steps = 12
[output]
dir = "{}"
formats = ["png", "gif", "gltf"]
every = 3
"#,
        dir.display()
    );
    let scene = romflex::scene::Scene::from_str(&text, Path::new("t.toml")).unwrap();
    let report =
        romflex::run::run_scene(&scene, |_| {}, &indicatif::ProgressBar::hidden()).unwrap();
    assert_eq!(report.frames, 5);
    for k in 0..5 {
        assert!(dir.join(format!("frame_{k:05}.png")).exists());
    }
    assert!(dir.join("motion.gif").exists());
    common::validate_gltf(&[&dir.join("motion.glb")]);
    std::fs::remove_dir_all(dir).ok();
}

/// A scene's render surface: a textured OBJ in the mesh file's units (the scene scales the mesh
/// by 2), carried by the tet mesh. Its glTF holds the texture coordinates and the PNG, its first
/// frame is the OBJ's surface at rest, and it passes the Khronos validator.
#[test]
fn a_textured_render_surface_reaches_gltf() {
    let dir = temp_dir("textured");
    let mesh = romflex::mesh::generate::box_mesh([0.5, 0.1, 0.1], [8, 2, 2]).unwrap();
    let faces = romflex::mesh::boundary_faces(&mesh);
    let mut obj = String::from("# box surface, u along x, v along y\n");
    for p in &mesh.vertices {
        obj += &format!(
            "v {} {} {}\nvt {} {}\n",
            p[0],
            p[1],
            p[2],
            2.0 * p[0],
            10.0 * p[1]
        );
    }
    for f in &faces {
        obj += &format!("f {0}/{0} {1}/{1} {2}/{2}\n", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    std::fs::write(dir.join("skin.obj"), obj).unwrap();
    image::RgbImage::from_fn(4, 4, |x, y| image::Rgb([60 * x as u8, 60 * y as u8, 128]))
        .save(dir.join("skin.png"))
        .unwrap();
    std::fs::write(
        dir.join("box.mesh"),
        romflex::mesh::io::medit::write(&mesh, None),
    )
    .unwrap();
    let text = format!(
        r#"
[mesh]
path = "box.mesh"
scale = 2.0
[material]
model = "arap"
youngs = 1e4
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "full"
dt = 0.01
steps = 6
[output]
dir = "{}"
formats = ["gltf"]
surface = "skin.obj"
texture = "skin.png"
every = 3
"#,
        dir.join("out").display()
    );
    let scene = romflex::scene::Scene::from_str(&text, &dir.join("t.toml")).unwrap();
    romflex::run::run_scene(&scene, |_| {}, &indicatif::ProgressBar::hidden()).unwrap();
    let glb = dir.join("out/motion.glb");
    common::validate_gltf(&[&glb]);
    let (doc, buffers, images) = gltf::import(&glb).unwrap();
    assert_eq!((images.len(), images[0].width, images[0].height), (1, 4, 4));
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    let tex = prim
        .material()
        .pbr_metallic_roughness()
        .base_color_texture();
    assert_eq!(tex.unwrap().tex_coord(), 0);
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let base: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let uv: Vec<[f32; 2]> = reader.read_tex_coords(0).unwrap().into_f32().collect();
    let surface = romflex::mesh::io::obj::read_textured(&dir.join("skin.obj")).unwrap();
    assert_eq!(base.len(), surface.positions.len());
    for (v, p) in surface.positions.iter().enumerate() {
        // At rest, the carried surface is the OBJ's, scaled as the mesh is.
        for c in 0..3 {
            assert!((base[v][c] as f64 - 2.0 * p[c]).abs() < 1e-6, "vertex {v}");
        }
        assert!((uv[v][0] as f64 - 2.0 * p[0]).abs() < 1e-6);
        assert!((uv[v][1] as f64 - (1.0 - 10.0 * p[1])).abs() < 1e-6);
    }
    // A texture without a surface is an error naming the key.
    let bad = text.replace("surface = \"skin.obj\"\n", "");
    let err = romflex::scene::Scene::from_str(&bad, &dir.join("t.toml")).unwrap_err();
    assert!(err.to_string().contains("output.surface"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn the_obj_reader_splits_seams_fans_polygons_and_names_bad_lines() {
    let dir = temp_dir("obj");
    let read = |text: &str| {
        let p = dir.join("s.obj");
        std::fs::write(&p, text).unwrap();
        romflex::mesh::io::obj::read_textured(&p)
    };
    // A quad (two triangles) whose corner 3 is also used with another coordinate (a seam),
    // indices 1-based and relative.
    let s = read("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\nf 1/1 2/2 3/3 4/4\nf -2/-1 1/1 2/2\n").unwrap();
    assert_eq!(s.faces, vec![[0, 1, 2], [0, 2, 3], [4, 0, 1]]);
    assert_eq!(s.positions.len(), 5);
    assert_eq!((s.positions[4], s.uvs[4]), ([1.0, 1.0, 0.0], [0.5, 0.5]));
    assert_eq!(s.uvs[3], [0.0, 0.0]);
    let e = read("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 4") && e.contains("texture coordinate"),
        "{e}"
    );
    let e = read("v 0 0 0\nvt 0 0\nf 1/1 2/1 1/1\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 3") && e.contains("out of range"), "{e}");
    let e = read("v 0 nan 0\n").unwrap_err().to_string();
    assert!(e.contains("line 1"), "{e}");
    std::fs::remove_dir_all(dir).ok();
}

/// The rigged fish's glTF shows fast_cody's textured surface: its PNG, a vertex per (position,
/// texture coordinate) pair of the OBJ, and at rest (swim frame 0) the OBJ's positions scaled as
/// the scene scales the tet mesh. Surface points off the tet mesh (TetWild's mesh approximates
/// the surface) are clamped to the nearest tet: measured at most 8.1e-3 (of a unit-height fish)
/// away.
#[test]
fn the_fish_gltf_carries_its_texture() {
    let (Some(obj), Some(png)) = (
        common::shared_data("cd_fish/cd_fish_tex.obj"),
        common::shared_data("cd_fish/cd_fish_tex.png"),
    ) else {
        return;
    };
    let dir = temp_dir("fish");
    let mut scene = romflex::scene::Scene::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bench_fish_rig.toml"),
    )
    .unwrap();
    scene.spec.solve.steps = 20;
    scene.spec.output.dir = dir.clone();
    scene.spec.output.formats = vec![romflex::scene::OutputFormat::Gltf];
    romflex::run::run_scene(&scene, |_| {}, &indicatif::ProgressBar::hidden()).unwrap();
    let glb = dir.join("motion.glb");
    common::validate_gltf(&[&glb]);
    let (doc, buffers, images) = gltf::import(&glb).unwrap();
    let (w, h) = image::image_dimensions(&png).unwrap();
    assert_eq!((images.len(), images[0].width, images[0].height), (1, w, h));
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let base: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let surface = romflex::mesh::io::obj::read_textured(&obj).unwrap();
    assert_eq!(base.len(), surface.positions.len());
    assert_eq!(
        reader.read_tex_coords(0).unwrap().into_f32().count(),
        base.len()
    );
    let s = scene.spec.mesh.scale;
    let off = base
        .iter()
        .zip(&surface.positions)
        .map(|(b, p)| {
            (0..3)
                .map(|c| (b[c] as f64 - s * p[c]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    assert!(off < 1.2e-2, "{off}");
    std::fs::remove_dir_all(dir).ok();
}
