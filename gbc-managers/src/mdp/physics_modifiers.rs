//! Physics modifier terms: forces written into `Components::external` before the physics step.

use serde::Deserialize;

use crate::components::LevelId;
use crate::reference::RefKey;
use crate::registry::Registry;
use crate::term::{PhysicsModifierTerm, TermCtx};

pub fn register(r: &mut Registry<dyn PhysicsModifierTerm>) {
    r.register("toddler_assist", |p: ToddlerParams, b| {
        for (name, v) in [
            ("stiffness", p.stiffness),
            ("damping", p.damping),
            ("h_max", p.h_max),
            ("f_max", p.f_max),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(b.error(&format!("params.{name}"), format!("{v} must be >= 0")));
            }
        }
        if !p.offset.is_finite() {
            return Err(b.error("params.offset", "must be finite"));
        }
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
    /// Curriculum level scaling `k` and `h_max` (annealed by `fall_rate_anneal`).
    #[serde(default)]
    level: Option<String>,
}

/// The toddler assist (paper IV): an upward force on the torso/root while it is below the
/// threshold `h_ref + offset`,
/// `F_z = clamp(-s k clamp(h - (h_ref + offset), -s h_max, 0) - c dh/dt, 0, f_max)`,
/// `s` the curriculum level (1 without one), `h_ref` the reference root height where the env
/// has a reference and the default root height otherwise, `h` and `dh/dt` the root's world z
/// and z velocity. The backend holds the force over the control step's substeps, so it is a
/// zero-order hold of this law at the control rate.
pub struct ToddlerAssist {
    p: ToddlerParams,
    link: usize,
    level: Option<LevelId>,
}
impl PhysicsModifierTerm for ToddlerAssist {
    fn apply(&mut self, ctx: &TermCtx, force: &mut [f32], _torque: &mut [f32]) {
        let s = self
            .level
            .map_or(1.0, |l| ctx.env.curriculum.get(l))
            .max(0.0);
        let (k, h_max) = (s * self.p.stiffness, s * self.p.h_max);
        let l = ctx.comps.num_links;
        let r = &ctx.env.reference;
        for e in 0..ctx.num_envs() {
            let h = ctx.comps.root.pos_w[3 * e + 2];
            let vz = ctx.comps.root.lin_vel_w[3 * e + 2];
            let h_ref = if r.mask.get(e).copied().unwrap_or(false) && !r.frames.is_empty() {
                r.frames.row(RefKey::RootHeight, e)[0]
            } else {
                ctx.robot.default_root_height
            };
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    #[test]
    fn toddler_force_known_answers() {
        let mut fx = Fixture::new(6, 2, 3);
        let mut reg = Registry::new("physics modifier");
        register(&mut reg);
        let lvl = fx.curriculum.declare("assist", 1.0);
        let p = "stiffness = 1000.0\ndamping = 50.0\noffset = -0.1\nh_max = 0.2\nf_max = 300.0\nlevel = \"assist\"";
        let mut t = reg
            .build("toddler_assist", &table(p), &mut fx.build())
            .unwrap();
        fx.env.curriculum = fx.curriculum.clone();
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
}
