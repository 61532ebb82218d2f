//! Imitation terms (paper Table III): rewards, terminations and observations that compare the
//! robot with its reference ([`crate::reference::ReferenceFrames`] in `EnvState::reference`).
//! Every term is 0 / false for envs whose reference mask is false (no reference, or a
//! `singular` reference that ended): those envs are scored by the task terms alone.
//!
//! World-frame references (link and root positions, link velocities) are in the env's world
//! frame: the reference root is re-integrated from the env's reset pose.

use gbc_core::Result;
use gbc_core::components::Components;
use serde::Deserialize;

use crate::components::LevelId;
use crate::reference::{RefKey, heading, parse_key, select_columns};
use crate::registry::Registry;
use crate::term::{BuildCtx, ObservationTerm, RewardTerm, TermCtx, TerminationTerm};

/// The robot's value of `key` for env `e` (same layout as the reference row), where the robot
/// has one.
fn robot_row(c: &Components, key: RefKey, e: usize) -> &[f32] {
    let (d, l) = (c.num_dofs, c.num_links);
    match key {
        RefKey::DofPos => &c.joints.pos[e * d..(e + 1) * d],
        RefKey::DofVel => &c.joints.vel[e * d..(e + 1) * d],
        RefKey::RootLinVelB => &c.root.lin_vel_b[3 * e..3 * e + 3],
        RefKey::RootAngVelB => &c.root.ang_vel_b[3 * e..3 * e + 3],
        RefKey::ProjectedGravityB => &c.root.projected_gravity_b[3 * e..3 * e + 3],
        // Flat ground: the height is the world z.
        RefKey::RootHeight => &c.root.pos_w[3 * e + 2..3 * e + 3],
        RefKey::RootPosW => &c.root.pos_w[3 * e..3 * e + 3],
        RefKey::RootQuatW => &c.root.quat_w[4 * e..4 * e + 4],
        RefKey::RootLinVelW => &c.root.lin_vel_w[3 * e..3 * e + 3],
        RefKey::RootAngVelW => &c.root.ang_vel_w[3 * e..3 * e + 3],
        RefKey::LinkPosW => &c.links.pos_w[3 * l * e..3 * l * (e + 1)],
        RefKey::LinkQuatW => &c.links.quat_w[4 * l * e..4 * l * (e + 1)],
        RefKey::LinkLinVelW => &c.links.lin_vel_w[3 * l * e..3 * l * (e + 1)],
        RefKey::LinkPosB | RefKey::FeetContact | RefKey::FeetPhase => &[],
    }
}

fn trackable(b: &BuildCtx, key: RefKey) -> Result<()> {
    match key {
        RefKey::LinkPosB | RefKey::FeetContact | RefKey::FeetPhase => Err(b.error(
            "params.key",
            format!("`{}` has no robot counterpart to track", key.name()),
        )),
        _ => Ok(()),
    }
}

pub fn register_rewards(r: &mut Registry<dyn RewardTerm>) {
    for (name, key) in [
        ("track_joint_pos_exp", RefKey::DofPos),
        ("track_joint_vel_exp", RefKey::DofVel),
        ("track_root_lin_vel_exp", RefKey::RootLinVelB),
        ("track_root_ang_vel_exp", RefKey::RootAngVelB),
        ("track_root_pos_exp", RefKey::RootPosW),
        ("track_link_pos_exp", RefKey::LinkPosW),
        ("track_link_vel_exp", RefKey::LinkLinVelW),
        ("track_root_height_exp", RefKey::RootHeight),
    ] {
        r.register(name, move |p: TrackParams, b| {
            Ok(Box::new(TrackExp::build(key, &p, b)?))
        });
    }
    r.register("track_heading_exp", |p: HeadingParams, b| {
        let std = Std::parse(p.std, &p.std_level, b)?;
        b.use_reference_key(RefKey::RootQuatW);
        Ok(Box::new(TrackHeadingExp { std }))
    });
    r.register("root_pos_error", |_: super::NoParams, b| {
        b.use_reference_key(RefKey::RootPosW);
        Ok(Box::new(RootPosError))
    });
    r.register("gravity_orientation_l2", |_: super::NoParams, b| {
        b.use_reference_key(RefKey::ProjectedGravityB);
        Ok(Box::new(GravityOrientationL2))
    });
    r.register("ee_orientation_l2", |p: LinksParams, b| {
        if p.links.is_empty() {
            return Err(b.error("params.links", "name the end-effector links"));
        }
        b.use_reference_key(RefKey::LinkQuatW);
        Ok(Box::new(EeOrientationL2 {
            links: b.select_links(&p.links)?,
        }))
    });
    r.register("deviation_rate_l2", |p: RateParams, b| {
        let key = parse_key(b, "params.key", &p.key)?;
        trackable(b, key)?;
        let cols = select_columns(b, key, &p.links, &p.joints)?;
        let n = b.num_envs;
        Ok(Box::new(DeviationRateL2 {
            key,
            prev: vec![0.0; n * cols.len()],
            valid: vec![false; n],
            cols,
        }))
    });
    r.register("feet_contact_match", |_: super::NoParams, b| {
        b.use_reference_key(RefKey::FeetContact);
        Ok(Box::new(FeetContactMatch))
    });
}

pub fn register_terminations(r: &mut Registry<dyn TerminationTerm>) {
    r.register("reference_deviation", |p: DeviationParams, b| {
        if p.max_height_error.is_none()
            && p.max_gravity_angle.is_none()
            && p.max_position_error.is_none()
        {
            return Err(b.error(
                "params",
                "set max_height_error, max_gravity_angle and/or max_position_error",
            ));
        }
        for (k, v) in [
            ("max_height_error", p.max_height_error),
            ("max_gravity_angle", p.max_gravity_angle),
            ("max_position_error", p.max_position_error),
        ] {
            if let Some(v) = v
                && !(v > 0.0 && v.is_finite())
            {
                return Err(b.error(&format!("params.{k}"), format!("{v} must be > 0")));
            }
        }
        b.use_reference_key(RefKey::RootHeight);
        b.use_reference_key(RefKey::ProjectedGravityB);
        if p.max_position_error.is_some() {
            b.use_reference_key(RefKey::RootPosW);
        }
        Ok(Box::new(ReferenceDeviation {
            max_height: p.max_height_error.unwrap_or(f32::INFINITY),
            max_angle: p.max_gravity_angle.unwrap_or(f32::INFINITY),
            max_position: p.max_position_error,
        }))
    });
    r.register("reference_ended", |_: super::NoParams, _| {
        Ok(Box::new(ReferenceEnded))
    });
}

pub fn register_observations(r: &mut Registry<dyn ObservationTerm>) {
    r.register("reference_action", |p: ReferenceActionParams, b| {
        if !p.lead_s.is_finite() {
            return Err(b.error("params.lead_s", format!("{} is not finite", p.lead_s)));
        }
        if b.action_scale == 0.0 || !b.action_scale.is_finite() {
            return Err(b.error("params", "needs a finite, non-zero actions.joint_pos.scale"));
        }
        b.use_reference_key(RefKey::DofPos);
        if p.lead_s != 0.0 {
            b.use_reference_key(RefKey::DofVel);
        }
        Ok(Box::new(ReferenceAction {
            lead_s: p.lead_s,
            inv_scale: 1.0 / b.action_scale,
            offset: b.action_offset.clone(),
        }))
    });
    r.register("reference_key", |p: KeyParams, b| {
        let key = parse_key(b, "params.key", &p.key)?;
        Ok(Box::new(ReferenceKey {
            key,
            cols: select_columns(b, key, &p.links, &p.joints)?,
        }))
    });
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum Reduce {
    #[default]
    Sum,
    Mean,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackParams {
    /// Fixed kernel width.
    #[serde(default)]
    std: Option<f32>,
    /// Kernel width from a curriculum level (e.g. the standard-deviation curriculum).
    #[serde(default)]
    std_level: Option<String>,
    #[serde(default)]
    joints: Vec<String>,
    #[serde(default)]
    links: Vec<String>,
    /// Sum or mean of the squared errors over the selected columns.
    #[serde(default)]
    reduce: Reduce,
}

enum Std {
    Fixed(f32),
    Level(LevelId),
}

impl Std {
    /// Exactly one of a fixed width `std` (> 0) and a curriculum level `std_level`.
    fn parse(std: Option<f32>, level: &Option<String>, b: &mut BuildCtx) -> Result<Std> {
        match (std, level) {
            (Some(s), None) if s > 0.0 && s.is_finite() => Ok(Std::Fixed(s)),
            (Some(s), None) => Err(b.error("params.std", format!("{s} must be > 0"))),
            (None, Some(l)) => Ok(Std::Level(b.level(l)?)),
            _ => Err(b.error("params", "set exactly one of `std` and `std_level`")),
        }
    }

    /// The width this step.
    fn get(&self, ctx: &TermCtx) -> f32 {
        match *self {
            Std::Fixed(s) => s,
            Std::Level(l) => ctx.env.curriculum.get(l),
        }
    }
}

/// `exp(-err / std^2)`, `err = sum_c (x_c - x_ref_c)^2` (or the mean) over the selected
/// columns of the key: joint positions / velocities, body-frame root velocities, root or link
/// world positions, link world velocities, root height. `std` fixed or from a curriculum level.
pub struct TrackExp {
    key: RefKey,
    cols: Vec<usize>,
    std: Std,
    mean: bool,
}

impl TrackExp {
    fn build(key: RefKey, p: &TrackParams, b: &mut BuildCtx) -> Result<Self> {
        let std = Std::parse(p.std, &p.std_level, b)?;
        Ok(TrackExp {
            key,
            cols: select_columns(b, key, &p.links, &p.joints)?,
            std,
            mean: p.reduce == Reduce::Mean,
        })
    }
}

impl RewardTerm for TrackExp {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        let std = self.std.get(ctx);
        let k = if self.mean {
            1.0 / self.cols.len().max(1) as f32
        } else {
            1.0
        };
        for (e, o) in out.iter_mut().enumerate() {
            if !r.mask[e] {
                *o = 0.0;
                continue;
            }
            let x = robot_row(ctx.comps, self.key, e);
            let y = r.frames.row(self.key, e);
            let err: f32 = self.cols.iter().map(|&c| (x[c] - y[c]).powi(2)).sum();
            *o = (-err * k / (std * std)).exp();
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HeadingParams {
    /// Fixed kernel width (rad).
    #[serde(default)]
    std: Option<f32>,
    #[serde(default)]
    std_level: Option<String>,
}

/// `exp(-dpsi^2 / std^2)` of the heading error `dpsi` (wrapped to `[-pi, pi]`) between the
/// robot's root and the reference root (world frame, re-integrated from the reset pose). The
/// body-frame velocity terms are blind to a heading offset; this one is not.
pub struct TrackHeadingExp {
    std: Std,
}
impl RewardTerm for TrackHeadingExp {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        let std = self.std.get(ctx);
        for (e, o) in out.iter_mut().enumerate() {
            if !r.mask[e] {
                *o = 0.0;
                continue;
            }
            let q = robot_row(ctx.comps, RefKey::RootQuatW, e);
            let qr = r.frames.row(RefKey::RootQuatW, e);
            let d = heading([qr[0], qr[1], qr[2], qr[3]]) - heading([q[0], q[1], q[2], q[3]]);
            // Wrapped through atan2 so that +pi and -pi are the same error.
            let d = d.sin().atan2(d.cos());
            *o = (-d * d / (std * std)).exp();
        }
    }
}

/// `||p_xy - p_ref_xy||` (m): how far the root is from the reference root on the ground plane
/// (a metric of drift; as a reward, a penalty with a negative weight).
pub struct RootPosError;
impl RewardTerm for RootPosError {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        for (e, o) in out.iter_mut().enumerate() {
            *o = if r.mask[e] {
                let p = robot_row(ctx.comps, RefKey::RootPosW, e);
                let pr = r.frames.row(RefKey::RootPosW, e);
                (p[0] - pr[0]).hypot(p[1] - pr[1])
            } else {
                0.0
            };
        }
    }
}

/// `||g_b - g_ref_b||^2` of the gravity direction in the root frame (orientation relative to
/// gravity).
pub struct GravityOrientationL2;
impl RewardTerm for GravityOrientationL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        for (e, o) in out.iter_mut().enumerate() {
            *o = if r.mask[e] {
                let g = robot_row(ctx.comps, RefKey::ProjectedGravityB, e);
                let h = r.frames.row(RefKey::ProjectedGravityB, e);
                (0..3).map(|i| (g[i] - h[i]).powi(2)).sum()
            } else {
                0.0
            };
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LinksParams {
    links: Vec<String>,
}

/// `sum_l angle(q_l, q_ref_l)^2` over the end-effector links (world orientations, rad^2).
pub struct EeOrientationL2 {
    links: Vec<usize>,
}
impl RewardTerm for EeOrientationL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        for (e, o) in out.iter_mut().enumerate() {
            if !r.mask[e] {
                *o = 0.0;
                continue;
            }
            let q = robot_row(ctx.comps, RefKey::LinkQuatW, e);
            let p = r.frames.row(RefKey::LinkQuatW, e);
            *o = self
                .links
                .iter()
                .map(|&k| {
                    let a = [q[4 * k], q[4 * k + 1], q[4 * k + 2], q[4 * k + 3]];
                    let b = [p[4 * k], p[4 * k + 1], p[4 * k + 2], p[4 * k + 3]];
                    gbc_core::math::quat_angle_between(a, b).powi(2)
                })
                .sum();
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RateParams {
    key: String,
    #[serde(default)]
    joints: Vec<String>,
    #[serde(default)]
    links: Vec<String>,
}

/// `sum_c ((dev_c(t) - dev_c(t - dt)) / dt)^2`, `dev = x - x_ref`: how fast the tracking error
/// changes (0 at the first step of an episode and whenever the previous step had no reference).
pub struct DeviationRateL2 {
    key: RefKey,
    cols: Vec<usize>,
    /// `[N, C]` last step's deviation.
    prev: Vec<f32>,
    valid: Vec<bool>,
}
impl RewardTerm for DeviationRateL2 {
    fn snapshot(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("prev", &self.prev);
        w.put("valid", &self.valid);
    }
    fn restore(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        r.get("prev", &mut self.prev)?;
        r.get("valid", &mut self.valid)
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        let c = self.cols.len();
        for (e, o) in out.iter_mut().enumerate() {
            *o = 0.0;
            if !r.mask[e] {
                self.valid[e] = false;
                continue;
            }
            let x = robot_row(ctx.comps, self.key, e);
            let y = r.frames.row(self.key, e);
            let prev = &mut self.prev[e * c..(e + 1) * c];
            let mut sum = 0.0;
            for (p, &k) in prev.iter_mut().zip(&self.cols) {
                let dev = x[k] - y[k];
                sum += ((dev - *p) / ctx.dt).powi(2);
                *p = dev;
            }
            if self.valid[e] {
                *o = sum;
            }
            self.valid[e] = true;
        }
    }
    fn reset(&mut self, env_ids: &[usize]) {
        env_ids.iter().for_each(|&e| self.valid[e] = false);
    }
}

/// `sum_f [contact_f == ref_contact_f]`: one per foot whose contact state matches the
/// reference's.
pub struct FeetContactMatch;
impl RewardTerm for FeetContactMatch {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        let f = ctx.comps.contacts.feet.len();
        for (e, o) in out.iter_mut().enumerate() {
            *o = if r.mask[e] {
                let c = &ctx.comps.contacts.foot_contact[e * f..(e + 1) * f];
                let rc = r.frames.row(RefKey::FeetContact, e);
                c.iter()
                    .zip(rc)
                    .filter(|(a, b)| (**a != 0) == (**b > 0.5))
                    .count() as f32
            } else {
                0.0
            };
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DeviationParams {
    /// Largest allowed `|z - h_ref|` (m).
    #[serde(default)]
    max_height_error: Option<f32>,
    /// Largest allowed angle between the body-frame gravity directions of robot and
    /// reference (rad).
    #[serde(default)]
    max_gravity_angle: Option<f32>,
    /// Largest allowed horizontal distance (m) between the root and the reference root, which
    /// is re-integrated from the episode's reset state: a robot that stands while its reference
    /// walks away ends its episode (DeepMimic's early termination). Off when absent.
    #[serde(default)]
    max_position_error: Option<f32>,
}

/// Imitation-aware termination: the root is too far from the reference in height (or, with
/// `max_position_error`, horizontally), or its orientation relative to gravity is too far from
/// the reference's.
pub struct ReferenceDeviation {
    max_height: f32,
    max_angle: f32,
    max_position: Option<f32>,
}
impl TerminationTerm for ReferenceDeviation {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]) {
        let r = &ctx.env.reference;
        for (e, o) in out.iter_mut().enumerate() {
            if !r.mask[e] {
                *o = false;
                continue;
            }
            let z = ctx.comps.root.pos_w[3 * e + 2];
            let h = r.frames.row(RefKey::RootHeight, e)[0];
            let g = robot_row(ctx.comps, RefKey::ProjectedGravityB, e);
            let gr = r.frames.row(RefKey::ProjectedGravityB, e);
            let cos = (g[0] * gr[0] + g[1] * gr[1] + g[2] * gr[2]).clamp(-1.0, 1.0);
            let far = self.max_position.is_some_and(|m| {
                let p = &ctx.comps.root.pos_w[3 * e..3 * e + 2];
                let pr = r.frames.row(RefKey::RootPosW, e);
                (p[0] - pr[0]).hypot(p[1] - pr[1]) > m
            });
            *o = (z - h).abs() > self.max_height || cos.acos() > self.max_angle || far;
        }
    }
}

/// A `singular` reference ran out: the episode is cut (a time-out, so it is bootstrapped).
pub struct ReferenceEnded;
impl TerminationTerm for ReferenceEnded {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]) {
        let r = &ctx.env.reference;
        for (e, o) in out.iter_mut().enumerate() {
            *o = r.has_reference[e] && !r.mask[e];
        }
    }
    fn is_time_out(&self) -> bool {
        true
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyParams {
    key: String,
    #[serde(default)]
    joints: Vec<String>,
    #[serde(default)]
    links: Vec<String>,
}

/// The reference's `key` (selected columns) in an observation group, zero where the mask is
/// false; the same assignment the reference stream and the rewards use.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferenceActionParams {
    /// Look-ahead (s): the target is the reference joint position this far ahead, extrapolated
    /// with the reference joint velocity (it offsets part of the PD drives' lag).
    #[serde(default)]
    lead_s: f32,
}

/// The action whose joint target is the reference's joint position (`lead_s` ahead): the
/// "kinematic expert" of a fixed-base world, where replaying the reference through the PD drives
/// already tracks it (`play policy=reference`). Zero rows where there is no reference. Read by
/// the trainer's `reference_bc` loss, never by the policy.
pub struct ReferenceAction {
    lead_s: f32,
    inv_scale: f32,
    offset: Vec<f32>,
}
impl ObservationTerm for ReferenceAction {
    fn mirror(&self, m: &crate::term::Mirror) -> Option<Vec<(usize, f32)>> {
        // The default pose is left-right symmetric, so the offset mirrors onto itself.
        m.key_row(RefKey::DofPos)
    }
    fn dim(&self) -> usize {
        self.offset.len()
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        let d = self.offset.len();
        for (e, o) in out.chunks_exact_mut(d.max(1)).enumerate() {
            if !r.mask[e] {
                o.fill(0.0);
                continue;
            }
            let q = r.frames.row(RefKey::DofPos, e);
            if self.lead_s != 0.0 {
                let v = r.frames.row(RefKey::DofVel, e);
                for j in 0..d {
                    o[j] = (q[j] + self.lead_s * v[j] - self.offset[j]) * self.inv_scale;
                }
            } else {
                for j in 0..d {
                    o[j] = (q[j] - self.offset[j]) * self.inv_scale;
                }
            }
        }
    }
}

pub struct ReferenceKey {
    key: RefKey,
    cols: Vec<usize>,
}
impl ObservationTerm for ReferenceKey {
    fn mirror(&self, m: &crate::term::Mirror) -> Option<Vec<(usize, f32)>> {
        crate::term::Mirror::select(&m.key_row(self.key)?, &self.cols)
    }
    fn dim(&self) -> usize {
        self.cols.len()
    }
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let r = &ctx.env.reference;
        let c = self.cols.len();
        for (e, o) in out.chunks_exact_mut(c.max(1)).enumerate() {
            if r.mask[e] {
                let y = r.frames.row(self.key, e);
                for (o, &k) in o.iter_mut().zip(&self.cols) {
                    *o = y[k];
                }
            } else {
                o.fill(0.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::quat_from_yaw;
    use crate::testing::{Fixture, table};
    use approx::assert_relative_eq;

    fn reward(fx: &mut Fixture, name: &str, params: &str) -> Box<dyn RewardTerm> {
        let mut reg = Registry::new("reward");
        register_rewards(&mut reg);
        reg.build(name, &table(params), &mut fx.build()).unwrap()
    }

    fn eval(fx: &mut Fixture, name: &str, params: &str) -> Vec<f32> {
        let mut t = reward(fx, name, params);
        let mut out = vec![f32::NAN; fx.env.num_envs];
        t.compute(&fx.ctx(), &mut out);
        out
    }

    /// 2 envs, 2 DoFs, 3 links; env 0 has a reference, env 1 not.
    fn fixture() -> Fixture {
        let mut fx = Fixture::new(2, 2, 3);
        fx.env.reference.mask = vec![true, false];
        fx.env.reference.has_reference = vec![true, true];
        fx
    }

    #[test]
    fn tracking_kernels() {
        let mut fx = fixture();
        fx.comps.joints.pos = vec![0.1, 0.2, 5.0, 5.0];
        let f = &mut fx.env.reference.frames;
        f.row_mut(RefKey::DofPos, 0).copy_from_slice(&[0.0, 0.4]);
        f.row_mut(RefKey::RootHeight, 0)[0] = 1.0;
        f.row_mut(RefKey::LinkPosW, 0)[3..6].copy_from_slice(&[1.0, 0.3, 0.0]);
        fx.comps.root.pos_w[2] = 0.95;
        fx.comps.links.pos_w[3] = 1.0;
        // err = 0.01 + 0.04 = 0.05.
        let r = eval(&mut fx, "track_joint_pos_exp", "std = 0.5");
        assert_relative_eq!(r[0], (-0.2f32).exp(), epsilon = 1e-6);
        assert_eq!(r[1], 0.0); // no reference
        let r = eval(
            &mut fx,
            "track_joint_pos_exp",
            "std = 0.5\nreduce = \"mean\"",
        );
        assert_relative_eq!(r[0], (-0.1f32).exp(), epsilon = 1e-6);
        let r = eval(
            &mut fx,
            "track_joint_pos_exp",
            "std = 0.5\njoints = [\"j1\"]",
        );
        assert_relative_eq!(r[0], (-0.16f32).exp(), epsilon = 1e-6);
        // Sigma from a curriculum level.
        let id = fx.curriculum.declare("sigma", 0.5);
        let mut t = reward(&mut fx, "track_joint_pos_exp", "std_level = \"sigma\"");
        fx.env.curriculum = fx.curriculum.clone();
        fx.env.curriculum.set(id, 0.25);
        let mut out = [0.0; 2];
        t.compute(&fx.ctx(), &mut out);
        assert_relative_eq!(out[0], (-0.8f32).exp(), epsilon = 1e-6);
        let r = eval(&mut fx, "track_root_height_exp", "std = 0.1");
        assert_relative_eq!(r[0], (-0.25f32).exp(), epsilon = 1e-5);
        let r = eval(&mut fx, "track_link_pos_exp", "std = 0.3\nlinks = [\"l1\"]");
        assert_relative_eq!(r[0], (-1.0f32).exp(), epsilon = 1e-5);
        // Heading 0.25 rad off, the short way across the +-pi seam; root 0.3 m, 0.4 m off.
        fx.comps.root.quat_w[0..4].copy_from_slice(&quat_from_yaw(3.0));
        let f = &mut fx.env.reference.frames;
        f.row_mut(RefKey::RootQuatW, 0)
            .copy_from_slice(&quat_from_yaw(-3.033_185_3));
        f.row_mut(RefKey::RootPosW, 0)
            .copy_from_slice(&[0.3, 0.4, fx.comps.root.pos_w[2]]);
        fx.comps.root.pos_w[0..2].copy_from_slice(&[0.0, 0.0]);
        let r = eval(&mut fx, "track_heading_exp", "std = 0.5");
        assert_relative_eq!(r[0], (-0.25f32).exp(), epsilon = 1e-4);
        assert_eq!(r[1], 0.0);
        let r = eval(&mut fx, "root_pos_error", "");
        assert_relative_eq!(r[0], 0.5, epsilon = 1e-6);
        assert_eq!(r[1], 0.0);
    }

    #[test]
    fn orientation_rate_and_contact_terms() {
        let mut fx = fixture();
        let f = &mut fx.env.reference.frames;
        f.row_mut(RefKey::ProjectedGravityB, 0)
            .copy_from_slice(&[0.6, 0.0, -0.8]);
        f.row_mut(RefKey::LinkQuatW, 0)[8..12].copy_from_slice(&quat_from_yaw(0.3));
        f.row_mut(RefKey::FeetContact, 0)
            .copy_from_slice(&[1.0, 1.0]);
        fx.comps.contacts.foot_contact = vec![1, 0, 1, 1];
        let r = eval(&mut fx, "gravity_orientation_l2", "");
        assert_relative_eq!(r[0], 0.4, epsilon = 1e-6);
        assert_eq!(r[1], 0.0);
        let r = eval(&mut fx, "ee_orientation_l2", "links = [\"l2\"]");
        assert_relative_eq!(r[0], 0.09, epsilon = 1e-5);
        assert_eq!(eval(&mut fx, "feet_contact_match", ""), [1.0, 0.0]);
        // Deviation rate: 0 at the first step, then ((0.1 - 0) / 0.02)^2 = 25.
        let mut t = reward(&mut fx, "deviation_rate_l2", "key = \"dof_pos\"");
        let mut out = [0.0; 2];
        fx.comps.joints.pos[0..2].copy_from_slice(&[0.1, -0.2]);
        t.compute(&fx.ctx(), &mut out);
        assert_eq!(out, [0.0, 0.0]);
        fx.comps.joints.pos[0..2].copy_from_slice(&[0.2, -0.2]);
        t.compute(&fx.ctx(), &mut out);
        assert_relative_eq!(out[0], 25.0, epsilon = 1e-3);
        t.reset(&[0]);
        t.compute(&fx.ctx(), &mut out);
        assert_eq!(out[0], 0.0);
        let mut reg = Registry::new("reward");
        register_rewards(&mut reg);
        let e = reg
            .build(
                "deviation_rate_l2",
                &table("key = \"feet_phase\""),
                &mut fx.build(),
            )
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("no robot counterpart"), "{e}");
        let e = reg
            .build("track_joint_pos_exp", &table(""), &mut fx.build())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("exactly one of `std` and `std_level`"), "{e}");
    }

    #[test]
    fn imitation_terminations_and_reference_observation() {
        let mut fx = Fixture::new(4, 2, 3);
        fx.env.reference.mask = vec![true, true, true, false];
        fx.env.reference.has_reference = vec![true, true, true, true];
        for e in 0..4 {
            fx.env.reference.frames.row_mut(RefKey::RootHeight, e)[0] = 1.0;
            fx.comps.root.pos_w[3 * e + 2] = 1.0;
        }
        fx.comps.root.pos_w[5] = 0.7; // env 1: 0.3 m too low
        let t = 0.6f32; // env 2: tilted by 0.6 rad
        fx.comps.root.projected_gravity_b[6..9].copy_from_slice(&[t.sin(), 0.0, -t.cos()]);
        fx.comps.root.pos_w[11] = 0.0; // env 3: no reference, never checked
        let mut reg = Registry::new("termination");
        register_terminations(&mut reg);
        let p = "max_height_error = 0.2\nmax_gravity_angle = 0.5";
        let mut term = reg
            .build("reference_deviation", &table(p), &mut fx.build())
            .unwrap();
        let mut out = [false; 4];
        term.compute(&fx.ctx(), &mut out);
        assert_eq!(out, [false, true, true, false]);
        // Horizontal distance: env 0 0.5 m behind its reference root.
        for e in 0..4 {
            fx.env.reference.frames.row_mut(RefKey::RootPosW, e)[..2]
                .copy_from_slice(&fx.comps.root.pos_w[3 * e..3 * e + 2]);
        }
        fx.env.reference.frames.row_mut(RefKey::RootPosW, 0)[0] += 0.5;
        let far = |m: f32, fx: &mut Fixture| {
            let p = format!("max_position_error = {m}");
            let mut t = reg
                .build("reference_deviation", &table(&p), &mut fx.build())
                .unwrap();
            let mut out = [false; 4];
            t.compute(&fx.ctx(), &mut out);
            out
        };
        assert_eq!(far(0.4, &mut fx), [true, false, false, false]);
        assert_eq!(far(0.6, &mut fx), [false; 4]);
        let mut ended = reg
            .build("reference_ended", &table(""), &mut fx.build())
            .unwrap();
        ended.compute(&fx.ctx(), &mut out);
        assert_eq!(
            (out, ended.is_time_out()),
            ([false, false, false, true], true)
        );

        let mut reg = Registry::new("observation");
        register_observations(&mut reg);
        let p = "key = \"dof_pos\"\njoints = [\"j1\"]";
        let mut obs = reg
            .build("reference_key", &table(p), &mut fx.build())
            .unwrap();
        assert_eq!(obs.dim(), 1);
        for e in 0..4 {
            fx.env.reference.frames.row_mut(RefKey::DofPos, e)[1] = e as f32 + 0.5;
        }
        let mut out = [f32::NAN; 4];
        obs.compute(&fx.ctx(), &mut out);
        assert_eq!(out, [0.5, 1.5, 2.5, 0.0]);
    }

    #[test]
    fn reference_action_inverts_the_action_map() {
        let mut fx = fixture();
        fx.robot.q0 = vec![0.1, -0.2];
        let f = &mut fx.env.reference.frames;
        f.row_mut(RefKey::DofPos, 0).copy_from_slice(&[0.6, 0.3]);
        f.row_mut(RefKey::DofVel, 0).copy_from_slice(&[1.0, -2.0]);
        let mut reg = Registry::new("observation");
        register_observations(&mut reg);
        // Fixture action map: target = q0 + 0.5 a.
        let mut t = reg
            .build("reference_action", &table(""), &mut fx.build())
            .unwrap();
        let mut out = [f32::NAN; 4];
        t.compute(&fx.ctx(), &mut out);
        assert_eq!(out, [1.0, 1.0, 0.0, 0.0]); // env 1 has no reference
        let mut t = reg
            .build("reference_action", &table("lead_s = 0.1"), &mut fx.build())
            .unwrap();
        t.compute(&fx.ctx(), &mut out);
        assert_relative_eq!(out[0], 1.2, epsilon = 1e-6);
        assert_relative_eq!(out[1], 0.6, epsilon = 1e-6);
        let e = reg
            .build("reference_action", &table("lead = 0.1"), &mut fx.build())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("lead_s"), "{e}");
    }
}
