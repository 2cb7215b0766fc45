//! Time integrators. `full` is the full-space reference every reduced result is checked against.

pub mod anderson;
pub mod full;
pub mod gradient_map;
pub mod reduced;

pub use full::{FullSpaceSim, MassKind, SimConfig, StepStats};
pub use reduced::{ReducedSim, ReducedStepStats};
