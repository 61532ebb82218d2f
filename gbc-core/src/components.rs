//! Batched per-environment component arrays (structure of arrays).
//!
//! Every array is one contiguous `Vec<f32>` (or `Vec<u8>` for flags) laid out as
//! `[num_envs, ...]`, row-major, so that a manager can read env `i`'s slice without a copy and
//! a whole array can be handed to tch as one tensor. The physics backend reads the *inputs*
//! (targets, external wrenches, physical parameters) and writes the *outputs* (root, joint, link
//! and contact state, invalid flags) after every control step.
//!
//! Conventions (as in Isaac Lab): world frame z up; quaternions `[w, x, y, z]`; the root (base)
//! frame is the URDF root link frame; "body frame" velocities are the world velocities rotated
//! into the root frame; linear velocities are those of the link frame origin (not the CoM).

/// Root (floating base) state, written by the physics.
#[derive(Clone, Debug, Default)]
pub struct RootState {
    /// `[N, 3]` root link frame position in the world (m).
    pub pos_w: Vec<f32>,
    /// `[N, 4]` root orientation, world <- root, `[w, x, y, z]`.
    pub quat_w: Vec<f32>,
    /// `[N, 3]` linear velocity of the root frame origin, world frame (m/s).
    pub lin_vel_w: Vec<f32>,
    /// `[N, 3]` angular velocity, world frame (rad/s).
    pub ang_vel_w: Vec<f32>,
    /// `[N, 3]` linear velocity in the root frame.
    pub lin_vel_b: Vec<f32>,
    /// `[N, 3]` angular velocity in the root frame.
    pub ang_vel_b: Vec<f32>,
    /// `[N, 3]` unit gravity direction in the root frame (`[0, 0, -1]` when upright).
    pub projected_gravity_b: Vec<f32>,
}

/// Joint (DoF) state, written by the physics. DoFs ordered as [`crate::robot::RobotModel::dofs`].
#[derive(Clone, Debug, Default)]
pub struct JointState {
    /// `[N, D]` joint positions (rad or m).
    pub pos: Vec<f32>,
    /// `[N, D]` joint velocities.
    pub vel: Vec<f32>,
    /// `[N, D]` actuator torque of the last physics step (after effort clipping), averaged over
    /// the decimation steps of the control step.
    pub applied_torque: Vec<f32>,
}

/// Actuator inputs, read by the physics at every control step.
#[derive(Clone, Debug, Default)]
pub struct JointTargets {
    /// `[N, D]` PD position targets.
    pub pos: Vec<f32>,
    /// `[N, D]` PD velocity targets (usually 0).
    pub vel: Vec<f32>,
    /// `[N, D]` feed-forward torque added before clipping.
    pub effort: Vec<f32>,
}

/// External wrenches per link, read by the physics and held over the control step. World frame,
/// applied at the link's centre of mass (push perturbations, payload forces).
#[derive(Clone, Debug, Default)]
pub struct ExternalWrench {
    /// `[N, L, 3]` force (N).
    pub force: Vec<f32>,
    /// `[N, L, 3]` torque (N m).
    pub torque: Vec<f32>,
}

/// Per-link state, written by the physics. Links ordered as [`crate::robot::RobotModel::links`].
#[derive(Clone, Debug, Default)]
pub struct LinkState {
    /// `[N, L, 3]` link frame position (m).
    pub pos_w: Vec<f32>,
    /// `[N, L, 4]` link orientation `[w, x, y, z]`.
    pub quat_w: Vec<f32>,
    /// `[N, L, 3]` linear velocity of the link frame origin, world frame.
    pub lin_vel_w: Vec<f32>,
    /// `[N, L, 3]` angular velocity, world frame.
    pub ang_vel_w: Vec<f32>,
}

/// Contact sensing, written by the physics.
#[derive(Clone, Debug, Default)]
pub struct ContactState {
    /// `[N, L]` norm of the total contact force on each link over the last physics step (N).
    pub force_norm: Vec<f32>,
    /// `[N, F]` 1 when foot `f` (`ContactState::feet`) carries more than the threshold force.
    pub foot_contact: Vec<u8>,
    /// Link indices of the feet, in the order of `foot_contact`'s columns.
    pub feet: Vec<usize>,
}

/// Randomized physical parameters (domain randomization), read by the physics when a world is
/// reset ([`crate::physics::PhysicsBackend::reset_worlds`]).
#[derive(Clone, Debug, Default)]
pub struct PhysicalParams {
    /// `[N, L]` multiplier on each link's mass and inertia (1 = nominal).
    pub mass_scale: Vec<f32>,
    /// `[N]` payload mass added at the torso link's CoM (kg).
    pub payload: Vec<f32>,
    /// `[N, 3]` offset of the torso link's CoM, torso frame (m).
    pub com_offset: Vec<f32>,
    /// `[N]` multiplier on the friction coefficient of the robot's colliders.
    pub friction_scale: Vec<f32>,
    /// `[N, D]` multiplier on the PD stiffness.
    pub kp_scale: Vec<f32>,
    /// `[N, D]` multiplier on the PD damping.
    pub kd_scale: Vec<f32>,
}

/// All per-environment arrays the physics reads and writes.
#[derive(Clone, Debug, Default)]
pub struct Components {
    pub num_envs: usize,
    pub num_dofs: usize,
    pub num_links: usize,
    pub root: RootState,
    pub joints: JointState,
    pub targets: JointTargets,
    pub external: ExternalWrench,
    pub links: LinkState,
    pub contacts: ContactState,
    pub params: PhysicalParams,
    /// `[N]` 1 when the world's state went non-finite or exploded during the last step; its
    /// outputs then hold the last valid state and it must be reset.
    pub invalid: Vec<u8>,
}

impl Components {
    /// Zeroed arrays (identity quaternions, nominal parameters) for `num_envs` environments.
    pub fn new(num_envs: usize, num_dofs: usize, num_links: usize, feet: Vec<usize>) -> Self {
        let (n, d, l, f) = (num_envs, num_dofs, num_links, feet.len());
        let quat = |rows: usize| {
            let mut q = vec![0.0; rows * 4];
            q.iter_mut().step_by(4).for_each(|w| *w = 1.0);
            q
        };
        let mut gravity = vec![0.0; n * 3];
        gravity
            .iter_mut()
            .skip(2)
            .step_by(3)
            .for_each(|g| *g = -1.0);
        Components {
            num_envs,
            num_dofs,
            num_links,
            root: RootState {
                pos_w: vec![0.0; n * 3],
                quat_w: quat(n),
                lin_vel_w: vec![0.0; n * 3],
                ang_vel_w: vec![0.0; n * 3],
                lin_vel_b: vec![0.0; n * 3],
                ang_vel_b: vec![0.0; n * 3],
                projected_gravity_b: gravity,
            },
            joints: JointState {
                pos: vec![0.0; n * d],
                vel: vec![0.0; n * d],
                applied_torque: vec![0.0; n * d],
            },
            targets: JointTargets {
                pos: vec![0.0; n * d],
                vel: vec![0.0; n * d],
                effort: vec![0.0; n * d],
            },
            external: ExternalWrench {
                force: vec![0.0; n * l * 3],
                torque: vec![0.0; n * l * 3],
            },
            links: LinkState {
                pos_w: vec![0.0; n * l * 3],
                quat_w: quat(n * l),
                lin_vel_w: vec![0.0; n * l * 3],
                ang_vel_w: vec![0.0; n * l * 3],
            },
            contacts: ContactState {
                force_norm: vec![0.0; n * l],
                foot_contact: vec![0; n * f],
                feet,
            },
            params: PhysicalParams {
                mass_scale: vec![1.0; n * l],
                payload: vec![0.0; n],
                com_offset: vec![0.0; n * 3],
                friction_scale: vec![1.0; n],
                kp_scale: vec![1.0; n * d],
                kd_scale: vec![1.0; n * d],
            },
            invalid: vec![0; n],
        }
    }

    /// Bytes held by the per-environment arrays, per environment.
    pub fn bytes_per_env(&self) -> usize {
        let f32s = |v: &Vec<f32>| v.len() * 4;
        let total = f32s(&self.root.pos_w)
            + f32s(&self.root.quat_w)
            + f32s(&self.root.lin_vel_w)
            + f32s(&self.root.ang_vel_w)
            + f32s(&self.root.lin_vel_b)
            + f32s(&self.root.ang_vel_b)
            + f32s(&self.root.projected_gravity_b)
            + f32s(&self.joints.pos)
            + f32s(&self.joints.vel)
            + f32s(&self.joints.applied_torque)
            + f32s(&self.targets.pos)
            + f32s(&self.targets.vel)
            + f32s(&self.targets.effort)
            + f32s(&self.external.force)
            + f32s(&self.external.torque)
            + f32s(&self.links.pos_w)
            + f32s(&self.links.quat_w)
            + f32s(&self.links.lin_vel_w)
            + f32s(&self.links.ang_vel_w)
            + f32s(&self.contacts.force_norm)
            + self.contacts.foot_contact.len()
            + f32s(&self.params.mass_scale)
            + f32s(&self.params.payload)
            + f32s(&self.params.com_offset)
            + f32s(&self.params.friction_scale)
            + f32s(&self.params.kp_scale)
            + f32s(&self.params.kd_scale)
            + self.invalid.len();
        total / self.num_envs.max(1)
    }
}

// Exact resume: every array is state (the inputs are the managers' last writes, the outputs
// the backend's last read-out, which the next step's observations are computed from).
crate::snapshot_fields!(RootState {
    pos_w,
    quat_w,
    lin_vel_w,
    ang_vel_w,
    lin_vel_b,
    ang_vel_b,
    projected_gravity_b,
});
crate::snapshot_fields!(JointState {
    pos,
    vel,
    applied_torque
});
crate::snapshot_fields!(JointTargets { pos, vel, effort });
crate::snapshot_fields!(ExternalWrench { force, torque });
crate::snapshot_fields!(LinkState {
    pos_w,
    quat_w,
    lin_vel_w,
    ang_vel_w
});
// `feet` (the foot link indices) is config.
crate::snapshot_fields!(ContactState {
    force_norm,
    foot_contact
});
crate::snapshot_fields!(PhysicalParams {
    mass_scale,
    payload,
    com_offset,
    friction_scale,
    kp_scale,
    kd_scale,
});
// The sizes are config, checked through the arrays' lengths.
crate::snapshot_fields!(Components {
    root,
    joints,
    targets,
    external,
    links,
    contacts,
    params,
    invalid,
});

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_and_defaults() {
        let c = Components::new(3, 2, 4, vec![1, 3]);
        assert_eq!(c.root.quat_w, [1.0, 0.0, 0.0, 0.0].repeat(3));
        assert_eq!(c.root.projected_gravity_b, [0.0, 0.0, -1.0].repeat(3));
        assert_eq!(c.links.quat_w.len(), 3 * 4 * 4);
        assert_eq!(c.contacts.foot_contact.len(), 6);
        assert_eq!(c.params.kp_scale, vec![1.0; 6]);
        // 22 root + 3*2 joints + 3*2 targets + 2*4*3 wrench + 4*13 links + 4 contact
        // + 4 mass + 1 payload + 3 com + 1 friction + 2*2 gains = 127 f32, + 2 feet + 1 flag bytes
        assert_eq!(c.bytes_per_env(), 127 * 4 + 3);
    }
}
