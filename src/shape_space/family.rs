//! Shape families: a geometry that depends on parameters β, with what training and evaluation
//! need of it: the parameters' ranges, Monte-Carlo points inside a member (rejection sampling
//! on a signed distance, or by tet volume for a deformed mesh), and a tet mesh of a member.

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use crate::mesh::generate::box_mesh;
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A fixed value or a trained range `[lo, hi]`; each range is one entry of β.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Range {
    Fixed(f64),
    Span([f64; 2]),
}

impl Range {
    fn bounds(self) -> (f64, f64) {
        match self {
            Range::Fixed(v) => (v, v),
            Range::Span([lo, hi]) => (lo, hi),
        }
    }
    fn varies(self) -> bool {
        matches!(self, Range::Span(_))
    }
}

/// A family of shapes. β lists the `Span` parameters in the order they are declared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeFamily {
    /// The box [0, a] × [0, b] × [0, c].
    Box { size: [Range; 3] },
    /// A torus about z through the origin: the circle of radius `major` swept by a disk of
    /// radius `minor`.
    Torus { major: Range, minor: Range },
    /// The linear blend (1 − t)·d_box + t·d_sphere of a centred box's and a sphere's signed
    /// distances: a box at t = 0, a ball at t = 1.
    Blend {
        size: [f64; 3],
        radius: f64,
        blend: Range,
    },
    /// The box [0, size] with a cylindrical hole along z through (hole_x, size_y / 2).
    HoledBar {
        size: [f64; 3],
        hole_x: Range,
        hole_radius: Range,
    },
    /// A tet mesh (relative to the config that names it) stretched along `axis` (0, 1, 2 for
    /// x, y, z) by `stretch` about its bounding box's centre, then bent toward the next axis
    /// (x → y, y → z, z → x) to curvature `bend` (1/m).
    Deformed {
        mesh: PathBuf,
        #[serde(default)]
        axis: usize,
        stretch: Range,
        bend: Range,
    },
}

/// A signed distance (negative inside) of a box [lo, hi].
fn box_distance(x: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let q: [f64; 3] = std::array::from_fn(|d| {
        let c = 0.5 * (lo[d] + hi[d]);
        (x[d] - c).abs() - 0.5 * (hi[d] - lo[d])
    });
    let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
    outside + q[0].max(q[1]).max(q[2]).min(0.0)
}

/// The mesh behind a `Deformed` family, loaded once.
#[derive(Debug, Clone)]
pub struct RestMesh {
    pub mesh: TetMesh,
    /// Cumulative tet volumes (for sampling by volume).
    cumulative: Vec<f64>,
    center: [f64; 3],
}

impl RestMesh {
    pub fn new(mesh: TetMesh) -> Result<Self> {
        let mut cumulative = Vec::with_capacity(mesh.num_tets());
        let mut acc = 0.0;
        for t in 0..mesh.num_tets() {
            acc += mesh.signed_volume(t).abs();
            cumulative.push(acc);
        }
        if !acc.is_finite() || acc <= 0.0 {
            return Err(Error::param("family.mesh", "the mesh has no volume"));
        }
        let (lo, hi) = mesh.bounding_box();
        let center = [0, 1, 2].map(|d| 0.5 * (lo[d] + hi[d]));
        Ok(RestMesh {
            mesh,
            cumulative,
            center,
        })
    }
}

/// The stretch-and-bend map of `Deformed` along `axis` and its Jacobian determinant at a rest
/// point.
fn deform(x: [f64; 3], center: [f64; 3], axis: usize, stretch: f64, bend: f64) -> ([f64; 3], f64) {
    let (a, b) = (axis, (axis + 1) % 3);
    let mut out = x;
    out[a] = center[a] + stretch * (x[a] - center[a]);
    if bend.abs() < 1e-12 {
        return (out, stretch);
    }
    // Bend about the line through the centre offset by 1/κ along b: the stretched axis becomes
    // an arc of radius 1/κ, lengths along it kept; the area factor of the bend is 1 − κ·(x_b − c_b).
    let (pa, pb) = (out[a] - center[a], x[b] - center[b]);
    let r = 1.0 / bend;
    let theta = pa * bend;
    let rho = r - pb;
    out[a] = center[a] + rho * theta.sin();
    out[b] = center[b] + r - rho * theta.cos();
    (out, stretch * (1.0 - bend * pb))
}

/// A randomly shifted Halton sequence (bases 2, 3, 5, 7; Cranley–Patterson rotation by one
/// uniform draw per dimension, starting at a random index): quasi-random points fill a box far
/// more evenly than independent draws, so the Monte-Carlo Gram matrices of a batch are less
/// noisy, and the shift keeps every batch's points fresh. Written here: it is a few lines.
struct Halton {
    dims: usize,
    index: u64,
    shift: [f64; 4],
}

impl Halton {
    const BASES: [u64; 4] = [2, 3, 5, 7];

    fn new(dims: usize, rng: &mut SplitMix64) -> Self {
        Halton {
            dims,
            index: 1 + (rng.next_f64() * 1e6) as u64,
            shift: std::array::from_fn(|_| rng.next_f64()),
        }
    }

    fn next_point(&mut self) -> [f64; 4] {
        let mut out = [0.0; 4];
        for d in 0..self.dims {
            let base = Self::BASES[d];
            let (mut i, mut f, mut r) = (self.index, 1.0, 0.0);
            while i > 0 {
                f /= base as f64;
                r += f * (i % base) as f64;
                i /= base;
            }
            out[d] = (r + self.shift[d]).fract();
        }
        self.index += 1;
        out
    }
}

/// Points inside a shape with their volume weights (Σ weights = the shape's volume estimate).
#[derive(Debug, Clone)]
pub struct Cubature {
    pub points: Vec<[f64; 3]>,
    pub weights: Vec<f64>,
}

impl ShapeFamily {
    fn ranges(&self) -> Vec<(&'static str, Range)> {
        match self {
            ShapeFamily::Box { size } => vec![("a", size[0]), ("b", size[1]), ("c", size[2])],
            ShapeFamily::Torus { major, minor } => vec![("major", *major), ("minor", *minor)],
            ShapeFamily::Blend { blend, .. } => vec![("blend", *blend)],
            ShapeFamily::HoledBar {
                hole_x,
                hole_radius,
                ..
            } => vec![("hole_x", *hole_x), ("hole_radius", *hole_radius)],
            ShapeFamily::Deformed { stretch, bend, .. } => {
                vec![("stretch", *stretch), ("bend", *bend)]
            }
        }
    }

    /// The names and ranges of β's entries.
    pub fn parameters(&self) -> Vec<(&'static str, f64, f64)> {
        self.ranges()
            .into_iter()
            .filter(|(_, r)| r.varies())
            .map(|(n, r)| {
                let (lo, hi) = r.bounds();
                (n, lo, hi)
            })
            .collect()
    }

    /// All parameters (fixed and varying) at β.
    fn values(&self, beta: &[f64]) -> Result<Vec<f64>> {
        let ranges = self.ranges();
        let varying = ranges.iter().filter(|(_, r)| r.varies()).count();
        if beta.len() != varying {
            return Err(Error::param(
                "beta",
                format!(
                    "has {} values, the family has {varying} parameters",
                    beta.len()
                ),
            ));
        }
        let mut it = beta.iter();
        ranges
            .iter()
            .map(|(name, r)| {
                let (lo, hi) = r.bounds();
                let v = if r.varies() {
                    *it.next().expect("counted")
                } else {
                    lo
                };
                let slack = 1e-9 * (hi - lo).abs().max(1.0);
                if !(v.is_finite() && v >= lo - slack && v <= hi + slack) {
                    return Err(Error::param(
                        format!("beta ({name})"),
                        format!("{v} is outside the family's range [{lo}, {hi}]"),
                    ));
                }
                Ok(v)
            })
            .collect()
    }

    /// Checks the ranges: ordered, finite, and every member a valid shape.
    pub fn validate(&self, rest: Option<&RestMesh>) -> Result<()> {
        for (name, r) in self.ranges() {
            let (lo, hi) = r.bounds();
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(Error::param(
                    format!("family.{name}"),
                    format!("range [{lo}, {hi}] must be finite and ordered"),
                ));
            }
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::param(
                    format!("family.{name}"),
                    format!("must be > 0, got {v}"),
                ))
            }
        };
        match self {
            ShapeFamily::Box { size } => {
                for (d, s) in size.iter().enumerate() {
                    positive(&format!("size[{d}]"), s.bounds().0)?;
                }
            }
            ShapeFamily::Torus { major, minor } => {
                positive("minor", minor.bounds().0)?;
                if major.bounds().0 <= minor.bounds().1 {
                    return Err(Error::param(
                        "family.major",
                        "must exceed the largest minor radius (a torus with a hole)",
                    ));
                }
            }
            ShapeFamily::Blend {
                size,
                radius,
                blend,
            } => {
                size.iter().try_for_each(|&s| positive("size", s))?;
                positive("radius", *radius)?;
                let (lo, hi) = blend.bounds();
                if lo < 0.0 || hi > 1.0 {
                    return Err(Error::param("family.blend", "must lie in [0, 1]"));
                }
            }
            ShapeFamily::HoledBar {
                size,
                hole_x,
                hole_radius,
            } => {
                size.iter().try_for_each(|&s| positive("size", s))?;
                positive("hole_radius", hole_radius.bounds().0)?;
                let (x0, x1) = hole_x.bounds();
                let r = hole_radius.bounds().1;
                if x0 - r <= 0.0 || x1 + r >= size[0] || 2.0 * r >= size[1] {
                    return Err(Error::param(
                        "family.hole_x",
                        "every hole must lie inside the bar (x ± r within the length, 2r below the width)",
                    ));
                }
            }
            ShapeFamily::Deformed {
                stretch,
                bend,
                axis,
                ..
            } => {
                if *axis > 2 {
                    return Err(Error::param(
                        "family.axis",
                        format!("must be 0, 1 or 2 (x, y, z), got {axis}"),
                    ));
                }
                positive("stretch", stretch.bounds().0)?;
                let rest = rest.ok_or_else(|| {
                    Error::param("family.mesh", "a deformed family needs its mesh loaded")
                })?;
                let (lo, hi) = rest.mesh.bounding_box();
                let b = (axis + 1) % 3;
                let reach = (hi[b] - rest.center[b]).max(rest.center[b] - lo[b]);
                let kappa = bend.bounds().0.abs().max(bend.bounds().1.abs());
                if kappa * reach >= 0.9 {
                    return Err(Error::param(
                        "family.bend",
                        format!(
                            "curvature {kappa} folds the mesh (half-height {reach}): keep κ·h below 0.9"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The signed distance of an SDF member (None for a deformed mesh).
    fn distance(&self, v: &[f64], x: [f64; 3]) -> Option<f64> {
        Some(match self {
            ShapeFamily::Box { .. } => box_distance(x, [0.0; 3], [v[0], v[1], v[2]]),
            ShapeFamily::Torus { .. } => {
                let q = ((x[0] * x[0] + x[1] * x[1]).sqrt() - v[0]).hypot(x[2]);
                q - v[1]
            }
            ShapeFamily::Blend { size, radius, .. } => {
                let half = size.map(|s| 0.5 * s);
                let b = box_distance(x, half.map(|h| -h), half);
                let s = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt() - radius;
                (1.0 - v[0]) * b + v[0] * s
            }
            ShapeFamily::HoledBar { size, .. } => {
                let b = box_distance(x, [0.0; 3], *size);
                let hole = v[1] - (x[0] - v[0]).hypot(x[1] - 0.5 * size[1]);
                b.max(hole)
            }
            ShapeFamily::Deformed { .. } => return None,
        })
    }

    /// A box holding the member (the sampling box).
    fn member_bounds(&self, v: &[f64], rest: Option<&RestMesh>) -> ([f64; 3], [f64; 3]) {
        match self {
            ShapeFamily::Box { .. } => ([0.0; 3], [v[0], v[1], v[2]]),
            ShapeFamily::Torus { .. } => {
                let r = v[0] + v[1];
                ([-r, -r, -v[1]], [r, r, v[1]])
            }
            ShapeFamily::Blend { size, radius, .. } => {
                let h = size.map(|s| (0.5 * s).max(*radius));
                (h.map(|x| -x), h)
            }
            ShapeFamily::HoledBar { size, .. } => ([0.0; 3], *size),
            ShapeFamily::Deformed { axis, .. } => {
                let rest = rest.expect("validated");
                let mut lo = [f64::INFINITY; 3];
                let mut hi = [f64::NEG_INFINITY; 3];
                for &x in &rest.mesh.vertices {
                    let (y, _) = deform(x, rest.center, *axis, v[0], v[1]);
                    for d in 0..3 {
                        lo[d] = lo[d].min(y[d]);
                        hi[d] = hi[d].max(y[d]);
                    }
                }
                (lo, hi)
            }
        }
    }

    /// A box holding every member: sampled at the range corners and middle (each family's
    /// bounds are monotone in each parameter).
    pub fn family_bounds(&self, rest: Option<&RestMesh>) -> ([f64; 3], [f64; 3]) {
        let params = self.parameters();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let corners = 1usize << params.len();
        for c in 0..=corners {
            let beta: Vec<f64> = params
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    if c == corners {
                        0.5 * (p.1 + p.2)
                    } else if c >> i & 1 == 1 {
                        p.2
                    } else {
                        p.1
                    }
                })
                .collect();
            let v = self.values(&beta).expect("corners lie in the ranges");
            let (a, b) = self.member_bounds(&v, rest);
            for d in 0..3 {
                lo[d] = lo[d].min(a[d]);
                hi[d] = hi[d].max(b[d]);
            }
        }
        (lo, hi)
    }

    /// `count` points inside the member β with volume weights, drawn from `rng`: rejection
    /// sampling in the member's box for SDF families (the weights share the box volume times
    /// the acceptance rate), tets drawn by volume and mapped for a deformed mesh (each weighted
    /// by the map's Jacobian determinant).
    pub fn sample(
        &self,
        beta: &[f64],
        count: usize,
        rest: Option<&RestMesh>,
        rng: &mut SplitMix64,
    ) -> Result<Cubature> {
        let v = self.values(beta)?;
        if let ShapeFamily::Deformed { axis, .. } = self {
            let rest = rest.expect("validated");
            let total = *rest.cumulative.last().expect("non-empty");
            let mut points = Vec::with_capacity(count);
            let mut weights = Vec::with_capacity(count);
            let mut seq = Halton::new(4, rng);
            for _ in 0..count {
                let u = seq.next_point();
                let target = u[0] * total;
                let t = rest.cumulative.partition_point(|&c| c < target);
                let t = t.min(rest.mesh.num_tets() - 1);
                let x = uniform_in_tet(&rest.mesh.tet_corners(t), [u[1], u[2], u[3]]);
                let (y, det) = deform(x, rest.center, *axis, v[0], v[1]);
                points.push(y);
                weights.push(total / count as f64 * det);
            }
            return Ok(Cubature { points, weights });
        }
        let (lo, hi) = self.member_bounds(&v, rest);
        let box_volume: f64 = (0..3).map(|d| hi[d] - lo[d]).product();
        let mut points = Vec::with_capacity(count);
        let mut drawn = 0usize;
        let limit = 1000 * count.max(1);
        let mut seq = Halton::new(3, rng);
        while points.len() < count {
            if drawn >= limit {
                return Err(Error::param(
                    "family",
                    format!("member {beta:?}: under 0.1 % of its box is inside the shape"),
                ));
            }
            drawn += 1;
            let u = seq.next_point();
            let x: [f64; 3] = std::array::from_fn(|d| lo[d] + u[d] * (hi[d] - lo[d]));
            if self.distance(&v, x).expect("an SDF family") < 0.0 {
                points.push(x);
            }
        }
        let w = box_volume / drawn as f64;
        Ok(Cubature {
            weights: vec![w; points.len()],
            points,
        })
    }

    /// A tet mesh of member β with about `cells` cells along its longest side: a Kuhn grid for
    /// boxes; for other SDF families the grid's tets whose centroid is inside, the boundary
    /// vertices then moved onto the zero level set where no tet flips; for a deformed mesh its
    /// vertices mapped.
    pub fn mesh(&self, beta: &[f64], cells: usize, rest: Option<&RestMesh>) -> Result<TetMesh> {
        if cells == 0 {
            return Err(Error::param("cells", "must be ≥ 1"));
        }
        let v = self.values(beta)?;
        match self {
            ShapeFamily::Box { .. } => {
                let longest = v[0].max(v[1]).max(v[2]);
                let n = |s: f64| ((s / longest * cells as f64).round() as usize).max(1);
                box_mesh([v[0], v[1], v[2]], [n(v[0]), n(v[1]), n(v[2])])
            }
            ShapeFamily::Deformed { axis, .. } => {
                let rest = rest.expect("validated");
                let mut mesh = rest.mesh.clone();
                mesh.map_vertices(|x| deform(x, rest.center, *axis, v[0], v[1]).0);
                Ok(mesh)
            }
            _ => self.carved_mesh(&v, cells, rest),
        }
    }

    fn carved_mesh(&self, v: &[f64], cells: usize, rest: Option<&RestMesh>) -> Result<TetMesh> {
        let (lo, hi) = self.member_bounds(v, rest);
        let longest = (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max);
        let h = longest / cells as f64;
        // One cell of margin on each side so that the boundary is inside the grid.
        let counts: [usize; 3] = std::array::from_fn(|d| ((hi[d] - lo[d]) / h).ceil() as usize + 2);
        let size: [f64; 3] = std::array::from_fn(|d| counts[d] as f64 * h);
        let mut grid = box_mesh(size, counts)?;
        grid.map_vertices(|x| std::array::from_fn(|d| x[d] + lo[d] - h));
        let sdf = |x: [f64; 3]| self.distance(v, x).expect("an SDF family");
        let keep: Vec<bool> = (0..grid.num_tets())
            .map(|t| sdf(grid.tet_centroid(t)) < 0.0)
            .collect();
        let mut mesh = grid.retain_tets(&keep);
        if mesh.num_tets() == 0 {
            return Err(Error::param(
                "cells",
                "too coarse: no tet lies inside the shape",
            ));
        }
        snap_to_surface(&mut mesh, &sdf, h);
        Ok(mesh)
    }
}

/// Moves each boundary vertex onto the level set d = 0 along d's gradient (central
/// differences), keeping a move only if every tet at the vertex keeps ≥ 20 % of its volume.
fn snap_to_surface(mesh: &mut TetMesh, sdf: &dyn Fn([f64; 3]) -> f64, h: f64) {
    let faces = crate::mesh::boundary_faces(mesh);
    let mut on_boundary = vec![false; mesh.num_vertices()];
    faces
        .iter()
        .flatten()
        .for_each(|&v| on_boundary[v as usize] = true);
    let mut tets_of: Vec<Vec<usize>> = vec![Vec::new(); mesh.num_vertices()];
    for (t, tet) in mesh.tets.iter().enumerate() {
        tet.iter().for_each(|&v| tets_of[v as usize].push(t));
    }
    let eps = 1e-4 * h;
    for v in (0..mesh.num_vertices()).filter(|&v| on_boundary[v]) {
        let x = mesh.vertices[v];
        let d = sdf(x);
        let g: [f64; 3] = std::array::from_fn(|k| {
            let mut a = x;
            let mut b = x;
            a[k] += eps;
            b[k] -= eps;
            (sdf(a) - sdf(b)) / (2.0 * eps)
        });
        let g2: f64 = g.iter().map(|c| c * c).sum();
        if g2.is_nan() || g2 <= 1e-12 || d.abs() > h {
            continue;
        }
        let before: Vec<f64> = tets_of[v].iter().map(|&t| mesh.signed_volume(t)).collect();
        mesh.vertices[v] = std::array::from_fn(|k| x[k] - d * g[k] / g2);
        let ok = tets_of[v]
            .iter()
            .zip(&before)
            .all(|(&t, &b)| mesh.signed_volume(t) >= 0.2 * b);
        if !ok {
            mesh.vertices[v] = x;
        }
    }
}

/// The point of a tet for uniform `u` ∈ [0,1)³ (the folded-cube construction of Rocchini &
/// Cignoni: uniform u gives a uniform point).
fn uniform_in_tet(c: &[[f64; 3]; 4], u: [f64; 3]) -> [f64; 3] {
    let [mut s, mut t, mut u] = u;
    if s + t > 1.0 {
        s = 1.0 - s;
        t = 1.0 - t;
    }
    if t + u > 1.0 {
        let tmp = u;
        u = 1.0 - s - t;
        t = 1.0 - tmp;
    } else if s + t + u > 1.0 {
        let tmp = u;
        u = s + t + u - 1.0;
        s = 1.0 - t - tmp;
    }
    let a = 1.0 - s - t - u;
    std::array::from_fn(|d| a * c[0][d] + s * c[1][d] + t * c[2][d] + u * c[3][d])
}
