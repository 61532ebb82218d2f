//! Learning algorithms.

pub mod ppo;

pub use ppo::{Ppo, PpoConfig, Schedule, UpdateStats};
