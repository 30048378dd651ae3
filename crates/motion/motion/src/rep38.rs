//! The robot-native motion representation: 38 numbers a frame at 30 FPS (SPEC.md section 3).
//!
//! ```text
//! index  0   1   2   3..9                           9..38
//!        dx  dy  z   r6 = [R00 R10 R20 R01 R11 R21]  q (29 joints, canonical order, rad)
//! ```
//! - Canonical frame, per clip: the first frame's pelvis stands at x = y = 0 facing +x (its heading
//!   yaw removed); z stays absolute. [`Canonical`] keeps the removed placement, so a clip goes back
//!   to the world exactly.
//! - `dx, dy`: planar displacement of the pelvis from the previous frame, in the canonical frame
//!   (0 for frame 0); absolute x, y come back by cumulative sum.
//! - `r6`: the first two columns of the pelvis rotation matrix (canonical frame), column-major as in
//!   Zhou et al. 2019; decoded by Gram-Schmidt, so any two non-parallel columns give a rotation.
//! - `q`: the 29 joint angles.
//!
//! The heading is the yaw of the pelvis x axis projected on the ground, `atan2(R10, R00)`.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};

use gentrack_robot::constants::NUM_JOINTS;

use crate::{Clip, MotionError};

/// Numbers per frame.
pub const FRAME_DIM: usize = 38;
/// Index of the planar displacement `dx` (then `dy`).
pub const DX: usize = 0;
pub const DY: usize = 1;
/// Index of the absolute pelvis height.
pub const Z: usize = 2;
/// First index of the 6-D rotation.
pub const R6: usize = 3;
/// First index of the joint angles.
pub const Q: usize = 9;

/// A motion in the 38-D representation.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion38 {
    pub fps: f64,
    pub data: Vec<[f64; FRAME_DIM]>,
}

/// The world placement removed by canonicalisation: `world = Rz(yaw) * canonical + origin`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Canonical {
    pub origin_xy: Vector2<f64>,
    pub yaw: f64,
}

impl Canonical {
    pub const IDENTITY: Canonical = Canonical {
        origin_xy: Vector2::new(0.0, 0.0),
        yaw: 0.0,
    };
}

/// Heading of a pelvis orientation: yaw of its x axis on the ground plane.
pub fn heading(rot: &UnitQuaternion<f64>) -> f64 {
    let x = rot * Vector3::x();
    x.y.atan2(x.x)
}

/// Encodes a clip (at its own frame rate; resample to 30 FPS first for the generator).
pub fn encode(clip: &Clip) -> (Motion38, Canonical) {
    let Some(first) = clip.root_pos.first() else {
        return (
            Motion38 {
                fps: clip.fps,
                data: vec![],
            },
            Canonical::IDENTITY,
        );
    };
    let canonical = Canonical {
        origin_xy: first.xy(),
        yaw: heading(&clip.root_rot[0]),
    };
    let unyaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -canonical.yaw);
    let mut data = Vec::with_capacity(clip.frames());
    let mut prev = Vector2::zeros();
    for t in 0..clip.frames() {
        let p = clip.root_pos[t];
        let local = unyaw
            * Vector3::new(
                p.x - canonical.origin_xy.x,
                p.y - canonical.origin_xy.y,
                p.z,
            );
        let d = if t == 0 {
            Vector2::zeros()
        } else {
            local.xy() - prev
        };
        prev = local.xy();
        let r = (unyaw * clip.root_rot[t]).to_rotation_matrix();
        let m = r.matrix();
        let mut f = [0.0; FRAME_DIM];
        f[DX] = d.x;
        f[DY] = d.y;
        f[Z] = local.z;
        f[R6..R6 + 6].copy_from_slice(&[
            m[(0, 0)],
            m[(1, 0)],
            m[(2, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 1)],
        ]);
        f[Q..].copy_from_slice(&clip.joints[t]);
        data.push(f);
    }
    (
        Motion38 {
            fps: clip.fps,
            data,
        },
        canonical,
    )
}

/// The rotation whose first two columns are closest, by Gram-Schmidt, to the 6-D vector.
pub fn rotation_from_r6(r6: &[f64]) -> Option<Rotation3<f64>> {
    let a = Vector3::new(r6[0], r6[1], r6[2]);
    let b = Vector3::new(r6[3], r6[4], r6[5]);
    let x = a.try_normalize(1e-9)?;
    let y = (b - x * x.dot(&b)).try_normalize(1e-9)?;
    let z = x.cross(&y);
    Some(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        x, y, z,
    ])))
}

/// Decodes to a clip in the canonical frame; [`Clip::to_world`] puts it back in the world.
pub fn decode(motion: &Motion38) -> Result<Clip, MotionError> {
    let mut clip = Clip {
        fps: motion.fps,
        root_pos: Vec::with_capacity(motion.data.len()),
        root_rot: Vec::with_capacity(motion.data.len()),
        joints: Vec::with_capacity(motion.data.len()),
        scene: vec![],
    };
    let mut xy = Vector2::zeros();
    for (t, f) in motion.data.iter().enumerate() {
        if let Some(i) = f.iter().position(|v| !v.is_finite()) {
            return Err(MotionError::Decode {
                frame: t,
                reason: format!("value {i} is not finite"),
            });
        }
        xy += Vector2::new(f[DX], f[DY]);
        clip.root_pos.push(Vector3::new(xy.x, xy.y, f[Z]));
        let rot = rotation_from_r6(&f[R6..R6 + 6]).ok_or_else(|| MotionError::Decode {
            frame: t,
            reason: "6-D rotation is degenerate (a zero or two parallel columns)".into(),
        })?;
        clip.root_rot
            .push(UnitQuaternion::from_rotation_matrix(&rot));
        let mut q = [0.0; NUM_JOINTS];
        q.copy_from_slice(&f[Q..]);
        clip.joints.push(q);
    }
    Ok(clip)
}

impl Clip {
    /// This clip, taken to be in a canonical frame, placed back in the world.
    pub fn to_world(mut self, canonical: &Canonical) -> Clip {
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), canonical.yaw);
        for (p, r) in self.root_pos.iter_mut().zip(self.root_rot.iter_mut()) {
            let w = yaw * *p;
            *p = Vector3::new(
                w.x + canonical.origin_xy.x,
                w.y + canonical.origin_xy.y,
                w.z,
            );
            *r = yaw * *r;
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wavy_clip() -> Clip {
        let frames = 90;
        Clip {
            fps: 30.0,
            root_pos: (0..frames)
                .map(|t| {
                    let s = t as f64 / 30.0;
                    Vector3::new(3.0 + s.cos(), -2.0 + 0.7 * s, 0.7 + 0.05 * (3.0 * s).sin())
                })
                .collect(),
            root_rot: (0..frames)
                .map(|t| {
                    let s = t as f64 / 30.0;
                    UnitQuaternion::from_euler_angles(0.1 * s.sin(), -0.2 * s, 2.5 + 1.3 * s)
                })
                .collect(),
            joints: (0..frames)
                .map(|t| std::array::from_fn(|j| 0.01 * (j as f64) * (t as f64 / 30.0).sin()))
                .collect(),
            scene: vec![],
        }
    }

    #[test]
    fn first_frame_sits_at_the_origin_facing_x() {
        let (m, c) = encode(&wavy_clip());
        let f0 = &m.data[0];
        assert_eq!((f0[DX], f0[DY]), (0.0, 0.0));
        let r = rotation_from_r6(&f0[R6..R6 + 6]).unwrap();
        assert!(heading(&UnitQuaternion::from_rotation_matrix(&r)).abs() < 1e-12);
        assert!((c.yaw - heading(&wavy_clip().root_rot[0])).abs() < 1e-15);
        assert!(
            (f0[Z] - wavy_clip().root_pos[0].z).abs() < 1e-15,
            "height stays absolute"
        );
    }

    #[test]
    fn encode_decode_round_trips_to_float_precision() {
        let clip = wavy_clip();
        let (m, c) = encode(&clip);
        let back = decode(&m).unwrap().to_world(&c);
        for t in 0..clip.frames() {
            assert!(
                (back.root_pos[t] - clip.root_pos[t]).norm() < 1e-12,
                "frame {t}"
            );
            assert!(
                back.root_rot[t].angle_to(&clip.root_rot[t]) < 1e-7,
                "frame {t}"
            );
            assert_eq!(back.joints[t], clip.joints[t]);
        }
    }

    #[test]
    fn r6_is_column_major() {
        // 90 deg about z: column 0 is +y, column 1 is -x.
        let clip = Clip {
            fps: 30.0,
            root_pos: vec![Vector3::zeros(); 2],
            root_rot: vec![
                UnitQuaternion::identity(),
                UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            ],
            joints: vec![[0.0; NUM_JOINTS]; 2],
            scene: vec![],
        };
        let (m, _) = encode(&clip);
        let r6 = &m.data[1][R6..R6 + 6];
        let expect = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0];
        for (a, b) in r6.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{r6:?}");
        }
    }

    #[test]
    fn gram_schmidt_repairs_a_perturbed_r6_and_refuses_a_degenerate_one() {
        let r = rotation_from_r6(&[2.0, 0.1, 0.0, 0.3, 0.5, 0.0]).unwrap();
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        assert!((r.matrix().transpose() * r.matrix() - Matrix3::identity()).norm() < 1e-12);
        assert!(rotation_from_r6(&[0.0; 6]).is_none());
        assert!(rotation_from_r6(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_none());
        let mut m = encode(&wavy_clip()).0;
        m.data[5][R6..R6 + 6].copy_from_slice(&[0.0; 6]);
        let err = decode(&m).unwrap_err().to_string();
        assert!(
            err.contains("frame 5") && err.contains("degenerate"),
            "{err}"
        );
    }
}
