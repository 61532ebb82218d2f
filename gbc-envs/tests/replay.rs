//! Kinematic replay: the contact-consistency figure on clips whose answer is known.

use std::path::PathBuf;

use gbc_core::reference::ReferenceClip;
use gbc_core::reference::signals::{GroundAlign, SignalOptions, Trajectory, clip_from_trajectory};
use gbc_core::robot::{Robot, load_robot};
use gbc_envs::replay::contact_consistency;

fn h1_2() -> Robot {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .join("assets/robots/h1_2/robot.toml");
    load_robot(&p).unwrap()
}

/// One second of the default standing pose, `lift` metres above where ground alignment
/// would put it (alignment off when `lift` is not zero).
fn standing(robot: &Robot, lift: f32) -> ReferenceClip {
    let n = 50;
    let h = robot.resolved.default_root_height as f32;
    let q0: Vec<f32> = robot.resolved.q0.iter().map(|&v| v as f32).collect();
    let pos = vec![[0.3, -0.2, h]; n];
    let quat = vec![[1.0, 0.0, 0.0, 0.0]; n];
    let q = q0.repeat(n);
    let traj = Trajectory {
        fps: 50.0,
        root_pos_w: &pos,
        root_quat_w: &quat,
        dof_pos: &q,
    };
    let aligned = clip_from_trajectory(
        &robot.model,
        &robot.resolved.feet,
        "stand",
        &traj,
        &SignalOptions::default(),
    )
    .unwrap();
    if lift == 0.0 {
        return aligned;
    }
    let z = aligned.get("root_pos_w").unwrap()[2] + lift;
    let pos = vec![[0.3, -0.2, z]; n];
    let traj = Trajectory {
        root_pos_w: &pos,
        ..traj
    };
    let opts = SignalOptions {
        ground: GroundAlign::Off,
        ..SignalOptions::default()
    };
    clip_from_trajectory(&robot.model, &robot.resolved.feet, "hover", &traj, &opts).unwrap()
}

#[test]
fn planted_feet_agree_with_the_simulators_contacts() {
    let robot = h1_2();
    let clip = standing(&robot, 0.0);
    let labels = clip.get("feet_contact").unwrap();
    assert!(
        labels.iter().all(|&c| c > 0.5),
        "standing feet are labelled stance"
    );
    let c = contact_consistency(&robot, &clip).unwrap();
    assert_eq!(c.frames, 50);
    assert_eq!(c.per_foot.len(), 2);
    assert_eq!((c.label_only, c.sim_only), (0, 0), "{c:?}");
    assert_eq!(c.consistency, 1.0);
}

#[test]
fn a_hovering_stance_and_a_planted_swing_are_both_mismatches() {
    let robot = h1_2();
    // 3 cm up: still below the 5 cm label height, so labelled stance, but nothing touches.
    let hover = standing(&robot, 0.03);
    assert!(hover.get("feet_contact").unwrap().iter().all(|&c| c > 0.5));
    let c = contact_consistency(&robot, &hover).unwrap();
    assert_eq!((c.label_only, c.sim_only), (100, 0), "{c:?}");
    assert_eq!(c.consistency, 0.0);
    // The hover is reported: the soles 3 cm up, nothing below the ground.
    let h = c.label_only_median_height_m.unwrap();
    assert!((h - 0.03).abs() < 1e-4, "{h}");
    assert!(c.max_penetration_m < 1e-5 && c.sim_only_median_height_m.is_none());

    // On the ground but labelled swing for the first half second on the left foot.
    let mut clip = standing(&robot, 0.0);
    let labels = clip.data.get_mut("feet_contact").unwrap();
    for t in 0..25 {
        labels[2 * t] = 0.0;
    }
    let c = contact_consistency(&robot, &clip).unwrap();
    assert_eq!((c.label_only, c.sim_only), (0, 25), "{c:?}");
    assert!(c.sim_only_median_height_m.unwrap().abs() < 1e-4, "{c:?}");
    assert!((c.consistency - 0.75).abs() < 1e-12);
    assert!((c.per_foot[0] - 0.5).abs() < 1e-12 && c.per_foot[1] == 1.0);
}

#[test]
fn a_clip_of_another_robot_is_an_error_naming_the_field() {
    let robot = h1_2();
    let mut clip = standing(&robot, 0.0);
    clip.feet[0] = "no_such_foot".into();
    let e = contact_consistency(&robot, &clip).unwrap_err().to_string();
    assert!(e.contains("feet") && e.contains("no_such_foot"), "{e}");
}

#[test]
fn sunk_feet_report_their_penetration() {
    let robot = h1_2();
    let clip = standing(&robot, -0.004);
    let c = contact_consistency(&robot, &clip).unwrap();
    assert!((c.max_penetration_m - 0.004).abs() < 1e-4, "{c:?}");
}
