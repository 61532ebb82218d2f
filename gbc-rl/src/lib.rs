//! Trainer on libtorch: MLP and MMTransformer actor-critics, PPO with rsl_rl semantics,
//! DAgger-MMPPO, AMP, symmetry loss, the on-policy runner.
//!
//! Layout follows rsl_rl:
//! - [`envs`]: small batched test environments implementing [`gbc_core::vec_env::VecEnv`].
//! - [`modules`]: observation normalization, the Gaussian policy distribution, the
//!   [`modules::ActorCritic`] trait, its MLP and MMTransformer implementations, the
//!   DAgger-MMPPO stage-2 terms and the policy factory ([`modules::build_policy`]).
//! - [`storage`]: the `[T, N, ...]` rollout storage and GAE with time-out bootstrapping.
//! - [`algorithms`]: PPO (clipped surrogate, clipped value loss, adaptive KL learning rate).
//! - [`optim`]: Adam / AdamW with checkpointable state.
//! - [`runners`]: the on-policy runner (rollout, update, logging, checkpoints).
//! - [`logging`]: per-iteration CSV and TensorBoard event files.
//! - [`export`]: the deterministic actor traced to TorchScript for deployment.
//! - [`rng`]: the trainer's own seeded, serializable random stream.

pub mod algorithms;
pub mod checkpoint;
pub mod envs;
pub mod error;
pub mod export;
pub mod logging;
pub mod modules;
pub mod optim;
pub mod rng;
pub mod runners;
pub mod storage;

pub use error::{Result, RlError};
