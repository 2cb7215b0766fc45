//! Isotropic materials given as (Young's modulus E, Poisson ratio ν, density ρ), per tet.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub youngs: f64,
    pub poisson: f64,
    pub density: f64,
}

/// Lamé parameters μ (shear modulus) and λ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lame {
    pub mu: f64,
    pub lambda: f64,
}

impl Lame {
    /// 4μ + λ: the trace of a linear element Hessian's diagonal 3 × 3 blocks per unit
    /// vol·∇N_a·∇N_b (μ·3 from the Laplacian term, μ + λ from the others), so the skinning
    /// operator H_w ([`crate::fem::stiffness_block_traces`]) is this weight times the P1
    /// Laplacian.
    pub fn block_trace_weight(&self) -> f64 {
        4.0 * self.mu + self.lambda
    }
}

impl Material {
    /// Checks E > 0, ν ∈ (−1, 0.5), ρ > 0, all finite; `ctx` prefixes the parameter names.
    pub fn validated(self, ctx: &str) -> Result<Self> {
        if !(self.youngs.is_finite() && self.youngs > 0.0) {
            return Err(Error::param(
                format!("{ctx}youngs"),
                format!("Young's modulus must be > 0, got {}", self.youngs),
            ));
        }
        if !(self.poisson.is_finite() && self.poisson > -1.0 && self.poisson < 0.5) {
            return Err(Error::param(
                format!("{ctx}poisson"),
                format!(
                    "Poisson's ratio must lie in (-1, 0.5), got {}",
                    self.poisson
                ),
            ));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(Error::param(
                format!("{ctx}density"),
                format!("density must be > 0, got {}", self.density),
            ));
        }
        Ok(self)
    }

    pub fn lame(&self) -> Lame {
        let (e, nu) = (self.youngs, self.poisson);
        Lame {
            mu: e / (2.0 * (1.0 + nu)),
            lambda: e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
        }
    }
}

/// Materials of every tet, as arrays (the hot loops read μ, λ and ρ per tet).
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialField {
    pub materials: Vec<Material>,
}

impl MaterialField {
    pub fn uniform(m: Material, num_tets: usize) -> Self {
        MaterialField {
            materials: vec![m; num_tets],
        }
    }
    pub fn lame(&self) -> Vec<Lame> {
        self.materials.iter().map(Material::lame).collect()
    }
    pub fn density(&self) -> Vec<f64> {
        self.materials.iter().map(|m| m.density).collect()
    }
    /// 4μ + λ per tet ([`Lame::block_trace_weight`]): the stiffness that clusters must not mix
    /// across bands ([`crate::cubature::cluster_tets`]).
    pub fn tet_stiffness(&self) -> Vec<f64> {
        self.materials
            .iter()
            .map(|m| m.lame().block_trace_weight())
            .collect()
    }
    pub fn youngs(&self) -> Vec<f64> {
        self.materials.iter().map(|m| m.youngs).collect()
    }
}
