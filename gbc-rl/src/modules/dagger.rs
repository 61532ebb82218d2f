//! The loss terms of DAgger-MMPPO stage 2 (paper Algorithm 2, eqs. 6 and 7) and the LoRA
//! teacher they use.
//!
//! - The actor's PPO loss gains `w_im * L_im`, `L_im = mean_b(-log pi_theta(a_teacher | o_b))`:
//!   the negative log-likelihood of the teacher's action under the actor's Gaussian (eq. 6).
//! - The teacher is the frozen stage-1 prior `pi_D` with LoRA adapters; only the adapters learn,
//!   from `(1 - rho) * mean_b ||a_teacher - a_actor||^2` with the actor's action held fixed
//!   (eq. 7), gradient-norm clipped. `rho` rises from `rho_start` to `rho_end` over
//!   `rho_anneal_iterations` (linear), so the teacher follows the actor less and less.

use gbc_core::vec_env::Observations;
use tch::{Kind, Tensor};

use super::actor_critic::ActorCritic;
use super::distribution::Gaussian;
use super::mm_transformer::MmTransformerActorCritic;
use super::transformer::LoraTarget;
use crate::optim::{Adam, OptimizerKind, clip_grad_norm};
use crate::{Result, RlError};

/// Stage-2 settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerConfig {
    /// `w_im`, weight of the imitation term in the actor's loss. Default 1.0.
    pub imitation_weight: f64,
    /// LoRA rank of the teacher's adapters. Default 8.
    pub lora_rank: i64,
    /// LoRA `alpha` (adapter scale `alpha / rank`). Default 16.
    pub lora_alpha: f64,
    /// Adapted linears of every encoder layer. Default: the attention output projections.
    pub lora_targets: Vec<LoraTarget>,
    /// Learning rate of the teacher's adapters. Default 1e-4.
    pub teacher_learning_rate: f64,
    /// Gradient-norm clip of the adapters. Default 1.0.
    pub teacher_max_grad_norm: f64,
    /// `rho` at the first stage-2 iteration. Default 0.0.
    pub rho_start: f64,
    /// `rho` after the annealing. Default 1.0 (the teacher ends frozen).
    pub rho_end: f64,
    /// Iterations of the linear annealing. Default 1000.
    pub rho_anneal_iterations: usize,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self {
            imitation_weight: 1.0,
            lora_rank: 8,
            lora_alpha: 16.0,
            lora_targets: vec![LoraTarget::AttnOut],
            teacher_learning_rate: 1e-4,
            teacher_max_grad_norm: 1.0,
            rho_start: 0.0,
            rho_end: 1.0,
            rho_anneal_iterations: 1000,
        }
    }
}

impl DaggerConfig {
    /// `rho` at stage-2 iteration `iteration` (0-based).
    pub fn rho(&self, iteration: usize) -> f64 {
        let n = self.rho_anneal_iterations.max(1) as f64;
        let f = (iteration as f64 / n).min(1.0);
        self.rho_start + f * (self.rho_end - self.rho_start)
    }
}

/// Eq. 6: mean negative log-likelihood of `teacher_actions` (`[B, A]`) under `actor`.
pub fn imitation_loss(actor: &Gaussian, teacher_actions: &Tensor) -> Tensor {
    actor
        .log_prob(&teacher_actions.detach())
        .mean(Kind::Float)
        .neg()
}

/// Eq. 7: `(1 - rho) * mean_b ||a_teacher - a_actor||^2`, the actor's actions held fixed.
pub fn teacher_alignment_loss(
    teacher_actions: &Tensor,
    actor_actions: &Tensor,
    rho: f64,
) -> Tensor {
    (teacher_actions - actor_actions.detach())
        .square()
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float)
        * (1.0 - rho)
}

/// The frozen prior with trainable LoRA adapters, and their optimizer.
pub struct LoraTeacher {
    pub net: MmTransformerActorCritic,
    pub config: DaggerConfig,
    optimizer: Adam,
    adapters: Vec<(String, Tensor)>,
}

impl LoraTeacher {
    /// Freezes `prior` (the stage-1 policy, already loaded) and adds the adapters.
    pub fn new(mut prior: MmTransformerActorCritic, config: DaggerConfig) -> Result<Self> {
        let pos = |field: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(RlError::config(field, format!("must be positive, got {v}")))
            }
        };
        pos("dagger.teacher_learning_rate", config.teacher_learning_rate)?;
        pos("dagger.teacher_max_grad_norm", config.teacher_max_grad_norm)?;
        for (f, v) in [
            ("dagger.rho_start", config.rho_start),
            ("dagger.rho_end", config.rho_end),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(RlError::config(f, format!("must be in [0, 1], got {v}")));
            }
        }
        prior.set_training(false);
        prior.add_lora(config.lora_rank, config.lora_alpha, &config.lora_targets)?;
        let adapters = prior.actor_parameters();
        let optimizer = Adam::new(
            adapters
                .iter()
                .map(|(n, t)| (n.clone(), t.shallow_clone()))
                .collect(),
            OptimizerKind::Adam,
        );
        Ok(Self {
            net: prior,
            config,
            optimizer,
            adapters,
        })
    }

    /// The teacher's (deterministic) actions, without a graph.
    pub fn actions(&self, obs: &Observations) -> Result<Tensor> {
        tch::no_grad(|| self.net.act_inference(obs))
    }

    /// One adapter step on eq. 7 against the actor's actions; returns the loss before the step.
    pub fn update(&mut self, obs: &Observations, actor_actions: &Tensor, rho: f64) -> Result<f64> {
        let a = self.net.act_inference(obs)?;
        let loss = teacher_alignment_loss(&a, actor_actions, rho);
        let value = loss.double_value(&[]);
        if !value.is_finite() {
            return Err(RlError::NonFinite {
                iteration: 0,
                what: format!("teacher alignment loss {value}"),
            });
        }
        if rho < 1.0 {
            self.optimizer.zero_grad();
            loss.backward();
            clip_grad_norm(&self.adapters, self.config.teacher_max_grad_norm);
            self.optimizer.step(self.config.teacher_learning_rate);
        }
        Ok(value)
    }
}
