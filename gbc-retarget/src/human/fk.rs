//! Human forward kinematics on the CPU: local rotations + root translation -> global joint
//! rotations and positions on the SMPL+H tree. f64 reference path, batched over frames, with
//! an f32 entry point on flat arrays (the layout of AMASS `poses`).

use glam::{DQuat, DVec3};

use super::frames::axis_angle_to_quat;
use super::skeleton::{HumanSkeleton, NUM_JOINTS, parent};

/// Global rotation and position of every joint for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub rotations: [DQuat; NUM_JOINTS],
    pub positions: [DVec3; NUM_JOINTS],
}

/// FK of one frame from local quaternions. `local[0]` is the root's global rotation and
/// `root` the pelvis position.
pub fn forward_kinematics_quat(
    skel: &HumanSkeleton,
    local: &[DQuat; NUM_JOINTS],
    root: DVec3,
) -> Pose {
    let mut rotations = [DQuat::IDENTITY; NUM_JOINTS];
    let mut positions = [DVec3::ZERO; NUM_JOINTS];
    rotations[0] = local[0];
    positions[0] = root;
    // SMPL order is topological (every parent precedes its children).
    for j in 1..NUM_JOINTS {
        if let Some(p) = parent(j) {
            positions[j] = positions[p] + rotations[p] * skel.offsets[j];
            rotations[j] = rotations[p] * local[j];
        }
    }
    Pose {
        rotations,
        positions,
    }
}

/// FK of one frame from axis-angle local rotations (AMASS convention).
pub fn forward_kinematics(
    skel: &HumanSkeleton,
    axis_angle: &[DVec3; NUM_JOINTS],
    root: DVec3,
) -> Pose {
    let mut q = [DQuat::IDENTITY; NUM_JOINTS];
    for (q, v) in q.iter_mut().zip(axis_angle.iter()) {
        *q = axis_angle_to_quat(*v);
    }
    forward_kinematics_quat(skel, &q, root)
}

/// Batched FK over frames: global joint positions per frame.
pub fn forward_kinematics_batch(
    skel: &HumanSkeleton,
    axis_angle: &[[DVec3; NUM_JOINTS]],
    root: &[DVec3],
) -> Vec<[DVec3; NUM_JOINTS]> {
    axis_angle
        .iter()
        .zip(root.iter())
        .map(|(aa, r)| forward_kinematics(skel, aa, *r).positions)
        .collect()
}

/// Batched FK in f32 on flat arrays: `axis_angle` is `[frames, 52, 3]` row-major, `root` is
/// `[frames, 3]`; returns `[frames, 52, 3]`. Computed in f64 internally (no drift over long
/// chains); `None` if the lengths disagree.
pub fn forward_kinematics_f32(
    skel: &HumanSkeleton,
    axis_angle: &[f32],
    root: &[f32],
) -> Option<Vec<f32>> {
    let frames = root.len() / 3;
    if !root.len().is_multiple_of(3) || axis_angle.len() != frames * NUM_JOINTS * 3 {
        return None;
    }
    let mut out = Vec::with_capacity(frames * NUM_JOINTS * 3);
    for f in 0..frames {
        let mut aa = [DVec3::ZERO; NUM_JOINTS];
        for (j, v) in aa.iter_mut().enumerate() {
            let k = (f * NUM_JOINTS + j) * 3;
            *v = DVec3::new(
                axis_angle[k] as f64,
                axis_angle[k + 1] as f64,
                axis_angle[k + 2] as f64,
            );
        }
        let r = DVec3::new(
            root[3 * f] as f64,
            root[3 * f + 1] as f64,
            root[3 * f + 2] as f64,
        );
        for p in forward_kinematics(skel, &aa, r).positions {
            out.extend_from_slice(&[p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    Some(out)
}
