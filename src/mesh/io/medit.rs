//! MEDIT `.mesh` (ASCII): `Vertices` and `Tetrahedra` are read, every other section is skipped.

use super::{LoadedMesh, cursor::Tokens};
use crate::error::Result;
use crate::mesh::TetMesh;
use std::fmt::Write as _;
use std::path::Path;

/// Number of tokens per entry of the sections we skip, for a 3D mesh.
fn entry_width(keyword: &str) -> Option<usize> {
    Some(match keyword {
        "Edges" => 3,
        "Triangles" => 4,
        "Quadrilaterals" => 5,
        "Hexahedra" => 9,
        "Prisms" => 7,
        "Pyramids" => 6,
        "Corners" | "RequiredVertices" | "Ridges" | "RequiredEdges" | "RequiredTriangles" => 1,
        "Normals" | "Tangents" => 3,
        "NormalAtVertices" | "TangentAtEdges" => 2,
        "NormalAtTriangleVertices" => 3,
        _ => return None,
    })
}

pub fn parse(file: &Path, text: &str) -> Result<LoadedMesh> {
    let mut tok = Tokens::new(file, text, Some('#'));
    let mut vertices: Option<Vec<[f64; 3]>> = None;
    type TetSection = (Vec<[u32; 4]>, Vec<i32>, Vec<u32>);
    let mut tets: Option<TetSection> = None;
    let mut saw_header = false;
    while let Some((kw, line)) = tok.next_token() {
        match kw {
            "MeshVersionFormatted" => {
                let v = tok.expect_usize("the MeshVersionFormatted value")?;
                if !(1..=4).contains(&v) {
                    return Err(tok.err_at(line, format!("unknown MeshVersionFormatted {v}")));
                }
                saw_header = true;
            }
            "Dimension" => {
                let d = tok.expect_usize("the dimension")?;
                if d != 3 {
                    return Err(tok.err_at(
                        line,
                        format!("only 3D meshes are supported, found Dimension {d}"),
                    ));
                }
            }
            "Vertices" => {
                if vertices.is_some() {
                    return Err(tok.err_at(line, "a second `Vertices` section"));
                }
                let n = tok.expect_usize("the vertex count")?;
                let mut v = Vec::with_capacity(n.min(1 << 20));
                for i in 0..n {
                    let what = format!("vertex {}", i + 1);
                    let p = [
                        tok.expect_f64(&what)?,
                        tok.expect_f64(&what)?,
                        tok.expect_f64(&what)?,
                    ];
                    tok.expect_i64(&format!("the reference of {what}"))?;
                    v.push(p);
                }
                vertices = Some(v);
            }
            "Tetrahedra" => {
                if tets.is_some() {
                    return Err(tok.err_at(line, "a second `Tetrahedra` section"));
                }
                let n = tok.expect_usize("the tetrahedron count")?;
                let mut t = Vec::with_capacity(n.min(1 << 20));
                let mut refs = Vec::with_capacity(n.min(1 << 20));
                let mut lines = Vec::with_capacity(n.min(1 << 20));
                for i in 0..n {
                    let mut tet = [0u32; 4];
                    let mut first_line = 0;
                    for (c, slot) in tet.iter_mut().enumerate() {
                        let (s, l) = tok.expect_token("a tetrahedron")?;
                        if c == 0 {
                            first_line = l;
                        }
                        let idx: u64 = s.parse().map_err(|_| {
                            tok.err_at(
                                l,
                                format!(
                                    "tetrahedron {}: expected a vertex index, found `{s}`",
                                    i + 1
                                ),
                            )
                        })?;
                        if idx == 0 || idx > u32::MAX as u64 {
                            return Err(tok.err_at(l, format!("tetrahedron {}: vertex index {idx} out of range (indices are 1-based)", i + 1)));
                        }
                        *slot = (idx - 1) as u32;
                    }
                    let r = tok.expect_i64(&format!("the reference of tetrahedron {}", i + 1))?;
                    refs.push(r.clamp(i32::MIN as i64, i32::MAX as i64) as i32);
                    t.push(tet);
                    lines.push(first_line as u32);
                }
                tets = Some((t, refs, lines));
            }
            "End" => break,
            other => match entry_width(other) {
                Some(w) => {
                    let n = tok.expect_usize(&format!("the `{other}` count"))?;
                    for _ in 0..n * w {
                        tok.expect_token(&format!("the `{other}` section"))?;
                    }
                }
                None => return Err(tok.err_at(line, format!("unknown keyword `{other}`"))),
            },
        }
    }
    if !saw_header {
        return Err(tok.err_at(1, "not a MEDIT file: `MeshVersionFormatted` is missing"));
    }
    let vertices = vertices.ok_or_else(|| tok.err("no `Vertices` section"))?;
    let (tets, refs, lines) = tets.ok_or_else(|| tok.err("no `Tetrahedra` section"))?;
    let n = vertices.len();
    if let Some((i, t)) = tets
        .iter()
        .enumerate()
        .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
    {
        return Err(tok.err_at(
            lines[i] as usize,
            format!(
                "tetrahedron {} references vertex {} but the file has {n} vertices",
                i + 1,
                t.iter().max().unwrap() + 1
            ),
        ));
    }
    let tet_locations = Some(
        lines
            .iter()
            .map(|&l| crate::error::Location::Line(l as usize))
            .collect(),
    );
    Ok(LoadedMesh {
        mesh: TetMesh { vertices, tets },
        labels: Some(refs),
        tet_locations,
    })
}

pub fn write(mesh: &TetMesh, labels: Option<&[i32]>) -> String {
    let mut s = String::with_capacity(64 * (mesh.vertices.len() + mesh.tets.len()) + 128);
    s.push_str("MeshVersionFormatted 2\nDimension 3\n\nVertices\n");
    let _ = writeln!(s, "{}", mesh.vertices.len());
    for p in &mesh.vertices {
        let _ = writeln!(s, "{:?} {:?} {:?} 0", p[0], p[1], p[2]);
    }
    let _ = writeln!(s, "\nTetrahedra\n{}", mesh.tets.len());
    for (i, t) in mesh.tets.iter().enumerate() {
        let r = labels.map_or(0, |l| l[i]);
        let _ = writeln!(s, "{} {} {} {} {r}", t[0] + 1, t[1] + 1, t[2] + 1, t[3] + 1);
    }
    s.push_str("\nEnd\n");
    s
}
