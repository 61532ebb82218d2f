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

use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions};
use gbc_core::robot::RobotModel;

use crate::env::BackendKind;

/// Why [`build_backend`] returned `None`.
pub const NO_MUJOCO: &str =
    "this build has no MuJoCo backend: build gbc-envs with `--features gbc-envs/mujoco`";

/// A backend of `kind` with `num_worlds` worlds; `None` when this build lacks `kind` (MuJoCo
/// without the `mujoco` feature; see [`NO_MUJOCO`]), so that the caller names its own field.
pub fn build_backend(
    kind: BackendKind,
    model: &RobotModel,
    drives: &[DofDrive],
    options: &PhysicsOptions,
    num_worlds: usize,
) -> gbc_core::Result<Option<Box<dyn PhysicsBackend>>> {
    Ok(match kind {
        BackendKind::Rapier => Some(Box::new(RapierBackend::build(
            model, drives, options, num_worlds,
        )?)),
        #[cfg(feature = "mujoco")]
        BackendKind::Mujoco => Some(Box::new(mujoco::MujocoBackend::build(
            model, drives, options, num_worlds,
        )?)),
        #[cfg(not(feature = "mujoco"))]
        BackendKind::Mujoco => None,
    })
}
