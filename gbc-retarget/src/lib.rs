//! Retargeting pipeline: human motion input, shape calibration, the IK network trained through
//! differentiable FK, post-processing and reference datasets.
//!
//! This part is the human motion input:
//! - [`human`]: the SMPL+H kinematic tree (52 joints), the project's own parametric rest
//!   skeleton (anthropometric, not SMPL's licensed data), an SMPL+H model `.npz` reader, frame
//!   conventions, and forward kinematics on the CPU and in tch (autograd).
//! - [`motion`]: [`motion::MotionClip`] and its readers — AMASS `.npz`, BVH (with CMU joint
//!   maps) — and the built-in procedural motion [`motion::library`].
//! - [`error`]: [`RetargetError`], naming file and field.

pub mod calibration;
pub mod convert;
pub mod error;
pub mod human;
pub mod ik;
pub mod motion;
mod png;
pub mod postprocess;
pub mod stream;

pub use error::{Result, RetargetError};
pub use motion::MotionClip;
