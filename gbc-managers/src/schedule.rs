//! The step order, written down once, and [`Managers`], which runs it.
//!
//! One control step of the env ([`STEP_ORDER`], Isaac Lab `ManagerBasedRLEnv.step`):
//!
//! 1. **Action**: the ActionManager takes the policy output (`prev <- raw <- a`) and writes the
//!    joint targets.
//! 2. **Physics**: `PhysicsBackend::step` runs `decimation` physics steps holding the targets
//!    (the backend applies the PD drive, and so any per-substep actuator model, itself).
//! 3. **Counters**: episode lengths and the global step, finite-difference joint acceleration,
//!    foot air/contact timers.
//! 4. **Terminations**: `terminated` / `truncated` per env (invalid worlds are terminated).
//! 5. **Rewards**: `sum_i w_i dt r_i` (terms may read this step's terminations).
//! 6. **Resets** of the envs that are done: episode statistics are logged (reward means,
//!    termination counts), the curriculum updates its levels, the `reset` events write the
//!    physical parameters, the physics resets the worlds to the reset state, then the counters,
//!    actions, observation histories and commands of those envs are reset.
//! 7. **Commands**: timers advance, expired commands are resampled.
//! 8. **Interval events**: e.g. pushes; the requested root velocity kicks are applied through
//!    the physics (`reset_worlds` with the current state plus the kick).
//! 9. **Observations**: every group is computed (for the reset envs: the first observation of
//!    the new episode, as the `VecEnv` auto-reset convention wants).

use std::path::Path;

use gbc_core::components::Components;
use gbc_core::physics::{PhysicsBackend, RobotStateBatch};
use gbc_core::{CoreError, Result};

use crate::components::{EnvState, RobotInfo};
use crate::config::ManagersCfg;
use crate::managers::{
    ActionManager, CommandManager, CurriculumManager, EventManager, ObservationManager,
    RewardManager, TerminationManager,
};
use crate::registry::TermRegistry;
use crate::term::{BuildCtx, EventCtx, TermCtx};

/// One stage of the control step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Action,
    Physics,
    Counters,
    Terminations,
    Rewards,
    Resets,
    Commands,
    IntervalEvents,
    Observations,
}

/// The order of [`Managers::step`] (see the module documentation).
pub const STEP_ORDER: [Stage; 9] = [
    Stage::Action,
    Stage::Physics,
    Stage::Counters,
    Stage::Terminations,
    Stage::Rewards,
    Stage::Resets,
    Stage::Commands,
    Stage::IntervalEvents,
    Stage::Observations,
];

/// All managers of one env plus the state they share.
pub struct Managers {
    pub state: EnvState,
    pub robot: RobotInfo,
    /// Control step (s).
    pub dt: f32,
    pub episode_length_s: f32,
    pub action: ActionManager,
    pub command: Option<CommandManager>,
    pub event: EventManager,
    pub curriculum: CurriculumManager,
    pub termination: TerminationManager,
    pub reward: RewardManager,
    pub observation: ObservationManager,
    /// Envs reset in the last step, ascending.
    reset_ids: Vec<usize>,
    reset_state: RobotStateBatch,
    kick_ids: Vec<usize>,
    kick_state: RobotStateBatch,
}

impl Managers {
    /// Builds every manager from `cfg` (curriculum first, so other terms can resolve its
    /// levels). `source` is the config file errors name; `dt` the control step.
    pub fn build(
        cfg: &ManagersCfg,
        registry: &TermRegistry,
        robot: RobotInfo,
        num_envs: usize,
        dt: f32,
        seed: u64,
        source: &Path,
    ) -> Result<Self> {
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(CoreError::Invalid {
                context: "managers".into(),
                message: format!("control dt {dt} must be > 0"),
            });
        }
        if !(cfg.episode_length_s > 0.0 && cfg.episode_length_s.is_finite()) {
            return Err(CoreError::Config {
                path: source.to_path_buf(),
                field: "episode_length_s".into(),
                message: format!("{} must be > 0", cfg.episode_length_s),
            });
        }
        let max_length = (cfg.episode_length_s / dt).ceil() as u32;
        let action = ActionManager::build(&cfg.actions.joint_pos, &robot)?;
        let (d, a, f) = (robot.num_dofs(), action.dim(), robot.feet.len());
        let mut state = EnvState::new(num_envs, d, a, f, 0, max_length);
        let mut curriculum_state = std::mem::take(&mut state.curriculum);
        let mut b = BuildCtx {
            num_envs,
            num_actions: a,
            robot: &robot,
            curriculum: &mut curriculum_state,
            seed,
            source: source.to_path_buf(),
            field: String::new(),
        };
        let curriculum = CurriculumManager::build(&cfg.curriculum, &registry.curriculum, &mut b)?;
        let command = match &cfg.commands.base_velocity {
            Some(c) => Some(CommandManager::build(c, &mut b)?),
            None => None,
        };
        let event = EventManager::build(&cfg.events, &registry.events, &mut b)?;
        let termination =
            TerminationManager::build(&cfg.terminations, &registry.terminations, &mut b)?;
        let reward = RewardManager::build(&cfg.rewards, &registry.rewards, &mut b)?;
        let observation =
            ObservationManager::build(&cfg.observations, &registry.observations, &mut b)?;
        state.curriculum = curriculum_state;
        Ok(Managers {
            state,
            robot,
            dt,
            episode_length_s: cfg.episode_length_s,
            action,
            command,
            event,
            curriculum,
            termination,
            reward,
            observation,
            reset_ids: Vec::with_capacity(num_envs),
            reset_state: RobotStateBatch::default(),
            kick_ids: Vec::with_capacity(num_envs),
            kick_state: RobotStateBatch::default(),
        })
    }

    fn ctx<'a>(
        state: &'a EnvState,
        robot: &'a RobotInfo,
        comps: &'a Components,
        dt: f32,
    ) -> TermCtx<'a> {
        TermCtx {
            comps,
            env: state,
            robot,
            dt,
        }
    }

    /// Envs reset during the last [`Managers::step`].
    pub fn reset_ids(&self) -> &[usize] {
        &self.reset_ids
    }

    /// The reset state of `ids`: root at `(0, 0, default_root_height)`, upright, at rest, joints
    /// at `q0` (reset events that randomize the state are a later addition).
    fn fill_reset_state(&mut self) {
        let s = &mut self.reset_state;
        let k = self.reset_ids.len();
        let h = self.robot.default_root_height;
        s.root_pos.clear();
        s.root_quat.clear();
        s.root_lin_vel.clear();
        s.root_ang_vel.clear();
        s.joint_pos.clear();
        s.joint_vel.clear();
        for _ in 0..k {
            s.root_pos.extend_from_slice(&[0.0, 0.0, h]);
            s.root_quat.extend_from_slice(&[1.0, 0.0, 0.0, 0.0]);
            s.root_lin_vel.extend_from_slice(&[0.0; 3]);
            s.root_ang_vel.extend_from_slice(&[0.0; 3]);
            s.joint_pos.extend_from_slice(&self.robot.q0);
            s.joint_vel
                .extend(std::iter::repeat_n(0.0, self.robot.q0.len()));
        }
    }

    /// Startup events, a reset of every env and the first observations (Isaac Lab `reset`).
    pub fn reset_all<P: PhysicsBackend + ?Sized>(
        &mut self,
        physics: &mut P,
        comps: &mut Components,
    ) -> Result<()> {
        let (state, robot, dt) = (&mut self.state, &self.robot, self.dt);
        self.event.startup(&mut EventCtx {
            comps,
            env: state,
            robot,
            dt,
        });
        self.reset_ids.clear();
        self.reset_ids.extend(0..self.state.num_envs);
        self.reset_envs(physics, comps)?;
        self.observation
            .compute(&Self::ctx(&self.state, &self.robot, comps, self.dt));
        Ok(())
    }

    fn reset_envs<P: PhysicsBackend + ?Sized>(
        &mut self,
        physics: &mut P,
        comps: &mut Components,
    ) -> Result<()> {
        let ids = std::mem::take(&mut self.reset_ids);
        if !ids.is_empty() {
            self.reward.reset(&ids, self.episode_length_s);
            self.termination.reset(&ids);
            self.curriculum
                .update(&mut self.state, &ids, self.reward.episode_means());
            let (state, robot, dt) = (&mut self.state, &self.robot, self.dt);
            self.event.reset(
                &mut EventCtx {
                    comps,
                    env: state,
                    robot,
                    dt,
                },
                &ids,
            );
            self.reset_ids = ids;
            self.fill_reset_state();
            physics.reset_worlds(&self.reset_ids, &self.reset_state, comps)?;
            let ids = &self.reset_ids;
            self.state.reset_envs(ids, &comps.joints.vel);
            self.action.reset(ids, &mut self.state, comps);
            self.observation.reset(ids);
            if let Some(c) = &mut self.command {
                c.reset(&mut self.state, ids);
            }
        } else {
            self.reset_ids = ids;
        }
        Ok(())
    }

    /// Applies the pending root velocity kicks: the kicked worlds are put in their current
    /// state with the velocity change added.
    fn apply_kicks<P: PhysicsBackend + ?Sized>(
        &mut self,
        physics: &mut P,
        comps: &mut Components,
    ) -> Result<()> {
        let k = &mut self.state.kicks;
        self.kick_ids.clear();
        self.kick_ids
            .extend((0..self.state.num_envs).filter(|&e| k.pending[e]));
        if self.kick_ids.is_empty() {
            return Ok(());
        }
        let d = comps.num_dofs;
        let s = &mut self.kick_state;
        for v in [
            &mut s.root_pos,
            &mut s.root_quat,
            &mut s.root_lin_vel,
            &mut s.root_ang_vel,
            &mut s.joint_pos,
            &mut s.joint_vel,
        ] {
            v.clear();
        }
        for &e in &self.kick_ids {
            let r = &comps.root;
            s.root_pos.extend_from_slice(&r.pos_w[3 * e..3 * e + 3]);
            s.root_quat.extend_from_slice(&r.quat_w[4 * e..4 * e + 4]);
            for i in 0..3 {
                s.root_lin_vel
                    .push(r.lin_vel_w[3 * e + i] + k.lin_vel_w[3 * e + i]);
                s.root_ang_vel
                    .push(r.ang_vel_w[3 * e + i] + k.ang_vel_w[3 * e + i]);
            }
            s.joint_pos
                .extend_from_slice(&comps.joints.pos[e * d..(e + 1) * d]);
            s.joint_vel
                .extend_from_slice(&comps.joints.vel[e * d..(e + 1) * d]);
            k.pending[e] = false;
            k.lin_vel_w[3 * e..3 * e + 3].fill(0.0);
            k.ang_vel_w[3 * e..3 * e + 3].fill(0.0);
        }
        physics.reset_worlds(&self.kick_ids, &self.kick_state, comps)
    }

    /// One control step in [`STEP_ORDER`]. The reward is in `self.reward.reward()`, the dones in
    /// `self.termination`, the observations in `self.observation`, the envs that were reset in
    /// [`Managers::reset_ids`].
    pub fn step<P: PhysicsBackend + ?Sized>(
        &mut self,
        actions: &[f32],
        physics: &mut P,
        comps: &mut Components,
    ) -> Result<()> {
        for stage in STEP_ORDER {
            match stage {
                Stage::Action => {
                    self.action.process(actions, &mut self.state)?;
                    self.action.apply(&self.state, comps);
                }
                Stage::Physics => physics.step(comps),
                Stage::Counters => self.state.update_counters(
                    &comps.joints.vel,
                    &comps.contacts.foot_contact,
                    self.dt,
                ),
                Stage::Terminations => {
                    self.termination
                        .compute(&Self::ctx(&self.state, &self.robot, comps, self.dt));
                    self.termination.write(&mut self.state);
                }
                Stage::Rewards => {
                    self.reward
                        .compute(&Self::ctx(&self.state, &self.robot, comps, self.dt));
                }
                Stage::Resets => {
                    let mut ids = std::mem::take(&mut self.reset_ids);
                    self.termination.done_ids(&mut ids);
                    self.reset_ids = ids;
                    self.reset_envs(physics, comps)?;
                }
                Stage::Commands => {
                    if let Some(c) = &mut self.command {
                        c.compute(&mut self.state, self.dt);
                    }
                }
                Stage::IntervalEvents => {
                    let (state, robot, dt) = (&mut self.state, &self.robot, self.dt);
                    self.event.interval(&mut EventCtx {
                        comps,
                        env: state,
                        robot,
                        dt,
                    });
                    self.apply_kicks(physics, comps)?;
                }
                Stage::Observations => {
                    self.observation
                        .compute(&Self::ctx(&self.state, &self.robot, comps, self.dt));
                }
            }
        }
        Ok(())
    }
}
