//! RefDataBuffer: every clip of a reference dataset in contiguous memory, a clip and start time
//! per env, and O(1) interpolated lookup of the reference at the env's current time.
//!
//! Storage: one array per [`RefKey`], `[total_frames, width]`, the clips back to back, already
//! permuted into the robot's DoF / link / foot order, so a lookup is two row reads and a lerp
//! (slerp for quaternions, nearest frame for the binary foot contact).
//!
//! Time: env `e` is at clip time `start + steps * dt`. `recurrent` wraps times past the clip's
//! cycle end `j` back into `[i, j)` (the whole clip `[0, duration)` when it has no cycle);
//! `singular` marks the env unavailable past the last frame and holds the last frame.
//!
//! Root pose: the clip's world pose cannot be used as is (it jumps at every wrap and was recorded
//! in another frame than the env's). It is re-integrated per env from the stored body-frame
//! velocities (`root_lin_vel_b`, `root_ang_vel_b`) starting from the pose the env was reset to,
//! with the height taken from `root_height`: trapezoidal steps, O(1) per control step with the
//! previous step's velocities cached. In `yaw_aligned` mode only the heading is integrated and
//! roll/pitch come from the clip's orientation. The world-frame keys of the frames are then
//! expressed in the env's world frame through that pose.

use std::sync::Arc;

use gbc_core::math::{quat_conj, quat_mul, quat_normalize, quat_rotate};
use gbc_core::physics::RobotStateBatch;
use gbc_core::reference::{MANIFEST_FILE, ReferenceDataset};
use gbc_core::{CoreError, Result};

use super::{
    RefKey, RefKeySet, ReferenceFrames, heading, heading_rate, quat_from_yaw, quat_slerp, tilt,
};
use crate::components::RobotInfo;
use crate::config::{ReferenceMode, RootIntegration};

/// One clip's place in the buffer.
#[derive(Clone, Debug)]
pub struct ClipInfo {
    pub name: String,
    /// First frame in the buffer's arrays.
    pub offset: usize,
    pub num_frames: usize,
    pub fps: f32,
    pub cycle: Option<[usize; 2]>,
}

impl ClipInfo {
    pub fn duration_s(&self) -> f32 {
        (self.num_frames - 1) as f32 / self.fps
    }
}

/// Where a time falls in a clip: global frames `a`, `b` and the weight `alpha` of `b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Locate {
    pub a: usize,
    pub b: usize,
    pub alpha: f32,
    /// False past the end in `singular` mode.
    pub in_range: bool,
}

/// How the buffer maps time and integrates the root, and which clips it keeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BufferOptions {
    pub mode: ReferenceMode,
    pub integration: RootIntegration,
    /// Keep the mirrored copies (`mirror_of` set) the retargeting pipeline wrote.
    pub include_mirrored: bool,
    /// Keys the frames are filled with (the root keys always are).
    pub keys: RefKeySet,
}

#[derive(Clone, Debug)]
pub struct RefDataBuffer {
    dataset: Arc<ReferenceDataset>,
    clips: Vec<ClipInfo>,
    data: Vec<Vec<f32>>,
    widths: Vec<usize>,
    num_links: usize,
    mode: ReferenceMode,
    integration: RootIntegration,
    keys: RefKeySet,
    dt: f32,
    clip: Vec<u32>,
    start_s: Vec<f32>,
    steps: Vec<u32>,
    has_ref: Vec<bool>,
    // Root integration cache, per env.
    pos: Vec<f32>,
    quat: Vec<f32>,
    yaw: Vec<f32>,
    prev_vel_w: Vec<f32>,
    prev_ang_b: Vec<f32>,
    prev_yaw_rate: Vec<f32>,
}

fn map_names(
    want: &[String],
    have: &[String],
    what: &str,
    dataset: &ReferenceDataset,
) -> Result<Vec<usize>> {
    want.iter()
        .map(|n| {
            have.iter().position(|h| h == n).ok_or_else(|| {
                let hint = gbc_core::config::closest(n, have.iter().map(String::as_str))
                    .map(|c| format!(" (did you mean `{c}`?)"))
                    .unwrap_or_default();
                CoreError::Config {
                    path: dataset.dir.join(MANIFEST_FILE),
                    field: format!("{what}_names"),
                    message: format!("the robot's {what} `{n}` is not in the dataset{hint}"),
                }
            })
        })
        .collect()
}

/// Exact resume: the per-env cursors and root integration cache (the clips are the dataset's);
/// a clip index this dataset does not have is refused.
impl gbc_core::snapshot::Stateful for RefDataBuffer {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("clip", &self.clip);
        w.put("start_s", &self.start_s);
        w.put("steps", &self.steps);
        w.put("has_ref", &self.has_ref);
        w.put("pos", &self.pos);
        w.put("quat", &self.quat);
        w.put("yaw", &self.yaw);
        w.put("prev_vel_w", &self.prev_vel_w);
        w.put("prev_ang_b", &self.prev_ang_b);
        w.put("prev_yaw_rate", &self.prev_yaw_rate);
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        let mut clip = self.clip.clone();
        r.get("clip", &mut clip)?;
        if let Some(c) = clip.iter().find(|&&c| c as usize >= self.clips.len()) {
            return Err(r.error(
                "clip",
                format!("clip {c}, the dataset has {} clips", self.clips.len()),
            ));
        }
        self.clip = clip;
        r.get("start_s", &mut self.start_s)?;
        r.get("steps", &mut self.steps)?;
        r.get("has_ref", &mut self.has_ref)?;
        r.get("pos", &mut self.pos)?;
        r.get("quat", &mut self.quat)?;
        r.get("yaw", &mut self.yaw)?;
        r.get("prev_vel_w", &mut self.prev_vel_w)?;
        r.get("prev_ang_b", &mut self.prev_ang_b)?;
        r.get("prev_yaw_rate", &mut self.prev_yaw_rate)
    }
}

impl RefDataBuffer {
    /// Copies every clip of `dataset` into the buffer in `robot` order. Every DoF, link and foot
    /// of the robot must be in the dataset (by name); extra dataset entries are ignored.
    pub fn new(
        dataset: Arc<ReferenceDataset>,
        robot: &RobotInfo,
        num_envs: usize,
        dt: f32,
        opts: BufferOptions,
    ) -> Result<Self> {
        let BufferOptions {
            mode, integration, ..
        } = opts;
        let keep = |c: &&gbc_core::reference::ReferenceClip| {
            opts.include_mirrored || c.mirror_of.is_none()
        };
        if !dataset.clips.iter().any(|c| keep(&c)) {
            return Err(CoreError::Config {
                path: dataset.dir.join(MANIFEST_FILE),
                field: "clips".into(),
                message: if dataset.clips.is_empty() {
                    "the dataset has no clips".into()
                } else {
                    "every clip is a mirrored copy and include_mirrored = false".into()
                },
            });
        }
        let (d, l, f) = (robot.num_dofs(), robot.link_names.len(), robot.feet.len());
        let feet_names: Vec<String> = robot
            .feet
            .iter()
            .map(|&k| robot.link_names.get(k).cloned().unwrap_or_default())
            .collect();
        let widths: Vec<usize> = RefKey::ALL.iter().map(|k| k.width(d, l, f)).collect();
        let total: usize = dataset
            .clips
            .iter()
            .filter(keep)
            .map(|c| c.num_frames)
            .sum();
        let mut data: Vec<Vec<f32>> = widths
            .iter()
            .map(|w| Vec::with_capacity(total * w))
            .collect();
        let mut clips = Vec::with_capacity(dataset.clips.len());
        let mut offset = 0;
        for clip in dataset.clips.iter().filter(keep) {
            clip.validate()?;
            let dofs = map_names(&robot.dof_names, &clip.dof_names, "dof", &dataset)?;
            let links = map_names(&robot.link_names, &clip.link_names, "link", &dataset)?;
            let feet = map_names(&feet_names, &clip.feet, "foot", &dataset)?;
            for key in RefKey::ALL {
                let src = clip.get(key.name())?;
                let sw = src.len() / clip.num_frames;
                let dst = &mut data[key.index()];
                for t in 0..clip.num_frames {
                    let row = &src[t * sw..(t + 1) * sw];
                    match key.layout() {
                        super::RefLayout::Fixed(_) => dst.extend_from_slice(row),
                        super::RefLayout::Dofs => dst.extend(dofs.iter().map(|&j| row[j])),
                        super::RefLayout::Links(k) => {
                            for &m in &links {
                                dst.extend_from_slice(&row[m * k..(m + 1) * k]);
                            }
                        }
                        super::RefLayout::Feet(k) => {
                            for &m in &feet {
                                dst.extend_from_slice(&row[m * k..(m + 1) * k]);
                            }
                        }
                    }
                }
            }
            clips.push(ClipInfo {
                name: clip.name.clone(),
                offset,
                num_frames: clip.num_frames,
                fps: clip.fps,
                cycle: clip.cycle,
            });
            offset += clip.num_frames;
        }
        let n = num_envs;
        let mut quat = vec![0.0; 4 * n];
        quat.iter_mut().step_by(4).for_each(|w| *w = 1.0);
        Ok(RefDataBuffer {
            dataset,
            clips,
            data,
            widths,
            num_links: l,
            mode,
            integration,
            keys: opts.keys.union(RefKeySet::root()),
            dt,
            clip: vec![0; n],
            start_s: vec![0.0; n],
            steps: vec![0; n],
            has_ref: vec![false; n],
            pos: vec![0.0; 3 * n],
            quat,
            yaw: vec![0.0; n],
            prev_vel_w: vec![0.0; 3 * n],
            prev_ang_b: vec![0.0; 3 * n],
            prev_yaw_rate: vec![0.0; n],
        })
    }

    pub fn dataset(&self) -> &Arc<ReferenceDataset> {
        &self.dataset
    }

    pub fn clips(&self) -> &[ClipInfo] {
        &self.clips
    }

    pub fn mode(&self) -> ReferenceMode {
        self.mode
    }

    pub fn num_envs(&self) -> usize {
        self.clip.len()
    }

    /// Gives env `e` clip `clip` from `start_s` (its episode time restarts at 0). Without a
    /// reference (`has_ref` false) the env is never available.
    pub fn assign(&mut self, e: usize, clip: usize, start_s: f32, has_ref: bool) {
        self.clip[e] = clip.min(self.clips.len() - 1) as u32;
        self.start_s[e] = start_s;
        self.steps[e] = 0;
        self.has_ref[e] = has_ref;
    }

    pub fn clip_of(&self, e: usize) -> usize {
        self.clip[e] as usize
    }

    pub fn start_of(&self, e: usize) -> f32 {
        self.start_s[e]
    }

    pub fn has_reference(&self, e: usize) -> bool {
        self.has_ref[e]
    }

    /// Clip time of env `e` before wrapping: `start + steps * dt`.
    pub fn time_of(&self, e: usize) -> f32 {
        self.start_s[e] + self.steps[e] as f32 * self.dt
    }

    /// Env `e` has a reference at its current time.
    pub fn available(&self, e: usize) -> bool {
        self.has_ref[e] && self.locate(self.clip_of(e), self.time_of(e)).in_range
    }

    /// Where clip time `t` (s, may be past the end) falls in `clip`.
    pub fn locate(&self, clip: usize, t: f32) -> Locate {
        let c = &self.clips[clip];
        let fps = c.fps as f64;
        let dur = (c.num_frames - 1) as f64 / fps;
        let t = (t as f64).max(0.0);
        let (t, in_range) = match self.mode {
            ReferenceMode::Singular => (t.min(dur), t <= dur + 1e-6),
            ReferenceMode::Recurrent => {
                let (ti, tj) = c
                    .cycle
                    .map_or((0.0, dur), |[i, j]| (i as f64 / fps, j as f64 / fps));
                let t = if t < tj {
                    t
                } else {
                    ti + (t - ti).rem_euclid(tj - ti)
                };
                (t, true)
            }
        };
        let x = t * fps;
        let a = (x.floor() as usize).min(c.num_frames - 1);
        let b = (a + 1).min(c.num_frames - 1);
        let alpha = if b == a { 0.0 } else { (x - a as f64) as f32 };
        Locate {
            a: c.offset + a,
            b: c.offset + b,
            alpha: alpha.clamp(0.0, 1.0),
            in_range,
        }
    }

    /// The interpolated raw (clip frame) value of `key` at `loc` into `out` (`width` values).
    pub fn sample(&self, key: RefKey, loc: Locate, out: &mut [f32]) {
        let w = self.widths[key.index()];
        let d = &self.data[key.index()];
        let (ra, rb) = (
            &d[loc.a * w..(loc.a + 1) * w],
            &d[loc.b * w..(loc.b + 1) * w],
        );
        let t = loc.alpha;
        match key {
            RefKey::RootQuatW | RefKey::LinkQuatW => {
                for ((o, a), b) in out
                    .chunks_exact_mut(4)
                    .zip(ra.chunks_exact(4))
                    .zip(rb.chunks_exact(4))
                {
                    let q = quat_slerp([a[0], a[1], a[2], a[3]], [b[0], b[1], b[2], b[3]], t);
                    o.copy_from_slice(&q);
                }
            }
            RefKey::FeetContact => out.copy_from_slice(if t < 0.5 { ra } else { rb }),
            _ => {
                for ((o, a), b) in out.iter_mut().zip(ra).zip(rb) {
                    *o = a + t * (b - a);
                }
                // Unit vectors stay unit.
                let unit = match key {
                    RefKey::ProjectedGravityB => 3,
                    RefKey::FeetPhase => 2,
                    _ => 0,
                };
                if unit > 0 {
                    for v in out.chunks_exact_mut(unit) {
                        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                        if n > 1e-6 {
                            v.iter_mut().for_each(|x| *x /= n);
                        }
                    }
                }
            }
        }
    }

    fn raw3(&self, key: RefKey, loc: Locate) -> [f32; 3] {
        let mut v = [0.0; 3];
        self.sample(key, loc, &mut v);
        v
    }

    fn raw_root_quat(&self, loc: Locate) -> [f32; 4] {
        let mut q = [0.0; 4];
        self.sample(RefKey::RootQuatW, loc, &mut q);
        q
    }

    /// The reference state of env `e` at its current time, for a physics reset: root at the
    /// env origin in xy, at the clip's root height, with the clip's orientation, its body-frame
    /// velocities rotated into the world, and the clip's joint positions and velocities.
    /// Appends one row to `s`.
    pub fn reset_state(&self, e: usize, s: &mut RobotStateBatch) {
        let loc = self.locate(self.clip_of(e), self.time_of(e));
        let q = self.raw_root_quat(loc);
        let mut h = [0.0];
        self.sample(RefKey::RootHeight, loc, &mut h);
        s.root_pos.extend_from_slice(&[0.0, 0.0, h[0]]);
        s.root_quat.extend_from_slice(&q);
        s.root_lin_vel
            .extend_from_slice(&quat_rotate(q, self.raw3(RefKey::RootLinVelB, loc)));
        s.root_ang_vel
            .extend_from_slice(&quat_rotate(q, self.raw3(RefKey::RootAngVelB, loc)));
        let d = self.widths[RefKey::DofPos.index()];
        let k = s.joint_pos.len();
        s.joint_pos.resize(k + d, 0.0);
        self.sample(RefKey::DofPos, loc, &mut s.joint_pos[k..]);
        let k = s.joint_vel.len();
        s.joint_vel.resize(k + d, 0.0);
        self.sample(RefKey::DofVel, loc, &mut s.joint_vel[k..]);
    }

    /// Starts env `e`'s root integration at the robot's reset pose (`pos`, `quat`): xy and
    /// heading from the robot, height and (yaw-aligned) tilt from the clip. Then fills its
    /// frames at the current time. O(1).
    pub fn begin_episode(
        &mut self,
        e: usize,
        pos: [f32; 3],
        quat: [f32; 4],
        frames: &mut ReferenceFrames,
    ) -> bool {
        if !self.has_ref[e] {
            return false;
        }
        let loc = self.locate(self.clip_of(e), self.time_of(e));
        let q_ref = self.raw_root_quat(loc);
        let yaw = heading(quat);
        let q = match self.integration {
            RootIntegration::YawAligned => quat_mul(quat_from_yaw(yaw), tilt(q_ref)),
            RootIntegration::Full => quat_mul(quat_from_yaw(yaw - heading(q_ref)), q_ref),
        };
        self.yaw[e] = yaw;
        self.quat[4 * e..4 * e + 4].copy_from_slice(&quat_normalize(q));
        self.pos[3 * e] = pos[0];
        self.pos[3 * e + 1] = pos[1];
        let v_b = self.raw3(RefKey::RootLinVelB, loc);
        let w_b = self.raw3(RefKey::RootAngVelB, loc);
        self.prev_vel_w[3 * e..3 * e + 3].copy_from_slice(&quat_rotate(q, v_b));
        self.prev_ang_b[3 * e..3 * e + 3].copy_from_slice(&w_b);
        self.prev_yaw_rate[e] = heading_rate(q_ref, w_b);
        self.fill(e, loc, frames);
        loc.in_range
    }

    /// Advances every env with a reference by one control step, integrates its root and fills
    /// its frames; writes the availability into `mask` (`[N]`). O(1) per env.
    pub fn advance(&mut self, frames: &mut ReferenceFrames, mask: &mut [bool]) {
        let dt = self.dt;
        for (e, m) in mask.iter_mut().enumerate() {
            if !self.has_ref[e] {
                *m = false;
                continue;
            }
            let clip = self.clip_of(e);
            // Frozen once a singular reference has ended.
            if !self.locate(clip, self.time_of(e)).in_range {
                *m = false;
                continue;
            }
            self.steps[e] = self.steps[e].saturating_add(1);
            let loc = self.locate(clip, self.time_of(e));
            let v_b = self.raw3(RefKey::RootLinVelB, loc);
            let w_b = self.raw3(RefKey::RootAngVelB, loc);
            let q_ref = self.raw_root_quat(loc);
            let q_old = [
                self.quat[4 * e],
                self.quat[4 * e + 1],
                self.quat[4 * e + 2],
                self.quat[4 * e + 3],
            ];
            let q = match self.integration {
                RootIntegration::YawAligned => {
                    let rate = heading_rate(q_ref, w_b);
                    self.yaw[e] += 0.5 * dt * (self.prev_yaw_rate[e] + rate);
                    self.prev_yaw_rate[e] = rate;
                    quat_mul(quat_from_yaw(self.yaw[e]), tilt(q_ref))
                }
                RootIntegration::Full => {
                    let p = &self.prev_ang_b[3 * e..3 * e + 3];
                    let w = [
                        0.5 * dt * (p[0] + w_b[0]),
                        0.5 * dt * (p[1] + w_b[1]),
                        0.5 * dt * (p[2] + w_b[2]),
                    ];
                    quat_mul(q_old, gbc_core::math::quat_from_rotvec(w))
                }
            };
            let q = quat_normalize(q);
            self.quat[4 * e..4 * e + 4].copy_from_slice(&q);
            self.prev_ang_b[3 * e..3 * e + 3].copy_from_slice(&w_b);
            let v_w = quat_rotate(q, v_b);
            for (i, v) in v_w.iter().take(2).enumerate() {
                self.pos[3 * e + i] += 0.5 * dt * (self.prev_vel_w[3 * e + i] + v);
            }
            self.prev_vel_w[3 * e..3 * e + 3].copy_from_slice(&v_w);
            *m = loc.in_range;
            self.fill(e, loc, frames);
        }
    }

    /// Writes env `e`'s frames at `loc`: raw body-frame keys, world keys through the
    /// re-integrated root pose.
    fn fill(&mut self, e: usize, loc: Locate, frames: &mut ReferenceFrames) {
        let want = |k| self.keys.contains(k);
        for key in RefKey::ALL {
            let needed = want(key) || (key == RefKey::LinkPosB && want(RefKey::LinkPosW));
            if !key.is_world() && needed {
                self.sample(key, loc, frames.row_mut(key, e));
            }
        }
        let mut h = [0.0];
        self.sample(RefKey::RootHeight, loc, &mut h);
        self.pos[3 * e + 2] = h[0];
        let p = [self.pos[3 * e], self.pos[3 * e + 1], self.pos[3 * e + 2]];
        let q = [
            self.quat[4 * e],
            self.quat[4 * e + 1],
            self.quat[4 * e + 2],
            self.quat[4 * e + 3],
        ];
        // Rotation from the clip's world frame into the env's.
        let align = quat_mul(q, quat_conj(self.raw_root_quat(loc)));
        frames.row_mut(RefKey::RootPosW, e).copy_from_slice(&p);
        frames.row_mut(RefKey::RootQuatW, e).copy_from_slice(&q);
        let v = quat_rotate(q, to3(frames.row(RefKey::RootLinVelB, e)));
        frames.row_mut(RefKey::RootLinVelW, e).copy_from_slice(&v);
        let w = quat_rotate(q, to3(frames.row(RefKey::RootAngVelB, e)));
        frames.row_mut(RefKey::RootAngVelW, e).copy_from_slice(&w);
        if self.keys.contains(RefKey::LinkPosW) {
            for k in 0..self.num_links {
                let pb = to3(&frames.row_mut(RefKey::LinkPosB, e)[3 * k..3 * k + 3]);
                let r = quat_rotate(q, pb);
                frames.row_mut(RefKey::LinkPosW, e)[3 * k..3 * k + 3].copy_from_slice(&[
                    p[0] + r[0],
                    p[1] + r[1],
                    p[2] + r[2],
                ]);
            }
        }
        let (lq, lv) = (RefKey::LinkQuatW, RefKey::LinkLinVelW);
        if self.keys.contains(lq) {
            self.sample(lq, loc, frames.row_mut(lq, e));
            for row in frames.row_mut(lq, e).chunks_exact_mut(4) {
                let lqk = quat_mul(align, [row[0], row[1], row[2], row[3]]);
                row.copy_from_slice(&quat_normalize(lqk));
            }
        }
        if self.keys.contains(lv) {
            self.sample(lv, loc, frames.row_mut(lv, e));
            for row in frames.row_mut(lv, e).chunks_exact_mut(3) {
                let v = quat_rotate(align, [row[0], row[1], row[2]]);
                row.copy_from_slice(&v);
            }
        }
    }
}

#[inline]
fn to3(v: &[f32]) -> [f32; 3] {
    [v[0], v[1], v[2]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{heading, quat_from_yaw};
    use crate::testing::{reference_clip, reference_dataset, robot};
    use gbc_core::math::quat_angle_between;

    /// dof_pos = [t, 10 + t], yaw = t, feet_contact alternating per frame.
    fn ramp_clip(
        r: &RobotInfo,
        name: &str,
        cycle: Option<[usize; 2]>,
    ) -> gbc_core::reference::ReferenceClip {
        reference_clip(r, name, 10.0, 11, cycle, &|k, i, t, row| match k {
            RefKey::DofPos => {
                row[0] = t;
                row[1] = 10.0 + t;
            }
            RefKey::RootQuatW => row.copy_from_slice(&quat_from_yaw(t)),
            RefKey::FeetContact => row.fill((i % 2) as f32),
            RefKey::RootHeight => row[0] = 1.0,
            _ => {}
        })
    }

    fn opts(mode: ReferenceMode, integration: RootIntegration) -> BufferOptions {
        BufferOptions {
            mode,
            integration,
            include_mirrored: true,
            keys: RefKeySet::all(),
        }
    }

    fn buffer(mode: ReferenceMode, integration: RootIntegration) -> RefDataBuffer {
        let r = robot(2, 3);
        let ds = reference_dataset(
            &r,
            vec![ramp_clip(&r, "a", Some([2, 6])), ramp_clip(&r, "b", None)],
        );
        RefDataBuffer::new(ds, &r, 1, 0.05, opts(mode, integration)).unwrap()
    }

    fn dof_at(b: &RefDataBuffer, clip: usize, t: f32) -> ([f32; 2], bool) {
        let loc = b.locate(clip, t);
        let mut v = [0.0; 2];
        b.sample(RefKey::DofPos, loc, &mut v);
        (v, loc.in_range)
    }

    #[test]
    fn lookup_interpolates_and_wraps() {
        let b = buffer(ReferenceMode::Recurrent, RootIntegration::YawAligned);
        assert_eq!(b.clips()[1].offset, 11);
        let close = |(v, _): ([f32; 2], bool), t: f32| {
            assert!(
                (v[0] - t).abs() < 1e-5 && (v[1] - 10.0 - t).abs() < 1e-5,
                "{v:?} vs {t}"
            );
        };
        close(dof_at(&b, 0, 0.25), 0.25);
        close(dof_at(&b, 0, 0.55), 0.55); // before the cycle end 0.6
        close(dof_at(&b, 0, 0.7), 0.3); // 0.2 + (0.7 - 0.2) mod 0.4
        close(dof_at(&b, 0, 1.45), 0.25); // 0.2 + 1.25 mod 0.4 = 0.25
        close(dof_at(&b, 1, 1.3), 0.3); // no cycle: the whole 1 s clip
        // Slerp between frames: yaw 0.25 at t = 0.25.
        let mut q = [0.0; 4];
        b.sample(RefKey::RootQuatW, b.locate(1, 0.25), &mut q);
        assert!(quat_angle_between(q, quat_from_yaw(0.25)) < 1e-5);
        // Binary contact: nearest frame (frame 2 = 0 at 0.24, frame 3 = 1 at 0.26).
        let mut c = [0.0; 2];
        b.sample(RefKey::FeetContact, b.locate(1, 0.24), &mut c);
        assert_eq!(c, [0.0, 0.0]);
        b.sample(RefKey::FeetContact, b.locate(1, 0.26), &mut c);
        assert_eq!(c, [1.0, 1.0]);

        let s = buffer(ReferenceMode::Singular, RootIntegration::YawAligned);
        assert!(dof_at(&s, 0, 1.0).1);
        let (v, ok) = dof_at(&s, 0, 1.2);
        assert!(!ok && (v[0] - 1.0).abs() < 1e-6, "held at the last frame");
    }

    #[test]
    fn singular_reference_becomes_unavailable_at_the_end() {
        let mut b = buffer(ReferenceMode::Singular, RootIntegration::YawAligned);
        let mut frames = ReferenceFrames::new(1, 2, 3, 2);
        let mut mask = [false];
        b.assign(0, 1, 0.9, true);
        assert!(b.begin_episode(0, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &mut frames));
        b.advance(&mut frames, &mut mask);
        b.advance(&mut frames, &mut mask);
        assert!(mask[0]); // t = 1.0: the last frame
        assert!((frames.row(RefKey::DofPos, 0)[0] - 1.0).abs() < 1e-5);
        b.advance(&mut frames, &mut mask);
        assert!(!mask[0] && !b.available(0)); // t = 1.05
        b.advance(&mut frames, &mut mask);
        assert!(!mask[0]);
        // Without a reference the env is never available.
        b.assign(0, 0, 0.0, false);
        assert!(!b.begin_episode(0, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &mut frames));
        b.advance(&mut frames, &mut mask);
        assert!(!mask[0]);
    }

    /// Constant body velocity (1, 0, 0) m/s and yaw rate 0.5 rad/s: a circle of radius 2. The
    /// clip's own world positions are garbage (never used) and it is 2 s long, so 3 s of
    /// integration crosses a wrap.
    #[test]
    fn root_is_reintegrated_from_body_velocities_across_wraps() {
        for integration in [RootIntegration::YawAligned, RootIntegration::Full] {
            let r = robot(2, 3);
            let clip = reference_clip(&r, "circle", 50.0, 101, None, &|k, _, t, row| match k {
                RefKey::RootLinVelB => row[0] = 1.0,
                RefKey::RootAngVelB => row[2] = 0.5,
                RefKey::RootQuatW => row.copy_from_slice(&quat_from_yaw(0.5 * t)),
                RefKey::RootPosW => row.fill(100.0),
                RefKey::RootHeight => row[0] = 0.9,
                RefKey::LinkPosB => row[3] = 0.1, // link 1 at +0.1 m along the root x axis
                _ => {}
            });
            let ds = reference_dataset(&r, vec![clip]);
            let mut b =
                RefDataBuffer::new(ds, &r, 1, 0.02, opts(ReferenceMode::Recurrent, integration))
                    .unwrap();
            let mut frames = ReferenceFrames::new(1, 2, 3, 2);
            let mut mask = [false];
            let psi0 = std::f32::consts::FRAC_PI_2;
            b.assign(0, 0, 0.0, true);
            b.begin_episode(0, [1.0, 2.0, 0.5], quat_from_yaw(psi0), &mut frames);
            for _ in 0..150 {
                b.advance(&mut frames, &mut mask);
            }
            assert!(mask[0]);
            let psi = psi0 + 0.5 * 3.0;
            let want = [
                1.0 + 2.0 * (psi.sin() - psi0.sin()),
                2.0 - 2.0 * (psi.cos() - psi0.cos()),
                0.9,
            ];
            let p = frames.row(RefKey::RootPosW, 0);
            for i in 0..3 {
                assert!(
                    (p[i] - want[i]).abs() < 2e-3,
                    "{integration:?}: {p:?} vs {want:?}"
                );
            }
            let q = frames.row(RefKey::RootQuatW, 0);
            let q = [q[0], q[1], q[2], q[3]];
            let dpsi = (heading(q) - psi).rem_euclid(std::f32::consts::TAU);
            assert!(
                dpsi.min(std::f32::consts::TAU - dpsi) < 1e-3,
                "{integration:?}"
            );
            let v = frames.row(RefKey::RootLinVelW, 0);
            assert!((v[0] - psi.cos()).abs() < 1e-3 && (v[1] - psi.sin()).abs() < 1e-3);
            let l1 = &frames.row(RefKey::LinkPosW, 0)[3..6];
            assert!((l1[0] - p[0] - 0.1 * psi.cos()).abs() < 1e-3);
            assert!((l1[1] - p[1] - 0.1 * psi.sin()).abs() < 1e-3);
        }
    }

    /// A clip pitched forward by 0.2 rad turning at 0.5 rad/s (world): the integrated root keeps
    /// the pitch, turns at 0.5 rad/s and moves on a circle of radius cos(0.2) / 0.5.
    #[test]
    fn tilted_root_keeps_its_tilt_while_the_heading_integrates() {
        use gbc_core::math::{quat_from_axis_angle, quat_mul};
        let (w, th) = (0.5f32, 0.2f32);
        let pitch = quat_from_axis_angle([0.0, 1.0, 0.0], th);
        for integration in [RootIntegration::YawAligned, RootIntegration::Full] {
            let r = robot(2, 3);
            let clip = reference_clip(&r, "tilted", 50.0, 101, None, &|k, _, t, row| match k {
                RefKey::RootLinVelB => row[0] = 1.0,
                // Body frame of a world z rotation: Ry(-th) (0, 0, w).
                RefKey::RootAngVelB => row.copy_from_slice(&[-w * th.sin(), 0.0, w * th.cos()]),
                RefKey::RootQuatW => row.copy_from_slice(&quat_mul(quat_from_yaw(w * t), pitch)),
                RefKey::RootHeight => row[0] = 0.9,
                _ => {}
            });
            let ds = reference_dataset(&r, vec![clip]);
            let o = opts(ReferenceMode::Recurrent, integration);
            let mut b = RefDataBuffer::new(ds, &r, 1, 0.02, o).unwrap();
            let mut frames = ReferenceFrames::new(1, 2, 3, 2);
            let mut mask = [false];
            b.assign(0, 0, 0.0, true);
            b.begin_episode(0, [0.0, 0.0, 0.9], pitch, &mut frames);
            for _ in 0..150 {
                b.advance(&mut frames, &mut mask);
            }
            let psi = w * 3.0;
            let rho = th.cos() / w;
            let p = frames.row(RefKey::RootPosW, 0);
            assert!(
                (p[0] - rho * psi.sin()).abs() < 2e-3,
                "{integration:?} {p:?}"
            );
            assert!(
                (p[1] - rho * (1.0 - psi.cos())).abs() < 2e-3,
                "{integration:?} {p:?}"
            );
            let q = frames.row(RefKey::RootQuatW, 0);
            let want = quat_mul(quat_from_yaw(psi), pitch);
            let err = quat_angle_between([q[0], q[1], q[2], q[3]], want);
            assert!(err < 1e-3, "{integration:?}: {err}");
        }
    }

    #[test]
    fn dataset_must_cover_the_robot() {
        let r = robot(2, 3);
        let mut clip = ramp_clip(&r, "a", None);
        clip.dof_names = vec!["j0".into(), "jx".into()];
        let ds = reference_dataset(&r, vec![clip]);
        let e = RefDataBuffer::new(
            ds,
            &r,
            1,
            0.02,
            opts(ReferenceMode::Recurrent, RootIntegration::Full),
        )
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(e.contains("dof `j1` is not in the dataset"), "{e}");
    }

    #[test]
    fn mirrored_clips_can_be_left_out() {
        let r = robot(2, 3);
        let mut m = ramp_clip(&r, "a_mirror", None);
        m.mirror_of = Some("a".into());
        let ds = reference_dataset(&r, vec![ramp_clip(&r, "a", None), m]);
        let mut o = opts(ReferenceMode::Recurrent, RootIntegration::Full);
        let b = RefDataBuffer::new(ds.clone(), &r, 1, 0.02, o).unwrap();
        assert_eq!(b.clips().len(), 2);
        o.include_mirrored = false;
        let b = RefDataBuffer::new(ds, &r, 1, 0.02, o).unwrap();
        let names: Vec<&str> = b.clips().iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["a"]);
    }
}
