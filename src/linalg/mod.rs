//! Linear algebra: block-sparse FEM assembly into faer matrices, the sparse Cholesky solver
//! that reuses its symbolic factorization, and small dense 3×3 kernels.

pub mod assembly;
pub mod cholesky;
pub mod eigen;
pub mod ordering;
pub mod small;

pub use assembly::{BlockMatrix, DofMap, Pattern};
pub use cholesky::SparseCholesky;
