//! The `[env]` table of a task: how many worlds, which physics engine, and its settings.

use gbc_core::physics::{BaseMode, GroundOptions, PhysicsOptions, SelfCollision};
use gbc_core::robot::Robot;
use serde::{Deserialize, Serialize};

/// Which engine steps the worlds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// rapier3d, pure Rust (default).
    #[default]
    Rapier,
    /// MuJoCo 3.17 through mujoco-rs (needs the `mujoco` feature of gbc-envs).
    Mujoco,
}

/// The root of the articulation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaseKind {
    #[default]
    Floating,
    /// Root welded at the default standing pose (DAgger stage 1).
    Fixed,
}

fn d_num_envs() -> usize {
    64
}
fn d_dt() -> f64 {
    0.005
}
fn d_decimation() -> usize {
    4
}
fn d_one() -> usize {
    1
}
fn d_true() -> bool {
    true
}
fn d_friction() -> f64 {
    1.0
}
fn d_contact_threshold() -> f64 {
    1.0
}

/// `[env]`: the vectorized environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvCfg {
    #[serde(default = "d_num_envs")]
    pub num_envs: usize,
    #[serde(default)]
    pub backend: BackendKind,
    /// Physics step (s); the control step is `dt * decimation` (Isaac Lab's `sim.dt` and
    /// `decimation`; GBC uses 5 ms x 4 = 50 Hz).
    #[serde(default = "d_dt")]
    pub dt: f64,
    #[serde(default = "d_decimation")]
    pub decimation: usize,
    #[serde(default = "d_one")]
    pub substeps: usize,
    #[serde(default)]
    pub base: BaseKind,
    /// Ground plane on (off for DAgger stage 1).
    #[serde(default = "d_true")]
    pub ground: bool,
    #[serde(default = "d_friction")]
    pub ground_friction: f64,
    #[serde(default)]
    pub ground_restitution: f64,
    #[serde(default = "d_friction")]
    pub robot_friction: f64,
    /// Self-collision between non-adjacent links.
    #[serde(default)]
    pub self_collision: bool,
    /// Contact force (N) above which a foot counts as in contact.
    #[serde(default = "d_contact_threshold")]
    pub contact_threshold: f64,
    /// Physics threads (0 = rayon's default).
    #[serde(default)]
    pub threads: usize,
}

impl Default for EnvCfg {
    fn default() -> Self {
        EnvCfg {
            num_envs: d_num_envs(),
            backend: BackendKind::default(),
            dt: d_dt(),
            decimation: d_decimation(),
            substeps: 1,
            base: BaseKind::default(),
            ground: true,
            ground_friction: 1.0,
            ground_restitution: 0.0,
            robot_friction: 1.0,
            self_collision: false,
            contact_threshold: d_contact_threshold(),
            threads: 0,
        }
    }
}

impl EnvCfg {
    /// The backend options for `robot` (feet and torso from its description).
    pub fn physics_options(&self, robot: &Robot) -> PhysicsOptions {
        let h = robot.resolved.default_root_height;
        PhysicsOptions {
            dt: self.dt,
            decimation: self.decimation,
            substeps: self.substeps,
            base: match self.base {
                BaseKind::Floating => BaseMode::Floating,
                BaseKind::Fixed => BaseMode::Fixed {
                    pos: [0.0, 0.0, h],
                    quat: [1.0, 0.0, 0.0, 0.0],
                },
            },
            ground: self.ground.then_some(GroundOptions {
                friction: self.ground_friction,
                restitution: self.ground_restitution,
            }),
            robot_friction: self.robot_friction,
            self_collision: if self.self_collision {
                SelfCollision::NonAdjacent
            } else {
                SelfCollision::Off
            },
            feet: robot.resolved.feet.clone(),
            torso_link: robot.resolved.torso_link,
            contact_threshold: self.contact_threshold,
            ..PhysicsOptions::default()
        }
    }
}
