//! Time integrators. `full` is the full-space reference every reduced result is checked against.
//! Both take the same per-step inputs ([`StepInput`]) and expose their state for save/restore.

pub mod active;
pub mod anderson;
pub mod contact;
pub mod drive;
pub mod full;
pub mod gradient_map;
pub mod input;
pub mod mixed;
pub mod newton_finish;
pub mod reduced;
pub mod stretch;

pub use drive::{Drive, Keyframe};
pub use full::{FullSpaceSim, FullState, MassKind, SimConfig, StepStats};
pub use input::StepInput;
pub use reduced::{ReducedSim, ReducedState, ReducedStepStats};
