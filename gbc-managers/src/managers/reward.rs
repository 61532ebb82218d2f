//! RewardManager: `r = sum_i w_i * dt * r_i`.
//!
//! As in Isaac Lab, each weight is multiplied by the control step `dt`, so a weight is a reward
//! *rate* (per second) and the return over an episode does not change with the control
//! frequency. Terms whose effective weight is zero are not computed. Per-term episode sums are
//! kept for logging: on reset, `Episode_Reward/{name}` is the mean over the reset envs of the
//! episode sum divided by the episode length limit in seconds.

use gbc_core::Result;

use crate::components::{CurriculumState, LevelId};
use crate::config::{MetricEnvs, RewardTermCfg};
use crate::registry::Registry;
use crate::term::{BuildCtx, RewardTerm, TermCtx};

pub struct RewardManager {
    names: Vec<String>,
    terms: Vec<Box<dyn RewardTerm>>,
    weights: Vec<f32>,
    weight_levels: Vec<Option<LevelId>>,
    /// The envs each term rewards (`None`: all).
    envs: Vec<Option<MetricEnvs>>,
    num_envs: usize,
    /// `[N]` scratch for one term's unweighted value.
    scratch: Vec<f32>,
    /// `[N]` total reward of the step.
    reward: Vec<f32>,
    /// `[T, N]` weighted value of each term this step.
    step_values: Vec<f32>,
    /// `[T, N]` episode sums of the weighted values.
    episode_sums: Vec<f32>,
    /// `(name, mean)` per term, written on reset.
    episode_means: Vec<(String, f32)>,
    /// `(name, mean / |weight|)` per term, written on reset.
    episode_normalized: Vec<(String, f32)>,
    non_finite: Vec<u64>,
}

impl RewardManager {
    pub fn build(
        cfgs: &[RewardTermCfg],
        registry: &Registry<dyn RewardTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let n = b.num_envs;
        let (mut names, mut terms, mut weights, mut levels) = (vec![], vec![], vec![], vec![]);
        let mut envs = vec![];
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("rewards[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.term.clone());
            if names.contains(&name) {
                return Err(b.error("name", format!("duplicate reward name `{name}`")));
            }
            if !c.weight.is_finite() {
                return Err(b.error("weight", format!("{} is not finite", c.weight)));
            }
            let level = match &c.weight_level {
                Some(l) => Some(b.level(l)?),
                None => None,
            };
            terms.push(registry.build(&c.term, &c.params, b)?);
            names.push(name);
            weights.push(c.weight);
            levels.push(level);
            envs.push(c.envs);
        }
        let t = names.len();
        Ok(RewardManager {
            episode_means: names.iter().map(|n| (n.clone(), 0.0)).collect(),
            episode_normalized: names.iter().map(|n| (n.clone(), 0.0)).collect(),
            names,
            terms,
            weights,
            weight_levels: levels,
            envs,
            num_envs: n,
            scratch: vec![0.0; n],
            reward: vec![0.0; n],
            step_values: vec![0.0; t * n],
            episode_sums: vec![0.0; t * n],
            non_finite: vec![0; t],
        })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    fn effective_weight(&self, t: usize, levels: &CurriculumState) -> f32 {
        self.weights[t] * self.weight_levels[t].map_or(1.0, |l| levels.get(l))
    }

    /// Computes the step reward `[N]`. A non-finite term value counts as 0 and is logged (the
    /// count is in [`RewardManager::non_finite_counts`]), so one bad env cannot poison the batch.
    /// `has_reference_stream`: the task has one (else `envs = "no_reference"` rewards none and
    /// `"reference"` every env, as for metrics).
    pub fn compute(&mut self, ctx: &TermCtx, has_reference_stream: bool) -> &[f32] {
        let n = self.num_envs;
        let mask = &ctx.env.reference.mask;
        self.reward.fill(0.0);
        for t in 0..self.terms.len() {
            let w = self.effective_weight(t, &ctx.env.curriculum) * ctx.dt;
            let values = &mut self.step_values[t * n..(t + 1) * n];
            if w == 0.0 {
                values.fill(0.0);
                continue;
            }
            self.terms[t].compute(ctx, &mut self.scratch);
            let sums = &mut self.episode_sums[t * n..(t + 1) * n];
            let mut bad = 0u64;
            if let Some(over) = self.envs[t] {
                for (e, x) in self.scratch.iter_mut().enumerate() {
                    let has = mask.get(e).copied().unwrap_or(false);
                    if !over.includes(has, has_reference_stream) {
                        *x = 0.0;
                    }
                }
            }
            for e in 0..n {
                let mut v = self.scratch[e] * w;
                if !v.is_finite() {
                    bad += 1;
                    v = 0.0;
                }
                values[e] = v;
                sums[e] += v;
                self.reward[e] += v;
            }
            if bad > 0 {
                self.non_finite[t] += bad;
                tracing::warn!(term = %self.names[t], envs = bad, "non-finite reward term value set to 0");
            }
        }
        &self.reward
    }

    pub fn reward(&self) -> &[f32] {
        &self.reward
    }

    /// `[N]` weighted value of term `t` this step.
    pub fn step_values(&self, t: usize) -> &[f32] {
        &self.step_values[t * self.num_envs..(t + 1) * self.num_envs]
    }

    /// `[N]` episode sum of term `t`.
    pub fn episode_sums(&self, t: usize) -> &[f32] {
        &self.episode_sums[t * self.num_envs..(t + 1) * self.num_envs]
    }

    /// Writes the per-term mean episode reward of `env_ids` (per second of the episode limit)
    /// into [`RewardManager::episode_means`], then zeroes their sums and resets the terms.
    pub fn reset(&mut self, env_ids: &[usize], max_episode_length_s: f32) {
        let n = self.num_envs;
        for t in 0..self.terms.len() {
            let sums = &mut self.episode_sums[t * n..(t + 1) * n];
            if !env_ids.is_empty() {
                let total: f32 = env_ids.iter().map(|&e| sums[e]).sum();
                let mean = total / env_ids.len() as f32 / max_episode_length_s;
                self.episode_means[t].1 = mean;
                let w = self.weights[t].abs();
                self.episode_normalized[t].1 = if w > 0.0 { mean / w } else { 0.0 };
            }
            env_ids.iter().for_each(|&e| sums[e] = 0.0);
            self.terms[t].reset(env_ids);
        }
    }

    /// `(name, mean episode reward)` of the envs of the last reset (`Episode_Reward/{name}`).
    pub fn episode_means(&self) -> &[(String, f32)] {
        &self.episode_means
    }

    /// [`RewardManager::episode_means`] divided by each term's `|weight|` (its base weight,
    /// without a `weight_level`): an exp-kernel term scores 1 for perfect tracking over a
    /// full-length episode.
    pub fn episode_means_normalized(&self) -> &[(String, f32)] {
        &self.episode_normalized
    }

    pub fn non_finite_counts(&self) -> impl Iterator<Item = (&str, u64)> {
        self.names
            .iter()
            .map(String::as_str)
            .zip(self.non_finite.iter().copied())
    }
}

/// Exact resume: this step's rewards, the episode sums and the last episode statistics, and
/// each term's own state under `term.<name>`.
impl gbc_core::snapshot::Stateful for RewardManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("reward", &self.reward);
        w.put("step_values", &self.step_values);
        w.put("episode_sums", &self.episode_sums);
        w.put("episode_means", &self.episode_means);
        w.put("episode_normalized", &self.episode_normalized);
        w.put("non_finite", &self.non_finite);
        for (n, t) in self.names.iter().zip(&self.terms) {
            t.snapshot(&mut w.scope(&format!("term.{n}")));
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        r.get("reward", &mut self.reward)?;
        r.get("step_values", &mut self.step_values)?;
        r.get("episode_sums", &mut self.episode_sums)?;
        r.get("episode_means", &mut self.episode_means)?;
        r.get("episode_normalized", &mut self.episode_normalized)?;
        r.get("non_finite", &mut self.non_finite)?;
        for (n, t) in self.names.iter().zip(self.terms.iter_mut()) {
            t.restore(&mut r.scope(&format!("term.{n}")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    #[test]
    fn rewards_only_their_envs() {
        let mut fx = Fixture::new(2, 2, 3);
        // Command errors: 1 m/s for env 0 (has a reference), 3 m/s for env 1 (none).
        fx.env.commands.vel = vec![1.0, 0.0, 0.0, 3.0, 0.0, 0.0];
        fx.comps.root.lin_vel_b = vec![0.0; 6];
        fx.env.reference.mask = vec![true, false];
        let mut reg = Registry::<dyn RewardTerm>::new("reward");
        crate::mdp::rewards::register(&mut reg);
        let cfg = |name: &str, envs: Option<MetricEnvs>| RewardTermCfg {
            term: "lin_vel_xy_command_error".into(),
            name: Some(name.into()),
            weight: 1.0,
            weight_level: None,
            envs,
            params: table(""),
        };
        let cfgs = [
            cfg("all", None),
            cfg("masked", Some(MetricEnvs::NoReference)),
            cfg("ref", Some(MetricEnvs::Reference)),
        ];
        let mut m = RewardManager::build(&cfgs, &reg, &mut fx.build()).unwrap();
        let dt = fx.ctx().dt;
        let r = m.compute(&fx.ctx(), true).to_vec();
        assert!(
            (r[0] - 2.0 * dt).abs() < 1e-6 && (r[1] - 6.0 * dt).abs() < 1e-6,
            "{r:?}"
        );
        assert_eq!(m.step_values(1), [0.0, 3.0 * dt]);
        assert_eq!(m.step_values(2), [dt, 0.0]);
        // Without a reference stream `no_reference` rewards nobody, `reference` everybody.
        m.compute(&fx.ctx(), false);
        assert_eq!(m.step_values(1), [0.0, 0.0]);
        assert_eq!(m.step_values(2), [dt, 3.0 * dt]);
    }
}
