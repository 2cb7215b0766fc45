//! Wavefront OBJ: the boundary surface written (outward-facing triangles, 1-based indices), and
//! a textured render surface read (positions, texture coordinates, faces).

use crate::error::{Error, Location, Result};
use crate::mesh::{TetMesh, boundary_faces};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

/// A textured triangle surface, one vertex per distinct (position, texture coordinate) pair of
/// the file, as glTF needs (a UV seam splits a position).
#[derive(Debug, Clone, PartialEq)]
pub struct TexturedSurface {
    pub positions: Vec<[f64; 3]>,
    /// glTF's convention: v runs down the image (OBJ's runs up: v_gltf = 1 − v_obj).
    pub uvs: Vec<[f64; 2]>,
    pub faces: Vec<[u32; 3]>,
}

/// Reads `v`, `vt` and `f` lines (polygons fan-triangulated; normals and materials ignored).
/// Every face corner needs a texture coordinate; bad numbers and indices name their line.
pub fn read_textured(path: &Path) -> Result<TexturedSurface> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let err = |line: usize, msg: String| Error::Parse {
        file: path.to_path_buf(),
        at: Location::Line(line),
        msg,
    };
    let (mut v, mut vt) = (Vec::<[f64; 3]>::new(), Vec::<[f64; 2]>::new());
    let mut corners: HashMap<(usize, usize), u32> = HashMap::new();
    let mut out = TexturedSurface {
        positions: Vec::new(),
        uvs: Vec::new(),
        faces: Vec::new(),
    };
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let mut words = line.split_whitespace();
        let numbers = |words: std::str::SplitWhitespace, n: usize| -> Result<Vec<f64>> {
            let x: Vec<f64> = words
                .take(n)
                .map(|w| {
                    w.parse::<f64>()
                        .map_err(|_| err(line_no, format!("bad number {w:?}")))
                })
                .collect::<Result<_>>()?;
            if x.len() < n || x.iter().any(|c| !c.is_finite()) {
                return Err(err(line_no, format!("expected {n} finite numbers")));
            }
            Ok(x)
        };
        match words.next() {
            Some("v") => {
                let x = numbers(words, 3)?;
                v.push([x[0], x[1], x[2]]);
            }
            Some("vt") => {
                let x = numbers(words, 2)?;
                vt.push([x[0], 1.0 - x[1]]);
            }
            Some("f") => {
                let mut face = Vec::new();
                for w in words {
                    let mut parts = w.split('/');
                    let index = |part: Option<&str>, count: usize, what: &str| -> Result<usize> {
                        let part = part.filter(|p| !p.is_empty()).ok_or_else(|| {
                            err(line_no, format!("corner {w:?} has no {what} index"))
                        })?;
                        let k: i64 = part
                            .parse()
                            .map_err(|_| err(line_no, format!("bad index {part:?}")))?;
                        // 1-based, or negative: relative to the end so far.
                        let k = if k < 0 { count as i64 + k } else { k - 1 };
                        usize::try_from(k)
                            .ok()
                            .filter(|&k| k < count)
                            .ok_or_else(|| {
                                err(
                                    line_no,
                                    format!("{what} index {part} out of range (1..={count})"),
                                )
                            })
                    };
                    let p = index(parts.next(), v.len(), "position")?;
                    let t = index(parts.next(), vt.len(), "texture coordinate")?;
                    let next = out.positions.len() as u32;
                    let id = *corners.entry((p, t)).or_insert(next);
                    if id == next {
                        out.positions.push(v[p]);
                        out.uvs.push(vt[t]);
                    }
                    face.push(id);
                }
                if face.len() < 3 {
                    return Err(err(line_no, "a face needs 3 corners".into()));
                }
                for k in 1..face.len() - 1 {
                    out.faces.push([face[0], face[k], face[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if out.faces.is_empty() {
        return Err(Error::Parse {
            file: path.to_path_buf(),
            at: Location::File,
            msg: "no faces".into(),
        });
    }
    Ok(out)
}

/// Writes the boundary of `mesh` at `positions`; only boundary vertices are emitted.
pub fn write_boundary(mesh: &TetMesh, positions: &[[f64; 3]]) -> String {
    write_faces(&boundary_faces(mesh), positions)
}

/// Writes the given triangles (indices into `positions`), compacting the vertex list.
pub fn write_faces(faces: &[[u32; 3]], positions: &[[f64; 3]]) -> String {
    let mut index = vec![u32::MAX; positions.len()];
    let mut order = Vec::new();
    for f in faces {
        for &v in f {
            if index[v as usize] == u32::MAX {
                index[v as usize] = order.len() as u32;
                order.push(v);
            }
        }
    }
    let mut s = String::with_capacity(40 * (order.len() + faces.len()) + 32);
    s.push_str("# romflex boundary surface\n");
    for &v in &order {
        let p = positions[v as usize];
        let _ = writeln!(s, "v {:?} {:?} {:?}", p[0], p[1], p[2]);
    }
    for f in faces {
        let _ = writeln!(
            s,
            "f {} {} {}",
            index[f[0] as usize] + 1,
            index[f[1] as usize] + 1,
            index[f[2] as usize] + 1
        );
    }
    s
}
