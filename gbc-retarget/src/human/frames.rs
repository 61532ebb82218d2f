//! Coordinate frames.
//!
//! - **SMPL body frame** (rest pose, [`crate::human::skeleton`]): y up, x to the body's left,
//!   z forward.
//! - **Clip world frame** (every [`crate::motion::MotionClip`]): z up, x forward (the direction
//!   the person faces at the start of generated/BVH clips), y to the left; right-handed, metres.
//!   AMASS uses the same z-up world (its `root_orient` already contains the y-up → z-up turn) but
//!   its heading is arbitrary per clip; [`crate::motion::MotionClip::face_forward_x`] rotates a
//!   clip about z so that it starts facing +x.
//!
//! A joint's global rotation maps SMPL-body-frame vectors to the world, so a person standing in
//! the rest pose and facing +x has root rotation [`SMPL_TO_WORLD`].

use glam::{DQuat, DVec3};

/// Rest pose facing +x in the z-up clip world: body x (left) → world y, body y (up) → world z,
/// body z (forward) → world x. A 120° turn about (1,1,1)/√3.
pub const SMPL_TO_WORLD: DQuat = DQuat::from_xyzw(0.5, 0.5, 0.5, 0.5);

/// SMPL's y-up model frame to AMASS's z-up world: +90° about x (y → z, z → −y). AMASS's
/// `root_orient` already includes it; exposed for converting SMPL-frame data yourself.
pub fn smpl_y_up_to_z_up() -> DQuat {
    DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2)
}

/// The world "up" axis.
pub const UP: DVec3 = DVec3::Z;

/// Heading (yaw about world z, rad) of a root rotation: the angle of the body's forward axis
/// projected onto the ground plane, measured from +x.
pub fn heading(root: DQuat) -> f64 {
    let f = root * DVec3::Z;
    f.y.atan2(f.x)
}

/// Rotation-vector (axis·angle, angle in [0, π]) of a quaternion.
pub fn quat_to_axis_angle(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let s = (q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
    if s < 1e-12 {
        // First order: angle ≈ 2 s, axis = v / s  =>  axis·angle ≈ 2 v.
        return DVec3::new(q.x, q.y, q.z) * 2.0;
    }
    let angle = 2.0 * s.atan2(q.w);
    DVec3::new(q.x, q.y, q.z) * (angle / s)
}

/// Quaternion of a rotation vector (identity at zero).
pub fn axis_angle_to_quat(v: DVec3) -> DQuat {
    DQuat::from_scaled_axis(v)
}

/// The shortest-arc rotation taking direction `from` to direction `to` (both non-zero).
pub fn shortest_arc(from: DVec3, to: DVec3) -> DQuat {
    let (a, b) = (from.normalize_or_zero(), to.normalize_or_zero());
    if a == DVec3::ZERO || b == DVec3::ZERO {
        return DQuat::IDENTITY;
    }
    DQuat::from_rotation_arc(a, b)
}

/// Rotation mapping the rest frame spanned by (`p_rest`, `q_rest`) onto the one spanned by
/// (`p`, `q`): `p_rest` goes exactly to `p`, and `q_rest` goes as close to `q` as it can.
pub fn frame_from_two(p_rest: DVec3, q_rest: DVec3, p: DVec3, q: DVec3) -> DQuat {
    let basis = |a: DVec3, b: DVec3| {
        let x = a.normalize();
        let y = (b - x * b.dot(x)).normalize();
        glam::DMat3::from_cols(x, y, x.cross(y))
    };
    let r = basis(p, q) * basis(p_rest, q_rest).transpose();
    DQuat::from_mat3(&r).normalize()
}
