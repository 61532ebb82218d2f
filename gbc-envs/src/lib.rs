//! Environments: the rapier3d (default) and MuJoCo physics backends and the manager-based RL
//! environment that schedules the managers over them.
//!
//! - [`physics`]: the rapier3d backend ([`physics::RapierBackend`]) behind
//!   [`gbc_core::physics::PhysicsBackend`], reading and writing [`gbc_core::components`].

pub mod env;
pub mod physics;
