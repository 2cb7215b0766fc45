//! TetGen `.node` + `.ele`. Indices may start at 0 or 1 (TetGen's `-z`); the first index in
//! the `.node` file decides, as TetGen itself does. The first `.ele` attribute is the label.

use super::{LoadedMesh, cursor::Tokens};
use crate::error::Result;
use crate::mesh::TetMesh;
use std::path::Path;

pub fn parse(
    node_file: &Path,
    node_text: &str,
    ele_file: &Path,
    ele_text: &str,
) -> Result<LoadedMesh> {
    let mut tok = Tokens::new(node_file, node_text, Some('#'));
    let n = tok.expect_usize("the point count")?;
    let dim = tok.expect_usize("the dimension")?;
    if dim != 3 {
        return Err(tok.err(format!("dimension must be 3, found {dim}")));
    }
    let nattr = tok.expect_usize("the attribute count")?;
    let nmark = tok.expect_usize("the boundary-marker flag")?;
    if nmark > 1 {
        return Err(tok.err(format!(
            "boundary-marker flag must be 0 or 1, found {nmark}"
        )));
    }
    let mut vertices = Vec::with_capacity(n.min(1 << 20));
    let mut first_index = 0usize;
    for i in 0..n {
        let idx = tok.expect_usize("a point index")?;
        if i == 0 {
            if idx > 1 {
                return Err(tok.err(format!("the first point index must be 0 or 1, found {idx}")));
            }
            first_index = idx;
        } else if idx != first_index + i {
            return Err(tok.err(format!(
                "point index {idx} out of sequence (expected {})",
                first_index + i
            )));
        }
        let what = format!("point {idx}");
        vertices.push([
            tok.expect_f64(&what)?,
            tok.expect_f64(&what)?,
            tok.expect_f64(&what)?,
        ]);
        for _ in 0..nattr + nmark {
            tok.expect_token(&format!("the attributes of point {idx}"))?;
        }
    }
    if let Some((t, _)) = tok.next_token() {
        return Err(tok.err(format!(
            "unexpected `{t}` after the {n} points (wrong count?)"
        )));
    }

    let mut tok = Tokens::new(ele_file, ele_text, Some('#'));
    let m = tok.expect_usize("the tetrahedron count")?;
    let per = tok.expect_usize("the nodes per tetrahedron")?;
    if per != 4 && per != 10 {
        return Err(tok.err(format!(
            "nodes per tetrahedron must be 4 or 10, found {per}"
        )));
    }
    let eattr = tok.expect_usize("the attribute count")?;
    let mut tets = Vec::with_capacity(m.min(1 << 20));
    let mut labels = Vec::with_capacity(m.min(1 << 20));
    let mut locations = Vec::with_capacity(m.min(1 << 20));
    for i in 0..m {
        let idx = tok.expect_usize("a tetrahedron index")?;
        locations.push(crate::error::Location::Line(tok.line()));
        if idx != first_index + i {
            return Err(tok.err(format!(
                "tetrahedron index {idx} out of sequence (expected {})",
                first_index + i
            )));
        }
        let mut tet = [0u32; 4];
        for c in 0..per {
            let v = tok.expect_usize(&format!("a corner of tetrahedron {idx}"))?;
            if v < first_index || v - first_index >= n {
                return Err(tok.err(format!(
                    "tetrahedron {idx} references point {v}, which does not exist"
                )));
            }
            // Quadratic (10-node) tets: the first four nodes are the corners.
            if let Some(slot) = tet.get_mut(c) {
                *slot = (v - first_index) as u32;
            }
        }
        let mut label = 0;
        for a in 0..eattr {
            let (s, _) = tok.expect_token(&format!("the attributes of tetrahedron {idx}"))?;
            if a == 0 {
                label = s
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .map_or(0, |v| v as i32);
            }
        }
        tets.push(tet);
        labels.push(label);
    }
    if let Some((t, _)) = tok.next_token() {
        return Err(tok.err(format!(
            "unexpected `{t}` after the {m} tetrahedra (wrong count?)"
        )));
    }
    Ok(LoadedMesh {
        mesh: TetMesh { vertices, tets },
        labels: Some(labels),
        tet_locations: Some(locations),
    })
}

/// Writes TetGen `.node` and `.ele` text (1-based), the label as the tet attribute.
pub fn write(mesh: &TetMesh, labels: Option<&[i32]>) -> (String, String) {
    use std::fmt::Write as _;
    let mut node = format!("{} 3 0 0\n", mesh.vertices.len());
    for (i, p) in mesh.vertices.iter().enumerate() {
        let _ = writeln!(node, "{} {:?} {:?} {:?}", i + 1, p[0], p[1], p[2]);
    }
    let mut ele = format!("{} 4 {}\n", mesh.tets.len(), u8::from(labels.is_some()));
    for (i, t) in mesh.tets.iter().enumerate() {
        let _ = write!(
            ele,
            "{} {} {} {} {}",
            i + 1,
            t[0] + 1,
            t[1] + 1,
            t[2] + 1,
            t[3] + 1
        );
        if let Some(l) = labels {
            let _ = write!(ele, " {}", l[i]);
        }
        ele.push('\n');
    }
    (node, ele)
}
