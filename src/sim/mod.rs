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
pub mod rotation_field;
pub mod stretch;

pub use drive::{Drive, Keyframe};
pub use full::{FullSpaceSim, FullState, MassKind, SimConfig, StepStats};
pub use input::StepInput;
pub use reduced::{ReducedSim, ReducedState, ReducedStepStats};
pub use rotation_field::ClusterRotations;

/// Runs a whole step on a rayon pool worker. Called from a thread outside the pool (the CLI's,
/// Python's), each of the step's parallel loops would hand its work to the pool and wake the
/// caller after; on a worker they split work by stealing instead (the other worker joins if
/// it is awake, else this one finishes alone). Inline where that gains nothing: already on a
/// worker, or a pool of one thread.
pub(crate) fn on_pool_worker<R: Send>(step: impl FnOnce() -> R + Send) -> R {
    if rayon::current_num_threads() > 1 && rayon::current_thread_index().is_none() {
        rayon::scope(|_| step())
    } else {
        step()
    }
}
