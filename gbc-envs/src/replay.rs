//! Kinematic replay of a reference clip in the simulator, and the foot-contact consistency
//! between the clip's `feet_contact` labels and the simulator's ground contacts (paper IV-C:
//! 94.8% in Isaac Sim).
//!
//! Each frame the world is put exactly in the clip's state (root pose and velocity, joint
//! positions and velocities, root at the clip's global position) and stepped for one physics
//! step with the PD drives holding that state; a foot is in contact in the simulator when its
//! ground contact force exceeds the backend's `contact_threshold`. A label that says stance
//! while the sole hovers, or swing while the foot is pressed into the ground, is a mismatch:
//! the figure measures how far the labels (from FK, foot speed and height) agree with contacts
//! that the physics actually produces from the clip's poses.

use gbc_core::components::Components;
use gbc_core::math::quat_rotate;
use gbc_core::physics::{
    BaseMode, DofDrive, GroundOptions, PhysicsBackend, PhysicsOptions, RobotStateBatch,
};
use gbc_core::reference::ReferenceClip;
use gbc_core::robot::description::Robot;
use gbc_core::{CoreError, Result};
use serde::{Deserialize, Serialize};

/// A link's lowest collision points (link frame) and radii.
type SupportPoints = Vec<([f32; 3], f32)>;

/// Agreement of a clip's contact labels with the simulator's contacts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactConsistency {
    pub frames: usize,
    /// Fraction of (frame, foot) samples where the label and the simulator agree.
    pub consistency: f64,
    /// Per foot, in the clip's `feet` order.
    pub per_foot: Vec<f64>,
    /// Samples labelled stance with no simulator contact (hovering or lifted soles).
    pub label_only: usize,
    /// Samples labelled swing while the simulator has the foot on the ground.
    pub sim_only: usize,
    /// Deepest point of a foot's collision geometry below the ground in the clip (m, >= 0).
    #[serde(default)]
    pub max_penetration_m: f64,
    /// Median height of the lowest foot point over the label-only samples (m): how far the
    /// soles the labels call planted hover (`None` without such samples).
    #[serde(default)]
    pub label_only_median_height_m: Option<f64>,
    /// The same over the sim-only samples (swing feet that touch).
    #[serde(default)]
    pub sim_only_median_height_m: Option<f64>,
}

/// Median of `v` (sorted in place); `None` when empty.
fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Physics options of the replay: the environments' defaults (5 ms, floating base, ground
/// friction 1), one physics step per frame, joint limits off (the clip is already clamped;
/// a limit would only fight a value at its bound).
pub fn replay_options(robot: &Robot) -> PhysicsOptions {
    PhysicsOptions {
        decimation: 1,
        base: BaseMode::Floating,
        ground: Some(GroundOptions::default()),
        joint_limits: false,
        feet: robot.resolved.feet.clone(),
        torso_link: robot.resolved.torso_link,
        ..PhysicsOptions::default()
    }
}

/// Replays `clip` kinematically in a one-world rapier backend of `robot` and compares contacts.
pub fn contact_consistency(robot: &Robot, clip: &ReferenceClip) -> Result<ContactConsistency> {
    let mut sim = replay_backend(robot, crate::env::BackendKind::Rapier)?;
    contact_consistency_with(sim.as_mut(), robot, clip)
}

/// A one-world backend of `kind` for replays (see [`replay_options`]); MuJoCo needs the
/// `mujoco` feature of this crate.
pub fn replay_backend(
    robot: &Robot,
    kind: crate::env::BackendKind,
) -> Result<Box<dyn PhysicsBackend>> {
    let drives = DofDrive::from_description(&robot.resolved);
    let mut opts = replay_options(robot);
    // Four substeps of 1.25 ms in MuJoCo: its collision detection runs before each substep and
    // its soft contacts (no margin) push only after some penetration, so in a single 5 ms
    // step a sole resting exactly at z = 0 gets no force at all (measured: H1-2 `idle` at
    // 5 % consistency with one substep).
    if kind == crate::env::BackendKind::Mujoco {
        opts.substeps = 4;
    }
    crate::physics::build_backend(kind, &robot.model, &drives, &opts, 1)?.ok_or_else(|| {
        CoreError::Invalid {
            context: "replay backend".into(),
            message: crate::physics::NO_MUJOCO.into(),
        }
    })
}

/// [`contact_consistency`] on a given backend (world 0; built with the robot's feet and one
/// physics step per control step, e.g. with [`replay_options`]).
pub fn contact_consistency_with(
    sim: &mut dyn PhysicsBackend,
    robot: &Robot,
    clip: &ReferenceClip,
) -> Result<ContactConsistency> {
    let bad = |field: &str, message: String| CoreError::Invalid {
        context: format!("kinematic replay of clip `{}`: {field}", clip.name),
        message,
    };
    let d = sim.num_dofs();
    if clip.num_dofs() != d {
        return Err(bad(
            "dof_pos",
            format!("{} DoFs, the robot has {d}", clip.num_dofs()),
        ));
    }
    // The clip's feet in the backend's foot order.
    let link_names: Vec<&str> = robot.model.links.iter().map(|l| l.name.as_str()).collect();
    let sim_feet = &sim.options().feet;
    let mut foot_slot = Vec::with_capacity(clip.feet.len());
    for name in &clip.feet {
        let slot = sim_feet
            .iter()
            .position(|&l| link_names.get(l) == Some(&name.as_str()))
            .ok_or_else(|| bad("feet", format!("foot `{name}` is not a foot of the robot")))?;
        foot_slot.push(slot);
    }
    let nf = clip.feet.len();
    let n = clip.num_frames;
    let pos = clip.get("root_pos_w")?;
    let quat = clip.get("root_quat_w")?;
    let lin_b = clip.get("root_lin_vel_b")?;
    let ang_b = clip.get("root_ang_vel_b")?;
    let q = clip.get("dof_pos")?;
    let qd = clip.get("dof_vel")?;
    let labels = clip.get("feet_contact")?;
    let link_pos = clip.get("link_pos_w")?;
    let link_quat = clip.get("link_quat_w")?;
    let nl = clip.link_names.len();
    // Per clip foot: its link index in the clip and its collision geometry's lowest points.
    let foot_geom: Vec<(usize, SupportPoints)> = clip
        .feet
        .iter()
        .map(|name| {
            let l = clip
                .link_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| bad("link_names", format!("foot `{name}` is not a clip link")))?;
            let m = link_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| bad("feet", format!("foot `{name}` is not a robot link")))?;
            let pts = gbc_core::reference::signals::support_points(&robot.model, m);
            Ok((
                l,
                if pts.is_empty() {
                    vec![([0.0; 3], 0.0)]
                } else {
                    pts
                },
            ))
        })
        .collect::<Result<_>>()?;
    if link_pos.len() < n * nl * 3 || link_quat.len() < n * nl * 4 {
        return Err(bad(
            "link_pos_w",
            format!("shorter than {n} frames x {nl} links"),
        ));
    }
    let foot_low = |t: usize, k: usize| -> f64 {
        let (l, pts) = &foot_geom[k];
        let o = t * nl + l;
        let p = &link_pos[3 * o..3 * o + 3];
        let q: [f32; 4] = [
            link_quat[4 * o],
            link_quat[4 * o + 1],
            link_quat[4 * o + 2],
            link_quat[4 * o + 3],
        ];
        f64::from(gbc_core::reference::signals::lowest_point(
            [p[0], p[1], p[2]],
            q,
            pts,
        ))
    };
    let (mut max_pen, mut h_label_only, mut h_sim_only) = (0.0f64, vec![], vec![]);
    let mut comps: Components = sim.new_components();
    let mut state = RobotStateBatch::default();
    let (mut agree, mut label_only, mut sim_only) = (0usize, 0usize, 0usize);
    let mut foot_agree = vec![0usize; nf];
    for t in 0..n {
        let qt: [f32; 4] = quat[4 * t..4 * t + 4]
            .try_into()
            .map_err(|_| bad("root_quat_w", "short".into()))?;
        let v3 = |a: &[f32]| -> [f32; 3] { [a[3 * t], a[3 * t + 1], a[3 * t + 2]] };
        state.root_pos.clear();
        state.root_pos.extend_from_slice(&v3(pos));
        state.root_quat.clear();
        state.root_quat.extend_from_slice(&qt);
        state.root_lin_vel.clear();
        state
            .root_lin_vel
            .extend_from_slice(&quat_rotate(qt, v3(lin_b)));
        state.root_ang_vel.clear();
        state
            .root_ang_vel
            .extend_from_slice(&quat_rotate(qt, v3(ang_b)));
        state.joint_pos.clear();
        state.joint_pos.extend_from_slice(&q[d * t..d * (t + 1)]);
        state.joint_vel.clear();
        state.joint_vel.extend_from_slice(&qd[d * t..d * (t + 1)]);
        sim.reset_worlds(&[0], &state, &mut comps)?;
        comps.targets.pos[..d].copy_from_slice(&q[d * t..d * (t + 1)]);
        comps.targets.vel[..d].copy_from_slice(&qd[d * t..d * (t + 1)]);
        comps.targets.effort[..d].fill(0.0);
        sim.step(&mut comps);
        if comps.invalid[0] != 0 {
            return Err(bad(
                "state",
                format!("the simulator flagged frame {t} invalid (exploded)"),
            ));
        }
        for (k, &slot) in foot_slot.iter().enumerate() {
            let label = labels[t * nf + k] > 0.5;
            let contact = comps.contacts.foot_contact[slot] != 0;
            let h = foot_low(t, k);
            max_pen = max_pen.max(-h);
            match (label, contact) {
                (true, false) => {
                    label_only += 1;
                    h_label_only.push(h);
                }
                (false, true) => {
                    sim_only += 1;
                    h_sim_only.push(h);
                }
                _ => {
                    agree += 1;
                    foot_agree[k] += 1;
                }
            }
        }
    }
    let samples = (n * nf).max(1) as f64;
    Ok(ContactConsistency {
        frames: n,
        consistency: agree as f64 / samples,
        per_foot: foot_agree
            .iter()
            .map(|&a| a as f64 / n.max(1) as f64)
            .collect(),
        label_only,
        sim_only,
        max_penetration_m: max_pen,
        label_only_median_height_m: median(&mut h_label_only),
        sim_only_median_height_m: median(&mut h_sim_only),
    })
}
