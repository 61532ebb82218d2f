//! Observation terms (before the manager's noise, clip, scale and history).

use super::{NoParams, row};
use crate::reference::RefKey;
use crate::registry::Registry;
use crate::term::{Mirror, ObservationTerm, TermCtx};

pub fn register(r: &mut Registry<dyn ObservationTerm>) {
    r.register("base_lin_vel", |_: NoParams, _| {
        Ok(Box::new(Copy3(Source::LinVelB)))
    });
    r.register("base_ang_vel", |_: NoParams, _| {
        Ok(Box::new(Copy3(Source::AngVelB)))
    });
    r.register("projected_gravity", |_: NoParams, _| {
        Ok(Box::new(Copy3(Source::Gravity)))
    });
    r.register("velocity_commands", |_: NoParams, _| {
        Ok(Box::new(Copy3(Source::Command)))
    });
    r.register("joint_pos_rel", |_: NoParams, b| {
        Ok(Box::new(JointPosRel {
            dim: b.robot.num_dofs(),
        }))
    });
    r.register("joint_vel", |_: NoParams, b| {
        Ok(Box::new(JointVel {
            dim: b.robot.num_dofs(),
        }))
    });
    r.register("last_action", |_: NoParams, b| {
        Ok(Box::new(LastAction { dim: b.num_actions }))
    });
}

#[derive(Clone, Copy)]
enum Source {
    LinVelB,
    AngVelB,
    Gravity,
    Command,
}

/// A 3-vector per env: `base_lin_vel` (body frame m/s), `base_ang_vel` (body frame rad/s),
/// `projected_gravity` (unit gravity direction, body frame), `velocity_commands`
/// (`[v_x, v_y, yaw rate]`).
pub struct Copy3(Source);
impl ObservationTerm for Copy3 {
    fn dim(&self) -> usize {
        3
    }
    fn mirror(&self, _m: &Mirror) -> Option<Vec<(usize, f32)>> {
        Some(match self.0 {
            Source::LinVelB | Source::Gravity => Mirror::vector(false),
            Source::AngVelB => Mirror::vector(true),
            // [v_x, v_y, yaw rate]: lateral speed and turning flip.
            Source::Command => vec![(0, 1.0), (1, -1.0), (2, -1.0)],
        })
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let (src, key) = match self.0 {
            Source::LinVelB => (&ctx.comps.root.lin_vel_b, Some(RefKey::RootLinVelB)),
            Source::AngVelB => (&ctx.comps.root.ang_vel_b, Some(RefKey::RootAngVelB)),
            Source::Gravity => (
                &ctx.comps.root.projected_gravity_b,
                Some(RefKey::ProjectedGravityB),
            ),
            Source::Command => (&ctx.env.commands.vel, None),
        };
        out.copy_from_slice(src);
        let r = &ctx.env.reference;
        if let Some(k) = key.filter(|&k| {
            r.base_from_reference && !r.frames.is_empty() && r.frames.filled().contains(k)
        }) {
            for (e, o) in out.chunks_exact_mut(3).enumerate() {
                if r.mask[e] {
                    o.copy_from_slice(r.frames.row(k, e));
                }
            }
        }
    }
}

/// `q - q0` per DoF.
pub struct JointPosRel {
    dim: usize,
}
impl ObservationTerm for JointPosRel {
    fn dim(&self) -> usize {
        self.dim
    }
    /// Exact when the default pose is symmetric (it is for the robots here).
    fn mirror(&self, m: &Mirror) -> Option<Vec<(usize, f32)>> {
        (m.dof_src.len() == self.dim).then(|| m.dofs())
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (e, o) in out.chunks_exact_mut(self.dim).enumerate() {
            let q = row(&ctx.comps.joints.pos, e, self.dim);
            for ((o, q), q0) in o.iter_mut().zip(q).zip(&ctx.robot.q0) {
                *o = q - q0;
            }
        }
    }
}

/// `qd` per DoF (the default joint velocity is 0).
pub struct JointVel {
    dim: usize,
}
impl ObservationTerm for JointVel {
    fn dim(&self) -> usize {
        self.dim
    }
    fn mirror(&self, m: &Mirror) -> Option<Vec<(usize, f32)>> {
        (m.dof_src.len() == self.dim).then(|| m.dofs())
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        out.copy_from_slice(&ctx.comps.joints.vel);
    }
}

/// The raw action of this step (the policy's last output).
pub struct LastAction {
    dim: usize,
}
impl ObservationTerm for LastAction {
    fn dim(&self) -> usize {
        self.dim
    }
    /// The joint-position action covers every DoF in order, so it mirrors like them.
    fn mirror(&self, m: &Mirror) -> Option<Vec<(usize, f32)>> {
        (m.dof_src.len() == self.dim).then(|| m.dofs())
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        out.copy_from_slice(&ctx.env.actions.raw);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    fn eval(fx: &mut Fixture, name: &str) -> Vec<f32> {
        let mut reg = Registry::new("observation");
        register(&mut reg);
        let mut term = reg.build(name, &table(""), &mut fx.build()).unwrap();
        let mut out = vec![f32::NAN; fx.env.num_envs * term.dim()];
        term.compute(&fx.ctx(), &mut out);
        out
    }

    #[test]
    fn known_answers() {
        let mut fx = Fixture::new(2, 2, 3);
        fx.comps.root.lin_vel_b = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        fx.comps.root.ang_vel_b = vec![-1.0, -2.0, -3.0, -4.0, -5.0, -6.0];
        fx.env.commands.vel = vec![0.5, 0.0, 0.1, 0.0, -0.5, 0.2];
        fx.comps.joints.pos = vec![0.0, 0.5, 1.0, 0.1]; // q0 = [0, 0.1]
        fx.comps.joints.vel = vec![3.0, 4.0, 5.0, 6.0];
        fx.env.actions.raw = vec![0.25, -0.25, 1.0, 2.0];
        assert_eq!(eval(&mut fx, "base_lin_vel"), fx.comps.root.lin_vel_b);
        assert_eq!(eval(&mut fx, "base_ang_vel"), fx.comps.root.ang_vel_b);
        assert_eq!(
            eval(&mut fx, "projected_gravity"),
            [0.0, 0.0, -1.0, 0.0, 0.0, -1.0]
        );
        assert_eq!(eval(&mut fx, "velocity_commands"), fx.env.commands.vel);
        assert_eq!(eval(&mut fx, "joint_pos_rel"), [0.0, 0.4, 1.0, 0.0]);
        assert_eq!(eval(&mut fx, "joint_vel"), [3.0, 4.0, 5.0, 6.0]);
        assert_eq!(eval(&mut fx, "last_action"), [0.25, -0.25, 1.0, 2.0]);
    }

    /// DAgger stage 1: with `base_from_reference`, the base-state terms of envs that have a
    /// reference read the reference frames; the others (and the commands) stay physical.
    #[test]
    fn base_state_from_reference() {
        let mut fx = Fixture::new(2, 2, 3);
        fx.comps.root.lin_vel_b = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        fx.comps.root.ang_vel_b = vec![-1.0, -2.0, -3.0, -4.0, -5.0, -6.0];
        let r = &mut fx.env.reference;
        let mut keys = crate::reference::RefKeySet::root();
        keys.insert(RefKey::ProjectedGravityB);
        r.frames.set_filled(keys);
        r.frames
            .row_mut(RefKey::RootLinVelB, 1)
            .copy_from_slice(&[0.7, 0.0, 0.0]);
        r.frames
            .row_mut(RefKey::RootAngVelB, 1)
            .copy_from_slice(&[0.0, 0.0, 0.3]);
        r.frames
            .row_mut(RefKey::ProjectedGravityB, 1)
            .copy_from_slice(&[0.1, 0.0, -0.99]);
        r.mask = vec![false, true];
        // Off: physical values everywhere.
        assert_eq!(eval(&mut fx, "base_lin_vel"), fx.comps.root.lin_vel_b);
        fx.env.reference.base_from_reference = true;
        assert_eq!(
            eval(&mut fx, "base_lin_vel"),
            [1.0, 2.0, 3.0, 0.7, 0.0, 0.0]
        );
        assert_eq!(
            eval(&mut fx, "base_ang_vel"),
            [-1.0, -2.0, -3.0, 0.0, 0.0, 0.3]
        );
        assert_eq!(
            eval(&mut fx, "projected_gravity"),
            [0.0, 0.0, -1.0, 0.1, 0.0, -0.99]
        );
    }
}
