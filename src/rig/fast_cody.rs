//! Reader for the rig and animation JSON files of fast_cody / the rigrats Blender add-on, the
//! format artists already export:
//!
//! - rig: `V` (surface vertices, s × 3), `F` (surface triangles), `W` (s × b bone weights on the
//!   surface), `p0` (b × 3 × 4 rest world transforms [R | t]), `lengths`, `pI` (parents);
//! - animation: `P` (frames × b × 3 × 4 world transforms).
//!
//! Bones are driven by the relative transforms P[f, b] P0[b]⁻¹ (fast_cody's `world2rel`), one
//! frame per `frame_dt`. Surface weights reach the tet mesh as fast_cody carries them: each rig
//! vertex's weights go to its closest mesh vertex, are diffused into the rest of the mesh
//! (heat step τ = 10⁴ in the file's units), and each column is rescaled to [0, 1].

use super::diffusion::{Diffusion, normalize_columns};
use super::{Affine, Animation, Track, compose, invert, scaled};
use crate::error::{Error, Location, Result};
use crate::mesh::TetMesh;
use faer::Mat;
use rayon::prelude::*;
use serde::Deserialize;
use std::path::Path;

/// fast_cody's weight diffusion time, in the rig file's length units squared.
const DIFFUSION_TIME: f64 = 1e4;

#[derive(Deserialize)]
struct RigFile {
    #[serde(rename = "V")]
    v: Vec<Vec<f64>>,
    #[serde(rename = "W")]
    w: Vec<Vec<f64>>,
    /// The render surface's triangles (on `V`), when the file has them.
    #[serde(rename = "F", default)]
    f: Vec<Vec<i64>>,
    p0: Vec<Vec<Vec<f64>>>,
    #[serde(rename = "pI", default)]
    parents: Vec<i64>,
}

#[derive(Deserialize)]
struct AnimationFile {
    #[serde(rename = "P")]
    p: Vec<Vec<Vec<Vec<f64>>>>,
}

/// A rig as read from file (still on its own surface, in the file's units).
#[derive(Debug, Clone)]
pub struct SurfaceRig {
    /// The rig's (render) surface: vertices and, when the file gives `F`, triangles.
    pub vertices: Vec<[f64; 3]>,
    pub faces: Vec<[u32; 3]>,
    /// s × b weights.
    pub weights: Mat<f64>,
    /// Rest world transform of each bone.
    pub rest: Vec<Affine>,
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::Parse {
        file: path.to_path_buf(),
        at: Location::Line(e.line()),
        msg: e.to_string(),
    })
}

fn shape_error(path: &Path, msg: String) -> Error {
    Error::Parse {
        file: path.to_path_buf(),
        at: Location::File,
        msg,
    }
}

fn affine(path: &Path, what: &str, m: &[Vec<f64>]) -> Result<Affine> {
    if m.len() != 3 || m.iter().any(|r| r.len() != 4) {
        return Err(shape_error(path, format!("{what} must be a 3 × 4 matrix")));
    }
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(shape_error(path, format!("{what} is not finite")));
    }
    Ok(std::array::from_fn(|r| {
        [m[r][0], m[r][1], m[r][2], m[r][3]]
    }))
}

/// Reads a fast_cody rig JSON file.
pub fn read_rig(path: &Path) -> Result<SurfaceRig> {
    let f: RigFile = read_json(path)?;
    let b = f.p0.len();
    if b == 0 {
        return Err(shape_error(path, "`p0` lists no bone".into()));
    }
    if !f.parents.is_empty() && f.parents.len() != b {
        return Err(shape_error(
            path,
            format!("`pI` has {} entries for {b} bones", f.parents.len()),
        ));
    }
    if f.v.is_empty() || f.v.len() != f.w.len() {
        return Err(shape_error(
            path,
            format!(
                "`V` has {} rows and `W` {}: one weight row per rig vertex",
                f.v.len(),
                f.w.len()
            ),
        ));
    }
    let mut vertices = Vec::with_capacity(f.v.len());
    for (i, p) in f.v.iter().enumerate() {
        if p.len() != 3 || p.iter().any(|x| !x.is_finite()) {
            return Err(shape_error(
                path,
                format!("`V` row {i}: expected 3 finite numbers"),
            ));
        }
        vertices.push([p[0], p[1], p[2]]);
    }
    let mut weights = Mat::<f64>::zeros(f.w.len(), b);
    for (i, row) in f.w.iter().enumerate() {
        if row.len() != b || row.iter().any(|x| !x.is_finite()) {
            return Err(shape_error(
                path,
                format!("`W` row {i}: expected {b} finite weights (one per bone)"),
            ));
        }
        for k in 0..b {
            weights[(i, k)] = row[k];
        }
    }
    let rest =
        f.p0.iter()
            .enumerate()
            .map(|(k, m)| affine(path, &format!("`p0` of bone {k}"), m))
            .collect::<Result<Vec<_>>>()?;
    let mut faces = Vec::with_capacity(f.f.len());
    for (i, tri) in f.f.iter().enumerate() {
        match tri.as_slice() {
            [a, b, c]
                if [a, b, c]
                    .iter()
                    .all(|&&v| v >= 0 && (v as usize) < vertices.len()) =>
            {
                faces.push([*a as u32, *b as u32, *c as u32]);
            }
            _ => {
                return Err(shape_error(
                    path,
                    format!(
                        "`F` row {i}: expected 3 indices into `V` ({} vertices)",
                        vertices.len()
                    ),
                ));
            }
        }
    }
    Ok(SurfaceRig {
        vertices,
        faces,
        weights,
        rest,
    })
}

/// Reads a fast_cody animation JSON file into per-bone tracks of relative transforms
/// P[f, b] P0[b]⁻¹, frame f at time f · `frame_dt`, for coordinates scaled by `scale`.
pub fn read_animation(
    path: &Path,
    rig: &SurfaceRig,
    frame_dt: f64,
    scale: f64,
    looping: bool,
) -> Result<Animation> {
    let f: AnimationFile = read_json(path)?;
    if f.p.is_empty() {
        return Err(shape_error(path, "`P` has no frame".into()));
    }
    let b = rig.rest.len();
    let rest_inv = rig
        .rest
        .iter()
        .enumerate()
        .map(|(k, p)| {
            invert(p).ok_or_else(|| {
                Error::param("rig", format!("rest transform of bone {k} is singular"))
            })
        })
        .collect::<Result<Vec<_>>>()?;
    // Each bone turns about its rest origin (the translation of its rest transform).
    let mut tracks: Vec<Track> = rig
        .rest
        .iter()
        .map(|p0| Track {
            times: Vec::with_capacity(f.p.len()),
            poses: Vec::with_capacity(f.p.len()),
            pivot: [p0[0][3] * scale, p0[1][3] * scale, p0[2][3] * scale],
        })
        .collect();
    for (fr, frame) in f.p.iter().enumerate() {
        if frame.len() != b {
            return Err(shape_error(
                path,
                format!("frame {fr} has {} bones, the rig {b}", frame.len()),
            ));
        }
        for (k, m) in frame.iter().enumerate() {
            let world = affine(path, &format!("frame {fr}, bone {k}"), m)?;
            tracks[k].times.push(fr as f64 * frame_dt);
            tracks[k]
                .poses
                .push(scaled(&compose(&world, &rest_inv[k]), scale));
        }
    }
    Animation::new(tracks, looping).map_err(|e| shape_error(path, e.to_string()))
}

/// The rig's surface weights carried to the tet mesh (whose coordinates are the file's times
/// `scale`): snapped to the closest mesh vertex, diffused, columns rescaled to [0, 1].
pub fn transfer_weights(
    mesh: &TetMesh,
    diffusion: &Diffusion,
    rig: &SurfaceRig,
    scale: f64,
) -> Result<Mat<f64>> {
    let n = mesh.num_vertices();
    let queries: Vec<[f64; 3]> = rig.vertices.iter().map(|p| p.map(|c| c * scale)).collect();
    let nearest = nearest_vertices(&mesh.vertices, &queries);
    let b = rig.weights.ncols();
    let mut fixed = vec![false; n];
    let mut values = Mat::<f64>::zeros(n, b);
    for (s, &v) in nearest.iter().enumerate() {
        fixed[v] = true;
        for k in 0..b {
            values[(v, k)] = rig.weights[(s, k)];
        }
    }
    let mut w = diffusion.diffuse(&fixed, &values, Some(DIFFUSION_TIME * scale * scale))?;
    normalize_columns(&mut w);
    Ok(w)
}

/// The index of the closest point of `points` to each query, exactly. Points are sorted by x
/// and each query scans outward from its x until the x gap alone exceeds the best distance:
/// for queries that lie on (or next to) mesh vertices, as rig surfaces do, a handful of
/// candidates each. Written here because a sweep this small needs no spatial-index crate.
pub fn nearest_vertices(points: &[[f64; 3]], queries: &[[f64; 3]]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| points[a][0].total_cmp(&points[b][0]));
    let xs: Vec<f64> = order.iter().map(|&i| points[i][0]).collect();
    let d2 = |p: &[f64; 3], q: &[f64; 3]| {
        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
    };
    queries
        .par_iter()
        .map(|q| {
            let start = xs.partition_point(|&x| x < q[0]);
            let mut best = (f64::INFINITY, usize::MAX);
            // Ties go to the lower index, so the result does not depend on the scan order.
            let consider = |k: usize, best: &mut (f64, usize)| {
                let i = order[k];
                let d = d2(&points[i], q);
                if d < best.0 || (d == best.0 && i < best.1) {
                    *best = (d, i);
                }
            };
            let mut up = start;
            while up < xs.len() && (xs[up] - q[0]).powi(2) <= best.0 {
                consider(up, &mut best);
                up += 1;
            }
            let mut down = start;
            while down > 0 && (q[0] - xs[down - 1]).powi(2) <= best.0 {
                consider(down - 1, &mut best);
                down -= 1;
            }
            best.1
        })
        .collect()
}
