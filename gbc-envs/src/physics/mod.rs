//! The rapier3d physics backend: one reduced-coordinate multibody per world, N worlds stepped
//! in parallel behind [`gbc_core::physics::PhysicsBackend`].
//!
//! - [`rapier_world`]: a world built from a [`gbc_core::robot::RobotModel`] (bodies, inertias,
//!   colliders, joints, ground);
//! - [`pd`]: the joint PD actuator (implicit damping, explicit stiffness, effort clipping);
//! - `world`: stepping, exact reset, divergence detection and state read-out of one world;
//! - [`batch`]: [`RapierBackend`], the batch of worlds.

pub mod batch;
pub mod fidelity;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod pd;
pub mod rapier_world;
mod world;

pub use batch::RapierBackend;
