//! CROM (Chen et al., ICLR 2023): a nonlinear neural decoder u = g(X, q) of a small latent q,
//! and its online dynamics in f64 without burn. [`decoder`] binds a decoder to a mesh (the
//! trained network, or a linear basis through the same trait), [`frame`] applies a model's
//! rigid motion exactly around its network, [`projection`] finds the latent
//! of given displacements by Gauss–Newton, [`latent`] steps implicit Euler in the latent space
//! on a cubature of sample tets, [`scene`] builds it for a prepared body. Training is `romflex-training::crom` (burn).

pub mod decoder;
pub mod frame;
pub mod latent;
pub mod projection;
pub mod scene;
#[cfg(feature = "train")]
pub mod train;

pub use decoder::{LatentDecoder, LinearDecoder, NeuralDecoder, decode_all};
pub use frame::{FramedDecoder, model_decoder};
pub use latent::{LatentCubature, LatentSim, LatentStepStats};
pub use projection::{Projection, ProjectionOptions, project};
pub use romflex_training::CromWeights;

/// Reads a CROM model file, errors naming the file (and line).
pub fn load_model(path: &std::path::Path) -> crate::error::Result<CromWeights> {
    CromWeights::load(path).map_err(|e| crate::error::Error::param("model", e.to_string()))
}
