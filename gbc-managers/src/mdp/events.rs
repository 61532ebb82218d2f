//! Event terms: domain randomization and pushes. The physical parameters
//! (`Components::params`) are read by the physics when a world is reset, so the `randomize_*`
//! terms belong to the `startup` or `reset` mode; pushes are `interval` events.

use serde::Deserialize;

use crate::registry::Registry;
use crate::rng::EnvRngs;
use crate::term::{BuildCtx, EventCtx, EventTerm};

pub fn register(r: &mut Registry<dyn EventTerm>) {
    r.register("push_by_setting_velocity", |p: PushParams, b| {
        let mut ranges = [[0.0f32; 2]; 6];
        for (slot, (name, range)) in ranges.iter_mut().zip([
            ("x", p.x),
            ("y", p.y),
            ("z", p.z),
            ("roll", p.roll),
            ("pitch", p.pitch),
            ("yaw", p.yaw),
        ]) {
            *slot = check_range(range.unwrap_or([0.0, 0.0]), b, name)?;
        }
        Ok(Box::new(PushBySettingVelocity {
            ranges,
            rngs: b.rngs(),
        }))
    });
    r.register("randomize_mass_scale", |p: LinkRangeParams, b| {
        let range = check_range(p.range, b, "range")?;
        Ok(Box::new(RandomizeMassScale {
            links: b.select_links(&p.links)?,
            range,
            rngs: b.rngs(),
        }))
    });
    r.register("add_payload", |p: RangeParams, b| {
        Ok(Box::new(AddPayload {
            range: check_range(p.range, b, "range")?,
            rngs: b.rngs(),
        }))
    });
    r.register("randomize_friction", |p: RangeParams, b| {
        Ok(Box::new(RandomizeFriction {
            range: check_range(p.range, b, "range")?,
            rngs: b.rngs(),
        }))
    });
    r.register("randomize_actuator_gains", |p: GainParams, b| {
        Ok(Box::new(RandomizeActuatorGains {
            dofs: b.select_dofs(&p.joints)?,
            kp: check_range(p.stiffness_range, b, "stiffness_range")?,
            kd: check_range(p.damping_range, b, "damping_range")?,
            rngs: b.rngs(),
        }))
    });
}

fn check_range(r: [f32; 2], b: &BuildCtx, name: &str) -> gbc_core::Result<[f32; 2]> {
    if r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] {
        Ok(r)
    } else {
        Err(b.error(
            &format!("params.{name}"),
            format!("[{}, {}] must be finite with min <= max", r[0], r[1]),
        ))
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PushParams {
    x: Option<[f32; 2]>,
    y: Option<[f32; 2]>,
    z: Option<[f32; 2]>,
    roll: Option<[f32; 2]>,
    pitch: Option<[f32; 2]>,
    yaw: Option<[f32; 2]>,
}

/// Adds a uniform random change to the root velocity (world frame linear `x, y, z` m/s and
/// angular `roll, pitch, yaw` rad/s), through [`crate::components::RootVelocityKick`].
pub struct PushBySettingVelocity {
    ranges: [[f32; 2]; 6],
    rngs: EnvRngs,
}
impl EventTerm for PushBySettingVelocity {
    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
    }
    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        r.get("rng", &mut self.rngs)
    }
    fn apply(&mut self, ctx: &mut EventCtx, env_ids: &[usize]) {
        let k = &mut ctx.env.kicks;
        for &e in env_ids {
            for (i, [lo, hi]) in self.ranges.iter().enumerate() {
                let v = self.rngs.uniform(e, *lo, *hi);
                if i < 3 {
                    k.lin_vel_w[3 * e + i] += v;
                } else {
                    k.ang_vel_w[3 * e + i - 3] += v;
                }
            }
            k.pending[e] = true;
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LinkRangeParams {
    #[serde(default)]
    links: Vec<String>,
    range: [f32; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeParams {
    range: [f32; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GainParams {
    #[serde(default)]
    joints: Vec<String>,
    stiffness_range: [f32; 2],
    damping_range: [f32; 2],
}

/// `mass_scale[link] ~ U(range)` for the selected links (1 = nominal mass and inertia).
pub struct RandomizeMassScale {
    links: Vec<usize>,
    range: [f32; 2],
    rngs: EnvRngs,
}
impl EventTerm for RandomizeMassScale {
    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
    }
    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        r.get("rng", &mut self.rngs)
    }
    fn apply(&mut self, ctx: &mut EventCtx, env_ids: &[usize]) {
        let l = ctx.comps.num_links;
        for &e in env_ids {
            for &k in &self.links {
                ctx.comps.params.mass_scale[e * l + k] =
                    self.rngs.uniform(e, self.range[0], self.range[1]);
            }
        }
    }
}

/// `payload ~ U(range)` kg at the torso link's CoM.
pub struct AddPayload {
    range: [f32; 2],
    rngs: EnvRngs,
}
impl EventTerm for AddPayload {
    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
    }
    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        r.get("rng", &mut self.rngs)
    }
    fn apply(&mut self, ctx: &mut EventCtx, env_ids: &[usize]) {
        for &e in env_ids {
            ctx.comps.params.payload[e] = self.rngs.uniform(e, self.range[0], self.range[1]);
        }
    }
}

/// `friction_scale ~ U(range)` on the robot's colliders.
pub struct RandomizeFriction {
    range: [f32; 2],
    rngs: EnvRngs,
}
impl EventTerm for RandomizeFriction {
    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
    }
    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        r.get("rng", &mut self.rngs)
    }
    fn apply(&mut self, ctx: &mut EventCtx, env_ids: &[usize]) {
        for &e in env_ids {
            ctx.comps.params.friction_scale[e] = self.rngs.uniform(e, self.range[0], self.range[1]);
        }
    }
}

/// `kp_scale[j] ~ U(stiffness_range)`, `kd_scale[j] ~ U(damping_range)` per selected DoF.
pub struct RandomizeActuatorGains {
    dofs: Vec<usize>,
    kp: [f32; 2],
    kd: [f32; 2],
    rngs: EnvRngs,
}
impl EventTerm for RandomizeActuatorGains {
    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
    }
    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        r.get("rng", &mut self.rngs)
    }
    fn apply(&mut self, ctx: &mut EventCtx, env_ids: &[usize]) {
        let d = ctx.comps.num_dofs;
        for &e in env_ids {
            for &j in &self.dofs {
                ctx.comps.params.kp_scale[e * d + j] = self.rngs.uniform(e, self.kp[0], self.kp[1]);
                ctx.comps.params.kd_scale[e * d + j] = self.rngs.uniform(e, self.kd[0], self.kd[1]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    fn apply(fx: &mut Fixture, name: &str, params: &str, ids: &[usize]) {
        let mut reg = Registry::new("event");
        register(&mut reg);
        let mut term = reg.build(name, &table(params), &mut fx.build()).unwrap();
        let Fixture {
            comps,
            env,
            robot,
            dt,
            ..
        } = fx;
        term.apply(
            &mut EventCtx {
                comps,
                env,
                robot,
                dt: *dt,
            },
            ids,
        );
    }

    #[test]
    fn randomizers_stay_in_range_and_touch_only_selected() {
        let mut fx = Fixture::new(3, 2, 3);
        apply(
            &mut fx,
            "randomize_mass_scale",
            "links = [\"l1\"]\nrange = [0.8, 1.2]",
            &[0, 2],
        );
        let m = &fx.comps.params.mass_scale; // [3 envs, 3 links]
        for e in [0, 2] {
            assert!((0.8..1.2).contains(&m[e * 3 + 1]) && m[e * 3 + 1] != 1.0);
            assert_eq!((m[e * 3], m[e * 3 + 2]), (1.0, 1.0));
        }
        assert_eq!(&m[3..6], &[1.0, 1.0, 1.0]);
        apply(&mut fx, "add_payload", "range = [2.0, 2.0]", &[1]);
        assert_eq!(fx.comps.params.payload, [0.0, 2.0, 0.0]);
        apply(
            &mut fx,
            "randomize_friction",
            "range = [0.5, 0.5]",
            &[0, 1, 2],
        );
        assert_eq!(fx.comps.params.friction_scale, [0.5; 3]);
        let p = "joints = [\"j1\"]\nstiffness_range = [0.9, 0.9]\ndamping_range = [1.1, 1.1]";
        apply(&mut fx, "randomize_actuator_gains", p, &[2]);
        assert_eq!(fx.comps.params.kp_scale, [1.0, 1.0, 1.0, 1.0, 1.0, 0.9]);
        assert_eq!(fx.comps.params.kd_scale, [1.0, 1.0, 1.0, 1.0, 1.0, 1.1]);
    }

    #[test]
    fn push_adds_to_kick_and_is_deterministic_per_env() {
        let mut a = Fixture::new(3, 2, 3);
        let mut b = Fixture::new(3, 2, 3);
        let p = "x = [-1.0, 1.0]\nyaw = [0.5, 0.5]";
        apply(&mut a, "push_by_setting_velocity", p, &[1]);
        apply(&mut b, "push_by_setting_velocity", p, &[0, 1, 2]);
        // Env 1's draw does not depend on which other envs were pushed with it.
        assert_eq!(a.env.kicks.lin_vel_w[3..6], b.env.kicks.lin_vel_w[3..6]);
        assert_eq!(a.env.kicks.pending, [false, true, false]);
        assert_eq!(a.env.kicks.ang_vel_w[3..6], [0.0, 0.0, 0.5]);
        assert_eq!(
            (a.env.kicks.lin_vel_w[4], a.env.kicks.lin_vel_w[5]),
            (0.0, 0.0)
        );
        let bad = {
            let mut reg = Registry::new("event");
            register(&mut reg);
            reg.build("add_payload", &table("range = [1.0, 0.0]"), &mut a.build())
                .err()
                .map(|e| e.to_string())
        };
        assert!(bad.is_some_and(|e| e.contains("term.params.range")));
    }
}
