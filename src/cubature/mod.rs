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
use std::borrow::Cow;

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

/// Eigenvalues of a cluster's normalized second moment below this fraction of its largest are
/// left out of its rotation gradient: along a direction in which the cluster is that thin
/// (under a tenth of its longest extent) the fit of a rotation gradient is ill-conditioned,
/// and keeping it stalled the local-global iteration. On the quadruped's two-cell legs (in-
/// sample POD 16, 152 clusters, 60 steps) no step converged within 300 iterations without the
/// cut (error 0.067); with it every step converges in ~14, at error 0.087 (0.380 with constant
/// rotations). Cuts of 0.03 and 0.1 gave 0.088 and 0.100.
pub const MOMENT_EIGEN_CUT: f64 = 1e-2;

/// A cluster average with first moments: for each cluster c, row 4c is the average of
/// [`ClusterAverage`] (weights ŵ_t summing to 1) and rows 4c + 1 + j the first moments
/// Σ_t ŵ_t (ΔX_t)_j / ℓ_c, with ΔX_t the tet centroid's offset from the cluster's ŵ-weighted
/// centroid and ℓ_c the cluster's RMS radius (so that all four rows are of one size).
/// Applied to deformation gradients, they give a cluster's mean F̄_c and its first moments,
/// all that a rotation varying linearly over the cluster needs (see
/// [`crate::sim::rotation_field`]).
#[derive(Debug, Clone)]
pub struct MomentAverage {
    /// 4 rows per cluster, `totals` repeated in each.
    pub rows: ClusterAverage,
    /// Per cluster, the pseudo-inverse of the normalized second moment
    /// Ĉ_c = Σ_t ŵ_t ΔX_t ΔX_tᵀ / ℓ_c² (column-major 3×3), its thin directions left out.
    pub inverse_moment: Vec<[f64; 9]>,
    /// Per cluster Ĉ_c itself (column-major), for the energy.
    pub moment: Vec<[f64; 9]>,
}

impl ClusterAverage {
    /// The averages with their first moments over `centroids` (one rest position per tet).
    pub fn with_first_moments(&self, centroids: &[[f64; 3]]) -> MomentAverage {
        let r = self.num_clusters();
        let mut ptr = Vec::with_capacity(4 * r + 1);
        let mut tets = Vec::with_capacity(4 * self.tets.len());
        let mut weights = Vec::with_capacity(4 * self.tets.len());
        let mut inverse_moment = Vec::with_capacity(r);
        let mut moment = Vec::with_capacity(r);
        ptr.push(0);
        for c in 0..r {
            let members = self.ptr[c]..self.ptr[c + 1];
            let mut mean = nalgebra::Vector3::zeros();
            for q in members.clone() {
                mean += self.weights[q] * nalgebra::Vector3::from(centroids[self.tets[q] as usize]);
            }
            let offset =
                |q: usize| nalgebra::Vector3::from(centroids[self.tets[q] as usize]) - mean;
            let mut second = nalgebra::Matrix3::zeros();
            for q in members.clone() {
                let d = offset(q);
                second += self.weights[q] * d * d.transpose();
            }
            let radius2 = second.trace();
            let scale = if radius2 > 0.0 {
                radius2.sqrt().recip()
            } else {
                0.0
            };
            let normalized = second * scale * scale;
            let eig = nalgebra::SymmetricEigen::new(normalized);
            let top = eig.eigenvalues.max();
            let mut inverse = nalgebra::Matrix3::zeros();
            for i in 0..3 {
                let l = eig.eigenvalues[i];
                if l > MOMENT_EIGEN_CUT * top && l > 0.0 {
                    let v = eig.eigenvectors.column(i);
                    inverse += v * v.transpose() / l;
                }
            }
            inverse_moment.push(inverse.as_slice().try_into().expect("3×3"));
            moment.push(normalized.as_slice().try_into().expect("3×3"));
            for row in 0..4 {
                for q in members.clone() {
                    tets.push(self.tets[q]);
                    weights.push(match row {
                        0 => self.weights[q],
                        j => self.weights[q] * offset(q)[j - 1] * scale,
                    });
                }
                ptr.push(tets.len());
            }
        }
        MomentAverage {
            rows: ClusterAverage {
                ptr,
                tets,
                weights,
                totals: self.totals.iter().flat_map(|&t| [t; 4]).collect(),
            },
            inverse_moment,
            moment,
        }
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

/// Stiffness ratio that one cluster may span. A cluster shares one rotation (reduced
/// integrator) or one cubature tet (mixed FEM) across its members, so a cluster that straddles
/// a soft body and a part 1000× stiffer samples only one of them: on the pegasus drop, k-means on
/// the modes alone put none of 306 cubature tets in the horn, whose stiffness then reached the
/// run only through the subspace. Within a factor of 10 the modes' features decide as before.
pub const STIFFNESS_BAND: f64 = 10.0;

/// Stiffness band of every tet (numbered from the softest) and the number of bands: the sorted
/// distinct stiffnesses are cut wherever a value exceeds [`STIFFNESS_BAND`] × its band's
/// softest. A graded material stays a few bands, not one per tet.
pub fn stiffness_bands(stiffness: &[f64]) -> Result<(Vec<u32>, usize)> {
    if let Some(t) = stiffness.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(Error::param(
            "cluster stiffness",
            format!(
                "tet {t} has stiffness {} (must be finite and > 0)",
                stiffness[t]
            ),
        ));
    }
    let mut sorted = stiffness.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.dedup();
    let mut band_floor = Vec::new();
    for &s in &sorted {
        if band_floor.last().is_none_or(|&lo| s > STIFFNESS_BAND * lo) {
            band_floor.push(s);
        }
    }
    let band_of = |s: f64| band_floor.partition_point(|&lo| lo <= s) as u32 - 1;
    Ok((
        stiffness.iter().map(|&s| band_of(s)).collect(),
        band_floor.len(),
    ))
}

/// Splits `count` clusters over regions in proportion to their volume (what volume-weighted
/// k-means does within one region), at least one per region and at most one per tet, by largest
/// remainder so the split is deterministic.
fn clusters_per_region(count: usize, volume: &[f64], tets: &[usize]) -> Result<Vec<usize>> {
    let regions = volume.len();
    if count < regions {
        return Err(Error::param(
            "subspace.clusters",
            format!(
                "{count} clusters for {regions} stiffness bands (materials more than \
                 {STIFFNESS_BAND}× apart): each band needs a cluster of its own"
            ),
        ));
    }
    let total: f64 = volume.iter().sum();
    let ideal: Vec<f64> = volume.iter().map(|v| count as f64 * v / total).collect();
    let mut n: Vec<usize> = ideal
        .iter()
        .zip(tets)
        .map(|(&x, &cap)| (x.floor() as usize).clamp(1, cap))
        .collect();
    let mut assigned: usize = n.iter().sum();
    // Remove from the most over-served (possible only through the minimum of one) ...
    while assigned > count {
        let r = (0..regions)
            .filter(|&r| n[r] > 1)
            .min_by(|&a, &b| (ideal[a] - n[a] as f64).total_cmp(&(ideal[b] - n[b] as f64)))
            .expect("count >= regions leaves a region above one");
        n[r] -= 1;
        assigned -= 1;
    }
    // ... and add to the most under-served that still has tets to spare.
    while assigned < count {
        let Some(r) = (0..regions)
            .filter(|&r| n[r] < tets[r])
            .max_by(|&a, &b| (ideal[a] - n[a] as f64).total_cmp(&(ideal[b] - n[b] as f64)))
        else {
            break;
        };
        n[r] += 1;
        assigned += 1;
    }
    Ok(n)
}

/// Clusters for the reduced integrators: volume-weighted k-means on the tets' features, run
/// separately in each stiffness band of `tet_stiffness` ([`stiffness_bands`], clusters split
/// over bands by volume), then split into connected pieces. No cluster mixes parts whose
/// stiffness differs by more than [`STIFFNESS_BAND`].
pub fn cluster_tets(
    mesh: &TetMesh,
    volumes: &[f64],
    tet_stiffness: &[f64],
    vertex_features: &[f64],
    f: usize,
    opts: &KMeansOptions,
) -> Result<Clusters> {
    let nt = mesh.num_tets();
    if opts.count == 0 || opts.count > nt {
        return Err(Error::param(
            "subspace.clusters",
            format!(
                "must lie in 1..={nt} (the number of tets), got {}",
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
    if volumes.len() != nt || tet_stiffness.len() != nt {
        return Err(Error::param(
            "clusters",
            format!(
                "{} volumes and {} stiffnesses for {nt} tets",
                volumes.len(),
                tet_stiffness.len()
            ),
        ));
    }
    let (band, bands) = stiffness_bands(tet_stiffness)?;
    let mut band_volume = vec![0.0; bands];
    let mut band_tets = vec![0usize; bands];
    for (t, &b) in band.iter().enumerate() {
        band_volume[b as usize] += volumes[t];
        band_tets[b as usize] += 1;
    }
    let per_band = clusters_per_region(opts.count, &band_volume, &band_tets)?;
    let feats = tet_features(mesh, vertex_features, f);
    let mut of_tet = vec![0u32; nt];
    let mut first_label = 0u32;
    for (b, &count) in per_band.iter().enumerate() {
        let members: Vec<usize> = (0..nt).filter(|&t| band[t] == b as u32).collect();
        // One band (one material) reads the arrays as they are: no copy of every feature.
        let (points, weights): (Cow<[f64]>, Cow<[f64]>) = if bands == 1 {
            (Cow::Borrowed(&feats), Cow::Borrowed(volumes))
        } else {
            (
                members
                    .iter()
                    .flat_map(|&t| feats[f * t..f * t + f].iter().copied())
                    .collect(),
                members.iter().map(|&t| volumes[t]).collect(),
            )
        };
        // Each band its own seed stream, so adding a band leaves the others' clusters alone.
        let band_opts = KMeansOptions {
            count,
            seed: opts.seed.wrapping_add(b as u64),
            ..*opts
        };
        let labels = kmeans(&points, f, &weights, &band_opts);
        for (&t, &l) in members.iter().zip(&labels) {
            of_tet[t] = first_label + l;
        }
        first_label += count as u32;
    }
    // Labels left unused by k-means vanish here: pieces are renumbered by their first tet.
    Ok(Clusters {
        of_tet,
        count: first_label as usize,
    }
    .split_connected(mesh))
}
