//! Batched f32 forward kinematics on the CPU (simulator, rewards, data processing), plus an f64
//! single-configuration path on the model itself.
//!
//! Conventions (the tch FK mirrors them):
//! - a link pose is the pose of the **link frame** (not the inertial frame) in the world:
//!   7 numbers `[x, y, z, qw, qx, qy, qz]` — position, then a unit quaternion **w first**;
//! - `q` is ordered as [`RobotModel::dofs`] (URDF file order of the actuated joints);
//! - link `i` = `T_parent * T_origin * T_joint(q)`, with `T_joint` a rotation of `q` about the
//!   unit axis (revolute, continuous) or a translation of `q` along it (prismatic), both in the
//!   joint frame;
//! - the root pose is given (floating base) or the identity (root fixed at the origin).
//!
//! The tree relies on the loader's order: link `i > 0` has parent joint `i - 1` and its parent
//! link comes before it, so one pass over the links in order is enough.

use crate::error::{CoreError, Result};
use crate::math::{quat_mul, quat_normalize, quat_rotate};
use crate::robot::{JointKind, Pose, RobotModel};
use glam::{DQuat, DVec3};
use rayon::prelude::*;

/// Floats per link pose in flat buffers: `[x, y, z, qw, qx, qy, qz]`.
pub const POSE_DIM: usize = 7;

/// One link pose in the world: position and w-first unit quaternion.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct LinkPose {
    pub pos: [f32; 3],
    /// `[w, x, y, z]`.
    pub quat: [f32; 4],
}

impl LinkPose {
    pub const IDENTITY: LinkPose = LinkPose {
        pos: [0.0; 3],
        quat: [1.0, 0.0, 0.0, 0.0],
    };

    /// From the flat 7-float layout `[x, y, z, qw, qx, qy, qz]`.
    pub fn from_array(a: &[f32; 7]) -> LinkPose {
        LinkPose {
            pos: [a[0], a[1], a[2]],
            quat: [a[3], a[4], a[5], a[6]],
        }
    }

    pub fn to_array(&self) -> [f32; 7] {
        let (p, q) = (self.pos, self.quat);
        [p[0], p[1], p[2], q[0], q[1], q[2], q[3]]
    }
}

/// How a joint moves its child.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FkJointKind {
    Fixed,
    /// Revolute or continuous: rotation about the axis.
    Rotate,
    /// Translation along the axis.
    Translate,
}

/// Per non-root link `i` (index `i - 1` here): everything FK needs about its parent joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FkJoint {
    pub parent: usize,
    pub origin_pos: [f32; 3],
    /// `[w, x, y, z]`.
    pub origin_quat: [f32; 4],
    /// Unit axis in the joint frame.
    pub axis: [f32; 3],
    pub kind: FkJointKind,
    /// Index into `q` (`usize::MAX` for fixed joints; look at `kind` first).
    pub dof: usize,
}

/// The precomputed kinematic tree of a [`RobotModel`] in f32.
#[derive(Clone, Debug)]
pub struct FkTree {
    pub num_links: usize,
    pub num_dofs: usize,
    /// `joints[i - 1]` moves link `i`.
    pub joints: Vec<FkJoint>,
}

impl FkTree {
    pub fn new(model: &RobotModel) -> Result<FkTree> {
        let invalid = |message: String| CoreError::Invalid {
            context: format!("FkTree for {}", model.source.display()),
            message,
        };
        let n = model.links.len();
        if n == 0 || model.joints.len() != n - 1 {
            return Err(invalid(format!(
                "{n} links but {} joints",
                model.joints.len()
            )));
        }
        let mut joints = Vec::with_capacity(n - 1);
        for (j, joint) in model.joints.iter().enumerate() {
            // The order invariant of the loader, relied on by the single forward pass.
            if joint.child != j + 1 || joint.parent >= joint.child {
                return Err(invalid(format!(
                    "joint {} (#{j}) connects link {} -> {}: links must be in loader order",
                    joint.name, joint.parent, joint.child
                )));
            }
            let q = joint.origin.rotation.normalize();
            let t = joint.origin.translation;
            let (kind, dof) = match (joint.kind, joint.dof) {
                (JointKind::Fixed, _) => (FkJointKind::Fixed, usize::MAX),
                (JointKind::Revolute | JointKind::Continuous, Some(d)) => (FkJointKind::Rotate, d),
                (JointKind::Prismatic, Some(d)) => (FkJointKind::Translate, d),
                (_, None) => {
                    return Err(invalid(format!(
                        "actuated joint {} has no dof index",
                        joint.name
                    )));
                }
            };
            if kind != FkJointKind::Fixed && dof >= model.dofs.len() {
                return Err(invalid(format!(
                    "joint {} has dof {dof} out of range",
                    joint.name
                )));
            }
            joints.push(FkJoint {
                parent: joint.parent,
                origin_pos: [t.x as f32, t.y as f32, t.z as f32],
                origin_quat: quat_normalize([q.w as f32, q.x as f32, q.y as f32, q.z as f32]),
                axis: joint.axis.as_vec3().to_array(),
                kind,
                dof,
            });
        }
        Ok(FkTree {
            num_links: n,
            num_dofs: model.dofs.len(),
            joints,
        })
    }

    /// Link poses of one configuration. `root`: the root link pose `[x, y, z, qw, qx, qy, qz]`,
    /// identity when `None`. `q.len()` must be `num_dofs`, `out.len()` `num_links`.
    pub fn forward(&self, root: Option<&[f32; 7]>, q: &[f32], out: &mut [LinkPose]) -> Result<()> {
        self.check(1, q.len(), out.len() * POSE_DIM)?;
        out[0] = root.map_or(LinkPose::IDENTITY, LinkPose::from_array);
        for (i, j) in self.joints.iter().enumerate() {
            let p = out[j.parent];
            out[i + 1] = self.child_pose(j, &p, q);
        }
        Ok(())
    }

    /// Link poses of a batch: `q` is `B x num_dofs`, `out` is `B x num_links x 7`,
    /// `roots` (optional) `B x 7`. Parallel over the batch; each configuration is computed
    /// independently, so the result does not depend on the thread count.
    pub fn forward_batch(&self, roots: Option<&[f32]>, q: &[f32], out: &mut [f32]) -> Result<()> {
        let nd = self.num_dofs;
        let stride = self.num_links * POSE_DIM;
        let batch = out.len().checked_div(stride).unwrap_or(0);
        self.check(batch, q.len(), out.len())?;
        if let Some(r) = roots
            && r.len() != batch * POSE_DIM
        {
            return Err(self.size_err(format!(
                "roots has {} floats, expected {}",
                r.len(),
                batch * POSE_DIM
            )));
        }
        out.par_chunks_mut(stride)
            .with_min_len(64)
            .enumerate()
            .for_each(|(b, o)| {
                let qb = &q[b * nd..(b + 1) * nd];
                let root = roots.map(|r| &r[b * POSE_DIM..(b + 1) * POSE_DIM]);
                self.forward_flat(root, qb, o);
            });
        Ok(())
    }

    /// One configuration into the flat layout (no checks: callers did them).
    fn forward_flat(&self, root: Option<&[f32]>, q: &[f32], out: &mut [f32]) {
        match root {
            Some(r) => out[..POSE_DIM].copy_from_slice(r),
            None => out[..POSE_DIM].copy_from_slice(&LinkPose::IDENTITY.to_array()),
        }
        for (i, j) in self.joints.iter().enumerate() {
            let b = j.parent * POSE_DIM;
            let p = LinkPose {
                pos: [out[b], out[b + 1], out[b + 2]],
                quat: [out[b + 3], out[b + 4], out[b + 5], out[b + 6]],
            };
            let c = self.child_pose(j, &p, q).to_array();
            let o = (i + 1) * POSE_DIM;
            out[o..o + POSE_DIM].copy_from_slice(&c);
        }
    }

    #[inline]
    fn child_pose(&self, j: &FkJoint, parent: &LinkPose, q: &[f32]) -> LinkPose {
        // Joint frame in the world.
        let rot = quat_mul(parent.quat, j.origin_quat);
        let t = quat_rotate(parent.quat, j.origin_pos);
        let mut pos = [
            parent.pos[0] + t[0],
            parent.pos[1] + t[1],
            parent.pos[2] + t[2],
        ];
        let quat = match j.kind {
            FkJointKind::Fixed => rot,
            FkJointKind::Rotate => {
                let (s, c) = (0.5 * q[j.dof]).sin_cos();
                let a = j.axis;
                quat_mul(rot, [c, a[0] * s, a[1] * s, a[2] * s])
            }
            FkJointKind::Translate => {
                let d = q[j.dof];
                let m = quat_rotate(rot, [j.axis[0] * d, j.axis[1] * d, j.axis[2] * d]);
                pos = [pos[0] + m[0], pos[1] + m[1], pos[2] + m[2]];
                rot
            }
        };
        // Renormalizing keeps long chains unit-norm in f32 (and costs 4 mul + 1 sqrt).
        LinkPose {
            pos,
            quat: quat_normalize(quat),
        }
    }

    fn size_err(&self, message: String) -> CoreError {
        CoreError::Invalid {
            context: "FkTree::forward".to_string(),
            message,
        }
    }

    fn check(&self, batch: usize, q_len: usize, out_len: usize) -> Result<()> {
        if out_len != batch * self.num_links * POSE_DIM {
            return Err(self.size_err(format!(
                "out has {out_len} floats, not a multiple of {} links x 7",
                self.num_links
            )));
        }
        if q_len != batch * self.num_dofs {
            return Err(self.size_err(format!(
                "q has {q_len} values, expected {batch} x {} dofs",
                self.num_dofs
            )));
        }
        Ok(())
    }
}

/// f64 FK of one configuration, straight from the model (data processing, tests). Returns the
/// world pose of every link; `root` defaults to the identity.
pub fn forward_f64(model: &RobotModel, root: Option<&Pose>, q: &[f64]) -> Result<Vec<Pose>> {
    let mut out = vec![Pose::IDENTITY; model.links.len()];
    forward_f64_into(model, root, q, &mut out)?;
    Ok(out)
}

/// [`forward_f64`] into a caller-provided buffer of `model.links.len()` poses.
pub fn forward_f64_into(
    model: &RobotModel,
    root: Option<&Pose>,
    q: &[f64],
    out: &mut [Pose],
) -> Result<()> {
    if q.len() != model.dofs.len() || out.len() != model.links.len() {
        return Err(CoreError::Invalid {
            context: "forward_f64".to_string(),
            message: format!(
                "q has {} values (expected {}), out {} poses (expected {})",
                q.len(),
                model.dofs.len(),
                out.len(),
                model.links.len()
            ),
        });
    }
    if out.is_empty() {
        return Ok(());
    }
    out[0] = root.copied().unwrap_or(Pose::IDENTITY);
    for joint in &model.joints {
        let motion = joint_motion(joint.kind, joint.axis, joint.dof.map_or(0.0, |d| q[d]));
        let p = out[joint.parent];
        out[joint.child] = p.mul(&joint.origin).mul(&motion);
    }
    Ok(())
}

/// `T_joint(q)`: the child frame in the joint frame.
pub fn joint_motion(kind: JointKind, axis: DVec3, q: f64) -> Pose {
    match kind {
        JointKind::Fixed => Pose::IDENTITY,
        JointKind::Revolute | JointKind::Continuous => Pose {
            translation: DVec3::ZERO,
            rotation: DQuat::from_axis_angle(axis, q),
        },
        JointKind::Prismatic => Pose {
            translation: axis * q,
            rotation: DQuat::IDENTITY,
        },
    }
}
