//! Physics modifier terms: forces written into `Components::external` before the physics step.

use serde::Deserialize;

use gbc_core::math::{quat_from_glam, quat_to_glam, quat_to_rotvec};
use glam::{Quat, Vec2, Vec3};

use crate::components::LevelId;
use crate::reference::RefKey;
use crate::registry::Registry;
use crate::term::{BuildCtx, PhysicsModifierTerm, TermCtx};

pub fn register(r: &mut Registry<dyn PhysicsModifierTerm>) {
    r.register("toddler_assist", |p: ToddlerParams, b| {
        for (name, v) in [
            ("stiffness", p.stiffness),
            ("damping", p.damping),
            ("h_max", p.h_max),
            ("f_max", p.f_max),
            ("upright_stiffness", p.upright_stiffness),
            ("upright_damping", p.upright_damping),
            ("torque_max", p.torque_max),
            ("guide_stiffness", p.guide_stiffness),
            ("guide_damping", p.guide_damping),
            ("guide_f_max", p.guide_f_max),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(b.error(&format!("params.{name}"), format!("{v} must be >= 0")));
            }
        }
        // A bound of 0 would silently clamp a configured torque or guide to nothing.
        if (p.upright_stiffness > 0.0 || p.upright_damping > 0.0) && p.torque_max <= 0.0 {
            return Err(b.error(
                "params.torque_max",
                "must be > 0 when upright_stiffness or upright_damping is set",
            ));
        }
        if (p.guide_stiffness > 0.0 || p.guide_damping > 0.0) && p.guide_f_max <= 0.0 {
            return Err(b.error(
                "params.guide_f_max",
                "must be > 0 when guide_stiffness or guide_damping is set",
            ));
        }
        if !p.offset.is_finite() {
            return Err(b.error("params.offset", "must be finite"));
        }
        check_unassisted_fraction(b, p.unassisted_fraction)?;
        let link = match &p.link {
            Some(name) => {
                let l = b.select_links(std::slice::from_ref(name))?;
                if l.len() != 1 {
                    return Err(
                        b.error("params.link", format!("`{name}` matches {} links", l.len()))
                    );
                }
                l[0]
            }
            None => b.robot.torso_link.unwrap_or(0),
        };
        let level = match &p.level {
            Some(l) => Some(b.level(l)?),
            None => None,
        };
        Ok(Box::new(ToddlerAssist { p, link, level }))
    });
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ToddlerParams {
    /// `k` (N/m).
    stiffness: f32,
    /// `c` (N s/m).
    damping: f32,
    /// Threshold relative to the reference height (m), e.g. -0.1: assist below `h_ref - 0.1`.
    #[serde(default)]
    offset: f32,
    /// Largest height deficit the spring acts on (m).
    h_max: f32,
    /// Force bound (N).
    f_max: f32,
    /// Link the force acts on (default: the torso link, else the root link 0).
    #[serde(default)]
    link: Option<String>,
    /// Curriculum level scaling `k` and `h_max` (annealed by `fall_rate_anneal`) and the gains
    /// of the upright torque and the guide.
    #[serde(default)]
    level: Option<String>,
    /// `k_r` (N m/rad) of the upright torque; 0 (default) turns it off.
    #[serde(default)]
    upright_stiffness: f32,
    /// `c_r` (N m s/rad) of the upright torque.
    #[serde(default)]
    upright_damping: f32,
    /// Bound on the upright torque's norm (N m).
    #[serde(default)]
    torque_max: f32,
    /// `k_g` (N/m) of the horizontal guide toward the reference root; 0 (default) turns it off.
    #[serde(default)]
    guide_stiffness: f32,
    /// `c_g` (N s/m) of the guide, on the horizontal velocity error to the reference root.
    #[serde(default)]
    guide_damping: f32,
    /// Bound on the guide force's norm (N).
    #[serde(default)]
    guide_f_max: f32,
    /// Fraction of the envs that never get the assist (spread evenly over the env indices, see
    /// [`unassisted_env`]): they keep meeting unassisted physics while the level anneals.
    /// `fall_rate_anneal` must be given the same fraction so that their falls do not hold the
    /// level up. Default 0.
    #[serde(default)]
    unassisted_fraction: f32,
}

/// `params.unassisted_fraction` of `toddler_assist` and `fall_rate_anneal`: in `[0, 1)`.
pub(crate) fn check_unassisted_fraction(b: &BuildCtx, f: f32) -> gbc_core::Result<()> {
    if (0.0..1.0).contains(&f) {
        Ok(())
    } else {
        Err(b.error(
            "params.unassisted_fraction",
            format!("{f} must be in [0, 1)"),
        ))
    }
}

/// Whether env `e` is one of the `fraction` of envs left without the toddler assist: the envs
/// where `floor((e + 1) f) > floor(e f)`, i.e. every `1 / f`-th env (env 7, 15, ... for 1/8).
pub fn unassisted_env(e: usize, fraction: f32) -> bool {
    fraction > 0.0
        && ((e + 1) as f64 * fraction as f64).floor() > (e as f64 * fraction as f64).floor()
}

/// The toddler assist (paper IV): an upward force on the torso/root while it is below the
/// threshold `h_ref + offset`,
/// `F_z = clamp(-s k clamp(h - (h_ref + offset), -s h_max, 0) - c dh/dt, 0, f_max)`,
/// `s` the curriculum level (1 without one), `h_ref` the reference root height where the env
/// has a reference and the default root height otherwise, `h` and `dh/dt` the root's world z
/// and z velocity. The backend holds the force over the control step's substeps, so it is a
/// zero-order hold of this law at the control rate.
///
/// Optionally also an upright torque on the same link, always on:
/// `tau = s (k_r theta - c_r w_perp)`, bounded in norm by `torque_max`, where `theta` is the
/// rotation vector turning the root's up axis onto the reference root's (world z without a
/// reference) and `w_perp` the root's angular velocity without its spin about its own up axis.
/// Unlike the height spring it keeps the robot from tipping without carrying its weight, so
/// the feet keep the load that friction needs to push the body along.
///
/// And optionally a horizontal guide, a hand that leads the toddler along, on envs with a
/// reference: `F_xy = s (k_g (p_ref - p) + c_g (v_ref - v))`, bounded in norm by `guide_f_max`,
/// with `p_ref`, `v_ref` the reference root's position (re-integrated from the episode's reset
/// pose) and velocity in the env's world. Neither the spring nor the torque moves a robot that
/// stands while its reference walks; this does, and it fades with the level.
pub struct ToddlerAssist {
    p: ToddlerParams,
    link: usize,
    level: Option<LevelId>,
}
impl PhysicsModifierTerm for ToddlerAssist {
    fn apply(&mut self, ctx: &TermCtx, force: &mut [f32], torque: &mut [f32]) {
        let s = self
            .level
            .map_or(1.0, |l| ctx.env.curriculum.get(l))
            .max(0.0);
        let (k, h_max) = (s * self.p.stiffness, s * self.p.h_max);
        let l = ctx.comps.num_links;
        let r = &ctx.env.reference;
        for e in 0..ctx.num_envs() {
            if unassisted_env(e, self.p.unassisted_fraction) {
                continue;
            }
            let h = ctx.comps.root.pos_w[3 * e + 2];
            let vz = ctx.comps.root.lin_vel_w[3 * e + 2];
            let has_ref = r.mask.get(e).copied().unwrap_or(false) && !r.frames.is_empty();
            let h_ref = if has_ref {
                r.frames.row(RefKey::RootHeight, e)[0]
            } else {
                ctx.robot.default_root_height
            };
            if self.p.upright_stiffness > 0.0 || self.p.upright_damping > 0.0 {
                let up_ref = if has_ref {
                    let q = r.frames.row(RefKey::RootQuatW, e);
                    quat_to_glam([q[0], q[1], q[2], q[3]]) * Vec3::Z
                } else {
                    Vec3::Z
                };
                let t = upright_torque(
                    &ctx.comps.root.quat_w[4 * e..4 * e + 4],
                    &ctx.comps.root.ang_vel_w[3 * e..3 * e + 3],
                    up_ref,
                    s * self.p.upright_stiffness,
                    s * self.p.upright_damping,
                    self.p.torque_max,
                );
                if t.is_finite() {
                    let i = (e * l + self.link) * 3;
                    for (o, v) in torque[i..i + 3].iter_mut().zip(t.to_array()) {
                        *o += v;
                    }
                }
            }
            if (self.p.guide_stiffness > 0.0 || self.p.guide_damping > 0.0) && has_ref {
                let xy = |v: &[f32]| Vec2::from_slice(&v[..2]);
                let f = guide_force(
                    xy(r.frames.row(RefKey::RootPosW, e)) - xy(&ctx.comps.root.pos_w[3 * e..]),
                    xy(r.frames.row(RefKey::RootLinVelW, e))
                        - xy(&ctx.comps.root.lin_vel_w[3 * e..]),
                    s * self.p.guide_stiffness,
                    s * self.p.guide_damping,
                    self.p.guide_f_max,
                );
                if f.is_finite() {
                    force[(e * l + self.link) * 3] += f.x;
                    force[(e * l + self.link) * 3 + 1] += f.y;
                }
            }
            let below = h - (h_ref + self.p.offset);
            if below >= 0.0 || below.is_nan() {
                continue; // above the threshold (or NaN state): no assist
            }
            let f = (-k * below.clamp(-h_max, 0.0) - self.p.damping * vz).clamp(0.0, self.p.f_max);
            if f.is_finite() {
                force[(e * l + self.link) * 3 + 2] += f;
            }
        }
    }
}

/// `k theta - c w_perp`, bounded in norm by `max` (see [`ToddlerAssist`]); `quat` is the root's
/// `[w, x, y, z]`, `ang_vel` its world angular velocity, `up_ref` the target up axis.
fn upright_torque(quat: &[f32], ang_vel: &[f32], up_ref: Vec3, k: f32, c: f32, max: f32) -> Vec3 {
    let u = quat_to_glam([quat[0], quat[1], quat[2], quat[3]]) * Vec3::Z;
    // `from_rotation_arc` picks some horizontal axis when upside down.
    let theta = Vec3::from(quat_to_rotvec(quat_from_glam(Quat::from_rotation_arc(
        u, up_ref,
    ))));
    let w = Vec3::from_slice(ang_vel);
    let w_perp = w - w.dot(u) * u;
    (k * theta - c * w_perp).clamp_length_max(max)
}

/// `k dp + c dv`, bounded in norm by `max` (see [`ToddlerAssist`]).
fn guide_force(dp: Vec2, dv: Vec2, k: f32, c: f32, max: f32) -> Vec2 {
    (k * dp + c * dv).clamp_length_max(max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    /// The assist built from `params` with its level `assist` declared at 1.0.
    fn build_leveled(fx: &mut Fixture, params: &str) -> (Box<dyn PhysicsModifierTerm>, LevelId) {
        let mut reg = Registry::new("physics modifier");
        register(&mut reg);
        let lvl = fx.curriculum.declare("assist", 1.0);
        let t = reg
            .build("toddler_assist", &table(params), &mut fx.build())
            .unwrap();
        fx.env.curriculum = fx.curriculum.clone();
        (t, lvl)
    }

    #[test]
    fn toddler_force_known_answers() {
        let mut fx = Fixture::new(6, 2, 3);
        let p = "stiffness = 1000.0\ndamping = 50.0\noffset = -0.1\nh_max = 0.2\nf_max = 300.0\nlevel = \"assist\"";
        let (mut t, lvl) = build_leveled(&mut fx, p);
        // default_root_height 1.0: threshold 0.9. (h, dh/dt) per env.
        let hv = [
            (1.0, -1.0),
            (0.85, 0.0),
            (0.5, -1.0),
            (0.5, -3.0),
            (0.85, 2.0),
            (0.85, 0.0),
        ];
        for (e, (h, v)) in hv.iter().enumerate() {
            fx.comps.root.pos_w[3 * e + 2] = *h;
            fx.comps.root.lin_vel_w[3 * e + 2] = *v;
        }
        // Env 5 has a reference with height 0.7: threshold 0.6, so no assist at 0.85.
        fx.env.reference.mask[5] = true;
        let mut ef = fx.env.reference.frames.clone();
        ef.row_mut(RefKey::RootHeight, 5)[0] = 0.7;
        fx.env.reference.frames = ef;
        let mut force = vec![0.0; 6 * 3 * 3];
        let mut torque = vec![0.0; 6 * 3 * 3];
        t.apply(&fx.ctx(), &mut force, &mut torque);
        let fz: Vec<f32> = (0..6).map(|e| force[e * 9 + 2]).collect(); // torso = link 0
        let want = [0.0, 50.0, 250.0, 300.0, 0.0, 0.0];
        for e in 0..6 {
            assert!((fz[e] - want[e]).abs() < 1e-3, "env {e}: {fz:?}");
        }
        assert_eq!(force.iter().filter(|&&f| f != 0.0).count(), 3);
        // Level 0.5 halves k and h_max: env 2 gets 500 * 0.1 + 50 = 100.
        fx.env.curriculum.set(lvl, 0.5);
        force.fill(0.0);
        t.apply(&fx.ctx(), &mut force, &mut torque);
        assert!((force[2 * 9 + 2] - 100.0).abs() < 1e-3);
    }

    #[test]
    fn unassisted_envs_are_spread_evenly_and_get_nothing() {
        let picked: Vec<usize> = (0..32).filter(|&e| unassisted_env(e, 0.125)).collect();
        assert_eq!(picked, [7, 15, 23, 31]);
        assert_eq!((0..128).filter(|&e| unassisted_env(e, 0.1)).count(), 12);
        assert!(!(0..128).any(|e| unassisted_env(e, 0.0)));
        // Every env sags 0.35 m below the threshold; env 1 of 2 (fraction 0.5) gets no force.
        let mut fx = Fixture::new(2, 2, 3);
        let p = "stiffness = 1000.0\ndamping = 0.0\nh_max = 0.2\nf_max = 300.0\nlevel = \"assist\"\n\
                 upright_stiffness = 100.0\ntorque_max = 1000.0\nunassisted_fraction = 0.5";
        let (mut t, _) = build_leveled(&mut fx, p);
        let a = 0.2f32;
        for e in 0..2 {
            fx.comps.root.pos_w[3 * e + 2] = 0.5;
            fx.comps.root.quat_w[4 * e..4 * e + 4].copy_from_slice(&[
                (a / 2.0).cos(),
                (a / 2.0).sin(),
                0.0,
                0.0,
            ]);
        }
        let mut force = vec![0.0; 2 * 3 * 3];
        let mut torque = vec![0.0; 2 * 3 * 3];
        t.apply(&fx.ctx(), &mut force, &mut torque);
        assert!(
            force[2] > 100.0 && torque[0] < -10.0,
            "{force:?} {torque:?}"
        );
        assert!(force[9..].iter().chain(&torque[9..]).all(|&f| f == 0.0));
    }

    #[test]
    fn upright_torque_turns_the_root_back_and_ignores_spin() {
        let a = 0.2f32;
        // Root rolled by +a about world x: the torque is -k a about x.
        let q = [(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0];
        let t = upright_torque(&q, &[0.0; 3], Vec3::Z, 100.0, 10.0, 1e3);
        assert!(
            (t[0] + 20.0).abs() < 1e-4 && t[1].abs() < 1e-5 && t[2].abs() < 1e-5,
            "{t:?}"
        );
        // Upright, spinning about its own up axis: nothing; rolling at 1 rad/s: -c about x.
        let id = [1.0, 0.0, 0.0, 0.0];
        let t = upright_torque(&id, &[0.0, 0.0, 3.0], Vec3::Z, 100.0, 10.0, 1e3);
        assert_eq!(t, Vec3::ZERO);
        let t = upright_torque(&id, &[1.0, 0.0, 3.0], Vec3::Z, 100.0, 10.0, 1e3);
        assert!((t[0] + 10.0).abs() < 1e-5 && t[2].abs() < 1e-5, "{t:?}");
        // The target is the reference's up axis: rolled like the reference, no torque.
        let up = quat_to_glam(q) * Vec3::Z;
        let t = upright_torque(&q, &[0.0; 3], up, 100.0, 10.0, 1e3);
        assert!(t.length() < 1e-4, "{t:?}");
        // Bounded in norm, direction kept.
        let t = upright_torque(&q, &[0.0; 3], Vec3::Z, 100.0, 10.0, 5.0);
        assert!((t[0] + 5.0).abs() < 1e-5, "{t:?}");
        // Upside down: still a finite torque that turns it.
        let t = upright_torque(&[0.0, 1.0, 0.0, 0.0], &[0.0; 3], Vec3::Z, 100.0, 0.0, 1e3);
        assert!(t.is_finite() && t.length() > 300.0, "{t:?}");
    }

    #[test]
    fn guide_force_leads_toward_the_reference_root_bounded() {
        let f = guide_force(Vec2::new(0.1, 0.0), Vec2::new(0.0, 0.5), 1000.0, 100.0, 1e3);
        assert_eq!(f, Vec2::new(100.0, 50.0));
        let f = guide_force(Vec2::new(3.0, 4.0), Vec2::ZERO, 1000.0, 100.0, 50.0);
        assert!(
            (f[0] - 30.0).abs() < 1e-4 && (f[1] - 40.0).abs() < 1e-4,
            "{f:?}"
        );
        assert_eq!(
            guide_force(Vec2::ZERO, Vec2::ZERO, 1.0, 1.0, 0.0),
            Vec2::ZERO
        );
    }

    #[test]
    fn upright_torque_goes_to_the_assist_link_scaled_by_the_level() {
        let mut fx = Fixture::new(2, 2, 3);
        let p = "stiffness = 0.0\ndamping = 0.0\nh_max = 0.2\nf_max = 300.0\nlevel = \"assist\"\n\
                 upright_stiffness = 100.0\nupright_damping = 0.0\ntorque_max = 1000.0";
        let (mut t, lvl) = build_leveled(&mut fx, p);
        let a = 0.2f32;
        fx.comps.root.quat_w[4..8].copy_from_slice(&[(a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0]);
        fx.comps.root.pos_w[2] = 1.0;
        fx.comps.root.pos_w[5] = 1.0;
        let mut force = vec![0.0; 2 * 3 * 3];
        let mut torque = vec![0.0; 2 * 3 * 3];
        fx.env.curriculum.set(lvl, 0.5);
        t.apply(&fx.ctx(), &mut force, &mut torque);
        assert!(force.iter().all(|&f| f == 0.0));
        // Env 1 pitched by +a about y: -0.5 * 100 * a about y, on link 0 (the torso default).
        assert!((torque[9 + 1] + 10.0).abs() < 1e-4, "{torque:?}");
        assert_eq!(
            torque.iter().filter(|&&v| v.abs() > 1e-6).count(),
            1,
            "{torque:?}"
        );
    }

    #[test]
    fn bad_assist_params_are_refused_by_name() {
        let mut fx = Fixture::new(1, 2, 3);
        let mut reg = Registry::new("physics modifier");
        register(&mut reg);
        let base = "stiffness = 0.0\ndamping = 0.0\nh_max = 0.2\nf_max = 300.0\n";
        for (extra, field) in [
            ("upright_stiffness = 100.0", "params.torque_max"),
            ("guide_damping = 100.0", "params.guide_f_max"),
            (
                "guide_stiffness = -1.0\nguide_f_max = 1.0",
                "params.guide_stiffness",
            ),
            ("unassisted_fraction = -0.1", "params.unassisted_fraction"),
        ] {
            let err = reg
                .build(
                    "toddler_assist",
                    &table(&format!("{base}{extra}")),
                    &mut fx.build(),
                )
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(err.contains(field), "{extra}: {err}");
        }
    }

    #[test]
    fn guide_acts_only_on_envs_with_a_reference() {
        let mut fx = Fixture::new(2, 2, 3);
        let p = "stiffness = 0.0\ndamping = 0.0\nh_max = 0.2\nf_max = 300.0\nlevel = \"assist\"\n\
                 guide_stiffness = 1000.0\nguide_damping = 100.0\nguide_f_max = 500.0";
        let (mut t, lvl) = build_leveled(&mut fx, p);
        fx.env.curriculum.set(lvl, 0.5);
        let mut ef = fx.env.reference.frames.clone();
        for e in 0..2 {
            fx.comps.root.pos_w[3 * e + 2] = 1.0;
            ef.row_mut(RefKey::RootHeight, e)[0] = 1.0;
            ef.row_mut(RefKey::RootPosW, e)[..2].copy_from_slice(&[0.2, 0.0]);
            ef.row_mut(RefKey::RootLinVelW, e)[..2].copy_from_slice(&[0.0, 1.0]);
        }
        fx.env.reference.frames = ef;
        fx.env.reference.mask[1] = true;
        let mut force = vec![0.0; 2 * 3 * 3];
        let mut torque = vec![0.0; 2 * 3 * 3];
        t.apply(&fx.ctx(), &mut force, &mut torque);
        // Env 1: 0.5 * (1000 * 0.2, 100 * 1.0) on link 0; env 0 has no reference.
        assert_eq!(&force[9..12], &[100.0, 50.0, 0.0]);
        assert!(
            force[..9].iter().chain(&torque).all(|&f| f == 0.0),
            "{force:?}"
        );
    }
}
