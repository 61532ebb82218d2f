//! `retarget replay`: a clip file replayed through the CLI, and a folder that is no dataset.

use std::path::PathBuf;
use std::process::Command;

use gbc_core::reference::signals::{SignalOptions, Trajectory, clip_from_trajectory};
use gbc_core::robot::load_robot;

#[test]
fn replay_of_a_standing_clip_file_agrees_everywhere() {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let toml = root.join("assets/robots/h1_2/robot.toml");
    let robot = load_robot(&toml).unwrap();
    let n = 40;
    let q0: Vec<f32> = robot.resolved.q0.iter().map(|&v| v as f32).collect();
    let pos = vec![[0.0, 0.0, robot.resolved.default_root_height as f32]; n];
    let quat = vec![[1.0, 0.0, 0.0, 0.0]; n];
    let q = q0.repeat(n);
    let traj = Trajectory {
        fps: 50.0,
        root_pos_w: &pos,
        root_quat_w: &quat,
        dof_pos: &q,
    };
    let clip = clip_from_trajectory(
        &robot.model,
        &robot.resolved.feet,
        "stand",
        &traj,
        &SignalOptions::default(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("stand.safetensors");
    clip.save(&file).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_retarget"))
        .arg("replay")
        .arg(format!("robot={}", toml.display()))
        .arg(format!("clip={}", file.display()))
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{text}");
    assert_eq!(lines[0]["clip"], "stand");
    assert_eq!(lines[1]["contact_consistency"], 1.0);
    assert_eq!(lines[1]["samples"], (2 * n) as f64);
    assert!(lines[1]["max_penetration_m"].as_f64().unwrap() < 1e-4);

    // A folder that is no dataset (no manifest): an error naming the folder.
    let out = Command::new(env!("CARGO_BIN_EXE_retarget"))
        .arg("replay")
        .arg(format!("robot={}", toml.display()))
        .arg(format!("dataset={}", dir.path().display()))
        .arg("clip=walk")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&dir.path().display().to_string()), "{err}");
}
