//! The step order, written down once, and [`Managers`], which runs it.
//!
//! One control step of the env ([`STEP_ORDER`], Isaac Lab `ManagerBasedRLEnv.step`):
//!
//! 1. **Action**: the ActionManager takes the policy output (`prev <- raw <- a`) and writes the
//!    joint targets.
//! 2. **Physics modifiers**: e.g. the toddler assist writes its forces into
//!    `Components::external` from the state at the start of the step; the backend holds them over
//!    the `decimation` substeps.
//! 3. **Physics**: `PhysicsBackend::step` runs `decimation` physics steps holding the targets
//!    (the backend applies the PD drive, and so any per-substep actuator model, itself).
//! 4. **Counters**: episode lengths and the global step, finite-difference joint acceleration,
//!    foot air/contact timers; the reference advances one step (root re-integrated, frames
//!    looked up).
//! 5. **Terminations**: `terminated` / `truncated` per env (invalid worlds are terminated).
//! 6. **Rewards**: `sum_i w_i dt r_i` (terms may read this step's terminations).
//! 7. **Resets** of the envs that are done: episode statistics are logged (reward means,
//!    termination counts), the curriculum updates its levels, the `reset` events write the
//!    physical parameters, each env draws its reference assignment (clip, start time, or none),
//!    the physics resets the worlds to the reset state built from that same assignment
//!    (reference-state initialization), the reference root integration starts from it, then the
//!    counters, actions, observation histories and commands of those envs are reset.
//! 8. **Commands**: timers advance, expired commands are resampled; where a reference is
//!    available the command is the reference's velocity.
//! 9. **Interval events**: e.g. pushes; the requested root velocity kicks are applied through
//!    the physics (`reset_worlds` with the current state plus the kick).
//! 10. **Observations**: every group is computed (for the reset envs: the first observation of
//!     the new episode, as the `VecEnv` auto-reset convention wants); the reference observation
//!     stream first, so group terms may read the reference.

use std::path::Path;
use std::sync::Arc;

use gbc_core::components::Components;
use gbc_core::physics::{PhysicsBackend, RobotStateBatch};
use gbc_core::reference::ReferenceDataset;
use gbc_core::snapshot::{SnapshotReader, SnapshotWriter};
use gbc_core::{CoreError, Result};

use crate::components::{EnvState, RobotInfo};
use crate::config::ManagersCfg;
use crate::managers::{
    ActionManager, CommandManager, CurriculumManager, EventManager, MetricManager,
    ObservationManager, PhysicsModifierManager, RewardManager, TerminationManager,
};
use crate::reference::{ReferenceFrames, ReferenceObservationManager};
use crate::registry::TermRegistry;
use crate::term::{BuildCtx, EventCtx, TermCtx};

/// One stage of the control step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Action,
    PhysicsModifiers,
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
pub const STEP_ORDER: [Stage; 10] = [
    Stage::Action,
    Stage::PhysicsModifiers,
    Stage::Physics,
    Stage::Counters,
    Stage::Terminations,
    Stage::Rewards,
    Stage::Resets,
    Stage::Commands,
    Stage::IntervalEvents,
    Stage::Observations,
];

/// The [`Managers::state_dict`] entry of the per-clip failure rates of
/// `reference.adaptive_sampling`.
const FAILURE_STATE: &str = "reference.clip_failure_rate";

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
    pub metrics: MetricManager,
    pub observation: ObservationManager,
    /// Present when the config has a `[reference]` section; its buffer is loaded by
    /// [`Managers::with_reference`].
    pub reference: Option<ReferenceObservationManager>,
    pub physics_modifiers: PhysicsModifierManager,
    /// Envs reset in the last step, ascending.
    reset_ids: Vec<usize>,
    reset_state: RobotStateBatch,
    kick_ids: Vec<usize>,
    kick_state: RobotStateBatch,
}

impl Managers {
    /// Builds every manager from `cfg` (curriculum first, so other terms can resolve its
    /// levels; the reference manager last, so it knows every reference key the terms read).
    /// `source` is the config file errors name; `dt` the control step. With a `[reference]`
    /// section, attach the dataset with [`Managers::with_reference`] before
    /// [`Managers::reset_all`].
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
        state.reference.frames = ReferenceFrames::new(num_envs, d, robot.link_names.len(), f);
        let mut curriculum_state = std::mem::take(&mut state.curriculum);
        let mut b = BuildCtx {
            num_envs,
            num_actions: a,
            robot: &robot,
            curriculum: &mut curriculum_state,
            seed,
            source: source.to_path_buf(),
            field: String::new(),
            reference_keys: Default::default(),
            action_scale: action.scale(),
            action_offset: action.offset().to_vec(),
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
        let metrics = MetricManager::build(&cfg.metrics, &registry.rewards, &mut b)?;
        let observation =
            ObservationManager::build(&cfg.observations, &registry.observations, &mut b)?;
        let physics_modifiers = PhysicsModifierManager::build(
            &cfg.physics_modifiers,
            &registry.physics_modifiers,
            &mut b,
        )?;
        let reference = match &cfg.reference {
            Some(r) => Some(ReferenceObservationManager::build(r, &mut b)?),
            None => None,
        };
        state.curriculum = curriculum_state;
        if let Some(r) = &reference {
            state.reference.dim = r.dim();
            state.reference.obs = vec![0.0; num_envs * r.dim()];
        }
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
            metrics,
            observation,
            reference,
            physics_modifiers,
            reset_ids: Vec::with_capacity(num_envs),
            reset_state: RobotStateBatch::default(),
            kick_ids: Vec::with_capacity(num_envs),
            kick_state: RobotStateBatch::default(),
        })
    }

    /// Loads the reference dataset into the RefDataBuffer (call before [`Managers::reset_all`]).
    /// Every DoF, link and foot of the robot must be in the dataset; the config must have a
    /// `[reference]` section.
    pub fn with_reference(mut self, dataset: Arc<ReferenceDataset>) -> Result<Self> {
        let Some(r) = &mut self.reference else {
            return Err(CoreError::Invalid {
                context: "managers".into(),
                message: format!(
                    "a reference dataset ({}) was given but the config has no [reference] section",
                    dataset.dir.display()
                ),
            });
        };
        r.attach(dataset, &self.robot, self.dt)?;
        self.state.reference.frames.set_filled(r.keys());
        Ok(self)
    }

    /// Width of the reference observation; `None` without a `[reference]` section.
    pub fn reference_dim(&self) -> Option<usize> {
        self.reference.as_ref().map(|r| r.dim())
    }

    /// `[N, reference_dim]` reference observation (zero rows where the mask is false); `None`
    /// without a `[reference]` section.
    pub fn reference_obs(&self) -> Option<&[f32]> {
        self.reference
            .as_ref()
            .map(|_| self.state.reference.obs.as_slice())
    }

    /// `[N]` the env has a reference this step.
    pub fn reference_mask(&self) -> &[bool] {
        &self.state.reference.mask
    }

    /// Logging extras (rsl_rl `extras["log"]`): `Episode_Reward/{term}` (mean over the envs of
    /// the last reset, per second), `Episode_Termination/{term}` (counts of that reset),
    /// `Curriculum/{level}` and `Reference/available_fraction`. Allocates: call it on logging
    /// steps, not in a hot loop.
    pub fn extras(&self) -> Vec<(String, f32)> {
        let mut out = Vec::new();
        for (n, v) in self.reward.episode_means() {
            out.push((format!("Episode_Reward/{n}"), *v));
        }
        for (n, v) in self.termination.episode_counts() {
            out.push((format!("Episode_Termination/{n}"), *v));
        }
        for (n, v) in self.state.curriculum.iter() {
            out.push((format!("Curriculum/{n}"), v));
        }
        for (n, v) in self.metrics.values() {
            if v.is_finite() {
                out.push((format!("Metrics/{n}"), *v));
            }
        }
        if let Some(r) = &self.reference {
            let m = &self.state.reference.mask;
            let k = m.iter().filter(|&&x| x).count();
            out.push((
                "Reference/available_fraction".into(),
                k as f32 / m.len().max(1) as f32,
            ));
            for (c, f) in r.clip_failure_rates() {
                out.push((format!("Reference/failure_rate/{c}"), f));
            }
        }
        out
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
    /// What a checkpoint keeps of the managers (see `VecEnv::state_dict`): `common_step`,
    /// `curriculum.level.<name>` and `curriculum.term.<name>`.
    pub fn state_dict(&self) -> Vec<(String, Vec<f64>)> {
        let mut v = vec![(
            "common_step".to_string(),
            vec![self.state.episode.common_step as f64],
        )];
        v.extend(
            self.state
                .curriculum
                .iter()
                .map(|(n, x)| (format!("curriculum.level.{n}"), vec![x as f64])),
        );
        v.extend(
            self.curriculum
                .term_states()
                .into_iter()
                .map(|(n, s)| (format!("curriculum.term.{n}"), s)),
        );
        if let Some(f) = self.reference.as_ref().and_then(|r| r.failure_state()) {
            v.push((
                FAILURE_STATE.to_string(),
                f.iter().map(|&x| x as f64).collect(),
            ));
        }
        v
    }

    /// Restores [`Managers::state_dict`]. Every entry of this config must be there and every
    /// entry must be known (a checkpoint of another config is an error naming the entry);
    /// nothing is changed unless all fit.
    pub fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Vec<f64>>,
    ) -> Result<()> {
        let bad = |k: &str, m: String| CoreError::Invalid {
            context: format!("env.{k}"),
            message: m,
        };
        let mine = self.state_dict();
        for (k, v) in &mine {
            match state.get(k) {
                // Clip failure rates are a sampling aid: a checkpoint without them starts from
                // the plain weighting.
                None if k == FAILURE_STATE => tracing::warn!(
                    "no {FAILURE_STATE} in the checkpoint: adaptive sampling starts afresh"
                ),
                None => return Err(bad(k, "missing from the checkpoint".into())),
                // A curriculum term checks its own state (its format may have grown: it reads
                // the older, shorter one too).
                Some(s) if s.len() != v.len() && !k.starts_with("curriculum.term.") => {
                    return Err(bad(k, format!("{} values, expected {}", s.len(), v.len())));
                }
                Some(s) if s.iter().any(|x| !x.is_finite()) => {
                    return Err(bad(k, format!("non-finite value in {s:?}")));
                }
                _ => {}
            }
        }
        if let Some(k) = state
            .keys()
            .find(|k| *k != FAILURE_STATE && !mine.iter().any(|(m, _)| m == *k))
        {
            return Err(bad(k, "not kept by this environment's config".into()));
        }
        // Checked before anything is loaded; applied last.
        let failure = match (state.get(FAILURE_STATE), &self.reference) {
            (Some(s), Some(r)) if r.failure_state().is_some() => Some(s),
            (Some(_), _) => {
                tracing::warn!(
                    "{FAILURE_STATE} in the checkpoint ignored: adaptive sampling is off"
                );
                None
            }
            _ => None,
        };
        if let (Some(s), Some(r)) = (failure, &self.reference) {
            r.check_failure_state(s)
                .map_err(|m| bad(FAILURE_STATE, m))?;
        }
        // The terms check their own counters; a refusal rolls back the ones already loaded.
        let backup = self.curriculum.term_states();
        for (k, s) in state {
            if let Some(name) = k.strip_prefix("curriculum.term.")
                && let Err(m) = self.curriculum.load_term_state(name, s)
            {
                for (n, b) in &backup {
                    let _ = self.curriculum.load_term_state(n, b);
                }
                return Err(bad(k, m));
            }
        }
        if let (Some(s), Some(r)) = (failure, &mut self.reference) {
            r.load_failure_state(s).map_err(|m| bad(FAILURE_STATE, m))?;
        }
        for (k, s) in state {
            if let Some(name) = k.strip_prefix("curriculum.level.")
                && let Some(id) = self.state.curriculum.id(name)
            {
                self.state.curriculum.set(id, s[0] as f32);
            } else if k == "common_step" {
                self.state.episode.common_step = s[0].max(0.0) as u64;
            }
        }
        Ok(())
    }

    /// Exact resume: everything the managers carry from one control step to the next (the
    /// per-env state arrays, every manager's buffers, timers and random streams, every term's own
    /// state). The curriculum's training state is in [`Managers::state_dict`].
    pub fn save_episodes(&self, w: &mut SnapshotWriter) {
        w.put("state", &self.state);
        if let Some(c) = &self.command {
            w.put("command", c);
        }
        w.put("event", &self.event);
        w.put("termination", &self.termination);
        w.put("reward", &self.reward);
        w.put("metrics", &self.metrics);
        w.put("observation", &self.observation);
        if let Some(r) = &self.reference {
            w.put("reference", r);
        }
        w.put("physics_modifiers", &self.physics_modifiers);
        w.put("reset_ids", &self.reset_ids);
    }

    /// Restores [`Managers::save_episodes`] into managers built from the same config and env
    /// count (another one is an error naming the first key that does not fit).
    pub fn load_episodes(&mut self, r: &mut SnapshotReader) -> Result<()> {
        r.get("state", &mut self.state)?;
        if let Some(c) = &mut self.command {
            r.get("command", c)?;
        }
        r.get("event", &mut self.event)?;
        r.get("termination", &mut self.termination)?;
        r.get("reward", &mut self.reward)?;
        r.get("metrics", &mut self.metrics)?;
        r.get("observation", &mut self.observation)?;
        if let Some(x) = &mut self.reference {
            r.get("reference", x)?;
        }
        r.get("physics_modifiers", &mut self.physics_modifiers)?;
        // As many as reset in the last step.
        let n = self.state.num_envs;
        let ids = r.u64s("reset_ids", None)?;
        if let Some(&e) = ids.iter().find(|&&e| e as usize >= n) {
            return Err(r.error("reset_ids", format!("env {e} of {n}")));
        }
        self.reset_ids.clear();
        self.reset_ids.extend(ids.iter().map(|&e| e as usize));
        Ok(())
    }

    pub fn reset_ids(&self) -> &[usize] {
        &self.reset_ids
    }

    /// The reset state of `ids`: for envs with a reference (and `reset_from_reference`) the
    /// reference state of their assigned clip at their start time -- the same assignment the
    /// episode then follows; otherwise root at `(0, 0, default_root_height)`, upright, at rest,
    /// joints at `q0`.
    fn fill_reset_state(&mut self) {
        let s = &mut self.reset_state;
        let h = self.robot.default_root_height;
        s.root_pos.clear();
        s.root_quat.clear();
        s.root_lin_vel.clear();
        s.root_ang_vel.clear();
        s.joint_pos.clear();
        s.joint_vel.clear();
        for &e in &self.reset_ids {
            if let Some(r) = &self.reference
                && r.resets_from_reference(e)
            {
                r.push_reset_state(e, s);
                continue;
            }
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
        if let Some(r) = &self.reference
            && r.buffer().is_none()
        {
            tracing::warn!(
                "the config has a [reference] section but no dataset was attached \
                 (Managers::with_reference): every env runs without reference"
            );
        }
        self.reset_ids.clear();
        self.reset_ids.extend(0..self.state.num_envs);
        self.reset_envs(physics, comps)?;
        if let Some(r) = &mut self.reference {
            r.override_commands(&mut self.state);
            r.compute(&mut self.state, comps);
        }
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
            self.metrics.reset(&ids);
            self.termination.reset(&ids);
            self.curriculum.update(
                &mut self.state,
                &ids,
                self.reward.episode_means(),
                self.reward.episode_means_normalized(),
            );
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
            // One draw per env, before the reset state is built from it.
            if let Some(r) = &mut self.reference {
                r.assign(&ids, &self.state.episode.terminated);
            }
            self.reset_ids = ids;
            self.fill_reset_state();
            physics.reset_worlds(&self.reset_ids, &self.reset_state, comps)?;
            if let Some(r) = &mut self.reference {
                r.begin_episodes(&self.reset_ids, comps, &mut self.state);
            }
            let ids = &self.reset_ids;
            self.state.reset_envs(ids, &comps.joints.vel);
            self.action.reset(ids, &mut self.state, comps);
            self.observation.reset(ids);
            self.physics_modifiers.reset(ids);
            // No stale reference velocity survives into an episode without reference (the
            // command manager, if any, draws a fresh command right after).
            for &e in ids {
                self.state.commands.vel[3 * e..3 * e + 3].fill(0.0);
            }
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
                Stage::PhysicsModifiers => {
                    self.physics_modifiers
                        .apply(&self.state, &self.robot, self.dt, comps)
                }
                Stage::Physics => physics.step(comps),
                Stage::Counters => {
                    self.state.update_counters(
                        &comps.joints.vel,
                        &comps.contacts.foot_contact,
                        self.dt,
                    );
                    if let Some(r) = &mut self.reference {
                        r.advance(&mut self.state);
                    }
                }
                Stage::Terminations => {
                    self.termination
                        .compute(&Self::ctx(&self.state, &self.robot, comps, self.dt));
                    self.termination.write(&mut self.state);
                }
                Stage::Rewards => {
                    let ctx = Self::ctx(&self.state, &self.robot, comps, self.dt);
                    self.reward.compute(&ctx, self.reference.is_some());
                    self.metrics.compute(&ctx, self.reference.is_some());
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
                    if let Some(r) = &self.reference {
                        r.override_commands(&mut self.state);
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
                    if let Some(r) = &mut self.reference {
                        r.compute(&mut self.state, comps);
                    }
                    self.observation
                        .compute(&Self::ctx(&self.state, &self.robot, comps, self.dt));
                }
            }
        }
        Ok(())
    }
}
