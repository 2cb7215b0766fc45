//! Neural subspaces (LiCROM-style): snapshot datasets to train from, a trained field as the
//! linear subspace of any mesh of its shape, and the interpolation that carries mesh-bound
//! bases (POD) to another mesh for comparison (`mesh::transfer`, also what maps a simulation onto
//! a render surface). Training itself is `romflex-training` (burn),
//! reached through [`train`] with the `train` feature; everything else builds without burn.

pub mod basis;
pub mod snapshots;
#[cfg(feature = "train")]
pub mod train;

pub use crate::mesh::transfer::BarycentricMap;
pub use basis::{evaluate_field, field_matrix, neural_basis};
pub use romflex_training::FieldWeights;
pub use snapshots::{Sequence, SnapshotSet};
