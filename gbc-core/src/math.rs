//! Small quaternion / rotation helpers shared by all crates.
//!
//! Quaternions as plain arrays are **w-first**: `[w, x, y, z]` (the layout of the MuJoCo
//! fixtures and of Isaac Lab). They are for hot loops over flat `f32` buffers, where a glam
//! `Quat` (x, y, z, w in memory) would need a shuffle per element; code that works on single
//! values can use glam and convert with [`quat_to_glam`] / [`quat_from_glam`].
//!
//! Every function here is pure and allocation-free. The f64 versions of the helpers that the
//! data-processing code needs (`*_f64`) work on glam's `DQuat`.

use glam::{DQuat, DVec3, Quat};

/// The identity rotation, `[w, x, y, z]`.
pub const QUAT_IDENTITY: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

/// Rotation of `angle` (rad) about the unit `axis`, `[w, x, y, z]`.
#[inline]
pub fn quat_from_axis_angle(axis: [f32; 3], angle: f32) -> [f32; 4] {
    let (s, c) = (0.5 * angle).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// Hamilton product `a * b` (apply `b` first, then `a`).
#[inline]
pub fn quat_mul(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// The inverse of a unit quaternion.
#[inline]
pub fn quat_conj(q: [f32; 4]) -> [f32; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// `q` scaled to unit norm; the identity for a zero or non-finite input (never NaN).
#[inline]
pub fn quat_normalize(q: [f32; 4]) -> [f32; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n > 0.0 && n.is_finite() {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    } else {
        QUAT_IDENTITY
    }
}

/// Rotates `v` by the unit quaternion `q` (`q v q*`), without building a matrix.
#[inline]
pub fn quat_rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    // v' = v + w t + u x t with t = 2 (u x v), u the vector part.
    let [w, x, y, z] = q;
    let tx = 2.0 * (y * v[2] - z * v[1]);
    let ty = 2.0 * (z * v[0] - x * v[2]);
    let tz = 2.0 * (x * v[1] - y * v[0]);
    [
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    ]
}

/// Rotation vector (axis * angle, angle in `[0, pi]`) of a unit quaternion; sign-invariant
/// (`q` and `-q` give the same vector).
pub fn quat_to_rotvec(q: [f32; 4]) -> [f32; 3] {
    let q = if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    };
    let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    // angle = 2 atan2(|v|, w) is accurate near 0 and pi, unlike 2 acos(w).
    let angle = 2.0 * s.atan2(q[0]);
    // angle / s -> 2 as s -> 0 (small-angle limit), avoiding 0/0.
    let k = if s > 1e-7 { angle / s } else { 2.0 };
    [q[1] * k, q[2] * k, q[3] * k]
}

/// Unit quaternion of a rotation vector (inverse of [`quat_to_rotvec`]).
pub fn quat_from_rotvec(r: [f32; 3]) -> [f32; 4] {
    let angle = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if angle < 1e-8 {
        // First-order expansion keeps the map smooth at 0.
        return quat_normalize([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]]);
    }
    quat_from_axis_angle([r[0] / angle, r[1] / angle, r[2] / angle], angle)
}

/// Angle (rad, in `[0, pi]`) of the rotation between two unit quaternions, sign-invariant.
pub fn quat_angle_between(a: [f32; 4], b: [f32; 4]) -> f32 {
    let d = quat_mul(quat_conj(a), b);
    let v = (d[1] * d[1] + d[2] * d[2] + d[3] * d[3]).sqrt();
    2.0 * v.atan2(d[0].abs())
}

/// Largest absolute component difference of two quaternions, taken up to sign (`q ~ -q`).
pub fn quat_component_diff(a: [f32; 4], b: [f32; 4]) -> f32 {
    let plus = (0..4).map(|i| (a[i] - b[i]).abs()).fold(0.0f32, f32::max);
    let minus = (0..4).map(|i| (a[i] + b[i]).abs()).fold(0.0f32, f32::max);
    plus.min(minus)
}

/// `[w, x, y, z]` -> glam (which stores x, y, z, w).
#[inline]
pub fn quat_to_glam(q: [f32; 4]) -> Quat {
    Quat::from_xyzw(q[1], q[2], q[3], q[0])
}

/// glam -> `[w, x, y, z]`.
#[inline]
pub fn quat_from_glam(q: Quat) -> [f32; 4] {
    [q.w, q.x, q.y, q.z]
}

/// `[w, x, y, z]` of an f64 glam quaternion.
#[inline]
pub fn dquat_to_wxyz(q: DQuat) -> [f64; 4] {
    [q.w, q.x, q.y, q.z]
}

/// f64 glam quaternion from `[w, x, y, z]`.
#[inline]
pub fn dquat_from_wxyz(q: [f64; 4]) -> DQuat {
    DQuat::from_xyzw(q[1], q[2], q[3], q[0])
}

/// Rotation vector of an f64 unit quaternion (sign-invariant, angle in `[0, pi]`).
pub fn quat_to_rotvec_f64(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    let angle = 2.0 * s.atan2(q.w);
    let k = if s > 1e-15 { angle / s } else { 2.0 };
    v * k
}

/// Angle (rad, in `[0, pi]`) between two f64 unit quaternions, sign-invariant.
pub fn quat_angle_between_f64(a: DQuat, b: DQuat) -> f64 {
    let d = a.conjugate() * b;
    let v = DVec3::new(d.x, d.y, d.z).length();
    2.0 * v.atan2(d.w.abs())
}

/// Largest absolute component difference of two f64 quaternions, up to sign.
pub fn quat_component_diff_f64(a: DQuat, b: DQuat) -> f64 {
    let (a, b) = (a.to_array(), b.to_array());
    let plus = (0..4).map(|i| (a[i] - b[i]).abs()).fold(0.0f64, f64::max);
    let minus = (0..4).map(|i| (a[i] + b[i]).abs()).fold(0.0f64, f64::max);
    plus.min(minus)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    fn close3(a: [f32; 3], b: [f32; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-6)
    }

    #[test]
    fn rotate_matches_glam_and_known_values() {
        // 90 deg about z maps x to y.
        let q = quat_from_axis_angle([0.0, 0.0, 1.0], FRAC_PI_2);
        assert!(close3(quat_rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        let a = quat_normalize([0.3, -0.2, 0.9, 0.1]);
        let b = quat_normalize([-0.5, 0.4, 0.1, 0.7]);
        let v = [0.3, -1.2, 2.0];
        let g = quat_to_glam(a) * glam::Vec3::from_array(v);
        assert!(close3(quat_rotate(a, v), g.to_array()));
        let ab = quat_from_glam(quat_to_glam(a) * quat_to_glam(b));
        assert!(quat_component_diff(quat_mul(a, b), ab) < 1e-6);
    }

    #[test]
    fn rotvec_roundtrip_and_angles() {
        let r = [0.4, -1.1, 0.7];
        let q = quat_from_rotvec(r);
        assert!(close3(quat_to_rotvec(q), r));
        assert!(close3(quat_to_rotvec([-q[0], -q[1], -q[2], -q[3]]), r));
        let norm = (0.16f32 + 1.21 + 0.49).sqrt();
        assert!((quat_angle_between(QUAT_IDENTITY, q) - norm).abs() < 1e-6);
        assert!(close3(quat_to_rotvec(QUAT_IDENTITY), [0.0; 3]));
        assert_eq!(quat_normalize([0.0; 4]), QUAT_IDENTITY);
        let qd = DQuat::from_axis_angle(DVec3::new(0.0, 1.0, 0.0), 3.0);
        let rv = quat_to_rotvec_f64(qd);
        assert!((rv - DVec3::new(0.0, 3.0, 0.0)).length() < 1e-12);
        assert!((quat_angle_between_f64(DQuat::IDENTITY, qd) - 3.0).abs() < 1e-12);
    }
}
