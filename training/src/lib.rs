//! romflex-training: neural fields for romflex, trained with burn.
//!
//! Without the `burn` feature this crate is only [`weights`], [`shape_weights`] and
//! [`crom_weights`]: trained fields as plain numbers and their file formats (and f64
//! evaluators: LiCROM's, and CROM's decoder with ∂g/∂q), which romflex's core reads. With it
//! (the default), [`field`] is the network in burn (autodiff, forward-mode tangents; on the
//! CPU, or on a GPU with the `wgpu` feature: [`device`]), [`licrom`] trains a linear
//! displacement basis from point samples, weights and snapshot displacements, [`crom`] trains
//! CROM's nonlinear autoencoder on the same data, and [`shape_space`] trains shape-space
//! eigenfunctions φ(X, β) from Monte-Carlo cubatures of shapes. The crate knows nothing about
//! meshes or geometry: callers give it points.

pub mod crom_weights;
pub mod shape_weights;
pub mod weights;

#[cfg(feature = "burn")]
mod checkpoint;
#[cfg(feature = "burn")]
pub mod crom;
#[cfg(feature = "burn")]
pub mod device;
#[cfg(feature = "burn")]
pub mod field;
#[cfg(feature = "burn")]
pub mod fused_elu;
#[cfg(feature = "burn")]
pub mod licrom;
#[cfg(feature = "burn")]
pub mod shape_space;

pub use crom_weights::{CromEncoder, CromFrame, CromWeights, DecodeScratch, FrameKind};
pub use shape_weights::{Objective, ShapeFieldWeights};
pub use weights::{Activation, DenseLayer, FieldWeights};

/// Errors of reading, validating and training fields.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{0}: {1}")]
    Io(String, #[source] std::io::Error),
    #[error("neural field: {0}")]
    Model(String),
    #[error("training data: {0}")]
    Data(String),
    #[error("training configuration: {0}")]
    Config(String),
    #[error("training diverged: {0}")]
    Diverged(String),
}

pub type Result<T> = std::result::Result<T, Error>;
