//! Resampling a trajectory to a target frame rate: SLERP for rotations, linear interpolation for
//! joint angles and positions. Output frame `k` is at time `k / fps_out`; the last output frame
//! is the last one not past the end of the input.

use gbc_core::math::quat_normalize;

/// Number of frames of an `n`-frame clip at `fps_in` resampled to `fps_out`.
pub fn resampled_len(n: usize, fps_in: f64, fps_out: f64) -> usize {
    if n == 0 {
        return 0;
    }
    let duration = (n - 1) as f64 / fps_in;
    // The small slack keeps an exact multiple (e.g. 3 s at 30 -> 50 fps) from losing its last
    // frame to rounding.
    (duration * fps_out + 1e-9).floor() as usize + 1
}

/// Source position (fractional input frame) of each output frame.
fn sample_points(n: usize, fps_in: f64, fps_out: f64) -> Vec<(usize, f32)> {
    (0..resampled_len(n, fps_in, fps_out))
        .map(|k| {
            let u = (k as f64 * fps_in / fps_out).min((n - 1) as f64);
            let i = (u.floor() as usize).min(n.saturating_sub(2));
            (i, (u - i as f64) as f32)
        })
        .collect()
}

/// Linear resampling of `n x width` frame-major data.
pub fn resample_linear(x: &[f32], width: usize, fps_in: f64, fps_out: f64) -> Vec<f32> {
    let n = x.len().checked_div(width).unwrap_or(0);
    if n < 2 {
        return x.to_vec();
    }
    let mut out = Vec::with_capacity(resampled_len(n, fps_in, fps_out) * width);
    for (i, s) in sample_points(n, fps_in, fps_out) {
        let (a, b) = (
            &x[i * width..(i + 1) * width],
            &x[(i + 1) * width..(i + 2) * width],
        );
        out.extend(a.iter().zip(b).map(|(a, b)| a + s * (b - a)));
    }
    out
}

/// Spherical linear interpolation between unit quaternions `[w, x, y, z]` along the shorter arc.
pub fn slerp(a: [f32; 4], b: [f32; 4], s: f32) -> [f32; 4] {
    let mut d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let b = if d < 0.0 {
        d = -d;
        [-b[0], -b[1], -b[2], -b[3]]
    } else {
        b
    };
    // Nearly parallel: the sine weights are 0/0; normalized lerp is exact to first order.
    if d > 0.9995 {
        return quat_normalize(std::array::from_fn(|i| a[i] + s * (b[i] - a[i])));
    }
    let th = d.min(1.0).acos();
    let (wa, wb) = (((1.0 - s) * th).sin() / th.sin(), (s * th).sin() / th.sin());
    quat_normalize(std::array::from_fn(|i| wa * a[i] + wb * b[i]))
}

/// SLERP resampling of a quaternion sequence.
pub fn resample_quat(q: &[[f32; 4]], fps_in: f64, fps_out: f64) -> Vec<[f32; 4]> {
    if q.len() < 2 {
        return q.to_vec();
    }
    sample_points(q.len(), fps_in, fps_out)
        .into_iter()
        .map(|(i, s)| slerp(q[i], q[i + 1], s))
        .collect()
}
