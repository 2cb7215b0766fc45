//! romflex: reduced-order elastodynamics on tetrahedral meshes.
//!
//! This crate holds meshes and their I/O ([`mesh`]), linear FEM ([`fem`]), block-sparse
//! assembly and solvers ([`linalg`]), the full-space reference integrator ([`sim`]) and the
//! scene description that drives them ([`scene`]). [`body`] builds every stage from plain
//! arrays (the API scenes and the Python package are clients of).

pub mod actuation;
pub mod bench;
pub mod body;
pub mod crom;
pub mod cubature;
pub mod demo;
pub mod error;
pub mod fem;
pub mod gait;
pub mod linalg;
pub mod mesh;
pub mod neural;
pub mod plot;
pub mod rig;
pub mod rng;
pub mod scene;
pub mod shape_space;
pub mod sim;
pub mod subspace;
pub mod swing;
pub mod tune;

pub use error::{Error, Result};
pub mod io;
pub mod output;
pub mod run;
