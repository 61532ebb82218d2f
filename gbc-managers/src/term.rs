//! The term model: what a term reads ([`TermCtx`]), what it is built from ([`BuildCtx`]), and
//! the term traits. A term is a plain Rust type; it is computed for all envs at once into a
//! caller-owned output slice, so a manager's step allocates nothing.
//!
//! The traits take `&mut self` so a term may keep its own preallocated per-env buffers (and
//! clear them in `reset`); stateless terms simply ignore it.

use std::path::{Path, PathBuf};

use gbc_core::components::Components;
use gbc_core::snapshot::{SnapshotReader, SnapshotWriter};
use gbc_core::{CoreError, Result};
use regex::Regex;
use serde::de::DeserializeOwned;

use crate::components::{CurriculumState, EnvState, LevelId, RobotInfo};
use crate::rng::EnvRngs;

/// Read-only view of everything a reward, termination or observation term may use.
#[derive(Clone, Copy)]
pub struct TermCtx<'a> {
    pub comps: &'a Components,
    pub env: &'a EnvState,
    pub robot: &'a RobotInfo,
    /// Control step (s): physics dt times decimation.
    pub dt: f32,
}

impl TermCtx<'_> {
    pub fn num_envs(&self) -> usize {
        self.env.num_envs
    }
}

/// What a term constructor sees: sizes, the robot, the curriculum levels declared so far, the
/// run seed and where its config came from (for error messages).
pub struct BuildCtx<'a> {
    pub num_envs: usize,
    pub num_actions: usize,
    pub robot: &'a RobotInfo,
    pub curriculum: &'a mut CurriculumState,
    pub seed: u64,
    /// The config file.
    pub source: PathBuf,
    /// Dotted path of the term's table, e.g. `rewards[3]`.
    pub field: String,
    /// Reference keys the terms built so far read (the buffer fills only these and the root).
    pub reference_keys: crate::reference::RefKeySet,
    /// The action map `target = offset + scale * a` (terms that express joint targets as
    /// actions, e.g. `reference_action`).
    pub action_scale: f32,
    pub action_offset: Vec<f32>,
}

impl BuildCtx<'_> {
    /// A config error at `{field}.{sub}`.
    pub fn error(&self, sub: &str, message: impl Into<String>) -> CoreError {
        CoreError::Config {
            path: self.source.clone(),
            field: join_field(&self.field, sub),
            message: message.into(),
        }
    }

    /// Deserializes a term's `params` table into its typed (deny-unknown-fields) struct.
    pub fn params<P: DeserializeOwned>(&self, params: &toml::Table) -> Result<P> {
        parse_params(params, &self.source, &join_field(&self.field, "params"))
    }

    /// Per-env random streams for this term (salted by its config path).
    pub fn rngs(&self) -> EnvRngs {
        EnvRngs::new(self.num_envs, self.seed, &self.field)
    }

    /// DoF indices matching any of the full-match regexes `patterns` (all DoFs when empty).
    pub fn select_dofs(&self, patterns: &[String]) -> Result<Vec<usize>> {
        select(&self.robot.dof_names, patterns, "joint", &|m| {
            self.error("params.joints", m)
        })
    }

    /// Link indices matching any of the full-match regexes `patterns` (all links when empty).
    pub fn select_links(&self, patterns: &[String]) -> Result<Vec<usize>> {
        select(&self.robot.link_names, patterns, "link", &|m| {
            self.error("params.links", m)
        })
    }

    /// Declares that the term being built reads `key` of `EnvState::reference.frames`.
    pub fn use_reference_key(&mut self, key: crate::reference::RefKey) {
        self.reference_keys.insert(key);
    }

    /// A curriculum level declared by a curriculum term, by name.
    pub fn level(&self, name: &str) -> Result<LevelId> {
        self.curriculum.id(name).ok_or_else(|| {
            let names = self.curriculum.names();
            let hint = gbc_core::config::closest(name, names.iter().map(String::as_str))
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            self.error(
                "level",
                format!(
                    "no curriculum level `{name}`{hint}; declared: [{}]",
                    names.join(", ")
                ),
            )
        })
    }
}

fn join_field(a: &str, b: &str) -> String {
    match (a.is_empty(), b.is_empty()) {
        (true, _) => b.to_string(),
        (_, true) => a.to_string(),
        _ => format!("{a}.{b}"),
    }
}

/// Typed parse of a params table; errors name `file: field.key` with "did you mean".
pub fn parse_params<P: DeserializeOwned>(
    params: &toml::Table,
    source: &Path,
    field: &str,
) -> Result<P> {
    gbc_core::config::from_table(params.clone(), source).map_err(|e| match e {
        CoreError::Config {
            path,
            field: f,
            message,
        } => CoreError::Config {
            path,
            field: if f.is_empty() || f == "." {
                field.to_string()
            } else {
                join_field(field, &f)
            },
            message,
        },
        other => other,
    })
}

fn select(
    names: &[String],
    patterns: &[String],
    what: &str,
    err: &dyn Fn(String) -> CoreError,
) -> Result<Vec<usize>> {
    if patterns.is_empty() {
        return Ok((0..names.len()).collect());
    }
    let mut picked = vec![false; names.len()];
    for p in patterns {
        let re =
            Regex::new(&format!("^(?:{p})$")).map_err(|e| err(format!("bad regex `{p}`: {e}")))?;
        let mut any = false;
        for (i, n) in names.iter().enumerate() {
            if re.is_match(n) {
                picked[i] = true;
                any = true;
            }
        }
        if !any {
            let hint = gbc_core::config::closest(p, names.iter().map(String::as_str))
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            return Err(err(format!("`{p}` matches no {what}{hint}")));
        }
    }
    Ok(picked
        .iter()
        .enumerate()
        .filter(|(_, p)| **p)
        .map(|(i, _)| i)
        .collect())
}

/// A reward term: writes the unweighted reward `r_i` of every env into `out` (`[N]`).
pub trait RewardTerm: Send {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]);
    fn reset(&mut self, _env_ids: &[usize]) {}
    /// Exact resume: the per-env state this term carries from one control step to the next
    /// (none by default). A term that keeps any writes it here, or a resumed run diverges.
    fn snapshot(&self, _w: &mut SnapshotWriter) {}
    /// Restores [`Self::snapshot`].
    fn restore(&mut self, _r: &mut SnapshotReader) -> Result<()> {
        Ok(())
    }
}

/// A termination term: writes `true` for every env whose episode it ends (`[N]`).
pub trait TerminationTerm: Send {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [bool]);
    /// A time-out (truncation, bootstrapped by the trainer) rather than a true terminal state.
    fn is_time_out(&self) -> bool {
        false
    }
    fn reset(&mut self, _env_ids: &[usize]) {}
    /// Exact resume: the per-env state this term carries from one control step to the next
    /// (none by default). A term that keeps any writes it here, or a resumed run diverges.
    fn snapshot(&self, _w: &mut SnapshotWriter) {}
    /// Restores [`Self::snapshot`].
    fn restore(&mut self, _r: &mut SnapshotReader) -> Result<()> {
        Ok(())
    }
}

/// An observation term: writes `[N, dim]` into `out`.
pub trait ObservationTerm: Send {
    fn dim(&self) -> usize;
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]);
    fn reset(&mut self, _env_ids: &[usize]) {}
    /// Exact resume: the per-env state this term carries from one control step to the next
    /// (none by default). A term that keeps any writes it here, or a resumed run diverges.
    fn snapshot(&self, _w: &mut SnapshotWriter) {}
    /// Restores [`Self::snapshot`].
    fn restore(&mut self, _r: &mut SnapshotReader) -> Result<()> {
        Ok(())
    }
    /// The term's left-right mirror, per output column `(source column, sign)` (see
    /// [`Mirror`]); `None` when it has none (then the env offers no symmetry loss).
    fn mirror(&self, _m: &Mirror) -> Option<Vec<(usize, f32)>> {
        None
    }
}

/// The robot's left-right symmetry in the index spaces the terms use: mirror partner and sign
/// of each DoF, partner of each link and of each foot (index into `RobotInfo::feet`).
#[derive(Clone, Debug)]
pub struct Mirror {
    pub dof_src: Vec<usize>,
    pub dof_sign: Vec<f32>,
    pub link_src: Vec<usize>,
    pub foot_src: Vec<usize>,
}

impl Mirror {
    /// From the robot's symmetry map; `None` when a foot's partner is not a foot.
    pub fn new(sym: &gbc_core::reference::signals::Symmetry, feet: &[usize]) -> Option<Self> {
        let foot_src = feet
            .iter()
            .map(|&l| feet.iter().position(|&k| k == sym.link_mirror[l]))
            .collect::<Option<Vec<_>>>()?;
        Some(Mirror {
            dof_src: sym.dof_mirror.clone(),
            dof_sign: sym.dof_sign.clone(),
            link_src: sym.link_mirror.clone(),
            foot_src,
        })
    }

    /// The DoF map (joint positions, velocities, actions over all DoFs).
    pub fn dofs(&self) -> Vec<(usize, f32)> {
        self.dof_src
            .iter()
            .zip(&self.dof_sign)
            .map(|(&i, &s)| (i, s))
            .collect()
    }

    /// A body-frame vector: polar (velocities, positions, gravity: `y` flips) or axial
    /// (angular velocities: `x` and `z` flip).
    pub fn vector(axial: bool) -> Vec<(usize, f32)> {
        if axial {
            vec![(0, -1.0), (1, 1.0), (2, -1.0)]
        } else {
            vec![(0, 1.0), (1, -1.0), (2, 1.0)]
        }
    }

    /// The mirror of a whole row of reference key `key`; `None` for world-frame keys (their
    /// mirror depends on the heading) and quaternions.
    pub fn key_row(&self, key: crate::reference::RefKey) -> Option<Vec<(usize, f32)>> {
        use crate::reference::RefKey as K;
        Some(match key {
            K::RootLinVelB | K::ProjectedGravityB => Self::vector(false),
            K::RootAngVelB => Self::vector(true),
            K::RootHeight => vec![(0, 1.0)],
            K::DofPos | K::DofVel => self.dofs(),
            K::LinkPosB => self
                .link_src
                .iter()
                .flat_map(|&l| {
                    Self::vector(false)
                        .into_iter()
                        .map(move |(c, s)| (3 * l + c, s))
                })
                .collect(),
            K::FeetContact => self.foot_src.iter().map(|&f| (f, 1.0)).collect(),
            K::FeetPhase => self
                .foot_src
                .iter()
                .flat_map(|&f| [(2 * f, 1.0), (2 * f + 1, 1.0)])
                .collect(),
            _ => return None,
        })
    }

    /// `row` restricted to the selected `cols` (output column `i` is `cols[i]`); `None` when a
    /// selected column's partner is not selected.
    pub fn select(row: &[(usize, f32)], cols: &[usize]) -> Option<Vec<(usize, f32)>> {
        cols.iter()
            .map(|&c| {
                let (src, s) = *row.get(c)?;
                cols.iter().position(|&k| k == src).map(|j| (j, s))
            })
            .collect()
    }
}

/// What an event term may change: the physical parameters and the root kicks.
pub struct EventCtx<'a> {
    pub comps: &'a mut Components,
    pub env: &'a mut EnvState,
    pub robot: &'a RobotInfo,
    pub dt: f32,
}

/// An event term (domain randomization, pushes), applied to the envs `env_ids`.
pub trait EventTerm: Send {
    fn apply(&mut self, ctx: &mut EventCtx, env_ids: &[usize]);
    /// Exact resume: the per-env state this term carries from one control step to the next
    /// (none by default). A term that keeps any writes it here, or a resumed run diverges.
    fn snapshot(&self, _w: &mut SnapshotWriter) {}
    /// Restores [`Self::snapshot`].
    fn restore(&mut self, _r: &mut SnapshotReader) -> Result<()> {
        Ok(())
    }
}

/// What a curriculum term reads: the envs that just finished an episode and their stats.
pub struct CurriculumCtx<'a> {
    pub env: &'a EnvState,
    /// Envs reset this step (their counters still hold the finished episode).
    pub env_ids: &'a [usize],
    /// Mean per-term episode reward of those envs (RewardManager extras), by term name.
    pub episode_rewards: &'a [(String, f32)],
    /// The same divided by the term's `|weight|` (1 = the term's maximum of 1 every step of a
    /// full-length episode), for threshold ratios.
    pub episode_rewards_normalized: &'a [(String, f32)],
}

/// A curriculum term: updates the levels in [`CurriculumState`] it declared when built.
pub trait CurriculumTerm: Send {
    fn update(&mut self, ctx: &CurriculumCtx, levels: &mut CurriculumState);
    /// Counters that outlive an episode (checkpointed; the level itself is saved apart).
    fn state(&self) -> Vec<f64> {
        Vec::new()
    }
    /// Restores [`CurriculumTerm::state`]; an error message when `s` does not fit.
    fn load_state(&mut self, s: &[f64]) -> std::result::Result<(), String> {
        if s.is_empty() {
            Ok(())
        } else {
            Err(format!("{} values, this term keeps none", s.len()))
        }
    }
}

/// A physics modifier (e.g. the toddler assist): adds world-frame forces and torques per link
/// (`[N, L, 3]` each, `Components::external` layout) before the physics step. The backend holds
/// them constant over the control step's `decimation` substeps.
pub trait PhysicsModifierTerm: Send {
    fn apply(&mut self, ctx: &TermCtx, force: &mut [f32], torque: &mut [f32]);
    fn reset(&mut self, _env_ids: &[usize]) {}
    /// Exact resume: the per-env state this term carries from one control step to the next
    /// (none by default). A term that keeps any writes it here, or a resumed run diverges.
    fn snapshot(&self, _w: &mut SnapshotWriter) {}
    /// Restores [`Self::snapshot`].
    fn restore(&mut self, _r: &mut SnapshotReader) -> Result<()> {
        Ok(())
    }
}
