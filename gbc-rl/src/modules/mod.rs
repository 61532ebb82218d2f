//! Networks of the trainer: observation normalization, the Gaussian policy distribution, the
//! [`ActorCritic`] trait and the MLP actor-critic.

pub mod actor_critic;
pub mod distribution;
pub mod normalizer;

pub use actor_critic::{
    ActOutput, Activation, ActorCritic, MlpActorCritic, MlpActorCriticConfig, NoiseStdType,
};
pub use distribution::Gaussian;
pub use normalizer::EmpiricalNormalization;
