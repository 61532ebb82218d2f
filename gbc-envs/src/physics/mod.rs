//! The rapier3d physics backend: one reduced-coordinate multibody per world, N worlds stepped
//! in parallel behind [`gbc_core::physics::PhysicsBackend`].
//!
//! - [`rapier_world`]: a world built from a [`gbc_core::robot::RobotModel`] (bodies, inertias,
//!   colliders, joints, ground);
//! - [`pd`]: the joint PD actuator (implicit damping, explicit stiffness, effort clipping);
//! - `world`: stepping, exact reset, divergence detection and state read-out of one world;
//! - `rows`: one world's rows of the batched arrays (step inputs, reset state, parameters),
//!   shared with the MuJoCo backend;
//! - [`batch`]: [`RapierBackend`], the batch of worlds.

pub mod batch;
pub mod fidelity;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod pd;
pub mod rapier_world;
mod rows;
mod world;

pub use batch::RapierBackend;

use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions};
use gbc_core::robot::RobotModel;

use crate::env::BackendKind;

/// The drives of the standing setting (the standing tests, `bench-sim`, `sim2sim-divergence`):
/// the robot.toml drives, with the load-bearing joints (names containing hip, knee, ankle,
/// torso or waist) at kp = 1000, kd = 20 and an armature of at least 0.01. PD alone cannot
/// hold a humanoid with training ankle gains (20-40 N m/rad): leaning by `d` about the ankles
/// needs `m g h d` of torque, so the two ankles together need `2 kp > m g h` (~620 N m/rad
/// for H1-2), or the robot topples like an inverted pendulum in any correct simulator.
pub fn standing_drives(
    resolved: &gbc_core::robot::description::ResolvedDescription,
    model: &RobotModel,
) -> Vec<DofDrive> {
    const LOAD_BEARING: [&str; 5] = ["hip", "knee", "ankle", "torso", "waist"];
    let mut drives = DofDrive::from_description(resolved);
    for (d, name) in drives.iter_mut().zip(model.dof_names()) {
        if LOAD_BEARING.iter().any(|w| name.contains(w)) {
            d.stiffness = 1000.0;
            d.damping = 20.0;
            d.armature = d.armature.max(0.01);
        }
    }
    drives
}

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
