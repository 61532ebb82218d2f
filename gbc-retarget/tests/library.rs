//! Built-in motion library: physical plausibility of every clip.

use gbc_retarget::human::skeleton::{HumanSkeleton, NUM_JOINTS, joint};
use gbc_retarget::motion::MotionClip;
use gbc_retarget::motion::library::{self, clip_names, generate, nominal_speed};
use glam::DVec3;

struct Stats {
    positions: Vec<[DVec3; NUM_JOINTS]>,
}

fn stats(clip: &MotionClip, skel: &HumanSkeleton) -> Stats {
    Stats {
        positions: clip.joint_positions(skel),
    }
}

/// Sole height of foot `side` (0 left) in a frame: min of ankle and ball joints above their
/// rest sole heights.
fn sole(skel: &HumanSkeleton, p: &[DVec3; NUM_JOINTS], side: usize) -> f64 {
    let (a, b) = if side == 0 {
        (joint::L_ANKLE, joint::L_FOOT)
    } else {
        (joint::R_ANKLE, joint::R_FOOT)
    };
    (p[a].z - skel.ankle_sole_height[side]).min(p[b].z - skel.ball_sole_height[side])
}

fn dist_to_segment(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).length()
}

#[test]
fn names_and_durations() {
    let names = clip_names();
    assert!(names.len() >= 10);
    let all = library::all();
    assert_eq!(all.len(), names.len());
    for (clip, name) in all.iter().zip(names.iter()) {
        assert_eq!(&clip.name, name);
        clip.validate().unwrap();
        assert!(clip.fps == 30.0 || clip.fps == 60.0);
        let d = clip.duration();
        println!(
            "{name}: {d:.2} s, {} frames @ {} fps",
            clip.num_frames(),
            clip.fps
        );
        assert!((5.0..=10.0).contains(&d), "{name}: {d} s");
    }
    assert!(
        generate("moonwalk")
            .unwrap_err()
            .to_string()
            .contains("walk_slow")
    );
}

#[test]
fn deterministic() {
    for name in clip_names() {
        assert_eq!(generate(name).unwrap(), generate(name).unwrap(), "{name}");
    }
}

#[test]
fn feet_planted_above_ground_and_pelvis_plausible() {
    let skel = HumanSkeleton::default();
    let stand = skel.standing_pelvis_height();
    for clip in library::all() {
        let s = stats(&clip, &skel);
        let dt = 1.0 / clip.fps;
        let mut lowest = f64::INFINITY;
        let mut worst_stance_speed = 0.0f64;
        let mut stance_frames = 0;
        for f in 0..s.positions.len() {
            for side in 0..2 {
                let h = sole(&skel, &s.positions[f], side);
                lowest = lowest.min(h);
                // Contact = the ankle (flat foot) or the ball of the foot (heel-off) on the
                // ground in this and the next frame; the contact point must not slide.
                if f + 1 < s.positions.len() {
                    let (a, b) = if side == 0 {
                        (joint::L_ANKLE, joint::L_FOOT)
                    } else {
                        (joint::R_ANKLE, joint::R_FOOT)
                    };
                    for (j, rest) in [
                        (a, skel.ankle_sole_height[side]),
                        (b, skel.ball_sole_height[side]),
                    ] {
                        let h0 = s.positions[f][j].z - rest;
                        let h1 = s.positions[f + 1][j].z - rest;
                        if h0 < 1e-4 && h1 < 1e-4 {
                            let v = (s.positions[f + 1][j] - s.positions[f][j]).length() / dt;
                            worst_stance_speed = worst_stance_speed.max(v);
                            if j == b {
                                stance_frames += 1;
                            }
                        }
                    }
                }
            }
        }
        let z: Vec<f64> = clip.root_translation.iter().map(|t| t.z).collect();
        let (zmin, zmax) = z
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        println!(
            "{}: lowest sole {lowest:.4} m, stance foot speed max {worst_stance_speed:.4} m/s over {stance_frames} samples, pelvis z {zmin:.3}..{zmax:.3}",
            clip.name
        );
        assert!(lowest > -0.01, "{}: foot below ground {lowest}", clip.name);
        assert!(
            stance_frames > s.positions.len() / 2,
            "{}: too few stance frames",
            clip.name
        );
        assert!(
            worst_stance_speed < 0.05,
            "{}: stance foot slides at {worst_stance_speed}",
            clip.name
        );
        assert!(
            zmax <= stand + 1e-9,
            "{}: pelvis above standing height",
            clip.name
        );
        let min_allowed = if clip.name == "squat" {
            0.5 * stand
        } else {
            0.8 * stand
        };
        assert!(zmin > min_allowed, "{}: pelvis too low {zmin}", clip.name);
    }
}

#[test]
fn walking_speeds_and_anti_phase_arms() {
    let skel = HumanSkeleton::default();
    for name in clip_names() {
        let Some(v) = nominal_speed(name) else {
            continue;
        };
        let clip = generate(name).unwrap();
        let d = *clip.root_translation.last().unwrap() - clip.root_translation[0];
        let speed = d.x / clip.duration();
        println!(
            "{name}: nominal {v} m/s, measured {speed:.3} m/s, lateral drift {:.3} m",
            d.y
        );
        assert!((speed - v).abs() < 0.1 * v.abs(), "{name}: {speed} vs {v}");
        // Arms swing opposite to the legs: the left wrist is ahead of the pelvis when the left
        // ankle is behind it, and vice versa (correlation of forward offsets < 0).
        let s = stats(&clip, &skel);
        let mut corr = 0.0;
        for p in &s.positions {
            let wrist = p[joint::L_WRIST].x - p[0].x;
            let ankle = p[joint::L_ANKLE].x - p[0].x;
            corr += wrist * ankle;
        }
        assert!(corr < 0.0, "{name}: arm/leg not in anti-phase");
    }
    // Turning clips turn, side steps go sideways, turning in place stays in place.
    let turn = generate("turn_in_place").unwrap();
    let d = (*turn.root_translation.last().unwrap() - turn.root_translation[0])
        .truncate()
        .length();
    assert!(d < 0.1, "turn in place drifts {d}");
    let h0 = gbc_retarget::human::frames::heading(turn.local_quats(0)[0]);
    let h1 = gbc_retarget::human::frames::heading(turn.local_quats(turn.num_frames() / 4)[0]);
    assert!((h1 - h0).abs() > 1.0, "turned {}", h1 - h0);
    let side = generate("side_step").unwrap();
    let ys: Vec<f64> = side.root_translation.iter().map(|t| t.y).collect();
    let span = ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - ys.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(span > 0.5, "side step span {span}");
}

#[test]
fn hands_stay_outside_torso_and_legs() {
    let skel = HumanSkeleton::default();
    let h = 1.70;
    // Capsules: torso pelvis->neck r 0.075H, thighs r 0.04H, shanks r 0.03H; hand margin 0.01H.
    let margin = 0.01 * h;
    for clip in library::all() {
        let s = stats(&clip, &skel);
        let mut closest = f64::INFINITY;
        for p in &s.positions {
            let hands = [
                p[joint::L_WRIST],
                p[joint::L_MIDDLE3],
                p[joint::R_WRIST],
                p[joint::R_MIDDLE3],
            ];
            let capsules = [
                (p[joint::PELVIS], p[joint::NECK], 0.075 * h),
                (p[joint::L_HIP], p[joint::L_KNEE], 0.04 * h),
                (p[joint::R_HIP], p[joint::R_KNEE], 0.04 * h),
                (p[joint::L_KNEE], p[joint::L_ANKLE], 0.03 * h),
                (p[joint::R_KNEE], p[joint::R_ANKLE], 0.03 * h),
            ];
            for hand in hands {
                for (a, b, r) in capsules {
                    closest = closest.min(dist_to_segment(hand, a, b) - r - margin);
                }
            }
        }
        println!(
            "{}: closest hand-to-capsule clearance {closest:.3} m",
            clip.name
        );
        assert!(
            closest > 0.0,
            "{}: hand penetrates a body capsule ({closest})",
            clip.name
        );
    }
}

/// Largest joint acceleration estimate (second difference) of a clip.
fn max_accel(clip: &MotionClip, skel: &HumanSkeleton) -> f64 {
    let p = clip.joint_positions(skel);
    let dt = 1.0 / clip.fps;
    let mut worst = 0.0f64;
    for w in p.windows(3) {
        for ((a, b), c) in w[0].iter().zip(w[1].iter()).zip(w[2].iter()) {
            worst = worst.max(((*c - 2.0 * *b + *a) / (dt * dt)).length());
        }
    }
    worst
}

#[test]
fn smooth_c1() {
    // A velocity jump Δv shows up as an acceleration estimate Δv·fps that grows with the
    // sampling rate; for a C1 (here C2) motion it converges. Sampled at 30 and 240 fps the
    // estimates must agree, and stay in the human range.
    let skel = HumanSkeleton::default();
    for name in clip_names() {
        let a30 = max_accel(&library::generate_with(name, &skel, 30.0).unwrap(), &skel);
        let a240 = max_accel(&library::generate_with(name, &skel, 240.0).unwrap(), &skel);
        println!("{name}: max joint acceleration {a30:.1} m/s² @30 fps, {a240:.1} m/s² @240 fps");
        assert!(a240 < 1.2 * a30 + 1.0, "{name}: not C1 ({a30} -> {a240})");
        assert!(a240 < 80.0, "{name}: acceleration {a240}");
    }
}

#[test]
fn non_locomotion_clips_do_what_they_say() {
    let skel = HumanSkeleton::default();
    let pos = |name: &str| generate(name).unwrap().joint_positions(&skel);
    // Wave: the right hand is above the right shoulder and sways sideways; the left arm hangs.
    let p = pos("wave");
    let ys: Vec<f64> = p.iter().map(|f| f[joint::R_WRIST].y).collect();
    let sway = ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - ys.iter().cloned().fold(f64::INFINITY, f64::min);
    for f in &p {
        assert!(f[joint::R_WRIST].z > f[joint::R_SHOULDER].z + 0.1);
        assert!(f[joint::L_WRIST].z < f[joint::L_SHOULDER].z - 0.4);
    }
    assert!(sway > 0.1, "wave sway {sway}");
    // Squat: pelvis goes down by > 0.25 m while the hands reach forward of the pelvis.
    let p = pos("squat");
    let zmin = p.iter().map(|f| f[0].z).fold(f64::INFINITY, f64::min);
    let deepest = p.iter().find(|f| f[0].z == zmin).unwrap();
    assert!(p[0][0].z - zmin > 0.25);
    assert!(deepest[joint::L_WRIST].x > deepest[0].x + 0.3);
    // Arm swing: the wrists go well in front of and behind the pelvis, in anti-phase.
    let p = pos("arm_swing");
    let lx: Vec<f64> = p.iter().map(|f| f[joint::L_WRIST].x - f[0].x).collect();
    let rx: Vec<f64> = p.iter().map(|f| f[joint::R_WRIST].x - f[0].x).collect();
    assert!(lx.iter().cloned().fold(f64::NEG_INFINITY, f64::max) > 0.3);
    assert!(lx.iter().cloned().fold(f64::INFINITY, f64::min) < -0.3);
    assert!(lx.iter().zip(rx.iter()).map(|(a, b)| a * b).sum::<f64>() < 0.0);
}

/// Knees and elbows of the library bend about the hinge axes that the IK network's random
/// poses assume (`ik::dataset::joint_noise_std`): local x for the knees, local y for the elbows.
#[test]
fn knees_and_elbows_are_hinges_about_the_assumed_axes() {
    for name in clip_names() {
        let clip = generate(name).unwrap();
        let (mut off_axis, mut total) = (0.0f64, 0.0f64);
        for f in &clip.rotations {
            for (j, axis) in [
                (joint::L_KNEE, 0),
                (joint::R_KNEE, 0),
                (joint::L_ELBOW, 1),
                (joint::R_ELBOW, 1),
            ] {
                let v = f[j].to_array();
                let n = f[j].length();
                total += n;
                off_axis += (n * n - v[axis] * v[axis]).max(0.0).sqrt();
            }
        }
        assert!(total > 0.0, "{name}: no knee or elbow flexion at all");
        assert!(
            off_axis < 0.05 * total,
            "{name}: {:.1} % of the hinge rotation is off its axis",
            100.0 * off_axis / total
        );
    }
}

/// The arm range of motion of the IK network's random poses
/// (`ik::dataset::with_arm_range_of_motion`) contains every library arm pose, the raised arm
/// of `wave` included; it redraws only the shoulders and elbows, within the ball and on the
/// elbows' hinge axis with the side's sign.
#[test]
fn arm_range_of_motion_covers_the_library_and_keeps_the_rest() {
    use gbc_retarget::ik::dataset::{
        ELBOW_RANGE_RAD, SHOULDER_RANGE_RAD, clip_poses, with_arm_range_of_motion,
    };
    for name in clip_names() {
        let clip = generate(name).unwrap();
        for f in &clip.rotations {
            for j in [joint::L_SHOULDER, joint::R_SHOULDER] {
                assert!(f[j].length() <= SHOULDER_RANGE_RAD, "{name}: shoulder {j}");
            }
            let (l, r) = (f[joint::L_ELBOW].y, f[joint::R_ELBOW].y);
            assert!(
                (-ELBOW_RANGE_RAD..=0.0).contains(&l),
                "{name}: left elbow {l}"
            );
            assert!(
                (0.0..=ELBOW_RANGE_RAD).contains(&r),
                "{name}: right elbow {r}"
            );
        }
    }
    tch::manual_seed(3);
    let base = clip_poses(&generate("walk").unwrap(), 1);
    let out = with_arm_range_of_motion(&base);
    let n = base.size()[0];
    let (b, o): (Vec<f32>, Vec<f32>) = (
        Vec::try_from(base.flatten(0, -1)).unwrap(),
        Vec::try_from(out.flatten(0, -1)).unwrap(),
    );
    let arm = [
        joint::L_SHOULDER,
        joint::R_SHOULDER,
        joint::L_ELBOW,
        joint::R_ELBOW,
    ];
    let (mut overhead, mut max_r) = (0, 0.0f32);
    for i in 0..n as usize {
        let at = |v: &[f32], j: usize| -> [f32; 3] {
            let k = (i * 22 + j) * 3;
            [v[k], v[k + 1], v[k + 2]]
        };
        for j in 0..22 {
            if !arm.contains(&j) {
                assert_eq!(at(&b, j), at(&o, j), "joint {j} changed");
            }
        }
        for j in [joint::L_SHOULDER, joint::R_SHOULDER] {
            let v = at(&o, j);
            let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!(r <= SHOULDER_RANGE_RAD as f32 + 1e-5);
            max_r = max_r.max(r);
        }
        // Left arm raised: rotated up about +z from the T-pose (the hanging arm is -z).
        if at(&o, joint::L_SHOULDER)[2] > 1.0 {
            overhead += 1;
        }
        let (l, r) = (at(&o, joint::L_ELBOW), at(&o, joint::R_ELBOW));
        assert!(l[0] == 0.0 && l[2] == 0.0 && r[0] == 0.0 && r[2] == 0.0);
        assert!((-ELBOW_RANGE_RAD as f32..=0.0).contains(&l[1]));
        assert!((0.0..=ELBOW_RANGE_RAD as f32).contains(&r[1]));
    }
    assert!(max_r > 1.8, "the ball's edge is reached: {max_r}");
    assert!(
        overhead > n / 20,
        "{overhead} of {n} poses raise the left arm"
    );
}
