//! Time integrators. `full` is the full-space reference every reduced result is checked against.

pub mod full;

pub use full::{FullSpaceSim, MassKind, SimConfig, StepStats};
