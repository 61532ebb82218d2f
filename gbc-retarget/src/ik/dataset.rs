//! Training data of the IK network: body poses with their calibrated human targets.
//!
//! Poses are the 22 body-joint rotation vectors of a clip frame with the root replaced by the
//! canonical orientation (facing +x, upright): the IK maps the body pose relative to the pelvis,
//! the root trajectory is not its business. Targets are the mapped human joints of the calibrated
//! skeleton, root-relative, scaled by `alpha`.

use tch::{Device, Kind, Tensor};

use crate::calibration::{Calibration, MappingIndex, canonical_root, human_pair_positions};
use crate::human::skeleton::NUM_BODY_JOINTS;
use crate::motion::MotionClip;

/// A set of poses `[N, 22, 3]` and targets `[N, P, 3]` (f32).
#[derive(Debug)]
pub struct PoseSet {
    pub pose: Tensor,
    pub target: Tensor,
}

impl PoseSet {
    pub fn len(&self) -> i64 {
        self.pose.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Rows `idx` (a `[n]` int64 tensor).
    pub fn select(&self, idx: &Tensor) -> PoseSet {
        PoseSet {
            pose: self.pose.index_select(0, idx),
            target: self.target.index_select(0, idx),
        }
    }

    pub fn cat(sets: &[&PoseSet]) -> PoseSet {
        let p: Vec<&Tensor> = sets.iter().map(|s| &s.pose).collect();
        let t: Vec<&Tensor> = sets.iter().map(|s| &s.target).collect();
        PoseSet {
            pose: Tensor::cat(&p, 0),
            target: Tensor::cat(&t, 0),
        }
    }
}

/// Body poses `[N, 22, 3]` of every `stride`-th frame of `clip` (canonical root).
pub fn clip_poses(clip: &MotionClip, stride: usize) -> Tensor {
    let root = canonical_root();
    let mut flat = vec![];
    for f in (0..clip.num_frames()).step_by(stride.max(1)) {
        flat.extend_from_slice(&root);
        for r in &clip.rotations[f][1..NUM_BODY_JOINTS] {
            flat.extend_from_slice(&r.to_array());
        }
    }
    let n = (flat.len() / (3 * NUM_BODY_JOINTS)) as i64;
    Tensor::from_slice(&flat)
        .view([n, NUM_BODY_JOINTS as i64, 3])
        .to_kind(Kind::Float)
}

/// Per-body-joint standard deviation (rad) of the random pose perturbations: large at the hips
/// and shoulders, small along the spine and at the extremities, as in human range of motion.
pub fn joint_noise_std() -> [f64; NUM_BODY_JOINTS] {
    [
        0.0, // pelvis: canonical
        0.35, 0.35, // hips
        0.15, // spine1
        0.30, 0.30, // knees
        0.10, // spine2
        0.20, 0.20, // ankles
        0.10, // spine3
        0.10, 0.10, // feet
        0.15, // neck
        0.15, 0.15, // collars
        0.15, // head
        0.45, 0.45, // shoulders
        0.40, 0.40, // elbows
        0.25, 0.25, // wrists
    ]
}

/// `n` random poses: a random base pose from `base` perturbed by Gaussian noise per joint
/// ([`joint_noise_std`] times `scale`). Uses the global tch generator (seed it first).
pub fn random_poses(base: &Tensor, n: i64, scale: f64) -> Tensor {
    let nb = base.size()[0];
    let idx = Tensor::randint(nb, [n], (Kind::Int64, Device::Cpu));
    let std = Tensor::from_slice(&joint_noise_std().map(|s| (s * scale) as f32)).view([
        1,
        NUM_BODY_JOINTS as i64,
        1,
    ]);
    base.index_select(0, &idx)
        + Tensor::randn([n, NUM_BODY_JOINTS as i64, 3], (Kind::Float, Device::Cpu)) * std
}

/// Targets `[N, P, 3]` of poses `[N, 22, 3]` under a calibration, in chunks.
pub fn targets(pose: &Tensor, cal: &Calibration, map: &MappingIndex) -> Tensor {
    tch::no_grad(|| {
        let off = cal.offsets_tensor();
        let chunks: Vec<Tensor> = pose
            .to_kind(Kind::Double)
            .split(4096, 0)
            .iter()
            .map(|p| human_pair_positions(p, &off, map) * cal.alpha)
            .collect();
        Tensor::cat(&chunks, 0).to_kind(Kind::Float)
    })
}

/// A pose set of `pose` with its targets.
pub fn pose_set(pose: Tensor, cal: &Calibration, map: &MappingIndex) -> PoseSet {
    let target = targets(&pose, cal, map);
    PoseSet { pose, target }
}
