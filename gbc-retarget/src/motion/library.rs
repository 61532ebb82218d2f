//! Built-in motion library: deterministic, procedurally generated human motions on the SMPL+H
//! skeleton (no download, no randomness).
//!
//! Locomotion uses a stance/swing gait model: each foot is planted at an anchor for the stance
//! phase (duty factor β of the gait cycle), flat first and then rolling toe-down about the
//! planted ball of the foot (heel-off, the toes stay flat), and moves to the next anchor during
//! swing along a minimum-jerk path with a sin² lift (zero velocity at lift-off and touch-down,
//! so C1). An anchor is the point under the hip 40% into stance, taken from the pelvis path, so
//! straight, backward, curved, sideways and in-place stepping all come from one model. The legs are solved
//! with analytic two-bone IK from the hip to the ankle target (knee pole = pelvis forward), the
//! pelvis height is the highest `c + a·cos(4πφ)` that keeps both legs reachable (lowest at
//! double support, highest at mid-stance), the pelvis rotates and sways with the gait, the trunk
//! counter-rotates and the arms swing in anti-phase with the legs. Non-locomotion clips (squats,
//! arm swings, waving, idle) keep both feet planted and use the same leg IK.

use std::f64::consts::{PI, TAU};

use glam::{DQuat, DVec2, DVec3};

use super::clip::MotionClip;
use crate::error::{Result, RetargetError};
use crate::human::frames::{SMPL_TO_WORLD, frame_from_two, quat_to_axis_angle};
use crate::human::skeleton::{HumanSkeleton, NUM_JOINTS, joint};

/// Frame rate of every library clip.
pub const LIBRARY_FPS: f64 = 30.0;

/// One library entry.
#[derive(Debug, Clone, Copy)]
struct Spec {
    name: &'static str,
    duration: f64,
    kind: Kind,
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    /// Walking along a path: forward speed (m/s, negative = backward), yaw rate (rad/s),
    /// lateral speed amplitude (m/s) and its period (s).
    Walk {
        speed: f64,
        yaw_rate: f64,
        side_amp: f64,
        side_period: f64,
    },
    Squat,
    ArmSwing,
    Wave,
    Idle,
}

const SPECS: [Spec; 12] = [
    Spec {
        name: "walk_slow",
        duration: 8.0,
        kind: Kind::Walk {
            speed: 0.6,
            yaw_rate: 0.0,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "walk",
        duration: 8.0,
        kind: Kind::Walk {
            speed: 1.0,
            yaw_rate: 0.0,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "walk_fast",
        duration: 8.0,
        kind: Kind::Walk {
            speed: 1.4,
            yaw_rate: 0.0,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "walk_backward",
        duration: 8.0,
        kind: Kind::Walk {
            speed: -0.5,
            yaw_rate: 0.0,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "turn_in_place",
        duration: 8.0,
        kind: Kind::Walk {
            speed: 0.0,
            yaw_rate: PI / 4.0,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "walk_turn_left",
        duration: 10.0,
        kind: Kind::Walk {
            speed: 0.9,
            yaw_rate: 0.4,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "walk_turn_right",
        duration: 10.0,
        kind: Kind::Walk {
            speed: 0.9,
            yaw_rate: -0.4,
            side_amp: 0.0,
            side_period: 1.0,
        },
    },
    Spec {
        name: "side_step",
        duration: 8.0,
        kind: Kind::Walk {
            speed: 0.0,
            yaw_rate: 0.0,
            side_amp: 0.275,
            side_period: 8.0,
        },
    },
    Spec {
        name: "squat",
        duration: 7.5,
        kind: Kind::Squat,
    },
    Spec {
        name: "arm_swing",
        duration: 6.0,
        kind: Kind::ArmSwing,
    },
    Spec {
        name: "wave",
        duration: 6.0,
        kind: Kind::Wave,
    },
    Spec {
        name: "idle",
        duration: 10.0,
        kind: Kind::Idle,
    },
];

/// Names of the built-in clips.
pub fn clip_names() -> Vec<&'static str> {
    SPECS.iter().map(|s| s.name).collect()
}

/// Generates clip `name` on the default (1.70 m) skeleton.
pub fn generate(name: &str) -> Result<MotionClip> {
    generate_for(name, &HumanSkeleton::default())
}

/// Generates clip `name` on a given skeleton (the gait adapts to its leg length).
pub fn generate_for(name: &str, skel: &HumanSkeleton) -> Result<MotionClip> {
    let spec = SPECS
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| RetargetError::UnknownClip {
            name: name.to_string(),
            available: clip_names().join(", "),
        })?;
    Ok(build(spec, skel, LIBRARY_FPS))
}

/// Generates clip `name` on `skel` sampled at `fps` (the motion is a continuous function of
/// time; the library itself uses [`LIBRARY_FPS`]).
pub fn generate_with(name: &str, skel: &HumanSkeleton, fps: f64) -> Result<MotionClip> {
    let spec = SPECS
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| RetargetError::UnknownClip {
            name: name.to_string(),
            available: clip_names().join(", "),
        })?;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(RetargetError::BadFps {
            path: format!("<clip {name}>").into(),
            field: "fps".into(),
            value: fps,
        });
    }
    Ok(build(spec, skel, fps))
}

/// All built-in clips, in [`clip_names`] order, on the default skeleton.
pub fn all() -> Vec<MotionClip> {
    let skel = HumanSkeleton::default();
    SPECS.iter().map(|s| build(s, &skel, LIBRARY_FPS)).collect()
}

/// Nominal forward speed (m/s) of a walking clip, `None` for other clips.
pub fn nominal_speed(name: &str) -> Option<f64> {
    SPECS
        .iter()
        .find(|s| s.name == name)
        .and_then(|s| match s.kind {
            Kind::Walk {
                speed,
                yaw_rate,
                side_amp,
                ..
            } if yaw_rate == 0.0 && side_amp == 0.0 && speed != 0.0 => Some(speed),
            _ => None,
        })
}

// ---------------------------------------------------------------- pose description

/// Local rotations of one arm (parent frames, SMPL body axes).
#[derive(Clone, Copy)]
struct Arm {
    shoulder: DQuat,
    elbow: DQuat,
}

/// What a generator decides per frame; legs are solved by IK from the foot targets.
struct FramePose {
    pelvis_xy: DVec2,
    /// Pelvis rotation in the world, excluding height.
    pelvis_rot: DQuat,
    spine: [DQuat; 3],
    neck: DQuat,
    head: DQuat,
    arms: [Arm; 2],
    /// Ankle targets (world), foot yaw and foot pitch (toe-down roll about the ball).
    feet: [(DVec3, f64, f64); 2],
}

fn rx(a: f64) -> DQuat {
    DQuat::from_rotation_x(a)
}
fn ry(a: f64) -> DQuat {
    DQuat::from_rotation_y(a)
}
fn rz(a: f64) -> DQuat {
    DQuat::from_rotation_z(a)
}

/// Arm with the shoulder flexed forward by `flex` (rad) from hanging at `abduction` from the
/// body, the elbow flexed by `elbow`; `left` selects the mirror.
fn hanging_arm(left: bool, flex: f64, abduction: f64, elbow: f64) -> Arm {
    let s = if left { -1.0 } else { 1.0 };
    Arm {
        shoulder: rx(-flex) * rz(s * (PI / 2.0 - abduction)),
        elbow: ry(s * elbow),
    }
}

/// World rotation of the pelvis: heading yaw, then SMPL body-frame tilts (pitch forward about
/// body x, then yaw about body y).
fn pelvis_rotation(heading: f64, yaw_osc: f64, lean: f64) -> DQuat {
    rz(heading) * SMPL_TO_WORLD * ry(yaw_osc) * rx(lean)
}

/// Standard smoothstep-like minimum-jerk profile on [0, 1].
fn min_jerk(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

fn foot_lateral(heading: f64, half_width: f64) -> DVec2 {
    DVec2::new(-heading.sin(), heading.cos()) * half_width
}

/// Global rotation of a foot with heading `yaw` rolled toe-down by `pitch` (flat at 0).
fn foot_rotation(yaw: f64, pitch: f64) -> DQuat {
    rz(yaw) * SMPL_TO_WORLD * rx(pitch)
}

/// Two-bone leg IK: local rotations of hip, knee and ankle that put the ankle at `target` with
/// the knee bending towards the pelvis' forward direction and the foot at `foot_yaw`, rolled
/// by `foot_pitch`.
#[allow(clippy::too_many_arguments)]
fn solve_leg(
    skel: &HumanSkeleton,
    hip_j: usize,
    knee_j: usize,
    ankle_j: usize,
    pelvis_pos: DVec3,
    pelvis_rot: DQuat,
    target: DVec3,
    foot_yaw: f64,
    foot_pitch: f64,
) -> [DQuat; 3] {
    let hip = pelvis_pos + pelvis_rot * skel.offsets[hip_j];
    let (ok, oa) = (skel.offsets[knee_j], skel.offsets[ankle_j]);
    let (a, b) = (ok.length(), oa.length());
    let mut dvec = target - hip;
    let d = dvec
        .length()
        .clamp((a - b).abs() + 1e-6, (a + b) * (1.0 - 1e-9));
    if dvec.length() < 1e-9 {
        dvec = DVec3::NEG_Z;
    }
    let u = dvec.normalize();
    let fwd = pelvis_rot * DVec3::Z;
    let pole = DVec3::new(fwd.x, fwd.y, 0.0).normalize_or(DVec3::X);
    let p = (pole - u * pole.dot(u)).normalize_or(DVec3::X);
    let cos_a = ((a * a + d * d - b * b) / (2.0 * a * d)).clamp(-1.0, 1.0);
    let knee = hip + (u * cos_a + p * (1.0 - cos_a * cos_a).sqrt()) * a;
    let ankle = hip + u * d;
    let n = u.cross(p);
    let g_hip = frame_from_two(ok, DVec3::NEG_X, knee - hip, n);
    let g_knee = frame_from_two(oa, DVec3::NEG_X, ankle - knee, n);
    let g_foot = foot_rotation(foot_yaw, foot_pitch);
    [
        pelvis_rot.inverse() * g_hip,
        g_hip.inverse() * g_knee,
        g_knee.inverse() * g_foot,
    ]
}

/// Locals + root for one frame; `pelvis_z` given.
fn assemble(skel: &HumanSkeleton, fp: &FramePose, pelvis_z: f64) -> ([DVec3; NUM_JOINTS], DVec3) {
    let mut q = [DQuat::IDENTITY; NUM_JOINTS];
    let root = DVec3::new(fp.pelvis_xy.x, fp.pelvis_xy.y, pelvis_z);
    q[joint::PELVIS] = fp.pelvis_rot;
    q[joint::SPINE1] = fp.spine[0];
    q[joint::SPINE2] = fp.spine[1];
    q[joint::SPINE3] = fp.spine[2];
    q[joint::NECK] = fp.neck;
    q[joint::HEAD] = fp.head;
    q[joint::L_SHOULDER] = fp.arms[0].shoulder;
    q[joint::L_ELBOW] = fp.arms[0].elbow;
    q[joint::R_SHOULDER] = fp.arms[1].shoulder;
    q[joint::R_ELBOW] = fp.arms[1].elbow;
    let legs = [
        (joint::L_HIP, joint::L_KNEE, joint::L_ANKLE),
        (joint::R_HIP, joint::R_KNEE, joint::R_ANKLE),
    ];
    for (side, (h, k, a)) in legs.into_iter().enumerate() {
        let (target, yaw, pitch) = fp.feet[side];
        let [lh, lk, la] = solve_leg(skel, h, k, a, root, fp.pelvis_rot, target, yaw, pitch);
        // The toes stay flat on the ground while the foot rolls over the ball.
        q[if side == 0 {
            joint::L_FOOT
        } else {
            joint::R_FOOT
        }] = rx(-pitch);
        q[h] = lh;
        q[k] = lk;
        q[a] = la;
    }
    let mut aa = [DVec3::ZERO; NUM_JOINTS];
    for (v, q) in aa.iter_mut().zip(q.iter()) {
        *v = quat_to_axis_angle(*q);
    }
    (aa, root)
}

/// Highest pelvis height at which both ankle targets are within `reach` of the hips.
fn pelvis_ceiling(skel: &HumanSkeleton, fp: &FramePose, reach: f64) -> f64 {
    let mut ceiling = f64::INFINITY;
    for (side, hip_j) in [joint::L_HIP, joint::R_HIP].into_iter().enumerate() {
        let hip_rel = fp.pelvis_rot * skel.offsets[hip_j];
        let (target, _, _) = fp.feet[side];
        let dxy = DVec2::new(
            fp.pelvis_xy.x + hip_rel.x - target.x,
            fp.pelvis_xy.y + hip_rel.y - target.y,
        )
        .length();
        let l = reach * skel.leg_length(side);
        let vertical = (l * l - dxy * dxy).max(0.0).sqrt();
        ceiling = ceiling.min(target.z + vertical - hip_rel.z);
    }
    ceiling
}

fn build(spec: &Spec, skel: &HumanSkeleton, fps: f64) -> MotionClip {
    let n = (spec.duration * fps).round() as usize + 1;
    let times: Vec<f64> = (0..n).map(|i| i as f64 / fps).collect();
    let (rotations, root_translation) = match spec.kind {
        Kind::Walk {
            speed,
            yaw_rate,
            side_amp,
            side_period,
        } => walk(skel, &times, speed, yaw_rate, side_amp, side_period),
        Kind::Squat | Kind::ArmSwing | Kind::Wave | Kind::Idle => standing(skel, &times, spec.kind),
    };
    MotionClip {
        name: spec.name.to_string(),
        source: None,
        fps,
        root_translation,
        rotations,
        has_hands: false,
        betas: None,
        gender: None,
    }
}

type Frames = (Vec<[DVec3; NUM_JOINTS]>, Vec<DVec3>);

/// Gait: stance/swing stepping along a pelvis path.
fn walk(
    skel: &HumanSkeleton,
    times: &[f64],
    speed: f64,
    yaw_rate: f64,
    side_amp: f64,
    side_period: f64,
) -> Frames {
    let leg = 0.5 * (skel.leg_length(0) + skel.leg_length(1));
    let s = speed.abs() / leg * 0.835; // speed normalised to a 1.70 m adult's leg
    // Stride frequency and duty factor grow/shrink with speed as in human walking (≈0.75 Hz and
    // β 0.63 at 0.6 m/s, 1 Hz and 0.58 at 1.4 m/s); stepping without travel uses 0.8 Hz.
    let moving = speed != 0.0;
    let freq = if moving { 0.55 + 0.33 * s } else { 0.8 };
    let duty = if moving { 0.68 - 0.07 * s } else { 0.65 };
    let clearance = 0.035 + 0.015 * s.min(1.5);
    let half_width = if side_amp > 0.0 {
        skel.offsets[joint::L_HIP].x.abs() * 1.6
    } else {
        skel.offsets[joint::L_HIP].x.abs() * 0.85
    };
    let ankle_h = skel.ankle_sole_height;
    let path = move |t: f64| -> (DVec2, f64) {
        let heading = yaw_rate * t;
        let xy = if yaw_rate.abs() > 1e-9 && moving {
            // Arc of radius v/ω from the origin, starting towards +x.
            let r = speed / yaw_rate;
            DVec2::new(r * heading.sin(), r * (1.0 - heading.cos()))
        } else {
            DVec2::new(speed * t, 0.0)
        };
        let side = if side_amp > 0.0 {
            side_amp * side_period / TAU * (TAU * t / side_period).sin()
        } else {
            0.0
        };
        (
            xy + DVec2::new(-heading.sin(), heading.cos()) * side,
            heading,
        )
    };
    // Stance: the foot lands with the hip `PLANT` of the way through stance short of it
    // (heel strike closer than toe-off, as in human gait), stays flat, then rolls toe-down about
    // the ball (which stays planted) over the last `ROLL` of stance; swing carries it from the
    // rolled pose to the next flat landing.
    const PLANT: f64 = 0.4;
    const ROLL: f64 = 0.45;
    let roll_max = if moving {
        (8.0 + 22.0 * s.min(1.5)).to_radians()
    } else {
        6f64.to_radians()
    };
    let foot_vec = |side: usize, yaw: f64, pitch: f64| {
        let j = if side == 0 {
            joint::L_FOOT
        } else {
            joint::R_FOOT
        };
        foot_rotation(yaw, pitch) * skel.offsets[j]
    };
    // Ankle target, yaw and pitch of leg `side` (0 left) at time t.
    let foot = move |side: usize, t: f64| -> (DVec3, f64, f64) {
        let offset = if side == 0 { 0.0 } else { 0.5 };
        let cyc = t * freq + offset;
        let k = cyc.floor();
        let phi = cyc - k;
        let sign = if side == 0 { 1.0 } else { -1.0 };
        let anchor = |k: f64| {
            let t_plant = (k - offset + PLANT * duty) / freq;
            let (xy, h) = path(t_plant);
            let a = xy + foot_lateral(h, sign * half_width);
            (DVec3::new(a.x, a.y, ankle_h[side]), h)
        };
        // Ankle when rolled by `pitch` about the ball of the flat foot at `flat`.
        let rolled = |flat: DVec3, yaw: f64, pitch: f64| {
            flat + foot_vec(side, yaw, 0.0) - foot_vec(side, yaw, pitch)
        };
        let (a0, h0) = anchor(k);
        let roll_start = (1.0 - ROLL) * duty;
        if phi < roll_start {
            (a0, h0, 0.0)
        } else if phi < duty {
            let pitch = roll_max * min_jerk((phi - roll_start) / (duty - roll_start));
            (rolled(a0, h0, pitch), h0, pitch)
        } else {
            let (a1, h1) = anchor(k + 1.0);
            let start = rolled(a0, h0, roll_max);
            let u = (phi - duty) / (1.0 - duty);
            let m = min_jerk(u);
            let lift = clearance * (PI * u).sin().powi(2);
            let p = start.lerp(a1, m) + DVec3::Z * lift;
            (p, h0 + (h1 - h0) * m, roll_max * (1.0 - m))
        }
    };
    let travel = (s + yaw_rate.abs() * 0.5).min(1.5);
    let yaw_amp = (2.0 + 3.0 * s).to_radians();
    let sway = 0.012 + 0.008 * (1.0 - s.min(1.0));
    let lean = (2.0 + 3.0 * s).to_radians() * speed.signum();
    let arm_amp = (6.0 + 16.0 * travel).to_radians();
    let pose_at = |t: f64| -> FramePose {
        let phi_l = (t * freq).fract();
        let (xy, heading) = path(t);
        let c = (TAU * phi_l).cos();
        let yaw_osc = -yaw_amp * c;
        let pelvis_rot = pelvis_rotation(heading, yaw_osc, lean);
        let sway_dir = DVec2::new(-heading.sin(), heading.cos());
        let pelvis_xy = xy + sway_dir * (sway * (TAU * (phi_l - duty / 2.0)).cos());
        // Trunk counter-rotation spread over the spine, the head keeps looking ahead.
        let counter = -yaw_osc * 0.6;
        let spine = [ry(counter / 3.0), ry(counter / 3.0), ry(counter / 3.0)];
        let neck = ry(-(counter + yaw_osc) * 0.5);
        let head = ry(-(counter + yaw_osc) * 0.5);
        // Contralateral arm swing: the left arm is forward when the right leg is (walking
        // backward reverses which leg is "forward"); the elbow bends more as the arm swings
        // forward (linear in the swing, so it stays smooth).
        let swing_l = -arm_amp * c * if speed < 0.0 { -1.0 } else { 1.0 };
        let elbow = (15.0 + 10.0 * travel).to_radians();
        let arms = [
            hanging_arm(true, swing_l, 0.2, elbow + 0.2 * (swing_l + arm_amp)),
            hanging_arm(false, -swing_l, 0.2, elbow + 0.2 * (arm_amp - swing_l)),
        ];
        FramePose {
            pelvis_xy,
            pelvis_rot,
            spine,
            neck,
            head,
            arms,
            feet: [foot(0, t), foot(1, t)],
        }
    };
    let poses: Vec<FramePose> = times.iter().map(|&t| pose_at(t)).collect();
    // Pelvis height c + a cos(4π(φ − β/2)): highest at mid-stance; c as high as reach allows.
    let reach = 0.985;
    let standing = skel.standing_pelvis_height() - 0.01;
    let bob = 0.012 * s.min(1.2);
    let osc = |t: f64| (2.0 * TAU * ((t * freq).fract() - duty / 2.0)).cos();
    let c = times
        .iter()
        .zip(poses.iter())
        .map(|(&t, fp)| pelvis_ceiling(skel, fp, reach) - bob * osc(t))
        .fold(standing, f64::min);
    let mut rot = Vec::with_capacity(times.len());
    let mut root = Vec::with_capacity(times.len());
    for (&t, fp) in times.iter().zip(poses.iter()) {
        let (aa, r) = assemble(skel, fp, c + bob * osc(t));
        rot.push(aa);
        root.push(r);
    }
    (rot, root)
}

/// Clips with both feet planted.
fn standing(skel: &HumanSkeleton, times: &[f64], kind: Kind) -> Frames {
    let half_width = match kind {
        Kind::Squat => skel.offsets[joint::L_HIP].x.abs() * 1.5,
        _ => skel.offsets[joint::L_HIP].x.abs(),
    };
    let stand = skel.standing_pelvis_height();
    let feet = [
        (
            DVec3::new(0.0, half_width, skel.ankle_sole_height[0]),
            0.0,
            0.0,
        ),
        (
            DVec3::new(0.0, -half_width, skel.ankle_sole_height[1]),
            0.0,
            0.0,
        ),
    ];
    let mut rot = Vec::with_capacity(times.len());
    let mut root = Vec::with_capacity(times.len());
    for &t in times {
        let rest_arms = [
            hanging_arm(true, 0.0, 0.2, 0.2),
            hanging_arm(false, 0.0, 0.2, 0.2),
        ];
        let mut fp = FramePose {
            pelvis_xy: DVec2::ZERO,
            pelvis_rot: pelvis_rotation(0.0, 0.0, 0.0),
            spine: [DQuat::IDENTITY; 3],
            neck: DQuat::IDENTITY,
            head: DQuat::IDENTITY,
            arms: rest_arms,
            feet,
        };
        let z = match kind {
            Kind::Squat => {
                // Squat every 2.5 s: pelvis down 0.2 H and back, trunk lean, arms forward.
                let u = 0.5 * (1.0 - (TAU * t / 2.5).cos());
                let depth = 0.2 * stand / 0.561 * u;
                fp.pelvis_xy = DVec2::new(-0.12 * stand * u, 0.0);
                fp.pelvis_rot = pelvis_rotation(0.0, 0.0, 0.6 * u);
                fp.spine = [rx(0.08 * u), rx(0.06 * u), rx(0.0)];
                fp.neck = rx(-0.25 * u);
                fp.head = rx(-0.2 * u);
                let flex = 1.3 * u;
                fp.arms = [
                    hanging_arm(true, flex, 0.2, 0.2),
                    hanging_arm(false, flex, 0.2, 0.2),
                ];
                stand - 0.015 - depth
            }
            Kind::ArmSwing => {
                let a = 0.9 * (TAU * 0.7 * t).sin();
                fp.arms = [
                    hanging_arm(true, a, 0.22, 0.35),
                    hanging_arm(false, -a, 0.22, 0.35),
                ];
                fp.spine = [ry(0.04 * a), ry(0.04 * a), DQuat::IDENTITY];
                stand - 0.015 - 0.005 * (1.0 - (TAU * 1.4 * t).cos())
            }
            Kind::Wave => {
                let w = (TAU * 1.6 * t).sin();
                fp.arms[1] = Arm {
                    shoulder: rz(-0.5) * rx(-PI / 2.0 + 0.15 * w),
                    elbow: ry(1.65 + 0.4 * w),
                };
                fp.head = ry(-0.2);
                stand - 0.015
            }
            _ => {
                // Idle: slow weight shift, breathing, looking around.
                let shift = 0.02 * (TAU * 0.2 * t).sin();
                fp.pelvis_xy = DVec2::new(0.0, shift);
                fp.pelvis_rot = pelvis_rotation(0.0, 0.03 * (TAU * 0.1 * t).sin(), 0.0);
                let breath = 0.02 * (TAU * 0.25 * t).sin();
                fp.spine = [rx(breath), rx(-breath), DQuat::IDENTITY];
                fp.head = ry(0.3 * (TAU * 0.08 * t).sin());
                let a = 0.05 * (TAU * 0.2 * t).sin();
                fp.arms = [
                    hanging_arm(true, a, 0.2, 0.25),
                    hanging_arm(false, -a, 0.2, 0.25),
                ];
                stand - 0.02 - 0.004 * (1.0 - (TAU * 0.4 * t).cos())
            }
        };
        let (aa, r) = assemble(skel, &fp, z);
        rot.push(aa);
        root.push(r);
    }
    (rot, root)
}
