//! glTF 2.0 binary (`.glb`) export of a surface animation, playable in any viewer: the surface
//! at its first frame as the base mesh (positions, normals, triangles) and every frame as a
//! *morph target* (position and normal offsets from the base), blended by an animation of the
//! mesh weights (LINEAR: between frame k and k + 1 a viewer shows their linear interpolation,
//! which is what the simulation's frames sample). Morph targets keep one mesh and one node, so
//! the file plays as a single animated object; their cost is every vertex per frame, so at most
//! [`MAX_TARGETS`] frames are kept (evenly spaced, the first and last always), one node per
//! frame would cost the same. Written here: the glTF container is a JSON header and one binary
//! buffer, and the `gltf` crate reads but does not write.

use crate::error::{Error, Result};
use serde_json::{Value, json};
use std::path::Path;

/// Frames kept as morph targets (viewers handle a few hundred; each is a full copy).
pub const MAX_TARGETS: usize = 200;

/// A surface animation: `frames[k]` are the vertex positions at `times[k]`.
pub struct SurfaceAnimation<'a> {
    pub faces: &'a [[u32; 3]],
    pub frames: &'a [Vec<[f64; 3]>],
    pub times: &'a [f64],
    /// Base colour (linear RGBA; multiplies the texture when there is one).
    pub color: [f64; 4],
    pub texture: Option<Texture<'a>>,
}

/// A base-colour texture: one coordinate per vertex (glTF's: v down the image) and a PNG.
pub struct Texture<'a> {
    pub uvs: &'a [[f64; 2]],
    pub png: &'a [u8],
}

/// A PNG as glTF viewers take it: the critical chunks (header, palette, image data, end) and
/// transparency kept, every other ancillary chunk (colour-space tags such as cHRM, iCCP, gAMA,
/// which the Khronos validator flags as unsupported; text; physical size) dropped. Chunks are
/// copied whole with their CRCs, so the image data is untouched (no decode and re-encode).
pub fn png_for_gltf(png: &[u8], file: &Path) -> Result<Vec<u8>> {
    const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    let bad = |msg: &str| Error::param("output.texture", format!("{}: {msg}", file.display()));
    if !png.starts_with(SIGNATURE) {
        return Err(bad("not a PNG file"));
    }
    let mut out = SIGNATURE.to_vec();
    let mut at = SIGNATURE.len();
    loop {
        let header = png
            .get(at..at + 8)
            .ok_or_else(|| bad("the file ends inside a chunk"))?;
        let len = u32::from_be_bytes(header[..4].try_into().expect("4 bytes")) as usize;
        let kind = &header[4..8];
        let end = at + 12 + len;
        let chunk = png
            .get(at..end)
            .ok_or_else(|| bad("the file ends inside a chunk"))?;
        let critical = kind[0].is_ascii_uppercase();
        if critical || kind == b"tRNS" {
            out.extend_from_slice(chunk);
        }
        at = end;
        if kind == b"IEND" {
            return Ok(out);
        }
    }
}

/// The frames kept: all up to [`MAX_TARGETS`], else evenly spaced ones with both ends.
pub fn kept_frames(count: usize) -> Vec<usize> {
    if count <= MAX_TARGETS {
        return (0..count).collect();
    }
    let mut keep: Vec<usize> = (0..MAX_TARGETS)
        .map(|i| (i as f64 * (count - 1) as f64 / (MAX_TARGETS - 1) as f64).round() as usize)
        .collect();
    keep.dedup();
    keep
}

/// Area-weighted vertex normals (unit; zero for a vertex no face uses).
pub fn vertex_normals(x: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut n = vec![[0.0; 3]; x.len()];
    for f in faces {
        let [a, b, c] = f.map(|v| x[v as usize]);
        let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let fn_ = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        for &v in f {
            for d in 0..3 {
                n[v as usize][d] += fn_[d];
            }
        }
    }
    for v in &mut n {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if l > 0.0 {
            *v = v.map(|c| c / l);
        }
    }
    n
}

/// Accumulates the binary buffer, its views and accessors.
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    /// Appends 4-byte-aligned data as a new buffer view; returns its index.
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    fn vec3(&mut self, values: &[[f32; 3]], with_bounds: bool) -> usize {
        let bytes: Vec<u8> = values
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = self.view(&bytes, Some(34962));
        let mut a = json!({"bufferView": view, "componentType": 5126, "count": values.len(), "type": "VEC3"});
        if with_bounds {
            let lo = [0, 1, 2].map(|d| values.iter().map(|p| p[d]).fold(f32::INFINITY, f32::min));
            let hi = [0, 1, 2].map(|d| {
                values
                    .iter()
                    .map(|p| p[d])
                    .fold(f32::NEG_INFINITY, f32::max)
            });
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn scalars(&mut self, values: &[f32], with_bounds: bool) -> usize {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, None);
        let mut a = json!({"bufferView": view, "componentType": 5126, "count": values.len(), "type": "SCALAR"});
        if with_bounds {
            a["min"] = json!([values.iter().copied().fold(f32::INFINITY, f32::min)]);
            a["max"] = json!([values.iter().copied().fold(f32::NEG_INFINITY, f32::max)]);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn indices(&mut self, faces: &[[u32; 3]]) -> usize {
        let bytes: Vec<u8> = faces
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = self.view(&bytes, Some(34963));
        self.accessors.push(json!({
            "bufferView": view, "componentType": 5125, "count": 3 * faces.len(), "type": "SCALAR",
        }));
        self.accessors.len() - 1
    }
}

fn f32x3(p: [f64; 3]) -> [f32; 3] {
    p.map(|c| c as f32)
}

/// The animation as `.glb` bytes.
pub fn glb_bytes(anim: &SurfaceAnimation) -> Result<Vec<u8>> {
    let frames = anim.frames;
    if frames.is_empty() || anim.faces.is_empty() {
        return Err(Error::param(
            "gltf",
            "nothing to write (no frame or no face)",
        ));
    }
    if anim.times.len() != frames.len() {
        return Err(Error::param("gltf", "one time per frame"));
    }
    let n = frames[0].len();
    if frames.iter().any(|f| f.len() != n) {
        return Err(Error::param("gltf", "every frame needs every vertex"));
    }
    if anim.faces.iter().flatten().any(|&v| v as usize >= n) {
        return Err(Error::param("gltf", "a face indexes past the vertices"));
    }
    if frames.iter().flatten().flatten().any(|c| !c.is_finite()) {
        return Err(Error::param("gltf", "positions are not finite"));
    }
    let keep = kept_frames(frames.len());
    let times: Vec<f32> = keep
        .iter()
        .map(|&k| (anim.times[k] - anim.times[0]) as f32)
        .collect();
    if times.windows(2).any(|w| w[1] <= w[0]) {
        return Err(Error::param("gltf", "frame times must increase"));
    }
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let base = &frames[0];
    let base_f: Vec<[f32; 3]> = base.iter().map(|&p| f32x3(p)).collect();
    let base_n = vertex_normals(base, anim.faces);
    let base_nf: Vec<[f32; 3]> = base_n.iter().map(|&p| f32x3(p)).collect();
    let indices = b.indices(anim.faces);
    let position = b.vec3(&base_f, true);
    let normal = b.vec3(&base_nf, false);
    let mut attributes = json!({"POSITION": position, "NORMAL": normal});
    let mut material = json!({
        "pbrMetallicRoughness": {
            "baseColorFactor": anim.color,
            "metallicFactor": 0.0,
            "roughnessFactor": 0.8
        },
        "doubleSided": true
    });
    let mut textured = None;
    if let Some(tex) = &anim.texture {
        if tex.uvs.len() != n || tex.uvs.iter().flatten().any(|c| !c.is_finite()) {
            return Err(Error::param(
                "gltf",
                "a texture needs one finite coordinate per vertex",
            ));
        }
        let uv: Vec<u8> = tex
            .uvs
            .iter()
            .flatten()
            .flat_map(|&c| (c as f32).to_le_bytes())
            .collect();
        let view = b.view(&uv, Some(34962));
        b.accessors
            .push(json!({"bufferView": view, "componentType": 5126, "count": n, "type": "VEC2"}));
        attributes["TEXCOORD_0"] = json!(b.accessors.len() - 1);
        material["pbrMetallicRoughness"]["baseColorTexture"] = json!({"index": 0});
        textured = Some(b.view(tex.png, None));
    }
    let mut targets = Vec::with_capacity(keep.len());
    for &k in &keep {
        let nk = vertex_normals(&frames[k], anim.faces);
        // Offsets in f32 from the f32 base, so base + offset is the frame's f32 position.
        let dp: Vec<[f32; 3]> = frames[k]
            .iter()
            .zip(&base_f)
            .map(|(p, q)| std::array::from_fn(|d| p[d] as f32 - q[d]))
            .collect();
        let dn: Vec<[f32; 3]> = nk
            .iter()
            .zip(&base_nf)
            .map(|(p, q)| std::array::from_fn(|d| p[d] as f32 - q[d]))
            .collect();
        let pa = b.vec3(&dp, true);
        let na = b.vec3(&dn, false);
        targets.push(json!({"POSITION": pa, "NORMAL": na}));
    }
    let t = keep.len();
    let input = if t > 1 {
        Some(b.scalars(&times, true))
    } else {
        None
    };
    let weights: Vec<f32> = (0..t)
        .flat_map(|k| (0..t).map(move |j| if j == k { 1.0 } else { 0.0 }))
        .collect();
    let output = if t > 1 {
        Some(b.scalars(&weights, false))
    } else {
        None
    };
    let mut initial = vec![0.0f32; t];
    initial[0] = 1.0;
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": concat!("romflex ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "romflex surface"}],
        "materials": [material],
        "meshes": [{
            "primitives": [{
                "attributes": attributes,
                "indices": indices,
                "material": 0,
                "mode": 4,
                "targets": targets
            }],
            "weights": initial,
            "extras": {"targetNames": keep.iter().map(|k| format!("frame {k}")).collect::<Vec<_>>()}
        }],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": 0}],
    });
    if let Some(view) = textured {
        doc["images"] = json!([{"bufferView": view, "mimeType": "image/png"}]);
        // Linear filtering, mipmapped minification, repeat (glTF's defaults, spelled out).
        doc["samplers"] = json!([{"magFilter": 9729, "minFilter": 9987}]);
        doc["textures"] = json!([{"sampler": 0, "source": 0}]);
    }
    if let (Some(input), Some(output)) = (input, output) {
        doc["animations"] = json!([{
            "name": "simulation",
            "samplers": [{"input": input, "output": output, "interpolation": "LINEAR"}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]
        }]);
    }
    let mut bin = b.bin;
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    doc["buffers"][0]["byteLength"] = json!(bin.len());
    let mut text = serde_json::to_vec(&doc).expect("the document serializes");
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let total32 = u32::try_from(total)
        .map_err(|_| Error::param("gltf", "the animation exceeds glb's 4 GiB limit"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    Ok(out)
}

/// Writes the animation to `path` (`.glb`).
pub fn write_glb(path: &Path, anim: &SurfaceAnimation) -> Result<()> {
    let bytes = glb_bytes(anim)?;
    crate::mesh::io::write_file(path, &bytes)
}
