//! Rollout storage `[T, N, ...]` and generalized advantage estimation (rsl_rl semantics).

use gbc_core::vec_env::{ObservationSpec, Observations, ReferenceObservation};
use tch::{Device, Kind, Tensor};

use crate::rng::TrainerRng;

/// Time-out bootstrapping (rsl_rl): an episode cut by the time limit still had a future, so the
/// value the critic gave the state the action was taken in, `V(s_t)`, stands in for the missing
/// tail: `r_t + gamma * V(s_t)` where `truncated & !terminated`. (rsl_rl uses `V(s_t)` rather
/// than the value of the final state because the auto-reset env no longer returns that state.)
/// The step is then stored as done, so GAE does not look past it.
pub fn bootstrap_time_outs(
    rewards: &Tensor,
    values: &Tensor,
    terminated: &Tensor,
    truncated: &Tensor,
    gamma: f64,
) -> Tensor {
    let time_out = truncated
        .logical_and(&terminated.logical_not())
        .to_kind(Kind::Float);
    rewards + values * time_out * gamma
}

/// GAE(`gamma`, `lambda`) over `[T, N]` tensors. `dones[t]` marks that the episode ended with
/// step `t` (termination or time-out), so neither the TD target nor the advantage recursion
/// reaches into `t + 1`. `last_values` `[N]` is the critic's value of the observation after the
/// last stored step.
///
/// `delta_t = r_t + gamma (1 - d_t) V_{t+1} - V_t`,
/// `A_t = delta_t + gamma lambda (1 - d_t) A_{t+1}`, `R_t = A_t + V_t`.
/// Returns `(returns, advantages)`, both `[T, N]`, advantages not normalized.
pub fn compute_gae(
    rewards: &Tensor,
    values: &Tensor,
    dones: &Tensor,
    last_values: &Tensor,
    gamma: f64,
    lam: f64,
) -> (Tensor, Tensor) {
    let t_len = rewards.size()[0];
    let returns = Tensor::zeros_like(rewards);
    let not_done = dones.to_kind(Kind::Float).neg() + 1.0;
    let mut advantage = Tensor::zeros_like(last_values);
    for t in (0..t_len).rev() {
        let next_values = if t == t_len - 1 {
            last_values.shallow_clone()
        } else {
            values.get(t + 1)
        };
        let nd = not_done.get(t);
        let v = values.get(t);
        let delta = rewards.get(t) + &nd * &next_values * gamma - &v;
        advantage = delta + &nd * &advantage * (gamma * lam);
        returns.get(t).copy_(&(&advantage + &v));
    }
    let advantages = &returns - values;
    (returns, advantages)
}

/// `(x - mean) / (std + 1e-8)` over all elements, `std` unbiased (as rsl_rl / torch.std).
pub fn normalize_advantages(adv: &Tensor) -> Tensor {
    (adv - adv.mean(Kind::Float)) / (adv.std(true) + 1e-8)
}

/// One step of all environments, as the rollout records it (the observations the action was
/// taken in go in separately, through [`RolloutStorage::record_observations`], before the
/// environment steps and may overwrite its buffers).
pub struct Transition<'a> {
    pub actions: &'a Tensor,
    /// `[N]` rewards, time-out bootstrapping already applied.
    pub rewards: &'a Tensor,
    /// `[N]` episode ended (terminated or truncated).
    pub dones: &'a Tensor,
    pub values: &'a Tensor,
    pub log_prob: &'a Tensor,
    pub mean: &'a Tensor,
    pub std: &'a Tensor,
}

/// A mini-batch of flattened transitions.
pub struct MiniBatch {
    pub obs: Observations,
    pub actions: Tensor,
    /// Critic values at collection time (for the clipped value loss).
    pub values: Tensor,
    pub advantages: Tensor,
    pub returns: Tensor,
    pub old_log_prob: Tensor,
    pub old_mean: Tensor,
    pub old_std: Tensor,
}

impl MiniBatch {
    /// Rows `start .. start + len` (views): one shard of a data-parallel update.
    pub fn narrow(&self, start: i64, len: i64) -> Self {
        let n = |t: &Tensor| t.narrow(0, start, len);
        Self {
            obs: self.obs.narrow(start, len),
            actions: n(&self.actions),
            values: n(&self.values),
            advantages: n(&self.advantages),
            returns: n(&self.returns),
            old_log_prob: n(&self.old_log_prob),
            old_mean: n(&self.old_mean),
            old_std: n(&self.old_std),
        }
    }
}

/// Preallocated `[T, N, ...]` buffers for one rollout.
pub struct RolloutStorage {
    pub num_steps: usize,
    pub num_envs: usize,
    pub obs: Vec<(String, Tensor)>,
    pub reference: Option<(Tensor, Tensor)>,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub dones: Tensor,
    pub values: Tensor,
    pub log_probs: Tensor,
    pub means: Tensor,
    pub stds: Tensor,
    pub returns: Tensor,
    pub advantages: Tensor,
    step: usize,
    obs_recorded: bool,
}

impl RolloutStorage {
    pub fn new(
        spec: &ObservationSpec,
        num_envs: usize,
        num_steps: usize,
        num_actions: usize,
    ) -> Self {
        let (t, n, a) = (num_steps as i64, num_envs as i64, num_actions as i64);
        let f = (Kind::Float, Device::Cpu);
        let obs = spec
            .groups
            .iter()
            .map(|g| (g.name.clone(), Tensor::zeros([t, n, g.dim as i64], f)))
            .collect();
        let reference = spec.reference_dim.map(|d| {
            (
                Tensor::zeros([t, n, d as i64], f),
                Tensor::zeros([t, n], (Kind::Bool, Device::Cpu)),
            )
        });
        Self {
            num_steps,
            num_envs,
            obs,
            reference,
            actions: Tensor::zeros([t, n, a], f),
            rewards: Tensor::zeros([t, n], f),
            dones: Tensor::zeros([t, n], f),
            values: Tensor::zeros([t, n], f),
            log_probs: Tensor::zeros([t, n], f),
            means: Tensor::zeros([t, n, a], f),
            stds: Tensor::zeros([t, n, a], f),
            returns: Tensor::zeros([t, n], f),
            advantages: Tensor::zeros([t, n], f),
            step: 0,
            obs_recorded: false,
        }
    }

    pub fn step(&self) -> usize {
        self.step
    }

    pub fn is_full(&self) -> bool {
        self.step == self.num_steps
    }

    pub fn clear(&mut self) {
        self.step = 0;
        self.obs_recorded = false;
    }

    /// Copies the observations of the current step into slot `step`. Call it before
    /// `env.step`: an environment may write its next observations into the same buffers.
    pub fn record_observations(&mut self, obs: &Observations) -> crate::Result<()> {
        if self.step >= self.num_steps {
            return Err(crate::RlError::config(
                "num_steps_per_env",
                "rollout storage overflow",
            ));
        }
        let s = self.step as i64;
        tch::no_grad(|| -> crate::Result<()> {
            for (name, buf) in &self.obs {
                buf.get(s).copy_(obs.require(name)?);
            }
            if let Some((r, m)) = &self.reference {
                let src = obs.reference.as_ref().ok_or_else(|| {
                    crate::RlError::config(
                        "reference",
                        "the env declared a reference stream but sent none",
                    )
                })?;
                r.get(s).copy_(&src.obs);
                m.get(s).copy_(&src.mask);
            }
            Ok(())
        })?;
        self.obs_recorded = true;
        Ok(())
    }

    /// Completes slot `step` (whose observations [`Self::record_observations`] stored) and
    /// advances.
    pub fn add_transition(&mut self, tr: &Transition<'_>) -> crate::Result<()> {
        if self.step >= self.num_steps {
            return Err(crate::RlError::config(
                "num_steps_per_env",
                "rollout storage overflow",
            ));
        }
        if !self.obs_recorded {
            return Err(crate::RlError::config(
                "rollout",
                "add_transition before record_observations for this step",
            ));
        }
        let s = self.step as i64;
        tch::no_grad(|| {
            self.actions.get(s).copy_(tr.actions);
            self.rewards.get(s).copy_(tr.rewards);
            self.dones.get(s).copy_(&tr.dones.to_kind(Kind::Float));
            self.values.get(s).copy_(tr.values);
            self.log_probs.get(s).copy_(tr.log_prob);
            self.means.get(s).copy_(tr.mean);
            self.stds.get(s).copy_(tr.std);
        });
        self.step += 1;
        self.obs_recorded = false;
        Ok(())
    }

    /// Fills `returns` and `advantages` by GAE; normalizes advantages over the whole batch unless
    /// the algorithm normalizes per mini-batch.
    pub fn compute_returns(&mut self, last_values: &Tensor, gamma: f64, lam: f64, normalize: bool) {
        tch::no_grad(|| {
            let (ret, adv) = compute_gae(
                &self.rewards,
                &self.values,
                &self.dones,
                last_values,
                gamma,
                lam,
            );
            self.returns = ret;
            self.advantages = if normalize {
                normalize_advantages(&adv)
            } else {
                adv
            };
        });
    }

    /// The `epochs x num_mini_batches` mini-batches of one update, built lazily. As in rsl_rl,
    /// one random permutation of the `T * N` transitions is drawn per update and reused by every
    /// epoch; a remainder of `T * N mod num_mini_batches` transitions is left out.
    pub fn mini_batch_generator(
        &self,
        num_mini_batches: usize,
        epochs: usize,
        rng: &mut TrainerRng,
    ) -> MiniBatchGenerator {
        let batch = self.num_steps * self.num_envs;
        let nmb = num_mini_batches.max(1);
        let flat = |t: &Tensor| t.flatten(0, 1);
        MiniBatchGenerator {
            perm: rng.permutation(batch),
            mini_batch_size: batch / nmb,
            num_mini_batches: nmb,
            total: epochs * nmb,
            next: 0,
            obs: Observations {
                groups: self.obs.iter().map(|(n, t)| (n.clone(), flat(t))).collect(),
                reference: self.reference.as_ref().map(|(r, m)| ReferenceObservation {
                    obs: flat(r),
                    mask: flat(m),
                }),
            },
            actions: flat(&self.actions),
            values: flat(&self.values),
            advantages: flat(&self.advantages),
            returns: flat(&self.returns),
            log_probs: flat(&self.log_probs),
            means: flat(&self.means),
            stds: flat(&self.stds),
        }
    }
}

/// Iterator over the mini-batches of one update (see [`RolloutStorage::mini_batch_generator`]).
pub struct MiniBatchGenerator {
    perm: Tensor,
    mini_batch_size: usize,
    num_mini_batches: usize,
    total: usize,
    next: usize,
    obs: Observations,
    actions: Tensor,
    values: Tensor,
    advantages: Tensor,
    returns: Tensor,
    log_probs: Tensor,
    means: Tensor,
    stds: Tensor,
}

impl Iterator for MiniBatchGenerator {
    type Item = MiniBatch;

    fn next(&mut self) -> Option<MiniBatch> {
        if self.next >= self.total {
            return None;
        }
        let i = self.next % self.num_mini_batches;
        self.next += 1;
        let mb = self.mini_batch_size as i64;
        let idx = self.perm.narrow(0, i as i64 * mb, mb);
        Some(MiniBatch {
            obs: self.obs.index_select(&idx),
            actions: self.actions.index_select(0, &idx),
            values: self.values.index_select(0, &idx),
            advantages: self.advantages.index_select(0, &idx),
            returns: self.returns.index_select(0, &idx),
            old_log_prob: self.log_probs.index_select(0, &idx),
            old_mean: self.means.index_select(0, &idx),
            old_std: self.stds.index_select(0, &idx),
        })
    }
}
