//! A motion clip: per frame, the pelvis pose in the world and the 29 joint angles (canonical order).
//!
//! Velocities are not stored: they follow from the poses by finite differences at whatever rate a
//! consumer needs, so a clip cannot carry velocities that disagree with its positions.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use gentrack_robot::Kinematics;
use gentrack_robot::constants::{NUM_BODIES, NUM_JOINTS};

/// A G1 motion at a fixed frame rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// Frames per second.
    pub fps: f64,
    /// Pelvis position in the world (m), z up.
    pub root_pos: Vec<Vector3<f64>>,
    /// Pelvis orientation in the world.
    pub root_rot: Vec<UnitQuaternion<f64>>,
    /// Joint angles (rad), canonical order.
    pub joints: Vec<[f64; NUM_JOINTS]>,
    /// Scene geometry the source says this motion needs (objects, terrain); empty for flat ground.
    pub scene: Vec<String>,
}

impl Clip {
    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.joints.len()
    }

    /// Duration from the first to the last frame (s).
    pub fn duration_s(&self) -> f64 {
        (self.frames().saturating_sub(1)) as f64 / self.fps
    }

    /// Pelvis pose of frame `t`.
    pub fn root_pose(&self, t: usize) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.root_pos[t]), self.root_rot[t])
    }

    /// World poses of the 30 bodies at every frame.
    pub fn body_poses(&self, kin: &Kinematics) -> Vec<[Isometry3<f64>; NUM_BODIES]> {
        (0..self.frames())
            .map(|t| kin.body_poses(&self.root_pose(t), &self.joints[t]))
            .collect()
    }

    /// World positions of the 30 body origins at every frame.
    pub fn body_positions(&self, kin: &Kinematics) -> Vec<[Point3<f64>; NUM_BODIES]> {
        (0..self.frames())
            .map(|t| kin.body_positions(&self.root_pose(t), &self.joints[t]))
            .collect()
    }

    /// The clip at another frame rate, covering the same time span.
    ///
    /// Frame `k` of the result samples time `k / fps`; joints and root position are interpolated
    /// linearly and the root orientation by slerp between the two neighbouring source frames. The last
    /// output frame is the last time step that fits inside the source clip.
    pub fn resample(&self, fps: f64) -> Clip {
        assert!(
            fps > 0.0 && fps.is_finite(),
            "resample: fps must be positive"
        );
        if self.frames() < 2 || (fps - self.fps).abs() < 1e-12 {
            return Clip {
                fps,
                ..self.clone()
            };
        }
        let count = (self.duration_s() * fps + 1e-9).floor() as usize + 1;
        let last = self.frames() - 1;
        let mut out = Clip {
            fps,
            root_pos: Vec::with_capacity(count),
            root_rot: Vec::with_capacity(count),
            joints: Vec::with_capacity(count),
            scene: self.scene.clone(),
        };
        for k in 0..count {
            let u = k as f64 / fps * self.fps;
            let i = (u.floor() as usize).min(last);
            let j = (i + 1).min(last);
            let a = (u - i as f64).clamp(0.0, 1.0);
            out.root_pos
                .push(self.root_pos[i].lerp(&self.root_pos[j], a));
            // slerp on the short arc; fall back to the nearer frame for antipodal quaternions.
            let rot = self.root_rot[i]
                .try_slerp(&self.root_rot[j], a, 1e-9)
                .unwrap_or(if a < 0.5 {
                    self.root_rot[i]
                } else {
                    self.root_rot[j]
                });
            // slerp between near-identical rotations loses unit norm to ~1e-9; renormalise so the
            // stored clip reads back bit for bit.
            out.root_rot
                .push(UnitQuaternion::new_normalize(rot.into_inner()));
            let mut q = [0.0; NUM_JOINTS];
            for (n, q) in q.iter_mut().enumerate() {
                *q = self.joints[i][n] + a * (self.joints[j][n] - self.joints[i][n]);
            }
            out.joints.push(q);
        }
        out
    }

    /// Frames `start..end` as a clip of their own.
    pub fn window(&self, start: usize, end: usize) -> Clip {
        Clip {
            fps: self.fps,
            root_pos: self.root_pos[start..end].to_vec(),
            root_rot: self.root_rot[start..end].to_vec(),
            joints: self.joints[start..end].to_vec(),
            scene: self.scene.clone(),
        }
    }

    /// Central finite-difference joint velocities (rad/s); one-sided at the ends.
    pub fn joint_velocities(&self) -> Vec<[f64; NUM_JOINTS]> {
        finite_difference(self.frames(), self.fps, |t| self.joints[t])
    }
}

/// Central differences of a per-frame vector quantity, one-sided at the ends.
pub fn finite_difference<const N: usize>(
    frames: usize,
    fps: f64,
    value: impl Fn(usize) -> [f64; N],
) -> Vec<[f64; N]> {
    (0..frames)
        .map(|t| {
            if frames < 2 {
                return [0.0; N];
            }
            let (a, b) = (t.saturating_sub(1), (t + 1).min(frames - 1));
            let (va, vb) = (value(a), value(b));
            let dt = (b - a) as f64 / fps;
            std::array::from_fn(|n| (vb[n] - va[n]) / dt)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(frames: usize, fps: f64) -> Clip {
        Clip {
            fps,
            root_pos: (0..frames)
                .map(|t| Vector3::new(t as f64 / fps, 0.0, 0.75))
                .collect(),
            root_rot: (0..frames)
                .map(|t| UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5 * t as f64 / fps))
                .collect(),
            joints: (0..frames)
                .map(|t| [0.1 * t as f64 / fps; NUM_JOINTS])
                .collect(),
            scene: vec![],
        }
    }

    #[test]
    fn resampling_50_to_30_keeps_linear_motion_exact() {
        let clip = ramp(51, 50.0); // 1 s
        let out = clip.resample(30.0);
        assert_eq!(out.frames(), 31);
        for k in 0..out.frames() {
            let t = k as f64 / 30.0;
            assert!((out.root_pos[k].x - t).abs() < 1e-12);
            assert!((out.joints[k][7] - 0.1 * t).abs() < 1e-12);
            let yaw = out.root_rot[k].euler_angles().2;
            assert!(
                (yaw - 0.5 * t).abs() < 1e-12,
                "slerp keeps constant-rate yaw: {yaw} vs {}",
                0.5 * t
            );
        }
        // And back up to 50 FPS reproduces the original linear ramp.
        let back = out.resample(50.0);
        assert_eq!(back.frames(), 51);
        assert!((back.root_pos[50].x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn finite_differences_of_a_ramp_are_its_slope() {
        let clip = ramp(10, 30.0);
        for v in clip.joint_velocities() {
            assert!((v[0] - 0.1).abs() < 1e-12);
        }
    }
}
