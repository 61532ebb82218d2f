//! Environments: the rapier3d (default) and MuJoCo physics backends and the manager-based RL
//! environment that schedules the managers over them.
//!
//! - [`physics`]: the rapier3d backend ([`physics::RapierBackend`]) behind
//!   [`gbc_core::physics::PhysicsBackend`], reading and writing [`gbc_core::components`].
//! - [`replay`]: kinematic replay of a reference clip and its foot-contact consistency.

pub mod env;
pub mod physics;
pub mod replay;
