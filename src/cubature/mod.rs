//! Clustered cubature: tets grouped into clusters that share one rotation in the reduced
//! integrator. Clusters come from volume-weighted k-means on per-tet mode features (k-means++
//! seeding, fixed seed), are split into vertex-connected pieces (a rotation shared across a gap
//! would couple unrelated parts), and define the weighted averaging operator G (clusters × tets).
//!
//! Every parallel reduction sums fixed-size chunks in order, so results are bit-identical on any
//! number of threads.

mod kmeans;

pub use kmeans::{KMeansOptions, kmeans};

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use crate::subspace::Subspace;

/// Cluster index of every tet; clusters are numbered 0..count in order of their first tet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Clusters {
    pub of_tet: Vec<u32>,
    pub count: usize,
}

impl Clusters {
    /// One cluster per tet: the clustered energy is then the exact per-tet energy.
    pub fn per_tet(num_tets: usize) -> Self {
        Clusters {
            of_tet: (0..num_tets as u32).collect(),
            count: num_tets,
        }
    }

    /// The tets of each cluster, CSR (offsets, tet indices in increasing order).
    pub fn members(&self) -> (Vec<usize>, Vec<u32>) {
        let mut ptr = vec![0usize; self.count + 1];
        for &c in &self.of_tet {
            ptr[c as usize + 1] += 1;
        }
        for c in 0..self.count {
            ptr[c + 1] += ptr[c];
        }
        let mut fill = ptr.clone();
        let mut tets = vec![0u32; self.of_tet.len()];
        for (t, &c) in self.of_tet.iter().enumerate() {
            tets[fill[c as usize]] = t as u32;
            fill[c as usize] += 1;
        }
        (ptr, tets)
    }

    /// G: row c averages over cluster c's tets with weights ∝ `tet_weight` (volume for the plain
    /// average; volume × stiffness where the average must minimize a stiffness-weighted fit).
    pub fn averaging_operator(&self, tet_weight: &[f64]) -> Result<ClusterAverage> {
        if tet_weight.len() != self.of_tet.len() {
            return Err(Error::param(
                "cluster weights",
                format!(
                    "{} weights for {} tets",
                    tet_weight.len(),
                    self.of_tet.len()
                ),
            ));
        }
        let (ptr, tets) = self.members();
        let mut weights = vec![0.0; tets.len()];
        let mut totals = vec![0.0; self.count];
        for c in 0..self.count {
            let total: f64 = tets[ptr[c]..ptr[c + 1]]
                .iter()
                .map(|&t| tet_weight[t as usize])
                .sum();
            if !(total.is_finite() && total > 0.0) {
                return Err(Error::param(
                    "clusters",
                    format!("cluster {c} has total weight {total} (empty or degenerate)"),
                ));
            }
            for q in ptr[c]..ptr[c + 1] {
                weights[q] = tet_weight[tets[q] as usize] / total;
            }
            totals[c] = total;
        }
        Ok(ClusterAverage {
            ptr,
            tets,
            weights,
            totals,
        })
    }

    /// One cubature tet per cluster, as subspace mixed FEM does (Trusty et al. 2023): the member
    /// whose feature vector (`f` per tet, row-major) is nearest the cluster's volume-weighted
    /// feature centroid, with weight 1, carrying the cluster's whole volume (`totals`).
    pub fn representatives(
        &self,
        tet_features: &[f64],
        f: usize,
        volume: &[f64],
    ) -> Result<ClusterAverage> {
        if tet_features.len() != f * self.of_tet.len() || volume.len() != self.of_tet.len() {
            return Err(Error::param(
                "cubature",
                "one feature vector and one volume per tet",
            ));
        }
        let avg = self.averaging_operator(volume)?;
        let mut tets = Vec::with_capacity(self.count);
        for c in 0..self.count {
            let members = avg.ptr[c]..avg.ptr[c + 1];
            let mut centroid = vec![0.0; f];
            for q in members.clone() {
                let t = avg.tets[q] as usize;
                for (m, x) in centroid.iter_mut().zip(&tet_features[f * t..f * t + f]) {
                    *m += avg.weights[q] * x;
                }
            }
            let distance = |q: usize| -> f64 {
                let t = avg.tets[q] as usize;
                let x = &tet_features[f * t..f * t + f];
                x.iter().zip(&centroid).map(|(a, b)| (a - b).powi(2)).sum()
            };
            let best = members
                .min_by(|&a, &b| distance(a).total_cmp(&distance(b)))
                .expect("averaging_operator rejects empty clusters");
            tets.push(avg.tets[best]);
        }
        Ok(ClusterAverage {
            ptr: (0..=self.count).collect(),
            tets,
            weights: vec![1.0; self.count],
            totals: avg.totals,
        })
    }

    /// Splits every cluster into its vertex-connected components (tets sharing a vertex).
    pub fn split_connected(&self, mesh: &TetMesh) -> Clusters {
        let nt = mesh.num_tets();
        let mut parent: Vec<u32> = (0..nt as u32).collect();
        fn find(p: &mut [u32], mut x: u32) -> u32 {
            while p[x as usize] != x {
                p[x as usize] = p[p[x as usize] as usize];
                x = p[x as usize];
            }
            x
        }
        // Per vertex, union each incident tet with the first incident tet of the same cluster.
        let (vptr, vtets) = vertex_tets(mesh);
        let mut firsts: Vec<(u32, u32)> = Vec::new();
        for v in 0..mesh.num_vertices() {
            firsts.clear();
            for &t in &vtets[vptr[v]..vptr[v + 1]] {
                let c = self.of_tet[t as usize];
                match firsts.iter().find(|(cc, _)| *cc == c) {
                    Some(&(_, first)) => {
                        let (a, b) = (find(&mut parent, first), find(&mut parent, t));
                        if a != b {
                            parent[a.max(b) as usize] = a.min(b);
                        }
                    }
                    None => firsts.push((c, t)),
                }
            }
        }
        let mut label = vec![u32::MAX; nt];
        let mut of_tet = vec![0u32; nt];
        let mut count = 0u32;
        for t in 0..nt {
            let root = find(&mut parent, t as u32) as usize;
            if label[root] == u32::MAX {
                label[root] = count;
                count += 1;
            }
            of_tet[t] = label[root];
        }
        Clusters {
            of_tet,
            count: count as usize,
        }
    }
}

/// The tets incident to each vertex, CSR.
fn vertex_tets(mesh: &TetMesh) -> (Vec<usize>, Vec<u32>) {
    let n = mesh.num_vertices();
    let mut ptr = vec![0usize; n + 1];
    for t in &mesh.tets {
        for &v in t {
            ptr[v as usize + 1] += 1;
        }
    }
    for v in 0..n {
        ptr[v + 1] += ptr[v];
    }
    let mut fill = ptr.clone();
    let mut tets = vec![0u32; ptr[n]];
    for (ti, t) in mesh.tets.iter().enumerate() {
        for &v in t {
            tets[fill[v as usize]] = ti as u32;
            fill[v as usize] += 1;
        }
    }
    (ptr, tets)
}

/// Sparse G (clusters × tets), CSR: row c holds cluster c's tets and weights summing to 1;
/// `totals[c]` is the cluster's unnormalized total weight.
#[derive(Debug, Clone)]
pub struct ClusterAverage {
    pub ptr: Vec<usize>,
    pub tets: Vec<u32>,
    pub weights: Vec<f64>,
    pub totals: Vec<f64>,
}

impl ClusterAverage {
    pub fn num_clusters(&self) -> usize {
        self.totals.len()
    }

    /// G x for one value per tet.
    pub fn apply(&self, per_tet: &[f64]) -> Vec<f64> {
        (0..self.num_clusters())
            .map(|c| {
                (self.ptr[c]..self.ptr[c + 1])
                    .map(|q| self.weights[q] * per_tet[self.tets[q] as usize])
                    .sum()
            })
            .collect()
    }
}

/// Per-tet features: the mean of the tet's four vertex features (`f` per vertex, row-major).
pub fn tet_features(mesh: &TetMesh, vertex_features: &[f64], f: usize) -> Vec<f64> {
    let mut out = vec![0.0; mesh.num_tets() * f];
    for (t, tet) in mesh.tets.iter().enumerate() {
        for &v in tet {
            let src = &vertex_features[v as usize * f..(v as usize + 1) * f];
            for (o, s) in out[t * f..(t + 1) * f].iter_mut().zip(src) {
                *o += 0.25 * s;
            }
        }
    }
    out
}

/// Per-vertex features for a basis without eigenvalues (POD, neural): its three rows per vertex.
pub fn basis_features(basis: &dyn Subspace) -> (Vec<f64>, usize) {
    let (n, f) = (basis.num_vertices(), 3 * basis.dim());
    let mut out = vec![0.0; n * f];
    for (i, rows) in out.chunks_mut(f).enumerate() {
        basis.vertex_rows(i, rows);
    }
    (out, f)
}

/// Clusters for the reduced integrator: k-means on the tets' features (weighted by volume),
/// split into connected pieces.
pub fn cluster_tets(
    mesh: &TetMesh,
    volumes: &[f64],
    vertex_features: &[f64],
    f: usize,
    opts: &KMeansOptions,
) -> Result<Clusters> {
    if opts.count == 0 || opts.count > mesh.num_tets() {
        return Err(Error::param(
            "subspace.clusters",
            format!(
                "must lie in 1..={} (the number of tets), got {}",
                mesh.num_tets(),
                opts.count
            ),
        ));
    }
    if vertex_features.len() != f * mesh.num_vertices() {
        return Err(Error::param(
            "cluster features",
            "must have one row per vertex",
        ));
    }
    if vertex_features.iter().any(|x| !x.is_finite()) {
        return Err(Error::param(
            "cluster features",
            "contain a non-finite value",
        ));
    }
    let feats = tet_features(mesh, vertex_features, f);
    let assignment = kmeans(&feats, f, volumes, opts);
    let count = assignment
        .iter()
        .map(|&c| c as usize + 1)
        .max()
        .unwrap_or(0);
    Ok(Clusters {
        of_tet: assignment,
        count,
    }
    .split_connected(mesh))
}
