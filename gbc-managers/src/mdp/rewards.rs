//! Reward terms. Each writes the *unweighted* `r_i`; the RewardManager multiplies by
//! `weight * dt`.

use serde::Deserialize;

use super::{JointsParams, NoParams, row};
use crate::registry::Registry;
use crate::term::{RewardTerm, TermCtx};

pub fn register(r: &mut Registry<dyn RewardTerm>) {
    r.register("alive", |_: NoParams, _| Ok(Box::new(Alive)));
    r.register("termination_penalty", |_: NoParams, _| {
        Ok(Box::new(TerminationPenalty))
    });
    r.register("lin_vel_z_l2", |_: NoParams, _| Ok(Box::new(LinVelZL2)));
    r.register("ang_vel_xy_l2", |_: NoParams, _| Ok(Box::new(AngVelXyL2)));
    r.register("flat_orientation_l2", |_: NoParams, _| {
        Ok(Box::new(FlatOrientationL2))
    });
    r.register("joint_torques_l2", |p: JointsParams, b| {
        Ok(Box::new(JointTorquesL2 {
            dofs: b.select_dofs(&p.joints)?,
        }))
    });
    r.register("joint_acc_l2", |p: JointsParams, b| {
        Ok(Box::new(JointAccL2 {
            dofs: b.select_dofs(&p.joints)?,
        }))
    });
    r.register("action_rate_l2", |_: NoParams, _| {
        Ok(Box::new(ActionRateL2))
    });
    r.register("joint_pos_limits", |p: JointPosLimitsParams, b| {
        if !(p.soft_factor > 0.0 && p.soft_factor <= 1.0) {
            return Err(b.error(
                "params.soft_factor",
                format!("{} must be in (0, 1]", p.soft_factor),
            ));
        }
        let dofs = b.select_dofs(&p.joints)?;
        let (lower, upper) = dofs
            .iter()
            .map(|&d| {
                let (lo, hi) = (b.robot.pos_lower[d], b.robot.pos_upper[d]);
                let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo) * p.soft_factor);
                if half.is_finite() {
                    (mid - half, mid + half)
                } else {
                    (lo, hi)
                }
            })
            .unzip();
        Ok(Box::new(JointPosLimits { dofs, lower, upper }))
    });
    r.register("track_lin_vel_xy_exp", |p: StdParams, b| {
        check_std(p.std, b)?;
        Ok(Box::new(TrackLinVelXyExp { std: p.std }))
    });
    r.register("lin_vel_xy_command_error", |p: CommandErrorParams, b| {
        CommandError::build(false, p, b)
    });
    r.register("ang_vel_z_command_error", |p: CommandErrorParams, b| {
        CommandError::build(true, p, b)
    });
    r.register("track_ang_vel_z_exp", |p: StdParams, b| {
        check_std(p.std, b)?;
        Ok(Box::new(TrackAngVelZExp { std: p.std }))
    });
    r.register("feet_air_time", |p: FeetAirTimeParams, _| {
        Ok(Box::new(FeetAirTime {
            threshold: p.threshold,
            min_command: p.min_command,
        }))
    });
    r.register("feet_slide", |_: NoParams, _| Ok(Box::new(FeetSlide)));
    r.register("joint_deviation_l1", |p: JointsParams, b| {
        Ok(Box::new(JointDeviationL1 {
            dofs: b.select_dofs(&p.joints)?,
        }))
    });
}

fn check_std(std: f32, b: &crate::term::BuildCtx) -> gbc_core::Result<()> {
    if std > 0.0 && std.is_finite() {
        Ok(())
    } else {
        Err(b.error("params.std", format!("{std} must be > 0")))
    }
}

/// `1` for envs not terminated this step (time-outs count as alive), Isaac Lab `is_alive`.
pub struct Alive;
impl RewardTerm for Alive {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (o, &t) in out.iter_mut().zip(&ctx.env.episode.terminated) {
            *o = if t { 0.0 } else { 1.0 };
        }
    }
}

/// `1` for envs terminated this step (not by time-out); give it a negative weight.
pub struct TerminationPenalty;
impl RewardTerm for TerminationPenalty {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (o, &t) in out.iter_mut().zip(&ctx.env.episode.terminated) {
            *o = if t { 1.0 } else { 0.0 };
        }
    }
}

/// `v_z^2`, body frame linear velocity.
pub struct LinVelZL2;
impl RewardTerm for LinVelZL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (e, o) in out.iter_mut().enumerate() {
            *o = ctx.comps.root.lin_vel_b[3 * e + 2].powi(2);
        }
    }
}

/// `w_x^2 + w_y^2`, body frame angular velocity.
pub struct AngVelXyL2;
impl RewardTerm for AngVelXyL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (e, o) in out.iter_mut().enumerate() {
            let w = row(&ctx.comps.root.ang_vel_b, e, 3);
            *o = w[0] * w[0] + w[1] * w[1];
        }
    }
}

/// `g_x^2 + g_y^2` of the gravity direction in the body frame (0 when upright).
pub struct FlatOrientationL2;
impl RewardTerm for FlatOrientationL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (e, o) in out.iter_mut().enumerate() {
            let g = row(&ctx.comps.root.projected_gravity_b, e, 3);
            *o = g[0] * g[0] + g[1] * g[1];
        }
    }
}

fn sum_sq(v: &[f32], dofs: &[usize]) -> f32 {
    dofs.iter().map(|&d| v[d] * v[d]).sum()
}

/// `sum_j tau_j^2` of the applied joint torques.
pub struct JointTorquesL2 {
    dofs: Vec<usize>,
}
impl RewardTerm for JointTorquesL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let d = ctx.comps.num_dofs;
        for (e, o) in out.iter_mut().enumerate() {
            *o = sum_sq(row(&ctx.comps.joints.applied_torque, e, d), &self.dofs);
        }
    }
}

/// `sum_j qdd_j^2`, `qdd = (qd - qd_prev) / dt` over the control step.
pub struct JointAccL2 {
    dofs: Vec<usize>,
}
impl RewardTerm for JointAccL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let d = ctx.comps.num_dofs;
        for (e, o) in out.iter_mut().enumerate() {
            *o = sum_sq(row(&ctx.env.joint_history.acc, e, d), &self.dofs);
        }
    }
}

/// `sum_k (a_k - a_prev_k)^2` of the raw actions.
pub struct ActionRateL2;
impl RewardTerm for ActionRateL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let a = ctx.env.actions.dim;
        for (e, o) in out.iter_mut().enumerate() {
            let (now, prev) = (
                row(&ctx.env.actions.raw, e, a),
                row(&ctx.env.actions.prev, e, a),
            );
            *o = now.iter().zip(prev).map(|(x, y)| (x - y) * (x - y)).sum();
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JointPosLimitsParams {
    #[serde(default)]
    joints: Vec<String>,
    /// Soft limits: `mid +- soft_factor * (upper - lower) / 2`.
    #[serde(default = "one")]
    soft_factor: f32,
}

fn one() -> f32 {
    1.0
}

/// `sum_j max(lo_j - q_j, 0) + max(q_j - hi_j, 0)` against the (soft) position limits.
pub struct JointPosLimits {
    dofs: Vec<usize>,
    lower: Vec<f32>,
    upper: Vec<f32>,
}
impl RewardTerm for JointPosLimits {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let d = ctx.comps.num_dofs;
        for (e, o) in out.iter_mut().enumerate() {
            let q = row(&ctx.comps.joints.pos, e, d);
            *o = self
                .dofs
                .iter()
                .zip(self.lower.iter().zip(&self.upper))
                .map(|(&j, (&lo, &hi))| (lo - q[j]).max(0.0) + (q[j] - hi).max(0.0))
                .sum();
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StdParams {
    std: f32,
}

/// `exp(-||c_xy - v_xy||^2 / std^2)`, command vs body frame linear velocity.
pub struct TrackLinVelXyExp {
    std: f32,
}
impl RewardTerm for TrackLinVelXyExp {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (e, o) in out.iter_mut().enumerate() {
            let c = row(&ctx.env.commands.vel, e, 3);
            let v = row(&ctx.comps.root.lin_vel_b, e, 3);
            let err = (c[0] - v[0]).powi(2) + (c[1] - v[1]).powi(2);
            *o = (-err / (self.std * self.std)).exp();
        }
    }
}

/// Command-following error (for metrics): `||c_xy - v_xy||` (m/s, body frame) or
/// `|c_yaw - w_z|` (rad/s).
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct CommandErrorParams {
    /// Compare the command with the velocity averaged over about this long (s; an exponential
    /// moving average with this time constant, restarted at reset), not the current one: a
    /// walking pelvis swings its yaw rate by 0.2-0.5 rad/s with every step, so the current
    /// error mixes the gait's swing into the command following. 0 (default): the current
    /// velocity.
    #[serde(default)]
    window_s: f32,
}

pub struct CommandError {
    angular: bool,
    window_s: f32,
    /// Per env `[v_x, v_y, w_z]` averaged over `window_s`.
    mean: Vec<f32>,
    /// Envs whose average restarts at the next step (reset since).
    fresh: Vec<bool>,
}
impl CommandError {
    fn build(
        angular: bool,
        p: CommandErrorParams,
        b: &crate::term::BuildCtx,
    ) -> gbc_core::Result<Box<dyn RewardTerm>> {
        if !(p.window_s >= 0.0 && p.window_s.is_finite()) {
            return Err(b.error("window_s", format!("{} must be >= 0 s", p.window_s)));
        }
        Ok(Box::new(CommandError {
            angular,
            window_s: p.window_s,
            mean: vec![0.0; 3 * b.num_envs],
            fresh: vec![true; b.num_envs],
        }))
    }
}
impl RewardTerm for CommandError {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let a = if self.window_s > 0.0 {
            (ctx.dt / self.window_s).min(1.0)
        } else {
            1.0
        };
        for (e, o) in out.iter_mut().enumerate() {
            let c = row(&ctx.env.commands.vel, e, 3);
            let v = row(&ctx.comps.root.lin_vel_b, e, 3);
            let now = [v[0], v[1], ctx.comps.root.ang_vel_b[3 * e + 2]];
            let m = &mut self.mean[3 * e..3 * e + 3];
            let keep = if std::mem::take(&mut self.fresh[e]) {
                0.0
            } else {
                1.0 - a
            };
            for (m, x) in m.iter_mut().zip(now) {
                *m = keep * *m + (1.0 - keep) * x;
            }
            *o = if self.angular {
                (c[2] - m[2]).abs()
            } else {
                ((c[0] - m[0]).powi(2) + (c[1] - m[1]).powi(2)).sqrt()
            };
        }
    }

    fn reset(&mut self, env_ids: &[usize]) {
        for &e in env_ids {
            self.fresh[e] = true;
        }
    }

    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        if self.window_s > 0.0 {
            w.f32s("mean", &self.mean);
            w.bools("fresh", &self.fresh);
        }
    }

    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        if self.window_s > 0.0 {
            r.f32s_into("mean", &mut self.mean)?;
            r.bools_into("fresh", &mut self.fresh)?;
        }
        Ok(())
    }
}

/// `exp(-(c_yaw - w_z)^2 / std^2)`, yaw-rate command vs body frame angular velocity.
pub struct TrackAngVelZExp {
    std: f32,
}
impl RewardTerm for TrackAngVelZExp {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        for (e, o) in out.iter_mut().enumerate() {
            let err = ctx.env.commands.vel[3 * e + 2] - ctx.comps.root.ang_vel_b[3 * e + 2];
            *o = (-err * err / (self.std * self.std)).exp();
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FeetAirTimeParams {
    /// Target swing duration (s).
    threshold: f32,
    /// No reward while `||c_xy||` is at most this (standing).
    #[serde(default = "min_command")]
    min_command: f32,
}

fn min_command() -> f32 {
    0.1
}

/// `[||c_xy|| > min_command] * sum_f (t_air_f - threshold) * touchdown_f`: rewards swings
/// longer than `threshold` at the step the foot lands (Isaac Lab `feet_air_time`).
pub struct FeetAirTime {
    threshold: f32,
    min_command: f32,
}
impl RewardTerm for FeetAirTime {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let f = ctx.robot.feet.len();
        let t = &ctx.env.feet;
        for (e, o) in out.iter_mut().enumerate() {
            let c = row(&ctx.env.commands.vel, e, 3);
            let moving = (c[0] * c[0] + c[1] * c[1]).sqrt() > self.min_command;
            let r: f32 = (0..f)
                .filter(|&k| t.first_contact[e * f + k])
                .map(|k| t.last_air_time[e * f + k] - self.threshold)
                .sum();
            *o = if moving { r } else { 0.0 };
        }
    }
}

/// `sum_f contact_f * ||v_xy(foot_f)||`, world frame foot link velocity (slipping feet).
pub struct FeetSlide;
impl RewardTerm for FeetSlide {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let feet = &ctx.comps.contacts.feet;
        let (f, l) = (feet.len(), ctx.comps.num_links);
        for (e, o) in out.iter_mut().enumerate() {
            *o = feet
                .iter()
                .enumerate()
                .filter(|(k, _)| ctx.comps.contacts.foot_contact[e * f + k] != 0)
                .map(|(_, &link)| {
                    let v = &ctx.comps.links.lin_vel_w[(e * l + link) * 3..];
                    (v[0] * v[0] + v[1] * v[1]).sqrt()
                })
                .sum();
        }
    }
}

/// `sum_j |q_j - q0_j|`.
pub struct JointDeviationL1 {
    dofs: Vec<usize>,
}
impl RewardTerm for JointDeviationL1 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let d = ctx.comps.num_dofs;
        for (e, o) in out.iter_mut().enumerate() {
            let q = row(&ctx.comps.joints.pos, e, d);
            *o = self
                .dofs
                .iter()
                .map(|&j| (q[j] - ctx.robot.q0[j]).abs())
                .sum();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};
    use approx::assert_relative_eq;

    fn eval(fx: &mut Fixture, name: &str, params: &str) -> Vec<f32> {
        let mut reg = Registry::new("reward");
        register(&mut reg);
        let p = table(params);
        let mut term = reg.build(name, &p, &mut fx.build()).unwrap();
        let mut out = vec![f32::NAN; fx.env.num_envs];
        term.compute(&fx.ctx(), &mut out);
        out
    }

    #[test]
    fn command_error_now_and_over_a_window() {
        let mut fx = Fixture::new(1, 2, 3);
        fx.env.commands.vel = vec![0.5, 0.0, 0.3];
        let mut reg = Registry::new("reward");
        register(&mut reg);
        let mut build = |name: &str, p: &str| reg.build(name, &table(p), &mut fx.build()).unwrap();
        let mut now = build("ang_vel_z_command_error", "");
        let mut avg = build("ang_vel_z_command_error", "window_s = 1.0");
        let mut lin = build("lin_vel_xy_command_error", "window_s = 1.0");
        assert!(
            reg.build(
                "ang_vel_z_command_error",
                &table("window_s = -1.0"),
                &mut fx.build()
            )
            .is_err()
        );
        // A gait: the yaw rate swings +-0.5 around the commanded 0.3 every 0.5 s.
        let (mut e_now, mut e_avg, mut e_lin) = (0.0f32, 0.0f32, 0.0f32);
        let steps = (4.0 / fx.dt) as usize;
        for k in 0..steps {
            let t = k as f32 * fx.dt;
            let swing = (std::f32::consts::TAU * t / 0.5).sin();
            fx.comps.root.ang_vel_b = vec![0.0, 0.0, 0.3 + 0.5 * swing];
            fx.comps.root.lin_vel_b = vec![0.5 + 0.2 * swing, 0.0, 0.0];
            let mut out = [0.0];
            let ctx = fx.ctx();
            now.compute(&ctx, &mut out);
            if t > 2.0 {
                e_now = e_now.max(out[0]);
            }
            avg.compute(&ctx, &mut out);
            if k == 0 {
                // The average starts at the current velocity.
                assert_relative_eq!(out[0], 0.0, epsilon = 1e-6);
            }
            if t > 2.0 {
                e_avg = e_avg.max(out[0]);
            }
            lin.compute(&ctx, &mut out);
            if t > 2.0 {
                e_lin = e_lin.max(out[0]);
            }
        }
        assert!(e_now > 0.45, "the current yaw rate swings: {e_now}");
        assert!(e_avg < 0.1, "the average follows the command: {e_avg}");
        assert!(e_lin < 0.05, "{e_lin}");
        // A reset restarts the average from the current velocity.
        avg.reset(&[0]);
        fx.comps.root.ang_vel_b = vec![0.0, 0.0, -0.7];
        let mut out = [0.0];
        avg.compute(&fx.ctx(), &mut out);
        assert_relative_eq!(out[0], 1.0, epsilon = 1e-6);
    }

    #[test]
    fn alive_and_termination_penalty() {
        let mut fx = Fixture::new(3, 2, 3);
        fx.env.episode.terminated = vec![false, true, false];
        fx.env.episode.truncated = vec![false, false, true];
        assert_eq!(eval(&mut fx, "alive", ""), [1.0, 0.0, 1.0]);
        assert_eq!(eval(&mut fx, "termination_penalty", ""), [0.0, 1.0, 0.0]);
    }

    #[test]
    fn base_velocity_and_orientation_penalties() {
        let mut fx = Fixture::new(2, 2, 3);
        fx.comps.root.lin_vel_b = vec![1.0, 2.0, 3.0, 0.0, 0.0, -0.5];
        fx.comps.root.ang_vel_b = vec![1.0, 2.0, 3.0, -0.5, 0.5, 9.0];
        fx.comps.root.projected_gravity_b = vec![0.0, 0.0, -1.0, 0.6, 0.0, -0.8];
        assert_eq!(eval(&mut fx, "lin_vel_z_l2", ""), [9.0, 0.25]);
        assert_eq!(eval(&mut fx, "ang_vel_xy_l2", ""), [5.0, 0.5]);
        let flat = eval(&mut fx, "flat_orientation_l2", "");
        assert_eq!(flat[0], 0.0);
        assert_relative_eq!(flat[1], 0.36, epsilon = 1e-6);
    }

    #[test]
    fn joint_penalties() {
        let mut fx = Fixture::new(1, 3, 3);
        fx.comps.joints.applied_torque = vec![1.0, -2.0, 3.0];
        fx.env.joint_history.acc = vec![10.0, 0.0, -1.0];
        fx.comps.joints.pos = vec![-1.5, 0.1, 1.2]; // q0 = [0, 0.1, 0.2], limits [-1, 1]
        assert_eq!(eval(&mut fx, "joint_torques_l2", ""), [14.0]);
        assert_eq!(
            eval(&mut fx, "joint_torques_l2", "joints = [\"j[12]\"]"),
            [13.0]
        );
        assert_eq!(eval(&mut fx, "joint_acc_l2", ""), [101.0]);
        // 0.5 below j0's limit, 0.2 above j2's.
        assert_relative_eq!(
            eval(&mut fx, "joint_pos_limits", "")[0],
            0.7,
            epsilon = 1e-6
        );
        // soft limits +-0.5: j0 1.0 below, j2 0.7 above.
        let soft = eval(&mut fx, "joint_pos_limits", "soft_factor = 0.5")[0];
        assert_relative_eq!(soft, 1.7, epsilon = 1e-6);
        assert_relative_eq!(
            eval(&mut fx, "joint_deviation_l1", "")[0],
            1.5 + 0.0 + 1.0,
            epsilon = 1e-6
        );
    }

    #[test]
    fn action_rate() {
        let mut fx = Fixture::new(2, 2, 3);
        fx.env.actions.raw = vec![1.0, 2.0, 0.0, 0.0];
        fx.env.actions.prev = vec![0.0, 0.0, 0.5, -0.5];
        assert_eq!(eval(&mut fx, "action_rate_l2", ""), [5.0, 0.5]);
    }

    #[test]
    fn velocity_tracking() {
        let mut fx = Fixture::new(2, 2, 3);
        fx.env.commands.vel = vec![1.0, 0.0, 0.5, 0.0, 0.0, 0.0];
        fx.comps.root.lin_vel_b = vec![0.5, 0.5, 7.0, 0.0, 0.0, 0.0];
        fx.comps.root.ang_vel_b = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let lin = eval(&mut fx, "track_lin_vel_xy_exp", "std = 0.5");
        // err = 0.25 + 0.25 = 0.5; exp(-0.5 / 0.25) = exp(-2).
        assert_relative_eq!(lin[0], (-2.0f32).exp(), epsilon = 1e-6);
        assert_eq!(lin[1], 1.0);
        let ang = eval(&mut fx, "track_ang_vel_z_exp", "std = 0.5");
        assert_relative_eq!(ang[0], (-1.0f32).exp(), epsilon = 1e-6);
        assert_eq!(ang[1], 1.0);
    }

    #[test]
    fn feet_air_time_and_slide() {
        // 2 envs, feet = links 1 and 2.
        let mut fx = Fixture::new(2, 2, 3);
        fx.env.commands.vel = vec![1.0, 0.0, 0.0, 0.05, 0.0, 0.0];
        fx.env.feet.first_contact = vec![true, false, true, true];
        fx.env.feet.last_air_time = vec![0.7, 0.9, 0.3, 0.6];
        let r = eval(&mut fx, "feet_air_time", "threshold = 0.5");
        assert_relative_eq!(r[0], 0.2, epsilon = 1e-6); // only foot 0 landed
        assert_eq!(r[1], 0.0); // command below 0.1: standing
        fx.comps.contacts.foot_contact = vec![1, 0, 1, 1];
        // env 0: link 1 moves (3, 4) -> 5; link 2 in the air. env 1: both at (0, 1) -> 2.
        let v = &mut fx.comps.links.lin_vel_w;
        v[3..6].copy_from_slice(&[3.0, 4.0, 9.0]);
        v[6..9].copy_from_slice(&[1.0, 1.0, 0.0]);
        v[12..15].copy_from_slice(&[0.0, 1.0, 0.0]);
        v[15..18].copy_from_slice(&[0.0, -1.0, 0.0]);
        assert_eq!(eval(&mut fx, "feet_slide", ""), [5.0, 2.0]);
    }

    #[test]
    fn bad_params_are_named() {
        let mut fx = Fixture::new(1, 2, 3);
        let mut reg = Registry::new("reward");
        register(&mut reg);
        let err = |name: &str, p: &str, fx: &mut Fixture| match reg.build(
            name,
            &table(p),
            &mut fx.build(),
        ) {
            Ok(_) => panic!("expected an error"),
            Err(e) => e.to_string(),
        };
        let e = err("feet_air_time", "treshold = 0.5", &mut fx);
        assert!(
            e.contains("test.toml: term.params") && e.contains("did you mean `threshold`?"),
            "{e}"
        );
        let e = err("track_lin_vel_xy_exp", "std = -1.0", &mut fx);
        assert!(e.contains("term.params.std"), "{e}");
        let e = err("joint_torques_l2", "joints = [\"knee\"]", &mut fx);
        assert!(e.contains("matches no joint"), "{e}");
        let e = err("track_lin_vel_xy", "", &mut fx);
        assert!(
            e.contains("did you mean `track_lin_vel_xy_exp`?") && e.contains("known: "),
            "{e}"
        );
    }
}
