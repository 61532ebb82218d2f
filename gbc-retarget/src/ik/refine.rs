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
//! positions and a Cholesky solve of the normal equations. The normal equations follow the
//! kinematic tree's sparsity: a pair's Jacobian is non-zero only in the DoFs above it, so
//! `J^T W J` is summed over each pair's chain, and it falls apart into independent blocks (each
//! leg; the trunk with both arms), each factorised on its own (hand-written: the blocks' sizes
//! are known only at run time, and `nalgebra`'s dynamic Cholesky allocates per call). With the
//! targets' FK per pose as well ([`super::dataset::targets`]), the refined answer costs 7-11 us
//! of CPU a frame over the network's, where the dense `69 x 27` product and the batched tch FK
//! of the targets took ~65 us (H1-2 and G1, a Zen 1 EPYC). A first version in libtorch
//! (finite-difference, then analytic Jacobian) ran the refined answer at 5,800 frames/s against
//! 9,800 for the dense Rust one, and a streamed frame at 1.7 ms against 0.30: op dispatch on
//! 27 x 27 matrices.

use gbc_core::kinematics::fk::forward_f64_into;
use gbc_core::robot::description::Robot;
use gbc_core::robot::model::{JointKind, Pose, RobotModel};
use glam::{DQuat, DVec3};
use nalgebra::DMatrix;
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
    /// The sparsity of the normal equations (see [`Blocks`]).
    blocks: Blocks,
}

/// Which DoFs move which pair, and the independent blocks of `J^T W J` that follow from it.
///
/// The DoFs are renumbered so that each block is a contiguous range (`order[p]` is the DoF at
/// position `p`, `pos[i]` the position of DoF `i`); a pair's chain lists the DoFs whose
/// Jacobian column is non-zero for it, by DoF and by position.
#[derive(Debug, Clone)]
struct Blocks {
    chains: Vec<Vec<(usize, usize)>>,
    order: Vec<usize>,
    pos: Vec<usize>,
    /// `(start, len)` of each block, in positions.
    ranges: Vec<(usize, usize)>,
}

impl Blocks {
    fn new(dofs: &[DofInfo], pairs: usize) -> Self {
        let n = dofs.len();
        let chain_of = |k: usize| -> Vec<usize> {
            (0..n)
                .filter(|&i| dofs[i].below[k] || dofs[i].root_below)
                .collect()
        };
        // Union-find over the DoFs: two DoFs are coupled when one pair lies below both.
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        let raw: Vec<Vec<usize>> = (0..pairs).map(chain_of).collect();
        for c in &raw {
            for w in c.windows(2) {
                let (a, b) = (find(&mut parent, w[0]), find(&mut parent, w[1]));
                parent[a.max(b)] = a.min(b);
            }
        }
        // Blocks in the order of their first DoF, DoFs ascending within each.
        let roots: Vec<usize> = (0..n).map(|i| find(&mut parent, i)).collect();
        let mut order = Vec::with_capacity(n);
        let mut ranges = vec![];
        for r in 0..n {
            if roots[r] != r {
                continue;
            }
            let start = order.len();
            order.extend((0..n).filter(|&i| roots[i] == r));
            ranges.push((start, order.len() - start));
        }
        let mut pos = vec![0; n];
        for (p, &i) in order.iter().enumerate() {
            pos[i] = p;
        }
        let chains = raw
            .into_iter()
            .map(|c| c.into_iter().map(|i| (i, pos[i])).collect())
            .collect();
        Blocks {
            chains,
            order,
            pos,
            ranges,
        }
    }
}

/// One DoF at the current configuration: its joint's world axis and origin, and its motion of
/// the root frame (linear at the root origin, angular; zero unless the root lies below it).
#[derive(Debug, Clone, Copy, Default)]
struct DofMotion {
    axis: DVec3,
    origin: DVec3,
    root_lin: DVec3,
    root_ang: DVec3,
}

/// Per-thread buffers of [`Refiner::refine_frame`].
struct Scratch {
    poses: Vec<Pose>,
    axes: Vec<DofMotion>,
    /// Jacobian columns of one pair, in the order of its chain.
    cols: Vec<DVec3>,
    /// Lower triangle of `J^T W J + reg I` (then its Cholesky factor), row-major in positions.
    h: Vec<f64>,
    /// Gradient, then the step, in positions.
    g: Vec<f64>,
    q: Vec<f64>,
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
        let dofs: Vec<DofInfo> = m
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
        let blocks = Blocks::new(&dofs, map.link.len());
        Ok(Refiner {
            cfg,
            model: m.clone(),
            links: map.link.clone(),
            root: map.robot_root,
            weight: map.weight.iter().map(|w| w / sum).collect(),
            lower: lim(|l| l.lower),
            upper: lim(|l| l.upper),
            dofs,
            blocks,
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
                || self.scratch(),
                |s, ((o, q), t)| self.refine_frame(q, t, o, s),
            )?;
        Ok(Tensor::from_slice(&out).view([-1, dof as i64]))
    }

    /// The sizes of the independent blocks of the normal equations, in the order of their
    /// first DoF. H1-2: each leg's 5 DoFs above its ankle pitch link, the torso with both
    /// arms (13), and the ankle rolls and wrist yaws alone (no pair lies below them).
    pub fn block_sizes(&self) -> Vec<usize> {
        self.blocks.ranges.iter().map(|r| r.1).collect()
    }

    fn scratch(&self) -> Scratch {
        let n = self.dofs.len();
        let longest = self.blocks.chains.iter().map(Vec::len).max().unwrap_or(0);
        Scratch {
            poses: vec![Pose::IDENTITY; self.model.links.len()],
            axes: vec![DofMotion::default(); n],
            cols: vec![DVec3::ZERO; longest],
            h: vec![0.0; n * n],
            g: vec![0.0; n],
            q: vec![0.0; n],
        }
    }

    /// Root-relative pair positions `[P]` and their dense Jacobian (`3P x dof`, rows x, y, z
    /// per pair) at `q`, each entry from [`Refiner::column`]: the reference the refinement's
    /// per-chain normal equations are tested against.
    pub fn pairs_and_jacobian(
        &self,
        q: &[f64],
        poses: &mut [Pose],
    ) -> Result<(Vec<DVec3>, DMatrix<f64>)> {
        let mut axes = vec![DofMotion::default(); self.dofs.len()];
        let (p0, r0inv) = self.linearise(q, poses, &mut axes)?;
        let world: Vec<DVec3> = self.links.iter().map(|&l| poses[l].translation).collect();
        let x = world.iter().map(|&w| r0inv * (w - p0)).collect();
        let mut jac = DMatrix::zeros(3 * self.links.len(), self.dofs.len());
        for i in 0..self.dofs.len() {
            for (k, &w) in world.iter().enumerate() {
                let col = self.column(i, k, &axes[i], w, p0, r0inv);
                jac[(3 * k, i)] = col.x;
                jac[(3 * k + 1, i)] = col.y;
                jac[(3 * k + 2, i)] = col.z;
            }
        }
        Ok((x, jac))
    }

    /// The FK at `q` into `poses` and each DoF's motion into `axes`; returns the root frame's
    /// origin and inverse rotation.
    fn linearise(
        &self,
        q: &[f64],
        poses: &mut [Pose],
        axes: &mut [DofMotion],
    ) -> Result<(DVec3, DQuat)> {
        forward_f64_into(&self.model, None, q, poses).map_err(|e| RetargetError::Invalid {
            path: self.model.source.clone(),
            field: "refine FK".into(),
            msg: e.to_string(),
        })?;
        let (p0, r0) = (poses[self.root].translation, poses[self.root].rotation);
        for (ax, d) in axes.iter_mut().zip(&self.dofs) {
            let c = &poses[d.child];
            let a = c.rotation * d.axis;
            let (root_lin, root_ang) = match (d.root_below, d.revolute) {
                (false, _) => (DVec3::ZERO, DVec3::ZERO),
                (true, true) => (a.cross(p0 - c.translation), a),
                (true, false) => (a, DVec3::ZERO),
            };
            *ax = DofMotion {
                axis: a,
                origin: c.translation,
                root_lin,
                root_ang,
            };
        }
        Ok((p0, r0.conjugate()))
    }

    /// The Jacobian column of pair `k` (at world position `w`) for DoF `i`, in the root frame:
    /// a revolute DoF with world axis `a` at `o` moves a link below it by `a x (w - o)`, a
    /// prismatic one by `a`, and the root frame's own motion enters as `-w0 x (w - p0)`.
    fn column(
        &self,
        i: usize,
        k: usize,
        ax: &DofMotion,
        w: DVec3,
        p0: DVec3,
        r0inv: DQuat,
    ) -> DVec3 {
        let d = &self.dofs[i];
        let dp = match (d.below[k], d.revolute) {
            (false, _) => DVec3::ZERO,
            (true, true) => ax.axis.cross(w - ax.origin),
            (true, false) => ax.axis,
        };
        r0inv * (dp - ax.root_lin - ax.root_ang.cross(w - p0))
    }

    fn refine_frame(
        &self,
        q_net: &[f32],
        target: &[f32],
        out: &mut [f32],
        s: &mut Scratch,
    ) -> Result<()> {
        let n = self.dofs.len();
        let qn: Vec<f64> = q_net.iter().map(|&v| v as f64).collect();
        s.q.clear();
        s.q.extend(
            qn.iter()
                .zip(&self.lower)
                .zip(&self.upper)
                .map(|((v, lo), hi)| v.clamp(*lo, *hi)),
        );
        let reg = self.cfg.proximal + self.cfg.damping;
        for _ in 0..self.cfg.iterations {
            self.normal_equations(target, s)?;
            // H = J^T W J + reg I, g = J^T W r + proximal (q - q_net), in positions.
            for p in 0..n {
                let i = self.blocks.order[p];
                s.h[p * n + p] += reg;
                s.g[p] += self.cfg.proximal * (s.q[i] - qn[i]);
            }
            for &(start, len) in &self.blocks.ranges {
                if !cholesky_solve(&mut s.h, &mut s.g, n, start, len) {
                    return Err(RetargetError::Invalid {
                        path: "<convert.refine>".into(),
                        field: "answer".into(),
                        msg: "the Gauss-Newton matrix is not positive definite (a non-finite \
                              target or answer)"
                            .into(),
                    });
                }
            }
            for (i, v) in s.q.iter_mut().enumerate() {
                *v = (*v - s.g[self.blocks.pos[i]]).clamp(self.lower[i], self.upper[i]);
            }
        }
        if let Some(i) = s.q.iter().position(|v| !v.is_finite()) {
            return Err(RetargetError::Invalid {
                path: "<convert.refine>".into(),
                field: format!("answer[{i}]"),
                msg: "not finite".into(),
            });
        }
        for (o, v) in out.iter_mut().zip(&s.q) {
            *o = *v as f32;
        }
        Ok(())
    }

    /// `J^T W J` (lower triangle) into `s.h` and `J^T W r` into `s.g` at `s.q`, in positions,
    /// each pair summed over its chain only.
    fn normal_equations(&self, target: &[f32], s: &mut Scratch) -> Result<()> {
        let n = self.dofs.len();
        let (p0, r0inv) = self.linearise(&s.q, &mut s.poses, &mut s.axes)?;
        s.h.fill(0.0);
        s.g.fill(0.0);
        for (k, chain) in self.blocks.chains.iter().enumerate() {
            let w = s.poses[self.links[k]].translation;
            let t = DVec3::new(
                target[3 * k] as f64,
                target[3 * k + 1] as f64,
                target[3 * k + 2] as f64,
            );
            let r = r0inv * (w - p0) - t;
            let wk = self.weight[k];
            for (c, &(i, _)) in chain.iter().enumerate() {
                s.cols[c] = self.column(i, k, &s.axes[i], w, p0, r0inv);
            }
            for (c, &(_, pc)) in chain.iter().enumerate() {
                let col = s.cols[c];
                s.g[pc] += wk * col.dot(r);
                for (e, &(_, pe)) in chain.iter().enumerate().take(c + 1) {
                    let v = wk * col.dot(s.cols[e]);
                    s.h[pc.max(pe) * n + pc.min(pe)] += v;
                }
            }
        }
        Ok(())
    }
}

/// Solves `H x = g` in place for the block `start..start + len` of the row-major `n x n`
/// lower triangle `h` (overwritten by its Cholesky factor) and `g` (overwritten by `x`);
/// false when the block is not positive definite.
fn cholesky_solve(h: &mut [f64], g: &mut [f64], n: usize, start: usize, len: usize) -> bool {
    let end = start + len;
    for j in start..end {
        let mut d = h[j * n + j];
        for k in start..j {
            d -= h[j * n + k] * h[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let l = d.sqrt();
        h[j * n + j] = l;
        for i in j + 1..end {
            let mut v = h[i * n + j];
            for k in start..j {
                v -= h[i * n + k] * h[j * n + k];
            }
            h[i * n + j] = v / l;
        }
    }
    for j in start..end {
        let mut v = g[j];
        for k in start..j {
            v -= h[j * n + k] * g[k];
        }
        g[j] = v / h[j * n + j];
    }
    for j in (start..end).rev() {
        let mut v = g[j];
        for k in j + 1..end {
            v -= h[k * n + j] * g[k];
        }
        g[j] = v / h[j * n + j];
    }
    true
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
