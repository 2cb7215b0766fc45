//! Linear algebra: block-sparse FEM assembly into faer matrices, the sparse Cholesky solver
//! that reuses its symbolic factorization, small dense k × k kernels (`dense`) and 3×3 ones
//! (`small`).

pub mod assembly;
pub mod cholesky;
pub mod dense;
pub mod eigen;
pub mod ordering;
pub mod small;

pub use assembly::{BlockMatrix, DofMap, Pattern};
pub use cholesky::SparseCholesky;
