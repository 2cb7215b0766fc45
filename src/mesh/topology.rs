//! Mesh connectivity: boundary faces, vertex adjacency and connected components.

use super::TetMesh;

/// The four faces of a tet (a, b, c, d), each ordered so its normal points away from the
/// opposite corner when the tet is positively oriented.
pub(crate) const TET_FACES: [[usize; 3]; 4] = [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]];

/// Faces that belong to exactly one tet, outward oriented, in a deterministic order
/// (sorted by their sorted vertex triple).
pub fn boundary_faces(mesh: &TetMesh) -> Vec<[u32; 3]> {
    let mut faces: Vec<([u32; 3], [u32; 3])> = Vec::with_capacity(mesh.tets.len() * 4);
    for tet in &mesh.tets {
        for f in TET_FACES {
            let oriented = [tet[f[0]], tet[f[1]], tet[f[2]]];
            let mut key = oriented;
            key.sort_unstable();
            faces.push((key, oriented));
        }
    }
    faces.sort_unstable_by_key(|a| a.0);
    let mut out = Vec::new();
    let mut i = 0;
    while i < faces.len() {
        let mut j = i + 1;
        while j < faces.len() && faces[j].0 == faces[i].0 {
            j += 1;
        }
        if j - i == 1 {
            out.push(faces[i].1);
        }
        i = j;
    }
    out
}

/// Labels each vertex with its connected component (through shared tets); returns
/// (labels, number of components). Vertices used by no tet form components of their own.
pub fn connected_components(mesh: &TetMesh) -> (Vec<u32>, usize) {
    let n = mesh.vertices.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let p = parent[x as usize];
            parent[x as usize] = parent[p as usize];
            x = p;
        }
        x
    }
    for tet in &mesh.tets {
        for &v in &tet[1..] {
            let (a, b) = (find(&mut parent, tet[0]), find(&mut parent, v));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut label = vec![u32::MAX; n];
    let mut count = 0u32;
    let mut roots = vec![u32::MAX; n];
    for (v, l) in label.iter_mut().enumerate() {
        let r = find(&mut parent, v as u32) as usize;
        if roots[r] == u32::MAX {
            roots[r] = count;
            count += 1;
        }
        *l = roots[r];
    }
    (label, count as usize)
}
