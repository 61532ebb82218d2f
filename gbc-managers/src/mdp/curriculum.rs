//! Curriculum terms: each drives one named level of [`CurriculumState`]; other terms read the
//! level through the `LevelId` they resolved by name when built (e.g. the velocity command's
//! `range_level` scales its ranges, a reward's `weight_level` scales its weight).

use serde::Deserialize;

use crate::components::{CurriculumState, LevelId};
use crate::registry::Registry;
use crate::term::{CurriculumCtx, CurriculumTerm};

pub fn register(r: &mut Registry<dyn CurriculumTerm>) {
    r.register("linear_ramp", |p: RampParams, b| {
        if p.end_step <= p.start_step {
            return Err(b.error("params.end_step", "must be > start_step"));
        }
        let level = b.curriculum.declare(&p.level, p.start_value);
        Ok(Box::new(LinearRamp { level, p }))
    });
    r.register("reward_threshold_step", |p: ThresholdParams, b| {
        if !(p.min <= p.initial && p.initial <= p.max) {
            return Err(b.error("params.initial", "must be in [min, max]"));
        }
        let level = b.curriculum.declare(&p.level, p.initial);
        Ok(Box::new(RewardThresholdStep { level, p }))
    });
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RampParams {
    level: String,
    start_value: f32,
    end_value: f32,
    start_step: u64,
    end_step: u64,
}

/// Level moves linearly from `start_value` to `end_value` between the global control steps
/// `start_step` and `end_step`, constant outside.
pub struct LinearRamp {
    level: LevelId,
    p: RampParams,
}
impl CurriculumTerm for LinearRamp {
    fn update(&mut self, ctx: &CurriculumCtx, levels: &mut CurriculumState) {
        let s = ctx
            .env
            .episode
            .common_step
            .clamp(self.p.start_step, self.p.end_step);
        let t = (s - self.p.start_step) as f32 / (self.p.end_step - self.p.start_step) as f32;
        levels.set(
            self.level,
            self.p.start_value + t * (self.p.end_value - self.p.start_value),
        );
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ThresholdParams {
    level: String,
    initial: f32,
    /// Reward term (instance name) whose mean episode reward is compared.
    reward: String,
    /// Step up when that mean (per second of episode, as the RewardManager reports it) exceeds
    /// this.
    threshold: f32,
    step: f32,
    min: f32,
    max: f32,
}

/// When envs finish an episode and their mean episode reward of `reward` exceeds `threshold`,
/// `level += step`, clamped to `[min, max]` (Isaac Lab's command-range curriculum).
pub struct RewardThresholdStep {
    level: LevelId,
    p: ThresholdParams,
}
impl CurriculumTerm for RewardThresholdStep {
    fn update(&mut self, ctx: &CurriculumCtx, levels: &mut CurriculumState) {
        if ctx.env_ids.is_empty() {
            return;
        }
        let Some((_, mean)) = ctx
            .episode_rewards
            .iter()
            .find(|(n, _)| *n == self.p.reward)
        else {
            return;
        };
        if *mean > self.p.threshold {
            let v = (levels.get(self.level) + self.p.step).clamp(self.p.min, self.p.max);
            levels.set(self.level, v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    #[test]
    fn ramp_and_threshold() {
        let mut fx = Fixture::new(2, 2, 3);
        let mut reg = Registry::new("curriculum");
        register(&mut reg);
        let p = "level = \"push\"\nstart_value = 0.0\nend_value = 2.0\nstart_step = 100\nend_step = 300";
        let mut ramp = reg
            .build("linear_ramp", &table(p), &mut fx.build())
            .unwrap();
        let p = "level = \"cmd\"\ninitial = 0.5\nreward = \"track\"\nthreshold = 0.8\nstep = 0.25\nmin = 0.0\nmax = 0.9";
        let mut thr = reg
            .build("reward_threshold_step", &table(p), &mut fx.build())
            .unwrap();
        let (push, cmd) = (
            fx.curriculum.id("push").unwrap(),
            fx.curriculum.id("cmd").unwrap(),
        );
        let mut levels = fx.curriculum.clone();
        for (step, want) in [(0u64, 0.0f32), (200, 1.0), (250, 1.5), (1000, 2.0)] {
            fx.env.episode.common_step = step;
            let ctx = CurriculumCtx {
                env: &fx.env,
                env_ids: &[],
                episode_rewards: &[],
            };
            ramp.update(&ctx, &mut levels);
            assert_eq!(levels.get(push), want);
        }
        let low = [("track".to_string(), 0.7)];
        let high = [("track".to_string(), 0.9)];
        let ids = [0usize];
        thr.update(
            &CurriculumCtx {
                env: &fx.env,
                env_ids: &ids,
                episode_rewards: &low,
            },
            &mut levels,
        );
        assert_eq!(levels.get(cmd), 0.5);
        thr.update(
            &CurriculumCtx {
                env: &fx.env,
                env_ids: &ids,
                episode_rewards: &high,
            },
            &mut levels,
        );
        assert_eq!(levels.get(cmd), 0.75);
        thr.update(
            &CurriculumCtx {
                env: &fx.env,
                env_ids: &ids,
                episode_rewards: &high,
            },
            &mut levels,
        );
        assert_eq!(levels.get(cmd), 0.9); // clamped
    }
}
