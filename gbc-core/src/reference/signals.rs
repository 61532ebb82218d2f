//! Reference signals of a kinematic robot trajectory (paper III-A.3): from the root pose and joint
//! positions per frame, everything a [`ReferenceClip`] stores — root velocities in the world and
//! root frames, projected gravity, root height, joint velocities, link poses and velocities by
//! CPU FK, foot contacts and their phase — plus ground alignment and the sagittal mirror.
//!
//! Derivatives are finite differences: central inside the clip, one-sided at the two ends.
//! Angular velocity comes from the relative rotation between neighbouring frames
//! (`rotvec(q[t+1] q[t-1]^-1) / 2dt`), which is exact for a constant angular velocity.
//!
//! Ground alignment lives here rather than in the retargeting post-processing because it needs
//! the same FK and collision geometry as the contact labels, and the simulator team builds clips
//! through this module too: a clip made here never has a foot below `z = 0`.

use std::collections::BTreeMap;

use crate::error::{CoreError, Result};
use crate::kinematics::fk::{FkTree, POSE_DIM};
use crate::math::{quat_conj, quat_mul, quat_normalize, quat_rotate, quat_to_rotvec};
use crate::robot::{ResolvedDescription, RobotModel, Shape};

use super::ReferenceClip;

/// Which points define the ground in [`GroundAlign`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroundAlign {
    /// Keep the root height as given.
    Off,
    /// Shift the clip vertically so the lowest point of any foot's collision geometry over the
    /// whole clip is at `z = 0`: the lowest foot touches the ground and no foot sinks below it.
    Feet,
    /// Like `Feet`, over the collision geometry of every link (for crawling, kneeling, rolling).
    AllLinks,
}

/// Options of [`clip_from_trajectory`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SignalOptions {
    /// A foot is in contact when its origin moves horizontally slower than this (m/s) ...
    pub contact_speed: f32,
    /// ... and its lowest collision point is below this height (m) above the ground.
    pub contact_height: f32,
    pub ground: GroundAlign,
    /// Debounce (s): contact runs and air gaps shorter than this are removed (gaps filled
    /// first), so IK jitter around the thresholds does not make spurious touch-downs. 0: off.
    pub contact_min_duration_s: f32,
    /// Stance-foot locking: the horizontal root translation is corrected, frame by frame, so
    /// that a planted foot stays where it landed. Retargeting errors (IK, the root scaled by the
    /// calibrated alpha) otherwise make planted feet slide. Off by default here; the retargeting
    /// pipeline turns it on.
    pub foot_lock: bool,
    /// Locking weight of a foot: 1 while its lowest point is below this height (m) ...
    pub foot_lock_height: f32,
    /// ... falling linearly to 0 over this band above it (m); times a second ramp of the same
    /// band over its height above the lowest foot's.
    pub foot_lock_band: f32,
    /// And times a ramp over its horizontal speed above the slowest foot's, to 0 at this much
    /// faster (m/s): a retargeted swing foot often skims the ground as low as the planted one.
    pub foot_lock_speed_band: f32,
    /// Stance-foot grounding (with `ground = "feet"` only): the root height is lowered, frame by
    /// frame, so that the lowest foot touches the ground while it is planted (weight: 1 while
    /// the lowest foot is below `ground_height`, falling to 0 over `foot_lock_band` above it). One shift for the whole clip
    /// leaves the planted feet hovering a few millimetres wherever the retargeted root bobs,
    /// which a simulator sees as no contact. Lowering never exceeds the lowest foot's height,
    /// so no foot sinks. Off by default here; the retargeting pipeline turns it on.
    pub foot_ground: bool,
    /// Height (m) up to which stance-foot grounding lowers the root fully. Higher than
    /// `foot_lock_height` (which plants single feet): when the lowest foot is this high, both
    /// feet hover, which in the motion library is the IK's leg error, not flight: G1's `squat`
    /// stood up with both soles 2-5 cm above the ground at 2 cm (measured by kinematic
    /// replay: 105 of 752 samples labelled stance without contact; 0 at 5 cm).
    pub ground_height: f32,
    /// Swing-foot clearance (m, with `foot_ground`; 0: off): a foot moving faster than
    /// `contact_speed` (so labelled swing) whose lowest point is below this height is lifted
    /// to it through its leg's joints. A retargeted swing foot skims the ground as low as the
    /// planted one, and a simulator sees a foot scuffing the ground where the labels say swing.
    pub swing_clearance: f32,
    /// Support continuity (s, with `foot_ground`; 0: off): a run of frames shorter than this
    /// in which no foot touches the ground (every lowest point above `contact_height`) while
    /// the root does not fall ballistically (its mean vertical acceleration above -g/2) is
    /// double support that retargeting lost, not flight: the robot's foot is shorter than the
    /// human's, so rolling about the human's ball lifts the robot's toe before the other foot
    /// lands (measured on the library's `walk` for H1-2: no foot on the ground in 14.5 % of
    /// the frames, 6 frames per step at 50 fps). The foot that carried the frame before the
    /// run is lowered onto the ground through its leg's joints, orientation as retargeted,
    /// until the run ends, then released over `SUPPORT_RELEASE_S`. Running's flight (a
    /// ballistic root) stays.
    pub support_gap_s: f32,
    /// Free-form provenance stored in the clip.
    pub source: String,
}

impl Default for SignalOptions {
    fn default() -> Self {
        SignalOptions {
            contact_speed: 0.05,
            contact_height: 0.05,
            ground: GroundAlign::Feet,
            contact_min_duration_s: 0.0,
            foot_lock: false,
            foot_lock_height: 0.02,
            foot_lock_band: 0.03,
            foot_lock_speed_band: 0.2,
            foot_ground: false,
            ground_height: 0.05,
            swing_clearance: 0.0,
            support_gap_s: 0.0,
            source: String::new(),
        }
    }
}

/// A kinematic robot trajectory: the input of [`clip_from_trajectory`].
#[derive(Clone, Copy, Debug)]
pub struct Trajectory<'a> {
    pub fps: f32,
    /// Root (link 0) position per frame, world frame.
    pub root_pos_w: &'a [[f32; 3]],
    /// Root orientation `[w, x, y, z]` per frame, world frame (normalized here).
    pub root_quat_w: &'a [[f32; 4]],
    /// Joint positions, `frames x dofs`, frame-major, in [`RobotModel::dofs`] order.
    pub dof_pos: &'a [f32],
}

/// What [`clip_from_trajectory_with_info`] found besides the clip.
#[derive(Clone, Debug, PartialEq)]
pub struct SignalInfo {
    /// Vertical shift added to the root by ground alignment (m).
    pub ground_shift: f32,
    /// Number of frames in contact, per foot.
    pub contact_frames: Vec<usize>,
    /// Number of touch-downs (0 -> 1 transitions), per foot.
    pub touchdowns: Vec<usize>,
    /// Mean horizontal speed of the planted feet (m/s, weighted by their locking weight)
    /// before and after stance-foot locking (equal when it is off).
    pub stance_slide: [f32; 2],
}

fn invalid(name: &str, field: &str, message: impl Into<String>) -> CoreError {
    CoreError::Invalid {
        context: format!("trajectory `{name}`: `{field}`"),
        message: message.into(),
    }
}

/// Builds a full, validated [`ReferenceClip`] (without a cycle) from a kinematic trajectory.
/// `feet` are link indices of the feet. Errors name the clip and the field at fault.
pub fn clip_from_trajectory(
    model: &RobotModel,
    feet: &[usize],
    name: &str,
    traj: &Trajectory,
    opts: &SignalOptions,
) -> Result<ReferenceClip> {
    clip_from_trajectory_with_info(model, feet, name, traj, opts).map(|(c, _)| c)
}

/// [`clip_from_trajectory`], also returning the ground shift and contact statistics.
pub fn clip_from_trajectory_with_info(
    model: &RobotModel,
    feet: &[usize],
    name: &str,
    traj: &Trajectory,
    opts: &SignalOptions,
) -> Result<(ReferenceClip, SignalInfo)> {
    let n = traj.root_pos_w.len();
    let nd = model.num_dofs();
    let nl = model.links.len();
    if !(traj.fps.is_finite() && traj.fps > 0.0) {
        return Err(invalid(
            name,
            "fps",
            format!("must be > 0, got {}", traj.fps),
        ));
    }
    if n < 2 {
        return Err(invalid(
            name,
            "root_pos_w",
            format!("need at least 2 frames, got {n}"),
        ));
    }
    if traj.root_quat_w.len() != n {
        return Err(invalid(
            name,
            "root_quat_w",
            format!("{} frames, root_pos_w has {n}", traj.root_quat_w.len()),
        ));
    }
    if traj.dof_pos.len() != n * nd {
        return Err(invalid(
            name,
            "dof_pos",
            format!(
                "{} values, expected {n} frames x {nd} dofs",
                traj.dof_pos.len()
            ),
        ));
    }
    for (field, frame) in [
        (
            "root_pos_w",
            traj.root_pos_w
                .iter()
                .position(|p| !p.iter().all(|v| v.is_finite())),
        ),
        (
            "root_quat_w",
            traj.root_quat_w
                .iter()
                .position(|q| !q.iter().all(|v| v.is_finite())),
        ),
        (
            "dof_pos",
            traj.dof_pos
                .iter()
                .position(|v| !v.is_finite())
                .map(|i| i / nd.max(1)),
        ),
    ] {
        if let Some(t) = frame {
            return Err(invalid(
                name,
                field,
                format!("non-finite value at frame {t}"),
            ));
        }
    }
    if let Some(&f) = feet.iter().find(|&&f| f >= nl) {
        return Err(invalid(
            name,
            "feet",
            format!("link index {f} >= {nl} links"),
        ));
    }
    let dt = 1.0 / traj.fps;

    // Root orientation: unit, and on one hemisphere from frame to frame so interpolation and
    // differences never take the long way round.
    let mut quat = Vec::with_capacity(n);
    for (t, q) in traj.root_quat_w.iter().enumerate() {
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm < 1e-6 {
            return Err(invalid(
                name,
                "root_quat_w",
                format!("zero quaternion at frame {t}"),
            ));
        }
        let mut q = quat_normalize(*q);
        if let Some(p) = quat.last()
            && dot4(p, &q) < 0.0
        {
            q = [-q[0], -q[1], -q[2], -q[3]];
        }
        quat.push(q);
    }
    let mut pos: Vec<[f32; 3]> = traj.root_pos_w.to_vec();

    // FK once with the root as given; a vertical shift moves every link by the same amount.
    let tree = FkTree::new(model)?;
    let mut poses = vec![0.0f32; n * nl * POSE_DIM];
    let roots: Vec<f32> = (0..n)
        .flat_map(|t| {
            let (p, q) = (pos[t], quat[t]);
            [p[0], p[1], p[2], q[0], q[1], q[2], q[3]]
        })
        .collect();
    let mut dof_pos = traj.dof_pos.to_vec();
    tree.forward_batch(Some(&roots), &dof_pos, &mut poses)?;

    // Lowest collision point per foot per frame (before the shift).
    // A foot without collision geometry is its link origin.
    let foot_points: Vec<Vec<([f32; 3], f32)>> = feet
        .iter()
        .map(|&f| {
            let p = support_points(model, f);
            if p.is_empty() {
                vec![([0.0; 3], 0.0)]
            } else {
                p
            }
        })
        .collect();
    let lowest = |link: usize, pts: &[([f32; 3], f32)], t: usize| -> f32 {
        let (p, q) = link_pose(&poses, t * nl + link);
        lowest_point(p, q, pts)
    };
    let mut foot_low = vec![0.0f32; n * feet.len()];
    for t in 0..n {
        for (k, &f) in feet.iter().enumerate() {
            foot_low[t * feet.len() + k] = lowest(f, &foot_points[k], t);
        }
    }
    let ground_shift = match opts.ground {
        GroundAlign::Off => 0.0,
        GroundAlign::Feet => {
            if feet.is_empty() {
                return Err(invalid(name, "feet", "ground alignment on feet needs feet"));
            }
            -foot_low.iter().copied().fold(f32::INFINITY, f32::min)
        }
        GroundAlign::AllLinks => {
            let all: Vec<Vec<([f32; 3], f32)>> =
                (0..nl).map(|l| support_points(model, l)).collect();
            let mut m = f32::INFINITY;
            for t in 0..n {
                for (l, pts) in all.iter().enumerate() {
                    m = m.min(lowest(l, pts, t));
                }
            }
            if !m.is_finite() {
                return Err(invalid(name, "ground", "no link has collision geometry"));
            }
            -m
        }
    };
    if ground_shift != 0.0 {
        for p in &mut pos {
            p[2] += ground_shift;
        }
        for t in 0..n {
            for l in 0..nl {
                poses[(t * nl + l) * POSE_DIM + 2] += ground_shift;
            }
        }
        for v in &mut foot_low {
            *v += ground_shift;
        }
    }

    if opts.foot_ground && opts.ground == GroundAlign::Feet {
        ground_stance_feet(&mut pos, &mut poses, &mut foot_low, feet.len(), nl, opts);
    }
    let stance_slide = lock_stance_feet(&mut pos, &mut poses, &foot_low, feet, nl, dt, opts);
    // Samples (frame * feet + foot) whose foot support continuity put on the ground.
    let mut kept: Vec<usize> = vec![];
    if opts.foot_ground && opts.ground == GroundAlign::Feet {
        let planted = Planting {
            model,
            tree: &tree,
            feet,
            foot_points: &foot_points,
            dt,
            opts,
        };
        planted.plant(&pos, &quat, &mut dof_pos, &mut poses, &mut foot_low, None)?;
        // The planting weights come from the speeds before planting; a foot that was only
        // partly planted (0.05-0.1 m/s before, slower once pinned) can end labelled stance a
        // few millimetres up (G1 `walk`: 124 of 1,028 samples labelled stance hovered 2.4 mm
        // (median), no contact in the simulator). A second pass puts every foot the labels call
        // stance on the ground.
        let stance = contact_labels(&poses, &foot_low, feet, nl, dt, traj.fps, opts);
        planted.plant(
            &pos,
            &quat,
            &mut dof_pos,
            &mut poses,
            &mut foot_low,
            Some(&stance),
        )?;
        if opts.support_gap_s > 0.0 {
            kept = planted.keep_support(&pos, &quat, &mut dof_pos, &mut poses, &mut foot_low)?;
        }
    }

    // Root signals.
    let lin_w = diff_vec3(&pos, dt);
    let ang_w = angular_velocity(&quat, dt);
    let mut root_lin_vel_b = Vec::with_capacity(n * 3);
    let mut root_ang_vel_b = Vec::with_capacity(n * 3);
    let mut gravity_b = Vec::with_capacity(n * 3);
    for t in 0..n {
        let inv = quat_conj(quat[t]);
        root_lin_vel_b.extend(quat_rotate(inv, lin_w[t]));
        root_ang_vel_b.extend(quat_rotate(inv, ang_w[t]));
        gravity_b.extend(quat_rotate(inv, [0.0, 0.0, -1.0]));
    }
    let dof_vel = diff_flat(&dof_pos, nd, dt);

    // Links.
    let mut link_pos_w = Vec::with_capacity(n * nl * 3);
    let mut link_quat_w = Vec::with_capacity(n * nl * 4);
    let mut link_pos_b = Vec::with_capacity(n * nl * 3);
    for t in 0..n {
        let inv = quat_conj(quat[t]);
        for l in 0..nl {
            let o = (t * nl + l) * POSE_DIM;
            let p = [poses[o], poses[o + 1], poses[o + 2]];
            link_pos_w.extend(p);
            link_quat_w.extend(&poses[o + 3..o + 7]);
            let r = [p[0] - pos[t][0], p[1] - pos[t][1], p[2] - pos[t][2]];
            link_pos_b.extend(quat_rotate(inv, r));
        }
    }
    let link_lin_vel_w = diff_flat(&link_pos_w, nl * 3, dt);

    let nf = feet.len();
    let mut contact = contact_labels(&poses, &foot_low, feet, nl, dt, traj.fps, opts);
    // A foot kept as the only support is in contact although its origin moves (it rolls about
    // its toe).
    for &i in &kept {
        contact[i] = 1.0;
    }
    let mut phase = vec![0.0f32; n * nf * 2];
    let mut touchdowns = Vec::with_capacity(nf);
    for k in 0..nf {
        let c: Vec<bool> = (0..n).map(|t| contact[t * nf + k] > 0.5).collect();
        let (ph, td) = contact_phase(&c);
        touchdowns.push(td);
        for (t, a) in ph.iter().enumerate() {
            phase[(t * nf + k) * 2] = a.sin();
            phase[(t * nf + k) * 2 + 1] = a.cos();
        }
    }
    let contact_frames = (0..nf)
        .map(|k| (0..n).filter(|t| contact[t * nf + k] > 0.5).count())
        .collect();

    let mut data = BTreeMap::new();
    data.insert("root_pos_w".into(), pos.iter().flatten().copied().collect());
    data.insert(
        "root_quat_w".into(),
        quat.iter().flatten().copied().collect(),
    );
    data.insert(
        "root_lin_vel_w".into(),
        lin_w.iter().flatten().copied().collect(),
    );
    data.insert(
        "root_ang_vel_w".into(),
        ang_w.iter().flatten().copied().collect(),
    );
    data.insert("root_lin_vel_b".into(), root_lin_vel_b);
    data.insert("root_ang_vel_b".into(), root_ang_vel_b);
    data.insert("projected_gravity_b".into(), gravity_b);
    data.insert("root_height".into(), pos.iter().map(|p| p[2]).collect());
    data.insert("dof_pos".into(), dof_pos);
    data.insert("dof_vel".into(), dof_vel);
    data.insert("link_pos_w".into(), link_pos_w);
    data.insert("link_quat_w".into(), link_quat_w);
    data.insert("link_pos_b".into(), link_pos_b);
    data.insert("link_lin_vel_w".into(), link_lin_vel_w);
    data.insert("feet_contact".into(), contact);
    data.insert("feet_phase".into(), phase);
    let clip = ReferenceClip {
        name: name.to_string(),
        fps: traj.fps,
        num_frames: n,
        dof_names: model.dof_names().iter().map(|s| s.to_string()).collect(),
        link_names: model.links.iter().map(|l| l.name.clone()).collect(),
        feet: feet.iter().map(|&f| model.links[f].name.clone()).collect(),
        cycle: None,
        mirror_of: None,
        source: opts.source.clone(),
        data,
    };
    clip.validate()?;
    Ok((
        clip,
        SignalInfo {
            ground_shift,
            contact_frames,
            touchdowns,
            stance_slide,
        },
    ))
}

/// Foot-contact labels `[n, feet]` (1 = stance) of link poses `[n, links, 7]` with lowest foot
/// points `foot_low` `[n, feet]`: slow and low, then debounced.
///
/// Slow: the foot link origin's horizontal speed (central differences) is below
/// `contact_speed`. A planted foot's origin also moves vertically as the retargeted sole rolls
/// heel to toe, and at 50 fps 1 mm of height change per frame is already 0.05 m/s (measured on
/// the library by kinematic replay in rapier: contact consistency 0.69 with the 3-D speed, 0.89
/// without its vertical part); a lifting foot leaves through the height test.
fn contact_labels(
    poses: &[f32],
    foot_low: &[f32],
    feet: &[usize],
    nl: usize,
    dt: f32,
    fps: f32,
    opts: &SignalOptions,
) -> Vec<f32> {
    let nf = feet.len();
    let n = foot_low.len().checked_div(nf).unwrap_or(0);
    let xy: Vec<f32> = (0..n)
        .flat_map(|t| {
            feet.iter().flat_map(move |&f| {
                let o = (t * nl + f) * POSE_DIM;
                [poses[o], poses[o + 1]]
            })
        })
        .collect();
    let v = diff_flat(&xy, nf * 2, dt);
    let mut contact = vec![0.0f32; n * nf];
    for t in 0..n {
        for k in 0..nf {
            let i = t * nf + k;
            let speed = v[2 * i].hypot(v[2 * i + 1]);
            if speed < opts.contact_speed && foot_low[i] < opts.contact_height {
                contact[i] = 1.0;
            }
        }
    }
    let min_run = (opts.contact_min_duration_s.max(0.0) * fps).round() as usize;
    if min_run > 1 {
        for k in 0..nf {
            let mut c: Vec<bool> = (0..n).map(|t| contact[t * nf + k] > 0.5).collect();
            debounce(&mut c, min_run);
            for (t, v) in c.iter().enumerate() {
                contact[t * nf + k] = f32::from(u8::from(*v));
            }
        }
    }
    contact
}

/// Stance-foot grounding (see [`SignalOptions::foot_ground`]): frame `t` is lowered by
/// `w h`, `h` the lowest foot's height (>= 0 after the alignment) and `w` its height ramp, 1
/// up to `ground_height` and 0 from `ground_height + foot_lock_band`: a planted foot
/// ends at the ground, a lifted one keeps a continuous, increasing height.
fn ground_stance_feet(
    pos: &mut [[f32; 3]],
    poses: &mut [f32],
    foot_low: &mut [f32],
    nf: usize,
    nl: usize,
    opts: &SignalOptions,
) {
    let band = opts.foot_lock_band.max(1e-6);
    for (t, p) in pos.iter_mut().enumerate() {
        let h = foot_low[t * nf..(t + 1) * nf]
            .iter()
            .copied()
            .fold(f32::INFINITY, f32::min);
        if !h.is_finite() || h <= 0.0 {
            continue;
        }
        let w = ((opts.ground_height + band - h) / band).clamp(0.0, 1.0);
        let dz = -w * h;
        p[2] += dz;
        for l in 0..nl {
            poses[(t * nl + l) * POSE_DIM + 2] += dz;
        }
        for v in &mut foot_low[t * nf..(t + 1) * nf] {
            *v += dz;
        }
    }
}

/// Position and orientation of pose slot `i` (`frame * links + link`) of `[.., 7]` poses.
fn link_pose(poses: &[f32], i: usize) -> ([f32; 3], [f32; 4]) {
    let o = i * POSE_DIM;
    (
        [poses[o], poses[o + 1], poses[o + 2]],
        [poses[o + 3], poses[o + 4], poses[o + 5], poses[o + 6]],
    )
}

/// Height of the lowest of a link's support points `pts` (from [`support_points`]) at pose
/// `(p, q)`.
pub fn lowest_point(p: [f32; 3], q: [f32; 4], pts: &[([f32; 3], f32)]) -> f32 {
    pts.iter()
        .map(|(c, r)| p[2] + quat_rotate(q, *c)[2] - r)
        .fold(f32::INFINITY, f32::min)
}

/// How long the support kept by [`SignalOptions::support_gap_s`] takes to release (s).
pub const SUPPORT_RELEASE_S: f32 = 0.1;

/// Damped least-squares iterations of leg planting.
const PLANT_ITERATIONS: usize = 2;

/// Leg planting, the second half of stance-foot grounding: the root shift grounds only the
/// lowest foot, so in double support the other planted foot still hovers (by the IK's error,
/// millimetres to centimetres), and the root's horizontal locking leaves a planted foot sliding
/// whenever the two feet disagree. Each slow foot below the ramp (weight `w`: height ramp times
/// horizontal speed, 1 up to `contact_speed`, 0 from twice that) is lowered by `w h` and pinned
/// horizontally where it stood the frame before (blended by `w`) through its leg's joints:
/// damped least squares on the 6-D task (that position, orientation unchanged) with a
/// finite-difference Jacobian, two iterations, joint limits respected.
struct Planting<'a> {
    model: &'a RobotModel,
    tree: &'a FkTree,
    feet: &'a [usize],
    foot_points: &'a [Vec<([f32; 3], f32)>],
    dt: f32,
    opts: &'a SignalOptions,
}

impl Planting<'_> {
    /// The DoFs from `foot` up to the root (the leg), in that order.
    fn leg_chains(&self) -> Vec<Vec<usize>> {
        let m = self.model;
        let dof_of_joint: std::collections::HashMap<usize, usize> =
            m.dofs.iter().enumerate().map(|(d, &j)| (j, d)).collect();
        self.feet
            .iter()
            .map(|&f| {
                let mut chain = vec![];
                let mut link = f;
                while let Some(j) = m.links[link].parent_joint {
                    if let Some(&d) = dof_of_joint.get(&j) {
                        chain.push(d);
                    }
                    link = m.joints[j].parent;
                }
                chain
            })
            .collect()
    }

    /// Moves link `f`'s origin towards `goal` with its orientation kept at `r0` through the
    /// DoFs of `chain` (damped least squares, finite-difference Jacobian, joint limits
    /// respected); `frame` is scratch for one frame's link poses.
    #[allow(clippy::too_many_arguments)]
    fn reach(
        &self,
        chain: &[usize],
        root: &[f32; 7],
        q: &mut [f32],
        f: usize,
        goal: [f32; 3],
        r0: [f32; 4],
        frame: &mut [f32],
        iterations: usize,
    ) -> Result<()> {
        let m = self.model;
        let pose = |frame: &[f32]| link_pose(frame, f);
        for _ in 0..iterations {
            self.tree.forward_batch(Some(root), q, frame)?;
            let (p, r) = pose(frame);
            let dr = quat_to_rotvec(quat_mul(r0, quat_conj(r)));
            let e = [
                goal[0] - p[0],
                goal[1] - p[1],
                goal[2] - p[2],
                dr[0],
                dr[1],
                dr[2],
            ];
            let eps = 1e-3f32;
            let mut jac = vec![[0.0f32; 6]; chain.len()];
            for (i, &d) in chain.iter().enumerate() {
                let keep = q[d];
                q[d] = keep + eps;
                self.tree.forward_batch(Some(root), q, frame)?;
                q[d] = keep;
                let (pe, re) = pose(frame);
                let de = quat_to_rotvec(quat_mul(re, quat_conj(r)));
                jac[i] = [
                    (pe[0] - p[0]) / eps,
                    (pe[1] - p[1]) / eps,
                    (pe[2] - p[2]) / eps,
                    de[0] / eps,
                    de[1] / eps,
                    de[2] / eps,
                ];
            }
            for (i, dq) in damped_least_squares(&jac, &e, 1e-4).iter().enumerate() {
                let d = chain[i];
                let lim = &m.joints[m.dofs[d]].limits;
                q[d] = (q[d] + dq).clamp(lim.lower as f32, lim.upper as f32);
            }
        }
        Ok(())
    }

    /// Writes frame `t`'s link poses for joint positions `q` into `poses` and its feet's lowest
    /// points into `foot_low`; `frame` is scratch for one frame's link poses.
    fn store_frame(
        &self,
        t: usize,
        root: &[f32; 7],
        q: &[f32],
        frame: &mut [f32],
        poses: &mut [f32],
        foot_low: &mut [f32],
    ) -> Result<()> {
        self.tree.forward_batch(Some(root), q, frame)?;
        let len = frame.len();
        poses[t * len..(t + 1) * len].copy_from_slice(frame);
        let nf = self.feet.len();
        for (j, &g) in self.feet.iter().enumerate() {
            let (p, r) = link_pose(frame, g);
            foot_low[t * nf + j] = lowest_point(p, r, &self.foot_points[j]);
        }
        Ok(())
    }

    /// Support continuity (see [`SignalOptions::support_gap_s`]).
    fn keep_support(
        &self,
        pos: &[[f32; 3]],
        quat: &[[f32; 4]],
        dof_pos: &mut [f32],
        poses: &mut [f32],
        foot_low: &mut [f32],
    ) -> Result<Vec<usize>> {
        let m = self.model;
        let (n, nd, nl, nf) = (pos.len(), m.num_dofs(), m.links.len(), self.feet.len());
        if nf == 0 || n < 3 {
            return Ok(vec![]);
        }
        let chains = self.leg_chains();
        let max_run = (self.opts.support_gap_s / self.dt).round() as usize;
        let release = ((SUPPORT_RELEASE_S / self.dt).round() as usize).max(1);
        let airborne = |foot_low: &[f32], t: usize| {
            foot_low[t * nf..(t + 1) * nf]
                .iter()
                .all(|&h| h > self.opts.contact_height)
        };
        let z_acc = |t: usize| {
            let t = t.clamp(1, n - 2);
            (pos[t + 1][2] - 2.0 * pos[t][2] + pos[t - 1][2]) / (self.dt * self.dt)
        };
        // (frame, foot, weight) of every correction, found before any is applied.
        let mut todo: Vec<(usize, usize, f32)> = vec![];
        let mut t = 1;
        while t < n {
            if !airborne(foot_low, t) || airborne(foot_low, t - 1) {
                t += 1;
                continue;
            }
            let a = t;
            let mut b = a;
            while b < n && airborne(foot_low, b) {
                b += 1;
            }
            let acc = (a..b).map(z_acc).sum::<f32>() / (b - a) as f32;
            if b - a <= max_run && acc > -0.5 * 9.81 {
                let prev = &foot_low[(a - 1) * nf..a * nf];
                let k = (0..nf)
                    .min_by(|&i, &j| prev[i].total_cmp(&prev[j]))
                    .unwrap_or(0);
                todo.extend((a..b).map(|t| (t, k, 1.0)));
                todo.extend(
                    (b..(b + release).min(n))
                        .map(|t| (t, k, 1.0 - (t + 1 - b) as f32 / (release + 1) as f32)),
                );
            }
            t = b;
        }
        let mut frame = vec![0.0f32; nl * POSE_DIM];
        let mut root = [0.0f32; 7];
        let mut kept = vec![];
        for (t, k, w) in todo {
            if w >= 1.0 {
                kept.push(t * nf + k);
            }
            let f = self.feet[k];
            let h = foot_low[t * nf + k];
            if h <= 0.0 || chains[k].is_empty() {
                continue;
            }
            root[..3].copy_from_slice(&pos[t]);
            root[3..].copy_from_slice(&quat[t]);
            let (p0, r0) = link_pose(poses, t * nl + f);
            let q = &mut dof_pos[t * nd..(t + 1) * nd];
            let goal = [p0[0], p0[1], p0[2] - w * h];
            // More iterations than planting: the lowered foot must end on the ground (a
            // simulator sees a sole 0.3 mm up, two iterations' residual, as no contact).
            self.reach(&chains[k], &root, q, f, goal, r0, &mut frame, 6)?;
            self.store_frame(t, &root, q, &mut frame, poses, foot_low)?;
        }
        Ok(kept)
    }

    fn plant(
        &self,
        pos: &[[f32; 3]],
        quat: &[[f32; 4]],
        dof_pos: &mut [f32],
        poses: &mut [f32],
        foot_low: &mut [f32],
        stance: Option<&[f32]>,
    ) -> Result<()> {
        let m = self.model;
        let (n, nd, nl, nf) = (pos.len(), m.num_dofs(), m.links.len(), self.feet.len());
        let chains = self.leg_chains();
        let band = self.opts.foot_lock_band.max(1e-6);
        let v_slow = self.opts.contact_speed.max(1e-6);
        let frame_pose = |poses: &[f32], t: usize, l: usize| link_pose(poses, t * nl + l);
        // Horizontal speeds from the poses before planting (planting moves feet vertically).
        let speed_xy = |t: usize, f: usize| {
            let (a, b) = if t + 1 < n {
                (t, t + 1)
            } else {
                (t.saturating_sub(1), t)
            };
            if a == b {
                return 0.0;
            }
            let (pa, _) = frame_pose(poses, a, f);
            let (pb, _) = frame_pose(poses, b, f);
            (pb[0] - pa[0]).hypot(pb[1] - pa[1]) / self.dt
        };
        let speeds: Vec<f32> = (0..n)
            .flat_map(|t| (0..nf).map(move |k| (t, k)))
            .map(|(t, k)| speed_xy(t, self.feet[k]))
            .collect();
        // With `stance` (the second pass), weight 1 on the stance samples and nothing else
        // moves.
        let weights: Vec<f32> = (0..n * nf)
            .map(|i| {
                if let Some(s) = stance {
                    return s[i];
                }
                let h = foot_low[i];
                let abs = ((self.opts.foot_lock_height + band - h) / band).clamp(0.0, 1.0);
                let slow = (2.0 - speeds[i] / v_slow).clamp(0.0, 1.0);
                abs * slow
            })
            .collect();
        let mut frame = vec![0.0f32; nl * POSE_DIM];
        let mut root = [0.0f32; 7];
        // Where each planted foot is pinned (xy), carried from frame to frame while planted.
        let mut pin: Vec<Option<[f32; 2]>> = vec![None; nf];
        for t in 0..n {
            root[..3].copy_from_slice(&pos[t]);
            root[3..].copy_from_slice(&quat[t]);
            for (k, &f) in self.feet.iter().enumerate() {
                let h = foot_low[t * nf + k].max(0.0);
                let w = weights[t * nf + k];
                if chains[k].is_empty() {
                    continue;
                }
                let (p0, r0) = frame_pose(poses, t, f);
                let goal = if w > 0.0 {
                    let xy = pin[k].map_or([p0[0], p0[1]], |a| {
                        [w * a[0] + (1.0 - w) * p0[0], w * a[1] + (1.0 - w) * p0[1]]
                    });
                    [xy[0], xy[1], p0[2] - w * h]
                } else {
                    pin[k] = None;
                    if stance.is_some() {
                        continue;
                    }
                    let lift = self.opts.swing_clearance - foot_low[t * nf + k];
                    if lift <= 0.0 || speeds[t * nf + k] < v_slow {
                        continue;
                    }
                    [p0[0], p0[1], p0[2] + lift]
                };
                let q = &mut dof_pos[t * nd..(t + 1) * nd];
                let moved = (goal[0] - p0[0])
                    .hypot(goal[1] - p0[1])
                    .hypot(goal[2] - p0[2]);
                if moved < 1e-5 {
                    if w > 0.0 {
                        pin[k] = Some([p0[0], p0[1]]);
                    }
                    continue;
                }
                self.reach(
                    &chains[k],
                    &root,
                    q,
                    f,
                    goal,
                    r0,
                    &mut frame,
                    PLANT_ITERATIONS,
                )?;
                self.store_frame(t, &root, q, &mut frame, poses, foot_low)?;
                if w > 0.0 {
                    let (p, _) = frame_pose(poses, t, f);
                    pin[k] = Some([p[0], p[1]]);
                }
            }
        }
        Ok(())
    }
}

/// `dq = J^T (J J^T + lambda I)^-1 e` for a task of 6 rows and `jac.len()` columns (given as
/// columns), by Gaussian elimination on the 6 x 6 system.
fn damped_least_squares(jac: &[[f32; 6]], e: &[f32; 6], lambda: f32) -> Vec<f32> {
    let mut a = [[0.0f64; 7]; 6];
    for r in 0..6 {
        for c in 0..6 {
            a[r][c] = jac
                .iter()
                .map(|col| col[r] as f64 * col[c] as f64)
                .sum::<f64>();
        }
        a[r][r] += lambda as f64;
        a[r][6] = e[r] as f64;
    }
    for i in 0..6 {
        let p = (i..6)
            .max_by(|&x, &y| a[x][i].abs().total_cmp(&a[y][i].abs()))
            .unwrap_or(i);
        a.swap(i, p);
        if a[i][i].abs() < 1e-12 {
            return vec![0.0; jac.len()];
        }
        let pivot = a[i];
        for (r, row) in a.iter_mut().enumerate() {
            if r != i {
                let f = row[i] / pivot[i];
                for (x, p) in row[i..].iter_mut().zip(&pivot[i..]) {
                    *x -= f * p;
                }
            }
        }
    }
    let y: Vec<f64> = (0..6).map(|i| a[i][6] / a[i][i]).collect();
    jac.iter()
        .map(|col| (0..6).map(|r| col[r] as f64 * y[r]).sum::<f64>() as f32)
        .collect()
}

/// Stance-foot locking (see [`SignalOptions::foot_lock`]). Between frames `t` and `t + 1` each
/// foot has a weight `w = min(w_t, w_t+1)` from the height of its lowest point, absolute and
/// above the lowest foot's (both ramps over `foot_lock_band`), times a ramp over its speed above
/// the slowest foot's (`foot_lock_speed_band`); the root's
/// horizontal step is reduced by the weighted mean horizontal step of the feet, scaled by
/// `min(1, sum w)`, so one fully planted foot ends with no horizontal motion and a foot in the
/// air changes nothing. A translation moves every link alike, so this is exact in one pass.
/// Returns the weighted mean slide speed before and after.
fn lock_stance_feet(
    pos: &mut [[f32; 3]],
    poses: &mut [f32],
    foot_low: &[f32],
    feet: &[usize],
    nl: usize,
    dt: f32,
    opts: &SignalOptions,
) -> [f32; 2] {
    let (n, nf) = (pos.len(), feet.len());
    let band = opts.foot_lock_band.max(1e-6);
    // Low, and not higher than the lowest foot: a swing foot skimming the ground (or a foot
    // lifting off) moves fast, and must not be averaged with the planted one.
    let weight = |t: usize, k: usize| {
        let h = foot_low[t * nf + k];
        let lowest = (0..nf)
            .map(|j| foot_low[t * nf + j])
            .fold(f32::INFINITY, f32::min);
        let abs = ((opts.foot_lock_height + band - h) / band).clamp(0.0, 1.0);
        let rel = (1.0 - (h - lowest) / band).clamp(0.0, 1.0);
        abs * rel
    };
    let foot_xy = |poses: &[f32], t: usize, f: usize| {
        let o = (t * nl + f) * POSE_DIM;
        [poses[o], poses[o + 1]]
    };
    let speed = |poses: &[f32], t: usize, f: usize| {
        let (a, b) = (foot_xy(poses, t, f), foot_xy(poses, t + 1, f));
        (b[0] - a[0]).hypot(b[1] - a[1]) / dt
    };
    // Step weights from the uncorrected motion (a translation changes every foot's speed alike
    // only when it is zero, so they are fixed before the correction).
    let speed_band = opts.foot_lock_speed_band.max(1e-6);
    let step_w: Vec<f32> = (0..n.saturating_sub(1))
        .flat_map(|t| {
            let v: Vec<f32> = feet.iter().map(|&f| speed(poses, t, f)).collect();
            let slowest = v.iter().copied().fold(f32::INFINITY, f32::min);
            (0..nf)
                .map(|k| {
                    let fast = (1.0 - (v[k] - slowest) / speed_band).clamp(0.0, 1.0);
                    weight(t, k).min(weight(t + 1, k)) * fast
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let slide = |poses: &[f32]| {
        let (mut s, mut w_sum) = (0.0f64, 0.0f64);
        for t in 0..n.saturating_sub(1) {
            for (k, &f) in feet.iter().enumerate() {
                let w = step_w[t * nf + k] as f64;
                s += w * speed(poses, t, f) as f64;
                w_sum += w;
            }
        }
        if w_sum > 0.0 { (s / w_sum) as f32 } else { 0.0 }
    };
    let before = slide(poses);
    if !opts.foot_lock || nf == 0 {
        return [before, before];
    }
    // Offsets are accumulated from the uncorrected steps, then applied to all frames.
    let mut offset = vec![[0.0f32; 2]; n];
    for t in 0..n - 1 {
        let (mut step, mut w_sum) = ([0.0f32; 2], 0.0f32);
        for (k, &f) in feet.iter().enumerate() {
            let w = step_w[t * nf + k];
            let (a, b) = (foot_xy(poses, t, f), foot_xy(poses, t + 1, f));
            step[0] += w * (b[0] - a[0]);
            step[1] += w * (b[1] - a[1]);
            w_sum += w;
        }
        offset[t + 1] = offset[t];
        if w_sum > 0.0 {
            let s = w_sum.min(1.0) / w_sum;
            offset[t + 1][0] -= s * step[0];
            offset[t + 1][1] -= s * step[1];
        }
    }
    for t in 0..n {
        pos[t][0] += offset[t][0];
        pos[t][1] += offset[t][1];
        for l in 0..nl {
            let o = (t * nl + l) * POSE_DIM;
            poses[o] += offset[t][0];
            poses[o + 1] += offset[t][1];
        }
    }
    [before, slide(poses)]
}

/// Root positions, root quaternions and flat joint positions of a clip.
pub type OwnedTrajectory = (Vec<[f32; 3]>, Vec<[f32; 4]>, Vec<f32>);

/// The root trajectory and joint positions of a clip, to rebuild it (e.g. after editing).
pub fn trajectory_of(clip: &ReferenceClip) -> Result<OwnedTrajectory> {
    let pos = clip
        .get("root_pos_w")?
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let quat = clip
        .get("root_quat_w")?
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    Ok((pos, quat, clip.get("dof_pos")?.to_vec()))
}

#[inline]
fn dot4(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// Central differences inside, one-sided at the ends, of `n x width` frame-major data.
pub fn diff_flat(x: &[f32], width: usize, dt: f32) -> Vec<f32> {
    let n = x.len().checked_div(width).unwrap_or(0);
    let mut out = vec![0.0f32; x.len()];
    if n < 2 {
        return out;
    }
    for t in 0..n {
        let (a, b, h) = if t == 0 {
            (0, 1, dt)
        } else if t == n - 1 {
            (n - 2, n - 1, dt)
        } else {
            (t - 1, t + 1, 2.0 * dt)
        };
        for i in 0..width {
            out[t * width + i] = (x[b * width + i] - x[a * width + i]) / h;
        }
    }
    out
}

fn diff_vec3(x: &[[f32; 3]], dt: f32) -> Vec<[f32; 3]> {
    let flat: Vec<f32> = x.iter().flatten().copied().collect();
    diff_flat(&flat, 3, dt)
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect()
}

/// World-frame angular velocity of a unit-quaternion sequence (central differences of the
/// relative rotation, one-sided at the ends).
pub fn angular_velocity(q: &[[f32; 4]], dt: f32) -> Vec<[f32; 3]> {
    let n = q.len();
    if n < 2 {
        return vec![[0.0; 3]; n];
    }
    (0..n)
        .map(|t| {
            let (a, b, h) = if t == 0 {
                (0, 1, dt)
            } else if t == n - 1 {
                (n - 2, n - 1, dt)
            } else {
                (t - 1, t + 1, 2.0 * dt)
            };
            // q_b = d q_a with d in the world frame.
            let r = quat_to_rotvec(quat_mul(q[b], quat_conj(q[a])));
            [r[0] / h, r[1] / h, r[2] / h]
        })
        .collect()
}

/// Removes interior air gaps shorter than `min_run` frames (filling them), then contact runs
/// shorter than `min_run`. Gaps touching the clip ends are kept: what happens outside the clip
/// is unknown.
pub fn debounce(c: &mut [bool], min_run: usize) {
    let runs = |c: &[bool], value: bool| -> Vec<(usize, usize)> {
        let mut out = vec![];
        let mut t = 0;
        while t < c.len() {
            if c[t] == value {
                let s = t;
                while t < c.len() && c[t] == value {
                    t += 1;
                }
                out.push((s, t));
            } else {
                t += 1;
            }
        }
        out
    };
    for (s, e) in runs(c, false) {
        if s > 0 && e < c.len() && e - s < min_run {
            c[s..e].fill(true);
        }
    }
    for (s, e) in runs(c, true) {
        if e - s < min_run {
            c[s..e].fill(false);
        }
    }
}

/// Contact phase angle per frame (rad) and the number of touch-downs. Phase 0 at a
/// touch-down (0 -> 1), rising linearly to 2 pi at the next one; before the first and after the
/// last touch-down the neighbouring period is extended. With fewer than two touch-downs there is
/// no period: the phase is 0 in contact and pi in the air.
pub fn contact_phase(contact: &[bool]) -> (Vec<f32>, usize) {
    use std::f32::consts::{PI, TAU};
    let td: Vec<usize> = (1..contact.len())
        .filter(|&t| contact[t] && !contact[t - 1])
        .collect();
    if td.len() < 2 {
        let ph = contact.iter().map(|&c| if c { 0.0 } else { PI }).collect();
        return (ph, td.len());
    }
    let ph = (0..contact.len())
        .map(|t| {
            // The touch-down interval [a, b) holding t (or the nearest one at the ends).
            let k = td.partition_point(|&d| d <= t);
            let (a, b) = if k == 0 {
                (td[0], td[1])
            } else if k >= td.len() {
                (td[td.len() - 2], td[td.len() - 1])
            } else {
                (td[k - 1], td[k])
            };
            let frac = (t as f32 - a as f32) / (b - a) as f32;
            (TAU * frac).rem_euclid(TAU)
        })
        .collect();
    (ph, td.len())
}

/// Points (link frame) and radii whose `z - r` bound the link's collision geometry from below.
/// Empty for a link without collision geometry.
pub fn support_points(model: &RobotModel, link: usize) -> Vec<([f32; 3], f32)> {
    let mut out = Vec::new();
    for c in &model.links[link].collisions {
        let put = |out: &mut Vec<([f32; 3], f32)>, p: glam::DVec3, r: f64| {
            let w = c.origin.transform_point(p);
            out.push(([w.x as f32, w.y as f32, w.z as f32], r as f32));
        };
        match &c.shape {
            Shape::Box { half_extents: h } => {
                for i in 0..8 {
                    let s = |b: usize| if i & b != 0 { 1.0 } else { -1.0 };
                    put(
                        &mut out,
                        glam::DVec3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z),
                        0.0,
                    );
                }
            }
            Shape::Sphere { radius } => put(&mut out, glam::DVec3::ZERO, *radius),
            Shape::Capsule { radius, length } => {
                for z in [-0.5 * length, 0.5 * length] {
                    put(&mut out, glam::DVec3::new(0.0, 0.0, z), *radius);
                }
            }
            Shape::Cylinder { radius, length } => {
                // 32 rim points per cap: within 0.5% of the radius of the true lowest point.
                for z in [-0.5 * length, 0.5 * length] {
                    for k in 0..32 {
                        let a = k as f64 * std::f64::consts::TAU / 32.0;
                        put(
                            &mut out,
                            glam::DVec3::new(radius * a.cos(), radius * a.sin(), z),
                            0.0,
                        );
                    }
                }
            }
            Shape::ConvexHull { points } => {
                for p in points {
                    put(&mut out, *p, 0.0);
                }
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Mirroring

/// The robot's sagittal symmetry: DoF and link partners and the DoF sign flips.
#[derive(Clone, Debug, PartialEq)]
pub struct Symmetry {
    /// Mirror partner of each DoF (itself for centre joints).
    pub dof_mirror: Vec<usize>,
    /// `q_mirrored[dof_mirror[i]] = dof_sign[i] * q[i]`.
    pub dof_sign: Vec<f32>,
    /// Mirror partner of each link.
    pub link_mirror: Vec<usize>,
}

impl Symmetry {
    /// Checks the maps are involutions (partners of partners are themselves, partners share
    /// their sign), so mirroring twice gives the original back.
    pub fn new(
        dof_mirror: Vec<usize>,
        dof_sign: Vec<f32>,
        link_mirror: Vec<usize>,
    ) -> Result<Self> {
        let bad = |field: &str, message: String| CoreError::Invalid {
            context: format!("symmetry map: `{field}`"),
            message,
        };
        if dof_sign.len() != dof_mirror.len() {
            return Err(bad(
                "dof_sign",
                format!(
                    "{} entries, dof_mirror has {}",
                    dof_sign.len(),
                    dof_mirror.len()
                ),
            ));
        }
        for (i, &m) in dof_mirror.iter().enumerate() {
            if dof_mirror.get(m) != Some(&i) {
                return Err(bad(
                    "dof_mirror",
                    format!("dof {i} -> {m} is not an involution"),
                ));
            }
            if dof_sign[i].abs() != 1.0 || dof_sign[i] != dof_sign[m] {
                return Err(bad(
                    "dof_sign",
                    format!("dof {i} and its partner {m} need the same sign of +-1"),
                ));
            }
        }
        for (i, &m) in link_mirror.iter().enumerate() {
            if link_mirror.get(m) != Some(&i) {
                return Err(bad(
                    "link_mirror",
                    format!("link {i} -> {m} is not an involution"),
                ));
            }
        }
        Ok(Symmetry {
            dof_mirror,
            dof_sign,
            link_mirror,
        })
    }

    /// The symmetry of a resolved `robot.toml`.
    pub fn from_resolved(r: &ResolvedDescription) -> Result<Self> {
        Symmetry::new(
            r.dof_mirror.clone(),
            r.dof_sign.clone(),
            r.link_mirror.clone(),
        )
    }
}

/// Suffix of the name of a mirrored clip.
pub const MIRROR_SUFFIX: &str = "_mirror";

/// The clip mirrored across the sagittal (x-z) plane of the world: left and right DoFs, links
/// and feet swap (with the sign flips), positions and polar vectors get `y -> -y`, angular
/// velocities (axial vectors) `(x, z) -> -(x, z)`, quaternions `[w, -x, y, -z]`.
///
/// An involution: `mirror_clip(mirror_clip(c)) == c`, names included (the mirror of `a` is
/// `a_mirror` with `mirror_of = a`, and the mirror of that is `a` again).
pub fn mirror_clip(clip: &ReferenceClip, sym: &Symmetry) -> Result<ReferenceClip> {
    let bad = |field: &str, message: String| CoreError::Invalid {
        context: format!("mirroring clip `{}`: `{field}`", clip.name),
        message,
    };
    let (nd, nl, nf, n) = (
        clip.num_dofs(),
        clip.num_links(),
        clip.feet.len(),
        clip.num_frames,
    );
    if sym.dof_mirror.len() != nd {
        return Err(bad(
            "dof_mirror",
            format!("{} entries for {nd} dofs", sym.dof_mirror.len()),
        ));
    }
    if sym.link_mirror.len() != nl {
        return Err(bad(
            "link_mirror",
            format!("{} entries for {nl} links", sym.link_mirror.len()),
        ));
    }
    let mut foot_mirror = Vec::with_capacity(nf);
    for f in &clip.feet {
        let l = clip
            .link_names
            .iter()
            .position(|x| x == f)
            .ok_or_else(|| bad("feet", format!("foot `{f}` is not a link")))?;
        let partner = &clip.link_names[sym.link_mirror[l]];
        let k = clip.feet.iter().position(|x| x == partner).ok_or_else(|| {
            bad(
                "feet",
                format!("mirror `{partner}` of foot `{f}` is no foot"),
            )
        })?;
        foot_mirror.push(k);
    }
    let polar = |v: &[f32]| vec![v[0], -v[1], v[2]];
    let axial = |v: &[f32]| vec![-v[0], v[1], -v[2]];
    let rot = |v: &[f32]| vec![v[0], -v[1], v[2], -v[3]];
    // Applies `f` per item of `k` floats, item `i` going to slot `perm[i]`.
    let permuted = |a: &[f32], k: usize, perm: &[usize], f: &dyn Fn(&[f32]) -> Vec<f32>| {
        let m = perm.len();
        let mut out = vec![0.0f32; a.len()];
        for t in 0..n {
            for (i, &p) in perm.iter().enumerate() {
                let src = &a[(t * m + i) * k..(t * m + i + 1) * k];
                out[(t * m + p) * k..(t * m + p + 1) * k].copy_from_slice(&f(src));
            }
        }
        out
    };
    let id = |v: &[f32]| v.to_vec();
    let mut data = BTreeMap::new();
    for (key, a) in &clip.data {
        let a = a.as_slice();
        let m = match key.as_str() {
            "root_pos_w" | "root_lin_vel_w" | "root_lin_vel_b" | "projected_gravity_b" => {
                permuted(a, 3, &[0], &polar)
            }
            "root_ang_vel_w" | "root_ang_vel_b" => permuted(a, 3, &[0], &axial),
            "root_quat_w" => permuted(a, 4, &[0], &rot),
            "root_height" => a.to_vec(),
            "dof_pos" | "dof_vel" => {
                let mut out = vec![0.0f32; a.len()];
                for t in 0..n {
                    for i in 0..nd {
                        out[t * nd + sym.dof_mirror[i]] = sym.dof_sign[i] * a[t * nd + i];
                    }
                }
                out
            }
            "link_pos_w" | "link_pos_b" | "link_lin_vel_w" => {
                permuted(a, 3, &sym.link_mirror, &polar)
            }
            "link_quat_w" => permuted(a, 4, &sym.link_mirror, &rot),
            "feet_contact" => permuted(a, 1, &foot_mirror, &id),
            "feet_phase" => permuted(a, 2, &foot_mirror, &id),
            other => return Err(bad(other, "unknown key: cannot mirror".into())),
        };
        data.insert(key.clone(), m);
    }
    let (name, mirror_of) = match &clip.mirror_of {
        Some(orig) if clip.name == format!("{orig}{MIRROR_SUFFIX}") => (orig.clone(), None),
        _ => (
            format!("{}{MIRROR_SUFFIX}", clip.name),
            Some(clip.name.clone()),
        ),
    };
    let out = ReferenceClip {
        name,
        mirror_of,
        data,
        ..clip.clone()
    };
    out.validate()?;
    Ok(out)
}
