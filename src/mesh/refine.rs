//! Uniform 1:8 refinement of a tet mesh (Bey's red refinement): every edge is halved, each tet
//! becomes its four corner tets and the four of its inner octahedron, split along one diagonal.
//! The same geometry at half the edge length: what separates a mesh's discretization error
//! from other errors measured on it (eigenvalues fall by O(h²) toward the continuum's).

use super::TetMesh;
use std::collections::HashMap;

/// The refined mesh: the old vertices first (same indices), then one per edge; children are
/// positively oriented when their parent is.
pub fn refine(mesh: &TetMesh) -> TetMesh {
    let mut vertices = mesh.vertices.clone();
    let mut midpoint: HashMap<(u32, u32), u32> = HashMap::new();
    let mut mid = |a: u32, b: u32, vertices: &mut Vec<[f64; 3]>| -> u32 {
        let key = (a.min(b), a.max(b));
        *midpoint.entry(key).or_insert_with(|| {
            let (p, q) = (vertices[a as usize], vertices[b as usize]);
            vertices.push([0, 1, 2].map(|d| 0.5 * (p[d] + q[d])));
            (vertices.len() - 1) as u32
        })
    };
    let mut tets = Vec::with_capacity(8 * mesh.tets.len());
    for &[x0, x1, x2, x3] in &mesh.tets {
        let m01 = mid(x0, x1, &mut vertices);
        let m02 = mid(x0, x2, &mut vertices);
        let m03 = mid(x0, x3, &mut vertices);
        let m12 = mid(x1, x2, &mut vertices);
        let m13 = mid(x1, x3, &mut vertices);
        let m23 = mid(x2, x3, &mut vertices);
        let children = [
            [x0, m01, m02, m03],
            [m01, x1, m12, m13],
            [m02, m12, x2, m23],
            [m03, m13, m23, x3],
            [m01, m02, m03, m13],
            [m01, m02, m12, m13],
            [m02, m03, m13, m23],
            [m02, m12, m13, m23],
        ];
        for mut c in children {
            let corners = c.map(|v| vertices[v as usize]);
            if super::signed_volume(&corners) < 0.0 {
                c.swap(2, 3);
            }
            tets.push(c);
        }
    }
    TetMesh { vertices, tets }
}

#[cfg(test)]
mod tests {
    #[test]
    fn refinement_keeps_volume_and_orientation() {
        let mesh = crate::mesh::generate::box_mesh([1.0, 0.5, 0.3], [3, 2, 2]).unwrap();
        let fine = super::refine(&mesh);
        assert_eq!(fine.num_tets(), 8 * mesh.num_tets());
        let edges: std::collections::HashSet<(u32, u32)> = mesh
            .tets
            .iter()
            .flat_map(|t| {
                (0..4).flat_map(move |i| (i + 1..4).map(move |j| (t[i].min(t[j]), t[i].max(t[j]))))
            })
            .collect();
        assert_eq!(fine.num_vertices(), mesh.num_vertices() + edges.len());
        assert!((fine.total_volume() - mesh.total_volume()).abs() < 1e-12);
        assert!((0..fine.num_tets()).all(|t| fine.signed_volume(t) > 0.0));
    }
}
