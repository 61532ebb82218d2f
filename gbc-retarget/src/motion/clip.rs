//! [`MotionClip`]: the one motion type every reader (AMASS, BVH, the built-in library) produces.

use std::path::PathBuf;

use glam::{DQuat, DVec3};

use crate::error::{Result, RetargetError};
use crate::human::fk::forward_kinematics;
use crate::human::frames::{axis_angle_to_quat, heading, quat_to_axis_angle};
use crate::human::skeleton::{HumanSkeleton, NUM_JOINTS};

/// A human motion on the SMPL+H tree.
///
/// - World frame: z up, x forward, y left, metres (see [`crate::human::frames`]).
/// - `root_translation[f]`: the pelvis joint position in the world.
/// - `rotations[f][j]`: axis-angle (rotation vector, rad) of joint `j` relative to its parent,
///   AMASS's convention; joint 0 is the pelvis' global rotation, mapping the SMPL body frame
///   (y up, x left, z forward) to the world. Identity hand rotations mean flat hands; clips
///   without hand data have `has_hands = false` and zero hand rotations.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionClip {
    pub name: String,
    /// File the clip was read from (`None` for generated clips).
    pub source: Option<PathBuf>,
    pub fps: f64,
    pub root_translation: Vec<DVec3>,
    pub rotations: Vec<[DVec3; NUM_JOINTS]>,
    pub has_hands: bool,
    /// SMPL shape coefficients, when the source has them.
    pub betas: Option<Vec<f64>>,
    pub gender: Option<String>,
}

impl MotionClip {
    pub fn num_frames(&self) -> usize {
        self.rotations.len()
    }
    /// Duration in seconds, `(frames - 1) / fps`.
    pub fn duration(&self) -> f64 {
        self.num_frames().saturating_sub(1) as f64 / self.fps
    }
    /// Where errors point: the source path, or `<clip NAME>`.
    pub fn origin(&self) -> PathBuf {
        self.source
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("<clip {}>", self.name)))
    }

    /// Checks fps > 0, at least one frame, equal lengths, and finite values; errors name the
    /// file and field.
    pub fn validate(&self) -> Result<()> {
        let path = self.origin();
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(RetargetError::BadFps {
                path,
                field: "fps".into(),
                value: self.fps,
            });
        }
        if self.rotations.is_empty() {
            return Err(RetargetError::NoFrames {
                path,
                field: "rotations".into(),
            });
        }
        if self.root_translation.len() != self.rotations.len() {
            return Err(RetargetError::Invalid {
                path,
                field: "root_translation".into(),
                msg: format!(
                    "{} frames, but rotations has {}",
                    self.root_translation.len(),
                    self.rotations.len()
                ),
            });
        }
        if let Some(f) = self
            .rotations
            .iter()
            .position(|r| !r.iter().all(|v| v.is_finite()))
        {
            return Err(RetargetError::NonFinite {
                path,
                field: "rotations".into(),
                frame: f,
            });
        }
        if let Some(f) = self.root_translation.iter().position(|v| !v.is_finite()) {
            return Err(RetargetError::NonFinite {
                path,
                field: "root_translation".into(),
                frame: f,
            });
        }
        if let Some(b) = &self.betas
            && b.iter().any(|x| !x.is_finite())
        {
            return Err(RetargetError::NonFinite {
                path,
                field: "betas".into(),
                frame: 0,
            });
        }
        Ok(())
    }

    /// Local rotations of frame `f` as quaternions.
    pub fn local_quats(&self, f: usize) -> [DQuat; NUM_JOINTS] {
        let mut q = [DQuat::IDENTITY; NUM_JOINTS];
        for (q, v) in q.iter_mut().zip(self.rotations[f].iter()) {
            *q = axis_angle_to_quat(*v);
        }
        q
    }

    /// Global joint positions of every frame on `skel`.
    pub fn joint_positions(&self, skel: &HumanSkeleton) -> Vec<[DVec3; NUM_JOINTS]> {
        self.rotations
            .iter()
            .zip(self.root_translation.iter())
            .map(|(r, t)| forward_kinematics(skel, r, *t).positions)
            .collect()
    }

    /// Rotates the clip about the world z axis through the first pelvis position so that it
    /// starts facing +x (AMASS clips have arbitrary headings).
    pub fn face_forward_x(&mut self) {
        let Some(first) = self.rotations.first() else {
            return;
        };
        let yaw = heading(axis_angle_to_quat(first[0]));
        let turn = DQuat::from_rotation_z(-yaw);
        let origin = self
            .root_translation
            .first()
            .copied()
            .unwrap_or(DVec3::ZERO);
        let origin = DVec3::new(origin.x, origin.y, 0.0);
        for (r, t) in self
            .rotations
            .iter_mut()
            .zip(self.root_translation.iter_mut())
        {
            r[0] = quat_to_axis_angle(turn * axis_angle_to_quat(r[0]));
            *t = origin + turn * (*t - origin);
        }
    }

    /// Flat `[frames, 52, 3]` f32 axis-angle (the layout tch FK takes).
    pub fn rotations_f32(&self) -> Vec<f32> {
        self.rotations
            .iter()
            .flat_map(|r| r.iter().flat_map(|v| [v.x as f32, v.y as f32, v.z as f32]))
            .collect()
    }
}
