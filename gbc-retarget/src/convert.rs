//! Sequence conversion (paper III-A.3): a human [`MotionClip`] -> robot reference clip(s).
//!
//! 1. The trained IK network maps each frame's body pose (canonical root) to joint positions,
//!    clamped to the URDF limits.
//! 2. The root translation is the human pelvis trajectory scaled by the calibrated `alpha`; the
//!    root orientation is the pelvis' global rotation carried over with the frame conversion
//!    (the SMPL body frame, y up / z forward, to the robot's x forward / z up).
//! 3. Post-processing ([`crate::postprocess`]): resampling, zero-phase low-pass, limits again.
//! 4. Reference signals with ground alignment ([`gbc_core::reference::signals`]), the cycle,
//!    and the mirrored copy.

pub mod pipeline;
pub mod plot;

use glam::DQuat;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use gbc_core::reference::ReferenceClip;
use gbc_core::reference::signals::{
    SignalOptions, Symmetry, Trajectory, clip_from_trajectory_with_info, mirror_clip,
};
use gbc_core::robot::description::Robot;

use crate::calibration::MappingIndex;
use crate::error::{Result, RetargetError};
use crate::human::frames::{SMPL_TO_WORLD, axis_angle_to_quat};
use crate::ik::IkLosses;
use crate::ik::dataset::{clip_poses, pose_set};
use crate::ik::refine::{RefineConfig, Refiner};
use crate::ik::train::{IkModel, end_effector_pairs};
use crate::motion::MotionClip;
use crate::postprocess::{PostprocessConfig, RobotTrajectory, find_cycle, postprocess};

/// Settings of [`convert_clip`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConvertConfig {
    pub postprocess: PostprocessConfig,
    pub signals: SignalOptions,
    /// Also produce the mirrored copy of each clip.
    pub mirror: bool,
    /// Gauss-Newton refinement of the network's answer (`ik::refine`); `iterations = 0`
    /// stores the network's answer itself.
    pub refine: RefineConfig,
}

/// Default swing-foot clearance of the pipeline (m).
pub const SWING_CLEARANCE: f32 = 0.01;
/// Default contact-label height of the pipeline (m).
pub const CONTACT_HEIGHT: f32 = 0.005;

impl Default for ConvertConfig {
    fn default() -> Self {
        ConvertConfig {
            postprocess: PostprocessConfig::default(),
            // Debounced contacts: the IK's frame-to-frame jitter crosses the speed threshold.
            // Planted feet locked: measured on the library's walk clip, the lower foot slid at
            // 0.26 m/s (median) and was never slow enough to count as a contact. Planted feet
            // grounded: with one alignment shift per clip, kinematic replay in rapier found the
            // planted feet of `idle` hovering 1-3 mm (no contact) in 98 % of its frames. Swing
            // feet cleared: see `swing_clearance`. Contact labels within 5 mm of the ground:
            // planted feet end at 0 after grounding, and what the old 5 cm threshold added
            // were soles hovering millimetres up that no simulator touches (library, kinematic
            // replay in rapier: 0.972 -> 0.978 H1-2, 0.916 -> 0.935 G1; 2.5 mm: 0.979 / 0.950).
            signals: SignalOptions {
                contact_height: CONTACT_HEIGHT,
                contact_min_duration_s: 0.06,
                foot_lock: true,
                foot_ground: true,
                swing_clearance: SWING_CLEARANCE,
                ..SignalOptions::default()
            },
            mirror: true,
            refine: RefineConfig::default(),
        }
    }
}

/// What a conversion found, for the run report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipReport {
    pub name: String,
    pub source: String,
    pub source_frames: usize,
    pub source_fps: f64,
    pub frames: usize,
    pub duration_s: f32,
    /// End-effector position error of the IK against the calibrated human targets (m).
    pub ee_error_mean_m: f64,
    pub ee_error_max_m: f64,
    /// The same mean for the network's answer before `refine` (m).
    #[serde(default)]
    pub ee_error_network_mean_m: f64,
    /// Frames in contact and touch-downs, per foot (in `feet` order).
    pub contact_frames: Vec<usize>,
    pub touchdowns: Vec<usize>,
    pub cycle: Option<[usize; 2]>,
    pub ground_shift_m: f32,
    /// Mean horizontal speed of the planted feet before and after stance-foot locking (m/s).
    #[serde(default)]
    pub stance_slide_m_s: [f32; 2],
    pub clamped_values: usize,
    /// Kinematic replay in the simulator: agreement of the contact labels with its ground
    /// contacts (`None` until the replay ran).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact_replay: Option<gbc_envs::replay::ContactConsistency>,
    pub warnings: Vec<String>,
}

/// A converted clip: the reference clip, its mirror, the resampled raw joint trajectory (before
/// the low-pass, for plots) and the report.
#[derive(Clone, Debug)]
pub struct Converted {
    pub clip: ReferenceClip,
    pub mirror: Option<ReferenceClip>,
    pub raw: RobotTrajectory,
    pub report: ClipReport,
}

/// The first, sequential stage's output (the IK runs on tch's own threads): the raw robot
/// trajectory at the clip's own frame rate and what the report needs of it.
#[derive(Clone, Debug)]
pub struct RawClip {
    pub name: String,
    pub source: String,
    pub source_frames: usize,
    pub source_fps: f64,
    pub traj: RobotTrajectory,
    pub ee_error_mean_m: f64,
    pub ee_error_max_m: f64,
    /// The same mean for the network's answer before refinement.
    pub ee_error_network_mean_m: f64,
    pub clamped_values: usize,
}

/// Everything conversion needs about the robot, built once and shared by all clips.
pub struct Converter<'a> {
    pub robot: &'a Robot,
    pub model: &'a IkModel,
    pub losses: IkLosses,
    pub map: MappingIndex,
    pub symmetry: Symmetry,
    pub lower: Vec<f32>,
    pub upper: Vec<f32>,
    /// Mapping-pair indices of the end effectors (for the error metric).
    pub ee_pairs: Tensor,
    pub refiner: Refiner,
}

fn core(name: &str, field: &str, e: gbc_core::CoreError) -> RetargetError {
    RetargetError::Invalid {
        path: format!("<clip {name}>").into(),
        field: field.into(),
        msg: e.to_string(),
    }
}

/// Results tagged with the index of their item.
type Indexed<R> = Vec<(usize, R)>;

/// `f` over `items` with one [`Converter`] per worker thread, each with its own copy of the
/// network and one intra-op thread (the global torch setting is restored afterwards); results
/// in the order of `items`, and the same whatever `workers` is, since each item runs whole on
/// one thread. Measured on the library at 60 fps (2-core EPYC): the network takes 0.32 s per
/// minute of motion on one thread, where two intra-op threads on the same batches gain ~20 %;
/// two clips at a time use both cores fully.
pub fn par_convert<T, R, F>(
    robot: &Robot,
    model: &IkModel,
    refine: &RefineConfig,
    items: &[T],
    workers: usize,
    f: F,
) -> Result<Vec<R>>
where
    T: Sync,
    R: Send,
    F: Fn(&Converter, &T) -> R + Sync,
{
    let workers = workers.clamp(1, items.len().max(1));
    if workers == 1 {
        let conv = Converter::new(robot, model, refine)?;
        return Ok(items.iter().map(|x| f(&conv, x)).collect());
    }
    let models = (0..workers)
        .map(|_| model.try_clone(robot))
        .collect::<Result<Vec<_>>>()?;
    let prev = tch::get_num_threads();
    tch::set_num_threads(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let parts: Vec<std::thread::Result<Result<Indexed<R>>>> = std::thread::scope(|s| {
        let handles: Vec<_> = models
            .into_iter()
            .map(|m| {
                let (next, f) = (&next, &f);
                s.spawn(move || -> Result<Indexed<R>> {
                    // OpenMP's thread count is per thread: a new thread would start teams of
                    // every core.
                    tch::set_num_threads(1);
                    let conv = Converter::new(robot, &m, refine)?;
                    let mut out = vec![];
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(x) = items.get(i) else { break };
                        out.push((i, f(&conv, x)));
                    }
                    Ok(out)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join()).collect()
    });
    tch::set_num_threads(prev);
    crate::ik::optimize::gather(
        Vec::with_capacity(items.len()),
        parts,
        format!("<robot {}>", robot.desc.name).into(),
        "conversion worker",
        "a conversion thread panicked",
    )
}

/// Lower and upper position limits per DoF, in the robot's DoF order.
pub(crate) fn dof_limits(robot: &Robot) -> (Vec<f32>, Vec<f32>) {
    let m = &robot.model;
    m.dofs
        .iter()
        .map(|&j| {
            (
                m.joints[j].limits.lower as f32,
                m.joints[j].limits.upper as f32,
            )
        })
        .unzip()
}

impl<'a> Converter<'a> {
    pub fn new(robot: &'a Robot, model: &'a IkModel, refine: &RefineConfig) -> Result<Self> {
        let losses = IkLosses::new(robot, tch::Device::Cpu)?;
        let map = MappingIndex::new(robot)?;
        let refiner = Refiner::new(robot, &map, refine.clone())?;
        let symmetry = Symmetry::from_resolved(&robot.resolved)
            .map_err(|e| core(&robot.desc.name, "symmetry", e))?;
        let (lower, upper) = dof_limits(robot);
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
        Ok(Converter {
            ee_pairs: Tensor::from_slice(&ee),
            robot,
            model,
            losses,
            map,
            symmetry,
            lower,
            upper,
            refiner,
        })
    }

    /// The raw robot trajectory of a clip at its own frame rate: IK joints (clamped), scaled
    /// root translation, converted root orientation, with the end-effector errors (mean and
    /// max over frames and end effectors) and how many joint values the limits clamped.
    pub fn raw_clip(&self, clip: &MotionClip, name: &str) -> Result<RawClip> {
        clip.validate()?;
        let n = clip.num_frames();
        let nd = self.robot.model.num_dofs();
        let poses = clip_poses(clip, 1);
        let set = pose_set(poses, &self.model.calibration, &self.map);
        let q_net = self.model.predict(&set.pose);
        let q_t = self.refiner.refine(&q_net, &set.target)?;
        let q: Vec<f32> = Vec::<f32>::try_from(q_t.to_kind(Kind::Float).flatten(0, -1))?;
        let alpha = self.model.calibration.alpha as f32;
        // Robot frame -> SMPL body frame: the canonical (upright, facing +x) pelvis rotation is
        // SMPL_TO_WORLD, and must give the identity robot root.
        let to_robot = SMPL_TO_WORLD.conjugate();
        let root_quat = clip
            .rotations
            .iter()
            .map(|r| {
                let g: DQuat = (axis_angle_to_quat(r[0]) * to_robot).normalize();
                [g.w as f32, g.x as f32, g.y as f32, g.z as f32]
            })
            .collect();
        let root_pos = clip
            .root_translation
            .iter()
            .map(|p| [alpha * p.x as f32, alpha * p.y as f32, alpha * p.z as f32])
            .collect();
        let mut traj = RobotTrajectory {
            fps: clip.fps,
            root_pos,
            root_quat,
            dof_pos: q,
            num_dofs: nd,
        };
        if traj.dof_pos.len() != n * nd {
            return Err(RetargetError::Invalid {
                path: clip.origin(),
                field: "ik output".into(),
                msg: format!("{} values for {n} frames x {nd} dofs", traj.dof_pos.len()),
            });
        }
        let clamped = traj.clamp(&self.lower, &self.upper);
        // End-effector errors (the Table VI metric) of the answer before the clamp (the
        // refined one is inside the limits already), and of the network's alone.
        let ee_errors = |q: &Tensor| {
            tch::no_grad(|| -> Result<Tensor> {
                let r = self.losses.robot_pairs(self.robot, q)?;
                Ok((r - &set.target)
                    .index_select(1, &self.ee_pairs)
                    .square()
                    .sum_dim_intlist(-1, false, Kind::Float)
                    .sqrt()
                    .to_kind(Kind::Double))
            })
        };
        let d = ee_errors(&q_t)?;
        let (mean, max) = (
            d.mean(Kind::Double).double_value(&[]),
            d.max().double_value(&[]),
        );
        let network_mean = if self.refiner.cfg.iterations > 0 {
            ee_errors(&q_net)?.mean(Kind::Double).double_value(&[])
        } else {
            mean
        };
        let source = clip.source.as_ref().map_or_else(
            || format!("library:{}", clip.name),
            |p| p.display().to_string(),
        );
        Ok(RawClip {
            name: name.to_string(),
            source,
            source_frames: n,
            source_fps: clip.fps,
            traj,
            ee_error_mean_m: mean,
            ee_error_max_m: max,
            ee_error_network_mean_m: network_mean,
            clamped_values: clamped,
        })
    }

    /// The robot-only part of the conversion (shareable across threads).
    pub fn finisher(&self) -> Finisher<'_> {
        Finisher {
            robot: self.robot,
            symmetry: &self.symmetry,
            lower: &self.lower,
            upper: &self.upper,
        }
    }
}

/// The second, parallel stage: post-processing, reference signals, cycle, mirror. Plain data,
/// `Sync`.
#[derive(Clone, Copy)]
pub struct Finisher<'a> {
    pub robot: &'a Robot,
    pub symmetry: &'a Symmetry,
    pub lower: &'a [f32],
    pub upper: &'a [f32],
}

/// Converts one clip end to end (both stages). The clip's name in the dataset is `name`.
pub fn convert_clip(
    conv: &Converter,
    clip: &MotionClip,
    name: &str,
    cfg: &ConvertConfig,
) -> Result<Converted> {
    let raw = conv.raw_clip(clip, name)?;
    finish_clip(&conv.finisher(), raw, cfg)
}

/// Stage two of [`convert_clip`].
pub fn finish_clip(fin: &Finisher, raw: RawClip, cfg: &ConvertConfig) -> Result<Converted> {
    let name = raw.name.as_str();
    let (resampled, filtered) = postprocess(
        name,
        &raw.traj,
        &cfg.postprocess,
        Some((fin.lower, fin.upper)),
    )?;
    let robot = fin.robot;
    let opts = SignalOptions {
        source: format!(
            "{} (gbc-retarget {})",
            raw.source,
            env!("CARGO_PKG_VERSION")
        ),
        ..cfg.signals.clone()
    };
    let traj = Trajectory {
        fps: filtered.fps as f32,
        root_pos_w: &filtered.root_pos,
        root_quat_w: &filtered.root_quat,
        dof_pos: &filtered.dof_pos,
    };
    let (mut out, info) =
        clip_from_trajectory_with_info(&robot.model, &robot.resolved.feet, name, &traj, &opts)
            .map_err(|e| core(name, "signals", e))?;
    out.cycle = find_cycle(&filtered.dof_pos, filtered.num_dofs, &cfg.postprocess.cycle);
    let mirror = if cfg.mirror {
        Some(mirror_clip(&out, fin.symmetry).map_err(|e| core(name, "mirror", e))?)
    } else {
        None
    };
    let clamped = raw.clamped_values;
    let mut warnings = vec![];
    if clamped > 0 {
        warnings.push(format!(
            "{clamped} IK joint values outside the URDF limits were clamped"
        ));
    }
    if info.contact_frames.iter().all(|&c| c == 0) {
        warnings.push("no foot contact found".into());
    }
    if out.cycle.is_none() && cfg.postprocess.cycle.enabled {
        warnings.push("no cycle found".into());
    }
    if info.ground_shift.abs() > 0.2 {
        warnings.push(format!(
            "ground alignment moved the root by {:.3} m",
            info.ground_shift
        ));
    }
    let report = ClipReport {
        name: name.to_string(),
        source: raw.source.clone(),
        source_frames: raw.source_frames,
        source_fps: raw.source_fps,
        frames: out.num_frames,
        duration_s: out.duration_s(),
        ee_error_mean_m: raw.ee_error_mean_m,
        ee_error_max_m: raw.ee_error_max_m,
        ee_error_network_mean_m: raw.ee_error_network_mean_m,
        contact_frames: info.contact_frames,
        touchdowns: info.touchdowns,
        cycle: out.cycle,
        ground_shift_m: info.ground_shift,
        stance_slide_m_s: info.stance_slide,
        clamped_values: clamped,
        contact_replay: None,
        warnings,
    };
    Ok(Converted {
        clip: out,
        mirror,
        raw: resampled,
        report,
    })
}
