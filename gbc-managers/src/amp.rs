//! The state features of Adversarial Motion Priors (AMP, Peng et al. 2021) as GBC uses them:
//! a discriminator sees transitions `(s_t, s_t+1)` of these features, from the policy's
//! rollouts and from the reference clips, so both sides are computed here from one definition.
//!
//! Features (body frame, scaled like the policy observations): `q - q0` (D), `0.05 qd` (D),
//! root linear velocity (3), `0.25` root angular velocity (3), projected gravity (3), root
//! height (1).

use gbc_core::components::Components;

use crate::components::RobotInfo;
use crate::reference::{RefDataBuffer, RefKey, RefKeySet};

/// Keys the reference buffer must hold for [`reference_pairs`].
pub fn keys() -> RefKeySet {
    let mut s = RefKeySet::default();
    for k in [
        RefKey::DofPos,
        RefKey::DofVel,
        RefKey::RootLinVelB,
        RefKey::RootAngVelB,
        RefKey::ProjectedGravityB,
        RefKey::RootHeight,
    ] {
        s.insert(k);
    }
    s
}

/// Width of one state for `d` DoFs.
pub fn dim(d: usize) -> usize {
    2 * d + 10
}

#[allow(clippy::too_many_arguments)]
fn write(
    out: &mut [f32],
    q: &[f32],
    qd: &[f32],
    v: &[f32],
    w: &[f32],
    g: &[f32],
    h: f32,
    q0: &[f32],
) {
    let d = q.len();
    for i in 0..d {
        out[i] = q[i] - q0[i];
        out[d + i] = 0.05 * qd[i];
    }
    out[2 * d..2 * d + 3].copy_from_slice(v);
    for k in 0..3 {
        out[2 * d + 3 + k] = 0.25 * w[k];
    }
    out[2 * d + 6..2 * d + 9].copy_from_slice(g);
    out[2 * d + 9] = h;
}

/// `[N, dim]` features of the simulated robots now.
pub fn agent_states(comps: &Components, robot: &RobotInfo, out: &mut [f32]) {
    let d = robot.num_dofs();
    let w = dim(d);
    for (e, o) in out.chunks_exact_mut(w).enumerate() {
        let r3 = |v: &[f32]| -> [f32; 3] { [v[3 * e], v[3 * e + 1], v[3 * e + 2]] };
        write(
            o,
            &comps.joints.pos[e * d..(e + 1) * d],
            &comps.joints.vel[e * d..(e + 1) * d],
            &r3(&comps.root.lin_vel_b),
            &r3(&comps.root.ang_vel_b),
            &r3(&comps.root.projected_gravity_b),
            comps.root.pos_w[3 * e + 2],
            &robot.q0,
        );
    }
}

/// `n` reference transitions `[n, 2 dim]` (`s_t` then `s_t+dt`), each from a clip drawn with
/// probability proportional to its duration and a uniform start time, `uniform()` drawing in
/// `[0, 1)`.
pub fn reference_pairs(
    buf: &RefDataBuffer,
    robot: &RobotInfo,
    dt: f32,
    n: usize,
    uniform: &mut dyn FnMut() -> f32,
    out: &mut Vec<f32>,
) {
    let d = robot.num_dofs();
    let w = dim(d);
    out.clear();
    out.resize(n * 2 * w, 0.0);
    let clips = buf.clips();
    let total: f32 = clips.iter().map(|c| c.duration_s().max(0.0)).sum();
    if clips.is_empty() || total <= 0.0 {
        return;
    }
    let (mut q, mut qd) = (vec![0.0; d], vec![0.0; d]);
    let (mut v, mut av, mut g, mut h) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 1]);
    for i in 0..n {
        let mut x = uniform() * total;
        let mut c = clips.len() - 1;
        for (k, clip) in clips.iter().enumerate() {
            let dur = clip.duration_s().max(0.0);
            if x < dur {
                c = k;
                break;
            }
            x -= dur;
        }
        let dur = clips[c].duration_s();
        let t0 = uniform() * (dur - dt).max(0.0);
        for (j, t) in [t0, (t0 + dt).min(dur)].into_iter().enumerate() {
            let loc = buf.locate(c, t);
            buf.sample(RefKey::DofPos, loc, &mut q);
            buf.sample(RefKey::DofVel, loc, &mut qd);
            buf.sample(RefKey::RootLinVelB, loc, &mut v);
            buf.sample(RefKey::RootAngVelB, loc, &mut av);
            buf.sample(RefKey::ProjectedGravityB, loc, &mut g);
            buf.sample(RefKey::RootHeight, loc, &mut h);
            let o = &mut out[i * 2 * w + j * w..i * 2 * w + (j + 1) * w];
            write(o, &q, &qd, &v, &av, &g, h[0], &robot.q0);
        }
    }
}
