//! Refinement of the network's answer: a few damped Gauss-Newton steps on the network's own
//! objective (`L_dist` over the mapping table, inside the URDF limits), each frame held near the
//! network's answer by a proximal term.
//!
//! Why: the network is an amortised solver; on poses unlike its training data (real mocap) it
//! lands centimetres from what the same objective allows per frame (docs/experiments.md). A
//! free per-frame solve closes that gap but forgets the network's smoothness along time (Adam
//! from the answer: 4x the input's jitter). A Gauss-Newton step from the answer with damping
//! and a pull back to it is a smooth function of the pose and of the answer, so it keeps the
//! answer's smoothness while it moves towards the per-frame optimum.
//!
//! In plain f64 Rust, one frame at a time on rayon's threads (the same bits whatever the thread
//! count): the robot FK of `gbc_core`, the analytic Jacobian of the root-relative pair
//! positions and a Cholesky solve of the normal equations (`nalgebra`), ~20 us a frame. A
//! first version in libtorch (finite-difference, then analytic Jacobian) ran the refined answer
//! at 5,800 frames/s against 9,800 here, and a streamed frame at 1.7 ms against 0.30: op
//! dispatch on 27 x 27 matrices.

use gbc_core::kinematics::fk::forward_f64_into;
use gbc_core::robot::description::Robot;
use gbc_core::robot::model::{JointKind, Pose, RobotModel};
use glam::DVec3;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::calibration::MappingIndex;
use crate::error::{Result, RetargetError};

/// Settings of [`refine`]: the pipeline's `convert.refine` (dataset conversion, streaming,
/// `retarget eval`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineConfig {
    /// Gauss-Newton steps (0: the network's answer as it is).
    pub iterations: usize,
    /// Weight of `||q - q_net||^2` (m^2 per rad^2, against the weighted mean squared pair
    /// distance of `L_dist`): how far the answer may leave the network's.
    pub proximal: f64,
    /// Levenberg-Marquardt damping of each step (m^2 per rad^2): keeps a step short where
    /// the Jacobian is singular (a straight knee or elbow).
    pub damping: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        // Measured on CMU 131_01 (H1-2, the default network: 0.033 / 0.027 m, jitter 37.6
        // rad/s^2, the input's own 104): one step, proximal 1e-3: 0.013 / 0.009 m at 46 rad/s^2;
        // proximal 1e-4: 0.011 / 0.008 at 62; 3e-3: 0.016 / 0.012 at 41. More steps gain
        // under a millimetre and add jitter (docs/experiments.md).
        RefineConfig {
            iterations: 1,
            proximal: 1e-3,
            damping: 1e-4,
        }
    }
}

/// The refinement of one robot, built once (see the module doc).
#[derive(Debug, Clone)]
pub struct Refiner {
    pub cfg: RefineConfig,
    model: RobotModel,
    /// Robot link of each mapping pair, and the root link the positions refer to.
    links: Vec<usize>,
    root: usize,
    /// Per pair, `w_p / sum w` (as in `L_dist`).
    weight: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Per DoF: child link, axis (child frame), revolute (else prismatic), and which pairs
    /// (and whether the root) lie below it.
    dofs: Vec<DofInfo>,
}

#[derive(Debug, Clone)]
struct DofInfo {
    child: usize,
    axis: DVec3,
    revolute: bool,
    below: Vec<bool>,
    root_below: bool,
}

impl Refiner {
    pub fn new(robot: &Robot, map: &MappingIndex, cfg: RefineConfig) -> Result<Self> {
        let bad = |field: &str, msg: String| RetargetError::Invalid {
            path: "<convert.refine>".into(),
            field: field.into(),
            msg,
        };
        for (field, v) in [("proximal", cfg.proximal), ("damping", cfg.damping)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("{v}: expected a finite value >= 0")));
            }
        }
        if cfg.iterations > 0 && cfg.proximal + cfg.damping <= 0.0 {
            return Err(bad(
                "damping",
                "proximal + damping must be > 0 (a straight knee makes the Gauss-Newton matrix \
                 singular)"
                    .into(),
            ));
        }
        let m = &robot.model;
        let under = |link: usize, above: usize| {
            let mut l = Some(link);
            while let Some(x) = l {
                if x == above {
                    return true;
                }
                l = m.parent_link(x);
            }
            false
        };
        let dofs = m
            .dofs
            .iter()
            .map(|&j| {
                let jt = &m.joints[j];
                DofInfo {
                    child: jt.child,
                    axis: jt.axis,
                    revolute: !matches!(jt.kind, JointKind::Prismatic),
                    below: map.link.iter().map(|&l| under(l, jt.child)).collect(),
                    root_below: under(map.robot_root, jt.child),
                }
            })
            .collect();
        let sum = map.weight.iter().sum::<f64>().max(1e-12);
        let lim = |f: fn(&gbc_core::robot::model::JointLimits) -> f64| {
            m.dofs
                .iter()
                .map(|&j| f(&m.joints[j].limits).clamp(-1e6, 1e6))
                .collect::<Vec<_>>()
        };
        Ok(Refiner {
            cfg,
            model: m.clone(),
            links: map.link.clone(),
            root: map.robot_root,
            weight: map.weight.iter().map(|w| w / sum).collect(),
            lower: lim(|l| l.lower),
            upper: lim(|l| l.upper),
            dofs,
        })
    }

    /// `q_net` `[N, dof]` (the network's answer) refined against `target` `[N, P, 3]` (the
    /// pose set's calibrated human joints); inside the URDF limits when `cfg.iterations > 0`,
    /// else `q_net` itself.
    pub fn refine(&self, q_net: &Tensor, target: &Tensor) -> Result<Tensor> {
        if self.cfg.iterations == 0 {
            return Ok(q_net.shallow_clone());
        }
        let (dof, p) = (self.dofs.len(), self.links.len());
        let shape_ok = q_net.dim() == 2
            && q_net.size()[1] == dof as i64
            && target.size() == [q_net.size()[0], p as i64, 3];
        if !shape_ok {
            return Err(RetargetError::Invalid {
                path: "<convert.refine>".into(),
                field: "shapes".into(),
                msg: format!(
                    "answers {:?} and targets {:?}; expected [N, {dof}] and [N, {p}, 3]",
                    q_net.size(),
                    target.size()
                ),
            });
        }
        let qn: Vec<f32> = Vec::try_from(q_net.to_kind(Kind::Float).flatten(0, -1))?;
        let tg: Vec<f32> = Vec::try_from(target.to_kind(Kind::Float).flatten(0, -1))?;
        let mut out = vec![0.0f32; qn.len()];
        out.par_chunks_mut(dof)
            .zip(qn.par_chunks(dof))
            .zip(tg.par_chunks(3 * p))
            .try_for_each_init(
                || vec![Pose::IDENTITY; self.model.links.len()],
                |poses, ((o, q), t)| self.refine_frame(q, t, o, poses),
            )?;
        Ok(Tensor::from_slice(&out).view([-1, dof as i64]))
    }

    /// Root-relative pair positions `[P]` and their Jacobian (`3P x dof`, rows x, y, z per
    /// pair) at `q`: revolute DoF `i` with world axis `a` at `o` moves a link below it by
    /// `a x (p - o)`, a prismatic one by `a`; the root frame's own motion enters as
    /// `-w0 x (p - p0)` (none when the root is the base link, as on H1-2 and G1).
    pub fn pairs_and_jacobian(
        &self,
        q: &[f64],
        poses: &mut [Pose],
    ) -> Result<(Vec<DVec3>, DMatrix<f64>)> {
        forward_f64_into(&self.model, None, q, poses).map_err(|e| RetargetError::Invalid {
            path: self.model.source.clone(),
            field: "refine FK".into(),
            msg: e.to_string(),
        })?;
        let (p0, r0) = (poses[self.root].translation, poses[self.root].rotation);
        let r0inv = r0.conjugate();
        let world: Vec<DVec3> = self.links.iter().map(|&l| poses[l].translation).collect();
        let x = world.iter().map(|&w| r0inv * (w - p0)).collect();
        let mut jac = DMatrix::zeros(3 * self.links.len(), self.dofs.len());
        for (i, d) in self.dofs.iter().enumerate() {
            let c = &poses[d.child];
            let a = c.rotation * d.axis;
            let lin = |p: DVec3| {
                if d.revolute {
                    a.cross(p - c.translation)
                } else {
                    a
                }
            };
            let (dp0, w0) = if d.root_below {
                (lin(p0), if d.revolute { a } else { DVec3::ZERO })
            } else {
                (DVec3::ZERO, DVec3::ZERO)
            };
            for (k, &w) in world.iter().enumerate() {
                let dp = if d.below[k] { lin(w) } else { DVec3::ZERO };
                let col = r0inv * (dp - dp0 - w0.cross(w - p0));
                jac[(3 * k, i)] = col.x;
                jac[(3 * k + 1, i)] = col.y;
                jac[(3 * k + 2, i)] = col.z;
            }
        }
        Ok((x, jac))
    }

    fn refine_frame(
        &self,
        q_net: &[f32],
        target: &[f32],
        out: &mut [f32],
        poses: &mut [Pose],
    ) -> Result<()> {
        let dof = self.dofs.len();
        let clamp = |q: &mut [f64]| {
            for ((v, lo), hi) in q.iter_mut().zip(&self.lower).zip(&self.upper) {
                *v = v.clamp(*lo, *hi);
            }
        };
        let qn: Vec<f64> = q_net.iter().map(|&v| v as f64).collect();
        let mut q = qn.clone();
        clamp(&mut q);
        let reg = self.cfg.proximal + self.cfg.damping;
        for _ in 0..self.cfg.iterations {
            let (x, j) = self.pairs_and_jacobian(&q, poses)?;
            // H = J^T W J + reg I, g = J^T W r + proximal (q - q_net).
            let mut wj = j.clone();
            let mut r = DVector::zeros(3 * x.len());
            for (k, xk) in x.iter().enumerate() {
                let t = DVec3::new(
                    target[3 * k] as f64,
                    target[3 * k + 1] as f64,
                    target[3 * k + 2] as f64,
                );
                let d = *xk - t;
                for (c, v) in [d.x, d.y, d.z].into_iter().enumerate() {
                    r[3 * k + c] = v;
                }
                for c in 0..3 {
                    wj.row_mut(3 * k + c).scale_mut(self.weight[k]);
                }
            }
            let mut h = wj.transpose() * &j;
            let mut g = wj.transpose() * r;
            for i in 0..dof {
                h[(i, i)] += reg;
                g[i] += self.cfg.proximal * (q[i] - qn[i]);
            }
            let Some(ch) = h.cholesky() else {
                return Err(RetargetError::Invalid {
                    path: "<convert.refine>".into(),
                    field: "answer".into(),
                    msg: "the Gauss-Newton matrix is not positive definite (a non-finite \
                          target or answer)"
                        .into(),
                });
            };
            let dq = ch.solve(&g);
            for i in 0..dof {
                q[i] -= dq[i];
            }
            clamp(&mut q);
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(RetargetError::Invalid {
                path: "<convert.refine>".into(),
                field: format!("answer[{i}]"),
                msg: "not finite".into(),
            });
        }
        for (o, v) in out.iter_mut().zip(&q) {
            *o = *v as f32;
        }
        Ok(())
    }
}

/// `q_net` `[N, dof]` refined against `target` `[N, P, 3]` by `cfg` (a [`Refiner`] built for
/// one call).
pub fn refine(
    robot: &Robot,
    map: &MappingIndex,
    q_net: &Tensor,
    target: &Tensor,
    cfg: &RefineConfig,
) -> Result<Tensor> {
    Refiner::new(robot, map, cfg.clone())?.refine(q_net, target)
}
