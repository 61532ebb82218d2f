//! [`ManagerBasedRlEnv`]: the managers of `gbc-managers` scheduled over a batched physics
//! backend, seen by the trainer only through [`gbc_core::vec_env::VecEnv`] (Isaac Lab's
//! `ManagerBasedRLEnv` wrapped by rsl_rl's `RslRlVecEnvWrapper`).
//!
//! The env owns the component arrays; the managers read and write them in the step order
//! written down once in [`gbc_managers::schedule::STEP_ORDER`]. Tensors are made only at the
//! boundary to the trainer (one copy of each observation group per step).

pub mod config;

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend};
use gbc_core::reference::ReferenceDataset;
use gbc_core::robot::Robot;
use gbc_core::snapshot::{Snapshot, SnapshotReader, SnapshotWriter};
use gbc_core::vec_env::{
    Extras, ObsGroupSpec, ObservationSpec, Observations, ReferenceObservation, StepResult, VecEnv,
};
use gbc_core::{CoreError, Result};
use gbc_managers::{Managers, ManagersCfg, RobotInfo, TermRegistry};
use tch::{Device, Kind, Tensor};

pub use config::{BackendKind, BaseKind, EnvCfg};

/// Wall-clock split of the env's steps, for the benchmark.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTimers {
    pub steps: u64,
    pub total: Duration,
    pub physics: Duration,
}

/// A backend that also times its `step` calls (the physics share of the env step).
struct Timed {
    inner: Box<dyn PhysicsBackend>,
    physics: Duration,
}

impl PhysicsBackend for Timed {
    fn build(
        _: &gbc_core::robot::RobotModel,
        _: &[DofDrive],
        _: &gbc_core::physics::PhysicsOptions,
        _: usize,
    ) -> Result<Self> {
        Err(CoreError::Invalid {
            context: "env".into(),
            message: "Timed wraps a built backend".into(),
        })
    }
    fn num_worlds(&self) -> usize {
        self.inner.num_worlds()
    }
    fn num_dofs(&self) -> usize {
        self.inner.num_dofs()
    }
    fn num_links(&self) -> usize {
        self.inner.num_links()
    }
    fn options(&self) -> &gbc_core::physics::PhysicsOptions {
        self.inner.options()
    }
    fn new_components(&self) -> Components {
        self.inner.new_components()
    }
    fn step(&mut self, comps: &mut Components) {
        let t = Instant::now();
        self.inner.step(comps);
        self.physics += t.elapsed();
    }
    fn reset_worlds(
        &mut self,
        ids: &[usize],
        state: &gbc_core::physics::RobotStateBatch,
        comps: &mut Components,
    ) -> Result<()> {
        self.inner.reset_worlds(ids, state, comps)
    }
    fn write_outputs(&self, comps: &mut Components) {
        self.inner.write_outputs(comps)
    }
    fn can_save_worlds(&self) -> bool {
        self.inner.can_save_worlds()
    }
    fn save_worlds(&self, w: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_worlds(w)
    }
    fn load_worlds(&mut self, r: &mut SnapshotReader, comps: &Components) -> Result<()> {
        self.inner.load_worlds(r, comps)
    }
}

/// The vectorized manager-based RL environment.
pub struct ManagerBasedRlEnv {
    physics: Timed,
    comps: Components,
    managers: Managers,
    device: Device,
    pool: Option<rayon::ThreadPool>,
    actions: Vec<f32>,
    timers: StepTimers,
    /// The robot's left-right map in the terms' index spaces (`None`: the robot has none).
    mirror: Option<gbc_managers::term::Mirror>,
    /// SplitMix64 state of the AMP reference draws.
    amp_rng: u64,
}

impl ManagerBasedRlEnv {
    /// Builds `cfg.num_envs` worlds of `robot` with the PD gains of its `robot.toml` and the
    /// managers of `managers_cfg` (terms looked up in `registry`), following the clips of
    /// `reference` when the managers have a `[reference]` section. `source` is the config file
    /// errors name.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        robot: &Robot,
        cfg: &EnvCfg,
        managers_cfg: &ManagersCfg,
        registry: &TermRegistry,
        reference: Option<Arc<ReferenceDataset>>,
        seed: u64,
        device: Device,
        source: &Path,
    ) -> Result<Self> {
        if cfg.num_envs == 0 {
            return Err(CoreError::Config {
                path: source.to_path_buf(),
                field: "env.num_envs".into(),
                message: "must be >= 1".into(),
            });
        }
        let options = cfg.physics_options(robot);
        options.validate(&format!("{}: env", source.display()))?;
        let drives = DofDrive::from_description(&robot.resolved);
        let pool = (cfg.threads > 0)
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(cfg.threads)
                    .build()
            })
            .transpose()
            .map_err(|e| CoreError::Invalid {
                context: "env.threads".into(),
                message: e.to_string(),
            })?;
        let build = || -> Result<Box<dyn PhysicsBackend>> {
            crate::physics::build_backend(
                cfg.backend,
                &robot.model,
                &drives,
                &options,
                cfg.num_envs,
            )?
            .ok_or_else(|| CoreError::Config {
                path: source.to_path_buf(),
                field: "env.backend".into(),
                message: crate::physics::NO_MUJOCO.into(),
            })
        };
        let inner = match &pool {
            Some(p) => p.install(build)?,
            None => build()?,
        };
        let physics = Timed {
            inner,
            physics: Duration::ZERO,
        };
        let comps = physics.new_components();
        let control_dt = options.control_dt() as f32;
        let mut managers = Managers::build(
            managers_cfg,
            registry,
            RobotInfo::from_robot(robot),
            cfg.num_envs,
            control_dt,
            seed,
            source,
        )?;
        match (reference, managers_cfg.reference.is_some()) {
            (Some(d), true) => {
                check_dataset_robot(&d, robot)?;
                managers = managers.with_reference(d)?;
            }
            (None, true) => {
                return Err(CoreError::Config {
                    path: source.to_path_buf(),
                    field: "managers.reference".into(),
                    message: "the managers follow a reference but no dataset was given".into(),
                });
            }
            (Some(_), false) => {
                return Err(CoreError::Config {
                    path: source.to_path_buf(),
                    field: "managers.reference".into(),
                    message: "a dataset was given but the managers have no [reference] section"
                        .into(),
                });
            }
            (None, false) => {}
        }
        let a = managers.action.dim();
        let mirror = gbc_core::reference::signals::Symmetry::from_resolved(&robot.resolved)
            .ok()
            .and_then(|sym| gbc_managers::term::Mirror::new(&sym, &managers.robot.feet));
        Ok(ManagerBasedRlEnv {
            mirror,
            amp_rng: seed ^ 0xa3b1_95c4_7f0d_2e61,
            physics,
            comps,
            managers,
            device,
            pool,
            actions: vec![0.0; cfg.num_envs * a],
            timers: StepTimers::default(),
        })
    }

    pub fn managers(&self) -> &Managers {
        &self.managers
    }

    pub fn managers_mut(&mut self) -> &mut Managers {
        &mut self.managers
    }

    pub fn components(&self) -> &Components {
        &self.comps
    }

    pub fn timers(&self) -> StepTimers {
        StepTimers {
            physics: self.physics.physics,
            ..self.timers
        }
    }

    pub fn reset_timers(&mut self) {
        self.timers = StepTimers::default();
        self.physics.physics = Duration::ZERO;
    }

    fn tensor(&self, data: &[f32], cols: usize) -> Tensor {
        let n = self.managers.state.num_envs as i64;
        Tensor::from_slice(data)
            .view([n, cols as i64])
            .to_device(self.device)
    }

    fn observations(&self) -> Observations {
        let groups = self
            .managers
            .observation
            .groups()
            .iter()
            .map(|g| (g.name.clone(), self.tensor(g.buffer(), g.dim())))
            .collect();
        let reference = match (self.managers.reference_dim(), self.managers.reference_obs()) {
            (Some(dim), Some(obs)) => {
                let mask: Vec<f32> = self
                    .managers
                    .reference_mask()
                    .iter()
                    .map(|&m| f32::from(u8::from(m)))
                    .collect();
                Some(ReferenceObservation {
                    obs: self.tensor(obs, dim),
                    mask: Tensor::from_slice(&mask).to_device(self.device),
                })
            }
            _ => None,
        };
        Observations::new(groups, reference)
    }

    fn flags(&self, v: &[bool]) -> Tensor {
        let b: Vec<u8> = v.iter().map(|&x| u8::from(x)).collect();
        Tensor::from_slice(&b)
            .to_kind(Kind::Bool)
            .to_device(self.device)
    }

    fn extras(&self) -> Extras {
        self.managers
            .extras()
            .into_iter()
            .map(|(k, v)| (k, v as f64))
            .collect()
    }

    fn run<T>(&mut self, f: impl FnOnce(&mut Self) -> T + Send) -> T
    where
        T: Send,
    {
        match self.pool.take() {
            Some(pool) => {
                let out = pool.install(|| f(self));
                self.pool = Some(pool);
                out
            }
            None => f(self),
        }
    }
}

impl VecEnv for ManagerBasedRlEnv {
    fn num_envs(&self) -> usize {
        self.managers.state.num_envs
    }

    fn num_actions(&self) -> usize {
        self.managers.action.dim()
    }

    fn observation_spec(&self) -> ObservationSpec {
        ObservationSpec {
            groups: self
                .managers
                .observation
                .groups()
                .iter()
                .map(|g| ObsGroupSpec {
                    name: g.name.clone(),
                    dim: g.dim(),
                })
                .collect(),
            reference_dim: self.managers.reference_dim(),
        }
    }

    fn max_episode_length(&self) -> Option<usize> {
        Some(self.managers.state.episode.max_length as usize)
    }

    fn state_dict(&self) -> Vec<(String, Vec<f64>)> {
        self.managers.state_dict()
    }

    fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Vec<f64>>,
    ) -> Result<()> {
        self.managers.load_state_dict(state)
    }

    /// `physics.*` (the backend's worlds), `components.*`, `managers.*`, `amp_rng`.
    fn can_save_episodes(&self) -> bool {
        self.physics.can_save_worlds()
    }

    fn save_episodes(&self) -> Result<Option<Snapshot>> {
        if !self.physics.can_save_worlds() {
            return Ok(None);
        }
        let mut snap = Snapshot::new();
        self.physics.save_worlds(&mut snap.writer("physics"))?;
        snap.writer("components").put("", &self.comps);
        self.managers.save_episodes(&mut snap.writer("managers"));
        snap.writer("").u64s("amp_rng", &[self.amp_rng]);
        Ok(Some(snap))
    }

    fn load_episodes(&mut self, mut snap: Snapshot) -> Result<Observations> {
        // The components first: the MuJoCo worlds read their physical parameters from them.
        snap.reader("components").get("", &mut self.comps)?;
        let comps = &self.comps;
        let physics = &mut self.physics;
        let mut r = snap.reader("physics");
        match self.pool.as_ref() {
            Some(p) => p.install(|| physics.load_worlds(&mut r, comps))?,
            None => physics.load_worlds(&mut r, comps)?,
        }
        self.managers.load_episodes(&mut snap.reader("managers"))?;
        self.amp_rng = snap.reader("").u64s("amp_rng", Some(1))?[0];
        snap.finish()?;
        Ok(self.observations())
    }

    fn amp_dim(&self) -> Option<usize> {
        Some(gbc_managers::amp::dim(self.managers.robot.num_dofs()))
    }

    fn amp_states(&self) -> Option<Tensor> {
        let w = gbc_managers::amp::dim(self.managers.robot.num_dofs());
        let mut out = vec![0.0; self.num_envs() * w];
        gbc_managers::amp::agent_states(&self.comps, &self.managers.robot, &mut out);
        Some(self.tensor(&out, w))
    }

    /// Needs the reference dataset (imitation tasks).
    fn amp_reference(&mut self, n: usize) -> Option<Tensor> {
        let buf = self.managers.reference.as_ref()?.buffer()?;
        let w = gbc_managers::amp::dim(self.managers.robot.num_dofs());
        let mut state = self.amp_rng;
        let mut uniform = || {
            // SplitMix64.
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut out = Vec::new();
        gbc_managers::amp::reference_pairs(
            buf,
            &self.managers.robot,
            self.managers.dt,
            n,
            &mut uniform,
            &mut out,
        );
        self.amp_rng = state;
        Some(
            Tensor::from_slice(&out)
                .view([n as i64, 2 * w as i64])
                .to_device(self.device),
        )
    }

    /// Every group's and the reference stream's map from their terms' mirrors; the actions
    /// (joint-position targets over all DoFs) mirror like the DoFs.
    fn symmetry(&self) -> Option<gbc_core::vec_env::SymmetrySpec> {
        let m = self.mirror.as_ref()?;
        let groups = self
            .managers
            .observation
            .groups()
            .iter()
            .map(|g| Some((g.name.clone(), g.mirror_map(m)?)))
            .collect::<Option<Vec<_>>>()?;
        let reference = match &self.managers.reference {
            Some(r) => Some(r.mirror_map(m)?),
            None => None,
        };
        if self.managers.action.dim() != m.dof_src.len() {
            return None;
        }
        Some(gbc_core::vec_env::SymmetrySpec {
            groups,
            reference,
            actions: gbc_core::vec_env::MirrorMap {
                src: m.dof_src.clone(),
                sign: m.dof_sign.clone(),
            },
        })
    }

    fn reset(&mut self) -> Result<Observations> {
        self.run(|env| env.managers.reset_all(&mut env.physics, &mut env.comps))?;
        Ok(self.observations())
    }

    fn step(&mut self, actions: &Tensor) -> Result<StepResult> {
        let (n, a) = (self.num_envs() as i64, self.num_actions() as i64);
        if actions.size() != [n, a] {
            return Err(CoreError::Invalid {
                context: "env.step".into(),
                message: format!("actions of shape {:?}, expected [{n}, {a}]", actions.size()),
            });
        }
        let start = Instant::now();
        let flat = actions
            .detach()
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous()
            .view([-1]);
        flat.copy_data(&mut self.actions, (n * a) as usize);
        let actions = std::mem::take(&mut self.actions);
        let res = self.run(|env| {
            env.managers
                .step(&actions, &mut env.physics, &mut env.comps)
        });
        self.actions = actions;
        res?;
        let out = StepResult {
            obs: self.observations(),
            rewards: Tensor::from_slice(self.managers.reward.reward()).to_device(self.device),
            terminated: self.flags(self.managers.termination.terminated()),
            truncated: self.flags(self.managers.termination.truncated()),
            extras: self.extras(),
        };
        self.timers.steps += 1;
        self.timers.total += start.elapsed();
        Ok(out)
    }
}

/// The dataset must be for this robot: same DoFs in the same order, and the same links.
fn check_dataset_robot(d: &ReferenceDataset, robot: &Robot) -> Result<()> {
    let m = &d.manifest;
    let dofs: Vec<String> = robot
        .model
        .dof_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    let links: Vec<String> = robot.model.links.iter().map(|l| l.name.clone()).collect();
    let bad = |field: &str, what: String| CoreError::Config {
        path: d.dir.join(gbc_core::reference::MANIFEST_FILE),
        field: field.into(),
        message: what,
    };
    if m.dof_names != dofs {
        return Err(bad(
            "dof_names",
            format!(
                "the dataset (robot `{}`) has DoFs {:?}, robot `{}` has {:?}",
                m.robot, m.dof_names, robot.desc.name, dofs
            ),
        ));
    }
    if m.link_names != links {
        return Err(bad(
            "link_names",
            format!(
                "the dataset's links differ from robot `{}`'s ({} vs {})",
                robot.desc.name,
                m.link_names.len(),
                links.len()
            ),
        ));
    }
    Ok(())
}
