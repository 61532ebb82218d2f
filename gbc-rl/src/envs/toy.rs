//! Batched point-mass environments with known optimal behaviour.
//!
//! [`PointMass`]: a point in the plane must reach a goal. Observation `policy = [p, g]` (4);
//! mirrored across the x axis, the task maps onto itself ([`VecEnv::symmetry`]).
//! The action `a` (2) is a velocity command; its norm is capped at 1 and the point moves
//! `p += step_size * a / max(|a|, 1)`. Reward `-|p' - g|` after the move. Episodes last
//! `episode_length` steps and end by time-out only (`truncated`), then start and goal are
//! redrawn uniformly in `[-arena, arena]^2`. Moving straight at full speed minimizes the distance
//! at every step at once, so the greedy policy `a = (g - p) / step_size` is optimal for any
//! discount, with return `-sum_{t=1..L} max(d0 - t * step_size, 0)` ([`optimal_return`]).
//!
//! [`PointMassTracking`]: the goal moves on a circle, `g_t = c + R (cos(phi + w t), sin(phi + w t))`.
//! Reward `-|p_{t+1} - g_{t+1}|`. `policy = [p, g_t]`; the reference stream carries the next two
//! goals `[g_{t+1}, g_{t+2}]` for the environments whose episode drew a reference (probability
//! `reference_fraction`), zeros with mask false for the others. With the reference the greedy
//! policy `a = (g_{t+1} - p) / step_size` tracks exactly; without it one can only chase `g_t`.

use gbc_core::snapshot::Snapshot;
use gbc_core::vec_env::{
    Extras, MirrorMap, ObsGroupSpec, ObservationSpec, Observations, POLICY_GROUP,
    ReferenceObservation, StepResult, SymmetrySpec, VecEnv,
};
use gbc_core::{CoreError, Result};
use tch::{Device, Kind, Tensor};

use crate::rng::TrainerRng;

/// Settings shared by both point-mass environments.
#[derive(Debug, Clone)]
pub struct PointMassConfig {
    pub num_envs: usize,
    /// Steps per episode (time-out). Default 32.
    pub episode_length: usize,
    /// Largest displacement per step. Default 0.1.
    pub step_size: f64,
    /// Start and goal (or circle centre) are drawn in `[-arena, arena]^2`. Default 1.0.
    pub arena: f64,
    pub seed: u64,
    /// [`PointMassTracking`] only: probability that an episode has a reference. Default 0.5.
    pub reference_fraction: f64,
}

impl Default for PointMassConfig {
    fn default() -> Self {
        Self {
            num_envs: 256,
            episode_length: 32,
            step_size: 0.1,
            arena: 1.0,
            seed: 0,
            reference_fraction: 0.5,
        }
    }
}

/// Return of the optimal policy from initial distance `d0` (see the module docs).
pub fn optimal_return(d0: f64, step_size: f64, episode_length: usize) -> f64 {
    -(1..=episode_length)
        .map(|t| (d0 - t as f64 * step_size).max(0.0))
        .sum::<f64>()
}

fn check_actions(actions: &Tensor, n: usize) -> Result<()> {
    if actions.size() != [n as i64, 2] {
        return Err(CoreError::Invalid {
            context: "point mass".into(),
            message: format!("actions of shape {:?}, expected [{n}, 2]", actions.size()),
        });
    }
    gbc_core::vec_env::check_finite(actions, "point mass: actions")
}

/// Velocity command capped to unit norm, times the step size.
fn displacement(actions: &Tensor, step_size: f64) -> Tensor {
    let a = actions.to_kind(Kind::Float);
    let norm = a.norm_scalaropt_dim(2.0, [1], true).clamp_min(1.0);
    a / norm * step_size
}

fn distance(a: &Tensor, b: &Tensor) -> Tensor {
    (a - b).norm_scalaropt_dim(2.0, [1], false)
}

/// Where `done` (`[N]` bool) is true take `fresh`, else keep `old` (rows).
fn select_rows(done: &Tensor, fresh: &Tensor, old: &Tensor) -> Tensor {
    let d = if old.dim() == 2 {
        done.unsqueeze(1)
    } else {
        done.shallow_clone()
    };
    fresh.where_self(&d, old)
}

/// See the module documentation.
pub struct PointMass {
    pub config: PointMassConfig,
    rng: TrainerRng,
    pos: Tensor,
    goal: Tensor,
    /// Steps taken in the current episode, `[N]` int64.
    t: Tensor,
    /// Distance at the start of the current episode, `[N]`.
    start_distance: Tensor,
}

impl PointMass {
    pub fn new(config: PointMassConfig) -> Self {
        let n = config.num_envs as i64;
        let mut env = Self {
            rng: TrainerRng::seed_from_u64(config.seed),
            pos: Tensor::zeros([n, 2], (Kind::Float, Device::Cpu)),
            goal: Tensor::zeros([n, 2], (Kind::Float, Device::Cpu)),
            t: Tensor::zeros([n], (Kind::Int64, Device::Cpu)),
            start_distance: Tensor::zeros([n], (Kind::Float, Device::Cpu)),
            config,
        };
        env.resample(&Tensor::ones([n], (Kind::Bool, Device::Cpu)));
        env
    }

    fn resample(&mut self, done: &Tensor) {
        let n = self.config.num_envs as i64;
        let a = self.config.arena;
        let p = self.rng.uniform_tensor(&[n, 2], -a, a);
        let g = self.rng.uniform_tensor(&[n, 2], -a, a);
        self.pos = select_rows(done, &p, &self.pos);
        self.goal = select_rows(done, &g, &self.goal);
        self.t = self.t.where_scalarother(&done.logical_not(), 0);
        let d = distance(&self.pos, &self.goal);
        self.start_distance = select_rows(done, &d, &self.start_distance);
    }

    fn observations(&self) -> Observations {
        Observations::new(
            vec![(
                POLICY_GROUP.to_string(),
                Tensor::cat(&[&self.pos, &self.goal], 1),
            )],
            None,
        )
    }

    /// `[N]` distance to the goal at the start of each current episode.
    pub fn start_distance(&self) -> &Tensor {
        &self.start_distance
    }

    /// The optimal (greedy) action read from a `policy` observation `[p, g]`.
    pub fn greedy_action(obs: &Observations, step_size: f64) -> Result<Tensor> {
        let x = obs.require(POLICY_GROUP)?;
        Ok((x.narrow(1, 2, 2) - x.narrow(1, 0, 2)) / step_size)
    }
}

impl VecEnv for PointMass {
    fn num_envs(&self) -> usize {
        self.config.num_envs
    }
    /// Mirroring across the x axis (`y -> -y` for the point, the goal and the action) maps
    /// the task onto itself.
    fn symmetry(&self) -> Option<SymmetrySpec> {
        Some(SymmetrySpec {
            groups: vec![(
                POLICY_GROUP.into(),
                MirrorMap {
                    src: vec![0, 1, 2, 3],
                    sign: vec![1.0, -1.0, 1.0, -1.0],
                },
            )],
            reference: None,
            actions: MirrorMap {
                src: vec![0, 1],
                sign: vec![1.0, -1.0],
            },
        })
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn observation_spec(&self) -> ObservationSpec {
        ObservationSpec {
            groups: vec![ObsGroupSpec {
                name: POLICY_GROUP.into(),
                dim: 4,
            }],
            reference_dim: None,
        }
    }
    fn max_episode_length(&self) -> Option<usize> {
        Some(self.config.episode_length)
    }
    fn reset(&mut self) -> Result<Observations> {
        let n = self.config.num_envs as i64;
        self.resample(&Tensor::ones([n], (Kind::Bool, Device::Cpu)));
        Ok(self.observations())
    }
    fn can_save_episodes(&self) -> bool {
        true
    }
    /// `rng`, `pos`, `goal`, `t`, `start_distance`.
    fn save_episodes(&self) -> Result<Option<Snapshot>> {
        save_state(
            &self.rng,
            &[
                ("pos", &self.pos),
                ("goal", &self.goal),
                ("t", &self.t),
                ("start_distance", &self.start_distance),
            ],
        )
        .map(Some)
    }
    fn load_episodes(&mut self, snap: Snapshot) -> Result<Observations> {
        load_state(
            snap,
            &mut self.rng,
            &mut [
                ("pos", &mut self.pos),
                ("goal", &mut self.goal),
                ("t", &mut self.t),
                ("start_distance", &mut self.start_distance),
            ],
        )?;
        Ok(self.observations())
    }
    fn step(&mut self, actions: &Tensor) -> Result<StepResult> {
        check_actions(actions, self.config.num_envs)?;
        let arena2 = 2.0 * self.config.arena;
        self.pos =
            (&self.pos + displacement(actions, self.config.step_size)).clamp(-arena2, arena2);
        let d = distance(&self.pos, &self.goal);
        let rewards = d.neg();
        self.t += 1;
        let truncated = self.t.ge(self.config.episode_length as i64);
        let terminated = truncated.zeros_like();
        let mut extras = Extras::new();
        extras.insert("distance".into(), d.mean(Kind::Float).double_value(&[]));
        self.resample(&truncated);
        Ok(StepResult {
            obs: self.observations(),
            rewards,
            terminated,
            truncated,
            extras,
        })
    }
}

/// See the module documentation.
pub struct PointMassTracking {
    pub config: PointMassConfig,
    /// Circle radius. Default 0.3.
    pub radius: f64,
    /// Largest angular speed (rad/step); each episode draws `w` in `[-max, max]`. Default 0.3.
    pub max_angular_speed: f64,
    rng: TrainerRng,
    pos: Tensor,
    centre: Tensor,
    phase: Tensor,
    omega: Tensor,
    has_reference: Tensor,
    t: Tensor,
}

impl PointMassTracking {
    pub fn new(config: PointMassConfig) -> Self {
        let n = config.num_envs as i64;
        let f = (Kind::Float, Device::Cpu);
        let mut env = Self {
            radius: 0.3,
            max_angular_speed: 0.3,
            rng: TrainerRng::seed_from_u64(config.seed),
            pos: Tensor::zeros([n, 2], f),
            centre: Tensor::zeros([n, 2], f),
            phase: Tensor::zeros([n], f),
            omega: Tensor::zeros([n], f),
            has_reference: Tensor::zeros([n], (Kind::Bool, Device::Cpu)),
            t: Tensor::zeros([n], (Kind::Int64, Device::Cpu)),
            config,
        };
        env.resample(&Tensor::ones([n], (Kind::Bool, Device::Cpu)));
        env
    }

    fn resample(&mut self, done: &Tensor) {
        let n = self.config.num_envs as i64;
        let a = self.config.arena;
        let w = self.max_angular_speed;
        let p = self.rng.uniform_tensor(&[n, 2], -a, a);
        let c = self.rng.uniform_tensor(&[n, 2], -a / 2.0, a / 2.0);
        let ph = self.rng.uniform_tensor(&[n], 0.0, std::f64::consts::TAU);
        let om = self.rng.uniform_tensor(&[n], -w, w);
        let has = self
            .rng
            .uniform_tensor(&[n], 0.0, 1.0)
            .lt(self.config.reference_fraction);
        self.pos = select_rows(done, &p, &self.pos);
        self.centre = select_rows(done, &c, &self.centre);
        self.phase = select_rows(done, &ph, &self.phase);
        self.omega = select_rows(done, &om, &self.omega);
        self.has_reference = select_rows(done, &has, &self.has_reference);
        self.t = self.t.where_scalarother(&done.logical_not(), 0);
    }

    /// `[N, 2]` goal `k` steps after the current step.
    fn goal_at(&self, k: i64) -> Tensor {
        let angle = &self.phase + &self.omega * (self.t.to_kind(Kind::Float) + k as f64);
        Tensor::stack(&[angle.cos(), angle.sin()], 1) * self.radius + &self.centre
    }

    fn observations(&self) -> Observations {
        let policy = Tensor::cat(&[&self.pos, &self.goal_at(0)], 1);
        let mask = self.has_reference.shallow_clone();
        let reference = Tensor::cat(&[self.goal_at(1), self.goal_at(2)], 1)
            * mask.to_kind(Kind::Float).unsqueeze(1);
        Observations::new(
            vec![(POLICY_GROUP.to_string(), policy)],
            Some(ReferenceObservation {
                obs: reference,
                mask,
            }),
        )
    }

    /// Greedy action: toward the next goal when the reference is there, else toward `g_t`.
    pub fn greedy_action(obs: &Observations, step_size: f64) -> Result<Tensor> {
        let x = obs.require(POLICY_GROUP)?;
        let r = obs.reference.as_ref().ok_or_else(|| CoreError::Invalid {
            context: "point mass tracking".into(),
            message: "no reference stream".into(),
        })?;
        let p = x.narrow(1, 0, 2);
        let target = select_rows(&r.mask, &r.obs.narrow(1, 0, 2), &x.narrow(1, 2, 2));
        Ok((target - p) / step_size)
    }
}

impl VecEnv for PointMassTracking {
    fn num_envs(&self) -> usize {
        self.config.num_envs
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn observation_spec(&self) -> ObservationSpec {
        ObservationSpec {
            groups: vec![ObsGroupSpec {
                name: POLICY_GROUP.into(),
                dim: 4,
            }],
            reference_dim: Some(4),
        }
    }
    fn max_episode_length(&self) -> Option<usize> {
        Some(self.config.episode_length)
    }
    fn reset(&mut self) -> Result<Observations> {
        let n = self.config.num_envs as i64;
        self.resample(&Tensor::ones([n], (Kind::Bool, Device::Cpu)));
        Ok(self.observations())
    }
    fn can_save_episodes(&self) -> bool {
        true
    }
    fn save_episodes(&self) -> Result<Option<Snapshot>> {
        save_state(
            &self.rng,
            &[
                ("pos", &self.pos),
                ("centre", &self.centre),
                ("phase", &self.phase),
                ("omega", &self.omega),
                ("has_reference", &self.has_reference),
                ("t", &self.t),
            ],
        )
        .map(Some)
    }
    fn load_episodes(&mut self, snap: Snapshot) -> Result<Observations> {
        load_state(
            snap,
            &mut self.rng,
            &mut [
                ("pos", &mut self.pos),
                ("centre", &mut self.centre),
                ("phase", &mut self.phase),
                ("omega", &mut self.omega),
                ("has_reference", &mut self.has_reference),
                ("t", &mut self.t),
            ],
        )?;
        Ok(self.observations())
    }
    fn step(&mut self, actions: &Tensor) -> Result<StepResult> {
        check_actions(actions, self.config.num_envs)?;
        let arena2 = 2.0 * self.config.arena;
        self.pos =
            (&self.pos + displacement(actions, self.config.step_size)).clamp(-arena2, arena2);
        let d = distance(&self.pos, &self.goal_at(1));
        let rewards = d.neg();
        self.t += 1;
        let truncated = self.t.ge(self.config.episode_length as i64);
        let terminated = truncated.zeros_like();
        let mut extras = Extras::new();
        extras.insert("distance".into(), d.mean(Kind::Float).double_value(&[]));
        extras.insert(
            "reference_fraction".into(),
            self.has_reference
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[]),
        );
        self.resample(&truncated);
        Ok(StepResult {
            obs: self.observations(),
            rewards,
            terminated,
            truncated,
            extras,
        })
    }
}

/// Mean undiscounted return of one full episode per environment under `policy`, starting from
/// `env.reset()`. Every episode has the same fixed length, so after `episode_length` steps each
/// environment has finished exactly one.
pub fn evaluate_episode<E: VecEnv>(
    env: &mut E,
    mut policy: impl FnMut(&Observations) -> Result<Tensor>,
) -> Result<f64> {
    let steps = env.max_episode_length().ok_or_else(|| CoreError::Invalid {
        context: "evaluate_episode".into(),
        message: "the environment has no fixed episode length".into(),
    })?;
    let mut obs = env.reset()?;
    let mut total = Tensor::zeros([env.num_envs() as i64], (Kind::Float, Device::Cpu));
    tch::no_grad(|| -> Result<()> {
        for _ in 0..steps {
            let a = policy(&obs)?;
            let s = env.step(&a)?;
            total += &s.rewards;
            obs = s.obs;
        }
        Ok(())
    })?;
    Ok(total.mean(Kind::Float).double_value(&[]))
}

/// Exact resume of a toy env: its random stream (`rng`) and its state tensors by name (f32 as
/// f32, int64 as u64 bit patterns, bool as u8).
fn save_state(rng: &TrainerRng, tensors: &[(&str, &Tensor)]) -> Result<Snapshot> {
    let mut snap = Snapshot::new();
    let mut w = snap.writer("");
    w.u64s("rng", &rng.state());
    for (name, t) in tensors {
        let t = t.contiguous().view([-1]);
        match t.kind() {
            Kind::Float => w.f32s(name, &Vec::<f32>::try_from(&t)?),
            Kind::Int64 => w.u64s(
                name,
                &Vec::<i64>::try_from(&t)?
                    .into_iter()
                    .map(|x| x as u64)
                    .collect::<Vec<_>>(),
            ),
            _ => w.bytes(name, &Vec::<u8>::try_from(&t.to_kind(Kind::Uint8))?),
        }
    }
    Ok(snap)
}

/// Restores [`save_state`] into tensors of the same shapes and kinds.
fn load_state(
    mut snap: Snapshot,
    rng: &mut TrainerRng,
    tensors: &mut [(&str, &mut Tensor)],
) -> Result<()> {
    let mut r = snap.reader("");
    let words = r.u64s("rng", Some(4))?;
    let restored_rng = TrainerRng::from_state([words[0], words[1], words[2], words[3]])
        .ok_or_else(|| r.error("rng", "all-zero random state"))?;
    let mut restored = Vec::with_capacity(tensors.len());
    for (name, t) in tensors.iter() {
        let (shape, n) = (t.size(), t.numel());
        let flat = match t.kind() {
            Kind::Float => Tensor::from_slice(&r.f32s(name, Some(n))?),
            Kind::Int64 => Tensor::from_slice(
                &r.u64s(name, Some(n))?
                    .into_iter()
                    .map(|x| x as i64)
                    .collect::<Vec<_>>(),
            ),
            k => Tensor::from_slice(&r.bytes(name, Some(n))?).to_kind(k),
        };
        restored.push(flat.view(shape.as_slice()));
    }
    snap.finish()?;
    *rng = restored_rng;
    for ((_, t), v) in tensors.iter_mut().zip(restored) {
        **t = v;
    }
    Ok(())
}
