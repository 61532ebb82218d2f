//! The [`ActorCritic`] trait the PPO update is written against, and its MLP implementation.
//!
//! The trait sees whole [`Observations`] (all groups plus the reference stream and its mask), so
//! a transformer policy that reads observation and reference as two token streams (the GBC
//! MMTransformer) implements it without the algorithm changing.

use std::collections::BTreeMap;

use gbc_core::vec_env::{CRITIC_GROUP, ObservationSpec, Observations, POLICY_GROUP};
use tch::{Device, Kind, Tensor, nn, nn::Module};

use super::distribution::Gaussian;
use super::normalizer::EmpiricalNormalization;
use super::transformer::LoraTarget;
use crate::rng::TrainerRng;
use crate::{Result, RlError};

/// Everything the rollout stores about one action.
#[derive(Debug)]
pub struct ActOutput {
    /// `[N, A]` sampled actions.
    pub actions: Tensor,
    /// `[N]` log-probability of `actions`.
    pub log_prob: Tensor,
    /// `[N, A]` mean and standard deviation of the distribution they were drawn from.
    pub mean: Tensor,
    pub std: Tensor,
    /// `[N]` critic value of the observation.
    pub value: Tensor,
}

/// A stochastic policy with a value function, as PPO needs it.
pub trait ActorCritic {
    /// The action distribution for a batch of observations.
    fn distribution(&self, obs: &Observations) -> Result<Gaussian>;
    /// `[B]` state value.
    fn value(&self, obs: &Observations) -> Result<Tensor>;
    /// Merges `obs` into the observation normalizers (no-op outside training mode).
    fn update_normalization(&mut self, obs: &Observations);
    /// Training mode: normalizers update. Evaluation mode: they are frozen.
    fn set_training(&mut self, training: bool);
    fn is_training(&self) -> bool;
    /// Trainable tensors of the actor (including the noise std), by stable name.
    fn actor_parameters(&self) -> Vec<(String, Tensor)>;
    /// Trainable tensors of the critic, by stable name.
    fn critic_parameters(&self) -> Vec<(String, Tensor)>;
    /// Every tensor a checkpoint must hold: parameters and normalizer statistics.
    fn state_dict(&self) -> Vec<(String, Tensor)>;
    /// Restores a [`Self::state_dict`]; every tensor must be present with the same shape.
    fn load_state_dict(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()>;
    /// Sets every action dimension's noise std to `std` (> 0), keeping the mean: fine-tuning
    /// from a previous policy with a new exploration level.
    fn set_action_std(&mut self, std: f64) -> Result<()>;

    /// The observation groups the actor reads, in input order (what an exported actor takes).
    fn actor_groups(&self) -> Vec<String> {
        vec![POLICY_GROUP.to_string()]
    }

    /// The data-parallel shards that suit this network's PPO update on a CPU, taken when
    /// `update_shards = 0` (the default). Networks of small matrices (the MMTransformer at
    /// d_model 64) gain from one shard per core, where intra-op threads scale poorly; wider
    /// ones (the MLP, d_model 128) do not.
    fn preferred_update_shards(&self) -> usize {
        1
    }

    /// Freezes the network and adds LoRA adapters (the DAgger-MMPPO stage-2 teacher); from then
    /// on [`Self::actor_parameters`] lists only the adapters. `seed` draws their `A` matrices.
    /// Returns the number of adapted linears.
    fn add_lora(
        &mut self,
        rank: i64,
        alpha: f64,
        targets: &[LoraTarget],
        seed: u64,
    ) -> Result<usize> {
        let _ = (rank, alpha, targets, seed);
        Err(RlError::config(
            "dagger",
            "this policy class has no LoRA adapters",
        ))
    }

    /// Samples an action and records what PPO stores. Call inside `tch::no_grad` in rollouts.
    fn act(&self, obs: &Observations, rng: &mut TrainerRng) -> Result<ActOutput> {
        let dist = self.distribution(obs)?;
        let actions = dist.sample(rng);
        let log_prob = dist.log_prob(&actions);
        let value = self.value(obs)?;
        Ok(ActOutput {
            actions,
            log_prob,
            mean: dist.mean,
            std: dist.std,
            value,
        })
    }

    /// Deterministic action (the distribution's mean) for evaluation and deployment.
    fn act_inference(&self, obs: &Observations) -> Result<Tensor> {
        Ok(self.distribution(obs)?.mean)
    }

    fn log_prob(&self, obs: &Observations, actions: &Tensor) -> Result<Tensor> {
        Ok(self.distribution(obs)?.log_prob(actions))
    }

    fn entropy(&self, obs: &Observations) -> Result<Tensor> {
        Ok(self.distribution(obs)?.entropy())
    }
}

/// Hidden-layer nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Elu,
    Relu,
    Tanh,
}

impl Activation {
    fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Activation::Elu => x.elu(),
            Activation::Relu => x.relu(),
            Activation::Tanh => x.tanh(),
        }
    }
}

/// Fills a std parameter of either parameterization with the value for `std`.
pub(crate) fn fill_action_std(param: &Tensor, kind: NoiseStdType, std: f64) -> Result<()> {
    if !(std > 0.0 && std.is_finite()) {
        return Err(RlError::config(
            "noise_std",
            format!("must be a positive number (got {std})"),
        ));
    }
    let value = match kind {
        NoiseStdType::Scalar => std,
        NoiseStdType::Log => std.ln(),
    };
    tch::no_grad(|| {
        let _ = param.shallow_clone().fill_(value);
    });
    Ok(())
}

/// How the learnable action noise is parameterized (rsl_rl's `noise_std_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseStdType {
    /// The parameter is `std` itself, per action dimension (rsl_rl's default `"scalar"`).
    /// It is clamped to `>= 1e-6` in the forward pass so a too-large step cannot make it
    /// non-positive (rsl_rl raises an error instead).
    Scalar,
    /// The parameter is `log std` per action dimension; always positive, unbounded below.
    Log,
}

/// Configuration of [`MlpActorCritic`]. Defaults follow rsl_rl / Isaac Lab humanoid configs.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MlpActorCriticConfig {
    /// Hidden widths of the actor. Default `[512, 256, 128]`.
    pub actor_hidden_dims: Vec<i64>,
    /// Hidden widths of the critic. Default `[512, 256, 128]`.
    pub critic_hidden_dims: Vec<i64>,
    /// Default ELU.
    pub activation: Activation,
    /// Initial action std. Default 1.0.
    pub init_noise_std: f64,
    /// Default [`NoiseStdType::Scalar`].
    pub noise_std_type: NoiseStdType,
    /// Observation groups concatenated into the actor input. Default `["policy"]`.
    pub actor_obs_groups: Vec<String>,
    /// Groups of the critic input. Default: `["critic"]` when the env has it, else `["policy"]`.
    pub critic_obs_groups: Option<Vec<String>>,
    /// Running mean/var normalization of every input group. Default true (rsl_rl's default is
    /// false; Isaac Lab's humanoid tracking configs turn it on).
    pub obs_normalization: bool,
    /// Feed the reference stream to both networks as `[ref * mask, mask]` appended to the input
    /// (the MLP's stand-in for the MMTransformer's second token stream). Default false.
    pub use_reference: bool,
}

impl Default for MlpActorCriticConfig {
    fn default() -> Self {
        Self {
            actor_hidden_dims: vec![512, 256, 128],
            critic_hidden_dims: vec![512, 256, 128],
            activation: Activation::Elu,
            init_noise_std: 1.0,
            noise_std_type: NoiseStdType::Scalar,
            actor_obs_groups: vec![POLICY_GROUP.to_string()],
            critic_obs_groups: None,
            obs_normalization: true,
            use_reference: false,
        }
    }
}

/// A plain feed-forward network: linear layers with `activation` between them, each with an
/// optional LoRA adapter (`scale * B A x`, added by [`MlpActorCritic::add_lora`]).
#[derive(Debug)]
struct Mlp {
    layers: Vec<nn::Linear>,
    activation: Activation,
    lora: Vec<Option<MlpLora>>,
}

#[derive(Debug)]
struct MlpLora {
    a: Tensor,
    b: Tensor,
    scale: f64,
}

impl Mlp {
    fn new(p: nn::Path, input: i64, hidden: &[i64], output: i64, activation: Activation) -> Self {
        let mut layers = Vec::with_capacity(hidden.len() + 1);
        let mut d = input;
        for (i, &h) in hidden.iter().enumerate() {
            layers.push(nn::linear(&p / i, d, h, Default::default()));
            d = h;
        }
        layers.push(nn::linear(&p / hidden.len(), d, output, Default::default()));
        let lora = layers.iter().map(|_| None).collect();
        Self {
            layers,
            activation,
            lora,
        }
    }

    fn layer(&self, i: usize, x: &Tensor) -> Tensor {
        let y = self.layers[i].forward(x);
        match &self.lora[i] {
            Some(l) => y + x.matmul(&l.a.tr()).matmul(&l.b.tr()) * l.scale,
            None => y,
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.layer(0, x);
        for i in 1..self.layers.len() {
            h = self.layer(i, &self.activation.apply(&h));
        }
        h
    }
}

/// Separate actor and critic MLPs with a state-independent learnable action std.
#[derive(Debug)]
pub struct MlpActorCritic {
    pub config: MlpActorCriticConfig,
    vs: nn::VarStore,
    actor: Mlp,
    critic: Mlp,
    std_param: Tensor,
    actor_groups: Vec<String>,
    critic_groups: Vec<String>,
    reference_dim: Option<usize>,
    normalizers: BTreeMap<String, EmpiricalNormalization>,
    training: bool,
    num_actions: i64,
    /// Set by [`MlpActorCritic::add_lora`]: only the adapters train.
    frozen: bool,
}

impl MlpActorCritic {
    /// Builds the networks for an environment's observation spec. Weights and biases are drawn
    /// like PyTorch's default `nn.Linear` initialization (what rsl_rl uses), uniform in
    /// `+-1/sqrt(fan_in)`, but from a [`TrainerRng`] seeded with `seed`, so construction does not
    /// depend on libtorch's global generator (shared by every thread of the process).
    pub fn new(
        spec: &ObservationSpec,
        num_actions: usize,
        config: MlpActorCriticConfig,
        seed: u64,
    ) -> Result<Self> {
        if num_actions == 0 {
            return Err(RlError::config("num_actions", "must be positive"));
        }
        if !(config.init_noise_std > 0.0 && config.init_noise_std.is_finite()) {
            return Err(RlError::config(
                "init_noise_std",
                "must be a positive number",
            ));
        }
        let actor_groups = config.actor_obs_groups.clone();
        let critic_groups = match &config.critic_obs_groups {
            Some(g) => g.clone(),
            None if spec.group_dim(CRITIC_GROUP).is_some() => vec![CRITIC_GROUP.to_string()],
            None => vec![POLICY_GROUP.to_string()],
        };
        let group_width = |field: &str, groups: &[String]| -> Result<i64> {
            if groups.is_empty() {
                return Err(RlError::config(
                    field,
                    "needs at least one observation group",
                ));
            }
            let mut w = 0;
            for g in groups {
                let d = spec.group_dim(g).ok_or_else(|| {
                    RlError::config(
                        field,
                        format!("the environment has no observation group `{g}`"),
                    )
                })?;
                w += d as i64;
            }
            Ok(w)
        };
        let mut actor_in = group_width("actor_obs_groups", &actor_groups)?;
        let mut critic_in = group_width("critic_obs_groups", &critic_groups)?;
        let reference_dim = if config.use_reference {
            let d = spec.reference_dim.ok_or_else(|| {
                RlError::config("use_reference", "the environment has no reference stream")
            })?;
            actor_in += d as i64 + 1;
            critic_in += d as i64 + 1;
            Some(d)
        } else {
            None
        };
        let mut normalizers = BTreeMap::new();
        if config.obs_normalization {
            for g in actor_groups.iter().chain(&critic_groups) {
                if let Some(d) = spec.group_dim(g) {
                    normalizers
                        .entry(g.clone())
                        .or_insert_with(|| EmpiricalNormalization::new(d));
                }
            }
        }
        let vs = nn::VarStore::new(Device::Cpu);
        let root = vs.root();
        let a = num_actions as i64;
        let mut actor = Mlp::new(
            &root / "actor",
            actor_in,
            &config.actor_hidden_dims,
            a,
            config.activation,
        );
        let mut critic = Mlp::new(
            &root / "critic",
            critic_in,
            &config.critic_hidden_dims,
            1,
            config.activation,
        );
        let init = match config.noise_std_type {
            NoiseStdType::Scalar => config.init_noise_std,
            NoiseStdType::Log => config.init_noise_std.ln(),
        };
        let std_param = root.var("std", &[a], nn::Init::Const(init));
        let mut rng = TrainerRng::seed_from_u64(seed);
        tch::no_grad(|| {
            for layer in actor.layers.iter_mut().chain(critic.layers.iter_mut()) {
                let fan_in = layer.ws.size()[1];
                let bound = 1.0 / (fan_in as f64).sqrt();
                layer
                    .ws
                    .copy_(&rng.uniform_tensor(&layer.ws.size(), -bound, bound));
                if let Some(bs) = layer.bs.as_mut() {
                    bs.copy_(&rng.uniform_tensor(&bs.size(), -bound, bound));
                }
            }
        });
        Ok(Self {
            config,
            vs,
            actor,
            critic,
            std_param,
            actor_groups,
            critic_groups,
            reference_dim,
            normalizers,
            training: true,
            num_actions: a,
            frozen: false,
        })
    }

    /// Turns this network into a LoRA teacher (DAgger-MMPPO stage 2): freezes every tensor and
    /// adds rank-`rank` adapters scaled `alpha / rank` to every linear of the actor (an MLP has
    /// no attention projections, so the MMTransformer's `targets` do not apply here). `A` is
    /// drawn like a linear layer from `seed`, `B` is zero, so the teacher starts as the prior.
    /// Afterwards [`ActorCritic::actor_parameters`] lists only the adapters and the critic
    /// none. Returns the number of adapted linears.
    pub fn add_lora(&mut self, rank: i64, alpha: f64, seed: u64) -> Result<usize> {
        if rank <= 0 {
            return Err(RlError::config("lora.rank", "must be positive"));
        }
        if !(alpha > 0.0 && alpha.is_finite()) {
            return Err(RlError::config("lora.alpha", "must be a positive number"));
        }
        for (_, t) in self.vs.variables() {
            let _ = t.set_requires_grad(false);
        }
        let mut rng = TrainerRng::seed_from_u64(seed ^ 0x10ba);
        let mut n = 0;
        for (layer, slot) in self.actor.layers.iter().zip(self.actor.lora.iter_mut()) {
            if slot.is_some() {
                continue;
            }
            let [out, input] = [layer.ws.size()[0], layer.ws.size()[1]];
            let bound = 1.0 / (input as f64).sqrt();
            let a = rng
                .uniform_tensor(&[rank, input], -bound, bound)
                .set_requires_grad(true);
            let b = Tensor::zeros([out, rank], (Kind::Float, Device::Cpu)).set_requires_grad(true);
            *slot = Some(MlpLora {
                a,
                b,
                scale: alpha / rank as f64,
            });
            n += 1;
        }
        self.frozen = true;
        Ok(n)
    }

    fn lora_tensors(&self) -> Vec<(String, Tensor)> {
        let mut v = Vec::new();
        for (i, l) in self.actor.lora.iter().enumerate() {
            if let Some(l) = l {
                v.push((format!("actor_lora.{i}.a"), l.a.shallow_clone()));
                v.push((format!("actor_lora.{i}.b"), l.b.shallow_clone()));
            }
        }
        v
    }

    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    pub fn normalizer(&self, group: &str) -> Option<&EmpiricalNormalization> {
        self.normalizers.get(group)
    }

    /// Current per-dimension action std `[A]`.
    pub fn action_std(&self) -> Tensor {
        match self.config.noise_std_type {
            NoiseStdType::Scalar => self.std_param.clamp_min(1e-6),
            NoiseStdType::Log => self.std_param.exp(),
        }
    }

    fn input(&self, obs: &Observations, groups: &[String]) -> Result<Tensor> {
        let mut parts = Vec::with_capacity(groups.len() + 2);
        for g in groups {
            let x = obs.require(g)?;
            parts.push(match self.normalizers.get(g) {
                Some(n) => n.normalize(x),
                None => x.shallow_clone(),
            });
        }
        if let Some(d) = self.reference_dim {
            let r = obs.reference.as_ref().ok_or_else(|| {
                RlError::Env(gbc_core::CoreError::Invalid {
                    context: "observations".into(),
                    message: "the policy reads the reference stream but the batch has none".into(),
                })
            })?;
            let got = r.obs.size()[1];
            if got != d as i64 {
                return Err(RlError::config(
                    "use_reference",
                    format!("reference width {got}, policy built for {d}"),
                ));
            }
            // `where`, not a product: a masked row may hold anything, NaN included.
            let keep = r.mask.to_kind(Kind::Bool).unsqueeze(1);
            parts.push(r.obs.where_scalarother(&keep, 0.0));
            parts.push(keep.to_kind(Kind::Float));
        }
        Ok(if parts.len() == 1 {
            parts.pop().unwrap_or_else(Tensor::new)
        } else {
            Tensor::cat(&parts, 1)
        })
    }

    fn named(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

impl ActorCritic for MlpActorCritic {
    fn distribution(&self, obs: &Observations) -> Result<Gaussian> {
        let x = self.input(obs, &self.actor_groups)?;
        let mean = self.actor.forward(&x);
        let std = self
            .action_std()
            .expand([mean.size()[0], self.num_actions], false);
        Ok(Gaussian { mean, std })
    }

    fn value(&self, obs: &Observations) -> Result<Tensor> {
        let x = self.input(obs, &self.critic_groups)?;
        Ok(self.critic.forward(&x).squeeze_dim(-1))
    }

    fn update_normalization(&mut self, obs: &Observations) {
        if !self.training {
            return;
        }
        for (g, n) in self.normalizers.iter_mut() {
            if let Some(x) = obs.get(g) {
                n.update(x);
            }
        }
    }

    fn set_training(&mut self, training: bool) {
        self.training = training;
    }

    fn is_training(&self) -> bool {
        self.training
    }

    fn actor_parameters(&self) -> Vec<(String, Tensor)> {
        if self.frozen {
            return self.lora_tensors();
        }
        let mut v = self.named("actor");
        v.extend(self.named("std"));
        v
    }

    fn critic_parameters(&self) -> Vec<(String, Tensor)> {
        if self.frozen {
            return Vec::new();
        }
        self.named("critic")
    }

    fn add_lora(
        &mut self,
        rank: i64,
        alpha: f64,
        _targets: &[LoraTarget],
        seed: u64,
    ) -> Result<usize> {
        MlpActorCritic::add_lora(self, rank, alpha, seed)
    }

    fn actor_groups(&self) -> Vec<String> {
        self.actor_groups.clone()
    }

    fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut v = self.named("");
        v.extend(self.lora_tensors());
        for (g, n) in &self.normalizers {
            v.push((format!("normalizer.{g}.mean"), n.mean.shallow_clone()));
            v.push((format!("normalizer.{g}.var"), n.var.shallow_clone()));
            v.push((
                format!("normalizer.{g}.count"),
                Tensor::from_slice(&[n.count]),
            ));
        }
        v
    }

    fn set_action_std(&mut self, std: f64) -> Result<()> {
        fill_action_std(&self.std_param, self.config.noise_std_type, std)
    }

    fn load_state_dict(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        let take = |name: &str, like: &Tensor| -> Result<Tensor> {
            let t = state
                .get(name)
                .ok_or_else(|| RlError::config(name, "missing from the state dict"))?;
            if t.size() != like.size() {
                return Err(RlError::config(
                    name,
                    format!(
                        "shape {:?} in the state dict, model has {:?}",
                        t.size(),
                        like.size()
                    ),
                ));
            }
            Ok(t.to_kind(like.kind()))
        };
        // Validate everything before touching the model so a bad file leaves it unchanged.
        let mut params = Vec::new();
        for (name, p) in self.named("").into_iter().chain(self.lora_tensors()) {
            params.push((take(&name, &p)?, p));
        }
        let mut norms = Vec::new();
        for (g, n) in &self.normalizers {
            let mean = take(&format!("normalizer.{g}.mean"), &n.mean)?;
            let var = take(&format!("normalizer.{g}.var"), &n.var)?;
            let count = take(
                &format!("normalizer.{g}.count"),
                &Tensor::from_slice(&[0i64]),
            )?;
            norms.push((g.clone(), mean, var, count.int64_value(&[0])));
        }
        tch::no_grad(|| {
            for (src, mut dst) in params {
                dst.copy_(&src);
            }
        });
        for (g, mean, var, count) in norms {
            if let Some(n) = self.normalizers.get_mut(&g) {
                n.std = var.sqrt();
                n.mean = mean;
                n.var = var;
                n.count = count;
            }
        }
        Ok(())
    }
}

/// A boxed actor-critic (what [`super::factory::build_policy`] returns) is one too, so the runner
/// and PPO take `Box<dyn ActorCritic>` like a concrete network. Every method forwards, including
/// the provided ones a network may override.
impl<T: ActorCritic + ?Sized> ActorCritic for Box<T> {
    fn distribution(&self, obs: &Observations) -> Result<Gaussian> {
        (**self).distribution(obs)
    }
    fn value(&self, obs: &Observations) -> Result<Tensor> {
        (**self).value(obs)
    }
    fn preferred_update_shards(&self) -> usize {
        (**self).preferred_update_shards()
    }
    fn update_normalization(&mut self, obs: &Observations) {
        (**self).update_normalization(obs)
    }
    fn set_training(&mut self, training: bool) {
        (**self).set_training(training)
    }
    fn is_training(&self) -> bool {
        (**self).is_training()
    }
    fn actor_parameters(&self) -> Vec<(String, Tensor)> {
        (**self).actor_parameters()
    }
    fn critic_parameters(&self) -> Vec<(String, Tensor)> {
        (**self).critic_parameters()
    }
    fn state_dict(&self) -> Vec<(String, Tensor)> {
        (**self).state_dict()
    }
    fn load_state_dict(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        (**self).load_state_dict(state)
    }
    fn set_action_std(&mut self, std: f64) -> Result<()> {
        (**self).set_action_std(std)
    }
    fn add_lora(
        &mut self,
        rank: i64,
        alpha: f64,
        targets: &[LoraTarget],
        seed: u64,
    ) -> Result<usize> {
        (**self).add_lora(rank, alpha, targets, seed)
    }
    fn actor_groups(&self) -> Vec<String> {
        (**self).actor_groups()
    }
    fn act(&self, obs: &Observations, rng: &mut TrainerRng) -> Result<ActOutput> {
        (**self).act(obs, rng)
    }
    fn act_inference(&self, obs: &Observations) -> Result<Tensor> {
        (**self).act_inference(obs)
    }
    fn log_prob(&self, obs: &Observations, actions: &Tensor) -> Result<Tensor> {
        (**self).log_prob(obs, actions)
    }
    fn entropy(&self, obs: &Observations) -> Result<Tensor> {
        (**self).entropy(obs)
    }
}
