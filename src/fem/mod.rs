//! Finite elements on linear tets: per-element geometry, materials, mass matrices, hyperelastic
//! energies, and the mesh-level elastic model that evaluates energy, forces and Hessians.

pub mod element;
pub mod energy;
pub mod mass;
pub mod material;
pub mod model;
pub mod operators;

pub use element::ElementGeometry;
pub use energy::EnergyModel;
pub use mass::MassKind;
pub use material::{Lame, Material, MaterialField};
pub use model::{ElasticModel, stiffness_block_traces, stiffness_matrix};
