//! The on-policy runner (rsl_rl's `OnPolicyRunner`): collect `num_steps_per_env` steps of every
//! environment with the current policy, compute GAE returns, run the PPO update, log, checkpoint.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Instant;

use gbc_core::snapshot::Snapshot;
use gbc_core::vec_env::{Observations, VecEnv, check_finite};
use tch::{Device, Kind, Tensor};

use crate::algorithms::{AuxiliaryLoss, Ppo, PpoConfig, UpdateStats};
use crate::checkpoint::{self, CheckpointData};
use crate::logging::{CsvLogger, EventWriter};
use crate::modules::ActorCritic;
use crate::rng::TrainerRng;
use crate::storage::{RolloutStorage, Transition, bootstrap_time_outs};
use crate::{Result, RlError};

/// Runner settings.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunnerConfig {
    /// Rollout length per environment and iteration. Default 24 (rsl_rl / Isaac Lab).
    pub num_steps_per_env: usize,
    /// Save `model_<it>.safetensors` every this many iterations (0: only at the end of
    /// `learn`). Default 50.
    pub save_interval: usize,
    /// Seed of the trainer's random stream (action noise, mini-batch permutations). Default 1.
    pub seed: u64,
    /// Where the CSV, the TensorBoard events and the checkpoints go; `None`: nothing is written.
    pub log_dir: Option<PathBuf>,
    /// Episodes in the moving window of the logged mean return / length. Default 100 (rsl_rl).
    pub episode_window: usize,
    /// Show an indicatif progress bar (hidden anyway when stderr is not a terminal). Default true.
    pub progress: bool,
    /// How many of the newest periodic checkpoints in `log_dir` keep their episodes file
    /// (`episodes_<N>.safetensors`, what `resume=` continues the episodes from; ~110 kB per
    /// rapier world); older ones are deleted. 0: the periodic saves write none (an explicit
    /// [`OnPolicyRunner::save`] always does). Default 1.
    pub keep_episodes: usize,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self {
            num_steps_per_env: 24,
            save_interval: 50,
            seed: 1,
            log_dir: None,
            episode_window: 100,
            progress: true,
            keep_episodes: 1,
        }
    }
}

/// Seeds libtorch's global generator and fixes its intra-op thread count. The trainer itself
/// draws from its own seeded streams (network init, action noise, mini-batches); this covers any
/// other libtorch randomness and pins the thread count so floating-point reductions are
/// reproducible.
pub fn seed_torch(seed: u64, threads: i32) {
    tch::manual_seed(seed as i64);
    tch::set_num_threads(threads.max(1));
}

/// What one iteration measured.
#[derive(Debug, Clone, Default)]
pub struct IterationStats {
    pub iteration: usize,
    /// Mean undiscounted return of the episodes in the window (`None` before the first ends).
    pub mean_episode_return: Option<f64>,
    pub mean_episode_length: Option<f64>,
    /// Mean per-step reward of this rollout (before time-out bootstrapping).
    pub mean_step_reward: f64,
    pub update: UpdateStats,
    pub mean_action_std: f64,
    pub collection_s: f64,
    pub learn_s: f64,
    pub steps_per_s: f64,
    /// Environment extras averaged over the rollout's steps.
    pub extras: BTreeMap<String, f64>,
}

impl IterationStats {
    /// Flat `(name, value)` list: the CSV columns (names after rsl_rl's TensorBoard tags).
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let mut v = vec![
            ("iteration".to_string(), self.iteration as f64),
            (
                "Train/mean_reward".into(),
                self.mean_episode_return.unwrap_or(f64::NAN),
            ),
            (
                "Train/mean_episode_length".into(),
                self.mean_episode_length.unwrap_or(f64::NAN),
            ),
            ("Train/mean_step_reward".into(), self.mean_step_reward),
            ("Loss/value_function".into(), self.update.value_loss),
            ("Loss/surrogate".into(), self.update.surrogate_loss),
            ("Loss/entropy".into(), self.update.entropy),
            ("Loss/kl".into(), self.update.kl),
            ("Loss/learning_rate".into(), self.update.learning_rate),
            ("Policy/mean_noise_std".into(), self.mean_action_std),
            ("Perf/collection_time".into(), self.collection_s),
            ("Perf/learning_time".into(), self.learn_s),
            ("Perf/total_fps".into(), self.steps_per_s),
        ];
        v.extend(
            self.update
                .auxiliary
                .iter()
                .map(|(k, x)| (format!("Loss/{k}"), *x)),
        );
        v.extend(
            self.extras
                .iter()
                .map(|(k, x)| (format!("Episode/{k}"), *x)),
        );
        v
    }
}

pub struct OnPolicyRunner<E: VecEnv, P: ActorCritic> {
    pub env: E,
    pub policy: P,
    pub ppo: Ppo,
    pub config: RunnerConfig,
    storage: RolloutStorage,
    rng: TrainerRng,
    iteration: usize,
    obs: Observations,
    episode_return: Tensor,
    episode_length: Tensor,
    recent_returns: VecDeque<f64>,
    recent_lengths: VecDeque<f64>,
    csv: Option<CsvLogger>,
    events: Option<EventWriter>,
    auxiliary: Vec<Box<dyn AuxiliaryLoss>>,
    /// AMP discriminator and the motion-prior state of the current observation.
    amp: Option<(crate::algorithms::Amp, Tensor)>,
    /// The run's merged config, written into every checkpoint (`meta.config`).
    checkpoint_config: Option<String>,
}

impl<E: VecEnv, P: ActorCritic> OnPolicyRunner<E, P> {
    pub fn new(mut env: E, policy: P, ppo_config: PpoConfig, config: RunnerConfig) -> Result<Self> {
        if config.num_steps_per_env == 0 {
            return Err(RlError::config("num_steps_per_env", "must be at least 1"));
        }
        let n = env.num_envs();
        if n * config.num_steps_per_env < ppo_config.num_mini_batches {
            return Err(RlError::config(
                "num_mini_batches",
                "more mini-batches than transitions per rollout",
            ));
        }
        let spec = env.observation_spec();
        let mirror = |field: &str| {
            env.symmetry().ok_or_else(|| {
                RlError::config(
                    field,
                    "the environment offers no left-right mirror (a robot without a symmetry \
                     map, or an observation term without one)",
                )
            })
        };
        let mut auxiliary: Vec<Box<dyn AuxiliaryLoss>> = Vec::new();
        let augmentation = if ppo_config.symmetry_data_augmentation {
            Some(mirror("symmetry_data_augmentation")?)
        } else {
            None
        };
        if ppo_config.symmetry_loss_coef > 0.0 {
            let sym = mirror("symmetry_loss_coef")?;
            auxiliary.push(Box::new(crate::algorithms::SymmetryLoss::new(
                sym,
                ppo_config.symmetry_loss_coef,
            )));
        }
        let storage = RolloutStorage::new(&spec, n, config.num_steps_per_env, env.num_actions());
        let amp_cfg = ppo_config.amp.clone();
        let mut ppo = Ppo::new(ppo_config, &policy)?;
        if let Some(sym) = augmentation {
            ppo.set_symmetry(sym);
        }
        let obs = env.reset()?;
        let amp = if amp_cfg.enabled() {
            let no = || {
                RlError::config(
                    "amp.reward_scale",
                    "the environment provides no motion-prior states (AMP needs an imitation \
                     task)",
                )
            };
            let dim = env.amp_dim().ok_or_else(no)?;
            let s = env.amp_states().ok_or_else(no)?;
            Some((crate::algorithms::Amp::new(amp_cfg, dim, config.seed)?, s))
        } else {
            None
        };
        let (csv, events) = match &config.log_dir {
            Some(dir) => {
                std::fs::create_dir_all(dir).map_err(|e| RlError::io(dir, e))?;
                (
                    Some(CsvLogger::create(dir.join("progress.csv"))?),
                    Some(EventWriter::create(dir)?),
                )
            }
            None => (None, None),
        };
        let zeros = Tensor::zeros([n as i64], (Kind::Float, Device::Cpu));
        Ok(Self {
            rng: TrainerRng::seed_from_u64(config.seed),
            episode_return: zeros.copy(),
            episode_length: zeros,
            recent_returns: VecDeque::new(),
            recent_lengths: VecDeque::new(),
            env,
            policy,
            ppo,
            storage,
            iteration: 0,
            obs,
            csv,
            events,
            config,
            auxiliary,
            amp,
            checkpoint_config: None,
        })
    }

    /// The run's merged config (TOML) that every checkpoint carries from now on, so a checkpoint
    /// alone says how it was trained.
    pub fn set_checkpoint_config(&mut self, toml: impl Into<String>) {
        self.checkpoint_config = Some(toml.into());
    }

    /// Adds an auxiliary actor loss to every PPO update from now on (DAgger stage 2, symmetry).
    pub fn add_auxiliary_loss(&mut self, loss: Box<dyn AuxiliaryLoss>) {
        self.auxiliary.push(loss);
    }

    /// Iterations completed (including those of a loaded checkpoint).
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    pub fn rng_state(&self) -> [u64; 4] {
        self.rng.state()
    }

    /// Runs `num_iterations` more iterations; returns their statistics.
    pub fn learn(&mut self, num_iterations: usize) -> Result<Vec<IterationStats>> {
        let bar = self
            .config
            .progress
            .then(|| gbc_core::logging::progress_bar(num_iterations as u64, "ppo"));
        let mut all = Vec::with_capacity(num_iterations);
        for _ in 0..num_iterations {
            let stats = self.iterate()?;
            self.log(&stats)?;
            if self.config.save_interval > 0
                && self.iteration.is_multiple_of(self.config.save_interval)
            {
                self.save_to_log_dir()?;
            }
            if let Some(b) = &bar {
                b.inc(1);
            }
            all.push(stats);
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        if num_iterations > 0 {
            self.save_to_log_dir()?;
        }
        Ok(all)
    }

    /// One rollout + one update.
    pub fn iterate(&mut self) -> Result<IterationStats> {
        let it = self.iteration;
        let gamma = self.ppo.config.gamma;
        let t0 = Instant::now();
        self.policy.set_training(true);
        let mut extras_sum: BTreeMap<String, f64> = BTreeMap::new();
        let mut reward_sum = 0.0;
        let steps = self.config.num_steps_per_env;
        tch::no_grad(|| -> Result<()> {
            for _ in 0..steps {
                let out = self.policy.act(&self.obs, &mut self.rng)?;
                self.storage.record_observations(&self.obs)?;
                let s = self.env.step(&out.actions)?;
                s.obs.check_finite(&format!("iteration {it}"))?;
                check_finite(&s.rewards, &format!("iteration {it}: rewards"))?;
                self.policy.update_normalization(&s.obs);
                let dones = s.terminated.logical_or(&s.truncated);
                let mut task_rewards = s.rewards.shallow_clone();
                if let Some((amp, prev)) = &mut self.amp {
                    let next = self.env.amp_states().ok_or_else(|| {
                        RlError::config("amp", "the environment stopped providing AMP states")
                    })?;
                    // Masked across resets and where the env has no reference this step.
                    let mut valid = dones.logical_not();
                    if let Some(r) = &s.obs.reference {
                        valid = valid.logical_and(&r.mask.to_kind(Kind::Bool));
                    }
                    let style = amp.reward_and_record(prev, &next, &valid);
                    *extras_sum.entry("AMP/style_reward".into()).or_insert(0.0) +=
                        style.mean(Kind::Float).double_value(&[]);
                    task_rewards = &task_rewards + style * amp.config.reward_scale;
                    *prev = next;
                }
                let rewards = bootstrap_time_outs(
                    &task_rewards,
                    &out.value,
                    &s.terminated,
                    &s.truncated,
                    gamma,
                );
                self.storage.add_transition(&Transition {
                    actions: &out.actions,
                    rewards: &rewards,
                    dones: &dones,
                    values: &out.value,
                    log_prob: &out.log_prob,
                    mean: &out.mean,
                    std: &out.std,
                })?;
                reward_sum += s.rewards.mean(Kind::Float).double_value(&[]);
                self.track_episodes(&s.rewards, &dones)?;
                for (k, v) in &s.extras {
                    *extras_sum.entry(k.clone()).or_insert(0.0) += v;
                }
                self.obs = s.obs;
            }
            let last_values = self.policy.value(&self.obs)?;
            let normalize = !self.ppo.config.normalize_advantage_per_mini_batch;
            self.storage
                .compute_returns(&last_values, gamma, self.ppo.config.lam, normalize);
            Ok(())
        })?;
        let collection_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let mut update = self.ppo.update_with(
            &mut self.policy,
            &self.storage,
            &mut self.rng,
            it,
            &mut self.auxiliary,
        )?;
        self.storage.clear();
        if let Some((amp, _)) = &mut self.amp {
            let env = &mut self.env;
            let figs = amp.update(&mut |n| env.amp_reference(n))?;
            update
                .auxiliary
                .extend(figs.into_iter().map(|(k, v)| (format!("amp/{k}"), v)));
        }
        let learn_s = t1.elapsed().as_secs_f64();
        self.iteration += 1;

        let mean =
            |q: &VecDeque<f64>| (!q.is_empty()).then(|| q.iter().sum::<f64>() / q.len() as f64);
        let std = tch::no_grad(|| {
            let d = self
                .policy
                .distribution(&self.obs.index_select(&Tensor::from_slice(&[0i64])));
            d.map(|d| d.std.mean(Kind::Float).double_value(&[]))
        })?;
        let transitions = (steps * self.env.num_envs()) as f64;
        Ok(IterationStats {
            iteration: self.iteration,
            mean_episode_return: mean(&self.recent_returns),
            mean_episode_length: mean(&self.recent_lengths),
            mean_step_reward: reward_sum / steps as f64,
            update,
            mean_action_std: std,
            collection_s,
            learn_s,
            steps_per_s: transitions / (collection_s + learn_s).max(1e-9),
            extras: extras_sum
                .into_iter()
                .map(|(k, v)| (k, v / steps as f64))
                .collect(),
        })
    }

    fn track_episodes(&mut self, rewards: &Tensor, dones: &Tensor) -> Result<()> {
        self.episode_return += rewards;
        self.episode_length += 1.0;
        let idx = dones.nonzero().squeeze_dim(1);
        if idx.numel() > 0 {
            let r: Vec<f32> = Vec::try_from(self.episode_return.index_select(0, &idx))?;
            let l: Vec<f32> = Vec::try_from(self.episode_length.index_select(0, &idx))?;
            let w = self.config.episode_window.max(1);
            for (r, l) in r.into_iter().zip(l) {
                self.recent_returns.push_back(r as f64);
                self.recent_lengths.push_back(l as f64);
            }
            while self.recent_returns.len() > w {
                self.recent_returns.pop_front();
                self.recent_lengths.pop_front();
            }
            let keep = dones.logical_not().to_kind(Kind::Float);
            self.episode_return *= &keep;
            self.episode_length *= &keep;
        }
        Ok(())
    }

    fn log(&mut self, s: &IterationStats) -> Result<()> {
        // Before the first episode ends there is no return to average: say so rather than NaN.
        let mean_return = match s.mean_episode_return {
            Some(r) => format!("{r:.4}"),
            None => "n/a (no episode ended yet)".into(),
        };
        tracing::info!(
            iteration = s.iteration,
            mean_return = %mean_return,
            value_loss = s.update.value_loss,
            surrogate = s.update.surrogate_loss,
            entropy = s.update.entropy,
            lr = s.update.learning_rate,
            fps = s.steps_per_s as u64,
            "ppo iteration"
        );
        let row = s.scalars();
        if let Some(csv) = &mut self.csv {
            csv.write_row(&row)?;
        }
        if let Some(ev) = &mut self.events {
            for (k, v) in row.iter().skip(1) {
                if v.is_finite() {
                    ev.add_scalar(k, *v, s.iteration as i64)?;
                }
            }
            ev.flush()?;
        }
        Ok(())
    }

    /// `model_<it>.safetensors`, and `episodes_<it>.safetensors` for the newest
    /// [`RunnerConfig::keep_episodes`] of them.
    fn save_to_log_dir(&self) -> Result<()> {
        let Some(dir) = &self.config.log_dir else {
            return Ok(());
        };
        let model = dir.join(format!("model_{}.safetensors", self.iteration));
        self.save_model(&model)?;
        if self.config.keep_episodes == 0 {
            return Ok(());
        }
        self.save_episodes(&model)?;
        // Older episodes files beyond the newest `keep_episodes`: only those of earlier
        // iterations than this one (a folder may hold later ones from before a resume).
        let mut old: Vec<(usize, PathBuf)> = std::fs::read_dir(dir)
            .map_err(|e| RlError::io(dir, e))?
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let it = name
                    .strip_prefix("episodes_")?
                    .strip_suffix(".safetensors")?
                    .parse()
                    .ok()?;
                (it < self.iteration).then(|| (it, e.path()))
            })
            .collect();
        old.sort();
        let n = (old.len() + 1).saturating_sub(self.config.keep_episodes);
        for (_, p) in &old[..n] {
            std::fs::remove_file(p).map_err(|e| RlError::io(p, e))?;
        }
        Ok(())
    }

    /// The episodes in flight beside the checkpoint `model` ([`checkpoint::episodes_path`]);
    /// nothing when the environment cannot snapshot them.
    fn save_episodes(&self, model: &Path) -> Result<()> {
        if let Some(snap) = self.episode_snapshot()? {
            checkpoint::save_episodes(checkpoint::episodes_path(model), self.iteration, &snap)?;
        }
        Ok(())
    }

    /// Writes a checkpoint (atomically): the trainer's state, the environment's training state
    /// (curriculum levels and counters) and the AMP discriminator, and beside it the episodes in
    /// flight ([`checkpoint::episodes_path`]).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        self.save_model(path.as_ref())?;
        self.save_episodes(path.as_ref())
    }

    fn save_model(&self, path: &Path) -> Result<()> {
        let amp = self
            .amp
            .as_ref()
            .map(|(a, _)| a.checkpoint_state())
            .unwrap_or_default();
        checkpoint::save(
            path,
            &CheckpointData {
                policy: &self.policy.state_dict(),
                optimizer: &self.ppo.optimizer.state_dict(),
                iteration: self.iteration,
                learning_rate: self.ppo.learning_rate,
                rng_state: self.rng.state(),
                seed: self.config.seed,
                env: &self.env.state_dict(),
                amp: &amp,
                aux: &self
                    .auxiliary
                    .iter()
                    .flat_map(|a| {
                        let name = a.name().to_string();
                        a.state_dict()
                            .into_iter()
                            .map(move |(k, t)| (format!("{name}.{k}"), t))
                    })
                    .collect::<Vec<_>>(),
                config: self.checkpoint_config.as_deref(),
            },
        )
    }

    /// The environments mid-episode plus this runner's episode trackers (`runner.*`); `None`
    /// when the environment cannot snapshot its episodes.
    fn episode_snapshot(&self) -> Result<Option<Snapshot>> {
        let Some(mut snap) = self.env.save_episodes()? else {
            return Ok(None);
        };
        let mut w = snap.writer("runner");
        w.f32s(
            "episode_return",
            &Vec::<f32>::try_from(&self.episode_return)?,
        );
        w.f32s(
            "episode_length",
            &Vec::<f32>::try_from(&self.episode_length)?,
        );
        w.f64s(
            "recent_returns",
            &self.recent_returns.iter().copied().collect::<Vec<_>>(),
        );
        w.f64s(
            "recent_lengths",
            &self.recent_lengths.iter().copied().collect::<Vec<_>>(),
        );
        Ok(Some(snap))
    }

    /// Continues the checkpoint's episodes: the worlds, the managers' state and this runner's
    /// trackers. When they do not fit this run (another env count or config), the run starts
    /// fresh episodes instead, with a warning that says why.
    fn resume_episodes(
        &mut self,
        path: &Path,
        iteration: usize,
        env_state: &BTreeMap<String, Vec<f64>>,
    ) -> Result<()> {
        let file = checkpoint::episodes_path(path);
        if !file.is_file() {
            if self.env.can_save_episodes() {
                tracing::warn!(
                    "no {} beside the checkpoint (only the newest checkpoints keep one): the \
                     run starts fresh episodes",
                    file.display()
                );
            }
            return Ok(());
        }
        let (at, mut snap) = checkpoint::load_episodes(&file)?;
        if at != iteration {
            return Err(RlError::Checkpoint {
                path: file,
                field: "meta.iteration".into(),
                message: format!("episodes of iteration {at}, the checkpoint is of {iteration}"),
            });
        }
        let path = file.as_path();
        let n = self.env.num_envs();
        let mut r = snap.reader("runner");
        let trackers = (|| -> gbc_core::Result<_> {
            Ok((
                r.f32s("episode_return", Some(n))?,
                r.f32s("episode_length", Some(n))?,
                r.f64s("recent_returns", None)?,
                r.f64s("recent_lengths", None)?,
            ))
        })();
        let restored = trackers.and_then(|t| Ok((t, self.env.load_episodes(snap)?)));
        match restored {
            Ok(((ret, len, rr, rl), obs)) => {
                self.episode_return = Tensor::from_slice(&ret);
                self.episode_length = Tensor::from_slice(&len);
                self.recent_returns = rr.into();
                self.recent_lengths = rl.into();
                self.obs = obs;
            }
            Err(e) => {
                tracing::warn!(
                    "{}: the checkpoint's episodes do not fit this run ({e}); it starts fresh \
                     episodes",
                    path.display()
                );
                self.obs = self.env.reset()?;
                // The reset ran the curricula over the partly restored episodes: back to the
                // checkpoint's levels and counters.
                if !env_state.is_empty() {
                    self.env.load_state_dict(env_state)?;
                }
                self.episode_return = Tensor::zeros([n as i64], (Kind::Float, Device::Cpu));
                self.episode_length = self.episode_return.copy();
            }
        }
        if let Some((_, prev)) = &mut self.amp {
            *prev = self.env.amp_states().ok_or_else(|| {
                RlError::config("amp", "the environment stopped providing AMP states")
            })?;
        }
        Ok(())
    }

    /// Restores policy, normalizers, optimizer, learning rate, iteration, random stream, the
    /// environment's training state (curriculum levels and counters), the AMP discriminator and
    /// the episodes in flight, so that the run continues exactly as if it had not stopped. A
    /// checkpoint written before the environment state or the episodes were kept loads with a
    /// warning.
    pub fn load(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let ck = checkpoint::load(path.as_ref())?;
        let wrap = |e: RlError| match e {
            RlError::Config { field, message } => RlError::Checkpoint {
                path: ck.path.clone(),
                field,
                message,
            },
            other => other,
        };
        let rng = TrainerRng::from_state(ck.rng_state).ok_or_else(|| RlError::Checkpoint {
            path: ck.path.clone(),
            field: "meta.rng_state".into(),
            message: "all-zero random state".into(),
        })?;
        match (&mut self.amp, ck.amp.is_empty()) {
            (Some((amp, _)), false) => amp.load_checkpoint_state(&ck.amp).map_err(wrap)?,
            (Some(_), true) => tracing::warn!(
                "{}: no AMP discriminator in the checkpoint; it starts untrained",
                ck.path.display()
            ),
            (None, false) => {
                return Err(RlError::Checkpoint {
                    path: ck.path.clone(),
                    field: "amp".into(),
                    message: "the checkpoint has an AMP discriminator, this run has AMP off".into(),
                });
            }
            (None, true) => {}
        }
        for a in &mut self.auxiliary {
            let prefix = format!("{}.", a.name());
            let state: BTreeMap<String, Tensor> = ck
                .aux
                .iter()
                .filter_map(|(k, t)| {
                    k.strip_prefix(&prefix)
                        .map(|n| (n.to_string(), t.shallow_clone()))
                })
                .collect();
            if state.is_empty() && !a.state_dict().is_empty() {
                tracing::warn!(
                    "{}: no state of `{}` in the checkpoint; it starts afresh",
                    ck.path.display(),
                    a.name()
                );
                continue;
            }
            a.load_state_dict(&state).map_err(|e| RlError::Checkpoint {
                path: ck.path.clone(),
                field: format!("aux.{}", a.name()),
                message: e.to_string(),
            })?;
        }
        if ck.env.is_empty() && !self.env.state_dict().is_empty() {
            tracing::warn!(
                "{}: no environment state in the checkpoint; curricula start from their \
                 initial levels",
                ck.path.display()
            );
        } else {
            self.env
                .load_state_dict(&ck.env)
                .map_err(|e| RlError::Checkpoint {
                    path: ck.path.clone(),
                    field: "env".into(),
                    message: e.to_string(),
                })?;
        }
        self.policy.load_state_dict(&ck.policy).map_err(wrap)?;
        self.ppo
            .optimizer
            .load_state_dict(&ck.optimizer)
            .map_err(wrap)?;
        self.ppo.learning_rate = ck.learning_rate;
        self.iteration = ck.iteration;
        self.rng = rng;
        self.resume_episodes(&ck.path, ck.iteration, &ck.env)
    }
}
