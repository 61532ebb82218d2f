//! Training (AdamW, linear warm-up, cosine decay), evaluation (end-effector errors) and the
//! safetensors checkpoint of the IK network.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use gbc_core::robot::description::Robot;
use serde::{Deserialize, Serialize};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use super::dataset::{
    PoseSet, clip_poses, pose_set, random_poses, with_arm_range_of_motion, with_pelvis_tilt,
    with_trunk_lean,
};
use super::inference::IkInference;
use super::losses::{IkLosses, LossWeights};
use super::network::{IkNetwork, NetworkConfig, num_parameters};
use super::optimize::{OptimizeConfig, optimize};
use crate::calibration::{Calibration, MappingIndex};
use crate::error::{Result, RetargetError};
use crate::human::skeleton::NUM_BODY_JOINTS;
use crate::motion::MotionClip;
use crate::motion::inputs::{Job, Source, read_motion_sets};

/// Optimisation and data settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub steps: usize,
    pub batch_size: i64,
    pub lr: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    pub seed: i64,
    /// Motion sets the training frames come from, each in the form of `retarget`'s `input=`:
    /// a BVH or AMASS `.npz` file, a folder searched recursively, `library` (the built-in
    /// clips) or `library:NAME,...`. The random poses are perturbed from their frames, and the
    /// library clips of `held_out_clips` are left out wherever they appear.
    #[serde(skip_serializing_if = "is_library_only")]
    pub motions: Vec<String>,
    /// Every `clip_stride`-th frame of each training clip (frames of the clip's own rate).
    pub clip_stride: usize,
    /// The same in seconds, instead of `clip_stride`, for motion sets of mixed frame rates: a
    /// clip's stride is this times its rate, rounded, at least 1 frame (the library's 10
    /// frames at 30 fps are 0.333 s; a 120 fps take at `clip_stride = 10` is sampled four
    /// times as densely in time). Unset: `clip_stride` frames for every clip.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clip_stride_s: Option<f64>,
    /// At most this many clip frames (after the stride), evenly spaced over the motion set in
    /// its order, for motion sets whose frames the per-frame labelling could not afford (each
    /// training pose costs `teacher_iterations` optimisation steps per labelling pass, see
    /// [`labelling_estimate_s`]). Unset: every strided frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_clip_frames: Option<usize>,
    /// Random poses (perturbed clip frames) added to the clip frames.
    pub random_poses: i64,
    /// Scale of the random perturbations ([`super::dataset::joint_noise_std`]).
    pub random_scale: f64,
    /// Extra factor on the trunk joints' perturbations ([`super::dataset::TRUNK_JOINTS`]).
    pub random_trunk_scale: f64,
    /// Std (rad) of a tilt of the pelvis against the legs and trunk given to every random
    /// pose ([`super::dataset::with_pelvis_tilt`]); 0 leaves the library's alignment.
    pub random_pelvis_tilt: f64,
    /// Std (rad) of a lean of the upper body against the pelvis given to every random pose
    /// ([`super::dataset::with_trunk_lean`]); 0 leaves the library's posture.
    pub random_trunk_lean: f64,
    /// Knee and elbow noise about their hinge axes only.
    pub random_hinges: bool,
    /// A per-pose noise factor uniform in [0, 2) instead of 1.
    pub random_spread: bool,
    /// Share of the random poses whose arms are redrawn over the human range of motion
    /// ([`super::dataset::with_arm_range_of_motion`]) instead of perturbed.
    pub random_arm_fraction: f64,
    pub val_fraction: f64,
    /// Evaluate on the validation split every this many steps (0: only at the end).
    pub eval_every: usize,
    /// Library clips kept out of training (test set).
    pub held_out_clips: Vec<String>,
    /// Weight of the teacher term `mean (f(p) - q*)^2` (rad^2), where `q*` is the per-frame
    /// optimisation IK of each training pose ([`super::optimize`]); 0 turns it off. Through the
    /// FK alone the network stalls near the mean pose on the varied random poses (0.2 m); with
    /// direct labels it gets the shape of the solution first and `L_dist` refines it.
    pub teacher: f64,
    /// The teacher weight at the end of training, reached linearly from `teacher` (the labels
    /// are local optima of the per-frame optimisation: they get the network off the mean pose,
    /// but where neighbouring poses' labels sit in different optima they pull it away from the
    /// `L_dist` answer).
    pub teacher_end: f64,
    /// Times the teacher labels are recomputed during training, at evenly spaced steps, by
    /// the same per-frame optimisation started from the network's answer instead of the
    /// default pose: the first labels are local optima that neighbouring poses may reach in
    /// different branches; started from a continuous function, the new ones sit in one.
    /// Default 2: with position tokens it lowers H1-2's validation error 0.074 -> 0.070 and
    /// the held-out median 0.022 -> 0.019 (docs/experiments.md), for two more labelling passes.
    pub teacher_relabels: usize,
    /// How the relabels are made from the network's answer: `optimize`, the per-frame
    /// optimisation of the first labels (`teacher_iterations` Adam steps), or `refine`, three
    /// Gauss-Newton steps of [`super::refine`] held near the answer (proximal 1e-4): the
    /// label then differs from the answer only where the pair positions ask it to, not in
    /// the directions they leave free, at ~1/1,000 of the cost. Measured (H1-2, 11 relabels,
    /// two seeds): the same fit as the default's three seeds (validation 0.048-0.049 / 0.031,
    /// the CMU clip inside their spread) in 15-20 % less training time, with more raw jitter
    /// on one seed (docs/experiments.md).
    #[serde(skip_serializing_if = "Relabel::is_optimize")]
    pub relabel_by: Relabel,
    /// Samples of each batch on which `L_disturb` and `L_sym` are evaluated (1 ..=
    /// `batch_size`), split evenly among the shards, at least one each.
    pub regularizer_batch: i64,
    /// Iterations of the per-frame optimisation that labels the training poses.
    pub teacher_iterations: usize,
    /// Equal parts each batch is split into: each part's gradient is computed on its own copy
    /// of the network, and the parts are summed in order, so the weights depend on this
    /// number and not on how many threads compute the parts (one part per thread, up to
    /// rayon's thread count).
    pub shards: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            // Limb patches (the default network) fit at 12,000 steps what a token per joint
            // fits at 6,000 (H1-2: validation 0.049 against 0.053 m, held-out library 0.024 /
            // 0.011, CMU 0.042 / 0.034), each step 2.4x cheaper: 38 minutes on one thread of
            // a Zen 1 EPYC beside another training, against 45 for the 6,000 joint steps.
            steps: 12000,
            // 512 against 256 (H1-2, docs/experiments.md): validation 0.058 -> 0.057 m, the
            // CMU clip 0.042 / 0.037 -> 0.038 / 0.030, for 1.35x the training time; 9,000
            // steps of 256 were no better than 6,000.
            batch_size: 512,
            // Through the FK the fit is learning-rate bound: 500 steps reach 0.26 / 0.18 / 0.10 m
            // (training poses) at 5e-4 / 2e-3 / 1.5e-2; 4e-2 is no better.
            lr: 1.5e-2,
            weight_decay: 1e-4,
            warmup_steps: 100,
            seed: 0,
            motions: vec!["library".into()],
            clip_stride: 10,
            clip_stride_s: None,
            max_clip_frames: None,
            // Measured (3,000 steps, H1-2, held-out library mean / median, CMU clip mean, m):
            // 6,000 perturbed poses 0.070 / 0.029, CMU 0.123; a quarter of them with the arms
            // redrawn 0.056 / 0.026, 0.114; half 0.053 / 0.021, 0.117; 12,000, half
            // 0.045 / 0.023, 0.096 (G1: 0.042 / 0.021, 0.094 -> 0.040 / 0.024, 0.080).
            random_poses: 12000,
            random_scale: 1.0,
            random_trunk_scale: 1.0,
            random_pelvis_tilt: 0.0,
            random_trunk_lean: 0.0,
            random_hinges: true,
            random_spread: false,
            random_arm_fraction: 0.5,
            val_fraction: 0.2,
            eval_every: 500,
            held_out_clips: vec!["walk_fast".into(), "wave".into()],
            teacher: 1000.0,
            teacher_end: 1000.0,
            teacher_relabels: 2,
            relabel_by: Relabel::Optimize,
            teacher_iterations: 300,
            regularizer_batch: 64,
            // One part per core of the 2-core target; libtorch's own intra-op threads would
            // split reductions by thread count and lose the determinism.
            shards: 2,
        }
    }
}

impl TrainConfig {
    /// The frame stride of `clip`'s training frames: `clip_stride_s` at its rate, else
    /// `clip_stride`.
    pub fn stride_of(&self, clip: &MotionClip) -> usize {
        match self.clip_stride_s {
            Some(t) => ((t * clip.fps).round() as usize).max(1),
            None => self.clip_stride,
        }
    }

    /// Whether the training motions are the default, the built-in library alone.
    pub fn is_library_only(&self) -> bool {
        is_library_only(&self.motions)
    }

    /// Rejects values the training cannot run with, naming the key: a shard count or a
    /// regularizer batch of 0 or above the batch size, an empty batch, a share outside its
    /// range, a negative count.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, msg: String| RetargetError::Invalid {
            path: "<train>".into(),
            field: format!("train.{field}"),
            msg,
        };
        if let Some(t) = self.clip_stride_s
            && !(t.is_finite() && t > 0.0)
        {
            return Err(bad(
                "clip_stride_s",
                format!("{t}: expected a finite time > 0 (s)"),
            ));
        }
        if self.max_clip_frames == Some(0) {
            return Err(bad(
                "max_clip_frames",
                "0: expected >= 1 (unset for every frame)".into(),
            ));
        }
        if self.clip_stride < 1 {
            return Err(bad(
                "clip_stride",
                format!("{}: expected >= 1", self.clip_stride),
            ));
        }
        if self.motions.is_empty() {
            return Err(bad(
                "motions",
                "empty: expected at least one motion set, e.g. [\"library\"]".into(),
            ));
        }
        if self.batch_size < 1 {
            return Err(bad(
                "batch_size",
                format!("{}: expected >= 1", self.batch_size),
            ));
        }
        if self.shards < 1 || self.shards as i64 > self.batch_size {
            return Err(bad(
                "shards",
                format!(
                    "{}: expected 1 ..= batch_size ({})",
                    self.shards, self.batch_size
                ),
            ));
        }
        if self.regularizer_batch < 1 || self.regularizer_batch > self.batch_size {
            return Err(bad(
                "regularizer_batch",
                format!(
                    "{}: expected 1 ..= batch_size ({}); to leave out `L_disturb` or `L_sym`, \
                     set their weights to 0 (`loss.disturb_start`, `loss.disturb_end`, `loss.sym`)",
                    self.regularizer_batch, self.batch_size
                ),
            ));
        }
        if self.random_poses < 0 {
            return Err(bad(
                "random_poses",
                format!("{}: expected >= 0", self.random_poses),
            ));
        }
        for (field, v, hi) in [
            ("val_fraction", self.val_fraction, 0.9),
            ("random_arm_fraction", self.random_arm_fraction, 1.0),
        ] {
            if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                return Err(bad(field, format!("{v}: expected a share in [0, {hi}]")));
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(bad(
                "lr",
                format!("{}: expected a finite value > 0", self.lr),
            ));
        }
        Ok(())
    }
}

/// How [`TrainConfig::teacher_relabels`] recompute the teacher labels.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Relabel {
    #[default]
    Optimize,
    Refine,
}

impl Relabel {
    fn is_optimize(&self) -> bool {
        *self == Relabel::Optimize
    }
}

/// The whole IK config (`retarget train key=value` overrides it).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    pub network: NetworkConfig,
    pub loss: LossWeights,
    pub train: TrainConfig,
}

impl IkConfig {
    /// The default config with the robot's own training length (`ik_train_steps` in its
    /// robot.toml), when it sets one.
    pub fn for_robot(robot: &Robot) -> Self {
        let mut c = IkConfig::default();
        if let Some(steps) = robot.desc.ik_train_steps {
            c.train.steps = steps;
        }
        c
    }
}

/// A trained (or freshly initialised) IK network for one robot.
#[derive(Debug)]
pub struct IkModel {
    pub vs: nn::VarStore,
    pub net: IkNetwork,
    pub robot: String,
    pub calibration: Calibration,
    pub config: IkConfig,
}

/// Poses per forward pass in [`IkModel::predict_tch`].
pub const PREDICT_CHUNK: i64 = 256;

impl IkModel {
    pub fn new(robot: &Robot, calibration: Calibration, config: IkConfig) -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = IkNetwork::new(&vs.root(), &config.network, robot.model.num_dofs());
        net.set_fk_offsets(&(calibration.offsets_tensor() * calibration.alpha));
        IkModel {
            vs,
            net,
            robot: robot.desc.name.clone(),
            calibration,
            config,
        }
    }

    /// An independent copy with its own weight storage, for inference on another thread (a
    /// `tch::Tensor` may move between threads, not be shared by them).
    pub fn try_clone(&self, robot: &Robot) -> Result<IkModel> {
        let mut m = IkModel::new(robot, self.calibration.clone(), self.config.clone());
        m.vs.copy(&self.vs)?;
        Ok(m)
    }

    /// Joint positions `[B, dof]` for body poses `[B, 22, 3]` (no grad), any `B`.
    ///
    /// On the CPU every batch goes through [`IkInference`], built from the current weights at
    /// each call (well under a millisecond; hold [`IkModel::inference`] for many small calls),
    /// so a pose's answer is the same bits whatever batch it comes in; on a CUDA device
    /// through libtorch. The two agree to float rounding.
    pub fn predict(&self, pose: &Tensor) -> Tensor {
        if self.vs.device() != Device::Cpu {
            return self.predict_tch(pose);
        }
        self.inference().predict(pose)
    }

    /// The CPU inference path with the model's current weights.
    pub fn inference(&self) -> IkInference {
        IkInference::new(self.net.export())
    }

    /// [`IkModel::predict`] through libtorch, on the model's device.
    ///
    /// Large batches go through in chunks of [`PREDICT_CHUNK`] poses: a chunk's activations
    /// stay in cache, where one pass over 4,096 poses streams ~60 MB of `qkv` through memory
    /// (measured, 1 thread: 12k frames/s at 64-512 poses per chunk, 6.4k at 4,096). The result
    /// does not depend on the chunking.
    pub fn predict_tch(&self, pose: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let pose = pose.to_kind(Kind::Float).to_device(self.vs.device());
            if pose.size()[0] <= PREDICT_CHUNK {
                return self.net.forward(&pose);
            }
            let q: Vec<Tensor> = pose
                .split(PREDICT_CHUNK, 0)
                .iter()
                .map(|p| self.net.forward(p))
                .collect();
            Tensor::cat(&q, 0)
        })
    }

    /// Writes the weights plus metadata (robot name, calibration, config) as safetensors,
    /// atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let data: Vec<(String, Vec<i64>, Vec<u8>)> = named
            .iter()
            .map(|(n, t)| {
                let v = super::network::to_vec(t);
                let bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                (n.clone(), t.size(), bytes)
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> = data
            .iter()
            .filter_map(|(n, s, b)| {
                let shape: Vec<usize> = s.iter().map(|&d| d as usize).collect();
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape, b)
                    .ok()
                    .map(|v| (n.clone(), v))
            })
            .collect();
        let json = |v: &dyn erased::Json| v.to_json();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), "gbc-ik-v1".to_string());
        meta.insert("robot".to_string(), self.robot.clone());
        meta.insert("calibration".to_string(), json(&self.calibration));
        meta.insert("config".to_string(), json(&self.config));
        let bytes =
            safetensors::serialize(views, Some(meta)).map_err(|e| RetargetError::Invalid {
                path: path.into(),
                field: "safetensors".into(),
                msg: e.to_string(),
            })?;
        gbc_core::io::atomic_write(path, &bytes).map_err(|e| RetargetError::Invalid {
            path: path.into(),
            field: "write".into(),
            msg: e.to_string(),
        })
    }

    /// Loads a checkpoint for `robot`; a checkpoint of another robot is refused.
    pub fn load(path: &Path, robot: &Robot) -> Result<IkModel> {
        let bytes = std::fs::read(path).map_err(|e| RetargetError::io(path, e))?;
        let bad = |field: &str, msg: String| RetargetError::Invalid {
            path: path.into(),
            field: field.into(),
            msg,
        };
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad("safetensors header", e.to_string()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(&format!("metadata.{k}"), "missing".into()))
        };
        if get("format")? != "gbc-ik-v1" {
            return Err(bad("metadata.format", "not a gbc IK checkpoint".into()));
        }
        let name = get("robot")?;
        if name != robot.desc.name {
            return Err(bad(
                "metadata.robot",
                format!(
                    "checkpoint is for robot `{name}`, not `{}`",
                    robot.desc.name
                ),
            ));
        }
        let calibration: Calibration = serde_json::from_str(&get("calibration")?)
            .map_err(|e| bad("metadata.calibration", e.to_string()))?;
        let mut config: serde_json::Value = serde_json::from_str(&get("config")?)
            .map_err(|e| bad("metadata.config", e.to_string()))?;
        // Checkpoints from before `network.tokens` embedded the paper's rotation vectors (a
        // config without the key means today's default, the position), or with
        // `input_positions = true` (one commit) the rotation and then the position.
        if let Some(net) = config.get_mut("network").and_then(|n| n.as_object_mut()) {
            let both = net.remove("input_positions").and_then(|v| v.as_bool());
            let old = if both == Some(true) {
                "rotation_position"
            } else {
                "rotation"
            };
            net.entry("tokens").or_insert_with(|| old.into());
            // Before `network.patches`: a token per joint.
            net.entry("patches").or_insert_with(|| "joint".into());
        }
        let config: IkConfig =
            serde_json::from_value(config).map_err(|e| bad("metadata.config", e.to_string()))?;
        let model = IkModel::new(robot, calibration, config);
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| bad("safetensors", e.to_string()))?;
        let mut vars = model.vs.variables();
        for (n, view) in st.tensors() {
            let var = vars
                .get_mut(&n)
                .ok_or_else(|| bad(&n, "unknown tensor for this network config".into()))?;
            let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
            if shape != var.size() || view.dtype() != safetensors::Dtype::F32 {
                return Err(bad(
                    &n,
                    format!("shape {shape:?}, expected {:?}", var.size()),
                ));
            }
            let vals: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if vals.iter().any(|v| !v.is_finite()) {
                return Err(bad(&n, "non-finite weights".into()));
            }
            tch::no_grad(|| var.copy_(&Tensor::from_slice(&vals).view(shape.as_slice())));
        }
        if st.len() != vars.len() {
            return Err(bad(
                "tensors",
                format!("{} tensors, the network has {}", st.len(), vars.len()),
            ));
        }
        Ok(model)
    }
}

mod erased {
    pub trait Json {
        fn to_json(&self) -> String;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> String {
            serde_json::to_string(self).unwrap_or_default()
        }
    }
}

/// End-effector position errors (m), Table VI style.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct ErrorStats {
    pub max: f64,
    pub mean: f64,
    pub median: f64,
    pub frames: i64,
}

/// Per-frame per-end-effector position errors `[N * E]` of the model on `set`. End effectors are
/// the `end_effectors` links of `robot.toml` that appear in the mapping table.
pub fn end_effector_errors(
    model: &IkModel,
    robot: &Robot,
    losses: &IkLosses,
    set: &PoseSet,
) -> Result<Tensor> {
    end_effector_errors_of(robot, losses, &model.predict(&set.pose), &set.target)
}

/// RMS second derivative (units per s^2, per element) of the rows of `x` `[N, ...]`, which
/// hold clips one after another, each `(frames, fps)` of `clips`: the jitter of a signal along
/// time. `None` when no clip has three frames.
pub fn accel_rms(x: &Tensor, clips: &[(i64, f64)]) -> Option<f64> {
    let x = x.flatten(1, -1).to_kind(Kind::Double);
    let (mut sq, mut n, mut start) = (0.0, 0.0, 0i64);
    for &(len, fps) in clips {
        if len >= 3 {
            let c = x.narrow(0, start, len);
            let a = (c.narrow(0, 2, len - 2) - c.narrow(0, 1, len - 2) * 2.0
                + c.narrow(0, 0, len - 2))
                * (fps * fps);
            sq += a.square().sum(Kind::Double).double_value(&[]);
            n += ((len - 2) * x.size()[1]) as f64;
        }
        start += len;
    }
    (n > 0.0).then(|| (sq / n).sqrt())
}

/// Per-frame per-end-effector position errors `[N * E]` of joint positions `q` `[N, dof]`
/// against the targets `[N, P, 3]` of a pose set.
pub fn end_effector_errors_of(
    robot: &Robot,
    losses: &IkLosses,
    q: &Tensor,
    target: &Tensor,
) -> Result<Tensor> {
    let ee: Vec<i64> = end_effector_pairs(robot, &losses.map)
        .into_iter()
        .map(|p| p as i64)
        .collect();
    if ee.is_empty() {
        return Err(RetargetError::Invalid {
            path: robot.dir.join("robot.toml"),
            field: "end_effectors".into(),
            msg: "no end effector appears in the mapping table".into(),
        });
    }
    let ee = Tensor::from_slice(&ee);
    tch::no_grad(|| {
        let mut out = vec![];
        for (q, t) in q.split(2048, 0).iter().zip(target.split(2048, 0).iter()) {
            let r = losses.robot_pairs(robot, q)?;
            let d = (r - t)
                .index_select(1, &ee)
                .square()
                .sum_dim_intlist(-1, false, Kind::Float)
                .sqrt();
            out.push(d.flatten(0, -1));
        }
        Ok(Tensor::cat(&out, 0))
    })
}

/// The mapping pair of each end effector: the pair of the end-effector link itself or, when the
/// table maps a link above it (e.g. the wrist pitch link below a wrist yaw end effector), of the
/// nearest mapped ancestor.
pub fn end_effector_pairs(robot: &Robot, map: &MappingIndex) -> Vec<usize> {
    let mut out = vec![];
    for &ee in &robot.resolved.end_effectors {
        let mut link = Some(ee);
        while let Some(l) = link {
            if let Some(p) = map.link.iter().position(|&m| m == l) {
                if map.human[p] != 0 && !out.contains(&p) {
                    out.push(p);
                }
                break;
            }
            link = robot.model.parent_link(l);
        }
    }
    out
}

pub fn error_stats(
    model: &IkModel,
    robot: &Robot,
    losses: &IkLosses,
    set: &PoseSet,
) -> Result<ErrorStats> {
    let e = end_effector_errors(model, robot, losses, set)?;
    Ok(ErrorStats::of(&e, set.len()))
}

impl ErrorStats {
    /// Max, mean and median of per-end-effector errors `e` over `frames` frames.
    pub fn of(e: &Tensor, frames: i64) -> ErrorStats {
        let e = e.to_kind(Kind::Double);
        ErrorStats {
            max: e.max().double_value(&[]),
            mean: e.mean(Kind::Double).double_value(&[]),
            median: e.median().double_value(&[]),
            frames,
        }
    }
}

/// Train / validation sets from clips plus random poses (80:20 by default, shuffled with the
/// config seed).
pub fn build_datasets(
    clips: &[MotionClip],
    cal: &Calibration,
    map: &MappingIndex,
    cfg: &TrainConfig,
) -> Result<(PoseSet, PoseSet)> {
    cfg.validate()?;
    tch::manual_seed(cfg.seed);
    let frames: Vec<Tensor> = clips
        .iter()
        .map(|c| clip_poses(c, cfg.stride_of(c)))
        .collect();
    if frames.is_empty() {
        return Err(RetargetError::Invalid {
            path: "<training clips>".into(),
            field: "clips".into(),
            msg: "no training clips".into(),
        });
    }
    let base = Tensor::cat(&frames, 0);
    let n_clip = base.size()[0];
    let base = match cfg.max_clip_frames {
        Some(m) if (m as i64) < n_clip => {
            // Evenly spaced: frame floor((i + 1/2) n / m) for i < m, the same whatever the seed.
            let idx: Vec<i64> = (0..m as i64)
                .map(|i| ((2 * i + 1) * n_clip) / (2 * m as i64))
                .collect();
            tracing::info!(
                frames = n_clip,
                kept = m,
                "training clip frames capped by train.max_clip_frames"
            );
            base.index_select(0, &Tensor::from_slice(&idx))
        }
        _ => base,
    };
    let rand = random_poses(
        &base,
        cfg.random_poses,
        cfg.random_scale,
        cfg.random_trunk_scale,
        cfg.random_hinges,
        cfg.random_spread,
    );
    let n_arm = ((cfg.random_poses as f64) * cfg.random_arm_fraction).round() as i64;
    let rand = if n_arm > 0 {
        let arms = with_arm_range_of_motion(&rand.narrow(0, 0, n_arm));
        Tensor::cat(&[arms, rand.narrow(0, n_arm, cfg.random_poses - n_arm)], 0)
    } else {
        rand
    };
    let rand = if cfg.random_trunk_lean > 0.0 {
        with_trunk_lean(&rand, cfg.random_trunk_lean)
    } else {
        rand
    };
    let rand = if cfg.random_pelvis_tilt > 0.0 {
        with_pelvis_tilt(&rand, cfg.random_pelvis_tilt)
    } else {
        rand
    };
    let all = pose_set(Tensor::cat(&[base, rand], 0), cal, map);
    let n = all.len();
    let perm = Tensor::randperm(n, (Kind::Int64, Device::Cpu));
    let n_val = ((n as f64) * cfg.val_fraction).round() as i64;
    let val = all.select(&perm.narrow(0, 0, n_val));
    let train = all.select(&perm.narrow(0, n_val, n - n_val));
    Ok((train, val))
}

/// Estimated seconds of the per-frame labelling of `frames` training poses over all its
/// passes ([`labelling_passes`]) on `threads` threads: 300 optimisation steps of a pose took
/// 14.6 ms of one core of a Zen 1 EPYC (9,808 poses in 143 s on one thread, 85 s on two), and
/// the time is linear in the poses and the steps.
pub fn labelling_estimate_s(frames: i64, cfg: &TrainConfig, threads: usize) -> f64 {
    let per_pose = 14.6e-3 * cfg.teacher_iterations as f64 / 300.0;
    // Two threads gave 1.68x, not 2x (docs/experiments.md).
    let speedup = 1.0 + 0.68 * (threads.max(1) - 1) as f64;
    frames as f64 * per_pose * labelling_passes(cfg) as f64 / speedup
}

/// Passes of the per-frame optimisation over the training poses: the first labels, and the
/// relabels when they are made by it (those by `refine` cost next to nothing).
pub fn labelling_passes(cfg: &TrainConfig) -> usize {
    match cfg.relabel_by {
        Relabel::Optimize => cfg.teacher_relabels + 1,
        Relabel::Refine => 1,
    }
}

/// What training measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    pub parameters: i64,
    pub train_s: f64,
    pub initial_val: ErrorStats,
    pub final_val: ErrorStats,
    pub final_train: ErrorStats,
    /// Loss and validation error along the way (not in the printed JSON: see
    /// [`super::curve::plot_learning_curve`]).
    #[serde(skip)]
    pub curve: super::curve::LearningCurve,
}

/// Learning rate at `step`: linear warm-up, then cosine decay to 5 % of `lr`.
pub fn lr_at(cfg: &TrainConfig, step: usize) -> f64 {
    if step < cfg.warmup_steps {
        return cfg.lr * (step + 1) as f64 / cfg.warmup_steps as f64;
    }
    let span = (cfg.steps.saturating_sub(cfg.warmup_steps)).max(1) as f64;
    cosine_decay(cfg.lr, (step - cfg.warmup_steps) as f64 / span)
}

/// `lr` at progress `t` in [0, 1] of a cosine decay to 5 % of it (`t` past 1 stays at 5 %).
pub fn cosine_decay(lr: f64, t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
}

/// Trains a fresh network on `train`, reporting validation errors on `val`.
///
/// Each batch is split into `train.shards` parts computed on as many copies of the network,
/// as many at once as rayon's pool has threads (`RAYON_NUM_THREADS`, the binaries'
/// `threads=`), each on its own OS thread with one intra-op thread; the weights depend on the
/// seed and the shard count, not on the thread count.
pub fn train(
    robot: &Robot,
    calibration: Calibration,
    config: IkConfig,
    train: &PoseSet,
    val: &PoseSet,
) -> Result<(IkModel, TrainReport)> {
    // One intra-op thread per worker: libtorch splits reductions by thread count, so the same
    // seed gave different weights at 1 and 2 threads (measured).
    let prev = tch::get_num_threads();
    tch::set_num_threads(1);
    let out = train_sharded(
        robot,
        calibration,
        config,
        train,
        val,
        rayon::current_num_threads(),
    );
    tch::set_num_threads(prev);
    out
}

/// One shard's inputs: its rows of the batch, its teacher labels, and the input noise of
/// `L_disturb` for its first rows (drawn on the calling thread, so that the global generator
/// is read in one order).
struct ShardBatch {
    pose: Tensor,
    target: Tensor,
    teacher: Option<Tensor>,
    noise: Option<Tensor>,
    /// Rows of the shard on which `L_disturb` and `L_sym` are evaluated.
    regularizer_rows: i64,
}

/// What a shard's step reports: the weighted terms
/// `[dist, limit, disturb, sym, single_dof, teacher]`, the raw `[disturb, sym]`, `L_dist`, the
/// total (each of the shard's own batch, before the shard's share is taken).
struct ShardOut {
    parts: [f64; 6],
    terms: [f64; 2],
    dist: f64,
    loss: f64,
}

/// Per-step weights of the terms.
#[derive(Clone, Copy)]
struct StepWeights {
    disturb: f64,
    teacher: f64,
    /// The shard's share of the step's loss (1 / shards).
    share: f64,
}

/// Forward and backward of one shard on `model`, whose gradients it leaves the shard's share
/// of the batch loss.
fn shard_step(
    model: &mut IkModel,
    losses: &IkLosses,
    robot: &Robot,
    b: ShardBatch,
    sw: StepWeights,
) -> Result<ShardOut> {
    let w = &model.config.loss;
    for mut v in model.vs.trainable_variables() {
        v.zero_grad();
    }
    let q = model.net.forward_t(&b.pose, true);
    let l_dist = losses.dist(robot, &q, &b.target)?;
    // The smoothness and symmetry terms each run the network again; a slice of the batch
    // estimates them well enough at a fraction of the cost.
    let nr = b.regularizer_rows;
    let (reg_pose, reg_q) = (b.pose.narrow(0, 0, nr), q.narrow(0, 0, nr));
    let mut loss = &l_dist * w.dist;
    let mut parts = [loss.double_value(&[]), 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut add = |loss: &mut Tensor, k: usize, term: Tensor| {
        parts[k] = term.double_value(&[]);
        *loss += term;
    };
    add(&mut loss, 1, losses.limit(&q) * w.limit);
    let mut terms = [0.0f64; 2];
    if let Some(n) = &b.noise {
        let l = losses.disturb_with(&model.net, &reg_pose, &reg_q, n, w.disturb_margin);
        terms[0] = l.double_value(&[]);
        add(&mut loss, 2, l * sw.disturb);
    }
    if w.sym > 0.0 {
        let l = losses.sym(&model.net, &reg_pose, &reg_q);
        terms[1] = l.double_value(&[]);
        add(&mut loss, 3, l * w.sym);
    }
    if w.single_dof > 0.0 {
        add(
            &mut loss,
            4,
            losses.single_dof(&q, &b.pose, w.single_dof_form) * w.single_dof,
        );
    }
    if let Some(t) = &b.teacher {
        add(
            &mut loss,
            5,
            (&q - t).square().mean(Kind::Float) * sw.teacher,
        );
    }
    let lv = loss.double_value(&[]);
    if lv.is_finite() {
        (loss * sw.share).backward();
    }
    Ok(ShardOut {
        parts,
        terms,
        dist: l_dist.double_value(&[]),
        loss: lv,
    })
}

fn train_sharded(
    robot: &Robot,
    calibration: Calibration,
    config: IkConfig,
    train: &PoseSet,
    val: &PoseSet,
    threads: usize,
) -> Result<(IkModel, TrainReport)> {
    tch::manual_seed(config.train.seed);
    let mut model = IkModel::new(robot, calibration, config);
    let losses = IkLosses::new(robot, Device::Cpu)?;
    let cfg = model.config.train.clone();
    let w = model.config.loss.clone();
    cfg.validate()?;
    let shards = cfg.shards;
    let workers = threads.clamp(1, shards);
    // Shard 0 runs on `model`; shard k on `replicas[k - 1]`, with its own loss tensors.
    let mut replicas = (1..shards)
        .map(|_| Ok((model.try_clone(robot)?, IkLosses::new(robot, Device::Cpu)?)))
        .collect::<Result<Vec<_>>>()?;
    let initial_val = error_stats(&model, robot, &losses, val)?;
    let mut curve = super::curve::LearningCurve {
        train: vec![],
        val: vec![(0, initial_val.mean, initial_val.median)],
    };
    let mut opt = nn::AdamW {
        wd: cfg.weight_decay,
        ..Default::default()
    }
    .build(&model.vs, cfg.lr)
    .map_err(RetargetError::Tch)?;
    let start = Instant::now();
    let n = train.len();
    let opt_cfg = OptimizeConfig {
        iterations: cfg.teacher_iterations,
        threads,
        ..Default::default()
    };
    let relabel_every = cfg.steps / (cfg.teacher_relabels + 1);
    let relabel_refiner = match cfg.relabel_by {
        Relabel::Refine => Some(super::refine::Refiner::new(
            robot,
            &losses.map,
            super::refine::RefineConfig {
                iterations: 3,
                proximal: 1e-4,
                damping: 1e-4,
            },
        )?),
        Relabel::Optimize => None,
    };
    let mut teacher = if cfg.teacher > 0.0 {
        tracing::info!(
            frames = n,
            "labelling the training poses by per-frame optimisation IK"
        );
        let est = labelling_estimate_s(n, &cfg, threads);
        if est > 1800.0 {
            tracing::warn!(
                frames = n,
                passes = labelling_passes(&cfg),
                minutes = (est / 60.0).round(),
                "the per-frame labelling of this many training poses takes long (estimated \
                 from a Zen 1 EPYC); train.max_clip_frames, a larger train.clip_stride or \
                 fewer train.teacher_relabels shorten it"
            );
        }
        Some(optimize(robot, &losses, &w, train, None, &opt_cfg)?)
    } else {
        None
    };
    let bar = gbc_core::logging::progress_bar(cfg.steps as u64, format!("IK {}", model.robot));
    let names: Vec<String> = {
        let mut v: Vec<String> = model.vs.variables().into_keys().collect();
        v.sort();
        v
    };
    for step in 0..cfg.steps {
        if teacher.is_some()
            && cfg.teacher_relabels > 0
            && step > 0
            && step % relabel_every.max(1) == 0
            && step / relabel_every.max(1) <= cfg.teacher_relabels
        {
            let init = tch::no_grad(|| model.net.forward(&train.pose));
            tracing::info!(
                step,
                "relabelling the training poses from the network's answer"
            );
            // The refinement of `refine` relabels, else the per-frame optimisation.
            teacher = Some(match &relabel_refiner {
                Some(r) => r.refine(&init, &train.target)?,
                None => optimize(robot, &losses, &w, train, Some(&init), &opt_cfg)?,
            });
        }
        opt.set_lr(lr_at(&cfg, step));
        let frac = step as f64 / cfg.steps.max(1) as f64;
        let sw = StepWeights {
            disturb: w.disturb_start + (w.disturb_end - w.disturb_start) * frac,
            teacher: cfg.teacher + (cfg.teacher_end - cfg.teacher) * frac,
            share: 1.0 / shards as f64,
        };
        // Every random draw of the step, in shard order, on this thread.
        let idx = Tensor::randint(n, [cfg.batch_size], (Kind::Int64, Device::Cpu));
        let reg_total = cfg.regularizer_batch;
        let batches: Vec<ShardBatch> = idx
            .chunk(shards as i64, 0)
            .iter()
            .map(|ix| {
                let b = train.select(ix);
                let rows = (reg_total / shards as i64).clamp(1, b.len());
                let noise = (sw.disturb > 0.0).then(|| {
                    Tensor::randn(
                        [rows, NUM_BODY_JOINTS as i64, 3],
                        (Kind::Float, Device::Cpu),
                    ) * w.noise_std
                });
                ShardBatch {
                    pose: b.pose,
                    target: b.target,
                    teacher: teacher.as_ref().map(|t| t.index_select(0, ix)),
                    noise,
                    regularizer_rows: rows,
                }
            })
            .collect();
        let outs = run_shards(
            &mut model,
            &losses,
            &mut replicas,
            robot,
            batches,
            sw,
            workers,
        )?;
        let k = outs.len() as f64;
        let mean_of = |f: &dyn Fn(&ShardOut) -> f64| outs.iter().map(f).sum::<f64>() / k;
        let lv = mean_of(&|o| o.loss);
        if !lv.is_finite() {
            return Err(RetargetError::Invalid {
                path: "<IK training>".into(),
                field: format!("loss at step {step}"),
                msg: "non-finite loss".into(),
            });
        }
        // The shards' gradients summed in shard order, into shard 0's.
        tch::no_grad(|| {
            let master = model.vs.variables();
            for (rep, _) in &replicas {
                let rv = rep.vs.variables();
                for name in &names {
                    let (Some(t), Some(r)) = (master.get(name), rv.get(name)) else {
                        continue;
                    };
                    let (mut g, rg) = (t.grad(), r.grad());
                    if g.defined() && rg.defined() {
                        g += rg;
                    }
                }
            }
        });
        opt.step();
        for (rep, _) in replicas.iter_mut() {
            rep.vs.copy(&model.vs)?;
        }
        bar.inc(1);
        let dist = mean_of(&|o| o.dist);
        if step % super::curve::TRAIN_EVERY == 0 || step + 1 == cfg.steps {
            curve.train.push((step + 1, lv, dist.sqrt()));
        }
        if cfg.eval_every > 0 && (step + 1) % cfg.eval_every == 0 {
            let s = error_stats(&model, robot, &losses, val)?;
            curve.val.push((step + 1, s.mean, s.median));
            let p: Vec<f64> = (0..6).map(|i| mean_of(&|o| o.parts[i])).collect();
            tracing::info!(
                step = step + 1,
                loss = lv,
                dist_rms_m = dist.sqrt(),
                disturb = mean_of(&|o| o.terms[0]),
                sym_rms_rad = mean_of(&|o| o.terms[1]).sqrt(),
                weighted = format!(
                    "dist {:.1} limit {:.1} disturb {:.1} sym {:.1} single_dof {:.1} teacher {:.1}",
                    p[0], p[1], p[2], p[3], p[4], p[5]
                ),
                val_mean_m = s.mean,
                val_median_m = s.median,
                "IK training"
            );
        }
    }
    bar.finish_and_clear();
    let train_s = start.elapsed().as_secs_f64();
    let final_val = error_stats(&model, robot, &losses, val)?;
    let final_train = error_stats(&model, robot, &losses, train)?;
    if curve.val.last().is_none_or(|p| p.0 != cfg.steps) {
        curve
            .val
            .push((cfg.steps, final_val.mean, final_val.median));
    }
    let report = TrainReport {
        parameters: num_parameters(&model.vs),
        train_s,
        initial_val,
        final_val,
        final_train,
        curve,
    };
    Ok((model, report))
}

/// Runs the shards' steps, `workers` at once (worker `j` takes shards j, j + workers, ...),
/// and returns their reports in shard order.
fn run_shards(
    model: &mut IkModel,
    losses: &IkLosses,
    replicas: &mut [(IkModel, IkLosses)],
    robot: &Robot,
    batches: Vec<ShardBatch>,
    sw: StepWeights,
    workers: usize,
) -> Result<Vec<ShardOut>> {
    let mut batches = batches.into_iter();
    let Some(first) = batches.next() else {
        return Ok(vec![]);
    };
    if workers <= 1 {
        let mut outs = vec![shard_step(model, losses, robot, first, sw)?];
        for ((rep, rl), b) in replicas.iter_mut().zip(batches) {
            outs.push(shard_step(rep, rl, robot, b, sw)?);
        }
        return Ok(outs);
    }
    // Shards 1.. go to the other workers; worker 0 (this thread) takes shard 0 and every
    // `workers`-th replica after it.
    let mut shares: Vec<Vec<(usize, &mut IkModel, &mut IkLosses, ShardBatch)>> =
        (0..workers).map(|_| vec![]).collect();
    for (i, ((rep, rl), b)) in replicas.iter_mut().zip(batches).enumerate() {
        let shard = i + 1;
        shares[shard % workers].push((shard, rep, rl, b));
    }
    let mine = std::mem::take(&mut shares[0]);
    let joined: Vec<super::optimize::Joined<ShardOut>>;
    let own: Result<Vec<(usize, ShardOut)>>;
    (own, joined) = std::thread::scope(|s| {
        let handles: Vec<_> = shares
            .into_iter()
            .skip(1)
            .map(|share| {
                s.spawn(move || -> Result<Vec<(usize, ShardOut)>> {
                    // OpenMP's thread count is per thread: a new one would start teams of
                    // every core.
                    tch::set_num_threads(1);
                    share
                        .into_iter()
                        .map(|(k, m, l, b)| Ok((k, shard_step(m, &*l, robot, b, sw)?)))
                        .collect()
                })
            })
            .collect();
        let own = (|| -> Result<Vec<(usize, ShardOut)>> {
            let mut v = vec![(0, shard_step(model, losses, robot, first, sw)?)];
            for (k, m, l, b) in mine {
                v.push((k, shard_step(m, &*l, robot, b, sw)?));
            }
            Ok(v)
        })();
        (own, handles.into_iter().map(|h| h.join()).collect())
    });
    super::optimize::gather(
        own?,
        joined,
        "<IK training>".into(),
        "worker thread",
        "a worker thread panicked",
    )
}

/// The training clips of `cfg.motions` and the held-out library clips (the test set), each
/// held-out clip left out of the training clips wherever the library appears in them.
pub fn training_clips(cfg: &TrainConfig) -> Result<(Vec<MotionClip>, Vec<MotionClip>)> {
    // First, so that an unknown held-out name fails before any motion file is read.
    let test = cfg
        .held_out_clips
        .iter()
        .map(|n| crate::motion::library::generate(n))
        .collect::<Result<_>>()?;
    let held_out =
        |j: &Job| matches!(&j.source, Source::Library(n) if cfg.held_out_clips.contains(n));
    // Named by the key as well as the file: the user wrote the path in `train.motions`.
    let train = read_motion_sets(&cfg.motions, held_out).map_err(|e| RetargetError::Invalid {
        path: "<train>".into(),
        field: "train.motions".into(),
        msg: e.to_string(),
    })?;
    Ok((train, test))
}

/// Whether `motions` is the default, the built-in library alone (left out of serialised
/// configs, so that the networks trained before the key existed keep their cache keys).
fn is_library_only(motions: &[String]) -> bool {
    motions == ["library"]
}

#[cfg(test)]
mod tests {
    use super::{TrainConfig, training_clips};

    type Edit = fn(&mut TrainConfig);

    #[test]
    fn bad_training_settings_are_rejected_by_name() {
        assert!(TrainConfig::default().validate().is_ok());
        let cases: [(&str, Edit); 12] = [
            ("train.motions", |c| c.motions.clear()),
            ("train.max_clip_frames", |c| c.max_clip_frames = Some(0)),
            ("train.clip_stride", |c| c.clip_stride = 0),
            ("train.clip_stride_s", |c| c.clip_stride_s = Some(0.0)),
            ("train.shards", |c| c.shards = 0),
            ("train.regularizer_batch", |c| c.regularizer_batch = 0),
            ("train.regularizer_batch", |c| c.regularizer_batch = 513),
            ("train.shards", |c| c.shards = 513),
            ("train.batch_size", |c| c.batch_size = 0),
            ("train.val_fraction", |c| c.val_fraction = f64::NAN),
            ("train.random_arm_fraction", |c| c.random_arm_fraction = 1.5),
            ("train.lr", |c| c.lr = -1.0),
        ];
        for (field, edit) in cases {
            let mut c = TrainConfig::default();
            edit(&mut c);
            let msg = c.validate().expect_err(field).to_string();
            assert!(msg.contains(field), "{field}: {msg}");
        }
    }

    #[test]
    fn training_motions_add_to_the_library_and_keep_the_default_key() {
        // The default serialises as before the key existed: cached networks keep their keys.
        let json = serde_json::to_value(TrainConfig::default()).unwrap();
        assert!(json.get("motions").is_none(), "{json}");
        assert!(json.get("clip_stride_s").is_none(), "{json}");
        assert!(json.get("max_clip_frames").is_none(), "{json}");
        assert!(json.get("relabel_by").is_none(), "{json}");

        let dir = std::env::temp_dir().join(format!("gbc-train-motions-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let take = dir.join("take.npz");
        let squat = crate::motion::library::generate("squat").unwrap();
        crate::motion::amass::write_amass(&squat, &take).unwrap();
        let cfg = TrainConfig {
            motions: vec![
                "library:walk,wave".into(),
                take.to_string_lossy().into_owned(),
            ],
            ..TrainConfig::default()
        };
        let json = serde_json::to_value(&cfg).unwrap();
        let back: TrainConfig = serde_json::from_value(json).unwrap();
        assert_eq!(back, cfg);

        // `wave` is held out by default: out of training, in the test set, even when named.
        let (train, test) = training_clips(&cfg).unwrap();
        let names: Vec<&str> = train.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(train.len(), 2, "{names:?}");
        assert_eq!(names[0], "walk");
        assert_eq!(train[1].num_frames(), squat.num_frames());
        assert_eq!(train[1].source.as_deref(), Some(take.as_path()));
        let held: Vec<&str> = test.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(held, ["walk_fast", "wave"]);

        // A stride in seconds follows each clip's rate: 1/3 s is 10 frames at 30 fps, 40 at
        // 120; unset, every clip takes `clip_stride` frames.
        let mut fast = train[0].clone();
        fast.fps = 120.0;
        let timed = TrainConfig {
            clip_stride_s: Some(1.0 / 3.0),
            ..cfg.clone()
        };
        assert_eq!(
            (timed.stride_of(&train[0]), timed.stride_of(&fast)),
            (10, 40)
        );
        assert_eq!((cfg.stride_of(&train[0]), cfg.stride_of(&fast)), (10, 10));

        let missing = TrainConfig {
            motions: vec![dir.join("none.bvh").to_string_lossy().into_owned()],
            ..TrainConfig::default()
        };
        let e = training_clips(&missing).unwrap_err().to_string();
        assert!(e.contains("train.motions") && e.contains("none.bvh"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
