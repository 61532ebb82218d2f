//! The IK network of GBC (Sec. III-A, eqs. 2-5): a light Transformer mapping the human body pose
//! to robot joint positions, trained through the differentiable robot FK.
//!
//! - [`network`]: the Transformer encoder and its config.
//! - [`inference`]: its forward pass on the CPU without libtorch (what `predict` runs).
//! - [`losses`]: `L_dist`, `L_limit`, `L_disturb`, `L_sym` and the single-DoF joint loss.
//! - [`dataset`]: clip frames and random poses with their calibrated targets.
//! - [`optimize`]: per-frame optimisation IK, the floor of the network's error.
//! - [`refine`]: damped Gauss-Newton steps from the network's answer.
//! - [`train`]: AdamW training, end-effector evaluation and the safetensors checkpoint.
//! - [`curve`]: the learning curve training records, and its PNG.

pub mod curve;
pub mod dataset;
pub mod inference;
pub mod losses;
pub mod network;
pub mod optimize;
pub mod refine;
pub mod train;

pub use losses::{IkLosses, LossWeights, SingleDofForm};
pub use network::{IkNetwork, NetworkConfig};
pub use train::{ErrorStats, IkConfig, IkModel, TrainConfig, TrainReport};
