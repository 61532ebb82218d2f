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
use super::transformer::LoraTarget;
use crate::algorithms::AuxiliaryLoss;
use crate::logging::RunningMean;
use crate::optim::{Adam, OptimizerKind, clip_grad_norm, linear_anneal};
use crate::{Result, RlError};

/// Stage-2 settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerConfig {
    /// `w_im`, weight of the imitation term in the actor's loss. Default 1.0.
    pub imitation_weight: f64,
    /// `w_im` after `imitation_anneal_iterations` (linear from `imitation_weight`); unset:
    /// constant. Letting go of the fixed-base teacher late in stage 2 leaves the balance to RL.
    pub imitation_final_weight: Option<f64>,
    /// Length of that anneal. Default 0 (constant).
    pub imitation_anneal_iterations: usize,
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
    /// Weight of an L2 penalty on the adapters' weight change `||scale * B A||^2` in the
    /// teacher's loss: it keeps the teacher near the prior (our stand-in for the paper's
    /// gradient penalty, which it does not specify further). Default 1e-3.
    pub adapter_penalty: f64,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self {
            imitation_weight: 1.0,
            imitation_final_weight: None,
            imitation_anneal_iterations: 0,
            lora_rank: 8,
            lora_alpha: 16.0,
            lora_targets: vec![LoraTarget::AttnOut],
            teacher_learning_rate: 1e-4,
            teacher_max_grad_norm: 1.0,
            rho_start: 0.0,
            rho_end: 1.0,
            rho_anneal_iterations: 1000,
            adapter_penalty: 1e-3,
        }
    }
}

impl DaggerConfig {
    /// `w_im` at stage-2 iteration `iteration` (0-based).
    pub fn imitation_weight_at(&self, iteration: usize) -> f64 {
        match self.imitation_final_weight {
            Some(end) if self.imitation_anneal_iterations > 0 => linear_anneal(
                self.imitation_weight,
                end,
                iteration,
                self.imitation_anneal_iterations,
            ),
            Some(end) => end,
            None => self.imitation_weight,
        }
    }

    /// `rho` at stage-2 iteration `iteration` (0-based).
    pub fn rho(&self, iteration: usize) -> f64 {
        linear_anneal(
            self.rho_start,
            self.rho_end,
            iteration,
            self.rho_anneal_iterations.max(1),
        )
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

/// The frozen prior with trainable LoRA adapters, and their optimizer. Any policy class with
/// [`ActorCritic::add_lora`] works (MMTransformer: the configured encoder linears; MLP: every
/// actor linear).
pub struct LoraTeacher {
    pub net: Box<dyn ActorCritic>,
    pub config: DaggerConfig,
    optimizer: Adam,
    adapters: Vec<(String, Tensor)>,
}

impl LoraTeacher {
    /// Freezes `prior` (the stage-1 policy, already loaded) and adds the adapters (`seed` draws
    /// their `A` matrices where the class takes one).
    pub fn new(mut prior: Box<dyn ActorCritic>, config: DaggerConfig, seed: u64) -> Result<Self> {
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
        if !(config.adapter_penalty >= 0.0 && config.adapter_penalty.is_finite()) {
            return Err(RlError::config(
                "dagger.adapter_penalty",
                format!("must be finite and >= 0, got {}", config.adapter_penalty),
            ));
        }
        for (field, w) in [
            ("dagger.imitation_weight", Some(config.imitation_weight)),
            (
                "dagger.imitation_final_weight",
                config.imitation_final_weight,
            ),
        ] {
            if let Some(w) = w
                && !(w >= 0.0 && w.is_finite())
            {
                return Err(RlError::config(
                    field,
                    format!("must be finite and >= 0, got {w}"),
                ));
            }
        }
        prior.set_training(false);
        prior.add_lora(
            config.lora_rank,
            config.lora_alpha,
            &config.lora_targets,
            seed,
        )?;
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

    /// Eq. 7 plus the adapter penalty for the teacher's actions `a`.
    fn alignment_loss(&self, a: &Tensor, actor_actions: &Tensor, rho: f64) -> Tensor {
        let mut loss = teacher_alignment_loss(a, actor_actions, rho);
        if self.config.adapter_penalty > 0.0 {
            loss += self.adapter_norm() * self.config.adapter_penalty;
        }
        loss
    }

    /// Eq. 7's loss and the teacher's actions, without a graph (nothing to step at `rho >= 1`).
    fn evaluate(
        &self,
        obs: &Observations,
        actor_actions: &Tensor,
        rho: f64,
    ) -> Result<(f64, Tensor)> {
        tch::no_grad(|| {
            let a = self.net.act_inference(obs)?;
            let l = self
                .alignment_loss(&a, actor_actions, rho)
                .double_value(&[]);
            Ok((finite_alignment(l)?, a))
        })
    }

    /// One adapter step on eq. 7 against the actor's actions; returns the loss before the step.
    /// At `rho >= 1` there is no step, and the loss is evaluated without a graph.
    pub fn update(&mut self, obs: &Observations, actor_actions: &Tensor, rho: f64) -> Result<f64> {
        if rho >= 1.0 {
            return self.evaluate(obs, actor_actions, rho).map(|(l, _)| l);
        }
        let a = self.net.act_inference(obs)?;
        let loss = self.alignment_loss(&a, actor_actions, rho);
        let value = finite_alignment(loss.double_value(&[]))?;
        self.optimizer.zero_grad();
        loss.backward();
        clip_grad_norm(&self.adapters, self.config.teacher_max_grad_norm);
        self.optimizer.step(self.config.teacher_learning_rate);
        Ok(value)
    }
}

fn finite_alignment(value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(RlError::NonFinite {
            iteration: 0,
            what: format!("teacher alignment loss {value}"),
        })
    }
}

impl LoraTeacher {
    /// The network (`net.<name>`), the adapters (`adapter.<name>`) and their optimizer
    /// (`optimizer.<name>`).
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        // The whole network too (`net.<name>`: the frozen prior with its adapters), so that a
        // stage-2 checkpoint resumes without the stage-1 one.
        let mut v: Vec<(String, Tensor)> = self
            .net
            .state_dict()
            .into_iter()
            .map(|(n, t)| (format!("net.{n}"), t))
            .collect();
        v.extend(
            self.adapters
                .iter()
                .map(|(n, t)| (format!("adapter.{n}"), t.shallow_clone())),
        );
        v.extend(
            self.optimizer
                .state_dict()
                .into_iter()
                .map(|(n, t)| (format!("optimizer.{n}"), t)),
        );
        v
    }

    /// Restores [`LoraTeacher::state_dict`]; the adapters' shapes are checked before anything
    /// changes (the network and the optimizer state load after).
    pub fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Tensor>,
    ) -> Result<()> {
        let mut src = Vec::new();
        for (n, p) in &self.adapters {
            let key = format!("adapter.{n}");
            let t = state
                .get(&key)
                .ok_or_else(|| RlError::config(&format!("dagger.{key}"), "missing"))?;
            if t.size() != p.size() {
                return Err(RlError::config(
                    &format!("dagger.{key}"),
                    format!("shape {:?}, the adapter has {:?}", t.size(), p.size()),
                ));
            }
            src.push(t.to_kind(p.kind()));
        }
        let opt: std::collections::BTreeMap<String, Tensor> = state
            .iter()
            .filter_map(|(k, t)| {
                k.strip_prefix("optimizer.")
                    .map(|n| (n.to_string(), t.shallow_clone()))
            })
            .collect();
        let net: std::collections::BTreeMap<String, Tensor> = state
            .iter()
            .filter_map(|(k, t)| {
                k.strip_prefix("net.")
                    .map(|n| (n.to_string(), t.shallow_clone()))
            })
            .collect();
        // Checkpoints written before the network was kept have adapters only.
        if !net.is_empty() {
            self.net.load_state_dict(&net)?;
        }
        self.optimizer.load_state_dict(&opt)?;
        tch::no_grad(|| {
            for (s, (_, p)) in src.iter().zip(&self.adapters) {
                let mut p = p.shallow_clone();
                p.copy_(s);
            }
        });
        Ok(())
    }

    /// `sum_layers ||B A||_F^2` over the adapters (pairs `*.a`/`*.b` or `*.lora_a`/`*.lora_b`
    /// in parameter order), the weight change they make up to the scale.
    fn adapter_norm(&self) -> Tensor {
        let mut total = Tensor::zeros([], (Kind::Float, tch::Device::Cpu));
        for pair in self.adapters.chunks_exact(2) {
            let (a, b) = (&pair[0].1, &pair[1].1);
            // Parameters are listed `a` then `b` ([r, in] and [out, r]).
            if a.dim() == 2 && b.dim() == 2 && b.size()[1] == a.size()[0] {
                total += b.matmul(a).square().sum(Kind::Float);
            }
        }
        total
    }
}

/// DAgger-MMPPO stage 2 as a PPO auxiliary loss: per mini-batch, the actor's loss gains
/// `w_im * L_im` against the teacher's actions (eq. 6), and after the actor's step the teacher's
/// adapters take one step on eq. 7 towards the actor's (new) mean. `rho` follows the schedule
/// over the stage's own iterations.
pub struct DaggerImitation {
    pub teacher: LoraTeacher,
    stage_iteration: usize,
    /// Over the `loss` calls (one per shard of each mini-batch).
    imitation: RunningMean,
    /// Over the `after_step` calls (one per optimizer step).
    alignment: RunningMean,
    teacher_rms: RunningMean,
}

impl DaggerImitation {
    pub fn new(teacher: LoraTeacher) -> Self {
        Self {
            teacher,
            stage_iteration: 0,
            imitation: RunningMean::default(),
            alignment: RunningMean::default(),
            teacher_rms: RunningMean::default(),
        }
    }

    pub fn rho(&self) -> f64 {
        self.teacher.config.rho(self.stage_iteration)
    }
}

impl AuxiliaryLoss for DaggerImitation {
    fn name(&self) -> &str {
        "dagger"
    }

    fn loss(
        &mut self,
        _policy: &dyn ActorCritic,
        obs: &Observations,
        actor: &Gaussian,
    ) -> Result<Option<Tensor>> {
        let w = self
            .teacher
            .config
            .imitation_weight_at(self.stage_iteration);
        if w == 0.0 {
            // Annealed away: the term would add exactly zero to the loss and its gradients.
            return Ok(None);
        }
        let target = self.teacher.actions(obs)?;
        // The std is held fixed in this term: actor and teacher start identical, and a
        // learnable std would collapse towards their (near-zero) distance, killing PPO's
        // exploration. The mean is pulled like eq. 6, each action weighted by 1 / sigma^2.
        let held = Gaussian {
            mean: actor.mean.shallow_clone(),
            std: actor.std.detach(),
        };
        let l = imitation_loss(&held, &target);
        self.imitation.add(l.double_value(&[]));
        Ok(Some(l * w))
    }

    fn after_step(&mut self, obs: &Observations, actor_mean: &Tensor) -> Result<()> {
        let rho = self.rho();
        let frozen = rho >= 1.0;
        if frozen
            && self
                .teacher
                .config
                .imitation_weight_at(self.stage_iteration)
                == 0.0
        {
            // A frozen teacher that no loss reads: nothing to step and nothing to report
            // (the teacher's forward passes of every mini-batch saved).
            return Ok(());
        }
        let rms = |a: Tensor| {
            (a - actor_mean)
                .square()
                .mean(Kind::Float)
                .sqrt()
                .double_value(&[])
        };
        if frozen {
            // No step: one forward pass gives both figures.
            let (l, a) = self.teacher.evaluate(obs, actor_mean, rho)?;
            self.alignment.add(l);
            self.teacher_rms.add(rms(a));
        } else {
            self.alignment
                .add(self.teacher.update(obs, actor_mean, rho)?);
            self.teacher_rms
                .add(tch::no_grad(|| self.teacher.actions(obs).map(rms))?);
        }
        Ok(())
    }

    fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut v = vec![(
            "stage_iteration".to_string(),
            Tensor::from_slice(&[self.stage_iteration as i64]),
        )];
        v.extend(
            self.teacher
                .state_dict()
                .into_iter()
                .map(|(n, t)| (format!("teacher.{n}"), t)),
        );
        v
    }

    fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Tensor>,
    ) -> Result<()> {
        let it = state
            .get("stage_iteration")
            .ok_or_else(|| RlError::config("dagger.stage_iteration", "missing"))?
            .int64_value(&[0]);
        if it < 0 {
            return Err(RlError::config(
                "dagger.stage_iteration",
                format!("negative ({it})"),
            ));
        }
        let teacher: std::collections::BTreeMap<String, Tensor> = state
            .iter()
            .filter_map(|(k, t)| {
                k.strip_prefix("teacher.")
                    .map(|n| (n.to_string(), t.shallow_clone()))
            })
            .collect();
        self.teacher.load_state_dict(&teacher)?;
        self.stage_iteration = it as usize;
        Ok(())
    }

    fn end_update(&mut self) -> Vec<(String, f64)> {
        // NaN once the term is annealed away and the teacher frozen: not computed.
        let out = vec![
            (
                "imitation_nll".to_string(),
                self.imitation.take_or(f64::NAN),
            ),
            (
                "teacher_alignment".to_string(),
                self.alignment.take_or(f64::NAN),
            ),
            (
                "teacher_actor_rms".to_string(),
                self.teacher_rms.take_or(f64::NAN),
            ),
            ("rho".to_string(), self.rho()),
            (
                "imitation_weight".to_string(),
                self.teacher
                    .config
                    .imitation_weight_at(self.stage_iteration),
            ),
        ];
        self.stage_iteration += 1;
        out
    }
}
