//! The physics backend trait: state in and out through the component arrays.
//!
//! A backend simulates `num_worlds` independent copies of one robot (one world per env). Each
//! [`PhysicsBackend::step`] is one *control* step: it reads the joint targets and external
//! wrenches from [`Components`], runs `decimation` physics steps of `dt` with a joint PD
//! actuator, and writes root, joint, link and contact state back. Engine types (rapier,
//! MuJoCo) never appear here.

use crate::components::Components;
use crate::robot::RobotModel;
use crate::robot::description::ResolvedDescription;
use crate::{CoreError, Result};

/// Per-DoF actuator parameters: `tau = clip(kp (q* - q) + kd (qd* - qd) + tau_ff, +-effort)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DofDrive {
    pub stiffness: f64,
    pub damping: f64,
    /// Effort limit (N m or N); `inf` for none.
    pub effort_limit: f64,
    /// Reflected rotor inertia added to the joint-space mass matrix diagonal (kg m^2).
    pub armature: f64,
    /// Dry (Coulomb) joint friction (N m).
    pub friction: f64,
}

impl DofDrive {
    /// Drives from a resolved `robot.toml` (`[[pd_gains]]`, per DoF in `q` order).
    pub fn from_description(desc: &ResolvedDescription) -> Vec<DofDrive> {
        (0..desc.stiffness.len())
            .map(|i| DofDrive {
                stiffness: desc.stiffness[i],
                damping: desc.damping[i],
                effort_limit: desc.effort[i],
                armature: desc.armature[i],
                friction: desc.friction[i],
            })
            .collect()
    }

    /// The same gains on every DoF, with each joint's URDF effort limit.
    pub fn uniform(model: &RobotModel, stiffness: f64, damping: f64) -> Vec<DofDrive> {
        model
            .dofs
            .iter()
            .map(|&j| DofDrive {
                stiffness,
                damping,
                effort_limit: model.joints[j].limits.effort,
                armature: 0.0,
                friction: 0.0,
            })
            .collect()
    }
}

/// How the robot's root is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BaseMode {
    /// Free-floating root (6 unactuated DoFs).
    Floating,
    /// Root welded to the world at this pose (position, quaternion `[w, x, y, z]`).
    Fixed { pos: [f64; 3], quat: [f64; 4] },
}

/// Which robot collider pairs may touch each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SelfCollision {
    /// Robot colliders only touch the ground.
    Off,
    /// Any two links except a parent and its child.
    NonAdjacent,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundOptions {
    /// Coulomb friction coefficient (combined with the robot's by the engine's rule).
    pub friction: f64,
    pub restitution: f64,
}

impl Default for GroundOptions {
    fn default() -> Self {
        GroundOptions {
            friction: 1.0,
            restitution: 0.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct PhysicsOptions {
    /// Physics time step (s).
    pub dt: f64,
    /// Physics steps per control step.
    pub decimation: usize,
    /// Solver substeps inside one physics step.
    pub substeps: usize,
    pub base: BaseMode,
    /// Flat ground plane at z = 0; `None` for no ground.
    pub ground: Option<GroundOptions>,
    /// Friction and restitution of the robot's colliders.
    pub robot_friction: f64,
    pub robot_restitution: f64,
    pub self_collision: SelfCollision,
    /// Enforce the URDF joint position limits.
    pub joint_limits: bool,
    pub gravity: [f64; 3],
    /// Links whose contact state goes into `Components::contacts::foot_contact`.
    pub feet: Vec<usize>,
    /// Link that carries the randomized payload and CoM offset (`PhysicalParams`).
    pub torso_link: Option<usize>,
    /// Contact force above which a foot counts as in contact (N).
    pub contact_threshold: f64,
    /// A world whose link speed exceeds this (m/s or rad/s) is flagged invalid (exploded).
    pub max_speed: f64,
}

impl Default for PhysicsOptions {
    fn default() -> Self {
        PhysicsOptions {
            dt: 0.005,
            decimation: 4,
            substeps: 1,
            base: BaseMode::Floating,
            ground: Some(GroundOptions::default()),
            robot_friction: 1.0,
            robot_restitution: 0.0,
            self_collision: SelfCollision::Off,
            joint_limits: true,
            gravity: [0.0, 0.0, -9.81],
            feet: Vec::new(),
            torso_link: None,
            contact_threshold: 1.0,
            max_speed: 100.0,
        }
    }
}

impl PhysicsOptions {
    /// Control period: `dt * decimation`.
    pub fn control_dt(&self) -> f64 {
        self.dt * self.decimation as f64
    }

    pub fn validate(&self, context: &str) -> Result<()> {
        let bad = |field: &str, message: String| {
            Err(CoreError::Invalid {
                context: format!("{context}: {field}"),
                message,
            })
        };
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("dt", format!("must be > 0, got {}", self.dt));
        }
        if self.decimation == 0 || self.substeps == 0 {
            return bad("decimation/substeps", "must be >= 1".into());
        }
        if !(self.robot_friction >= 0.0 && self.contact_threshold >= 0.0 && self.max_speed > 0.0) {
            return bad(
                "robot_friction/contact_threshold/max_speed",
                "must be >= 0".into(),
            );
        }
        Ok(())
    }
}

/// Full state of some worlds, for [`PhysicsBackend::reset_worlds`]; row `k` is for `ids[k]`.
/// Same frames as [`crate::components::RootState`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RobotStateBatch {
    /// `[K, 3]`.
    pub root_pos: Vec<f32>,
    /// `[K, 4]` `[w, x, y, z]`.
    pub root_quat: Vec<f32>,
    /// `[K, 3]` world frame, root frame origin.
    pub root_lin_vel: Vec<f32>,
    /// `[K, 3]` world frame.
    pub root_ang_vel: Vec<f32>,
    /// `[K, D]`.
    pub joint_pos: Vec<f32>,
    /// `[K, D]`.
    pub joint_vel: Vec<f32>,
}

impl RobotStateBatch {
    /// `k` copies of one state: root at `pos`/`quat` at rest, joints at `q` at rest.
    pub fn repeat(k: usize, pos: [f32; 3], quat: [f32; 4], q: &[f32]) -> Self {
        RobotStateBatch {
            root_pos: pos.repeat(k),
            root_quat: quat.repeat(k),
            root_lin_vel: vec![0.0; 3 * k],
            root_ang_vel: vec![0.0; 3 * k],
            joint_pos: q.repeat(k),
            joint_vel: vec![0.0; q.len() * k],
        }
    }

    pub fn len(&self) -> usize {
        self.root_pos.len() / 3
    }

    pub fn is_empty(&self) -> bool {
        self.root_pos.is_empty()
    }
}

/// A batched physics engine behind the component arrays.
pub trait PhysicsBackend: Send {
    /// Builds `num_worlds` worlds of `model` with one drive per DoF, all in the model's zero
    /// configuration (root at the origin, or at the fixed pose).
    fn build(
        model: &RobotModel,
        drives: &[DofDrive],
        options: &PhysicsOptions,
        num_worlds: usize,
    ) -> Result<Self>
    where
        Self: Sized;

    fn num_worlds(&self) -> usize;
    fn num_dofs(&self) -> usize;
    fn num_links(&self) -> usize;
    fn options(&self) -> &PhysicsOptions;

    /// Component arrays sized for this backend, outputs filled from the current state.
    fn new_components(&self) -> Components;

    /// One control step for every world: `decimation` physics steps holding
    /// `comps.targets` and `comps.external`, then writes the outputs. Worlds flagged invalid are
    /// not stepped (their outputs keep the last valid state) until reset.
    fn step(&mut self, comps: &mut Components);

    /// Puts the worlds `ids` exactly in `state` (row `k` for `ids[k]`), with the physical
    /// parameters in `comps.params`, clears their invalid flags and writes their outputs.
    /// The result is independent of the world's history.
    fn reset_worlds(
        &mut self,
        ids: &[usize],
        state: &RobotStateBatch,
        comps: &mut Components,
    ) -> Result<()>;

    /// Writes every world's current state into the output arrays.
    fn write_outputs(&self, comps: &mut Components);

    /// Whether [`PhysicsBackend::save_worlds`] works (false by default).
    fn can_save_worlds(&self) -> bool {
        false
    }

    /// Exact resume: writes everything the worlds carry into the next step (for rapier the
    /// whole physics world with its contact and warm-start caches, for MuJoCo the integration
    /// state), so that [`PhysicsBackend::load_worlds`] followed by a step gives the same bits
    /// as the step would have given. A backend that cannot is an error saying so.
    fn save_worlds(&self, w: &mut crate::snapshot::SnapshotWriter) -> Result<()> {
        let _ = w;
        Err(CoreError::Invalid {
            context: "physics".into(),
            message: "this physics backend cannot snapshot its worlds".into(),
        })
    }

    /// Restores [`PhysicsBackend::save_worlds`] into worlds built with the same model and
    /// options; `comps` holds the restored physical parameters of each world.
    fn load_worlds(
        &mut self,
        r: &mut crate::snapshot::SnapshotReader,
        comps: &Components,
    ) -> Result<()> {
        let _ = comps;
        Err(r.error("", "this physics backend cannot restore worlds"))
    }
}
