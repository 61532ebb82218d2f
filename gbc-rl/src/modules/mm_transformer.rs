//! The GBC MMTransformer actor-critic (paper III-B): the observation and the reference
//! observation are two modalities, each tokenized by its own [`TokenEmbedding`], laid out as
//! `[cls] E_obs [sep] E_ref`, given learned positional and type (modality) embeddings, RMSNorm-ed
//! and passed through a pre-LN transformer encoder. The action mean is a linear head on the
//! `[cls]` output; the action std is a state-independent learnable parameter (as rsl_rl).
//!
//! Reference availability: where an environment's reference mask is false, `[sep]` and the
//! reference tokens are removed from attention by a key-padding mask, so those rows compute
//! exactly what an observation-only sequence `[cls] E_obs` computes; when the batch has no
//! reference stream at all (or every row is masked) the reference embedding is not evaluated.
//!
//! Critic: an MLP on the critic groups (default, optionally with the reference appended as
//! `[ref * mask, mask]` like [`super::MlpActorCritic`]), a transformer of its own, or a value
//! head on the actor's `[cls]` (the paper's shared encoder with independent heads).
//!
//! Hybrid (the paper's MMT-MLP backbone comparison): with `hybrid_mlp_dims` set, an MLP on the
//! observation alone also predicts the mean, and the two are fused with a learnable weight
//! `w = sigmoid(logit)`, `mean = w * mlp + (1 - w) * transformer` (init `w = 0.5`).

use std::collections::BTreeMap;

use gbc_core::vec_env::{CRITIC_GROUP, ObservationSpec, Observations, POLICY_GROUP};
use tch::{Kind, Tensor};

use super::actor_critic::{ActOutput, Activation, ActorCritic, NoiseStdType};
use super::distribution::Gaussian;
use super::embedding::{TokenEmbedding, TokenizerConfig};
use super::normalizer::EmpiricalNormalization;
use super::transformer::{Encoder, Linear, LoraTarget, ParamStore, RmsNorm};
use crate::rng::TrainerRng;
use crate::{Result, RlError};

/// Which value function the MMTransformer actor-critic uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticKind {
    /// An MLP on the critic groups (and the reference, see `critic_reference`).
    Mlp,
    /// A second MMTransformer (own embeddings and encoder) on the critic groups and the reference.
    Transformer,
    /// A value head on the actor's `[cls]` output: one encoder, two heads.
    Shared,
}

/// Configuration of [`MmTransformerActorCritic`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MmTransformerConfig {
    /// Token width. Default 64.
    pub d_model: i64,
    /// Attention heads (must divide `d_model`). Default 4.
    pub num_heads: i64,
    /// Encoder layers. Default 2.
    pub num_layers: usize,
    /// FFN width as a multiple of `d_model`. Default 4 (BERT).
    pub ffn_ratio: i64,
    /// Tokenization of the actor's observation (the concatenated `actor_obs_groups`). Default:
    /// V1, one token.
    pub observation: TokenizerConfig,
    /// Tokenization of the reference observation. Default: V1, one token.
    pub reference: TokenizerConfig,
    /// Read the reference stream. Default `None`: when the environment has one.
    pub use_reference: Option<bool>,
    /// Groups concatenated into the actor's observation stream. Default `["policy"]`.
    pub actor_obs_groups: Vec<String>,
    /// Groups of the critic. Default: `["critic"]` when the env has it, else `["policy"]`.
    pub critic_obs_groups: Option<Vec<String>>,
    /// Default [`CriticKind::Mlp`].
    pub critic: CriticKind,
    /// Hidden widths of the MLP critic. Default `[512, 256, 128]` (rsl_rl).
    pub critic_hidden_dims: Vec<i64>,
    /// MLP critic: append `[ref * mask, mask]` to its input when the reference is read. Default
    /// true.
    pub critic_reference: bool,
    /// Tokenization of the critic groups for the transformer critic. Default: V1, one token.
    pub critic_observation: TokenizerConfig,
    /// Nonlinearity of the MLP critic and of the hybrid MLP branch. Default ELU.
    pub mlp_activation: Activation,
    /// Hidden widths of the hybrid MLP branch; empty: no branch (plain MMTransformer). Default
    /// empty.
    pub hybrid_mlp_dims: Vec<i64>,
    /// Initial action std. Default 1.0.
    pub init_noise_std: f64,
    /// Default [`NoiseStdType::Scalar`] (rsl_rl's default); `log` learns `log std`.
    pub noise_std_type: NoiseStdType,
    /// Running mean/var normalization of every input group and of the reference (statistics
    /// over the rows whose reference is present). Default true.
    pub obs_normalization: bool,
    /// Fused attention kernel (`scaled_dot_product_attention`) instead of explicit softmax
    /// attention. Default true.
    pub fused_attention: bool,
    /// Run the encoder's attention and FFN blocks in bfloat16 (residual stream, norms,
    /// embeddings, heads and parameters stay f32). Several times faster matmuls on CPUs with
    /// AMX, at bf16 precision (8-bit mantissa). Default false.
    pub bf16: bool,
}

impl Default for MmTransformerConfig {
    fn default() -> Self {
        Self {
            d_model: 64,
            num_heads: 4,
            num_layers: 2,
            ffn_ratio: 4,
            observation: TokenizerConfig::default(),
            reference: TokenizerConfig::default(),
            use_reference: None,
            actor_obs_groups: vec![POLICY_GROUP.to_string()],
            critic_obs_groups: None,
            critic: CriticKind::Mlp,
            critic_hidden_dims: vec![512, 256, 128],
            critic_reference: true,
            critic_observation: TokenizerConfig::default(),
            mlp_activation: Activation::Elu,
            hybrid_mlp_dims: Vec::new(),
            init_noise_std: 1.0,
            noise_std_type: NoiseStdType::Scalar,
            obs_normalization: true,
            fused_attention: true,
            bf16: false,
        }
    }
}

fn activate(a: Activation, x: &Tensor) -> Tensor {
    match a {
        Activation::Elu => x.elu(),
        Activation::Relu => x.relu(),
        Activation::Tanh => x.tanh(),
    }
}

/// A feed-forward network built from [`Linear`]s.
#[derive(Debug)]
struct Mlp {
    layers: Vec<Linear>,
    activation: Activation,
}

impl Mlp {
    fn new(
        ps: &mut ParamStore,
        name: &str,
        input: i64,
        hidden: &[i64],
        output: i64,
        activation: Activation,
    ) -> Self {
        let mut layers = Vec::with_capacity(hidden.len() + 1);
        let mut d = input;
        for (i, &h) in hidden.iter().enumerate() {
            layers.push(Linear::new(ps, &format!("{name}.{i}"), d, h, true));
            d = h;
        }
        layers.push(Linear::new(
            ps,
            &format!("{name}.{}", hidden.len()),
            d,
            output,
            true,
        ));
        Self { layers, activation }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.layers[0].forward(x);
        for layer in &self.layers[1..] {
            h = layer.forward(&activate(self.activation, &h));
        }
        h
    }
}

/// Token type (modality) indices.
const TYPE_SPECIAL: i64 = 0;
const TYPE_OBS: i64 = 1;
const TYPE_REF: i64 = 2;

/// Embeddings plus encoder: `[cls] E_obs [sep] E_ref` -> the `[cls]` output `[B, d]`.
#[derive(Debug)]
struct Tower {
    obs_embed: TokenEmbedding,
    ref_embed: Option<TokenEmbedding>,
    cls: Tensor,
    sep: Tensor,
    /// `[L_max, d]` learned positions.
    pos: Tensor,
    /// `[3, d]` special / observation / reference.
    types: Tensor,
    input_norm: RmsNorm,
    encoder: Encoder,
}

/// The reference part of a forward pass: normalized values and the row mask.
struct RefInput {
    x: Tensor,
    /// `[B]` bool.
    mask: Tensor,
    /// Every row has its reference (no key-padding mask needed).
    all_present: bool,
}

impl Tower {
    fn new(
        ps: &mut ParamStore,
        name: &str,
        c: &MmTransformerConfig,
        obs_width: usize,
        obs_tok: &TokenizerConfig,
        obs_field: &str,
        ref_width: Option<usize>,
    ) -> Result<Self> {
        let d = c.d_model;
        let obs_embed = TokenEmbedding::new(
            ps,
            &format!("{name}.obs_embed"),
            obs_field,
            obs_width,
            obs_tok,
            d,
        )?;
        let ref_embed = match ref_width {
            Some(w) => Some(TokenEmbedding::new(
                ps,
                &format!("{name}.ref_embed"),
                "reference",
                w,
                &c.reference,
                d,
            )?),
            None => None,
        };
        let len = 1
            + obs_embed.num_tokens()
            + ref_embed.as_ref().map(|r| 1 + r.num_tokens()).unwrap_or(0);
        // BERT's initialization of the learned embeddings: N(0, 0.02^2).
        let cls = ps.normal(format!("{name}.cls"), &[d], 0.02);
        let sep = ps.normal(format!("{name}.sep"), &[d], 0.02);
        let pos = ps.normal(format!("{name}.pos"), &[len, d], 0.02);
        let types = ps.normal(format!("{name}.types"), &[3, d], 0.02);
        let input_norm = RmsNorm::new(ps, &format!("{name}.input_norm"), d);
        let mut encoder = Encoder::new(
            ps,
            &format!("{name}.encoder"),
            d,
            c.num_heads,
            c.num_layers,
            c.ffn_ratio * d,
            c.fused_attention,
        );
        encoder.set_bf16(c.bf16);
        Ok(Self {
            obs_embed,
            ref_embed,
            cls,
            sep,
            pos,
            types,
            input_norm,
            encoder,
        })
    }

    /// `[B, 1, d]` special token; `like` is `[B, ...]` (expand_as keeps a traced graph's batch
    /// size dynamic).
    fn special(&self, token: &Tensor, like: &Tensor) -> Tensor {
        let t = (token + self.types.get(TYPE_SPECIAL)).view([1, 1, -1]);
        t.expand_as(&like.narrow(1, 0, 1))
    }

    /// `[B, d]` output of `[cls]`.
    fn forward(&self, obs: &Tensor, reference: Option<&RefInput>) -> Tensor {
        let e_obs = self.obs_embed.forward(obs) + self.types.get(TYPE_OBS);
        let mut parts = vec![self.special(&self.cls, &e_obs), e_obs.shallow_clone()];
        let mut mask = None;
        if let (Some(r), Some(embed)) = (reference, &self.ref_embed) {
            let e_ref = embed.forward(&r.x) + self.types.get(TYPE_REF);
            let n_ref = 1 + embed.num_tokens();
            parts.push(self.special(&self.sep, &e_obs));
            parts.push(e_ref);
            if !r.all_present {
                let n_obs = 1 + self.obs_embed.num_tokens();
                let keep_obs = r.mask.view([-1, 1]).expand([-1, n_obs], false).ones_like();
                let keep_ref = r.mask.view([-1, 1]).expand([-1, n_ref], false);
                mask = Some(Tensor::cat(&[keep_obs, keep_ref], 1));
            }
        }
        let x = Tensor::cat(&parts, 1);
        let len = x.size()[1];
        let x = self.input_norm.forward(&(x + self.pos.narrow(0, 0, len)));
        self.encoder.forward_first(&x, mask.as_ref())
    }
}

#[derive(Debug)]
enum Critic {
    Mlp { mlp: Mlp, use_reference: bool },
    Transformer { tower: Box<Tower>, head: Linear },
    Shared { head: Linear },
}

/// See the module documentation.
#[derive(Debug)]
pub struct MmTransformerActorCritic {
    pub config: MmTransformerConfig,
    ps: ParamStore,
    actor: Tower,
    action_head: Linear,
    hybrid: Option<(Mlp, Tensor)>,
    critic: Critic,
    std_param: Tensor,
    actor_groups: Vec<String>,
    critic_groups: Vec<String>,
    reference_dim: Option<usize>,
    normalizers: BTreeMap<String, EmpiricalNormalization>,
    ref_normalizer: Option<EmpiricalNormalization>,
    training: bool,
    num_actions: i64,
}

/// State-dict key prefix of the reference normalizer (observation groups use `normalizer.`).
const REF_NORMALIZER: &str = "reference_normalizer";

impl MmTransformerActorCritic {
    /// Builds the networks for an environment's observation spec; every parameter is drawn from
    /// a [`TrainerRng`] seeded with `seed` (linears as PyTorch's default `nn.Linear` init,
    /// learned embeddings `N(0, 0.02^2)`, norms at identity).
    pub fn new(
        spec: &ObservationSpec,
        num_actions: usize,
        config: MmTransformerConfig,
        seed: u64,
    ) -> Result<Self> {
        let c = &config;
        if num_actions == 0 {
            return Err(RlError::config("num_actions", "must be positive"));
        }
        if !(c.init_noise_std > 0.0 && c.init_noise_std.is_finite()) {
            return Err(RlError::config(
                "init_noise_std",
                "must be a positive number",
            ));
        }
        if c.d_model <= 0 || c.num_heads <= 0 || c.d_model % c.num_heads != 0 {
            return Err(RlError::config(
                "num_heads",
                format!(
                    "{} heads do not divide d_model = {}",
                    c.num_heads, c.d_model
                ),
            ));
        }
        if c.ffn_ratio <= 0 {
            return Err(RlError::config("ffn_ratio", "must be positive"));
        }
        let actor_groups = c.actor_obs_groups.clone();
        let critic_groups = match &c.critic_obs_groups {
            Some(g) => g.clone(),
            None if spec.group_dim(CRITIC_GROUP).is_some() => vec![CRITIC_GROUP.to_string()],
            None => vec![POLICY_GROUP.to_string()],
        };
        let width = |field: &str, groups: &[String]| -> Result<usize> {
            if groups.is_empty() {
                return Err(RlError::config(
                    field,
                    "needs at least one observation group",
                ));
            }
            groups.iter().try_fold(0, |w, g| {
                spec.group_dim(g).map(|d| w + d).ok_or_else(|| {
                    RlError::config(
                        field,
                        format!("the environment has no observation group `{g}`"),
                    )
                })
            })
        };
        let actor_in = width("actor_obs_groups", &actor_groups)?;
        let critic_in = width("critic_obs_groups", &critic_groups)?;
        let reference_dim = match c.use_reference {
            Some(true) => Some(spec.reference_dim.ok_or_else(|| {
                RlError::config("use_reference", "the environment has no reference stream")
            })?),
            Some(false) => None,
            None => spec.reference_dim,
        };
        let mut normalizers = BTreeMap::new();
        if c.obs_normalization {
            for g in actor_groups.iter().chain(&critic_groups) {
                if let Some(d) = spec.group_dim(g) {
                    normalizers
                        .entry(g.clone())
                        .or_insert_with(|| EmpiricalNormalization::new(d));
                }
            }
        }
        let ref_normalizer = reference_dim
            .filter(|_| c.obs_normalization)
            .map(EmpiricalNormalization::new);

        let mut ps = ParamStore::new(seed);
        let a = num_actions as i64;
        let d = c.d_model;
        let actor = Tower::new(
            &mut ps,
            "actor",
            c,
            actor_in,
            &c.observation,
            "observation",
            reference_dim,
        )?;
        let action_head = Linear::new(&mut ps, "actor.action_head", d, a, true);
        let hybrid = if c.hybrid_mlp_dims.is_empty() {
            None
        } else {
            let mlp = Mlp::new(
                &mut ps,
                "actor.hybrid_mlp",
                actor_in as i64,
                &c.hybrid_mlp_dims,
                a,
                c.mlp_activation,
            );
            let logit = ps.constant("actor.hybrid_logit".into(), &[1], 0.0);
            Some((mlp, logit))
        };
        let critic = match c.critic {
            CriticKind::Mlp => {
                let use_reference = c.critic_reference && reference_dim.is_some();
                let extra = if use_reference {
                    reference_dim.unwrap_or(0) + 1
                } else {
                    0
                };
                Critic::Mlp {
                    mlp: Mlp::new(
                        &mut ps,
                        "critic.mlp",
                        (critic_in + extra) as i64,
                        &c.critic_hidden_dims,
                        1,
                        c.mlp_activation,
                    ),
                    use_reference,
                }
            }
            CriticKind::Transformer => Critic::Transformer {
                tower: Box::new(Tower::new(
                    &mut ps,
                    "critic",
                    c,
                    critic_in,
                    &c.critic_observation,
                    "critic_observation",
                    reference_dim,
                )?),
                head: Linear::new(&mut ps, "critic.value_head", d, 1, true),
            },
            CriticKind::Shared => Critic::Shared {
                head: Linear::new(&mut ps, "critic.value_head", d, 1, true),
            },
        };
        let init = match c.noise_std_type {
            NoiseStdType::Scalar => c.init_noise_std,
            NoiseStdType::Log => c.init_noise_std.ln(),
        };
        let std_param = ps.constant("std".into(), &[a], init);
        Ok(Self {
            config,
            ps,
            actor,
            action_head,
            hybrid,
            critic,
            std_param,
            actor_groups,
            critic_groups,
            reference_dim,
            normalizers,
            ref_normalizer,
            training: true,
            num_actions: a,
        })
    }

    /// Current per-dimension action std `[A]`.
    pub fn action_std(&self) -> Tensor {
        match self.config.noise_std_type {
            NoiseStdType::Scalar => self.std_param.clamp_min(1e-6),
            NoiseStdType::Log => self.std_param.exp(),
        }
    }

    /// Tokens of the full actor sequence `[cls] E_obs [sep] E_ref` (without the reference: `1 +
    /// E_obs`).
    pub fn sequence_length(&self) -> i64 {
        self.actor.pos.size()[0]
    }

    pub fn normalizer(&self, group: &str) -> Option<&EmpiricalNormalization> {
        self.normalizers.get(group)
    }

    pub fn reference_normalizer(&self) -> Option<&EmpiricalNormalization> {
        self.ref_normalizer.as_ref()
    }

    /// Every named tensor of the network (trainable or frozen), in construction order.
    pub fn parameters(&self) -> &[(String, Tensor)] {
        self.ps.all()
    }

    /// Weight of the MLP branch in the hybrid's fused mean, `None` without the branch.
    pub fn hybrid_weight(&self) -> Option<f64> {
        self.hybrid
            .as_ref()
            .map(|(_, l)| tch::no_grad(|| l.sigmoid().double_value(&[0])))
    }

    /// Turns this network into a LoRA teacher: freezes every tensor (weights, embeddings, norms,
    /// heads, std) and adds rank-`rank` adapters scaled `alpha / rank` to the `targets` of every
    /// actor encoder layer. Afterwards [`ActorCritic::actor_parameters`] lists only the
    /// adapters. Returns the number of adapted linears.
    pub fn add_lora(&mut self, rank: i64, alpha: f64, targets: &[LoraTarget]) -> Result<usize> {
        if rank <= 0 {
            return Err(RlError::config("lora.rank", "must be positive"));
        }
        if !(alpha > 0.0 && alpha.is_finite()) {
            return Err(RlError::config("lora.alpha", "must be a positive number"));
        }
        if targets.is_empty() {
            return Err(RlError::config("lora.targets", "needs at least one target"));
        }
        self.ps.freeze_all();
        Ok(self
            .actor
            .encoder
            .add_lora(&mut self.ps, rank, alpha, targets))
    }

    fn group_input(&self, obs: &Observations, groups: &[String]) -> Result<Tensor> {
        let mut parts = Vec::with_capacity(groups.len());
        for g in groups {
            let x = obs.require(g)?;
            parts.push(match self.normalizers.get(g) {
                Some(n) => n.normalize(x),
                None => x.shallow_clone(),
            });
        }
        Ok(if parts.len() == 1 {
            parts.pop().unwrap_or_else(Tensor::new)
        } else {
            Tensor::cat(&parts, 1)
        })
    }

    /// The normalized reference with masked rows zeroed (so that whatever the environment left
    /// there, NaN included, cannot reach the network); `None` when the policy does not read the
    /// reference, the batch has none, or no row has one.
    fn reference_input(&self, obs: &Observations) -> Result<Option<RefInput>> {
        let Some(d) = self.reference_dim else {
            return Ok(None);
        };
        let Some(r) = obs.reference.as_ref() else {
            return Ok(None);
        };
        let got = r.obs.size().get(1).copied().unwrap_or(0);
        if got != d as i64 {
            return Err(RlError::config(
                "use_reference",
                format!("reference width {got}, policy built for {d}"),
            ));
        }
        let mask = r.mask.to_kind(Kind::Bool);
        let present = mask.sum(Kind::Int64).int64_value(&[]);
        if present == 0 {
            return Ok(None);
        }
        let x = match &self.ref_normalizer {
            Some(n) => n.normalize(&r.obs),
            None => r.obs.shallow_clone(),
        };
        let x = x.where_scalarother(&mask.unsqueeze(1), 0.0);
        Ok(Some(RefInput {
            x,
            all_present: present == mask.size()[0],
            mask,
        }))
    }

    fn actor_mean(&self, obs: &Observations) -> Result<(Tensor, Tensor)> {
        let x = self.group_input(obs, &self.actor_groups)?;
        let r = self.reference_input(obs)?;
        let cls = self.actor.forward(&x, r.as_ref());
        let mut mean = self.action_head.forward(&cls);
        if let Some((mlp, logit)) = &self.hybrid {
            let w = logit.sigmoid();
            mean = &w * mlp.forward(&x) + (1.0 - &w) * mean;
        }
        Ok((mean, cls))
    }

    fn gaussian(&self, mean: Tensor) -> Gaussian {
        let std = self
            .action_std()
            .expand([mean.size()[0], self.num_actions], false);
        Gaussian { mean, std }
    }

    fn critic_value(&self, obs: &Observations) -> Result<Tensor> {
        let v = match &self.critic {
            Critic::Mlp { mlp, use_reference } => {
                let x = self.group_input(obs, &self.critic_groups)?;
                let x = match (use_reference, self.reference_dim, &obs.reference) {
                    (true, Some(d), Some(r)) => {
                        let m = r.mask.to_kind(Kind::Float).unsqueeze(1);
                        let rx = match &self.ref_normalizer {
                            Some(n) => n.normalize(&r.obs),
                            None => r.obs.shallow_clone(),
                        }
                        .where_scalarother(&r.mask.to_kind(Kind::Bool).unsqueeze(1), 0.0);
                        if rx.size()[1] != d as i64 {
                            return Err(RlError::config(
                                "use_reference",
                                format!("reference width {}, policy built for {d}", rx.size()[1]),
                            ));
                        }
                        Tensor::cat(&[x, rx, m], 1)
                    }
                    (true, Some(d), None) => {
                        let b = x.size()[0];
                        let z = Tensor::zeros([b, d as i64 + 1], (Kind::Float, x.device()));
                        Tensor::cat(&[x, z], 1)
                    }
                    _ => x,
                };
                mlp.forward(&x)
            }
            Critic::Transformer { tower, head } => {
                let x = self.group_input(obs, &self.critic_groups)?;
                let r = self.reference_input(obs)?;
                head.forward(&tower.forward(&x, r.as_ref()))
            }
            Critic::Shared { head } => head.forward(&self.actor_mean(obs)?.1),
        };
        Ok(v.squeeze_dim(-1))
    }
}

impl ActorCritic for MmTransformerActorCritic {
    /// Two up to d_model 64, one above. Measured on the 2-core reference machine
    /// (`docs/experiments.md` §3): at d_model 64 two shards take ~15 % off the update, at
    /// d_model 128 they add ~30 % (36 -> 48 s), where one batch on two intra-op threads
    /// already scales.
    fn preferred_update_shards(&self) -> usize {
        if self.config.d_model <= 64 { 2 } else { 1 }
    }
    fn add_lora(
        &mut self,
        rank: i64,
        alpha: f64,
        targets: &[LoraTarget],
        _seed: u64,
    ) -> Result<usize> {
        MmTransformerActorCritic::add_lora(self, rank, alpha, targets)
    }

    fn actor_groups(&self) -> Vec<String> {
        self.actor_groups.clone()
    }

    fn distribution(&self, obs: &Observations) -> Result<Gaussian> {
        Ok(self.gaussian(self.actor_mean(obs)?.0))
    }

    fn value(&self, obs: &Observations) -> Result<Tensor> {
        self.critic_value(obs)
    }

    /// With the shared critic one encoder pass serves both heads.
    fn act(&self, obs: &Observations, rng: &mut TrainerRng) -> Result<ActOutput> {
        let (dist, value) = match &self.critic {
            Critic::Shared { head } => {
                let (mean, cls) = self.actor_mean(obs)?;
                (self.gaussian(mean), head.forward(&cls).squeeze_dim(-1))
            }
            _ => (self.distribution(obs)?, self.critic_value(obs)?),
        };
        let actions = dist.sample(rng);
        let log_prob = dist.log_prob(&actions);
        Ok(ActOutput {
            actions,
            log_prob,
            mean: dist.mean,
            std: dist.std,
            value,
        })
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
        if let (Some(n), Some(r)) = (self.ref_normalizer.as_mut(), &obs.reference) {
            // Only rows that carry a reference: the zeros of the others are not data.
            let rows = r.mask.to_kind(Kind::Bool).nonzero().squeeze_dim(1);
            if rows.numel() > 0 {
                n.update(&r.obs.index_select(0, &rows));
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
        let mut v = self.ps.trainable("actor.");
        v.extend(self.ps.trainable("std"));
        v
    }

    fn critic_parameters(&self) -> Vec<(String, Tensor)> {
        self.ps.trainable("critic.")
    }

    fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self
            .ps
            .all()
            .iter()
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect();
        let mut push = |prefix: String, n: &EmpiricalNormalization| {
            v.push((format!("{prefix}.mean"), n.mean.shallow_clone()));
            v.push((format!("{prefix}.var"), n.var.shallow_clone()));
            v.push((format!("{prefix}.count"), Tensor::from_slice(&[n.count])));
        };
        for (g, n) in &self.normalizers {
            push(format!("normalizer.{g}"), n);
        }
        if let Some(n) = &self.ref_normalizer {
            push(REF_NORMALIZER.to_string(), n);
        }
        v
    }

    fn set_action_std(&mut self, std: f64) -> Result<()> {
        super::actor_critic::fill_action_std(&self.std_param, self.config.noise_std_type, std)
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
        let stats = |prefix: &str, n: &EmpiricalNormalization| -> Result<(Tensor, Tensor, i64)> {
            let mean = take(&format!("{prefix}.mean"), &n.mean)?;
            let var = take(&format!("{prefix}.var"), &n.var)?;
            let count = take(&format!("{prefix}.count"), &Tensor::from_slice(&[0i64]))?;
            Ok((mean, var, count.int64_value(&[0])))
        };
        // Validate everything before touching the model so a bad file leaves it unchanged.
        let mut params = Vec::new();
        for (name, p) in self.ps.all() {
            params.push((take(name, p)?, p.shallow_clone()));
        }
        let mut norms = Vec::new();
        for (g, n) in &self.normalizers {
            norms.push((g.clone(), stats(&format!("normalizer.{g}"), n)?));
        }
        let ref_norm = match &self.ref_normalizer {
            Some(n) => Some(stats(REF_NORMALIZER, n)?),
            None => None,
        };
        tch::no_grad(|| {
            for (src, mut dst) in params {
                dst.copy_(&src);
            }
        });
        let set = |n: &mut EmpiricalNormalization, (mean, var, count): (Tensor, Tensor, i64)| {
            n.std = var.sqrt();
            n.mean = mean;
            n.var = var;
            n.count = count;
        };
        for (g, s) in norms {
            if let Some(n) = self.normalizers.get_mut(&g) {
                set(n, s);
            }
        }
        if let (Some(n), Some(s)) = (self.ref_normalizer.as_mut(), ref_norm) {
            set(n, s);
        }
        Ok(())
    }
}
