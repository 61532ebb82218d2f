//! Behavior cloning towards an expert action that the environment puts in an observation group
//! (the `reference_action` term: the action whose PD target is the reference pose).
//!
//! Why: in DAgger-MMPPO stage 1 the base is welded, so the reference replayed through the PD
//! drives is already an expert (measured on H1-2: per-joint joint-position index 0.97, against
//! 0.45 for the default pose). PPO alone must find that mapping from a 27-dimensional action
//! through a return whose noise dwarfs one joint's effect; with the 64 envs of this machine it
//! did not move in 150 iterations. The cloning term hands PPO the mapping, PPO then corrects what
//! copying the reference cannot (the PD lag, gravity sag). Its weight anneals linearly from
//! `weight` to `final_weight` over `anneal_iterations` updates.

use gbc_core::vec_env::Observations;
use tch::{Kind, Tensor};

use crate::algorithms::AuxiliaryLoss;
use crate::logging::RunningMean;
use crate::modules::ActorCritic;
use crate::modules::distribution::Gaussian;
use crate::{Result, RlError};

/// `[stage.NAME.reference_bc]` / the cloning term's settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceBcConfig {
    /// Observation group holding the expert action `[N, A]`. Default `expert`.
    pub group: String,
    /// Weight of the mean squared action error at the first update (0 turns the term off).
    /// Default 0.
    pub weight: f64,
    /// Weight after `anneal_iterations` updates. Default 0.
    pub final_weight: f64,
    /// Updates over which the weight moves linearly to `final_weight` (0: `weight` throughout).
    /// Default 0.
    pub anneal_iterations: usize,
}

impl Default for ReferenceBcConfig {
    fn default() -> Self {
        Self {
            group: "expert".into(),
            weight: 0.0,
            final_weight: 0.0,
            anneal_iterations: 0,
        }
    }
}

impl ReferenceBcConfig {
    pub fn enabled(&self) -> bool {
        self.weight > 0.0 || self.final_weight > 0.0
    }

    pub fn validate(&self) -> Result<()> {
        for (k, v) in [("weight", self.weight), ("final_weight", self.final_weight)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(RlError::config(
                    &format!("reference_bc.{k}"),
                    format!("{v} must be a finite number >= 0"),
                ));
            }
        }
        if self.group.is_empty() {
            return Err(RlError::config(
                "reference_bc.group",
                "name an observation group",
            ));
        }
        Ok(())
    }

    /// The weight at update `k` (0-based).
    pub fn weight_at(&self, k: usize) -> f64 {
        if self.anneal_iterations == 0 {
            return self.weight;
        }
        crate::optim::linear_anneal(self.weight, self.final_weight, k, self.anneal_iterations)
    }
}

/// The cloning loss as a PPO auxiliary term.
pub struct ReferenceBc {
    pub config: ReferenceBcConfig,
    /// Updates finished (drives the annealing; checkpointed as `aux.reference_bc.updates`).
    pub updates: usize,
    mse: RunningMean,
    weight: RunningMean,
}

impl ReferenceBc {
    pub fn new(config: ReferenceBcConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            updates: 0,
            mse: RunningMean::default(),
            weight: RunningMean::default(),
        })
    }
}

/// Mean over the rows where `valid` of the squared error summed over actions / A.
pub fn masked_action_mse(mean: &Tensor, target: &Tensor, valid: Option<&Tensor>) -> Tensor {
    let per_row = (mean - target).square().mean_dim(-1, false, Kind::Float);
    match valid {
        Some(v) => {
            let w = v.to_kind(Kind::Float);
            (per_row * &w).sum(Kind::Float) / w.sum(Kind::Float).clamp_min(1.0)
        }
        None => per_row.mean(Kind::Float),
    }
}

impl AuxiliaryLoss for ReferenceBc {
    fn name(&self) -> &str {
        "reference_bc"
    }

    fn loss(
        &mut self,
        _policy: &dyn ActorCritic,
        obs: &Observations,
        actor: &Gaussian,
    ) -> Result<Option<Tensor>> {
        let w = self.config.weight_at(self.updates);
        let target = obs.require(&self.config.group)?;
        if target.size() != actor.mean.size() {
            return Err(RlError::config(
                "reference_bc.group",
                format!(
                    "group `{}` is {:?}, the actions are {:?}",
                    self.config.group,
                    target.size(),
                    actor.mean.size()
                ),
            ));
        }
        let valid = obs.reference.as_ref().map(|r| &r.mask);
        let l = masked_action_mse(&actor.mean, target, valid);
        self.mse.add(l.double_value(&[]));
        self.weight.add(w);
        if w == 0.0 {
            return Ok(None);
        }
        Ok(Some(l * w))
    }

    fn state_dict(&self) -> Vec<(String, Tensor)> {
        vec![("updates".into(), Tensor::from_slice(&[self.updates as i64]))]
    }

    fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Tensor>,
    ) -> Result<()> {
        let t = state
            .get("updates")
            .ok_or_else(|| RlError::config("reference_bc.updates", "missing"))?;
        let u = t.int64_value(&[0]);
        if u < 0 {
            return Err(RlError::config(
                "reference_bc.updates",
                format!("negative ({u})"),
            ));
        }
        self.updates = u as usize;
        Ok(())
    }

    fn end_update(&mut self) -> Vec<(String, f64)> {
        let out = vec![
            ("reference_bc_mse".to_string(), self.mse.take_or(0.0)),
            ("reference_bc_weight".to_string(), self.weight.take_or(0.0)),
        ];
        self.updates += 1;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn weight_anneals_linearly_then_holds() {
        let c = ReferenceBcConfig {
            weight: 1.0,
            final_weight: 0.2,
            anneal_iterations: 4,
            ..Default::default()
        };
        let w: Vec<f64> = (0..6).map(|k| c.weight_at(k)).collect();
        for (a, b) in w.iter().zip([1.0, 0.8, 0.6, 0.4, 0.2, 0.2]) {
            assert!((a - b).abs() < 1e-12, "{w:?}");
        }
        assert!(!ReferenceBcConfig::default().enabled());
        let bad = ReferenceBcConfig {
            weight: f64::NAN,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("weight"));
    }

    #[test]
    fn masked_mse_ignores_rows_without_reference() {
        let opts = (Kind::Float, Device::Cpu);
        let mean = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 1.0]).view([2, 2]);
        let target = Tensor::from_slice(&[1.0f32, 3.0, 100.0, -100.0]).view([2, 2]);
        let valid = Tensor::from_slice(&[true, false]);
        let l = masked_action_mse(&mean, &target, Some(&valid)).double_value(&[]);
        assert!((l - 5.0).abs() < 1e-6, "{l}");
        let none = Tensor::zeros([2], opts).to_kind(Kind::Bool);
        assert_eq!(
            masked_action_mse(&mean, &target, Some(&none)).double_value(&[]),
            0.0
        );
    }

    #[test]
    fn gradient_pulls_the_mean_to_the_expert() {
        let mean = Tensor::from_slice(&[0.0f32, 0.0])
            .view([1, 2])
            .set_requires_grad(true);
        let target = Tensor::from_slice(&[1.0f32, -1.0]).view([1, 2]);
        masked_action_mse(&mean, &target, None).backward();
        let g: Vec<f32> = Vec::try_from(mean.grad().view([-1])).unwrap();
        // d/dm mean((m - t)^2) = 2 (m - t) / A.
        assert_eq!(g, vec![-1.0, 1.0]);
    }
}
