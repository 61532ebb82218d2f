//! Masked-reference distillation: the policy with its reference stream masked is pulled towards
//! its own action with the reference, on the transitions that have one.
//!
//! Why: in the masked-reference mode the policy follows the velocity command alone, and the
//! imitation rewards score those envs 0. PPO on the few masked envs of this machine (26-128 of
//! 256) did not learn command following in 550 iterations (measured: the command error stayed at
//! standing still's). Every env with a reference carries the reference's velocity as its command
//! (`override_commands`), so the masked student sees the command of a gait the policy already
//! walks, and the action it should take is the policy's own with the reference: a teacher on
//! every referenced transition, no extra samples. The teacher side is detached, so only the
//! masked behaviour is moved towards the referenced one, not the other way round.

use gbc_core::vec_env::Observations;
use tch::{Kind, Tensor};

use crate::algorithms::AuxiliaryLoss;
use crate::algorithms::reference_bc::masked_action_mse;
use crate::logging::RunningMean;
use crate::modules::ActorCritic;
use crate::modules::distribution::Gaussian;
use crate::{Result, RlError};

/// `[stage.NAME.masked_distill]`: the distillation term's weight.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskedDistillConfig {
    /// Weight of the mean squared action error between the masked and the referenced policy
    /// (0, the default, turns the term off).
    pub weight: f64,
}

impl MaskedDistillConfig {
    pub fn enabled(&self) -> bool {
        self.weight > 0.0
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.weight >= 0.0 && self.weight.is_finite()) {
            return Err(RlError::config(
                "masked_distill.weight",
                format!("{} must be a finite number >= 0", self.weight),
            ));
        }
        Ok(())
    }
}

/// The distillation loss as a PPO auxiliary term.
pub struct MaskedDistill {
    pub config: MaskedDistillConfig,
    loss: RunningMean,
}

impl MaskedDistill {
    pub fn new(config: MaskedDistillConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            loss: RunningMean::default(),
        })
    }
}

/// `obs` with every env's reference masked out (the stream itself kept: a masked row may hold
/// anything, and the policies ignore it).
pub fn without_reference(obs: &Observations) -> Observations {
    let mut masked = obs.shallow_clone();
    if let Some(r) = &mut masked.reference {
        r.mask = r.mask.zeros_like();
    }
    masked
}

impl AuxiliaryLoss for MaskedDistill {
    fn name(&self) -> &str {
        "masked_distill"
    }

    fn loss(
        &mut self,
        policy: &dyn ActorCritic,
        obs: &Observations,
        actor: &Gaussian,
    ) -> Result<Option<Tensor>> {
        let Some(r) = &obs.reference else {
            return Err(RlError::config(
                "masked_distill.weight",
                "the environment has no reference stream to mask",
            ));
        };
        if r.mask
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[])
            == 0
        {
            return Ok(None);
        }
        let student = policy.distribution(&without_reference(obs))?;
        let l = masked_action_mse(&student.mean, &actor.mean.detach(), Some(&r.mask));
        self.loss.add(l.double_value(&[]));
        Ok(Some(l * self.config.weight))
    }

    fn end_update(&mut self) -> Vec<(String, f64)> {
        vec![("masked_distill_mse".to_string(), self.loss.take_or(0.0))]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
    use gbc_core::vec_env::{ObsGroupSpec, ObservationSpec, ReferenceObservation};
    use tch::Device;

    fn policy() -> MlpActorCritic {
        let group = |name: &str| ObsGroupSpec {
            name: name.into(),
            dim: 3,
        };
        let spec = ObservationSpec {
            groups: vec![group("policy"), group("critic")],
            reference_dim: Some(2),
        };
        let config = MlpActorCriticConfig {
            actor_hidden_dims: vec![16],
            critic_hidden_dims: vec![16],
            use_reference: true,
            ..Default::default()
        };
        MlpActorCritic::new(&spec, 2, config, 0).unwrap()
    }

    fn obs(mask: &[bool]) -> Observations {
        let n = mask.len() as i64;
        let x = Tensor::randn([n, 3], (Kind::Float, Device::Cpu));
        Observations::new(
            vec![("policy".into(), x.shallow_clone()), ("critic".into(), x)],
            Some(ReferenceObservation {
                obs: Tensor::randn([n, 2], (Kind::Float, Device::Cpu)),
                mask: Tensor::from_slice(mask),
            }),
        )
    }

    #[test]
    fn pulls_only_the_masked_policy_towards_the_referenced_one() {
        tch::manual_seed(0);
        let p = policy();
        let o = obs(&[true, true, false, true]);
        let actor = p.distribution(&o).unwrap();
        let mut term = MaskedDistill::new(MaskedDistillConfig { weight: 2.0 }).unwrap();
        let l = term.loss(&p, &o, &actor).unwrap().unwrap();
        // The same figure by hand: rows with a reference, masked mean vs referenced mean.
        let student = p.distribution(&without_reference(&o)).unwrap().mean;
        let rows = Tensor::from_slice(&[0i64, 1, 3]);
        let want = (student.index_select(0, &rows) - actor.mean.index_select(0, &rows))
            .square()
            .mean(Kind::Float)
            .double_value(&[])
            * 2.0;
        assert!((l.double_value(&[]) - want).abs() < 1e-6, "{l:?} vs {want}");
        assert!(
            want > 0.0,
            "the reference changes the action of a fresh policy"
        );
        // The gradient moves the actor (the student), and the teacher side is detached: the
        // loss's gradient equals the one of the student alone against a constant target.
        l.backward();
        let g: f64 = p
            .actor_parameters()
            .iter()
            .map(|(_, t)| t.grad())
            .filter(|g| g.defined())
            .map(|g| g.square().sum(Kind::Double).double_value(&[]))
            .sum();
        assert!(g > 0.0, "no gradient on the actor");
        let figures = term.end_update();
        assert_eq!(figures[0].0, "masked_distill_mse");
        assert!((figures[0].1 - want / 2.0).abs() < 1e-6);
    }

    #[test]
    fn nothing_to_distill_without_referenced_rows_and_bad_weights_are_refused() {
        let p = policy();
        let o = obs(&[false, false]);
        let actor = p.distribution(&o).unwrap();
        let mut term = MaskedDistill::new(MaskedDistillConfig { weight: 1.0 }).unwrap();
        assert!(term.loss(&p, &o, &actor).unwrap().is_none());
        for w in [-1.0, f64::NAN, f64::INFINITY] {
            let e = MaskedDistill::new(MaskedDistillConfig { weight: w })
                .err()
                .unwrap()
                .to_string();
            assert!(e.contains("masked_distill.weight"), "{e}");
        }
        assert!(!MaskedDistillConfig::default().enabled());
    }
}
