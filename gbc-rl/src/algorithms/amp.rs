//! Adversarial Motion Priors (Peng et al. 2021) for GBC: a discriminator `D(s, s')` on
//! motion-prior state transitions ([`gbc_core::vec_env::VecEnv::amp_states`]) learns to tell
//! the reference clips' transitions from the policy's, and its score becomes a style reward
//! added to the task reward.
//!
//! - Least-squares GAN (AMP's choice): `L_D = E_ref[(D - 1)^2] + E_pi[(D + 1)^2] + w_gp
//!   E_ref[||grad_x D||^2]`, style reward `max(0, 1 - (D - 1)^2 / 4)`;
//!   or binary cross-entropy: `L_D = -log sigma(D_ref) - log(1 - sigma(D_pi)) + w_gp ...`,
//!   style reward `-log(1 - sigma(D))` (clamped).
//! - The style reward is masked where the environment has no reference this step (the
//!   command-following envs of an imitation task) and for transitions across a reset.
//! - [`Amp::similarity_score`] evaluates a frozen discriminator on a batch of transitions: the
//!   mean style reward, 1 for transitions it takes for the reference (the paper's Table V
//!   "action similarity score").

use std::collections::BTreeMap;

use tch::{Device, Kind, Tensor};

use crate::modules::transformer::{Linear, ParamStore};
use crate::optim::{Adam, OptimizerKind, clip_grad_norm};
use crate::rng::TrainerRng;
use crate::{Result, RlError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AmpLoss {
    LeastSquares,
    Bce,
}

/// AMP settings (`algorithm.amp`). Off unless `reward_scale > 0`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AmpConfig {
    /// Weight of the style reward per control step (the task reward is `dt sum w_i r_i`, so
    /// `0.02` weighs it like a reward term of weight 1 at 50 Hz). 0 = AMP off. Default 0.
    pub reward_scale: f64,
    /// Hidden widths of the discriminator (ReLU). Default `[256, 128]`.
    pub hidden_dims: Vec<i64>,
    /// Default 1e-4.
    pub learning_rate: f64,
    /// Gradient-penalty weight on the reference samples. Default 5.0 (AMP).
    pub grad_penalty: f64,
    /// Default least squares.
    pub loss: AmpLoss,
    /// Discriminator steps per PPO update, each on an equal share of the rollout's
    /// transitions and as many reference transitions. Default 4.
    pub num_mini_batches: usize,
}

impl Default for AmpConfig {
    fn default() -> Self {
        Self {
            reward_scale: 0.0,
            hidden_dims: vec![256, 128],
            learning_rate: 1e-4,
            grad_penalty: 5.0,
            loss: AmpLoss::LeastSquares,
            num_mini_batches: 4,
        }
    }
}

impl AmpConfig {
    pub fn enabled(&self) -> bool {
        self.reward_scale > 0.0
    }

    pub fn validate(&self) -> Result<()> {
        let ok = |f: &str, good: bool, what: &str| {
            if good {
                Ok(())
            } else {
                Err(RlError::config(f, what.to_string()))
            }
        };
        ok(
            "amp.reward_scale",
            self.reward_scale >= 0.0 && self.reward_scale.is_finite(),
            "must be finite and >= 0",
        )?;
        ok(
            "amp.learning_rate",
            self.learning_rate > 0.0 && self.learning_rate.is_finite(),
            "must be positive",
        )?;
        ok(
            "amp.grad_penalty",
            self.grad_penalty >= 0.0 && self.grad_penalty.is_finite(),
            "must be finite and >= 0",
        )?;
        ok(
            "amp.num_mini_batches",
            self.num_mini_batches >= 1,
            "must be at least 1",
        )?;
        ok(
            "amp.hidden_dims",
            self.hidden_dims.iter().all(|&h| h > 0),
            "widths must be positive",
        )
    }
}

/// The discriminator, its optimizer and the policy transitions of the current rollout.
pub struct Amp {
    pub config: AmpConfig,
    ps: ParamStore,
    layers: Vec<Linear>,
    optimizer: Adam,
    state_dim: usize,
    /// Valid `[k, 2 dim]` policy transitions recorded since the last update.
    agent: Vec<Tensor>,
    rng: TrainerRng,
}

impl Amp {
    pub fn new(config: AmpConfig, state_dim: usize, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut ps = ParamStore::new(seed ^ 0x0a3b);
        let mut layers = Vec::new();
        let mut d = 2 * state_dim as i64;
        for (i, &h) in config.hidden_dims.iter().enumerate() {
            layers.push(Linear::new(&mut ps, &format!("amp.{i}"), d, h, true));
            d = h;
        }
        layers.push(Linear::new(&mut ps, "amp.out", d, 1, true));
        let optimizer = Adam::new(ps.trainable(""), OptimizerKind::Adam);
        Ok(Self {
            config,
            ps,
            layers,
            optimizer,
            state_dim,
            agent: Vec::new(),
            rng: TrainerRng::seed_from_u64(seed ^ 0x5eed),
        })
    }

    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// `[B]` raw discriminator output for `[B, 2 dim]` transitions.
    pub fn logits(&self, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h);
            if i < last {
                h = h.relu();
            }
        }
        h.squeeze_dim(-1)
    }

    fn style(&self, d: &Tensor) -> Tensor {
        match self.config.loss {
            AmpLoss::LeastSquares => ((d - 1.0).square() * -0.25 + 1.0).clamp_min(0.0),
            AmpLoss::Bce => (d.sigmoid().neg() + 1.0).clamp_min(1e-4).log().neg(),
        }
    }

    /// `[N]` style reward of the transitions `s -> s_next`, zero where `valid` is false; no
    /// graph. Records the valid transitions for the next [`Amp::update`].
    pub fn reward_and_record(&mut self, s: &Tensor, s_next: &Tensor, valid: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let x = Tensor::cat(&[s, s_next], 1);
            let r = self.style(&self.logits(&x)) * valid.to_kind(Kind::Float);
            let idx = valid.nonzero().squeeze_dim(1);
            if idx.numel() > 0 {
                self.agent.push(x.index_select(0, &idx));
            }
            r
        })
    }

    /// Mean style reward of a batch under the (frozen) discriminator: the similarity score.
    pub fn similarity_score(&self, transitions: &Tensor) -> f64 {
        tch::no_grad(|| {
            self.style(&self.logits(transitions))
                .mean(Kind::Float)
                .double_value(&[])
        })
    }

    /// Trains the discriminator on the recorded transitions against `reference(n)` samples and
    /// clears the record. Returns the figures to log (`loss`, `grad_penalty`, the mean outputs
    /// on reference and policy samples, and their accuracy).
    pub fn update(
        &mut self,
        reference: &mut dyn FnMut(usize) -> Option<Tensor>,
    ) -> Result<Vec<(String, f64)>> {
        if self.agent.is_empty() {
            return Ok(Vec::new());
        }
        let agent = Tensor::cat(&std::mem::take(&mut self.agent), 0);
        let total = agent.size()[0];
        let k = self.config.num_mini_batches as i64;
        let mb = (total / k).max(1);
        let perm = self.rng.permutation(total as usize);
        let mut sums = [0.0f64; 5];
        let mut steps = 0usize;
        for i in 0..k.min(total) {
            let idx = perm.narrow(0, i * mb, mb.min(total - i * mb));
            let pi = agent.index_select(0, &idx);
            let b = pi.size()[0] as usize;
            let re = reference(b).ok_or_else(|| {
                RlError::config(
                    "amp",
                    "the environment provides no reference transitions (AMP needs a dataset)",
                )
            })?;
            let re = re.to_device(Device::Cpu).detach().set_requires_grad(true);
            let d_ref = self.logits(&re);
            let d_pi = self.logits(&pi);
            let adv = match self.config.loss {
                AmpLoss::LeastSquares => {
                    (&d_ref - 1.0).square().mean(Kind::Float)
                        + (&d_pi + 1.0).square().mean(Kind::Float)
                }
                AmpLoss::Bce => {
                    d_ref.neg().softplus().mean(Kind::Float) + d_pi.softplus().mean(Kind::Float)
                }
            };
            let grad = Tensor::run_backward(&[d_ref.sum(Kind::Float)], &[&re], true, true);
            let gp = grad[0]
                .square()
                .sum_dim_intlist(-1, false, Kind::Float)
                .mean(Kind::Float);
            let loss = &adv + &gp * self.config.grad_penalty;
            let lv = loss.double_value(&[]);
            if !lv.is_finite() {
                return Err(RlError::NonFinite {
                    iteration: 0,
                    what: format!("AMP discriminator loss {lv}"),
                });
            }
            self.optimizer.zero_grad();
            loss.backward();
            clip_grad_norm(&self.ps.trainable(""), 1.0);
            self.optimizer.step(self.config.learning_rate);
            let (dr, dp) = (
                d_ref.detach().mean(Kind::Float).double_value(&[]),
                d_pi.detach().mean(Kind::Float).double_value(&[]),
            );
            let acc = tch::no_grad(|| {
                (d_ref.gt(0.0).to_kind(Kind::Float).mean(Kind::Float)
                    + d_pi.lt(0.0).to_kind(Kind::Float).mean(Kind::Float))
                .double_value(&[])
                    / 2.0
            });
            for (s, v) in
                sums.iter_mut()
                    .zip([adv.double_value(&[]), gp.double_value(&[]), dr, dp, acc])
            {
                *s += v;
            }
            steps += 1;
        }
        let n = steps.max(1) as f64;
        Ok([
            "loss",
            "grad_penalty",
            "d_reference",
            "d_policy",
            "accuracy",
        ]
        .iter()
        .zip(sums)
        .map(|(k, v)| (k.to_string(), v / n))
        .collect())
    }

    /// The discriminator's tensors (for checkpoints and the similarity score).
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        self.ps
            .all()
            .iter()
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect()
    }

    /// What a checkpoint keeps: the discriminator (`param.<name>`) and its optimizer
    /// (`optimizer.<name>`).
    pub fn checkpoint_state(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self
            .state_dict()
            .into_iter()
            .map(|(n, t)| (format!("param.{n}"), t))
            .collect();
        v.extend(
            self.optimizer
                .state_dict()
                .into_iter()
                .map(|(n, t)| (format!("optimizer.{n}"), t)),
        );
        let rng: Vec<i64> = self.rng.state().iter().map(|&w| w as i64).collect();
        v.push(("rng_state".into(), Tensor::from_slice(&rng)));
        v
    }

    /// Restores [`Amp::checkpoint_state`]; checks every shape before changing anything.
    pub fn load_checkpoint_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        let mut params = Vec::new();
        for (n, p) in self.ps.all() {
            let key = format!("param.{n}");
            let t = state
                .get(&key)
                .ok_or_else(|| RlError::config(&format!("amp.{key}"), "missing"))?;
            if t.size() != p.size() {
                return Err(RlError::config(
                    &format!("amp.{key}"),
                    format!("shape {:?}, the discriminator has {:?}", t.size(), p.size()),
                ));
            }
            params.push((t.to_kind(p.kind()), p.shallow_clone()));
        }
        let opt: BTreeMap<String, Tensor> = state
            .iter()
            .filter_map(|(k, t)| {
                k.strip_prefix("optimizer.")
                    .map(|n| (n.to_string(), t.shallow_clone()))
            })
            .collect();
        // The mini-batch stream (absent in checkpoints written before it was kept).
        let rng = match state.get("rng_state") {
            None => None,
            Some(t) => {
                let w = Vec::<i64>::try_from(t.to_kind(tch::Kind::Int64).view([-1]))?;
                let s: [u64; 4] = std::array::from_fn(|i| w.get(i).copied().unwrap_or(0) as u64);
                let r = (w.len() == 4).then(|| TrainerRng::from_state(s)).flatten();
                Some(r.ok_or_else(|| {
                    RlError::config("amp.rng_state", "4 words, not all zero, expected")
                })?)
            }
        };
        self.optimizer.load_state_dict(&opt)?;
        tch::no_grad(|| {
            for (src, mut dst) in params {
                dst.copy_(&src);
            }
        });
        if let Some(r) = rng {
            self.rng = r;
        }
        Ok(())
    }
}
