//! ActionManager: joint position action.
//!
//! `processed = offset + scale * clip(a, -clip, clip)` with `offset = q0` when
//! `use_default_offset` (else 0), written to `JointTargets::pos`. The previous raw action is kept
//! for the action-rate terms.

use gbc_core::components::Components;
use gbc_core::{CoreError, Result};

use crate::components::{EnvState, RobotInfo};
use crate::config::JointPositionActionCfg;

pub struct ActionManager {
    dim: usize,
    scale: f32,
    offset: Vec<f32>,
    clip: Option<f32>,
}

impl ActionManager {
    pub fn build(cfg: &JointPositionActionCfg, robot: &RobotInfo) -> Result<Self> {
        let bad = |field: &str, message: String| CoreError::Invalid {
            context: format!("actions.joint_pos.{field}"),
            message,
        };
        if !cfg.scale.is_finite() {
            return Err(bad("scale", format!("{} is not finite", cfg.scale)));
        }
        if let Some(c) = cfg.clip
            && (c.is_nan() || c <= 0.0)
        {
            return Err(bad("clip", format!("{c} must be > 0")));
        }
        let d = robot.num_dofs();
        Ok(ActionManager {
            dim: d,
            scale: cfg.scale,
            offset: if cfg.use_default_offset {
                robot.q0.clone()
            } else {
                vec![0.0; d]
            },
            clip: cfg.clip,
        })
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `scale` of `processed = offset + scale * a`.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// `[D]` offset of `processed = offset + scale * a` (the default pose or zeros).
    pub fn offset(&self) -> &[f32] {
        &self.offset
    }

    /// Takes the policy's `[N, A]` actions: shifts the current raw action to `prev`, stores the
    /// new one and computes the processed targets. A non-finite action is an error naming the
    /// env and the component (nothing is written then).
    pub fn process(&self, actions: &[f32], env: &mut EnvState) -> Result<()> {
        let a = &mut env.actions;
        if actions.len() != a.raw.len() {
            return Err(CoreError::Invalid {
                context: "actions".into(),
                message: format!(
                    "expected {} values ([{}, {}]), got {}",
                    a.raw.len(),
                    env.num_envs,
                    self.dim,
                    actions.len()
                ),
            });
        }
        if let Some(i) = actions.iter().position(|x| !x.is_finite()) {
            return Err(CoreError::Invalid {
                context: "actions".into(),
                message: format!(
                    "non-finite action {} at env {}, dim {}",
                    actions[i],
                    i / self.dim,
                    i % self.dim
                ),
            });
        }
        std::mem::swap(&mut a.prev, &mut a.raw);
        a.raw.copy_from_slice(actions);
        for (row, out) in a
            .raw
            .chunks_exact(self.dim)
            .zip(a.processed.chunks_exact_mut(self.dim))
        {
            for ((o, &x), &off) in out.iter_mut().zip(row).zip(&self.offset) {
                let x = match self.clip {
                    Some(c) => x.clamp(-c, c),
                    None => x,
                };
                *o = off + self.scale * x;
            }
        }
        Ok(())
    }

    /// The raw action whose processed target is `targets` (`[N, D]` joint positions): the
    /// inverse of [`process`](Self::process) where the clip is not active. Replaying a
    /// reference through the PD drives (`play policy=reference`) goes through it.
    pub fn actions_for_targets(&self, targets: &[f32], out: &mut [f32]) {
        let inv = if self.scale != 0.0 {
            1.0 / self.scale
        } else {
            0.0
        };
        for (t, o) in targets
            .chunks_exact(self.dim)
            .zip(out.chunks_exact_mut(self.dim))
        {
            for ((o, &q), &off) in o.iter_mut().zip(t).zip(&self.offset) {
                *o = (q - off) * inv;
            }
        }
    }

    /// Writes the processed actions into the physics inputs (Isaac Lab's `apply_action`).
    pub fn apply(&self, env: &EnvState, comps: &mut Components) {
        comps.targets.pos.copy_from_slice(&env.actions.processed);
    }

    /// After a physics reset: targets of `env_ids` hold the reset pose, so the PD drive does not
    /// pull towards the previous episode's last target before the first action.
    pub fn reset(&self, env_ids: &[usize], env: &mut EnvState, comps: &mut Components) {
        let d = self.dim;
        for &e in env_ids {
            let r = e * d..(e + 1) * d;
            env.actions.processed[r.clone()].copy_from_slice(&self.offset);
            comps.targets.pos[r].copy_from_slice(&self.offset);
        }
    }
}
