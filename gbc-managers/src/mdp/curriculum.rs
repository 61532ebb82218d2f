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
    r.register("std_levels", |p: StdLevelsParams, b| {
        if p.levels.is_empty() || p.levels.iter().any(|&s| !(s > 0.0 && s.is_finite())) {
            return Err(b.error("params.levels", "needs at least one level, each > 0"));
        }
        if !(p.threshold > 0.0 && p.threshold <= 1.0) {
            return Err(b.error(
                "params.threshold",
                format!("{} must be in (0, 1]", p.threshold),
            ));
        }
        let level = b.curriculum.declare(&p.level, p.levels[0]);
        Ok(Box::new(StdLevels {
            level,
            index: 0,
            since: None,
            p,
        }))
    });
    r.register("fall_rate_anneal", |p: FallRateParams, b| {
        let ok = p.min <= p.initial
            && p.window > 0
            && p.step >= 0.0
            && p.raise_above.is_none_or(|r| r >= p.fall_rate_threshold);
        super::physics_modifiers::check_unassisted_fraction(b, p.unassisted_fraction)?;
        if !ok {
            return Err(b.error(
                "params",
                "needs min <= initial, window >= 1, step >= 0, raise_above >= fall_rate_threshold",
            ));
        }
        if let Some(r) = p.release_at
            && !(r >= p.min && r < p.initial)
        {
            return Err(b.error(
                "params.release_at",
                format!("{r} must be in [min, initial) = [{}, {})", p.min, p.initial),
            ));
        }
        let level = b.curriculum.declare(&p.level, p.initial);
        Ok(Box::new(FallRateAnneal {
            level,
            episodes: 0,
            falls: 0,
            released: false,
            p,
        }))
    });
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StdLevelsParams {
    /// Level holding the current sigma (read by `std_level` of tracking rewards).
    level: String,
    /// Sigmas from loose to tight, e.g. `[0.5, 0.45, 0.42, 0.4, 0.35]`.
    levels: Vec<f32>,
    /// Reward term (instance name) whose normalized episode reward is watched.
    reward: String,
    /// Ratio of the normalized reward (mean / |weight|) to reach, e.g. 0.7.
    threshold: f32,
    /// Global control steps the ratio must stay above the threshold before the next level.
    #[serde(default)]
    sustain_steps: u64,
}

/// The standard-deviation curriculum (paper IV): each time the watched term's normalized
/// episode reward has stayed at or above `threshold` for `sustain_steps` control steps (every
/// reset batch in between above it), sigma moves to the next, tighter entry of `levels`.
pub struct StdLevels {
    level: LevelId,
    index: usize,
    /// Global step at which the ratio went (and stayed) above the threshold.
    since: Option<u64>,
    p: StdLevelsParams,
}
impl CurriculumTerm for StdLevels {
    fn update(&mut self, ctx: &CurriculumCtx, levels: &mut CurriculumState) {
        if ctx.env_ids.is_empty() {
            return;
        }
        let Some((_, ratio)) = ctx
            .episode_rewards_normalized
            .iter()
            .find(|(n, _)| *n == self.p.reward)
        else {
            return;
        };
        let now = ctx.env.episode.common_step;
        if *ratio < self.p.threshold {
            self.since = None;
            return;
        }
        let since = *self.since.get_or_insert(now);
        if now - since >= self.p.sustain_steps && self.index + 1 < self.p.levels.len() {
            self.index += 1;
            levels.set(self.level, self.p.levels[self.index]);
            self.since = None;
        }
    }
    fn state(&self) -> Vec<f64> {
        vec![self.index as f64, self.since.map_or(-1.0, |s| s as f64)]
    }
    fn load_state(&mut self, s: &[f64]) -> std::result::Result<(), String> {
        match *s {
            [i, since] if i >= 0.0 && (i as usize) < self.p.levels.len() && since >= -1.0 => {
                self.index = i as usize;
                self.since = (since >= 0.0).then_some(since as u64);
                Ok(())
            }
            _ => Err(format!(
                "expected [level index < {}, since step or -1], got {s:?}",
                self.p.levels.len()
            )),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FallRateParams {
    /// Level scaling the assist (read by `toddler_assist`'s `level`).
    level: String,
    #[serde(default = "one")]
    initial: f32,
    #[serde(default)]
    min: f32,
    /// Decrease per window whose fall rate is below the threshold.
    step: f32,
    /// Fraction of finished episodes that ended in a termination (not a time-out).
    fall_rate_threshold: f32,
    /// Finished episodes per evaluation.
    window: u32,
    /// Back-off: a window whose fall rate is above this raises the level by `step` again (up to
    /// `initial`). Without it one step too far is final: measured on H1-2 stage 2, the assist
    /// going 0.8 -> 0.7 took the mean episode length from 920 to 100 steps for the rest of the
    /// run. Off when absent.
    #[serde(default)]
    raise_above: Option<f32>,
    /// The `toddler_assist`'s `unassisted_fraction`: those envs' episodes are not counted.
    #[serde(default)]
    unassisted_fraction: f32,
    /// Letting go: a window with few falls at a level at or below this takes the level to `min`
    /// instead of one step down, and it stays there, falls or not (no back-off). Measured on
    /// H1-2 stage 2 (walking clips, docs/experiments.md section 4): policies annealed to 0.1-0.3
    /// fall within ~1 s without the assist and stop needing less of it, and once the assist is
    /// dropped they learn to walk without it. Off when absent.
    #[serde(default)]
    release_at: Option<f32>,
}

fn one() -> f32 {
    1.0
}

/// Anneals the toddler assist as falls decrease: over every `window` finished episodes (at
/// least one step long), if the
/// fraction that were terminated (fell) is below `fall_rate_threshold`, `level -= step`
/// (clamped at `min`); with `raise_above`, a fall rate above it steps back up (clamped at
/// `initial`).
pub struct FallRateAnneal {
    level: LevelId,
    episodes: u32,
    falls: u32,
    /// `release_at` was reached: the level stays at `min`.
    released: bool,
    p: FallRateParams,
}
impl CurriculumTerm for FallRateAnneal {
    fn update(&mut self, ctx: &CurriculumCtx, levels: &mut CurriculumState) {
        if self.released {
            levels.set(self.level, self.p.min);
            return;
        }
        for &e in ctx.env_ids {
            // The start-up reset (and any reset before a step) ends no episode: counted, the
            // 4,096 start-up resets of a large batch would anneal 0.3 before anything ran.
            if ctx.env.episode.length[e] == 0
                || super::physics_modifiers::unassisted_env(e, self.p.unassisted_fraction)
            {
                continue;
            }
            self.episodes += 1;
            self.falls += ctx.env.episode.terminated[e] as u32;
            if self.episodes >= self.p.window {
                let rate = self.falls as f32 / self.episodes as f32;
                if rate < self.p.fall_rate_threshold {
                    let now = levels.get(self.level);
                    // Mastered at or below `release_at` (the levels are sums of f32 steps,
                    // 0.3 - 0.1 = 0.19999993: a tolerance): let go instead of stepping down.
                    if self.p.release_at.is_some_and(|r| now <= r + 1e-4) {
                        self.released = true;
                        levels.set(self.level, self.p.min);
                        return;
                    }
                    levels.set(self.level, (now - self.p.step).max(self.p.min));
                } else if self.p.raise_above.is_some_and(|r| rate > r) {
                    let v = (levels.get(self.level) + self.p.step).min(self.p.initial);
                    levels.set(self.level, v);
                }
                self.episodes = 0;
                self.falls = 0;
            }
        }
    }
    fn state(&self) -> Vec<f64> {
        vec![
            self.episodes as f64,
            self.falls as f64,
            self.released as u8 as f64,
        ]
    }
    fn load_state(&mut self, s: &[f64]) -> std::result::Result<(), String> {
        // Checkpoints from before `release_at` hold [episodes, falls].
        let (e, f, r) = match *s {
            [e, f] => (e, f, 0.0),
            [e, f, r] => (e, f, r),
            _ => (-1.0, 0.0, 0.0),
        };
        if e >= 0.0 && f >= 0.0 && f <= e && e <= u32::MAX as f64 && (r == 0.0 || r == 1.0) {
            self.episodes = e as u32;
            self.falls = f as u32;
            self.released = r == 1.0;
            Ok(())
        } else {
            Err(format!(
                "expected [episodes, falls <= episodes, released 0 or 1], got {s:?}"
            ))
        }
    }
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
    fn std_levels_need_a_sustained_ratio() {
        let mut fx = Fixture::new(2, 2, 3);
        let mut reg = Registry::new("curriculum");
        register(&mut reg);
        let p = "level = \"sigma\"\nlevels = [0.5, 0.45, 0.42]\nreward = \"track\"\nthreshold = 0.7\nsustain_steps = 10";
        let mut term = reg.build("std_levels", &table(p), &mut fx.build()).unwrap();
        let id = fx.curriculum.id("sigma").unwrap();
        let mut levels = fx.curriculum.clone();
        assert_eq!(levels.get(id), 0.5);
        let ids = [0usize];
        // (global step, normalized reward, sigma after the update)
        for (step, ratio, want) in [
            (0u64, 0.8f32, 0.5f32),
            (5, 0.8, 0.5),
            (10, 0.8, 0.45), // above 0.7 for 10 steps
            (12, 0.6, 0.45), // dropped below: the clock restarts
            (15, 0.9, 0.45),
            (24, 0.9, 0.45),
            (25, 0.9, 0.42),
            (60, 0.9, 0.42), // last level
        ] {
            fx.env.episode.common_step = step;
            let norm = [("track".to_string(), ratio)];
            term.update(
                &CurriculumCtx {
                    env: &fx.env,
                    env_ids: &ids,
                    episode_rewards: &[],
                    episode_rewards_normalized: &norm,
                },
                &mut levels,
            );
            assert_eq!(levels.get(id), want, "step {step}");
        }
    }

    /// A `fall_rate_anneal` of level `assist` on 4 envs built from `params`: each call ends one
    /// episode (10 steps long) per env (`terminated` per env) and returns the level after it.
    fn fall_rate_windows(params: &str) -> impl FnMut([bool; 4]) -> f32 {
        let mut fx = Fixture::new(4, 2, 3);
        fx.env.episode.length = vec![10; 4];
        let mut reg = Registry::new("curriculum");
        register(&mut reg);
        let mut term = reg
            .build("fall_rate_anneal", &table(params), &mut fx.build())
            .unwrap();
        let id = fx.curriculum.id("assist").unwrap();
        let mut levels = fx.curriculum.clone();
        move |terminated| {
            fx.env.episode.terminated = terminated.to_vec();
            term.update(
                &CurriculumCtx {
                    env: &fx.env,
                    env_ids: &[0, 1, 2, 3],
                    episode_rewards: &[],
                    episode_rewards_normalized: &[],
                },
                &mut levels,
            );
            levels.get(id)
        }
    }

    #[test]
    fn fall_rate_anneal_steps_down_when_falls_are_rare() {
        let mut run = fall_rate_windows(
            "level = \"assist\"\nstep = 0.25\nfall_rate_threshold = 0.3\nwindow = 4",
        );
        assert_eq!(run([true, true, false, false]), 1.0); // 2 / 4 fell: no change
        assert_eq!(run([true, false, false, false]), 0.75); // 1 / 4 < 0.3
        for _ in 0..4 {
            run([false; 4]);
        }
        assert_eq!(run([false; 4]), 0.0); // clamped at min
    }

    #[test]
    fn fall_rate_anneal_backs_off_when_falls_return() {
        let mut run = fall_rate_windows(
            "level = \"assist\"\nstep = 0.25\nfall_rate_threshold = 0.3\nwindow = 4\nraise_above = 0.6",
        );
        run([false; 4]);
        assert_eq!(run([false; 4]), 0.5);
        assert_eq!(run([true, true, false, false]), 0.5); // 0.5: between the thresholds
        assert_eq!(run([true, true, true, false]), 0.75); // 0.75 > 0.6: back up
        for _ in 0..2 {
            run([true; 4]);
        }
        assert_eq!(run([true; 4]), 1.0); // clamped at initial
        // A back-off below the lowering threshold is refused.
        let e = fall_rate_error("raise_above = 0.2");
        assert!(e.contains("raise_above"), "{e}");
    }

    /// The error of a `fall_rate_anneal` whose params are valid but for `extra`.
    fn fall_rate_error(extra: &str) -> String {
        let mut fx = Fixture::new(4, 2, 3);
        let mut reg = Registry::new("curriculum");
        register(&mut reg);
        let bad =
            format!("level = \"a\"\nstep = 0.1\nfall_rate_threshold = 0.3\nwindow = 4\n{extra}");
        reg.build("fall_rate_anneal", &table(&bad), &mut fx.build())
            .err()
            .unwrap()
            .to_string()
    }

    #[test]
    fn fall_rate_anneal_lets_go_at_release_at() {
        let mut run = fall_rate_windows(
            "level = \"assist\"\nstep = 0.25\nfall_rate_threshold = 0.3\nwindow = 4\nraise_above = 0.6\nrelease_at = 0.5",
        );
        assert_eq!(run([false; 4]), 0.75);
        assert_eq!(run([false; 4]), 0.5); // a step down to release_at
        assert_eq!(run([true, true, false, false]), 0.5); // 2 / 4 fell: no change
        assert_eq!(run([false; 4]), 0.0); // mastered at release_at: straight to min
        // Released: every env falling does not bring the assist back.
        for _ in 0..3 {
            assert_eq!(run([true; 4]), 0.0);
        }
        for bad in ["release_at = 1.0", "release_at = -0.1"] {
            let e = fall_rate_error(bad);
            assert!(e.contains("params.release_at"), "{bad}: {e}");
        }
    }

    #[test]
    fn fall_rate_anneal_state_round_trips_the_release() {
        let p = "level = \"assist\"\nstep = 0.5\nfall_rate_threshold = 0.3\nwindow = 4\nrelease_at = 0.5";
        let mut fx = Fixture::new(4, 2, 3);
        let mut reg = Registry::new("curriculum");
        register(&mut reg);
        let mut a = reg
            .build("fall_rate_anneal", &table(p), &mut fx.build())
            .unwrap();
        let mut b = reg
            .build("fall_rate_anneal", &table(p), &mut fx.build())
            .unwrap();
        b.load_state(&[3.0, 1.0, 1.0]).unwrap();
        assert_eq!(b.state(), vec![3.0, 1.0, 1.0]);
        // A checkpoint from before the release flag.
        a.load_state(&[2.0, 1.0]).unwrap();
        assert_eq!(a.state(), vec![2.0, 1.0, 0.0]);
        assert!(a.load_state(&[2.0, 1.0, 0.5]).is_err());
        assert!(a.load_state(&[1.0, 2.0]).is_err());
    }

    #[test]
    fn fall_rate_anneal_does_not_count_the_unassisted_envs() {
        // With a fraction of 1/4, env 3 of 4 has no assist and its episodes are not counted:
        // each call fills the window of 3 with envs 0-2, and the level drops although env 3
        // fell.
        let mut run = fall_rate_windows(
            "level = \"assist\"\nstep = 0.25\nfall_rate_threshold = 0.3\nwindow = 3\nunassisted_fraction = 0.25",
        );
        assert_eq!(run([false, false, false, true]), 0.75);
        assert_eq!(run([true, false, false, true]), 0.75); // 1 / 3 >= 0.3
        let e = fall_rate_error("unassisted_fraction = 1.0");
        assert!(e.contains("params.unassisted_fraction"), "{e}");
    }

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
                episode_rewards_normalized: &[],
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
                episode_rewards_normalized: &[],
            },
            &mut levels,
        );
        assert_eq!(levels.get(cmd), 0.5);
        thr.update(
            &CurriculumCtx {
                env: &fx.env,
                env_ids: &ids,
                episode_rewards: &high,
                episode_rewards_normalized: &[],
            },
            &mut levels,
        );
        assert_eq!(levels.get(cmd), 0.75);
        thr.update(
            &CurriculumCtx {
                env: &fx.env,
                env_ids: &ids,
                episode_rewards: &high,
                episode_rewards_normalized: &[],
            },
            &mut levels,
        );
        assert_eq!(levels.get(cmd), 0.9); // clamped
    }
}
