//! The symmetry (mirror) loss: a humanoid's policy should act mirrored when it observes
//! mirrored, `pi(M_o o) = M_a pi(o)` for the environment's left-right maps `M_o`, `M_a`
//! ([`SymmetrySpec`]). Per mini-batch the actor's loss gains
//! `coef * mean_{b,i} (mu(M_o o_b) - M_a mu(o_b))_i^2` with the second term held fixed, so the
//! policy learns on the mirrored batch towards the mirror of its own action (rsl_rl's mirror
//! loss, an `MSELoss`: the mean over batch and action dimensions, so its coefficients carry
//! over).

use gbc_core::vec_env::{Observations, SymmetrySpec};
use tch::{Kind, Tensor};

use super::AuxiliaryLoss;
use crate::Result;
use crate::logging::RunningMean;
use crate::modules::ActorCritic;
use crate::modules::distribution::Gaussian;

pub struct SymmetryLoss {
    spec: SymmetrySpec,
    coef: f64,
    loss: RunningMean,
}

impl SymmetryLoss {
    pub fn new(spec: SymmetrySpec, coef: f64) -> Self {
        Self {
            spec,
            coef,
            loss: RunningMean::default(),
        }
    }

    /// `mean_{b,i} (mu(M_o o_b) - M_a mu(o_b))_i^2` (with a graph through the first term).
    pub fn asymmetry(
        &self,
        policy: &dyn ActorCritic,
        obs: &Observations,
        mean: &Tensor,
    ) -> Result<Tensor> {
        let mirrored = self.spec.mirror_observations(obs)?;
        let pred = policy.distribution(&mirrored)?.mean;
        let target = self.spec.actions.apply(&mean.detach());
        Ok((pred - target).square().mean(Kind::Float))
    }
}

impl AuxiliaryLoss for SymmetryLoss {
    fn name(&self) -> &str {
        "symmetry"
    }

    fn loss(
        &mut self,
        policy: &dyn ActorCritic,
        obs: &Observations,
        actor: &Gaussian,
    ) -> Result<Option<Tensor>> {
        let l = self.asymmetry(policy, obs, &actor.mean)?;
        self.loss.add(l.double_value(&[]));
        Ok(Some(l * self.coef))
    }

    fn end_update(&mut self) -> Vec<(String, f64)> {
        vec![("mirror_loss".to_string(), self.loss.take_or(0.0))]
    }
}
