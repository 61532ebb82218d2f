//! Batched differentiable forward kinematics in tch (shape fitting, retargeting losses, IK
//! networks): link poses of a [`RobotModel`] for a batch of joint vectors, with autograd through
//! the joint angles and the floating root.
//!
//! How the tree is evaluated (built once in [`TchFk::new`]):
//! - Chains of fixed joints are merged into constants. A *body* is the root or a link whose
//!   parent joint is actuated; every link is "its anchor body times a constant offset".
//! - All actuated joints are evaluated at once: with `M` the constant parent-body <- joint frame
//!   rotation and `K` the cross-product matrix of the axis, Rodrigues gives
//!   `M R(axis, q) = M + sin q (M K) + (1 - cos q) (M K^2)`, i.e. three precomputed constant
//!   matrices and elementwise ops over `[B, bodies, 3, 3]` (no per-joint ops, no quaternions).
//! - Bodies are grouped by depth. The parents of depth `d` all lie in depth `d - 1`, so each
//!   depth is one gather + one batched 3x3 product; a humanoid has ~8 depths for ~30 bodies.
//! - Every link (also fixed ones: imu, camera, ...) is then one gather + one batched product.
//!
//! Output layout (same as the CPU FK in [`super::fk`]): link order of [`RobotModel::links`],
//! positions `[B, L, 3]`, rotation matrices `[B, L, 3, 3]` (world <- link), quaternions
//! `[B, L, 4]` as `w, x, y, z` with `w >= 0`.

use crate::error::{CoreError, Result};
use crate::robot::model::{JointKind, Pose, RobotModel};
use glam::{DMat3, DVec3};
use tch::{Device, Kind, Tensor};

/// Where and in which precision the FK tensors live.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TchFkOptions {
    pub device: Device,
    /// `Kind::Float` (default) or `Kind::Double`.
    pub kind: Kind,
    /// Check that `q` and the root are finite on every call (one reduction and a host sync; cheap
    /// on the CPU). Non-finite inputs are an error instead of NaN poses.
    pub check_finite: bool,
}

impl Default for TchFkOptions {
    fn default() -> Self {
        TchFkOptions {
            device: Device::Cpu,
            kind: Kind::Float,
            check_finite: true,
        }
    }
}

/// Link poses of a batch, in model link order.
#[derive(Debug)]
pub struct LinkPoses {
    /// `[B, L, 3]` link frame origins in the world (root) frame.
    pub pos: Tensor,
    /// `[B, L, 3, 3]` rotation matrices, world <- link.
    pub rot: Tensor,
    /// `[B, L, 4]` unit quaternions `w, x, y, z` with `w >= 0`; only when requested.
    pub quat: Option<Tensor>,
}

impl LinkPoses {
    /// `[B, L, 7]` as `x, y, z, qw, qx, qy, qz`: the flat layout of the CPU FK
    /// ([`super::fk::POSE_DIM`]).
    pub fn pose7(&self) -> Tensor {
        let quat = match &self.quat {
            Some(q) => q.shallow_clone(),
            None => matrix_to_quat(&self.rot),
        };
        Tensor::cat(&[&self.pos, &quat], -1)
    }
}

/// One depth of the body tree: bodies `start..start + len` (in depth order, root excluded) whose
/// parents are at `parent` in the previous depth's output.
#[derive(Debug)]
struct Depth {
    start: i64,
    len: i64,
    /// Index into the previous depth's `[B, n, ...]` output; `None` when the parent is the root.
    parent: Option<Tensor>,
}

/// Differentiable batched FK of one robot, built once from a [`RobotModel`].
#[derive(Debug)]
pub struct TchFk {
    opts: TchFkOptions,
    num_links: usize,
    num_dofs: usize,
    /// Per actuated body (depth order): its entry in `q`.
    body_dof: Tensor,
    /// Per actuated body: `M`, `M K`, `M K^2` (`[N, 3, 3]`, zero K for prismatic joints).
    body_m: Tensor,
    body_mk: Tensor,
    body_mk2: Tensor,
    /// Per actuated body: constant translation and the prismatic direction `M axis` (`[N, 3]`).
    body_t: Tensor,
    body_dir: Tensor,
    has_prismatic: bool,
    /// Per actuated body, repeated for the 3 rows `i` of the parent rotation (`[3 N, rows, 3]`):
    /// rows 0-8 `M^T, (M K)^T, (M K^2)^T`, row 9 the translation, row 10 (prismatic only) the
    /// direction. `Y @ R_parent[i]` (one gemm per depth, B columns) gives row `i` of all the
    /// products `R_parent M`, `R_parent M K`, ... at once.
    body_y: Tensor,
    depths: Vec<Depth>,
    /// Per link: its anchor body in the concatenation `[root, depth 1, depth 2, ...]`.
    link_anchor: Tensor,
    link_anchor_idx: Vec<i64>,
    /// Per link: anchor body <- link frame (`[L, 3, 3]`, `[L, 3]`).
    /// Per link, repeated 3x (`[3 L, 4, 3]`): rows 0-2 the offset rotation transposed, row 3
    /// the offset translation (same gemm trick as `body_y`).
    link_y: Tensor,
    link_trans_host: Vec<DVec3>,
    /// True when no link hangs off a fixed joint (the per-link offsets are all identity).
    links_are_bodies: bool,
}

/// An actuated joint together with the fixed chain above it.
struct BodyDef {
    parent_body: usize,
    depth: usize,
    dof: usize,
    kind: JointKind,
    /// Parent body frame <- joint frame.
    merged: Pose,
    axis: DVec3,
}

fn invalid(context: impl Into<String>, message: impl Into<String>) -> CoreError {
    CoreError::Invalid {
        context: context.into(),
        message: message.into(),
    }
}

/// Row-major entries of a 3x3 matrix.
fn rows(m: &DMat3) -> [f64; 9] {
    m.transpose().to_cols_array()
}

fn cross_matrix(a: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, a.z, -a.y),
        DVec3::new(-a.z, 0.0, a.x),
        DVec3::new(a.y, -a.x, 0.0),
    )
}

impl TchFk {
    pub fn new(model: &RobotModel, opts: TchFkOptions) -> Result<TchFk> {
        let ctx = || format!("{}: tch FK", model.source.display());
        if !matches!(opts.kind, Kind::Float | Kind::Double) {
            return Err(invalid(
                ctx(),
                format!("kind {:?} is not Float or Double", opts.kind),
            ));
        }
        let num_links = model.links.len();
        if num_links == 0 {
            return Err(invalid(ctx(), "model has no links"));
        }
        if model.links[0].parent_joint.is_some() {
            return Err(invalid(
                ctx(),
                format!("root link {} has a parent joint", model.links[0].name),
            ));
        }

        // Anchor body (index into `bodies`, 0 = root) and anchor <- link offset, per link.
        let mut anchor = vec![0usize; num_links];
        let mut offset = vec![Pose::IDENTITY; num_links];
        let mut bodies: Vec<BodyDef> = Vec::new();
        let mut body_depth = vec![0usize]; // per body incl. root
        for (l, link) in model.links.iter().enumerate().skip(1) {
            let j = link
                .parent_joint
                .ok_or_else(|| invalid(ctx(), format!("link {} has no parent joint", link.name)))?;
            let joint = model.joints.get(j).ok_or_else(|| {
                invalid(
                    ctx(),
                    format!("link {}: joint index {j} out of range", link.name),
                )
            })?;
            if joint.child != l || joint.parent >= l {
                return Err(invalid(
                    ctx(),
                    format!("joint {}: links not in topological order", joint.name),
                ));
            }
            let p = joint.parent;
            let merged = offset[p].mul(&joint.origin);
            let finite = merged.translation.is_finite()
                && merged.rotation.is_finite()
                && joint.axis.is_finite();
            if !finite {
                return Err(invalid(
                    ctx(),
                    format!("joint {}: non-finite origin or axis", joint.name),
                ));
            }
            if joint.kind.is_actuated() {
                let dof = joint.dof.filter(|&d| d < model.dofs.len()).ok_or_else(|| {
                    invalid(
                        ctx(),
                        format!(
                            "joint {}: actuated joint without a valid dof index",
                            joint.name
                        ),
                    )
                })?;
                let depth = body_depth[anchor[p]] + 1;
                bodies.push(BodyDef {
                    parent_body: anchor[p],
                    depth,
                    dof,
                    kind: joint.kind,
                    merged,
                    axis: joint.axis.normalize(),
                });
                body_depth.push(depth);
                anchor[l] = bodies.len();
                offset[l] = Pose::IDENTITY;
            } else {
                anchor[l] = anchor[p];
                offset[l] = merged;
            }
        }

        // Depth order of the actuated bodies (stable: topological order within a depth).
        let mut order: Vec<usize> = (0..bodies.len()).collect();
        order.sort_by_key(|&b| bodies[b].depth);
        // Position of each body (1-based, root = 0) in the concatenated depth-ordered output.
        let mut position = vec![0usize; bodies.len() + 1];
        for (k, &b) in order.iter().enumerate() {
            position[b + 1] = k + 1;
        }
        let max_depth = bodies.iter().map(|b| b.depth).max().unwrap_or(0);
        let mut depths = Vec::with_capacity(max_depth);
        let mut depth_start = vec![0usize; max_depth + 2]; // position of the first body per depth
        depth_start[0] = 0;
        let mut k = 0usize;
        for d in 1..=max_depth {
            depth_start[d] = k + 1;
            let start = k;
            while k < order.len() && bodies[order[k]].depth == d {
                k += 1;
            }
            let members = &order[start..k];
            let parent = if d == 1 {
                None
            } else {
                let idx: Vec<i64> = members
                    .iter()
                    .map(|&b| (position[bodies[b].parent_body] - depth_start[d - 1]) as i64)
                    .collect();
                Some(Tensor::from_slice(&idx).to_device(opts.device))
            };
            depths.push(Depth {
                start: start as i64,
                len: (k - start) as i64,
                parent,
            });
        }

        let mut dof_idx = Vec::with_capacity(order.len());
        let (mut m9, mut mk9, mut mk29) = (Vec::new(), Vec::new(), Vec::new());
        let (mut t3, mut dir3) = (Vec::new(), Vec::new());
        let mut has_prismatic = false;
        for &b in &order {
            let body = &bodies[b];
            let m = DMat3::from_quat(body.merged.rotation);
            let (mk, mk2, dir) = match body.kind {
                JointKind::Prismatic => {
                    has_prismatic = true;
                    (DMat3::ZERO, DMat3::ZERO, m * body.axis)
                }
                _ => {
                    let k = cross_matrix(body.axis);
                    (m * k, m * k * k, DVec3::ZERO)
                }
            };
            dof_idx.push(body.dof as i64);
            m9.extend(rows(&m));
            mk9.extend(rows(&mk));
            mk29.extend(rows(&mk2));
            t3.extend(body.merged.translation.to_array());
            dir3.extend(dir.to_array());
        }
        let n = order.len() as i64;
        // Rows of `body_y` (see the field): `rows(&X.transpose())` is `X^T` row-major.
        let body_rows: i64 = if has_prismatic { 11 } else { 10 };
        let mut y = Vec::with_capacity((n * 3 * body_rows * 3) as usize);
        for (k, &b) in order.iter().enumerate() {
            let mut rows_b: Vec<f64> = Vec::with_capacity((body_rows * 3) as usize);
            for mat in [&m9, &mk9, &mk29] {
                let m = DMat3::from_cols_array_2d(&[
                    [mat[k * 9], mat[k * 9 + 3], mat[k * 9 + 6]],
                    [mat[k * 9 + 1], mat[k * 9 + 4], mat[k * 9 + 7]],
                    [mat[k * 9 + 2], mat[k * 9 + 5], mat[k * 9 + 8]],
                ]);
                rows_b.extend(rows(&m.transpose()));
            }
            rows_b.extend(bodies[b].merged.translation.to_array());
            if has_prismatic {
                rows_b.extend_from_slice(&dir3[k * 3..k * 3 + 3]);
            }
            for _ in 0..3 {
                y.extend_from_slice(&rows_b);
            }
        }
        let to = |v: &[f64], shape: &[i64]| {
            Tensor::from_slice(v)
                .reshape(shape)
                .to_kind(opts.kind)
                .to_device(opts.device)
        };

        let link_anchor_idx: Vec<i64> = anchor.iter().map(|&a| position[a] as i64).collect();
        let link_trans_host: Vec<DVec3> = offset.iter().map(|p| p.translation).collect();
        let links_are_bodies = offset.iter().all(|p| *p == Pose::IDENTITY);
        let l = num_links as i64;
        let mut ly = Vec::with_capacity(num_links * 36);
        for p in &offset {
            let mut rows_l = rows(&DMat3::from_quat(p.rotation).transpose()).to_vec();
            rows_l.extend(p.translation.to_array());
            for _ in 0..3 {
                ly.extend_from_slice(&rows_l);
            }
        }

        Ok(TchFk {
            opts,
            num_links,
            num_dofs: model.dofs.len(),
            body_dof: Tensor::from_slice(&dof_idx).to_device(opts.device),
            body_m: to(&m9, &[n, 3, 3, 1]),
            body_mk: to(&mk9, &[n, 3, 3, 1]),
            body_mk2: to(&mk29, &[n, 3, 3, 1]),
            body_t: to(&t3, &[n, 3, 1]),
            body_dir: to(&dir3, &[n, 3, 1]),
            has_prismatic,
            body_y: to(&y, &[n * 3, body_rows, 3]),
            depths,
            link_anchor: Tensor::from_slice(&link_anchor_idx).to_device(opts.device),
            link_anchor_idx,
            link_y: to(&ly, &[l * 3, 4, 3]),
            link_trans_host,
            links_are_bodies,
        })
    }

    pub fn options(&self) -> TchFkOptions {
        self.opts
    }

    pub fn num_links(&self) -> usize {
        self.num_links
    }

    pub fn num_dofs(&self) -> usize {
        self.num_dofs
    }

    /// Poses of all links. `q`: `[B, dof]` in `RobotModel::dofs` order; `root`: optional world
    /// pose of the root link, position `[B, 3]` and quaternion `[B, 4]` (`w, x, y, z`; normalized
    /// here, so its gradient is tangent to the unit sphere). Without a root the root link sits at
    /// the origin with identity orientation. `with_quat` adds [`LinkPoses::quat`].
    pub fn forward(
        &self,
        q: &Tensor,
        root: Option<(&Tensor, &Tensor)>,
        with_quat: bool,
    ) -> Result<LinkPoses> {
        let (body_r, body_t) = self.bodies(q, root)?;
        let ar = body_r.index_select(0, &self.link_anchor); // [L, 3, 3, B]
        let at = body_t.index_select(0, &self.link_anchor); // [L, 3, B]
        let (pos, rot) = if self.links_are_bodies {
            (at, ar)
        } else {
            let l = self.num_links as i64;
            let b = ar.size()[3];
            let out = self.link_y.bmm(&ar.view([l * 3, 3, b])); // [3 L, 4, B]
            let rot = out.narrow(1, 0, 3).reshape([l, 3, 3, b]);
            (at + out.select(1, 3).view([l, 3, b]), rot)
        };
        let pos = pos.permute([2, 0, 1]).contiguous();
        let rot = rot.permute([3, 0, 1, 2]).contiguous();
        let quat = with_quat.then(|| matrix_to_quat(&rot));
        Ok(LinkPoses { pos, rot, quat })
    }

    /// Positions `[B, links.len(), 3]` of the chosen links only (e.g. the links a retargeting
    /// loss maps), in the order given. Cheaper than [`TchFk::forward`]: no link rotations.
    pub fn link_positions(
        &self,
        q: &Tensor,
        root: Option<(&Tensor, &Tensor)>,
        links: &[usize],
    ) -> Result<Tensor> {
        if let Some(&bad) = links.iter().find(|&&l| l >= self.num_links) {
            return Err(invalid(
                "tch FK link_positions",
                format!(
                    "link index {bad} out of range (robot has {} links)",
                    self.num_links
                ),
            ));
        }
        let (body_r, body_t) = self.bodies(q, root)?;
        let idx: Vec<i64> = links.iter().map(|&l| self.link_anchor_idx[l]).collect();
        let idx = Tensor::from_slice(&idx).to_device(self.opts.device);
        let pos = body_t.index_select(0, &idx); // [n, 3, B]
        if links
            .iter()
            .any(|&l| self.link_trans_host[l] != DVec3::ZERO)
        {
            let (n, b) = (links.len() as i64, pos.size()[2]);
            let ar = body_r.index_select(0, &idx).view([n * 3, 3, b]);
            let rows: Vec<f64> = links
                .iter()
                .flat_map(|&l| {
                    let t = self.link_trans_host[l].to_array();
                    [t, t, t].into_iter().flatten()
                })
                .collect();
            let rows = Tensor::from_slice(&rows)
                .reshape([n * 3, 1, 3])
                .to_kind(self.opts.kind)
                .to_device(self.opts.device);
            return Ok((pos + rows.bmm(&ar).view([n, 3, b]))
                .permute([2, 0, 1])
                .contiguous());
        }
        Ok(pos.permute([2, 0, 1]).contiguous())
    }

    fn check_input(&self, name: &str, t: &Tensor, batch: Option<i64>, width: i64) -> Result<i64> {
        let ctx = format!("tch FK input {name}");
        let size = t.size();
        if size.len() != 2 || size[1] != width || batch.is_some_and(|b| b != size[0]) {
            let want = batch.map_or("B".to_string(), |b| b.to_string());
            return Err(invalid(
                ctx,
                format!("shape {size:?}, expected [{want}, {width}]"),
            ));
        }
        if t.kind() != self.opts.kind || t.device() != self.opts.device {
            return Err(invalid(
                ctx,
                format!(
                    "{:?} on {:?}, the FK was built for {:?} on {:?}",
                    t.kind(),
                    t.device(),
                    self.opts.kind,
                    self.opts.device
                ),
            ));
        }
        if self.opts.check_finite && size[0] > 0 {
            let ok = t.detach().isfinite().all().int64_value(&[]) != 0;
            if !ok {
                return Err(invalid(ctx, "contains NaN or infinite values"));
            }
        }
        Ok(size[0])
    }

    /// World rotations `[1 + N, 3, 3, B]` and positions `[1 + N, 3, B]` of the root and the
    /// actuated bodies in depth order. The batch is the innermost dimension so that every op of
    /// the chain is a vectorized elementwise op over B (tiny batched 3x3 matmuls are slow on
    /// the CPU).
    fn bodies(&self, q: &Tensor, root: Option<(&Tensor, &Tensor)>) -> Result<(Tensor, Tensor)> {
        let b = self.check_input("q", q, None, self.num_dofs as i64)?;
        let root = match root {
            Some((p, r)) => {
                self.check_input("root position", p, Some(b), 3)?;
                self.check_input("root quaternion", r, Some(b), 4)?;
                let t = p.transpose(0, 1).unsqueeze(0); // [1, 3, B]
                let r = quat_to_matrix(r).permute([1, 2, 0]).unsqueeze(0); // [1, 3, 3, B]
                Some((t, r))
            }
            None => None,
        };
        let n = self.body_m.size()[0];

        // Joint angles and Rodrigues coefficients of all actuated bodies at once.
        let theta = q
            .index_select(1, &self.body_dof)
            .transpose(0, 1)
            .contiguous(); // [N, B]
        let s = theta.sin().view([n, 1, 1, b]);
        let c = (theta.cos() * -1.0 + 1.0).view([n, 1, 1, b]);
        // Local transforms (parent body <- body) of a depth, used only below the identity root.
        let local_r = |start: i64, len: i64| {
            let m = |t: &Tensor| t.narrow(0, start, len);
            m(&self.body_m) + m(&s) * m(&self.body_mk) + m(&c) * m(&self.body_mk2)
        };
        let local_t = |start: i64, len: i64| {
            let t = self.body_t.narrow(0, start, len);
            if self.has_prismatic {
                let td = theta.narrow(0, start, len).view([len, 1, b]);
                t + td * self.body_dir.narrow(0, start, len)
            } else {
                t.expand([len, 3, b], false).contiguous()
            }
        };

        let (mut all_r, mut all_t) = match &root {
            Some((t, r)) => (vec![r.shallow_clone()], vec![t.shallow_clone()]),
            None => {
                let dev = (self.opts.kind, self.opts.device);
                let eye = Tensor::eye(3, dev)
                    .view([1, 3, 3, 1])
                    .expand([1, 3, 3, b], false);
                (vec![eye], vec![Tensor::zeros([1, 3, b], dev)])
            }
        };
        let mut prev: Option<(Tensor, Tensor)> = None;
        for depth in &self.depths {
            let (start, len) = (depth.start, depth.len);
            let parent = match (&depth.parent, &prev, &root) {
                (Some(idx), Some((r, t)), _) => {
                    Some((r.index_select(0, idx), t.index_select(0, idx)))
                }
                (None, _, Some((t, r))) => Some((
                    r.expand([len, 3, 3, b], false).contiguous(),
                    t.expand([len, 3, b], false),
                )),
                _ => None,
            };
            let (wr, wt) = match parent {
                Some((pr, pt)) => {
                    // Row i of R_parent times [M | M K | M K^2 | t | dir], one gemm.
                    let y = self.body_y.narrow(0, start * 3, len * 3);
                    let out = y.bmm(&pr.view([len * 3, 3, b])); // [3 len, rows, B]
                    let p = out.narrow(1, 0, 9).view([len, 3, 3, 3, b]); // [n, i, which, k, B]
                    let (sd, cd) = (s.narrow(0, start, len), c.narrow(0, start, len));
                    let wr = p.select(2, 0) + sd * p.select(2, 1) + cd * p.select(2, 2);
                    let wt = pt + out.select(1, 9).view([len, 3, b]);
                    let wt = if self.has_prismatic {
                        let td = theta.narrow(0, start, len).view([len, 1, b]);
                        wt + td * out.select(1, 10).view([len, 3, b])
                    } else {
                        wt
                    };
                    (wr, wt)
                }
                // The root at the identity: the local transform is the world one.
                None => (local_r(start, len), local_t(start, len)),
            };
            all_r.push(wr.shallow_clone());
            all_t.push(wt.shallow_clone());
            prev = Some((wr, wt));
        }
        Ok((Tensor::cat(&all_r, 0), Tensor::cat(&all_t, 0)))
    }
}

/// Rotation matrices `[..., 3, 3]` of quaternions `[..., 4]` (`w, x, y, z`, normalized first).
pub fn quat_to_matrix(q: &Tensor) -> Tensor {
    let q = q / q.square().sum_dim_intlist(-1, true, None::<Kind>).sqrt();
    let c = q.unbind(-1);
    let (w, x, y, z) = (&c[0], &c[1], &c[2], &c[3]);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (wx, wy, wz) = (w * x, w * y, w * z);
    let e = [
        1.0 - (&yy + &zz) * 2.0,
        (&xy - &wz) * 2.0,
        (&xz + &wy) * 2.0,
        (&xy + &wz) * 2.0,
        1.0 - (&xx + &zz) * 2.0,
        (&yz - &wx) * 2.0,
        (&xz - &wy) * 2.0,
        (&yz + &wx) * 2.0,
        1.0 - (&xx + &yy) * 2.0,
    ];
    let mut shape = w.size();
    shape.extend([3, 3]);
    Tensor::stack(&e, -1).reshape(shape)
}

/// Unit quaternions `[..., 4]` (`w, x, y, z`, `w >= 0`) of rotation matrices `[..., 3, 3]`.
/// Shepperd's method: of the four algebraically equal forms, each element uses the one with the
/// largest denominator, so it is accurate (and its gradient finite) for every rotation.
pub fn matrix_to_quat(r: &Tensor) -> Tensor {
    let e = r.flatten(-2, -1).unbind(-1);
    let (r00, r01, r02) = (&e[0], &e[1], &e[2]);
    let (r10, r11, r12) = (&e[3], &e[4], &e[5]);
    let (r20, r21, r22) = (&e[6], &e[7], &e[8]);
    // 4 w^2, 4 x^2, 4 y^2, 4 z^2; the largest is >= 1, so clamping only touches unused branches.
    let sq = [
        1.0f64 + r00 + r11 + r22,
        1.0f64 + r00 - r11 - r22,
        1.0f64 - r00 + r11 - r22,
        1.0f64 - r00 - r11 + r22,
    ];
    let d: Vec<Tensor> = sq.iter().map(|s| s.clamp_min(0.1).sqrt()).collect(); // 2|w|, 2|x|, ...
    let (a, b, c) = (r21 - r12, r02 - r20, r10 - r01);
    let (xy, xz, yz) = (r01 + r10, r02 + r20, r12 + r21);
    let cand = [
        Tensor::stack(
            &[
                &d[0] * &d[0],
                a.shallow_clone(),
                b.shallow_clone(),
                c.shallow_clone(),
            ],
            -1,
        ) / (&d[0] * 2.0).unsqueeze(-1),
        Tensor::stack(
            &[
                a.shallow_clone(),
                &d[1] * &d[1],
                xy.shallow_clone(),
                xz.shallow_clone(),
            ],
            -1,
        ) / (&d[1] * 2.0).unsqueeze(-1),
        Tensor::stack(
            &[
                b.shallow_clone(),
                xy.shallow_clone(),
                &d[2] * &d[2],
                yz.shallow_clone(),
            ],
            -1,
        ) / (&d[2] * 2.0).unsqueeze(-1),
        Tensor::stack(&[c, xz, yz, &d[3] * &d[3]], -1) / (&d[3] * 2.0).unsqueeze(-1),
    ];
    let cand = Tensor::stack(&cand, -2); // [..., 4 candidates, 4]
    let best = Tensor::stack(&sq, -1).argmax(-1, true); // [..., 1]
    let mut idx_shape = best.size();
    idx_shape.push(4);
    let idx = best.unsqueeze(-1).expand(idx_shape, false);
    let quat = cand.gather(-2, &idx, false).squeeze_dim(-2);
    let w = quat.narrow(-1, 0, 1);
    quat.where_self(&w.ge(0.0), &(-&quat))
}
