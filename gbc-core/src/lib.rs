//! Shared foundation of GBC: what the retargeting pipeline, the simulator and the trainer all
//! stand on.
//!
//! - [`config`]: typed TOML configs that reject unknown keys (with a "did you mean"), Hydra-style
//!   `key.path=value` overrides, `task=NAME` lookup.
//! - [`robot`]: the [`robot::RobotModel`] read from a URDF, and the `robot.toml` description.
//! - [`kinematics`]: forward kinematics, batched f32 on the CPU and differentiable in tch.
//! - [`components`], [`physics`], [`vec_env`]: the batched per-environment state, the physics
//!   backend trait and the `VecEnv` trait the trainer consumes.
//! - [`snapshot`]: episode state as named arrays, for checkpoints that resume mid-episode.

pub mod components;
pub mod config;
pub mod error;
pub mod io;
pub mod kinematics;
pub mod logging;
pub mod math;
pub mod physics;
pub mod reference;
pub mod robot;
pub mod runtime;
pub mod snapshot;
pub mod vec_env;

pub use error::{CoreError, Result};
