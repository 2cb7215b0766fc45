//! Ground contact with Coulomb friction for the reduced integrator: a plane, a set of contact
//! points on the boundary (farthest-point sampled), and a projection inside every global step.
//!
//! After the global solve gives a tentative end-of-step w, every contact point below the plane
//! is given a target: on the plane (the penetration δ removed, the normal velocity with it) and,
//! tangentially, its start-of-step position plus its tentative slide Δt shortened by μδ, or not
//! at all if ‖Δt‖ ≤ μδ (static friction: it sticks). This is position-based Coulomb friction
//! (Macklin et al. 2014): for a point mass δ is the normal impulse × h²/m, so the slide loses
//! μ × the normal impulse, and a block sliding under gravity decelerates at μg. The reduced coordinates then
//! move to meet all targets at least cost in the global step's own metric (the "energy" norm D
//! of the modal coordinates): w ← w + D⁻¹Cᵀλ, (C D⁻¹ Cᵀ)λ = target − Cw, C the active rows —
//! the exact minimizer of the global quadratic under the contact equalities, as in the 2D
//! reference (which keeps only the normal row and a restitution factor instead of μ). Each
//! active set's small system is a principal submatrix of one precomputed matrix; its factor is
//! cached for the sets seen recently. The full-space reference
//! ([`crate::sim::FullSpaceSim::set_contact`]) applies the same rule with penalty springs.

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use faer::Mat;
use faer::linalg::solvers::Solve;
use nalgebra::Vector3;

/// Relative Tikhonov term of the contact system: rows the subspace cannot tell apart (more
/// contact rows than coordinates, or points that move together) make C D⁻¹ Cᵀ singular; the
/// correction D⁻¹Cᵀλ is unaffected by its null space, so a tiny ridge only makes it solvable.
const RIDGE: f64 = 1e-10;

/// A ground plane: the half-space n·(x − point) ≥ 0 is outside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub point: [f64; 3],
    /// Unit normal, pointing out of the ground.
    pub normal: [f64; 3],
}

impl Plane {
    /// A plane through `point` with normal `normal` (normalized here; zero or non-finite is an
    /// error).
    pub fn new(point: [f64; 3], normal: [f64; 3]) -> Result<Self> {
        let n = Vector3::from(normal);
        let len = n.norm();
        if !(len.is_finite() && len > 0.0) || point.iter().any(|p| !p.is_finite()) {
            return Err(Error::param(
                "contact.plane",
                "the point must be finite and the normal finite and non-zero",
            ));
        }
        Ok(Plane {
            point,
            normal: (n / len).into(),
        })
    }

    /// Signed distance of x above the plane.
    pub fn distance(&self, x: [f64; 3]) -> f64 {
        (0..3)
            .map(|d| (x[d] - self.point[d]) * self.normal[d])
            .sum()
    }

    /// Two unit tangents orthogonal to the normal and each other.
    pub fn tangents(&self) -> [Vector3<f64>; 2] {
        let n = Vector3::from(self.normal);
        let helper = if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let t1 = (helper - n * n.dot(&helper)).normalize();
        [t1, n.cross(&t1)]
    }
}

/// A body's ground contact: the plane, Coulomb's μ and the contact vertices.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    pub plane: Plane,
    /// Coulomb friction coefficient (0: frictionless).
    pub friction: f64,
    pub vertices: Vec<usize>,
}

impl Contact {
    /// At least one contact point, each a vertex of a mesh of `n`.
    pub fn check_points(&self, n: usize) -> Result<()> {
        if self.vertices.is_empty() {
            return Err(Error::param("contact.points", "no contact points"));
        }
        if let Some(v) = self.vertices.iter().find(|&&v| v >= n) {
            return Err(Error::param(
                "contact.points",
                format!("vertex {v} does not exist (the mesh has {n})"),
            ));
        }
        Ok(())
    }

    /// Checks μ, the vertex indices, and that the body starts outside the ground (no vertex
    /// deeper than 1e-9 × the mesh's extent).
    pub fn validate(&self, mesh: &TetMesh) -> Result<()> {
        if !(self.friction.is_finite() && self.friction >= 0.0) {
            return Err(Error::param(
                "contact.friction",
                format!("must be non-negative, got {}", self.friction),
            ));
        }
        let n = mesh.num_vertices();
        self.check_points(n)?;
        let extent = extent(mesh);
        let inside: Vec<usize> = (0..n)
            .filter(|&v| self.plane.distance(mesh.vertices[v]) < -1e-9 * extent)
            .collect();
        if let Some(&v) = inside.first() {
            return Err(Error::param(
                "contact.plane",
                format!(
                    "the body starts inside the ground: {} vertices below the plane (vertex {v} at \
                     depth {:.3e})",
                    inside.len(),
                    -self.plane.distance(mesh.vertices[v])
                ),
            ));
        }
        Ok(())
    }
}

/// The mesh's largest bounding-box side.
fn extent(mesh: &TetMesh) -> f64 {
    let (lo, hi) = mesh.bounding_box();
    (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max)
}

/// The Coulomb rule both integrators apply to a contact point `depth` below the plane whose
/// tentative slide has length `slide`: the fraction of the slide it keeps — none if μ × depth
/// covers it (it sticks), else the slide shortened by μ × depth. A point above the plane has no
/// friction budget.
pub fn kept_slide(slide: f64, depth: f64, friction: f64) -> f64 {
    let budget = friction * depth.max(0.0);
    if slide <= budget {
        0.0
    } else {
        1.0 - budget / slide
    }
}

/// `count` boundary vertices by farthest-point sampling, starting from the boundary vertex
/// nearest the plane (lowest index on ties), so the sample is deterministic and covers the
/// surface evenly. Fewer boundary vertices than `count`: all of them.
pub fn contact_points(mesh: &TetMesh, plane: &Plane, count: usize) -> Result<Vec<usize>> {
    if count == 0 {
        return Err(Error::param("contact.points", "must be at least 1"));
    }
    let mut on_boundary = vec![false; mesh.num_vertices()];
    for f in crate::mesh::boundary_faces(mesh) {
        f.iter().for_each(|&v| on_boundary[v as usize] = true);
    }
    let cand: Vec<usize> = (0..mesh.num_vertices())
        .filter(|&v| on_boundary[v])
        .collect();
    if cand.len() <= count {
        return Ok(cand);
    }
    let start = cand
        .iter()
        .copied()
        .min_by(|&a, &b| {
            plane
                .distance(mesh.vertices[a])
                .total_cmp(&plane.distance(mesh.vertices[b]))
        })
        .expect("non-empty");
    let dist2 = |a: usize, b: usize| {
        let (p, q) = (mesh.vertices[a], mesh.vertices[b]);
        (0..3).map(|d| (p[d] - q[d]) * (p[d] - q[d])).sum::<f64>()
    };
    let mut nearest: Vec<f64> = cand.iter().map(|&v| dist2(v, start)).collect();
    let mut out = vec![start];
    while out.len() < count {
        let (i, _) = nearest
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .expect("non-empty");
        let v = cand[i];
        out.push(v);
        for (j, &c) in cand.iter().enumerate() {
            nearest[j] = nearest[j].min(dist2(c, v));
        }
    }
    Ok(out)
}

/// Factorizations kept for recently seen active sets (a walking body alternates among a few).
const CACHED_SETS: usize = 8;

/// The contact projection in a reduced simulation's coordinates w (see the module notes).
///
/// The rows are kept in the plane's frame (normal, two tangents per point), so the system of an
/// active set is a principal submatrix of one constant matrix S = C D⁻¹ Cᵀ over all contact
/// rows, computed once: an active set costs a Cholesky factorization of its rows (and none
/// when it was seen recently), an iteration two products with the active rows.
#[derive(Clone)]
pub struct ReducedContact {
    contact: Contact,
    /// Per point c, rows 3c..3c+3: (n, t₁, t₂)·(x − rest) = rows · w.
    frame_rows: Mat<f64>,
    /// frame_rows · D⁻¹ (the correction is its active rows' transpose times λ).
    scaled_rows: Mat<f64>,
    /// S = frame_rows D⁻¹ frame_rowsᵀ.
    schur: Mat<f64>,
    /// (n, t₁, t₂)·rest per point.
    rest: Vec<f64>,
    /// Frame coordinates at the start of the step.
    start: Vec<f64>,
    positions: Vec<f64>,
    /// Recently factored active row sets, most recent last.
    cache: Vec<(Vec<usize>, faer::linalg::solvers::Llt<f64>)>,
    /// Factorizations done (each new active set costs one).
    pub factorizations: usize,
}

impl ReducedContact {
    /// `rows`: the contact vertices' rows of the basis in w coordinates (3 per vertex, x, y, z,
    /// in `contact.vertices` order); `rest`: their rest positions (x, y, z); `inv_d`: D⁻¹ per
    /// coordinate.
    pub fn new(contact: Contact, rows: Mat<f64>, rest: Vec<f64>, inv_d: Vec<f64>) -> Self {
        let np = contact.vertices.len();
        let [t1, t2] = contact.plane.tangents();
        let dirs = [Vector3::from(contact.plane.normal), t1, t2];
        let kw = rows.ncols();
        let frame_rows = Mat::<f64>::from_fn(3 * np, kw, |i, j| {
            let (c, q) = (i / 3, i % 3);
            (0..3).map(|d| dirs[q][d] * rows[(3 * c + d, j)]).sum()
        });
        let frame_rest = (0..3 * np)
            .map(|i| {
                let (c, q) = (i / 3, i % 3);
                (0..3).map(|d| dirs[q][d] * rest[3 * c + d]).sum()
            })
            .collect();
        let scaled_rows = Mat::<f64>::from_fn(3 * np, kw, |i, j| frame_rows[(i, j)] * inv_d[j]);
        let schur = &scaled_rows * frame_rows.transpose();
        ReducedContact {
            contact,
            frame_rows,
            scaled_rows,
            schur,
            rest: frame_rest,
            start: vec![0.0; 3 * np],
            positions: vec![0.0; 3 * np],
            cache: Vec::new(),
            factorizations: 0,
        }
    }

    pub fn contact(&self) -> &Contact {
        &self.contact
    }

    /// Frame coordinates (height above the plane's origin, two tangential) of every point.
    fn frame_positions(&self, w: &[f64], out: &mut [f64]) {
        crate::linalg::dense::gemv_seq(self.frame_rows.as_ref(), w, out);
        out.iter_mut().zip(&self.rest).for_each(|(x, r)| *x += r);
    }

    /// Records the start-of-step positions (the friction's reference).
    pub fn begin_step(&mut self, w: &[f64]) {
        let mut start = std::mem::take(&mut self.start);
        self.frame_positions(w, &mut start);
        self.start = start;
    }

    /// The factor of the active rows' system, from the cache or new.
    fn factor(&mut self, rows: &[usize]) -> Result<&faer::linalg::solvers::Llt<f64>> {
        if let Some(i) = self.cache.iter().position(|(set, _)| set == rows) {
            let hit = self.cache.remove(i);
            self.cache.push(hit);
        } else {
            let nr = rows.len();
            let mut s = Mat::<f64>::from_fn(nr, nr, |i, j| self.schur[(rows[i], rows[j])]);
            let top = (0..nr).map(|i| s[(i, i)]).fold(0.0f64, f64::max);
            if !(top > 0.0 && top.is_finite()) {
                return Err(Error::Solver(
                    "contact: the subspace does not move the contact points".into(),
                ));
            }
            for i in 0..nr {
                s[(i, i)] += RIDGE * top;
            }
            let llt = s.llt(faer::Side::Lower).map_err(|_| {
                Error::Solver("contact: the contact system is not positive definite".into())
            })?;
            self.factorizations += 1;
            if self.cache.len() == CACHED_SETS {
                self.cache.remove(0);
            }
            self.cache.push((rows.to_vec(), llt));
        }
        Ok(&self.cache.last().expect("just pushed").1)
    }

    /// Moves w to meet the targets of the points below the plane; returns how many there were.
    /// A correction that pushes some points up can push others down: those join the active set
    /// (with the plane as target and no friction budget) and the set is solved again, a few
    /// times at most.
    pub fn project(&mut self, w: &mut [f64]) -> Result<usize> {
        let mut pos = std::mem::take(&mut self.positions);
        self.frame_positions(w, &mut pos);
        let offset: f64 = (0..3)
            .map(|d| self.contact.plane.normal[d] * self.contact.plane.point[d])
            .sum();
        let np = self.contact.vertices.len();
        let mut active: Vec<usize> = (0..np).filter(|&c| offset - pos[3 * c] > 0.0).collect();
        if active.is_empty() {
            self.positions = pos;
            return Ok(0);
        }
        let mut dw = vec![0.0; w.len()];
        let mut after = vec![0.0; 3 * np];
        for _ in 0..GROWTH_PASSES {
            let (rows, residual) = self.targets(&active, &pos, offset);
            let lambda = self
                .factor(&rows)?
                .solve(faer::Col::<f64>::from_fn(residual.len(), |i| residual[i]));
            // Δw = D⁻¹Cᵀλ over the active rows.
            dw.fill(0.0);
            for (i, &r) in rows.iter().enumerate() {
                let l = lambda[i];
                dw.iter_mut()
                    .zip(self.scaled_rows.row(r).iter())
                    .for_each(|(x, s)| *x += l * s);
            }
            crate::linalg::dense::gemv_seq(self.frame_rows.as_ref(), &dw, &mut after);
            let pushed: Vec<usize> = (0..np)
                .filter(|c| !active.contains(c))
                .filter(|&c| {
                    offset - (pos[3 * c] + after[3 * c]) > GROWTH_TOL * (1.0 + offset.abs())
                })
                .collect();
            if pushed.is_empty() {
                break;
            }
            active.extend(pushed);
            active.sort_unstable();
        }
        w.iter_mut().zip(&dw).for_each(|(x, d)| *x += d);
        self.positions = pos;
        if w.iter().any(|x| !x.is_finite()) {
            return Err(Error::Solver(
                "contact projection produced a non-finite state".into(),
            ));
        }
        Ok(active.len())
    }

    /// The rows and residuals of the active points: the normal to the plane, and with friction
    /// the slide shortened by μ × the tentative depth (stuck if that covers it).
    fn targets(&self, active: &[usize], pos: &[f64], offset: f64) -> (Vec<usize>, Vec<f64>) {
        let friction = self.contact.friction;
        let mut rows = Vec::with_capacity(3 * active.len());
        let mut residual = Vec::with_capacity(3 * active.len());
        for &c in active {
            let depth = offset - pos[3 * c];
            rows.push(3 * c);
            residual.push(depth);
            if friction > 0.0 {
                let slide = [
                    pos[3 * c + 1] - self.start[3 * c + 1],
                    pos[3 * c + 2] - self.start[3 * c + 2],
                ];
                let len = (slide[0] * slide[0] + slide[1] * slide[1]).sqrt();
                let keep = kept_slide(len, depth, friction);
                // Target slide keep·Δt: the row must move by (keep − 1)·Δt.
                rows.push(3 * c + 1);
                rows.push(3 * c + 2);
                residual.push((keep - 1.0) * slide[0]);
                residual.push((keep - 1.0) * slide[1]);
            }
        }
        (rows, residual)
    }
}

/// Active-set growth passes per projection, and the depth (relative to the plane's offset
/// scale) a pushed-down point must exceed to join.
const GROWTH_PASSES: usize = 4;
const GROWTH_TOL: f64 = 1e-12;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate::box_mesh;

    #[test]
    fn farthest_point_sampling_starts_at_the_lowest_boundary_vertex_and_covers_the_surface() {
        let mesh = box_mesh([1.0, 1.0, 1.0], [4, 4, 4]).unwrap();
        let plane = Plane::new([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]).unwrap();
        let pts = contact_points(&mesh, &plane, 8).unwrap();
        assert_eq!(pts.len(), 8);
        assert_eq!(mesh.vertices[pts[0]][2], 0.0);
        let d = |a: usize, b: usize| {
            let (p, q) = (mesh.vertices[a], mesh.vertices[b]);
            (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>().sqrt()
        };
        // Farthest-point sampling's guarantee: every boundary vertex lies within the smallest
        // distance between two samples of some sample.
        let spacing = (0..8)
            .flat_map(|i| (0..i).map(move |j| (i, j)))
            .map(|(i, j)| d(pts[i], pts[j]))
            .fold(f64::INFINITY, f64::min);
        let mut boundary = vec![false; mesh.num_vertices()];
        crate::mesh::boundary_faces(&mesh)
            .iter()
            .flatten()
            .for_each(|&v| boundary[v as usize] = true);
        let cover = (0..mesh.num_vertices())
            .filter(|&v| boundary[v])
            .map(|v| pts.iter().map(|&p| d(v, p)).fold(f64::INFINITY, f64::min))
            .fold(0.0f64, f64::max);
        assert!(
            cover <= spacing + 1e-12,
            "cover {cover} > spacing {spacing}"
        );
        assert!(!boundary.iter().all(|&b| b));
    }

    #[test]
    fn a_body_inside_the_ground_is_an_error() {
        let mesh = box_mesh([1.0, 1.0, 1.0], [2, 2, 2]).unwrap();
        let contact = Contact {
            plane: Plane::new([0.0, 0.0, 0.5], [0.0, 0.0, 1.0]).unwrap(),
            friction: 0.5,
            vertices: vec![0],
        };
        let e = contact.validate(&mesh).unwrap_err().to_string();
        assert!(e.contains("inside the ground"), "{e}");
        let bad = Contact {
            friction: -1.0,
            ..contact
        };
        assert!(
            bad.validate(&mesh)
                .unwrap_err()
                .to_string()
                .contains("friction")
        );
        assert!(Plane::new([0.0; 3], [0.0; 3]).is_err());
    }
}
