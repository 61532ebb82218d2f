//! Post-processing of a converted robot trajectory (paper III-A.3): resampling to the target
//! frame rate, the zero-phase Butterworth low-pass (offline) or the causal 2:6:2 moving average
//! (streaming), joint limits re-applied after filtering, and the cyclic subsequence.
//!
//! Ground alignment, velocities, contacts and mirroring need the robot's FK and live in
//! [`gbc_core::reference::signals`], which turns the result into a reference clip.

pub mod cycle;
pub mod filter;
pub mod resample;

use serde::{Deserialize, Serialize};

pub use cycle::{CycleConfig, find_cycle};
pub use filter::{ButterworthConfig, Iir, MovingAverage262, moving_average_262};
pub use resample::{resample_linear, resample_quat, slerp};

use crate::error::{Result, RetargetError};

/// The post-processing chain's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PostprocessConfig {
    /// Target frame rate (Hz).
    pub fps: f64,
    pub butterworth: ButterworthConfig,
    pub cycle: CycleConfig,
    /// Shortest clip accepted, in seconds at the target rate (shorter: reported, skipped).
    pub min_duration_s: f64,
}

impl Default for PostprocessConfig {
    fn default() -> Self {
        PostprocessConfig {
            fps: 50.0,
            butterworth: ButterworthConfig::default(),
            cycle: CycleConfig::default(),
            min_duration_s: 0.5,
        }
    }
}

/// A kinematic robot trajectory: root pose and joint positions per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotTrajectory {
    pub fps: f64,
    pub root_pos: Vec<[f32; 3]>,
    /// `[w, x, y, z]`.
    pub root_quat: Vec<[f32; 4]>,
    /// `frames x num_dofs`, frame-major.
    pub dof_pos: Vec<f32>,
    pub num_dofs: usize,
}

impl RobotTrajectory {
    pub fn num_frames(&self) -> usize {
        self.root_pos.len()
    }

    /// Resampled to `fps`: SLERP for the root rotation, linear for positions and joints.
    pub fn resample(&self, fps: f64) -> RobotTrajectory {
        let flat: Vec<f32> = self.root_pos.iter().flatten().copied().collect();
        let pos = resample_linear(&flat, 3, self.fps, fps);
        RobotTrajectory {
            fps,
            root_pos: pos.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            root_quat: resample_quat(&self.root_quat, self.fps, fps),
            dof_pos: resample_linear(&self.dof_pos, self.num_dofs, self.fps, fps),
            num_dofs: self.num_dofs,
        }
    }

    /// Zero-phase low-pass of root position, root rotation and joints. The rotation is filtered
    /// as hemisphere-continuous quaternion components, renormalized: for the smooth, small
    /// frame-to-frame changes of motion data this equals filtering on the rotation manifold to
    /// second order. `None` when the clip is shorter than the filter's edge padding.
    pub fn lowpass(&self, iir: &Iir) -> Option<RobotTrajectory> {
        let flat: Vec<f32> = self.root_pos.iter().flatten().copied().collect();
        let pos = iir.filtfilt_channels(&flat, 3)?;
        let mut q = self.root_quat.clone();
        for t in 1..q.len() {
            let d: f32 = (0..4).map(|k| q[t][k] * q[t - 1][k]).sum();
            if d < 0.0 {
                q[t] = q[t].map(|v| -v);
            }
        }
        let qf = iir.filtfilt_channels(&q.iter().flatten().copied().collect::<Vec<_>>(), 4)?;
        Some(RobotTrajectory {
            fps: self.fps,
            root_pos: pos.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            root_quat: qf
                .chunks_exact(4)
                .map(|c| gbc_core::math::quat_normalize([c[0], c[1], c[2], c[3]]))
                .collect(),
            dof_pos: iir.filtfilt_channels(&self.dof_pos, self.num_dofs)?,
            num_dofs: self.num_dofs,
        })
    }

    /// Clamps every joint into `[lower, upper]`; returns how many values were moved.
    pub fn clamp(&mut self, lower: &[f32], upper: &[f32]) -> usize {
        let mut moved = 0;
        for frame in self.dof_pos.chunks_exact_mut(self.num_dofs.max(1)) {
            for ((v, lo), hi) in frame.iter_mut().zip(lower).zip(upper) {
                let c = v.clamp(*lo, *hi);
                if c != *v {
                    moved += 1;
                    *v = c;
                }
            }
        }
        moved
    }

    /// First non-finite field and frame, if any.
    pub fn first_non_finite(&self) -> Option<(&'static str, usize)> {
        if let Some(t) = self
            .root_pos
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Some(("root_pos", t));
        }
        if let Some(t) = self
            .root_quat
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Some(("root_quat", t));
        }
        self.dof_pos
            .iter()
            .position(|v| !v.is_finite())
            .map(|i| ("dof_pos", i / self.num_dofs.max(1)))
    }
}

/// The offline chain: resample to `cfg.fps`, zero-phase low-pass, joint limits. Returns the
/// resampled raw trajectory (for plots) and the filtered one. Errors on non-finite input and on
/// clips too short for `cfg.min_duration_s` or the filter padding; `name` is what they name.
pub fn postprocess(
    name: &str,
    raw: &RobotTrajectory,
    cfg: &PostprocessConfig,
    limits: Option<(&[f32], &[f32])>,
) -> Result<(RobotTrajectory, RobotTrajectory)> {
    let bad = |field: &str, msg: String| RetargetError::Invalid {
        path: format!("<clip {name}>").into(),
        field: field.into(),
        msg,
    };
    if !(cfg.fps.is_finite() && cfg.fps > 0.0) {
        return Err(bad("postprocess.fps", format!("{} must be > 0", cfg.fps)));
    }
    if let Some((field, t)) = raw.first_non_finite() {
        return Err(RetargetError::NonFinite {
            path: format!("<clip {name}>").into(),
            field: field.into(),
            frame: t,
        });
    }
    let resampled = raw.resample(cfg.fps);
    let n = resampled.num_frames();
    let min_frames = ((cfg.min_duration_s * cfg.fps).ceil() as usize).max(2);
    if n < min_frames {
        return Err(bad(
            "frames",
            format!(
                "{n} frames at {} fps, need at least {min_frames} ({} s)",
                cfg.fps, cfg.min_duration_s
            ),
        ));
    }
    let mut filtered = match cfg.butterworth.design(cfg.fps) {
        Some(iir) => resampled.lowpass(&iir).ok_or_else(|| {
            bad(
                "frames",
                format!(
                    "{n} frames: too short for the filter's edge padding of {}",
                    iir.padlen()
                ),
            )
        })?,
        None if cfg.butterworth.enabled => {
            return Err(bad(
                "postprocess.butterworth",
                format!(
                    "order {} with cut-off {} x {} Hz cannot be designed (needs order >= 1 and a \
                     cut-off below Nyquist)",
                    cfg.butterworth.order, cfg.butterworth.cutoff_ratio, cfg.fps
                ),
            ));
        }
        None => resampled.clone(),
    };
    if let Some((lo, hi)) = limits {
        filtered.clamp(lo, hi);
    }
    Ok((resampled, filtered))
}
