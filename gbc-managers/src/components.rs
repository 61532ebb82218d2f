//! Per-environment state the managers own, beside the physics arrays of
//! [`gbc_core::components::Components`]. Same layout rules: structure of arrays, `[N, ...]`
//! row-major, preallocated once.

use gbc_core::robot::Robot;

pub use crate::reference::ReferenceFrames;

/// What the terms need to know about the robot, in f32 and in `q` (DoF) order.
#[derive(Clone, Debug, Default)]
pub struct RobotInfo {
    pub dof_names: Vec<String>,
    pub link_names: Vec<String>,
    /// Default joint positions `q0`.
    pub q0: Vec<f32>,
    /// URDF position limits (`-inf`/`inf` for continuous joints).
    pub pos_lower: Vec<f32>,
    pub pos_upper: Vec<f32>,
    /// Link indices of the feet (the columns of `ContactState::foot_contact`).
    pub feet: Vec<usize>,
    pub torso_link: Option<usize>,
    /// Root height in the default pose on flat ground (m).
    pub default_root_height: f32,
}

impl RobotInfo {
    pub fn from_robot(robot: &Robot) -> Self {
        let m = &robot.model;
        let r = &robot.resolved;
        RobotInfo {
            dof_names: m.dof_names().iter().map(|s| s.to_string()).collect(),
            link_names: m.links.iter().map(|l| l.name.clone()).collect(),
            q0: r.q0.iter().map(|&q| q as f32).collect(),
            pos_lower: m
                .dofs
                .iter()
                .map(|&j| m.joints[j].limits.lower as f32)
                .collect(),
            pos_upper: m
                .dofs
                .iter()
                .map(|&j| m.joints[j].limits.upper as f32)
                .collect(),
            feet: r.feet.clone(),
            torso_link: r.torso_link,
            default_root_height: r.default_root_height as f32,
        }
    }

    pub fn num_dofs(&self) -> usize {
        self.q0.len()
    }
}

/// Policy actions (ActionManager).
#[derive(Clone, Debug, Default)]
pub struct ActionBuffers {
    /// Width `A` of one action.
    pub dim: usize,
    /// `[N, A]` the action of this step as the policy gave it.
    pub raw: Vec<f32>,
    /// `[N, A]` the action of the previous step (zero after a reset), for action-rate terms.
    pub prev: Vec<f32>,
    /// `[N, A]` after clipping, scale and offset (the joint targets for a joint position action).
    pub processed: Vec<f32>,
}

/// Episode bookkeeping (the env's counters stage and the TerminationManager).
#[derive(Clone, Debug, Default)]
pub struct EpisodeCounters {
    /// `[N]` control steps since the env's last reset.
    pub length: Vec<u32>,
    /// Episode limit in control steps (`ceil(episode_length_s / control_dt)`).
    pub max_length: u32,
    /// Control steps since the start of training (all envs together).
    pub common_step: u64,
    /// `[N]` true terminal state this step.
    pub terminated: Vec<bool>,
    /// `[N]` time-out this step.
    pub truncated: Vec<bool>,
}

impl EpisodeCounters {
    /// `[N]` env `i` ends its episode this step.
    pub fn done(&self, env: usize) -> bool {
        self.terminated[env] || self.truncated[env]
    }
}

/// The base velocity command (CommandManager), base frame.
#[derive(Clone, Debug, Default)]
pub struct VelocityCommand {
    /// `[N, 3]` lin x (m/s), lin y (m/s), yaw rate (rad/s).
    pub vel: Vec<f32>,
    /// `[N]` seconds until the next resample.
    pub time_left: Vec<f32>,
    /// `[N]` the env was drawn as a standing env (command zero).
    pub standing: Vec<bool>,
}

/// Reference motion state for imitation: the reference observation stream (`[N, dim]` rows plus
/// the per-env availability mask, what the env hands to the `VecEnv` as
/// `ReferenceObservation { obs, mask }`) and the reference frames the terms read.
#[derive(Clone, Debug, Default)]
pub struct ReferenceState {
    pub dim: usize,
    /// `[N, dim]` reference observation (zero rows where `mask` is false).
    pub obs: Vec<f32>,
    /// `[N]` the env has a reference this step.
    pub mask: Vec<bool>,
    /// `[N]` the env was assigned a reference at its last reset (it may have ended since, in
    /// `singular` mode); envs without one follow the velocity commands.
    pub has_reference: Vec<bool>,
    /// Every key of the reference at the current time (see [`ReferenceFrames`]); empty when the
    /// managers were built without the robot's link count (unit-test states).
    pub frames: ReferenceFrames,
    /// The base-state observation terms read `frames` instead of the physics where `mask` is
    /// set (`reference.base_state_from_reference`, DAgger stage 1).
    pub base_from_reference: bool,
}

/// Joint quantities derived across control steps.
#[derive(Clone, Debug, Default)]
pub struct JointHistory {
    /// `[N, D]` joint velocity of the previous control step.
    pub prev_vel: Vec<f32>,
    /// `[N, D]` finite-difference joint acceleration `(qd - qd_prev) / dt`.
    pub acc: Vec<f32>,
}

/// Foot air / contact timers at the control rate (what Isaac Lab's contact sensor tracks).
#[derive(Clone, Debug, Default)]
pub struct FootTimers {
    /// `[N, F]` time since the foot left the ground (0 while in contact).
    pub air_time: Vec<f32>,
    /// `[N, F]` time since the foot touched down (0 while in the air).
    pub contact_time: Vec<f32>,
    /// `[N, F]` duration of the last completed swing.
    pub last_air_time: Vec<f32>,
    /// `[N, F]` the foot touched down this step.
    pub first_contact: Vec<bool>,
}

/// Root velocity changes requested by events (push by velocity); the env adds them to the root
/// velocity through the physics backend and clears `pending`.
#[derive(Clone, Debug, Default)]
pub struct RootVelocityKick {
    /// `[N, 3]` world frame linear velocity change (m/s).
    pub lin_vel_w: Vec<f32>,
    /// `[N, 3]` world frame angular velocity change (rad/s).
    pub ang_vel_w: Vec<f32>,
    /// `[N]`.
    pub pending: Vec<bool>,
}

/// A handle to a curriculum level (index into [`CurriculumState`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LevelId(pub usize);

/// Named scalar levels: curriculum terms write them, any term reads them through a
/// [`LevelId`] resolved by name when the term is built.
#[derive(Clone, Debug, Default)]
pub struct CurriculumState {
    names: Vec<String>,
    values: Vec<f32>,
}

impl CurriculumState {
    /// Declares a level (or returns the existing one, keeping its value).
    pub fn declare(&mut self, name: &str, initial: f32) -> LevelId {
        if let Some(id) = self.id(name) {
            return id;
        }
        self.names.push(name.to_string());
        self.values.push(initial);
        LevelId(self.names.len() - 1)
    }

    pub fn id(&self, name: &str) -> Option<LevelId> {
        self.names.iter().position(|n| n == name).map(LevelId)
    }

    #[inline]
    pub fn get(&self, id: LevelId) -> f32 {
        self.values[id.0]
    }

    #[inline]
    pub fn set(&mut self, id: LevelId, value: f32) {
        self.values[id.0] = value;
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, f32)> {
        self.names
            .iter()
            .map(String::as_str)
            .zip(self.values.iter().copied())
    }
}

/// Everything the managers keep per env. The physics arrays stay in `Components`.
#[derive(Clone, Debug, Default)]
pub struct EnvState {
    pub num_envs: usize,
    pub actions: ActionBuffers,
    pub episode: EpisodeCounters,
    pub commands: VelocityCommand,
    pub reference: ReferenceState,
    pub joint_history: JointHistory,
    pub feet: FootTimers,
    pub kicks: RootVelocityKick,
    pub curriculum: CurriculumState,
}

impl EnvState {
    /// Zeroed state for `n` envs, `d` DoFs, `a` action dims, `f` feet, `r` reference dims.
    pub fn new(n: usize, d: usize, a: usize, f: usize, r: usize, max_length: u32) -> Self {
        EnvState {
            num_envs: n,
            actions: ActionBuffers {
                dim: a,
                raw: vec![0.0; n * a],
                prev: vec![0.0; n * a],
                processed: vec![0.0; n * a],
            },
            episode: EpisodeCounters {
                length: vec![0; n],
                max_length,
                common_step: 0,
                terminated: vec![false; n],
                truncated: vec![false; n],
            },
            commands: VelocityCommand {
                vel: vec![0.0; n * 3],
                time_left: vec![0.0; n],
                standing: vec![false; n],
            },
            reference: ReferenceState {
                dim: r,
                obs: vec![0.0; n * r],
                mask: vec![false; n],
                has_reference: vec![false; n],
                frames: ReferenceFrames::default(),
                base_from_reference: false,
            },
            joint_history: JointHistory {
                prev_vel: vec![0.0; n * d],
                acc: vec![0.0; n * d],
            },
            feet: FootTimers {
                air_time: vec![0.0; n * f],
                contact_time: vec![0.0; n * f],
                last_air_time: vec![0.0; n * f],
                first_contact: vec![false; n * f],
            },
            kicks: RootVelocityKick {
                lin_vel_w: vec![0.0; n * 3],
                ang_vel_w: vec![0.0; n * 3],
                pending: vec![false; n],
            },
            curriculum: CurriculumState::default(),
        }
    }

    /// The counters stage (after physics): episode lengths, joint acceleration, foot timers.
    /// `foot_contact` is `Components::contacts::foot_contact` (`[N, F]`).
    pub fn update_counters(&mut self, joint_vel: &[f32], foot_contact: &[u8], dt: f32) {
        self.episode.common_step += 1;
        self.episode
            .length
            .iter_mut()
            .for_each(|l| *l = l.saturating_add(1));
        let h = &mut self.joint_history;
        for ((acc, prev), &v) in h.acc.iter_mut().zip(h.prev_vel.iter_mut()).zip(joint_vel) {
            *acc = (v - *prev) / dt;
            *prev = v;
        }
        let t = &mut self.feet;
        for (k, &c) in foot_contact.iter().enumerate() {
            let contact = c != 0;
            t.first_contact[k] = contact && t.air_time[k] > 0.0;
            if t.first_contact[k] {
                t.last_air_time[k] = t.air_time[k] + dt;
            }
            if contact {
                t.air_time[k] = 0.0;
                t.contact_time[k] += dt;
            } else {
                t.air_time[k] += dt;
                t.contact_time[k] = 0.0;
            }
        }
    }

    /// Resets the per-env counters of `env_ids`; `joint_vel` is the state after the physics
    /// reset, so the first acceleration of the new episode is not a jump from the old one.
    pub fn reset_envs(&mut self, env_ids: &[usize], joint_vel: &[f32]) {
        let d = self.joint_history.prev_vel.len() / self.num_envs.max(1);
        let a = self.actions.dim;
        let f = self.feet.air_time.len() / self.num_envs.max(1);
        for &e in env_ids {
            self.episode.length[e] = 0;
            let jr = e * d..(e + 1) * d;
            self.joint_history.prev_vel[jr.clone()].copy_from_slice(&joint_vel[jr.clone()]);
            self.joint_history.acc[jr].fill(0.0);
            for buf in [&mut self.actions.raw, &mut self.actions.prev] {
                buf[e * a..(e + 1) * a].fill(0.0);
            }
            let fr = e * f..(e + 1) * f;
            self.feet.air_time[fr.clone()].fill(0.0);
            self.feet.contact_time[fr.clone()].fill(0.0);
            self.feet.last_air_time[fr.clone()].fill(0.0);
            self.feet.first_contact[fr].fill(false);
        }
    }
}

// Exact resume: what carries over between control steps (sizes and flags are config).
gbc_core::snapshot_fields!(ActionBuffers {
    raw,
    prev,
    processed
});
gbc_core::snapshot_fields!(EpisodeCounters {
    length,
    common_step,
    terminated,
    truncated
});
gbc_core::snapshot_fields!(VelocityCommand {
    vel,
    time_left,
    standing
});
gbc_core::snapshot_fields!(ReferenceState {
    obs,
    mask,
    has_reference,
    frames
});
gbc_core::snapshot_fields!(JointHistory { prev_vel, acc });
gbc_core::snapshot_fields!(FootTimers {
    air_time,
    contact_time,
    last_air_time,
    first_contact
});
gbc_core::snapshot_fields!(RootVelocityKick {
    lin_vel_w,
    ang_vel_w,
    pending
});
gbc_core::snapshot_fields!(CurriculumState { values });
gbc_core::snapshot_fields!(EnvState {
    actions,
    episode,
    commands,
    reference,
    joint_history,
    feet,
    kicks,
    curriculum,
});

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_acc_and_foot_timers() {
        // 1 env, 1 DoF, 1 foot, dt 0.02.
        let mut s = EnvState::new(1, 1, 1, 1, 0, 10);
        let dt = 0.02;
        s.update_counters(&[0.5], &[0], dt); // in the air
        assert_eq!(s.episode.length, [1]);
        assert!((s.joint_history.acc[0] - 25.0).abs() < 1e-4); // (0.5 - 0) / 0.02
        s.update_counters(&[0.4], &[0], dt);
        assert!((s.joint_history.acc[0] + 5.0).abs() < 1e-4); // (0.4 - 0.5) / 0.02
        assert!((s.feet.air_time[0] - 0.04).abs() < 1e-6);
        s.update_counters(&[0.4], &[1], dt); // touch down
        assert!(s.feet.first_contact[0]);
        assert!((s.feet.last_air_time[0] - 0.06).abs() < 1e-6);
        assert_eq!(s.feet.air_time[0], 0.0);
        s.update_counters(&[0.4], &[1], dt);
        assert!(!s.feet.first_contact[0]);
        assert!((s.feet.contact_time[0] - 0.04).abs() < 1e-6);
        s.reset_envs(&[0], &[0.1]);
        assert_eq!(s.episode.length, [0]);
        assert_eq!(s.joint_history.prev_vel, [0.1]);
        assert_eq!(s.feet.contact_time, [0.0]);
    }

    #[test]
    fn curriculum_levels_by_name() {
        let mut c = CurriculumState::default();
        let a = c.declare("push", 0.5);
        let b = c.declare("cmd", 1.0);
        assert_eq!(c.declare("push", 9.0), a);
        c.set(b, 2.0);
        assert_eq!((c.get(a), c.get(b)), (0.5, 2.0));
        assert_eq!(c.id("cmd"), Some(b));
        assert_eq!(c.id("nope"), None);
    }
}
