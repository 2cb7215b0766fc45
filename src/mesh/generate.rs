//! Structured mesh generators: boxes (beams) and cylinders, split into tets with the 6-tet
//! Kuhn (Freudenthal) subdivision, which is conforming across cubes and has no slivers.

use super::TetMesh;
use crate::error::{Error, Result};

/// The Kuhn split: every cube is cut into six tets along its main diagonal 000 → 111, one per
/// ordering of the three axes (a monotone path of unit steps from corner 000 to corner 111).
const AXIS_ORDERS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

fn check_cells(cells: [usize; 3], name: &str) -> Result<()> {
    if cells.contains(&0) {
        return Err(Error::param(
            name,
            format!("every cell count must be ≥ 1, got {cells:?}"),
        ));
    }
    let total = cells
        .iter()
        .try_fold(1usize, |acc, &c| acc.checked_mul(c + 1));
    match total {
        Some(n) if n < u32::MAX as usize / 2 => Ok(()),
        _ => Err(Error::param(
            name,
            format!("{cells:?} gives too many vertices for u32 indices"),
        )),
    }
}

/// A box [0, size] split into `cells` cubes, each into 6 tets. Vertex (i, j, k) is at index
/// i + (nx+1)(j + (ny+1)k).
pub fn box_mesh(size: [f64; 3], cells: [usize; 3]) -> Result<TetMesh> {
    for (d, s) in size.iter().enumerate() {
        if !(s.is_finite() && *s > 0.0) {
            return Err(Error::param(
                "box.size",
                format!("component {d} must be finite and > 0, got {s}"),
            ));
        }
    }
    check_cells(cells, "box.cells")?;
    let [nx, ny, nz] = cells;
    let id = |i: usize, j: usize, k: usize| (i + (nx + 1) * (j + (ny + 1) * k)) as u32;
    let mut vertices = Vec::with_capacity((nx + 1) * (ny + 1) * (nz + 1));
    for k in 0..=nz {
        for j in 0..=ny {
            for i in 0..=nx {
                vertices.push([
                    size[0] * i as f64 / nx as f64,
                    size[1] * j as f64 / ny as f64,
                    size[2] * k as f64 / nz as f64,
                ]);
            }
        }
    }
    let mut tets = Vec::with_capacity(6 * nx * ny * nz);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                for order in AXIS_ORDERS {
                    let mut c = [i, j, k];
                    let mut tet = [id(c[0], c[1], c[2]), 0, 0, 0];
                    for (s, &axis) in order.iter().enumerate() {
                        c[axis] += 1;
                        tet[s + 1] = id(c[0], c[1], c[2]);
                    }
                    tets.push(tet);
                }
            }
        }
    }
    orient_positive(&vertices, &mut tets);
    Ok(TetMesh { vertices, tets })
}

/// A solid cylinder along x from 0 to `length` with the given radius. The cross-section is a
/// (2·cells[1])² square grid mapped onto the disk with the Shirley–Chiu concentric map, which
/// is area-preserving and keeps every tet positively oriented.
pub fn cylinder_mesh(radius: f64, length: f64, cells: [usize; 2]) -> Result<TetMesh> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(Error::param(
            "cylinder.radius",
            format!("must be finite and > 0, got {radius}"),
        ));
    }
    if !(length.is_finite() && length > 0.0) {
        return Err(Error::param(
            "cylinder.length",
            format!("must be finite and > 0, got {length}"),
        ));
    }
    let [nl, nr] = cells;
    if nl == 0 || nr == 0 {
        return Err(Error::param(
            "cylinder.cells",
            format!("both counts must be ≥ 1, got {cells:?}"),
        ));
    }
    let mut mesh = box_mesh([length, 2.0, 2.0], [nl, 2 * nr, 2 * nr])?;
    mesh.map_vertices(|p| {
        let (a, b) = (p[1] - 1.0, p[2] - 1.0);
        let (r, phi) = if a == 0.0 && b == 0.0 {
            (0.0, 0.0)
        } else if a.abs() > b.abs() {
            (a, std::f64::consts::FRAC_PI_4 * (b / a))
        } else {
            (
                b,
                std::f64::consts::FRAC_PI_2 - std::f64::consts::FRAC_PI_4 * (a / b),
            )
        };
        [p[0], radius * r * phi.cos(), radius * r * phi.sin()]
    });
    let mut tets = std::mem::take(&mut mesh.tets);
    orient_positive(&mesh.vertices, &mut tets);
    mesh.tets = tets;
    Ok(mesh)
}

/// A tail: a cylinder along x of `length`, its radius tapering linearly from `base_radius` to
/// `tip_radius`, its centreline curled upwards (towards +z) by `curl` radians over the length.
/// Both maps keep every tet positively oriented (the taper scales cross-sections, the curl
/// bends about a centre farther than the radius).
pub fn tail_mesh(
    length: f64,
    base_radius: f64,
    tip_radius: f64,
    curl: f64,
    cells: [usize; 2],
) -> Result<TetMesh> {
    if !(tip_radius.is_finite() && tip_radius > 0.0 && tip_radius <= base_radius) {
        return Err(Error::param(
            "tail.tip_radius",
            format!("must be in (0, base_radius], got {tip_radius}"),
        ));
    }
    if !(curl.is_finite() && curl.abs() < std::f64::consts::PI) {
        return Err(Error::param(
            "tail.curl",
            format!("must be a finite angle below π, got {curl}"),
        ));
    }
    let kappa = curl / length;
    if kappa.abs() * base_radius >= 0.5 {
        return Err(Error::param(
            "tail.curl",
            "curls tighter than twice the radius (the body would fold)",
        ));
    }
    let mut mesh = cylinder_mesh(base_radius, length, cells)?;
    mesh.map_vertices(|p| {
        let s = p[0] / length;
        let taper = 1.0 - s * (1.0 - tip_radius / base_radius);
        let (x, y, z) = (p[0], p[1] * taper, p[2] * taper);
        if kappa == 0.0 {
            return [x, y, z];
        }
        let (theta, r) = (kappa * x, 1.0 / kappa - z);
        [r * theta.sin(), y, 1.0 / kappa - r * theta.cos()]
    });
    let mut tets = std::mem::take(&mut mesh.tets);
    orient_positive(&mesh.vertices, &mut tets);
    mesh.tets = tets;
    Ok(mesh)
}

fn orient_positive(vertices: &[[f64; 3]], tets: &mut [[u32; 4]]) {
    for tet in tets {
        if super::signed_volume(&tet.map(|v| vertices[v as usize])) < 0.0 {
            tet.swap(2, 3);
        }
    }
}
