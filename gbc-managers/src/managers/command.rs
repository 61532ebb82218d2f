//! CommandManager: the uniform base velocity command.
//!
//! Each env draws `(v_x, v_y, w_z)` uniformly from the ranges (times the optional curriculum
//! level) and keeps it for a duration drawn from `resampling_time_range`; with probability
//! `rel_standing_envs` the draw is the zero command instead (standing envs).
//!
//! With a reference (`[reference] override_commands`, the default), the envs whose reference is
//! available get the reference's body-frame `[v_x, v_y, w_z]` as their command every step
//! instead ([`crate::reference::ReferenceObservationManager::override_commands`], run right
//! after this manager in the commands stage); the envs without a reference keep the drawn
//! commands.

use gbc_core::Result;

use crate::components::{EnvState, LevelId};
use crate::config::VelocityCommandCfg;
use crate::rng::EnvRngs;
use crate::term::BuildCtx;

pub struct CommandManager {
    cfg: VelocityCommandCfg,
    level: Option<LevelId>,
    rngs: EnvRngs,
}

impl CommandManager {
    pub fn build(cfg: &VelocityCommandCfg, b: &mut BuildCtx) -> Result<Self> {
        b.field = "commands.base_velocity".into();
        for (name, [lo, hi]) in [
            ("resampling_time_range", cfg.resampling_time_range),
            ("lin_vel_x", cfg.lin_vel_x),
            ("lin_vel_y", cfg.lin_vel_y),
            ("ang_vel_z", cfg.ang_vel_z),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(b.error(name, format!("[{lo}, {hi}] must be finite with min <= max")));
            }
        }
        if cfg.resampling_time_range[0] <= 0.0 {
            return Err(b.error("resampling_time_range", "must be > 0"));
        }
        if !(0.0..=1.0).contains(&cfg.rel_standing_envs) {
            return Err(b.error("rel_standing_envs", "must be in [0, 1]"));
        }
        let level = match &cfg.range_level {
            Some(l) => Some(b.level(l)?),
            None => None,
        };
        Ok(CommandManager {
            cfg: cfg.clone(),
            level,
            rngs: EnvRngs::new(b.num_envs, b.seed, "commands.base_velocity"),
        })
    }

    fn resample(&mut self, env: &mut EnvState, e: usize) {
        let c = &self.cfg;
        let [tlo, thi] = c.resampling_time_range;
        env.commands.time_left[e] = self.rngs.uniform(e, tlo, thi);
        let k = self.level.map_or(1.0, |l| env.curriculum.get(l));
        let standing = self.rngs.bernoulli(e, c.rel_standing_envs);
        env.commands.standing[e] = standing;
        let v = &mut env.commands.vel[3 * e..3 * e + 3];
        for (i, [lo, hi]) in [c.lin_vel_x, c.lin_vel_y, c.ang_vel_z]
            .into_iter()
            .enumerate()
        {
            let x = self.rngs.uniform(e, lo, hi) * k;
            v[i] = if standing { 0.0 } else { x };
        }
    }

    /// Advances the timers by `dt` and resamples the envs whose command expired.
    pub fn compute(&mut self, env: &mut EnvState, dt: f32) {
        for e in 0..env.num_envs {
            env.commands.time_left[e] -= dt;
            if env.commands.time_left[e] <= 0.0 {
                self.resample(env, e);
            }
        }
    }

    /// New commands for the envs being reset.
    pub fn reset(&mut self, env: &mut EnvState, env_ids: &[usize]) {
        for &e in env_ids {
            self.resample(env, e);
        }
    }
}

/// Exact resume: the resampling streams (the commands and their timers are in `EnvState`).
impl gbc_core::snapshot::Stateful for CommandManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        r.get("rng", &mut self.rngs)
    }
}
