//! Proximal Policy Optimization with rsl_rl's semantics (`rsl_rl/algorithms/ppo.py`).
//!
//! Per update: GAE returns (done by the runner through [`RolloutStorage::compute_returns`]),
//! then `num_learning_epochs x num_mini_batches` gradient steps on
//! `L = L_surrogate + value_loss_coef * L_value - entropy_coef * mean(entropy)`, each preceded by
//! the adaptive learning-rate rule on the KL between the collecting and the current policy.

use gbc_core::vec_env::SymmetrySpec;
use tch::{Kind, Tensor};

use crate::modules::ActorCritic;
use crate::modules::distribution::gaussian_kl;
use crate::optim::{Adam, OptimizerKind, clip_grad_norm};
use crate::rng::TrainerRng;
use crate::storage::{MiniBatch, RolloutStorage, normalize_advantages};
use crate::{Result, RlError};

/// Learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// rsl_rl's `"adaptive"`: see [`adapt_learning_rate`].
    Adaptive,
    /// Constant learning rate.
    Fixed,
}

/// PPO hyper-parameters. Every default is rsl_rl's `PPO.__init__` default (rsl_rl 2.x-3.x),
/// which are also the values of Isaac Lab's and legged_gym's locomotion configs.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Passes over the rollout per update. Default 5.
    pub num_learning_epochs: usize,
    /// Mini-batches per pass. Default 4.
    pub num_mini_batches: usize,
    /// Ratio clip of the surrogate and clip range of the value loss. Default 0.2.
    pub clip_param: f64,
    /// Discount. Default 0.99.
    pub gamma: f64,
    /// GAE lambda. Default 0.95.
    pub lam: f64,
    /// Weight of the value loss. Default 1.0.
    pub value_loss_coef: f64,
    /// Weight of the entropy bonus. Default 0.01: the value in rsl_rl's current PPO signature
    /// and in legged_gym / Isaac Lab configs (some older rsl_rl releases defaulted to 0.0).
    pub entropy_coef: f64,
    /// Initial learning rate. Default 1e-3.
    pub learning_rate: f64,
    /// Gradient-norm clip, applied to the actor's and the critic's parameters separately as in
    /// current rsl_rl. Default 1.0.
    pub max_grad_norm: f64,
    /// Default Adam (`torch.optim.Adam` defaults).
    pub optimizer: OptimizerKind,
    /// Clipped value loss `max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2)`. Default true.
    pub use_clipped_value_loss: bool,
    /// Default [`Schedule::Adaptive`].
    pub schedule: Schedule,
    /// Target KL of the adaptive schedule. Default 0.01.
    pub desired_kl: f64,
    /// Bounds of the adaptive learning rate. Default `[1e-5, 1e-2]`.
    pub min_learning_rate: f64,
    pub max_learning_rate: f64,
    /// Normalize advantages per mini-batch instead of once over the whole rollout. Default false.
    pub normalize_advantage_per_mini_batch: bool,
    /// Weight of the symmetry (mirror) loss `mean ||pi(mirror(o)) - mirror(pi(o))||^2` with the
    /// environment's left-right map (rsl_rl's `use_mirror_loss`); 0 = off. Default 0.
    pub symmetry_loss_coef: f64,
    /// rsl_rl's symmetric data augmentation (`use_data_augmentation`): every mini-batch is
    /// followed by its mirror image (observations and actions mirrored with the environment's
    /// left-right map; collection-time log-probabilities, values, advantages and returns
    /// repeated), so the surrogate and value losses see both; entropy and KL stay on the
    /// original rows. Default false.
    pub symmetry_data_augmentation: bool,
    /// Adversarial motion prior (off by default).
    pub amp: super::amp::AmpConfig,
    /// Data-parallel shards of each mini-batch on the CPU. Each shard's forward and backward
    /// pass runs on its own thread (as many as libtorch's thread count allows, each with its
    /// share of the intra-op threads), and the gradients are summed in shard order, so the
    /// step is the same whether the shards ran side by side or one after the other. The loss
    /// is the whole mini-batch's: each shard's mean is weighted by its share of the rows. Why:
    /// the transformer's matrices are small, and two shards on one core each beat one batch on
    /// two intra-op threads (`docs/trainer.md`). 0 (default) = the policy's
    /// [`ActorCritic::preferred_update_shards`]: 2 for the MMTransformer up to d_model 64, else 1
    /// (off);
    /// always 1 on CUDA.
    pub update_shards: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            num_learning_epochs: 5,
            num_mini_batches: 4,
            clip_param: 0.2,
            gamma: 0.99,
            lam: 0.95,
            value_loss_coef: 1.0,
            entropy_coef: 0.01,
            learning_rate: 1e-3,
            max_grad_norm: 1.0,
            optimizer: OptimizerKind::Adam,
            use_clipped_value_loss: true,
            schedule: Schedule::Adaptive,
            desired_kl: 0.01,
            min_learning_rate: 1e-5,
            max_learning_rate: 1e-2,
            normalize_advantage_per_mini_batch: false,
            symmetry_loss_coef: 0.0,
            symmetry_data_augmentation: false,
            amp: super::amp::AmpConfig::default(),
            update_shards: 0,
        }
    }
}

impl PpoConfig {
    /// The shards [`PpoConfig::update_shards`] asks of `policy` on the CPU (0: its preference).
    pub fn shards_for(&self, policy: &dyn ActorCritic) -> usize {
        match self.update_shards {
            0 => policy.preferred_update_shards().max(1),
            n => n,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let pos = |field: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(RlError::config(field, format!("must be positive, got {v}")))
            }
        };
        let unit = |field: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(RlError::config(
                    field,
                    format!("must be in [0, 1], got {v}"),
                ))
            }
        };
        if self.num_learning_epochs == 0 {
            return Err(RlError::config("num_learning_epochs", "must be at least 1"));
        }
        if self.num_mini_batches == 0 {
            return Err(RlError::config("num_mini_batches", "must be at least 1"));
        }
        pos("clip_param", self.clip_param)?;
        unit("gamma", self.gamma)?;
        unit("lam", self.lam)?;
        pos("learning_rate", self.learning_rate)?;
        pos("max_grad_norm", self.max_grad_norm)?;
        pos("desired_kl", self.desired_kl)?;
        pos("min_learning_rate", self.min_learning_rate)?;
        pos("max_learning_rate", self.max_learning_rate)?;
        if self.min_learning_rate > self.max_learning_rate {
            return Err(RlError::config(
                "min_learning_rate",
                "exceeds max_learning_rate",
            ));
        }
        if !(self.value_loss_coef >= 0.0 && self.entropy_coef.is_finite()) {
            return Err(RlError::config("value_loss_coef", "must be non-negative"));
        }
        self.amp.validate()?;
        if !(self.symmetry_loss_coef >= 0.0 && self.symmetry_loss_coef.is_finite()) {
            return Err(RlError::config(
                "symmetry_loss_coef",
                "must be finite and non-negative",
            ));
        }
        Ok(())
    }
}

/// rsl_rl's adaptive rule: `lr / 1.5` (not below `min`) when `kl > 2 desired`, `lr * 1.5` (not
/// above `max`) when `0 < kl < desired / 2`, unchanged otherwise.
pub fn adapt_learning_rate(lr: f64, kl: f64, desired: f64, min: f64, max: f64) -> f64 {
    if kl > desired * 2.0 {
        (lr / 1.5).max(min)
    } else if kl < desired / 2.0 && kl > 0.0 {
        (lr * 1.5).min(max)
    } else {
        lr
    }
}

/// Clipped surrogate loss: `mean(max(-A r, -A clip(r, 1 - c, 1 + c)))`, `r = exp(logp - logp_old)`.
pub fn surrogate_loss(
    log_prob: &Tensor,
    old_log_prob: &Tensor,
    advantages: &Tensor,
    clip: f64,
) -> Tensor {
    let ratio = (log_prob - old_log_prob).exp();
    let surrogate = -advantages * &ratio;
    let clipped = -advantages * ratio.clamp(1.0 - clip, 1.0 + clip);
    surrogate.maximum(&clipped).mean(Kind::Float)
}

/// Value loss; clipped: `mean(max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2))`,
/// unclipped: `mean((R - V)^2)`.
pub fn value_loss(
    values: &Tensor,
    old_values: &Tensor,
    returns: &Tensor,
    clip: f64,
    clipped: bool,
) -> Tensor {
    if clipped {
        let v_clipped = old_values + (values - old_values).clamp(-clip, clip);
        let a = (values - returns).square();
        let b = (v_clipped - returns).square();
        a.maximum(&b).mean(Kind::Float)
    } else {
        (returns - values).square().mean(Kind::Float)
    }
}

/// Means over one update of the quantities rsl_rl logs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UpdateStats {
    pub value_loss: f64,
    pub surrogate_loss: f64,
    pub entropy: f64,
    /// Mean KL(old || new) over the mini-batches (measured before each step).
    pub kl: f64,
    /// Learning rate after the update.
    pub learning_rate: f64,
    /// Means of the auxiliary losses' own figures (`<loss name>/<figure>`).
    pub auxiliary: Vec<(String, f64)>,
}

/// An extra term of the actor's loss, computed per mini-batch beside the PPO loss (DAgger's
/// imitation term, a symmetry loss, ...). `loss` is added before the backward pass;
/// `after_step` runs once the optimizer has stepped (e.g. a teacher's own update);
/// `end_update` returns the figures to log and closes the update.
pub trait AuxiliaryLoss {
    fn name(&self) -> &str;
    /// The term for this mini-batch (already weighted), or `None` to skip it; `actor` is
    /// `policy`'s distribution for `obs`.
    fn loss(
        &mut self,
        policy: &dyn ActorCritic,
        obs: &gbc_core::vec_env::Observations,
        actor: &crate::modules::distribution::Gaussian,
    ) -> Result<Option<Tensor>>;
    /// `actor_mean` is the mini-batch's action mean before the step, detached.
    fn after_step(
        &mut self,
        obs: &gbc_core::vec_env::Observations,
        actor_mean: &Tensor,
    ) -> Result<()> {
        let _ = (obs, actor_mean);
        Ok(())
    }
    fn end_update(&mut self) -> Vec<(String, f64)> {
        Vec::new()
    }
    /// What a checkpoint keeps of the term (adapters, their optimizer, schedule counters), so a
    /// resumed run continues it.
    fn state_dict(&self) -> Vec<(String, Tensor)> {
        Vec::new()
    }
    /// Restores [`AuxiliaryLoss::state_dict`]; checks everything before changing anything.
    fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Tensor>,
    ) -> Result<()> {
        let _ = state;
        Ok(())
    }
}

/// The PPO learner: configuration, optimizer and the current learning rate.
pub struct Ppo {
    pub config: PpoConfig,
    pub optimizer: Adam,
    pub learning_rate: f64,
    actor_params: Vec<(String, Tensor)>,
    critic_params: Vec<(String, Tensor)>,
    /// The mirror for [`PpoConfig::symmetry_data_augmentation`].
    augmentation: Option<SymmetrySpec>,
}

impl Ppo {
    pub fn new(config: PpoConfig, policy: &dyn ActorCritic) -> Result<Self> {
        config.validate()?;
        let actor_params = policy.actor_parameters();
        let critic_params = policy.critic_parameters();
        let mut all = actor_params
            .iter()
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect::<Vec<_>>();
        all.extend(
            critic_params
                .iter()
                .map(|(n, t)| (n.clone(), t.shallow_clone())),
        );
        let optimizer = Adam::new(all, config.optimizer);
        Ok(Self {
            learning_rate: config.learning_rate,
            config,
            optimizer,
            actor_params,
            critic_params,
            augmentation: None,
        })
    }

    /// The environment's left-right mirror, which
    /// [`PpoConfig::symmetry_data_augmentation`] needs (the runner sets it).
    pub fn set_symmetry(&mut self, symmetry: SymmetrySpec) {
        self.augmentation = Some(symmetry);
    }

    /// Runs the epochs over `storage` (returns already computed). `iteration` only labels errors.
    pub fn update(
        &mut self,
        policy: &mut dyn ActorCritic,
        storage: &RolloutStorage,
        rng: &mut TrainerRng,
        iteration: usize,
    ) -> Result<UpdateStats> {
        self.update_with(policy, storage, rng, iteration, &mut [])
    }

    /// [`Ppo::update`] with auxiliary actor losses added to every mini-batch's loss.
    pub fn update_with(
        &mut self,
        policy: &mut dyn ActorCritic,
        storage: &RolloutStorage,
        rng: &mut TrainerRng,
        iteration: usize,
        auxiliary: &mut [Box<dyn AuxiliaryLoss>],
    ) -> Result<UpdateStats> {
        let c = self.config.clone();
        if c.symmetry_data_augmentation && self.augmentation.is_none() {
            return Err(RlError::config(
                "symmetry_data_augmentation",
                "needs the environment's left-right mirror (Ppo::set_symmetry)",
            ));
        }
        let mut stats = UpdateStats::default();
        let mut n = 0usize;
        let params: Vec<Tensor> = self
            .actor_params
            .iter()
            .chain(&self.critic_params)
            .filter(|(_, p)| p.requires_grad())
            .map(|(_, p)| p.shallow_clone())
            .collect();
        let on_cpu = params
            .first()
            .is_none_or(|p| p.device() == tch::Device::Cpu);
        let threads = tch::get_num_threads().max(1) as usize;
        let wanted = c.shards_for(&*policy);
        for mut batch in
            storage.mini_batch_generator(c.num_mini_batches, c.num_learning_epochs, rng)
        {
            if c.normalize_advantage_per_mini_batch {
                batch.advantages = tch::no_grad(|| normalize_advantages(&batch.advantages));
            }
            let original = batch.actions.size()[0];
            let batch = match (&self.augmentation, c.symmetry_data_augmentation) {
                (Some(sym), true) => augment(&batch, sym)?,
                _ => batch,
            };
            let rows = batch.actions.size()[0];
            let shards = if on_cpu {
                (wanted as i64).clamp(1, rows.max(1))
            } else {
                1
            };
            let outs = run_shards(
                &*policy, &batch, &params, &c, auxiliary, shards, original, threads, iteration,
            )?;

            // Whole-batch means: each shard's figure weighted by its share of the rows (of the
            // original rows for entropy and KL).
            let kl: f64 = outs.iter().map(|o| o.kl * o.original_weight).sum();
            if c.schedule == Schedule::Adaptive {
                self.learning_rate = adapt_learning_rate(
                    self.learning_rate,
                    kl,
                    c.desired_kl,
                    c.min_learning_rate,
                    c.max_learning_rate,
                );
            }
            self.optimizer.zero_grad();
            install_gradients(&params, &outs);
            clip_grad_norm(&self.actor_params, c.max_grad_norm);
            clip_grad_norm(&self.critic_params, c.max_grad_norm);
            self.optimizer.step(self.learning_rate);
            if !auxiliary.is_empty() {
                let means: Vec<&Tensor> = outs.iter().map(|o| &o.mean).collect();
                let mean = Tensor::cat(&means, 0);
                for aux in auxiliary.iter_mut() {
                    aux.after_step(&batch.obs, &mean)?;
                }
            }

            stats.value_loss += outs.iter().map(|o| o.value_loss * o.weight).sum::<f64>();
            stats.surrogate_loss += outs.iter().map(|o| o.surrogate * o.weight).sum::<f64>();
            stats.entropy += outs
                .iter()
                .map(|o| o.entropy * o.original_weight)
                .sum::<f64>();
            stats.kl += kl;
            n += 1;
        }
        let k = n.max(1) as f64;
        stats.value_loss /= k;
        stats.surrogate_loss /= k;
        stats.entropy /= k;
        stats.kl /= k;
        stats.learning_rate = self.learning_rate;
        for aux in auxiliary.iter_mut() {
            let name = aux.name().to_string();
            stats.auxiliary.extend(
                aux.end_update()
                    .into_iter()
                    .map(|(k, v)| (format!("{name}/{k}"), v)),
            );
        }
        Ok(stats)
    }
}

/// One shard's part of a mini-batch step.
struct ShardOut {
    /// Share of the mini-batch's rows.
    weight: f64,
    /// Share of the mini-batch's original (not mirrored) rows.
    original_weight: f64,
    /// Gradients of `weight * shard loss`, one per parameter (undefined where unused).
    grads: Vec<Tensor>,
    surrogate: f64,
    value_loss: f64,
    entropy: f64,
    kl: f64,
    /// The actor's mean on the shard, detached.
    mean: Tensor,
}

/// Lets the shard threads share the policy and the auxiliary losses. Sound because the policy
/// is only read (its forward passes read the parameter tensors, which libtorch allows from
/// several threads; each thread builds and runs its own autograd graph), and the auxiliary
/// losses are reached only through [`AuxTurns`], by one thread at a time.
struct AssertThreadSafe<T>(T);
// SAFETY: see the type's comment.
unsafe impl<T> Send for AssertThreadSafe<T> {}
// SAFETY: see the type's comment.
unsafe impl<T> Sync for AssertThreadSafe<T> {}

impl<T> AssertThreadSafe<T> {
    /// A method rather than `.0`, so closures capture the whole wrapper.
    fn get(&self) -> &T {
        &self.0
    }
}

type AuxiliaryLosses<'a> = &'a mut [Box<dyn AuxiliaryLoss>];

/// The auxiliary losses, lent to the shards in shard order: their running sums and any state
/// they keep change in the same order however the shards were scheduled.
struct AuxTurns<'a> {
    /// The shard whose turn it is, and the losses.
    state: std::sync::Mutex<(usize, AssertThreadSafe<AuxiliaryLosses<'a>>)>,
    next: std::sync::Condvar,
}

impl<'a> AuxTurns<'a> {
    fn new(aux: &'a mut [Box<dyn AuxiliaryLoss>]) -> Self {
        Self {
            state: std::sync::Mutex::new((0, AssertThreadSafe(aux))),
            next: std::sync::Condvar::new(),
        }
    }

    /// Waits for `shard`'s turn, runs `f`, and passes the turn on (also when `f` panics, so
    /// the other shards do not wait forever).
    fn take<R>(&self, shard: usize, f: impl FnOnce(&mut [Box<dyn AuxiliaryLoss>]) -> R) -> R {
        let mut g = self.state.lock().unwrap_or_else(|e| e.into_inner());
        while g.0 != shard {
            g = self.next.wait(g).unwrap_or_else(|e| e.into_inner());
        }
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(&mut *g.1.0)));
        g.0 += 1;
        drop(g);
        self.next.notify_all();
        r.unwrap_or_else(|p| std::panic::resume_unwind(p))
    }
}

/// Splits `batch` into `shards` (at least 1) row ranges and computes each one's gradients: on up to
/// `threads` threads side by side, or in order on this thread. Returns the shards in order.
/// The first `original` rows are the mini-batch's own (the rest, if any, its mirror image).
#[allow(clippy::too_many_arguments)]
fn run_shards(
    policy: &dyn ActorCritic,
    batch: &MiniBatch,
    params: &[Tensor],
    c: &PpoConfig,
    auxiliary: &mut [Box<dyn AuxiliaryLoss>],
    shards: i64,
    original: i64,
    threads: usize,
    iteration: usize,
) -> Result<Vec<ShardOut>> {
    let rows = batch.actions.size()[0];
    let turns = AuxTurns::new(auxiliary);
    let inputs: Vec<ShardInput> = (0..shards)
        .map(|s| {
            let start = rows * s / shards;
            let len = rows * (s + 1) / shards - start;
            let own = (original - start).clamp(0, len);
            ShardInput {
                index: s as usize,
                weight: len as f64 / rows as f64,
                original_rows: own,
                original_weight: own as f64 / original.max(1) as f64,
                batch: batch.narrow(start, len),
                params: params.iter().map(Tensor::shallow_clone).collect(),
            }
        })
        .collect();
    let workers = threads.min(inputs.len());
    if workers <= 1 {
        return inputs
            .into_iter()
            .map(|input| shard_pass(policy, input, c, &turns, iteration))
            .collect();
    }
    // Worker `w` takes shards w, w + workers, ... in order; a shard only waits for the turns
    // of lower shards, so this cannot deadlock.
    let intra = (threads / workers).max(1) as i32;
    let mut queues: Vec<Vec<ShardInput>> = (0..workers).map(|_| Vec::new()).collect();
    for input in inputs {
        queues[input.index % workers].push(input);
    }
    let shared = AssertThreadSafe(policy);
    let results: Vec<Result<ShardOut>> = std::thread::scope(|scope| {
        let handles: Vec<_> = queues
            .into_iter()
            .map(|queue| {
                let (shared, turns) = (&shared, &turns);
                scope.spawn(move || {
                    tch::set_num_threads(intra);
                    queue
                        .into_iter()
                        .map(|input| {
                            let index = input.index;
                            (index, shard_pass(*shared.get(), input, c, turns, iteration))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut all: Vec<(usize, Result<ShardOut>)> = Vec::new();
        for h in handles {
            match h.join() {
                Ok(v) => all.extend(v),
                Err(p) => std::panic::resume_unwind(p),
            }
        }
        all.sort_by_key(|(i, _)| *i);
        all.into_iter().map(|(_, r)| r).collect()
    });
    // The shard threads lowered libtorch's global default; threads started later inherit it.
    tch::set_num_threads(threads as i32);
    results.into_iter().collect()
}

/// What a shard thread takes with it (its own tensor handles).
struct ShardInput {
    index: usize,
    weight: f64,
    /// Leading rows of the shard that are the mini-batch's own, and their share of those.
    original_rows: i64,
    original_weight: f64,
    /// Its rows of the mini-batch (advantages normalized already where configured).
    batch: MiniBatch,
    params: Vec<Tensor>,
}

/// The PPO loss (plus the auxiliary terms, in shard order) on one shard, and its gradients.
fn shard_pass(
    policy: &dyn ActorCritic,
    input: ShardInput,
    c: &PpoConfig,
    turns: &AuxTurns,
    iteration: usize,
) -> Result<ShardOut> {
    let b = &input.batch;
    let own = input.original_rows;
    let forward = (|| -> Result<_> {
        let dist = policy.distribution(&b.obs)?;
        let log_prob = dist.log_prob(&b.actions);
        let values = policy.value(&b.obs)?;
        // Over the original rows only (rsl_rl's augmentation); a shard of mirrored rows alone
        // has no entropy term.
        let entropy = (own > 0).then(|| dist.entropy().narrow(0, 0, own).mean(Kind::Float));
        let surrogate = surrogate_loss(&log_prob, &b.old_log_prob, &b.advantages, c.clip_param);
        let v_loss = value_loss(
            &values,
            &b.values,
            &b.returns,
            c.clip_param,
            c.use_clipped_value_loss,
        );
        let loss = &surrogate + &v_loss * c.value_loss_coef;
        Ok((dist, surrogate, v_loss, entropy, loss))
    })();
    // Every shard takes its turn, also after a failed forward pass, so later shards go on.
    let (dist, surrogate, v_loss, entropy, loss) = turns.take(input.index, |aux| {
        let (dist, surrogate, v_loss, entropy, mut loss) = forward?;
        for term in aux.iter_mut() {
            if let Some(extra) = term.loss(policy, &b.obs, &dist)? {
                loss += extra;
            }
        }
        Ok::<_, RlError>((dist, surrogate, v_loss, entropy, loss))
    })?;
    let loss = match &entropy {
        Some(e) => loss * input.weight - e * (c.entropy_coef * input.original_weight),
        None => loss * input.weight,
    };
    let loss_value = loss.double_value(&[]);
    if !loss_value.is_finite() {
        return Err(RlError::NonFinite {
            iteration,
            what: format!("PPO loss {loss_value}"),
        });
    }
    let kl = if own > 0 {
        tch::no_grad(|| {
            let n = |t: &Tensor| t.narrow(0, 0, own);
            gaussian_kl(
                &n(&b.old_mean),
                &n(&b.old_std),
                &n(&dist.mean),
                &n(&dist.std),
            )
            .mean(Kind::Float)
            .double_value(&[])
        })
    } else {
        0.0
    };
    let grads = Tensor::f_run_backward(&[loss], &input.params, false, false)?;
    Ok(ShardOut {
        weight: input.weight,
        original_weight: input.original_weight,
        grads,
        surrogate: surrogate.double_value(&[]),
        value_loss: v_loss.double_value(&[]),
        entropy: entropy.map_or(0.0, |e| e.double_value(&[])),
        kl,
        mean: dist.mean.detach(),
    })
}

/// Sets each parameter's gradient to the sum of the shards' gradients, added in shard order.
/// The sums reach `.grad` through the backward pass of `sum_p <p, g_p>` (whose gradient is
/// exactly `g_p`), because tch has no setter for a gradient that is not yet defined.
fn install_gradients(params: &[Tensor], outs: &[ShardOut]) {
    let mut proxy: Option<Tensor> = None;
    for (i, p) in params.iter().enumerate() {
        let mut sum: Option<Tensor> = None;
        for o in outs {
            let g = &o.grads[i];
            if g.defined() {
                sum = Some(match sum {
                    None => g.shallow_clone(),
                    Some(acc) => acc + g,
                });
            }
        }
        if let Some(g) = sum {
            let term = (p * g).sum(Kind::Float);
            proxy = Some(match proxy {
                None => term,
                Some(acc) => acc + term,
            });
        }
    }
    if let Some(proxy) = proxy {
        proxy.backward();
    }
}

/// rsl_rl's symmetric data augmentation: the mini-batch followed by its mirror image. The
/// mirrored rows repeat the collection-time log-probability, value, advantage and return (for
/// a symmetric policy the mirrored action is as likely, and the mirrored state as valuable).
fn augment(batch: &MiniBatch, sym: &SymmetrySpec) -> Result<MiniBatch> {
    let mirrored = sym.mirror_observations(&batch.obs)?;
    let twice = |t: &Tensor| Tensor::cat(&[t, t], 0);
    Ok(MiniBatch {
        obs: batch.obs.cat_rows(&mirrored)?,
        actions: Tensor::cat(&[&batch.actions, &sym.actions.apply(&batch.actions)], 0),
        values: twice(&batch.values),
        advantages: twice(&batch.advantages),
        returns: twice(&batch.returns),
        old_log_prob: twice(&batch.old_log_prob),
        old_mean: twice(&batch.old_mean),
        old_std: twice(&batch.old_std),
    })
}
