//! Learning algorithms.

pub mod ppo;

pub use ppo::{AuxiliaryLoss, Ppo, PpoConfig, Schedule, UpdateStats};
