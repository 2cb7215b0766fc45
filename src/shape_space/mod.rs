//! Shape-space eigenfunctions: one trained field φ(X, β) gives the skinning eigenmodes of every
//! shape of a family ([`family`]), so a changed shape parameter needs no mesh eigensolve.
//! Training is `romflex-training::shape_space` (burn), reached through [`train`] with the
//! `train` feature; evaluating a trained field ([`field`]) and its Ritz step and comparison
//! with the FEM eigensolver on a mesh ([`spectrum`]) build without burn.

pub mod family;
mod fast_math;
pub mod field;
pub mod spectrum;
#[cfg(feature = "train")]
pub mod train;

use crate::error::{Error, Result};
pub use family::{Cubature, Range, RestMesh, ShapeFamily};
pub use field::evaluate;
pub use romflex_training::ShapeFieldWeights;
pub use spectrum::{
    FemSpectrum, SpectrumComparison, Transfer, compare, compare_with_fem, continuous_ritz,
    fem_spectrum, field_modes,
};
use std::path::{Path, PathBuf};

/// A family with what it needs loaded (a deformed family's mesh).
#[derive(Debug, Clone)]
pub struct LoadedFamily {
    pub family: ShapeFamily,
    pub rest: Option<RestMesh>,
}

impl LoadedFamily {
    /// Loads and validates `family`, whose mesh path (if any) is relative to `base`.
    pub fn load(family: ShapeFamily, base: &Path) -> Result<Self> {
        let rest = match &family {
            ShapeFamily::Deformed { mesh, .. } => {
                let path = crate::scene::resolve_against(base, mesh);
                let (loaded, _) = crate::mesh::io::load_mesh(&path, Default::default())?;
                Some(RestMesh::new(loaded.mesh)?)
            }
            _ => None,
        };
        family.validate(rest.as_ref())?;
        Ok(LoadedFamily { family, rest })
    }

    /// The family a trained field was made for; a deformed family's mesh path is relative to
    /// the model file's directory (the trainer writes it so).
    pub fn of_model(field: &ShapeFieldWeights, model_path: &Path) -> Result<Self> {
        let family: ShapeFamily = serde_json::from_value(field.family.clone()).map_err(|e| {
            Error::param(
                "model",
                format!("{}: the stored shape family: {e}", model_path.display()),
            )
        })?;
        Self::load(family, model_path.parent().unwrap_or(Path::new("")))
    }

    pub fn sample(
        &self,
        beta: &[f64],
        count: usize,
        rng: &mut crate::rng::SplitMix64,
    ) -> Result<Cubature> {
        self.family.sample(beta, count, self.rest.as_ref(), rng)
    }

    pub fn mesh(&self, beta: &[f64], cells: usize) -> Result<crate::mesh::TetMesh> {
        self.family.mesh(beta, cells, self.rest.as_ref())
    }
}

/// Reads a trained shape-space field.
pub fn load_field(path: &Path) -> Result<ShapeFieldWeights> {
    ShapeFieldWeights::load(path).map_err(|e| Error::param("model", e.to_string()))
}

/// `path` relative to directory `base` (both made absolute), so that a path stored in a model
/// file still resolves when the model's directory moves with what it names.
pub fn relative_to(path: &Path, base: &Path) -> Result<PathBuf> {
    let abs = |p: &Path| {
        std::path::absolute(p)
            .map_err(|e| Error::io(p, e))
            .map(|p| {
                p.components()
                    .map(|c| c.as_os_str().to_os_string())
                    .collect::<Vec<_>>()
            })
    };
    let (p, b) = (abs(path)?, abs(base)?);
    let common = p.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut out = PathBuf::new();
    for _ in common..b.len() {
        out.push("..");
    }
    for c in &p[common..] {
        out.push(c);
    }
    Ok(out)
}

/// The `count` smallest Neumann Laplace eigenvalues of the box a × b × c:
/// π²(i²/a² + j²/b² + k²/c²), i, j, k ≥ 0, ascending.
pub fn box_laplace_eigenvalues(size: [f64; 3], count: usize) -> Vec<f64> {
    let pi2 = std::f64::consts::PI.powi(2);
    let n = count + 1;
    let mut all = Vec::with_capacity(n * n * n);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let [a, b, c] = size;
                let v = pi2
                    * ((i * i) as f64 / (a * a)
                        + (j * j) as f64 / (b * b)
                        + (k * k) as f64 / (c * c));
                all.push(v);
            }
        }
    }
    all.sort_by(f64::total_cmp);
    all.truncate(count);
    all
}
