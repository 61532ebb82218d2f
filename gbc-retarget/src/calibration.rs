//! Shape calibration (GBC eq. 1): fit a global scale `alpha` and the per-segment shape
//! parameters of the human skeleton so that the mapped human joints, root-relative and scaled by
//! `alpha`, coincide with the robot links at paired reference poses.
//!
//! Reference poses: the robot's zero pose, its default pose `q0` and the `calibration_poses` of
//! `robot.toml`. The human pose paired with each robot pose is not known in advance; it is fitted
//! jointly (one set of body-joint rotations per pose, the root fixed facing +x), while the shape
//! (`alpha`, segment scales) is shared by all poses. Weak priors keep the scales near 1 and the
//! rotations small, which removes the `alpha` / uniform-scale degeneracy.
//!
//! Positions are compared in the frame of the root pair (the mapping row of human joint 0 —
//! `Pelvis` — or the robot base link): human joints relative to the pelvis in the z-up, x-forward
//! frame, robot links relative to the paired link in that link's frame.

use std::path::{Path, PathBuf};

use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions};
use gbc_core::robot::description::Robot;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{Device, Kind, Tensor, nn::OptimizerConfig};

use crate::error::{Result, RetargetError};
use crate::human::fk_tch::{forward_kinematics, parametric_offsets};
use crate::human::frames::{SMPL_TO_WORLD, quat_to_axis_angle};
use crate::human::skeleton::{
    NUM_BODY_JOINTS, NUM_JOINTS, NUM_SEGMENTS, SkeletonParams, joint_index, unit_rest_offsets,
};

/// Settings of the calibration fit (TOML / JSON; unknown keys are errors).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Adam iterations.
    pub iterations: usize,
    pub lr: f64,
    /// Body height of the parametric skeleton before scaling (m); `alpha` absorbs the rest.
    pub height: f64,
    /// Weight of `sum (log scale)^2` (keeps the segment proportions human-like).
    pub scale_prior: f64,
    /// Weight of the squared norm of the fitted joint rotations.
    pub pose_prior: f64,
    /// Also pair the robot's all-zero configuration.
    pub use_zero_pose: bool,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            iterations: 1500,
            lr: 0.03,
            height: 1.70,
            scale_prior: 1e-5,
            pose_prior: 1e-7,
            use_zero_pose: true,
        }
    }
}

/// The calibrated human shape for one robot.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub robot: String,
    /// Global scale: robot-space joint = `alpha` * human joint (root-relative).
    pub alpha: f64,
    pub height: f64,
    /// One scale per [`crate::human::skeleton::Segment`].
    pub scales: Vec<f64>,
    /// The calibrated rest offsets `[52][3]` (before `alpha`): the parametric skeleton with the
    /// per-segment scales and per-axis (anisotropic) segment stretches applied.
    pub offsets: Vec<[f64; 3]>,
    /// Largest / mean weighted-pair position error over all reference poses (m, robot space).
    pub max_error: f64,
    pub mean_error: f64,
    /// Number of reference poses used.
    pub num_poses: usize,
    /// Largest error of each mapping pair over the poses: (human joint, m).
    pub pair_max_error: Vec<(String, f64)>,
    /// Hash of the inputs (robot description, URDF text, config).
    pub hash: String,
}

impl Calibration {
    /// The calibrated offsets as a `[52, 3]` f64 tensor.
    pub fn offsets_tensor(&self) -> Tensor {
        let flat: Vec<f64> = self.offsets.iter().flatten().copied().collect();
        Tensor::from_slice(&flat).view([-1, 3])
    }

    /// The calibrated skeleton (its rest offsets; before `alpha`).
    pub fn skeleton(&self) -> crate::human::skeleton::HumanSkeleton {
        crate::human::skeleton::HumanSkeleton {
            offsets: std::array::from_fn(|j| glam::DVec3::from_array(self.offsets[j])),
            ..Default::default()
        }
    }

    /// The fitted skeleton parameters (before `alpha`; without the per-axis stretches).
    pub fn params(&self) -> SkeletonParams {
        let mut scales = [1.0; NUM_SEGMENTS];
        for (s, v) in scales.iter_mut().zip(self.scales.iter()) {
            *s = *v;
        }
        SkeletonParams {
            height: self.height,
            scales,
        }
    }
}

/// The mapping table resolved to index pairs, with the root pair separated.
#[derive(Clone, Debug)]
pub struct MappingIndex {
    /// SMPL+H joint per pair.
    pub human: Vec<usize>,
    /// Robot link per pair.
    pub link: Vec<usize>,
    pub weight: Vec<f64>,
    /// Robot link the root-relative positions refer to.
    pub robot_root: usize,
}

impl MappingIndex {
    pub fn new(robot: &Robot) -> Result<Self> {
        let mut out = MappingIndex {
            human: vec![],
            link: vec![],
            weight: vec![],
            robot_root: robot.resolved.base_link,
        };
        for m in &robot.resolved.mapping {
            let h = joint_index(&m.human).ok_or_else(|| RetargetError::Invalid {
                path: robot.dir.join("robot.toml"),
                field: "mapping.human".into(),
                msg: format!("`{}` is not an SMPL+H joint", m.human),
            })?;
            if h == 0 {
                out.robot_root = m.link;
            }
            if !(m.weight.is_finite() && m.weight >= 0.0) {
                return Err(RetargetError::Invalid {
                    path: robot.dir.join("robot.toml"),
                    field: format!("mapping `{}`.weight", m.human),
                    msg: format!("{} is not a finite weight >= 0", m.weight),
                });
            }
            out.human.push(h);
            out.link.push(m.link);
            out.weight.push(m.weight);
        }
        if out.human.is_empty() {
            return Err(RetargetError::Invalid {
                path: robot.dir.join("robot.toml"),
                field: "mapping".into(),
                msg: "the joint-mapping table is empty".into(),
            });
        }
        Ok(out)
    }

    /// Pair weights as a `[P]` tensor.
    pub fn weights(&self, kind: Kind, device: Device) -> Tensor {
        Tensor::from_slice(&self.weight)
            .to_kind(kind)
            .to_device(device)
    }
}

pub(crate) fn core_err(robot: &Robot, field: &str, e: impl std::fmt::Display) -> RetargetError {
    RetargetError::Invalid {
        path: robot.model.source.clone(),
        field: field.into(),
        msg: e.to_string(),
    }
}

/// Robot link positions of the pairs, relative to the root link in its frame: `[B, P, 3]`.
pub fn robot_pair_positions(
    robot: &Robot,
    fk: &TchFk,
    map: &MappingIndex,
    q: &Tensor,
) -> Result<Tensor> {
    let poses = fk
        .forward(q, None, false)
        .map_err(|e| core_err(robot, "tch FK", e))?;
    let idx = Tensor::from_slice(&map.link.iter().map(|&l| l as i64).collect::<Vec<_>>())
        .to_device(q.device());
    let p = poses.pos.index_select(1, &idx); // [B, P, 3]
    let root = map.robot_root as i64;
    let p0 = poses.pos.select(1, root).unsqueeze(1); // [B, 1, 3]
    let r0 = poses.rot.select(1, root); // [B, 3, 3] world <- root
    // r0^T (p - p0): row vectors times r0.
    Ok((p - p0).matmul(&r0))
}

/// The root rotation facing +x (SMPL body frame -> z-up world) as axis-angle.
pub fn canonical_root() -> [f64; 3] {
    quat_to_axis_angle(SMPL_TO_WORLD).to_array()
}

/// Full `[B, 52, 3]` axis-angle from `[B, 22, 3]` body rotations (hands at rest).
pub fn pad_body_pose(body: &Tensor) -> Tensor {
    let b = body.size()[0];
    let hands = Tensor::zeros(
        [b, (NUM_JOINTS - NUM_BODY_JOINTS) as i64, 3],
        (body.kind(), body.device()),
    );
    Tensor::cat(&[body, &hands], 1)
}

/// Human pair positions relative to the pelvis, `[B, P, 3]` (not scaled by alpha), for body
/// poses `[B, 22, 3]` (joint 0 = root orientation) and offsets `[52, 3]`.
pub fn human_pair_positions(body: &Tensor, offsets: &Tensor, map: &MappingIndex) -> Tensor {
    let b = body.size()[0];
    let root = Tensor::zeros([b, 3], (body.kind(), body.device()));
    let pos = forward_kinematics(&pad_body_pose(body), &root, offsets);
    let idx = Tensor::from_slice(&map.human.iter().map(|&h| h as i64).collect::<Vec<_>>())
        .to_device(body.device());
    pos.index_select(1, &idx) - pos.select(1, 0).unsqueeze(1)
}

/// The robot reference configurations: zero pose (optional), `q0`, `calibration_poses`.
pub fn reference_poses(robot: &Robot, cfg: &CalibrationConfig) -> Vec<Vec<f64>> {
    let n = robot.model.num_dofs();
    let mut out = vec![];
    if cfg.use_zero_pose {
        out.push(vec![0.0; n]);
    }
    out.push(robot.resolved.q0.clone());
    out.extend(robot.resolved.calibration_q.iter().cloned());
    out
}

/// Hash of everything the calibration depends on.
pub fn input_hash(robot: &Robot, cfg: &CalibrationConfig) -> Result<String> {
    let mut h = Sha256::new();
    h.update(b"gbc-calibration-v1\0");
    let desc = serde_json::to_string(&robot.desc).map_err(|e| RetargetError::Invalid {
        path: robot.dir.join("robot.toml"),
        field: "description".into(),
        msg: e.to_string(),
    })?;
    h.update(desc.as_bytes());
    let urdf = std::fs::read(&robot.model.source)
        .map_err(|e| RetargetError::io(robot.model.source.clone(), e))?;
    h.update(&urdf);
    h.update(format!("{cfg:?}").as_bytes());
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Runs the fit (no cache). Deterministic: no randomness is involved.
pub fn calibrate(robot: &Robot, cfg: &CalibrationConfig) -> Result<Calibration> {
    if cfg.iterations == 0 || !positive(cfg.lr) || !positive(cfg.height) {
        return Err(RetargetError::Invalid {
            path: "<calibration config>".into(),
            field: "iterations/lr/height".into(),
            msg: "must be > 0".into(),
        });
    }
    let kind = Kind::Double;
    let dev = Device::Cpu;
    let map = MappingIndex::new(robot)?;
    let fk = TchFk::new(
        &robot.model,
        TchFkOptions {
            device: dev,
            kind,
            check_finite: true,
        },
    )
    .map_err(|e| core_err(robot, "tch FK", e))?;
    let qs = reference_poses(robot, cfg);
    let k = qs.len() as i64;
    let flat: Vec<f64> = qs.iter().flatten().copied().collect();
    let q = Tensor::from_slice(&flat).view([k, robot.model.num_dofs() as i64]);
    let target = robot_pair_positions(robot, &fk, &map, &q)?.detach(); // [K, P, 3]
    let w = map.weights(kind, dev);
    let wsum = w.sum(kind).double_value(&[]).max(1e-12);

    let mut vs = tch::nn::VarStore::new(dev);
    {
        let root = vs.root();
        let _ = root.zeros("log_alpha", &[1]);
        let _ = root.zeros("log_scales", &[NUM_SEGMENTS as i64]);
        let _ = root.zeros("log_aniso", &[NUM_SEGMENTS as i64, 3]);
        let _ = root.zeros("pose", &[k, NUM_BODY_JOINTS as i64, 3]);
    }
    vs.double();
    let vars = vs.variables();
    let (log_alpha, log_scales, pose) = (&vars["log_alpha"], &vars["log_scales"], &vars["pose"]);
    let log_aniso = &vars["log_aniso"];
    let seg_idx = Tensor::from_slice(
        &unit_rest_offsets()
            .iter()
            .map(|(_, s)| s.index() as i64)
            .collect::<Vec<_>>(),
    );
    let mut opt = tch::nn::Adam::default()
        .build(&vs, cfg.lr)
        .map_err(RetargetError::Tch)?;
    let height = Tensor::from_slice(&[cfg.height]).to_kind(kind);
    let root_aa = Tensor::from_slice(&canonical_root())
        .to_kind(kind)
        .view([1, 1, 3])
        .expand([k, 1, 3], false);
    // Joint 0 is fixed to the canonical root; only joints 1..22 are free.
    let body = |pose: &Tensor| Tensor::cat(&[&root_aa, &pose.narrow(1, 1, 21)], 1);
    // Segment stretch per body axis: the unit proportions fix each bone's direction, which a
    // robot's link layout need not share (e.g. a hip joint behind or above the human one).
    let offsets = |log_scales: &Tensor, log_aniso: &Tensor| {
        parametric_offsets(&height, &log_scales.exp()) * log_aniso.exp().index_select(0, &seg_idx)
    };
    let residual = |log_alpha: &Tensor, log_scales: &Tensor, pose: &Tensor| {
        let off = offsets(log_scales, log_aniso);
        let h = human_pair_positions(&body(pose), &off, &map);
        h * log_alpha.exp() - &target
    };
    for it in 0..cfg.iterations {
        // Decay the step for the last third so the fit settles.
        if it == cfg.iterations * 2 / 3 {
            opt.set_lr(cfg.lr * 0.1);
        }
        let r = residual(log_alpha, log_scales, pose);
        let d2 = (&r * &r).sum_dim_intlist(-1, false, kind); // [K, P]
        let fit = (d2 * &w).sum(kind) / (wsum * k as f64);
        let loss = fit
            + log_scales.square().sum(kind) * cfg.scale_prior
            + log_aniso.square().sum(kind) * cfg.scale_prior
            + pose.square().sum(kind) * cfg.pose_prior;
        opt.zero_grad();
        loss.backward();
        opt.step();
    }
    let (alpha, scales, err, per_pair, off) = tch::no_grad(|| {
        let r = residual(log_alpha, log_scales, pose);
        let d = r.square().sum_dim_intlist(-1, false, kind).sqrt(); // [K, P]
        // Pairs of weight 0 are not part of the objective; keep them out of the report.
        let per_pair = Vec::<f64>::try_from(d.amax(0, false)).unwrap_or_default();
        let mask = w.gt(0.0).unsqueeze(0).expand_as(&d);
        let d = d.masked_select(&mask);
        let a = log_alpha.exp().double_value(&[0]);
        let s: Vec<f64> = Vec::<f64>::try_from(log_scales.exp()).unwrap_or_default();
        let o =
            Vec::<f64>::try_from(offsets(log_scales, log_aniso).flatten(0, -1)).unwrap_or_default();
        (a, s, d, per_pair, o)
    });
    let max_error = err.max().double_value(&[]);
    let mean_error = err.mean(kind).double_value(&[]);
    if !(alpha.is_finite() && max_error.is_finite()) || scales.len() != NUM_SEGMENTS {
        return Err(RetargetError::Invalid {
            path: robot.model.source.clone(),
            field: "calibration".into(),
            msg: "the fit diverged (non-finite result)".into(),
        });
    }
    Ok(Calibration {
        robot: robot.desc.name.clone(),
        alpha,
        height: cfg.height,
        scales,
        offsets: off.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        max_error,
        mean_error,
        num_poses: k as usize,
        pair_max_error: map
            .human
            .iter()
            .zip(per_pair)
            .map(|(&h, e)| (crate::human::skeleton::SMPLH_JOINT_NAMES[h].to_string(), e))
            .collect(),
        hash: input_hash(robot, cfg)?,
    })
}

/// Path of the cached calibration of `robot` under `cache_dir`.
pub fn cache_path(cache_dir: &Path, robot: &Robot, hash: &str) -> PathBuf {
    cache_dir.join(format!(
        "calibration_{}_{}.json",
        robot.desc.name,
        &hash[..16]
    ))
}

/// [`calibrate`] with a JSON cache in `cache_dir`, keyed by [`input_hash`]. A cache file that
/// does not parse or whose hash differs is recomputed (and overwritten atomically).
pub fn calibrate_cached(
    robot: &Robot,
    cfg: &CalibrationConfig,
    cache_dir: &Path,
) -> Result<Calibration> {
    let hash = input_hash(robot, cfg)?;
    let path = cache_path(cache_dir, robot, &hash);
    if let Ok(text) = std::fs::read_to_string(&path) {
        match serde_json::from_str::<Calibration>(&text) {
            Ok(c) if c.hash == hash && c.robot == robot.desc.name => return Ok(c),
            Ok(_) => tracing::warn!("{}: stale calibration cache, refitting", path.display()),
            Err(e) => tracing::warn!(
                "{}: unreadable calibration cache ({e}), refitting",
                path.display()
            ),
        }
    }
    let cal = calibrate(robot, cfg)?;
    std::fs::create_dir_all(cache_dir).map_err(|e| RetargetError::io(cache_dir, e))?;
    gbc_core::io::atomic_write_json(&path, &cal)
        .map_err(|e| core_err(robot, "calibration cache", e))?;
    Ok(cal)
}

/// `x > 0` and finite (false for NaN).
fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}
