//! A rig played without physics: x = X + J p(t). What a scene with `secondary = false` runs —
//! no subspace, clusters or solver are built.

use super::{Rig, pose_to_coordinates};
use crate::mesh::TetMesh;
use crate::subspace::{SkinningBasis, Subspace};

pub struct RigPlayback {
    jacobian: SkinningBasis,
    rig: Rig,
    rest: Vec<f64>,
    dt: f64,
    pub time: f64,
}

impl RigPlayback {
    pub fn new(mesh: &TetMesh, rig: Rig, dt: f64) -> Self {
        RigPlayback {
            jacobian: rig.jacobian(mesh),
            rest: mesh.vertices.iter().flatten().copied().collect(),
            rig,
            dt,
            time: 0.0,
        }
    }

    pub fn step(&mut self) {
        self.time += self.dt;
    }

    /// The rig displacement J p(t).
    pub fn displacement_at(&self, t: f64) -> Vec<f64> {
        self.jacobian
            .apply(&pose_to_coordinates(&self.rig.animation.pose_at(t)))
    }

    pub fn positions(&self) -> Vec<f64> {
        let mut x = self.displacement_at(self.time);
        x.iter_mut().zip(&self.rest).for_each(|(a, b)| *a += b);
        x
    }

    /// Backward difference of the rig motion over one step (zero at t = 0).
    pub fn velocities(&self) -> Vec<f64> {
        if self.time <= 0.0 {
            return vec![0.0; self.rest.len()];
        }
        let prev = self.displacement_at(self.time - self.dt);
        self.displacement_at(self.time)
            .iter()
            .zip(&prev)
            .map(|(a, b)| (a - b) / self.dt)
            .collect()
    }
}
