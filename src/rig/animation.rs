//! Keyframed bone transforms. Each bone has its own track of (time, transform) keys; between
//! keys the transform is interpolated as A = R S (polar decomposition): the rotation R by
//! quaternion slerp, the stretch S linearly, so a rotating bone keeps its length instead of
//! shrinking through the chord as a linear blend of matrices would. What moves linearly is the
//! image of the bone's *pivot* (the point its keys rotate about); the translation follows from
//! it. Blending the translation itself would move the pivot off its path between keys, by
//! ≈ |pivot| θ²/8 for a turn θ, so a bone far from the origin would wobble.

use super::Affine;
use crate::error::{Error, Result};
use crate::linalg::small::polar_rotation;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// One bone's keys, times strictly increasing.
#[derive(Debug, Clone)]
pub struct Track {
    pub times: Vec<f64>,
    pub poses: Vec<Affine>,
    /// The point the bone turns about (scene bones: their `pivot`; fast_cody bones: the bone's
    /// rest origin), in mesh coordinates.
    pub pivot: [f64; 3],
}

/// Per-bone tracks. With `looping`, time wraps with period (last − first key time) plus the
/// first key interval, the last key blending back into the first (fast_cody's frame modulo).
#[derive(Debug, Clone)]
pub struct Animation {
    pub tracks: Vec<Track>,
    pub looping: bool,
}

impl Animation {
    /// Validates every track: at least one key, times finite and strictly increasing,
    /// transforms finite with an invertible linear part.
    pub fn new(tracks: Vec<Track>, looping: bool) -> Result<Self> {
        for (b, tr) in tracks.iter().enumerate() {
            let ctx = || format!("rig animation, bone {b}");
            if tr.times.is_empty() || tr.times.len() != tr.poses.len() {
                return Err(Error::param(
                    ctx(),
                    format!(
                        "needs at least one key and one time per key ({} times, {} transforms)",
                        tr.times.len(),
                        tr.poses.len()
                    ),
                ));
            }
            for (i, t) in tr.times.iter().enumerate() {
                if !t.is_finite() || (i > 0 && *t <= tr.times[i - 1]) {
                    return Err(Error::param(
                        ctx(),
                        format!("key times must be finite and strictly increasing (key {i})"),
                    ));
                }
            }
            for (i, p) in tr.poses.iter().enumerate() {
                if p.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(Error::param(
                        ctx(),
                        format!("transform of key {i} is not finite"),
                    ));
                }
                if super::invert(p).is_none() {
                    return Err(Error::param(
                        ctx(),
                        format!("transform of key {i} is singular"),
                    ));
                }
            }
        }
        Ok(Animation { tracks, looping })
    }

    pub fn num_bones(&self) -> usize {
        self.tracks.len()
    }

    /// Every bone's transform at time t.
    pub fn pose_at(&self, t: f64) -> Vec<Affine> {
        self.tracks
            .iter()
            .map(|tr| tr.at(t, self.looping))
            .collect()
    }

    /// The rig velocity the integrators start from: (p(h) − p(0)) / h, the same difference
    /// every later step uses for ṗ, so a rig that is already moving at t = 0 gives the body
    /// that velocity instead of an impulse on the first step.
    pub fn initial_velocity(&self, h: f64) -> Result<Vec<f64>> {
        let (p0, p1) = (self.coordinates_at(0.0)?, self.coordinates_at(h)?);
        Ok(p0.iter().zip(&p1).map(|(a, b)| (b - a) / h).collect())
    }

    /// Rig coordinates p(t) (12 per bone, the layout of [`super::pose_to_coordinates`]),
    /// checked finite: what both integrators drive their rig with.
    pub fn coordinates_at(&self, t: f64) -> Result<Vec<f64>> {
        let p = super::pose_to_coordinates(&self.pose_at(t));
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(Error::param(
                "rig animation",
                format!("rig coordinate {i} at t = {t} is not finite"),
            ));
        }
        Ok(p)
    }
}

impl Track {
    fn at(&self, t: f64, looping: bool) -> Affine {
        let (times, poses) = (&self.times, &self.poses);
        let n = times.len();
        if n == 1 {
            return poses[0];
        }
        let first = times[0];
        let last = times[n - 1];
        if looping {
            let period = last - first + (times[1] - times[0]);
            let s = first + (t - first).rem_euclid(period);
            if s >= last {
                return interpolate(
                    &poses[n - 1],
                    &poses[0],
                    (s - last) / (period - (last - first)),
                    self.pivot,
                );
            }
            return self.between(s);
        }
        if t <= first {
            return poses[0];
        }
        if t >= last {
            return poses[n - 1];
        }
        self.between(t)
    }

    /// Interpolation inside [first, last].
    fn between(&self, t: f64) -> Affine {
        let i = self
            .times
            .partition_point(|&k| k <= t)
            .clamp(1, self.times.len() - 1);
        let (t0, t1) = (self.times[i - 1], self.times[i]);
        interpolate(
            &self.poses[i - 1],
            &self.poses[i],
            (t - t0) / (t1 - t0),
            self.pivot,
        )
    }
}

/// Blend of two affine maps at parameter s ∈ [0, 1]: rotation slerp, stretch linear, and the
/// image of `pivot` linear (so a pure turn about the pivot keeps the pivot fixed and every point
/// at its distance). Falls back to the linear blend where a polar factor does not exist.
pub fn interpolate(a: &Affine, b: &Affine, s: f64, pivot: [f64; 3]) -> Affine {
    if s <= 0.0 {
        return *a;
    }
    if s >= 1.0 {
        return *b;
    }
    let lin = |m: &Affine| Matrix3::from_fn(|r, c| m[r][c]);
    let (la, lb) = (lin(a), lin(b));
    let blended = match (polar_rotation(&la), polar_rotation(&lb)) {
        (Some(ra), Some(rb)) => {
            let (sa, sb) = (ra.transpose() * la, rb.transpose() * lb);
            let qa = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(ra));
            let qb = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rb));
            // Antipodal keys (a half turn apart) have no unique slerp: take the first.
            let q = qa.try_slerp(&qb, s, 1e-12).unwrap_or(qa);
            q.to_rotation_matrix().into_inner() * (sa * (1.0 - s) + sb * s)
        }
        _ => la * (1.0 - s) + lb * s,
    };
    let c = Vector3::from(pivot);
    let image =
        |m: &Matrix3<f64>, key: &Affine| m * c + Vector3::new(key[0][3], key[1][3], key[2][3]);
    let moved = image(&la, a) * (1.0 - s) + image(&lb, b) * s;
    let t = moved - blended * c;
    std::array::from_fn(|r| [blended[(r, 0)], blended[(r, 1)], blended[(r, 2)], t[r]])
}

/// The map x ↦ R(x − pivot) + pivot + translation, R the rotation by the vector `rotation`
/// (axis × angle in radians): a keyframe given in a scene file.
pub fn pivot_rotation(rotation: [f64; 3], translation: [f64; 3], pivot: [f64; 3]) -> Affine {
    let r = Rotation3::from_scaled_axis(Vector3::from(rotation)).into_inner();
    let p = Vector3::from(pivot);
    let t = p - r * p + Vector3::from(translation);
    std::array::from_fn(|row| [r[(row, 0)], r[(row, 1)], r[(row, 2)], t[row]])
}
