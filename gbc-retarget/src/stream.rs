//! Streaming retargeting (paper III-A.3, the online path): human pose frames one at a time ->
//! robot joint targets, through the IK network and its refinement (`convert.refine`, as
//! offline; joints inside their limits) and the causal 2:6:2 moving average (one frame of
//! delay, no look-ahead).
//!
//! A frame is one row of an AMASS clip in this crate's [`MotionClip`](crate::MotionClip)
//! convention: `poses`, the axis-angle rotations of the SMPL joints (66 values for the 22 body
//! joints or 156 with the hands, which are ignored; joint 0 is the pelvis' global rotation in
//! the z-up world) and `trans`, the pelvis position (m). As JSON: `{"poses": [...], "trans":
//! [x, y, z]}`, optionally with `"t"` (the sender's timestamp, echoed back).
//!
//! The output per frame: the robot root pose (translation scaled by the calibrated alpha,
//! `[w, x, y, z]` orientation) and the joint targets in the robot's DoF order.

use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::calibration::{MappingIndex, canonical_root};
use crate::convert::dof_limits;
use crate::error::{Result, RetargetError};
use crate::human::frames::{SMPL_TO_WORLD, axis_angle_to_quat};
use crate::human::skeleton::{HumanSkeleton, NUM_BODY_JOINTS};
use crate::ik::dataset::frame_targets;
use crate::ik::inference::IkInference;
use crate::ik::refine::{RefineConfig, Refiner};
use crate::ik::train::IkModel;
use crate::postprocess::MovingAverage262;
use gbc_core::robot::description::Robot;

/// One human pose frame (see the module documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseFrame {
    pub poses: Vec<f64>,
    pub trans: [f64; 3],
    /// Sender's timestamp, passed through.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
}

/// One robot frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotFrame {
    /// Frames emitted so far, this one included.
    pub frame: u64,
    pub root_pos: [f32; 3],
    /// `[w, x, y, z]`.
    pub root_quat: [f32; 4],
    /// Joint position targets, robot DoF order.
    pub dof_pos: Vec<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
}

/// The streaming retargeter of one robot: the IK network, the filters' state, the limits.
pub struct Streamer<'a> {
    model: &'a IkModel,
    /// The network's weights exported once: one pose through [`IkInference::forward_one`].
    net: IkInference,
    map: MappingIndex,
    /// The calibrated skeleton (before `alpha`), for the refinement's targets.
    skeleton: HumanSkeleton,
    refiner: Refiner,
    lower: Vec<f32>,
    upper: Vec<f32>,
    joints: MovingAverage262,
    root: MovingAverage262,
    frames: u64,
    input: Vec<f32>,
    filtered: Vec<f32>,
}

impl<'a> Streamer<'a> {
    pub fn new(robot: &Robot, model: &'a IkModel, refine: &RefineConfig) -> Result<Self> {
        let (lower, upper) = dof_limits(robot);
        let map = MappingIndex::new(robot)?;
        let refiner = Refiner::new(robot, &map, refine.clone())?;
        let net = model.inference();
        Ok(Streamer {
            model,
            net,
            map,
            skeleton: model.calibration.skeleton(),
            refiner,
            lower,
            upper,
            joints: MovingAverage262::new(),
            root: MovingAverage262::new(),
            frames: 0,
            input: Vec::with_capacity(3 * NUM_BODY_JOINTS),
            filtered: Vec::new(),
        })
    }

    /// Starts a new stream (the filters forget their history).
    pub fn reset(&mut self) {
        self.joints.reset();
        self.root.reset();
        self.frames = 0;
    }

    /// Retargets one frame. A frame of the wrong width or with a non-finite value is an error
    /// naming the field; the filters are left as they were.
    pub fn push(&mut self, f: &PoseFrame) -> Result<RobotFrame> {
        let bad = |field: &str, msg: String| RetargetError::Invalid {
            path: format!("<stream frame {}>", self.frames).into(),
            field: field.into(),
            msg,
        };
        if f.poses.len() != 66 && f.poses.len() != 156 {
            return Err(bad(
                "poses",
                format!(
                    "{} values; expected 66 (22 body joints) or 156 (with hands)",
                    f.poses.len()
                ),
            ));
        }
        if let Some(i) = f.poses.iter().position(|v| !v.is_finite()) {
            return Err(bad(&format!("poses[{i}]"), "not finite".into()));
        }
        if let Some(i) = f.trans.iter().position(|v| !v.is_finite()) {
            return Err(bad(&format!("trans[{i}]"), "not finite".into()));
        }
        // The network sees the body pose with the canonical root, as in training.
        self.input.clear();
        self.input
            .extend(canonical_root().iter().map(|&v| v as f32));
        self.input
            .extend(f.poses[3..3 * NUM_BODY_JOINTS].iter().map(|&v| v as f32));
        let mut q = vec![0.0; self.net.num_dofs()];
        self.net.forward_one(&self.input, &mut q);
        if self.refiner.cfg.iterations > 0 {
            let net = Tensor::from_slice(&q).view([1, -1]);
            let refined = self.refiner.refine(&net, &self.targets())?;
            q = Vec::try_from(refined.to_kind(Kind::Float).view([-1]))?;
        }
        // Limits before the filter, as offline: an average of values within limits stays within.
        for ((v, lo), hi) in q.iter_mut().zip(&self.lower).zip(&self.upper) {
            *v = v.clamp(*lo, *hi);
        }
        self.joints.push_into(&q, &mut self.filtered);
        let dof_pos = std::mem::take(&mut self.filtered);
        let alpha = self.model.calibration.alpha as f32;
        let p = self.root.push(&[
            alpha * f.trans[0] as f32,
            alpha * f.trans[1] as f32,
            alpha * f.trans[2] as f32,
        ]);
        let r0 = DVec3::new(f.poses[0], f.poses[1], f.poses[2]);
        let g: DQuat = (axis_angle_to_quat(r0) * SMPL_TO_WORLD.conjugate()).normalize();
        self.frames += 1;
        let out = RobotFrame {
            frame: self.frames,
            root_pos: [p[0], p[1], p[2]],
            root_quat: [g.w as f32, g.x as f32, g.y as f32, g.z as f32],
            dof_pos: dof_pos.clone(),
            t: f.t,
        };
        self.filtered = dof_pos;
        Ok(out)
    }

    /// The calibrated human joints of the mapping table `[1, P, 3]` for the pose in `input`
    /// ([`frame_targets`], as `ik::dataset::targets` computes them for a batch).
    fn targets(&self) -> Tensor {
        let mut t = vec![0.0f32; 3 * self.map.human.len()];
        let alpha = self.model.calibration.alpha;
        frame_targets(&self.input, &self.skeleton, alpha, &self.map, &mut t);
        Tensor::from_slice(&t).view([1, -1, 3])
    }

    /// Parses one JSON line and retargets it.
    pub fn push_json(&mut self, line: &str) -> Result<RobotFrame> {
        let f: PoseFrame = serde_json::from_str(line).map_err(|e| RetargetError::Invalid {
            path: format!("<stream frame {}>", self.frames).into(),
            field: "json".into(),
            msg: e.to_string(),
        })?;
        self.push(&f)
    }
}

/// Nearest-rank percentile (`p` in [0, 100]) of unsorted samples; NaN when empty.
pub fn percentile(samples: &[f64], p: f64) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    let mut s = samples.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let rank = ((p / 100.0) * s.len() as f64).ceil() as usize;
    s[rank.clamp(1, s.len()) - 1]
}
