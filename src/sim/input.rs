//! What a caller may hand one step of either integrator: a live rig pose (the pose an artist is
//! dragging, instead of the baked animation) and external forces for that step alone.

use crate::error::{Error, Result};

/// Per-step inputs; the default (nothing) steps the scene as built: the rig follows its
/// animation and only the constant loads act.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepInput<'a> {
    /// The rig coordinates p_{n+1} at the end of the step (12 per bone in the skinning layout
    /// of [`crate::rig::pose_to_coordinates`]), overriding the animation.
    pub rig: Option<&'a [f64]>,
    /// External forces (flat 3n, newtons) acting during this step on top of gravity and the
    /// constant loads.
    pub forces: Option<&'a [f64]>,
}

impl<'a> StepInput<'a> {
    /// A step driven by the live rig pose `p`.
    pub fn rig(p: &'a [f64]) -> Self {
        StepInput {
            rig: Some(p),
            forces: None,
        }
    }

    /// A step with the extra forces `f`.
    pub fn forces(f: &'a [f64]) -> Self {
        StepInput {
            rig: None,
            forces: Some(f),
        }
    }

    /// Checks sizes and finiteness: `rig_dofs` is 12b (None: the simulation has no rig), `n3`
    /// is 3n.
    pub(crate) fn validate(&self, rig_dofs: Option<usize>, n3: usize) -> Result<()> {
        if let Some(p) = self.rig {
            let Some(expected) = rig_dofs else {
                return Err(Error::param(
                    "rig pose",
                    "the simulation has no rig to drive",
                ));
            };
            check_vector("rig pose", p, expected)?;
        }
        if let Some(f) = self.forces {
            check_vector("forces", f, n3)?;
        }
        Ok(())
    }
}

/// `v` has `len` finite entries, else an error naming `name`.
pub(crate) fn check_vector(name: &str, v: &[f64], len: usize) -> Result<()> {
    if v.len() != len {
        return Err(Error::param(
            name,
            format!("expected {len} numbers, got {}", v.len()),
        ));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::param(
            name,
            format!("entry {i} is not finite ({})", v[i]),
        ));
    }
    Ok(())
}
