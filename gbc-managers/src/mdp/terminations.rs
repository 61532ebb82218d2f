//! Termination terms.

use serde::Deserialize;

use super::NoParams;
use crate::registry::Registry;
use crate::term::{TermCtx, TerminationTerm};

pub fn register(r: &mut Registry<dyn TerminationTerm>) {
    r.register("time_out", |_: NoParams, _| Ok(Box::new(TimeOut)));
    r.register("base_height_below", |p: HeightParams, _| {
        Ok(Box::new(BaseHeightBelow {
            min_height: p.min_height,
        }))
    });
    r.register("bad_orientation", |p: OrientationParams, b| {
        if !(p.limit_angle > 0.0 && p.limit_angle <= std::f32::consts::PI) {
            return Err(b.error(
                "params.limit_angle",
                format!("{} must be in (0, pi]", p.limit_angle),
            ));
        }
        Ok(Box::new(BadOrientation {
            limit_angle: p.limit_angle,
        }))
    });
    r.register("illegal_contact", |p: ContactParams, b| {
        Ok(Box::new(IllegalContact {
            links: b.select_links(&p.links)?,
            threshold: p.threshold,
        }))
    });
}

/// Time-out: `episode_length >= max_episode_length` (truncation).
pub struct TimeOut;
impl TerminationTerm for TimeOut {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]) {
        let max = ctx.env.episode.max_length;
        for (o, &l) in out.iter_mut().zip(&ctx.env.episode.length) {
            *o = l >= max;
        }
    }
    fn is_time_out(&self) -> bool {
        true
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HeightParams {
    min_height: f32,
}

/// Root height `z < min_height` (world frame, flat ground).
pub struct BaseHeightBelow {
    min_height: f32,
}
impl TerminationTerm for BaseHeightBelow {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]) {
        for (e, o) in out.iter_mut().enumerate() {
            *o = ctx.comps.root.pos_w[3 * e + 2] < self.min_height;
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OrientationParams {
    /// Largest allowed tilt of the base z axis from the world z axis (rad).
    limit_angle: f32,
}

/// Tilt `acos(-g_z) > limit_angle`, `g` the gravity direction in the body frame.
pub struct BadOrientation {
    limit_angle: f32,
}
impl TerminationTerm for BadOrientation {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]) {
        for (e, o) in out.iter_mut().enumerate() {
            let gz = ctx.comps.root.projected_gravity_b[3 * e + 2];
            *o = (-gz).clamp(-1.0, 1.0).acos() > self.limit_angle;
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ContactParams {
    /// Full-match regexes over link names.
    links: Vec<String>,
    /// Contact force norm above which the contact is illegal (N).
    threshold: f32,
}

/// Any of `links` carries a contact force `> threshold` (e.g. the torso touching the ground).
pub struct IllegalContact {
    links: Vec<usize>,
    threshold: f32,
}
impl TerminationTerm for IllegalContact {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]) {
        let l = ctx.comps.num_links;
        for (e, o) in out.iter_mut().enumerate() {
            let f = &ctx.comps.contacts.force_norm[e * l..(e + 1) * l];
            *o = self.links.iter().any(|&k| f[k] > self.threshold);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    fn eval(fx: &mut Fixture, name: &str, params: &str) -> (Vec<bool>, bool) {
        let mut reg = Registry::new("termination");
        register(&mut reg);
        let mut term = reg.build(name, &table(params), &mut fx.build()).unwrap();
        let mut out = vec![false; fx.env.num_envs];
        term.compute(&fx.ctx(), &mut out);
        (out, term.is_time_out())
    }

    #[test]
    fn known_answers() {
        let mut fx = Fixture::new(3, 2, 3);
        fx.env.episode.max_length = 10;
        fx.env.episode.length = vec![9, 10, 11];
        assert_eq!(
            eval(&mut fx, "time_out", ""),
            (vec![false, true, true], true)
        );
        fx.comps.root.pos_w = vec![0.0, 0.0, 0.5, 0.0, 0.0, 0.29, 0.0, 0.0, 0.3];
        assert_eq!(
            eval(&mut fx, "base_height_below", "min_height = 0.3").0,
            [false, true, false]
        );
        // Tilts: 0, 60 deg (g = [sin60, 0, -cos60]), 180 deg (upside down).
        let s = 3f32.sqrt() / 2.0;
        fx.comps.root.projected_gravity_b = vec![0.0, 0.0, -1.0, s, 0.0, -0.5, 0.0, 0.0, 1.0];
        let (bad, timeout) = eval(&mut fx, "bad_orientation", "limit_angle = 1.0");
        assert_eq!((bad, timeout), (vec![false, true, true], false));
        assert_eq!(
            eval(&mut fx, "bad_orientation", "limit_angle = 1.1").0,
            [false, false, true]
        );
        // force_norm [3 envs, 3 links]: base touches in env 1, l1 in env 2.
        fx.comps.contacts.force_norm = vec![0.5, 100.0, 0.0, 2.0, 0.0, 0.0, 0.0, 50.0, 0.0];
        let p = "links = [\"base\"]\nthreshold = 1.0";
        assert_eq!(eval(&mut fx, "illegal_contact", p).0, [false, true, false]);
        let p = "links = [\"base\", \"l1\"]\nthreshold = 60.0";
        assert_eq!(eval(&mut fx, "illegal_contact", p).0, [true, false, false]);
    }
}
