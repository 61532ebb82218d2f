//! Learning algorithms: PPO and the auxiliary losses added to its update.

pub mod ppo;
pub mod symmetry;

pub use ppo::{AuxiliaryLoss, Ppo, PpoConfig, Schedule, UpdateStats};
pub use symmetry::SymmetryLoss;
