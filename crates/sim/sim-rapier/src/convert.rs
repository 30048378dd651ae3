//! Conversions between the interface's f64 nalgebra types and rapier's f32 glam types.
//!
//! rapier3d computes in f32 (its `f64` build is the separate `rapier3d-f64` crate), while every
//! number crossing [`gentrack_sim::Engine`] is f64. All rounding happens here, once per crossing:
//! poses and velocities are narrowed when written into rapier and widened when read back, and any
//! arithmetic on read-back values (joint angles, origin velocities) is done in f64.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};

pub(crate) fn vec_to_rapier(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

pub(crate) fn vec_from_rapier(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

pub(crate) fn rot_to_rapier(q: &UnitQuaternion<f64>) -> Rotation {
    // Renormalising in f32 keeps rapier's unit-quaternion invariant after the narrowing.
    Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize()
}

pub(crate) fn rot_from_rapier(q: Rotation) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(
        q.w as f64, q.x as f64, q.y as f64, q.z as f64,
    ))
}

pub(crate) fn pose_to_rapier(p: &Isometry3<f64>) -> Pose {
    Pose::from_parts(
        vec_to_rapier(&p.translation.vector),
        rot_to_rapier(&p.rotation),
    )
}

pub(crate) fn pose_from_rapier(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(vec_from_rapier(p.translation)),
        rot_from_rapier(p.rotation),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_round_trip_to_f32_precision() {
        let iso = Isometry3::from_parts(
            Translation3::new(0.25, -1.5, 0.793),
            UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1),
        );
        let back = pose_from_rapier(&pose_to_rapier(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-6);
    }
}
