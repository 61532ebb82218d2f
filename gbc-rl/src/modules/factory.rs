//! Policy selection by name: a `[policy]` config table with `class = "mlp"` or
//! `class = "mm_transformer"` and that class's own (strict) fields, built into a boxed
//! [`ActorCritic`] the runner and PPO take like any other.

use gbc_core::vec_env::ObservationSpec;

use super::actor_critic::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
use super::mm_transformer::{MmTransformerActorCritic, MmTransformerConfig};
use crate::Result;

/// The policy network of a run, tagged by `class`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(tag = "class", rename_all = "snake_case")]
pub enum PolicyConfig {
    /// [`MlpActorCritic`].
    Mlp(MlpActorCriticConfig),
    /// [`MmTransformerActorCritic`] (boxed: its config is several times the MLP's).
    MmTransformer(Box<MmTransformerConfig>),
}

impl Default for PolicyConfig {
    /// The MLP baseline with its defaults.
    fn default() -> Self {
        PolicyConfig::Mlp(MlpActorCriticConfig::default())
    }
}

impl PolicyConfig {
    /// The `class` name as written in configs.
    pub fn class_name(&self) -> &'static str {
        match self {
            PolicyConfig::Mlp(_) => "mlp",
            PolicyConfig::MmTransformer(_) => "mm_transformer",
        }
    }
}

/// Builds the configured policy for an environment's observations and action count; `seed`
/// draws its initial parameters.
pub fn build_policy(
    config: &PolicyConfig,
    spec: &ObservationSpec,
    num_actions: usize,
    seed: u64,
) -> Result<Box<dyn ActorCritic>> {
    Ok(match config {
        PolicyConfig::Mlp(c) => Box::new(MlpActorCritic::new(spec, num_actions, c.clone(), seed)?),
        PolicyConfig::MmTransformer(c) => Box::new(MmTransformerActorCritic::new(
            spec,
            num_actions,
            (**c).clone(),
            seed,
        )?),
    })
}
