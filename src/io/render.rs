//! A small software renderer for pictures of the motion: orthographic camera fitted to a run's
//! bounds, z-buffered triangle rasterization with Lambert shading (two-sided, so meshes of
//! either orientation light alike), per-vertex colours (an error colour map), PNG frames and an
//! animated GIF. Written here because no maintained Rust crate rasterizes 3D triangles on the CPU
//! without a GPU or a system library; PNG and GIF encoding are the `image` crate's.

use crate::error::{Error, Result};
use std::path::Path;

/// An RGB8 picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    /// Row-major RGB, row 0 at the top.
    pub rgb: Vec<u8>,
}

impl Image {
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Self {
        Image {
            width,
            height,
            rgb: background.repeat(width * height),
        }
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    fn set(&mut self, x: usize, y: usize, c: [u8; 3]) {
        let i = 3 * (y * self.width + x);
        self.rgb[i..i + 3].copy_from_slice(&c);
    }

    /// Pictures side by side (heights must agree).
    pub fn beside(images: &[Image]) -> Result<Image> {
        let height = images.first().map_or(0, |i| i.height);
        if images.iter().any(|i| i.height != height) {
            return Err(Error::param(
                "images",
                "side-by-side pictures need one height",
            ));
        }
        let width = images.iter().map(|i| i.width).sum();
        let mut out = Image::new(width, height, [0; 3]);
        for y in 0..height {
            let mut x0 = 0;
            for im in images {
                let row = &im.rgb[3 * y * im.width..3 * (y + 1) * im.width];
                let at = 3 * (y * width + x0);
                out.rgb[at..at + row.len()].copy_from_slice(row);
                x0 += im.width;
            }
        }
        Ok(out)
    }

    pub fn save_png(&self, path: &Path) -> Result<()> {
        image::save_buffer(
            path,
            &self.rgb,
            self.width as u32,
            self.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| Error::io(path, std::io::Error::other(e)))
    }
}

/// Writes `frames` as a looping animated GIF, `delay_ms` per frame.
pub fn save_gif(path: &Path, frames: &[Image], delay_ms: u32) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let io = |e: image::ImageError| Error::io(path, std::io::Error::other(e));
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(Repeat::Infinite).map_err(io)?;
    for f in frames {
        let rgba: Vec<u8> = f
            .rgb
            .chunks_exact(3)
            .flat_map(|c| [c[0], c[1], c[2], 255])
            .collect();
        let buf =
            image::RgbaImage::from_raw(f.width as u32, f.height as u32, rgba).expect("sizes agree");
        let delay = image::Delay::from_numer_denom_ms(delay_ms, 1);
        enc.encode_frame(image::Frame::from_parts(buf, 0, 0, delay))
            .map_err(io)?;
    }
    Ok(())
}

/// An orthographic camera: screen x along `right`, screen y along −`up` (rows go down), depth
/// along `forward` = right × up... pointing into the screen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub center: [f64; 3],
    pub right: [f64; 3],
    pub up: [f64; 3],
    /// Pixels per length unit.
    pub scale: f64,
    pub width: usize,
    pub height: usize,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalized(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { a.map(|c| c / n) } else { a }
}

impl Camera {
    /// The camera looking at `points` from azimuth/elevation (degrees; azimuth about +z... the
    /// `up` axis, 0 = looking along −y), framing them with `margin` (a fraction of the picture)
    /// on every side.
    pub fn fit(
        points: &[[f64; 3]],
        up_axis: usize,
        azimuth_deg: f64,
        elevation_deg: f64,
        width: usize,
        height: usize,
        margin: f64,
    ) -> Result<Self> {
        if points.is_empty() || width == 0 || height == 0 {
            return Err(Error::param("camera", "nothing to frame"));
        }
        if points.iter().flatten().any(|c| !c.is_finite()) {
            return Err(Error::param("camera", "positions are not finite"));
        }
        let mut world_up = [0.0; 3];
        world_up[up_axis.min(2)] = 1.0;
        // Two horizontal axes (a right-handed frame with the up axis).
        let (h1, h2) = {
            let mut a = [0.0; 3];
            a[(up_axis + 1) % 3] = 1.0;
            (a, cross(world_up, a))
        };
        let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
        // Direction from the scene towards the camera.
        let back: [f64; 3] = std::array::from_fn(|d| {
            el.cos() * (az.sin() * h1[d] - az.cos() * h2[d]) + el.sin() * world_up[d]
        });
        let right = normalized(cross(world_up, back));
        let up = normalized(cross(back, right));
        let lo = [0, 1, 2].map(|d| points.iter().map(|p| p[d]).fold(f64::INFINITY, f64::min));
        let hi = [0, 1, 2].map(|d| {
            points
                .iter()
                .map(|p| p[d])
                .fold(f64::NEG_INFINITY, f64::max)
        });
        let center: [f64; 3] = std::array::from_fn(|d| 0.5 * (lo[d] + hi[d]));
        let (mut ex, mut ey) = (0.0f64, 0.0f64);
        for p in points {
            let r: [f64; 3] = std::array::from_fn(|d| p[d] - center[d]);
            ex = ex.max(dot(r, right).abs());
            ey = ey.max(dot(r, up).abs());
        }
        let usable = (1.0 - 2.0 * margin).max(0.1);
        let sx = if ex > 0.0 {
            0.5 * usable * width as f64 / ex
        } else {
            f64::INFINITY
        };
        let sy = if ey > 0.0 {
            0.5 * usable * height as f64 / ey
        } else {
            f64::INFINITY
        };
        let scale = sx.min(sy);
        if !scale.is_finite() {
            return Err(Error::param("camera", "the points do not span a picture"));
        }
        Ok(Camera {
            center,
            right,
            up,
            scale,
            width,
            height,
        })
    }

    /// Screen position (pixels; x right, y down) and depth (larger = farther) of a point.
    pub fn project(&self, p: [f64; 3]) -> [f64; 3] {
        let r: [f64; 3] = std::array::from_fn(|d| p[d] - self.center[d]);
        let forward = cross(self.right, self.up);
        [
            0.5 * self.width as f64 + self.scale * dot(r, self.right),
            0.5 * self.height as f64 - self.scale * dot(r, self.up),
            -dot(r, forward),
        ]
    }

    /// The unit vector from the scene towards the camera.
    pub fn towards_viewer(&self) -> [f64; 3] {
        cross(self.right, self.up)
    }
}

/// A picture with its depth buffer, drawn into triangle by triangle.
pub struct Canvas {
    pub image: Image,
    depth: Vec<f64>,
}

impl Canvas {
    pub fn new(camera: &Camera, background: [u8; 3]) -> Self {
        Canvas {
            image: Image::new(camera.width, camera.height, background),
            depth: vec![f64::INFINITY; camera.width * camera.height],
        }
    }

    /// Draws triangles over `positions` with per-vertex `colors` (linear RGB in [0, 1]; None:
    /// one light grey), Lambert-shaded by a light over the viewer's left shoulder. Pixels whose
    /// centre lies inside a triangle (or on its edge) and in front of what is there take it.
    pub fn draw(
        &mut self,
        camera: &Camera,
        positions: &[[f64; 3]],
        faces: &[[u32; 3]],
        colors: Option<&[[f64; 3]]>,
    ) {
        let view = camera.towards_viewer();
        let light = normalized(std::array::from_fn(|d| {
            view[d] + 0.5 * camera.up[d] - 0.4 * camera.right[d]
        }));
        let (w, h) = (camera.width, camera.height);
        for f in faces {
            let p = f.map(|v| positions[v as usize]);
            let n = normalized(cross(
                std::array::from_fn(|d| p[1][d] - p[0][d]),
                std::array::from_fn(|d| p[2][d] - p[0][d]),
            ));
            let shade = 0.25 + 0.75 * dot(n, light).abs();
            let s = p.map(|q| camera.project(q));
            let area = (s[1][0] - s[0][0]) * (s[2][1] - s[0][1])
                - (s[2][0] - s[0][0]) * (s[1][1] - s[0][1]);
            if area.abs() < 1e-12 || !area.is_finite() {
                continue;
            }
            let x0 = s
                .iter()
                .map(|q| q[0])
                .fold(f64::INFINITY, f64::min)
                .floor()
                .max(0.0) as usize;
            let x1 = (s
                .iter()
                .map(|q| q[0])
                .fold(f64::NEG_INFINITY, f64::max)
                .ceil() as isize)
                .clamp(0, w as isize) as usize;
            let y0 = s
                .iter()
                .map(|q| q[1])
                .fold(f64::INFINITY, f64::min)
                .floor()
                .max(0.0) as usize;
            let y1 = (s
                .iter()
                .map(|q| q[1])
                .fold(f64::NEG_INFINITY, f64::max)
                .ceil() as isize)
                .clamp(0, h as isize) as usize;
            let c = colors.map(|c| f.map(|v| c[v as usize]));
            for y in y0..y1 {
                for x in x0..x1 {
                    let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                    // Barycentric coordinates by edge functions, relative to the signed area.
                    let e = |a: [f64; 3], b: [f64; 3]| {
                        (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
                    };
                    let l = [
                        e(s[1], s[2]) / area,
                        e(s[2], s[0]) / area,
                        e(s[0], s[1]) / area,
                    ];
                    if l.iter().any(|&v| v < -1e-12) {
                        continue;
                    }
                    let z = l[0] * s[0][2] + l[1] * s[1][2] + l[2] * s[2][2];
                    let at = y * w + x;
                    if z >= self.depth[at] {
                        continue;
                    }
                    self.depth[at] = z;
                    let base = match &c {
                        Some(c) => std::array::from_fn(|k| {
                            l[0] * c[0][k] + l[1] * c[1][k] + l[2] * c[2][k]
                        }),
                        None => [0.78, 0.80, 0.84],
                    };
                    self.image.set(x, y, base.map(|v| to_srgb8(v * shade)));
                }
            }
        }
    }
}

/// Linear [0, 1] to an sRGB byte.
fn to_srgb8(v: f64) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (255.0 * s).round() as u8
}

/// A perceptually ordered colour map (viridis' end and mid points, linear RGB) for t ∈ [0, 1]:
/// per-vertex error pictures.
pub fn colormap(t: f64) -> [f64; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [0.0567, 0.0013, 0.0886],
        [0.0303, 0.1107, 0.3278],
        [0.0086, 0.3581, 0.3162],
        [0.2270, 0.6552, 0.0617],
        [0.9718, 0.8156, 0.0103],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    std::array::from_fn(|k| STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f)
}

/// Renders a surface animation: one camera fitted to every frame's positions (so the motion
/// stays in the picture and the view does not jump), one picture per frame.
pub fn render_frames(
    frames: &[Vec<[f64; 3]>],
    faces: &[[u32; 3]],
    colors: Option<&[Vec<[f64; 3]>]>,
    view: View,
) -> Result<Vec<Image>> {
    let all: Vec<[f64; 3]> = frames.iter().flatten().copied().collect();
    let camera = view.camera(&all, 0.06)?;
    Ok(frames
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let mut canvas = Canvas::new(&camera, [255, 255, 255]);
            canvas.draw(&camera, x, faces, colors.map(|c| c[k].as_slice()));
            canvas.image
        })
        .collect())
}

/// Where a picture looks from and how big it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub up_axis: usize,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    pub width: usize,
    pub height: usize,
}

impl View {
    /// The camera of this view fitted to `points` with a `margin` (a fraction of the picture).
    pub fn camera(&self, points: &[[f64; 3]], margin: f64) -> Result<Camera> {
        Camera::fit(
            points,
            self.up_axis,
            self.azimuth_deg,
            self.elevation_deg,
            self.width,
            self.height,
            margin,
        )
    }
}

impl Default for View {
    fn default() -> Self {
        View {
            up_axis: 2,
            azimuth_deg: 30.0,
            elevation_deg: 20.0,
            width: 480,
            height: 320,
        }
    }
}
