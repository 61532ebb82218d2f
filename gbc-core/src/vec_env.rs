//! The `VecEnv` trait the trainer consumes.
//!
//! One `VecEnv` is a batch of `N` environments stepped together (thousands of humanoid worlds in
//! the real task, a point mass in the trainer's tests). Everything crosses the trait as batched
//! tch tensors on the CPU, `f32`, with the environment index as the leading dimension, so the
//! environment can write its observation buffers in place and the trainer never sees per-env
//! copies.
//!
//! Conventions (the ones of Isaac Lab's `ManagerBasedRLEnv` and rsl_rl's `VecEnv`):
//! - **Buffers.** The tensors `reset` and `step` return may be views of the environment's own
//!   buffers, overwritten in place by the next `step`/`reset`; a consumer that keeps them across
//!   that call copies them first (the trainer's rollout storage does).
//! - **Auto-reset.** `step` resets every environment whose episode ended and returns the first
//!   observation of its *new* episode. The reward, `terminated` and `truncated` of that step belong
//!   to the episode that just ended.
//! - **Termination vs time-out.** `terminated` marks a true terminal state (fall, failure): the
//!   value of what follows is zero. `truncated` marks an episode cut by the time limit: the state
//!   had a future, so the trainer bootstraps it (rsl_rl adds `gamma * V` to the reward). An
//!   environment may set both; then termination wins.
//! - **Observation groups.** Each group is one tensor `[N, D_group]`: `policy` is what the actor
//!   sees, `critic` the (possibly privileged) observation of the critic. A trainer falls back to
//!   `policy` when there is no `critic` group.
//! - **Reference stream.** The GBC MMTransformer reads the reference motion as a second token
//!   stream. `reference` carries it as `[N, D_ref]` with a per-env availability `mask` `[N]`
//!   (bool); where the mask is false the reference rows are meaningless (zero by convention).

use std::collections::BTreeMap;

use tch::{Kind, Tensor};

use crate::{CoreError, Result};

/// Name of the actor's observation group.
pub const POLICY_GROUP: &str = "policy";
/// Name of the critic's observation group (falls back to [`POLICY_GROUP`] when absent).
pub const CRITIC_GROUP: &str = "critic";

/// Shape of one observation group.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObsGroupSpec {
    pub name: String,
    /// Width `D` of the group's `[N, D]` tensor.
    pub dim: usize,
}

/// What an environment observes: its groups and, optionally, the reference stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObservationSpec {
    pub groups: Vec<ObsGroupSpec>,
    /// Width of the reference observation, `None` when the environment has no reference stream.
    pub reference_dim: Option<usize>,
}

impl ObservationSpec {
    pub fn group_dim(&self, name: &str) -> Option<usize> {
        self.groups.iter().find(|g| g.name == name).map(|g| g.dim)
    }
}

/// The reference-observation stream with its per-environment availability.
#[derive(Debug)]
pub struct ReferenceObservation {
    /// `[N, D_ref]` f32.
    pub obs: Tensor,
    /// `[N]` bool: true where the environment has a reference this step.
    pub mask: Tensor,
}

impl ReferenceObservation {
    pub fn shallow_clone(&self) -> Self {
        Self {
            obs: self.obs.shallow_clone(),
            mask: self.mask.shallow_clone(),
        }
    }
}

/// One batch of observations: named groups (in the order of the [`ObservationSpec`]) and the
/// optional reference stream. The batch dimension may be the number of environments or, inside
/// the trainer, a mini-batch of stored transitions.
#[derive(Debug)]
pub struct Observations {
    pub groups: Vec<(String, Tensor)>,
    pub reference: Option<ReferenceObservation>,
}

impl Observations {
    pub fn new(groups: Vec<(String, Tensor)>, reference: Option<ReferenceObservation>) -> Self {
        Self { groups, reference }
    }

    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.groups.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }

    /// The group `name`, or an error naming it.
    pub fn require(&self, name: &str) -> Result<&Tensor> {
        self.get(name).ok_or_else(|| CoreError::Invalid {
            context: "observations".into(),
            message: format!(
                "no observation group `{name}` (have: {})",
                self.groups
                    .iter()
                    .map(|(n, _)| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
    }

    /// The critic's group: `critic` when present, else `policy`.
    pub fn critic_group_name(&self) -> &str {
        if self.get(CRITIC_GROUP).is_some() {
            CRITIC_GROUP
        } else {
            POLICY_GROUP
        }
    }

    /// Leading (batch) dimension, taken from the first group.
    pub fn batch_size(&self) -> i64 {
        self.groups.first().map(|(_, t)| t.size()[0]).unwrap_or(0)
    }

    /// A view sharing storage with `self` (no copy).
    pub fn shallow_clone(&self) -> Self {
        self.map_rows(Tensor::shallow_clone)
    }

    /// `f` applied to every group and to the reference stream (observations and mask).
    fn map_rows(&self, f: impl Fn(&Tensor) -> Tensor) -> Self {
        Self {
            groups: self.groups.iter().map(|(n, t)| (n.clone(), f(t))).collect(),
            reference: self.reference.as_ref().map(|r| ReferenceObservation {
                obs: f(&r.obs),
                mask: f(&r.mask),
            }),
        }
    }

    /// Rows `index` (a 1-D int64 tensor) of every group and of the reference stream.
    pub fn index_select(&self, index: &Tensor) -> Self {
        self.map_rows(|t| t.index_select(0, index))
    }

    /// Rows `start .. start + len` of every group and of the reference stream (views, no copy).
    pub fn narrow(&self, start: i64, len: i64) -> Self {
        self.map_rows(|t| t.narrow(0, start, len))
    }

    /// `self`'s rows followed by `other`'s (same groups in the same order, both with or both
    /// without a reference stream).
    pub fn cat_rows(&self, other: &Observations) -> Result<Self> {
        let bad = |message: String| CoreError::Invalid {
            context: "observations".into(),
            message,
        };
        if self.groups.len() != other.groups.len() {
            return Err(bad(format!(
                "cannot stack {} groups on {}",
                other.groups.len(),
                self.groups.len()
            )));
        }
        let mut groups = Vec::with_capacity(self.groups.len());
        for ((n, a), (m, b)) in self.groups.iter().zip(&other.groups) {
            if n != m {
                return Err(bad(format!("cannot stack group `{m}` on `{n}`")));
            }
            groups.push((n.clone(), Tensor::cat(&[a, b], 0)));
        }
        let reference = match (&self.reference, &other.reference) {
            (None, None) => None,
            (Some(a), Some(b)) => Some(ReferenceObservation {
                obs: Tensor::cat(&[&a.obs, &b.obs], 0),
                mask: Tensor::cat(&[&a.mask, &b.mask], 0),
            }),
            _ => return Err(bad("only one side has a reference stream".into())),
        };
        Ok(Self { groups, reference })
    }

    /// Checks every group (and the reference) for NaN/inf, so a bad environment fails loudly
    /// instead of poisoning the normalizer and the networks.
    pub fn check_finite(&self, context: &str) -> Result<()> {
        for (name, t) in &self.groups {
            check_finite(t, &format!("{context}: observation group `{name}`"))?;
        }
        if let Some(r) = &self.reference {
            check_finite(&r.obs, &format!("{context}: reference observation"))?;
        }
        Ok(())
    }
}

/// Errors when `t` holds a NaN or an infinity.
pub fn check_finite(t: &Tensor, context: &str) -> Result<()> {
    let bad = t.isfinite().logical_not().sum(Kind::Int64).int64_value(&[]);
    if bad > 0 {
        return Err(CoreError::Invalid {
            context: context.to_string(),
            message: format!("{bad} non-finite value(s)"),
        });
    }
    Ok(())
}

/// Scalars the environment reports per step for logging: per-term reward means, curriculum
/// levels, episode statistics. Keys are free-form paths such as `reward/tracking_lin_vel`.
pub type Extras = BTreeMap<String, f64>;

/// What one call to [`VecEnv::step`] returns.
#[derive(Debug)]
pub struct StepResult {
    /// Observations after the step (after auto-reset for the environments that finished).
    pub obs: Observations,
    /// `[N]` f32 reward of the transition.
    pub rewards: Tensor,
    /// `[N]` bool: the episode ended in a true terminal state (no bootstrapping).
    pub terminated: Tensor,
    /// `[N]` bool: the episode was cut by the time limit (bootstrapped by the trainer).
    pub truncated: Tensor,
    pub extras: Extras,
}

/// A batch of environments stepped together. See the module documentation for the conventions.
pub trait VecEnv {
    /// Number of environments `N`.
    fn num_envs(&self) -> usize;
    /// Width of the action `[N, A]`.
    fn num_actions(&self) -> usize;
    fn observation_spec(&self) -> ObservationSpec;
    /// Episode length limit in steps (time-out), if any.
    fn max_episode_length(&self) -> Option<usize>;
    /// Resets every environment and returns the first observations.
    fn reset(&mut self) -> Result<Observations>;
    /// Applies `actions` (`[N, A]` f32) and advances one control step.
    fn step(&mut self, actions: &Tensor) -> Result<StepResult>;
    /// The left-right mirror of observations and actions (for the symmetry loss), when every
    /// term of every group can be mirrored.
    fn symmetry(&self) -> Option<SymmetrySpec> {
        None
    }
    /// AMP: the width of one motion-prior state, when the environment provides them.
    fn amp_dim(&self) -> Option<usize> {
        None
    }
    /// AMP: `[N, amp_dim]` features of the current states (after [`VecEnv::step`]: of
    /// `s_t+1`, or of the new episode's first state for the envs that reset in that step).
    fn amp_states(&self) -> Option<Tensor> {
        None
    }
    /// AMP: `[n, 2 amp_dim]` reference transitions `(s, s')` one control step apart.
    fn amp_reference(&mut self, n: usize) -> Option<Tensor> {
        let _ = n;
        None
    }
    /// The training state of the environment that outlives an episode and that a checkpoint
    /// carries so a resumed run goes on where it stopped: curriculum levels (which also drive
    /// the physics modifiers, e.g. the toddler assist), the curriculum terms' counters and the
    /// global step. The episodes themselves are [`VecEnv::save_episodes`].
    fn state_dict(&self) -> Vec<(String, Vec<f64>)> {
        Vec::new()
    }
    /// Exact resume: everything the environments carry into the next step (the worlds
    /// mid-episode, observation histories, timers, random streams). `None`: this environment
    /// cannot, and a resumed run starts fresh episodes.
    fn save_episodes(&self) -> Result<Option<crate::snapshot::Snapshot>> {
        Ok(None)
    }
    /// Whether [`VecEnv::save_episodes`] gives `Some` (cheap; false by default).
    fn can_save_episodes(&self) -> bool {
        false
    }
    /// Restores [`VecEnv::save_episodes`] into an environment built from the same config and
    /// returns the current observations (those the last step returned), so the next step
    /// continues bit for bit. On an error the environments may be partly restored: reset them.
    fn load_episodes(&mut self, snapshot: crate::snapshot::Snapshot) -> Result<Observations> {
        let _ = snapshot;
        Err(CoreError::Invalid {
            context: "episode".into(),
            message: "this environment cannot restore episodes".into(),
        })
    }
    /// Restores [`VecEnv::state_dict`]; an entry it does not know, or a missing one, is an
    /// error naming it (nothing is changed then).
    fn load_state_dict(
        &mut self,
        state: &std::collections::BTreeMap<String, Vec<f64>>,
    ) -> Result<()> {
        match state.keys().next() {
            None => Ok(()),
            Some(k) => Err(CoreError::Invalid {
                context: format!("env.{k}"),
                message: "this environment keeps no such state".into(),
            }),
        }
    }
}

/// A column permutation with sign flips: `mirrored[i] = sign[i] * x[src[i]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct MirrorMap {
    pub src: Vec<usize>,
    pub sign: Vec<f32>,
}

impl MirrorMap {
    pub fn identity(n: usize) -> Self {
        Self {
            src: (0..n).collect(),
            sign: vec![1.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.src.len()
    }

    pub fn is_empty(&self) -> bool {
        self.src.is_empty()
    }

    /// `[B, W]` -> its mirror (same device and dtype).
    pub fn apply(&self, x: &Tensor) -> Tensor {
        let idx = Tensor::from_slice(&self.src.iter().map(|&i| i as i64).collect::<Vec<_>>())
            .to_device(x.device());
        let sign = Tensor::from_slice(&self.sign)
            .to_device(x.device())
            .to_kind(x.kind());
        x.index_select(1, &idx) * sign
    }
}

/// How an environment's observations and actions mirror left to right (the robot's symmetry
/// map applied term by term).
#[derive(Clone, Debug, PartialEq)]
pub struct SymmetrySpec {
    /// One map per observation group (every group of [`ObservationSpec::groups`]).
    pub groups: Vec<(String, MirrorMap)>,
    /// The reference stream's map (its mask is unchanged by mirroring).
    pub reference: Option<MirrorMap>,
    pub actions: MirrorMap,
}

impl SymmetrySpec {
    /// The mirrored batch: every group and the reference stream mapped, masks kept.
    pub fn mirror_observations(&self, obs: &Observations) -> Result<Observations> {
        let mut groups = Vec::with_capacity(obs.groups.len());
        for (name, x) in &obs.groups {
            let m = self
                .groups
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, m)| m)
                .ok_or_else(|| CoreError::Invalid {
                    context: "symmetry".into(),
                    message: format!("no mirror map for observation group `{name}`"),
                })?;
            groups.push((name.clone(), m.apply(x)));
        }
        let reference = match (&obs.reference, &self.reference) {
            (Some(r), Some(m)) => Some(ReferenceObservation {
                obs: m.apply(&r.obs),
                mask: r.mask.shallow_clone(),
            }),
            (None, _) => None,
            (Some(_), None) => {
                return Err(CoreError::Invalid {
                    context: "symmetry".into(),
                    message: "the batch has a reference stream but no mirror map for it".into(),
                });
            }
        };
        Ok(Observations::new(groups, reference))
    }
}
