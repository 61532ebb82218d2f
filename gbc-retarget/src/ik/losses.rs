//! Training losses of the IK network (GBC eqs. 2-5), all through the differentiable robot FK.
//!
//! - `L_dist`: weighted squared distance between the robot's mapped links (root-relative, in the
//!   root link frame) and the calibrated human joints (root-relative, scaled by alpha).
//! - `L_limit`: squared violation of the URDF joint limits.
//! - `L_disturb`: `||f(p + n) - f(p)|| / ||n||` for Gaussian input noise `n` (smoothness).
//! - `L_sym`: the mirrored human pose must give the mirrored robot pose.
//! - `L_single`: a robot single-DoF joint (knee, elbow) matches the rotation angle of the human
//!   joint paired with its child link (the paper), or the bend of the human limb there.

use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions};
use gbc_core::robot::description::Robot;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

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
    /// Weight of `L_single`; 0 by default, which leaves it off (the term and its forms stay
    /// one setting away). Where the human shoulder is not where the robot's is (a trunk
    /// leaned back, as in CMU 131_01), the robot elbow that puts the wrist on its target is
    /// not bent like the human's, and at the former default of 100 this term outweighed
    /// `L_dist` and the teacher on the elbows: the network copied the human bend. Without it,
    /// H1-2's CMU wrists 0.055 / 0.053 -> 0.037 / 0.044 m and the held-out library 0.027 /
    /// 0.019 -> 0.023 / 0.015 (docs/experiments.md).
    pub single_dof: f64,
    /// Standard deviation of the input noise of `L_disturb` (rad).
    pub noise_std: f64,
    /// Sensitivity (rad of output per rad of input noise) that `L_disturb` leaves free; 0 is
    /// the paper's form, which penalises any response to the input. Default 1 (the output
    /// may move as far as the input): IK needs a sensitivity near that (~0.8 rad/rad), and
    /// the plain ratio was the largest term of the objective, pulling the fit off the targets
    /// (H1-2 validation 0.070 -> 0.058 m, CMU 0.055 -> 0.042 m; docs/experiments.md).
    pub disturb_margin: f64,
    /// How `L_single` relates a robot hinge to the human joint.
    pub single_dof_form: SingleDofForm,
}

/// The form of `L_single` (robot hinge: knee, elbow).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum SingleDofForm {
    /// The paper's `(|q| - |theta_h|)^2`, with `theta_h` the human joint's rotation vector:
    /// it assumes the robot's limb is straight at `q = 0`. H1-2's and G1's elbows are bent
    /// 90 degrees there (the forearm points forward), so for a hanging arm it asks for the
    /// opposite of what `L_dist` does.
    Paper,
    /// `(s (q - q_straight) - bend_h)^2`: `q_straight` is where the robot's limb is straight
    /// (found from the URDF by FK), `s` the side of it with the larger range (the way the joint
    /// flexes), `bend_h` the angle between the human limb's rest and rotated directions (a
    /// twist about the limb, which a hinge cannot make, does not count).
    Limb,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            dist: 5000.0,
            limit: 1000.0,
            disturb_start: 100.0,
            disturb_end: 200.0,
            sym: 1000.0,
            single_dof: 0.0,
            noise_std: 0.02,
            disturb_margin: 1.0,
            single_dof_form: SingleDofForm::Limb,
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
    /// `[S, 3]` unit rest direction of the limb below each of `single`'s human joints.
    single_bone: Tensor,
    /// Per `single` joint, the angle where the robot's limb is straight and the sign of
    /// flexion (`SingleDofForm::Limb`).
    pub single_straight: Vec<(f64, f64)>,
    /// `single` and `single_straight` as tensors: robot DoFs, human joints `[S]`, straight
    /// angles and flexion signs `[S]`.
    single_dof_index: Tensor,
    single_joint_index: Tensor,
    single_zero: Tensor,
    single_sign: Tensor,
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
        // The limb a human hinge bends: the mean rest offset of its children (knee -> ankle,
        // elbow -> wrist); only its direction matters.
        let rest = crate::human::skeleton::HumanSkeleton::default().offsets;
        let mut bone = vec![];
        for &(_, h) in &single {
            let d = (0..NUM_BODY_JOINTS)
                .filter(|&c| crate::human::skeleton::parent(c) == Some(h))
                .map(|c| rest[c])
                .fold(glam::DVec3::ZERO, |a, b| a + b)
                .normalize_or(glam::DVec3::X);
            bone.extend([d.x as f32, d.y as f32, d.z as f32]);
        }
        let single_bone = Tensor::from_slice(&bone)
            .view([single.len() as i64, 3])
            .to_device(device);
        let single_straight = single
            .iter()
            .map(|&(d, _)| straight_limb(robot, &fk, &map, d))
            .collect::<Result<Vec<_>>>()?;
        let index = |f: &dyn Fn(&(usize, usize)) -> usize| {
            let v: Vec<i64> = single.iter().map(|x| f(x) as i64).collect();
            Tensor::from_slice(&v).to_device(device)
        };
        let single_dof_index = index(&|x| x.0);
        let single_joint_index = index(&|x| x.1);
        let column = |f: &dyn Fn(&(f64, f64)) -> f64| {
            let v: Vec<f32> = single_straight.iter().map(|x| f(x) as f32).collect();
            Tensor::from_slice(&v).to_device(device)
        };
        let single_zero = column(&|x| x.0);
        let single_sign = column(&|x| x.1);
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
            single_bone,
            single_straight,
            single_dof_index,
            single_joint_index,
            single_zero,
            single_sign,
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
        self.sensitivity_with(net, pose, q, &(pose.randn_like() * std))
    }

    /// [`IkLosses::sensitivity`] for the given input noise `n` (`pose`'s shape).
    pub fn sensitivity_with(
        &self,
        net: &IkNetwork,
        pose: &Tensor,
        q: &Tensor,
        n: &Tensor,
    ) -> Tensor {
        let qn = net.forward_t(&(pose + n), true);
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
        self.disturb_with(net, pose, q, &(pose.randn_like() * std), margin)
    }

    /// [`IkLosses::disturb`] for the given input noise `n` (`pose`'s shape).
    pub fn disturb_with(
        &self,
        net: &IkNetwork,
        pose: &Tensor,
        q: &Tensor,
        n: &Tensor,
        margin: f64,
    ) -> Tensor {
        (self.sensitivity_with(net, pose, q, n) - margin)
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

    /// `L_single`: batch mean over the single-DoF joints of the squared difference between the
    /// robot's and the human's angle, in the form `form` names (rad^2).
    pub fn single_dof(&self, q: &Tensor, pose: &Tensor, form: SingleDofForm) -> Tensor {
        if self.single.is_empty() {
            return q.sum(Kind::Float) * 0.0;
        }
        let q = q.index_select(1, &self.single_dof_index);
        let qd = match form {
            SingleDofForm::Paper => q.abs(),
            SingleDofForm::Limb => (q - &self.single_zero) * &self.single_sign,
        };
        let aa = pose.index_select(1, &self.single_joint_index);
        // The pose is the network's input: no gradient is wanted through the target.
        let th = tch::no_grad(|| match form {
            SingleDofForm::Paper => aa
                .square()
                .sum_dim_intlist(-1, false, Kind::Float)
                .clamp_min(1e-12)
                .sqrt(),
            SingleDofForm::Limb => {
                let r = crate::human::fk_tch::rodrigues(&aa); // [B, S, 3, 3]
                let d = self.single_bone.to_kind(aa.kind()).unsqueeze(0); // [1, S, 3]
                let v = r.matmul(&d.unsqueeze(-1)).squeeze_dim(-1);
                let cos = (&v * &d).sum_dim_intlist(-1, false, Kind::Float);
                let sin = v
                    .cross(&d.expand_as(&v), -1)
                    .square()
                    .sum_dim_intlist(-1, false, Kind::Float)
                    .sqrt();
                sin.atan2(&cos)
            }
        });
        (qd - th)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float)
    }
}

/// Where the limb of the robot hinge `dof` is straight, and the sign of its flexion: the angle
/// in the joint's range that minimises the bend between the segment from the nearest mapped
/// link above the joint to the joint's child link and the segment from there to the nearest
/// mapped link below (the other joints at zero); flexion goes to the side with the larger
/// range. `(0, 1)` (the paper's convention) where the limb has no mapped link on either side.
fn straight_limb(robot: &Robot, fk: &TchFk, map: &MappingIndex, dof: usize) -> Result<(f64, f64)> {
    let m = &robot.model;
    let joint = &m.joints[m.dofs[dof]];
    let pair = |l: usize| map.link.iter().position(|&x| x == l);
    let above = {
        let mut l = joint.parent;
        loop {
            if let Some(p) = pair(l) {
                break Some(p);
            }
            match m.links[l].parent_joint {
                Some(j) => l = m.joints[j].parent,
                None => break None,
            }
        }
    };
    let below_of = |mut l: usize| {
        while let Some(j) = m.links[l].parent_joint {
            l = m.joints[j].parent;
            if l == joint.child {
                return true;
            }
        }
        false
    };
    // Links are in topological order: the first mapped descendant is the nearest on a chain.
    let below = (joint.child + 1..m.links.len())
        .filter(|&l| below_of(l))
        .find_map(pair);
    let (Some(a), Some(j), Some(b)) = (above, pair(joint.child), below) else {
        return Ok((0.0, 1.0));
    };
    let (lo, hi) = (
        joint.limits.lower.clamp(-PI, PI),
        joint.limits.upper.clamp(-PI, PI),
    );
    let n = 2001i64;
    let scan = Tensor::linspace(lo, hi, n, (Kind::Float, Device::Cpu));
    let nd = m.num_dofs() as i64;
    let q = Tensor::zeros([n, nd], (Kind::Float, Device::Cpu));
    q.select(1, dof as i64).copy_(&scan);
    let r = robot_pair_positions(robot, fk, map, &q.to_device(fk.options().device))?
        .to_device(Device::Cpu)
        .to_kind(Kind::Double);
    let (pa, pj, pb) = (
        r.select(1, a as i64),
        r.select(1, j as i64),
        r.select(1, b as i64),
    );
    let (u, v) = (&pj - pa, pb - &pj);
    let cos = (&u * &v).sum_dim_intlist(-1, false, Kind::Double);
    let sin = u
        .cross(&v, -1)
        .square()
        .sum_dim_intlist(-1, false, Kind::Double)
        .sqrt();
    let bend = sin.atan2(&cos);
    let k = bend.argmin(0, false).int64_value(&[]);
    let straight = scan.double_value(&[k]);
    let sign = if hi - straight >= straight - lo {
        1.0
    } else {
        -1.0
    };
    Ok((straight, sign))
}
