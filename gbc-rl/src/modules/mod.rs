//! Networks of the trainer: observation normalization, the Gaussian policy distribution, the
//! [`ActorCritic`] trait, the MLP actor-critic, the MMTransformer actor-critic (its token
//! embeddings and transformer layers), the DAgger-MMPPO stage-2 terms and the policy factory.

pub mod actor_critic;
pub mod dagger;
pub mod distribution;
pub mod embedding;
pub mod factory;
pub mod mm_transformer;
pub mod normalizer;
pub mod transformer;

pub use actor_critic::{
    ActOutput, Activation, ActorCritic, MlpActorCritic, MlpActorCriticConfig, NoiseStdType,
};
pub use distribution::Gaussian;
pub use embedding::{EmbeddingKind, TokenizerConfig};
pub use factory::{PolicyConfig, build_policy};
pub use mm_transformer::{CriticKind, MmTransformerActorCritic, MmTransformerConfig};
pub use normalizer::EmpiricalNormalization;
pub use transformer::LoraTarget;
