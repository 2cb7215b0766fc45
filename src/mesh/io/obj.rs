//! Wavefront OBJ of the boundary surface (outward-facing triangles, 1-based indices).

use crate::mesh::{TetMesh, boundary_faces};
use std::fmt::Write as _;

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
