//! Training data of the IK network: body poses with their calibrated human targets.
//!
//! Poses are the 22 body-joint rotation vectors of a clip frame with the root replaced by the
//! canonical orientation (facing +x, upright): the IK maps the body pose relative to the pelvis,
//! the root trajectory is not its business. Targets are the mapped human joints of the calibrated
//! skeleton, root-relative, scaled by `alpha`.

use tch::{Device, Kind, Tensor};

use glam::{DQuat, DVec3};

use crate::calibration::{Calibration, MappingIndex, canonical_root};
use crate::human::fk::forward_kinematics_quat;
use crate::human::frames::axis_angle_to_quat;
use crate::human::skeleton::{HumanSkeleton, NUM_BODY_JOINTS, NUM_JOINTS};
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

/// Per-body-joint, per-axis standard deviation (rad) of the random pose perturbations (added
/// to the rotation vector): large at the hips and shoulders, small along the spine and at the
/// extremities, as in human range of motion. Knees and elbows are hinges (flexion about the
/// local x and y axes of SMPL's rest frame): with `hinges`, their noise is about that axis
/// only, since a twisted or side-bent shank asks for a compromise no robot hinge can meet.
pub fn joint_noise_std(hinges: bool) -> [[f64; 3]; NUM_BODY_JOINTS] {
    let iso = |s: f64| [s, s, s];
    let (knee, elbow) = if hinges {
        ([0.30, 0.03, 0.03], [0.03, 0.40, 0.03])
    } else {
        (iso(0.30), iso(0.40))
    };
    [
        iso(0.0), // pelvis: canonical
        iso(0.35),
        iso(0.35), // hips
        iso(0.15), // spine1
        knee,
        knee,
        iso(0.10), // spine2
        iso(0.20),
        iso(0.20), // ankles
        iso(0.10), // spine3
        iso(0.10),
        iso(0.10), // feet
        iso(0.15), // neck
        iso(0.15),
        iso(0.15), // collars
        iso(0.15), // head
        iso(0.45),
        iso(0.45), // shoulders
        elbow,
        elbow,
        iso(0.25),
        iso(0.25), // wrists
    ]
}

/// The trunk's body joints: spine1-3, neck, collars and head. The procedural library keeps
/// them near zero; real mocap bends them 0.3-0.5 rad against each other.
pub const TRUNK_JOINTS: [usize; 7] = {
    use crate::human::skeleton::joint::*;
    [SPINE1, SPINE2, SPINE3, NECK, L_COLLAR, R_COLLAR, HEAD]
};

/// `n` random poses: a random base pose from `base` perturbed by Gaussian noise per joint and
/// axis ([`joint_noise_std`] times `scale`, the [`TRUNK_JOINTS`]' also times `trunk_scale`;
/// with `spread`, times a per-pose factor uniform in [0, 2), which covers both the
/// neighbourhood of real motion and poses far from it at the same mean spread). Uses the
/// global tch generator (seed it first).
pub fn random_poses(
    base: &Tensor,
    n: i64,
    scale: f64,
    trunk_scale: f64,
    hinges: bool,
    spread: bool,
) -> Tensor {
    let nb = base.size()[0];
    let idx = Tensor::randint(nb, [n], (Kind::Int64, Device::Cpu));
    let flat: Vec<f32> = joint_noise_std(hinges)
        .iter()
        .enumerate()
        .flat_map(|(j, s)| {
            let k = if TRUNK_JOINTS.contains(&j) {
                scale * trunk_scale
            } else {
                scale
            };
            s.map(|s| (s * k) as f32)
        })
        .collect();
    let std = Tensor::from_slice(&flat).view([1, NUM_BODY_JOINTS as i64, 3]);
    let spread = if spread {
        Tensor::rand([n, 1, 1], (Kind::Float, Device::Cpu)) * 2.0
    } else {
        Tensor::ones([n, 1, 1], (Kind::Float, Device::Cpu))
    };
    base.index_select(0, &idx)
        + Tensor::randn([n, NUM_BODY_JOINTS as i64, 3], (Kind::Float, Device::Cpu)) * std * spread
}

/// Largest shoulder rotation (rad, from SMPL's T-pose rest) of [`with_arm_range_of_motion`]:
/// enough to reach from the hanging arm (about 1.4 rad down) to the arm overhead.
pub const SHOULDER_RANGE_RAD: f64 = 2.0;
/// Largest elbow flexion (rad) of [`with_arm_range_of_motion`].
pub const ELBOW_RANGE_RAD: f64 = 2.5;

/// `pose` `[N, 22, 3]` with both arms redrawn over the human range of motion: each shoulder a
/// rotation uniform in the ball of radius [`SHOULDER_RANGE_RAD`] (hanging, forward, sideways,
/// overhead and everything between), each elbow a flexion uniform in [0, [`ELBOW_RANGE_RAD`]]
/// about its hinge axis. Perturbing recorded frames only explores near them: with the
/// library's hanging arms, an arm raised over the head (`wave`) is never seen.
pub fn with_arm_range_of_motion(pose: &Tensor) -> Tensor {
    use crate::human::skeleton::joint::{L_ELBOW, L_SHOULDER, R_ELBOW, R_SHOULDER};
    let n = pose.size()[0];
    let opts = (Kind::Float, Device::Cpu);
    let out = pose.copy();
    for j in [L_SHOULDER, R_SHOULDER] {
        // Uniform in the ball: a uniform direction, radius ~ R u^(1/3).
        let dir = Tensor::randn([n, 3], opts);
        let dir = &dir / dir.norm_scalaropt_dim(2, [1], true).clamp_min(1e-6);
        let r = Tensor::rand([n, 1], opts).pow_tensor_scalar(1.0 / 3.0) * SHOULDER_RANGE_RAD;
        out.select(1, j as i64).copy_(&(dir * r));
    }
    // Elbows flex about SMPL's local y: negative on the left, positive on the right.
    for (j, sign) in [(L_ELBOW, -1.0), (R_ELBOW, 1.0)] {
        let e = Tensor::rand([n], opts) * (sign * ELBOW_RANGE_RAD);
        let zero = Tensor::zeros([n], opts);
        out.select(1, j as i64)
            .copy_(&Tensor::stack(&[&zero, &e, &zero], 1));
    }
    out
}

/// `pose` `[N, 22, 3]` with the pelvis tilted against the body: the local rotations of the
/// pelvis's children (both hips and spine1) turned by one random rotation about the pelvis's
/// lateral (x) and forward (z) axes, normal with `std` rad on each. The legs and the trunk
/// keep their shape and the pelvis frame alone turns, as in real mocap, where the pelvis
/// tilts 10-20 degrees against the legs and trunk (CMU 131_01) while the procedural library
/// keeps it aligned with them. Uses the global tch generator.
pub fn with_pelvis_tilt(pose: &Tensor, std: f64) -> Tensor {
    use crate::human::skeleton::joint::{L_HIP, R_HIP, SPINE1};
    turn_in_pelvis_frame(pose, std, &[L_HIP, R_HIP, SPINE1])
}

/// `pose` `[N, 22, 3]` with the upper body leaning against the pelvis: spine1's local rotation
/// turned by a random rotation about the pelvis's lateral (x) and forward (z) axes, normal
/// with `std` rad on each, so that the shoulders, arms and head move together while the legs
/// stay. In the procedural library the shoulders sit at one place in the pelvis frame, so the
/// network can read the needed robot elbow from the human elbow's bend; real mocap leans the
/// trunk back and forth (CMU 131_01, standing: the shoulders 9 cm further back than the
/// library puts them), and then only the wrist's place tells. Uses the global tch
/// generator.
pub fn with_trunk_lean(pose: &Tensor, std: f64) -> Tensor {
    turn_in_pelvis_frame(pose, std, &[crate::human::skeleton::joint::SPINE1])
}

/// The local rotations of `joints` (children of the pelvis) turned by one random rotation per
/// pose about the pelvis's x and z axes, normal with `std` rad on each.
fn turn_in_pelvis_frame(pose: &Tensor, std: f64, joints: &[usize]) -> Tensor {
    use crate::human::frames::quat_to_axis_angle;
    let n = pose.size()[0];
    let axes = Tensor::from_slice(&[std as f32, 0.0, std as f32]).view([1, 3]);
    let tilt = Tensor::randn([n, 3], (Kind::Float, Device::Cpu)) * axes;
    // Contiguous 1-D f32 tensors: the conversions cannot fail.
    let tilt = Vec::<f32>::try_from(tilt.reshape([-1])).expect("f32 tilt");
    let mut flat = Vec::<f32>::try_from(pose.to_kind(Kind::Float).reshape([-1])).expect("f32 pose");
    let v = |s: &[f32]| DVec3::new(s[0] as f64, s[1] as f64, s[2] as f64);
    let stride = 3 * NUM_BODY_JOINTS;
    for (p, t) in flat.chunks_exact_mut(stride).zip(tilt.chunks_exact(3)) {
        let t = axis_angle_to_quat(v(t));
        for &j in joints {
            let r = &mut p[3 * j..3 * j + 3];
            let turned = quat_to_axis_angle(t * axis_angle_to_quat(v(r)));
            r.copy_from_slice(&turned.as_vec3().to_array());
        }
    }
    Tensor::from_slice(&flat).view([n, NUM_BODY_JOINTS as i64, 3])
}

/// Targets `[N, P, 3]` (f32) of poses `[N, 22, 3]` under a calibration: [`frame_targets`]
/// per pose on rayon's threads (the same bits whatever the thread count). On the CPU rather
/// than through the batched tch FK, whose chained libtorch ops took ~70 % of the refined
/// answer's time over the network's (`perf`, docs/experiments.md).
pub fn targets(pose: &Tensor, cal: &Calibration, map: &MappingIndex) -> Tensor {
    use rayon::prelude::*;
    let n = pose.size()[0];
    let p = map.human.len();
    let skel = cal.skeleton();
    let mut out = vec![0.0f32; n as usize * 3 * p];
    fn run<T: Copy + Into<f64> + Sync>(
        flat: &[T],
        out: &mut [f32],
        skel: &HumanSkeleton,
        alpha: f64,
        map: &MappingIndex,
    ) {
        let p = map.human.len().max(1);
        out.par_chunks_mut(3 * p)
            .zip(flat.par_chunks(3 * NUM_BODY_JOINTS))
            .for_each(|(o, q)| frame_targets(q, skel, alpha, map, o));
    }
    // Contiguous tensors of their own kind: the conversions cannot fail. An f32 pose is read
    // as it is (a kind conversion of a whole batch would run on libtorch's threads, which
    // then spin against rayon's).
    if pose.kind() == Kind::Double {
        let flat = Vec::<f64>::try_from(pose.reshape([-1])).expect("f64 pose");
        run(&flat, &mut out, &skel, cal.alpha, map);
    } else {
        let flat = Vec::<f32>::try_from(pose.to_kind(Kind::Float).reshape([-1])).expect("f32 pose");
        run(&flat, &mut out, &skel, cal.alpha, map);
    }
    Tensor::from_slice(&out)
        .view([n, p as i64, 3])
        .to_device(pose.device())
}

/// The calibrated human joints of the mapping table for one body pose (`22 x 3` rotation
/// vectors, joint 0 the root orientation) into `out` (`P x 3`): pelvis-relative, times
/// `alpha`, by the f64 FK of `skel` (the hand joints at rest).
pub fn frame_targets<T: Copy + Into<f64>>(
    pose: &[T],
    skel: &HumanSkeleton,
    alpha: f64,
    map: &MappingIndex,
    out: &mut [f32],
) {
    let mut local = [DQuat::IDENTITY; NUM_JOINTS];
    for (j, l) in local.iter_mut().enumerate().take(NUM_BODY_JOINTS) {
        let v = DVec3::new(
            pose[3 * j].into(),
            pose[3 * j + 1].into(),
            pose[3 * j + 2].into(),
        );
        *l = axis_angle_to_quat(v);
    }
    let fk = forward_kinematics_quat(skel, &local, DVec3::ZERO);
    for (o, &h) in out.chunks_exact_mut(3).zip(&map.human) {
        let x = (fk.positions[h] - fk.positions[0]) * alpha;
        o.copy_from_slice(&x.as_vec3().to_array());
    }
}

/// A pose set of `pose` with its targets.
pub fn pose_set(pose: Tensor, cal: &Calibration, map: &MappingIndex) -> PoseSet {
    let target = targets(&pose, cal, map);
    PoseSet { pose, target }
}
