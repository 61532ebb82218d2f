//! Training losses of the IK network (GBC eqs. 2-5), all through the differentiable robot FK.
//!
//! - `L_dist`: weighted squared distance between the robot's mapped links (root-relative, in the
//!   root link frame) and the calibrated human joints (root-relative, scaled by alpha).
//! - `L_limit`: squared violation of the URDF joint limits.
//! - `L_disturb`: `||f(p + n) - f(p)|| / ||n||` for Gaussian input noise `n` (smoothness).
//! - `L_sym`: the mirrored human pose must give the mirrored robot pose.
//! - `L_single`: a robot single-DoF joint (knee, elbow) matches the rotation angle of the human
//!   joint paired with its child link.

use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions};
use gbc_core::robot::description::Robot;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::network::IkNetwork;
use crate::calibration::{MappingIndex, core_err, robot_pair_positions};
use crate::error::Result;
use crate::human::skeleton::{NUM_BODY_JOINTS, SMPLH_JOINT_NAMES, joint_index};

/// Loss weights (paper defaults) and the smoothness noise.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LossWeights {
    pub dist: f64,
    pub limit: f64,
    /// `L_disturb` weight, annealed linearly from `disturb_start` to `disturb_end` over training.
    pub disturb_start: f64,
    pub disturb_end: f64,
    pub sym: f64,
    pub single_dof: f64,
    /// Standard deviation of the input noise of `L_disturb` (rad).
    pub noise_std: f64,
    /// Sensitivity (rad of output per rad of input noise) that `L_disturb` leaves free; 0 is
    /// the paper's form, which penalises any response to the input.
    pub disturb_margin: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            dist: 5000.0,
            limit: 1000.0,
            disturb_start: 100.0,
            disturb_end: 200.0,
            sym: 1000.0,
            single_dof: 100.0,
            noise_std: 0.02,
            disturb_margin: 0.0,
        }
    }
}

/// The per-robot constants of the losses.
#[derive(Debug)]
pub struct IkLosses {
    pub fk: TchFk,
    pub map: MappingIndex,
    weight: Tensor,
    weight_sum: f64,
    lower: Tensor,
    upper: Tensor,
    dof_mirror: Tensor,
    dof_sign: Tensor,
    human_mirror: Tensor,
    human_sign: Tensor,
    /// (robot DoF, human body joint) of the single-DoF joints that have a human partner.
    pub single: Vec<(usize, usize)>,
}

/// Index of each body joint's sagittal mirror (`L_*` <-> `R_*`).
pub fn human_mirror_index() -> Vec<i64> {
    (0..NUM_BODY_JOINTS)
        .map(|j| {
            let n = SMPLH_JOINT_NAMES[j];
            let partner = if let Some(r) = n.strip_prefix("L_") {
                format!("R_{r}")
            } else if let Some(r) = n.strip_prefix("R_") {
                format!("L_{r}")
            } else {
                n.to_string()
            };
            joint_index(&partner).unwrap_or(j) as i64
        })
        .collect()
}

/// Mirrors `[B, 22, 3]` body poses through the sagittal plane (body x -> -x): joints swap
/// sides, and a reflected local rotation vector `(x, y, z)` becomes `(x, -y, -z)`. The root
/// must be the canonical one (facing +x), which is its own mirror image (`sign` row 0 = 1).
pub fn mirror_human_pose(pose: &Tensor, index: &Tensor, sign: &Tensor) -> Tensor {
    pose.index_select(1, index) * sign
}

impl IkLosses {
    pub fn new(robot: &Robot, device: Device) -> Result<Self> {
        let kind = Kind::Float;
        let fk = TchFk::new(
            &robot.model,
            TchFkOptions {
                device,
                kind,
                check_finite: true,
            },
        )
        .map_err(|e| core_err(robot, "tch FK", e))?;
        let map = MappingIndex::new(robot)?;
        let weight = map.weights(kind, device);
        let weight_sum = map.weight.iter().sum::<f64>().max(1e-12);
        let m = &robot.model;
        let lim = |f: fn(&gbc_core::robot::model::JointLimits) -> f64| {
            let v: Vec<f32> = m
                .dofs
                .iter()
                .map(|&j| f(&m.joints[j].limits).clamp(-1e6, 1e6) as f32)
                .collect();
            Tensor::from_slice(&v).to_device(device)
        };
        let lower = lim(|l| l.lower);
        let upper = lim(|l| l.upper);
        let dof_mirror = Tensor::from_slice(
            &robot
                .resolved
                .dof_mirror
                .iter()
                .map(|&i| i as i64)
                .collect::<Vec<_>>(),
        )
        .to_device(device);
        let dof_sign = Tensor::from_slice(&robot.resolved.dof_sign).to_device(device);
        let human_mirror = Tensor::from_slice(&human_mirror_index()).to_device(device);
        // Local rotations reflect as (x, -y, -z); the canonical root (row 0) is unchanged.
        let mut sign = vec![1.0f32, 1.0, 1.0];
        for _ in 1..NUM_BODY_JOINTS {
            sign.extend_from_slice(&[1.0, -1.0, -1.0]);
        }
        let human_sign = Tensor::from_slice(&sign)
            .view([NUM_BODY_JOINTS as i64, 3])
            .to_device(device);
        let mut single = vec![];
        for &d in &robot.resolved.single_dof_joints {
            let child = m.joints[m.dofs[d]].child;
            match map.link.iter().position(|&l| l == child) {
                Some(p) if map.human[p] < NUM_BODY_JOINTS => single.push((d, map.human[p])),
                _ => tracing::warn!(
                    "single-DoF joint `{}`: its child link is not in the mapping table; no \
                     single-DoF loss for it",
                    m.joints[m.dofs[d]].name
                ),
            }
        }
        Ok(IkLosses {
            fk,
            map,
            weight,
            weight_sum,
            lower,
            upper,
            dof_mirror,
            dof_sign,
            human_mirror,
            human_sign,
            single,
        })
    }

    /// Robot pair positions `[B, P, 3]` at `q`.
    pub fn robot_pairs(&self, robot: &Robot, q: &Tensor) -> Result<Tensor> {
        robot_pair_positions(robot, &self.fk, &self.map, q)
    }

    /// `L_dist`: batch mean of `sum_p w_p ||r_p - t_p||^2 / sum_p w_p` (m^2).
    pub fn dist(&self, robot: &Robot, q: &Tensor, target: &Tensor) -> Result<Tensor> {
        let r = self.robot_pairs(robot, q)?;
        let d2 = (r - target)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        Ok((d2 * &self.weight)
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float)
            / self.weight_sum)
    }

    /// `q` clamped to the URDF limits (what the conversion stores).
    pub fn clamp_to_limits(&self, q: &Tensor) -> Tensor {
        q.clamp_tensor(Some(&self.lower), Some(&self.upper))
    }

    /// Fraction of the values of `q` outside the URDF limits.
    pub fn out_of_limits_fraction(&self, q: &Tensor) -> f64 {
        let out = q
            .gt_tensor(&self.upper)
            .logical_or(&q.lt_tensor(&self.lower));
        out.to_kind(Kind::Double)
            .mean(Kind::Double)
            .double_value(&[])
    }

    /// `L_limit`: batch mean of the summed squared limit violations (rad^2).
    pub fn limit(&self, q: &Tensor) -> Tensor {
        let over = (q - &self.upper).relu() + (&self.lower - q).relu();
        over.square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float)
    }

    /// Per sample `||f(p + n) - f(p)|| / ||n||` with `n ~ N(0, std^2)`: how far the output
    /// moves per radian of input noise (`[B]`).
    pub fn sensitivity(&self, net: &IkNetwork, pose: &Tensor, q: &Tensor, std: f64) -> Tensor {
        let n = pose.randn_like() * std;
        let qn = net.forward_t(&(pose + &n), true);
        let num = (qn - q)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .sqrt();
        let den = n
            .square()
            .sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float)
            .sqrt()
            .clamp_min(1e-8);
        num / den
    }

    /// `L_disturb`: batch mean of `max(0, s - margin)` for the [`IkLosses::sensitivity`] `s`:
    /// `margin = 0` is the paper's plain ratio; a positive margin penalises only sensitivity
    /// above that Lipschitz bound.
    pub fn disturb(
        &self,
        net: &IkNetwork,
        pose: &Tensor,
        q: &Tensor,
        std: f64,
        margin: f64,
    ) -> Tensor {
        (self.sensitivity(net, pose, q, std) - margin)
            .relu()
            .mean(Kind::Float)
    }

    /// The robot mirror of `[B, dof]` joint vectors: `q_m[mirror[i]] = sign[i] q[i]`.
    pub fn mirror_q(&self, q: &Tensor) -> Tensor {
        (q * &self.dof_sign).index_select(1, &self.dof_mirror)
    }

    /// The sagittal mirror of `[B, 22, 3]` body poses.
    pub fn mirror_pose(&self, pose: &Tensor) -> Tensor {
        mirror_human_pose(pose, &self.human_mirror, &self.human_sign)
    }

    /// `L_sym`: batch mean of `mean_d (f(mirror p) - mirror f(p))^2` (rad^2).
    pub fn sym(&self, net: &IkNetwork, pose: &Tensor, q: &Tensor) -> Tensor {
        let qm = net.forward_t(&self.mirror_pose(pose), true);
        (qm - self.mirror_q(q)).square().mean(Kind::Float)
    }

    /// `L_single`: batch mean of `sum (|q_d| - |theta_h|)^2` over the single-DoF joints.
    pub fn single_dof(&self, q: &Tensor, pose: &Tensor) -> Tensor {
        if self.single.is_empty() {
            return q.sum(Kind::Float) * 0.0;
        }
        let dofs: Vec<i64> = self.single.iter().map(|&(d, _)| d as i64).collect();
        let hum: Vec<i64> = self.single.iter().map(|&(_, h)| h as i64).collect();
        let dev = q.device();
        let qd = q
            .index_select(1, &Tensor::from_slice(&dofs).to_device(dev))
            .abs();
        let th = pose
            .index_select(1, &Tensor::from_slice(&hum).to_device(dev))
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .clamp_min(1e-12)
            .sqrt();
        (qd - th)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float)
    }
}
