//! A small reference dataset written by the tests themselves: gait-like joint oscillations on a
//! root moving forward (and turning), through the same signal pipeline the retargeting uses.

use std::path::Path;

use gbc_core::reference::signals::{SignalOptions, Trajectory, clip_from_trajectory};
use gbc_core::reference::{Manifest, ReferenceClip};
use gbc_core::robot::Robot;

/// Writes `clips` clips of `seconds` each into `dir` (clip `k` turns at `0.2 k` rad/s).
pub fn write_dataset(robot: &Robot, dir: &Path, clips: usize, seconds: f32) {
    let fps = 50.0;
    let n = (seconds * fps) as usize + 1;
    let m = &robot.model;
    let names = m.dof_names();
    let d = names.len();
    let h = robot.resolved.default_root_height as f32;
    let feet: Vec<String> = robot
        .resolved
        .feet
        .iter()
        .map(|&l| m.links[l].name.clone())
        .collect();
    let mut manifest = Manifest::new(
        &robot.desc.name,
        fps,
        names.iter().map(|s| s.to_string()).collect(),
        m.links.iter().map(|l| l.name.clone()).collect(),
        feet,
    );
    for k in 0..clips {
        let yaw_rate = 0.2 * k as f32;
        let mut pos = Vec::with_capacity(n);
        let mut quat = Vec::with_capacity(n);
        let mut q = Vec::with_capacity(n * d);
        let (mut x, mut y, mut yaw) = (0.0f32, 0.0f32, 0.0f32);
        for t in 0..n {
            let time = t as f32 / fps;
            pos.push([x, y, h - 0.02]);
            quat.push([(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]);
            x += 0.4 * yaw.cos() / fps;
            y += 0.4 * yaw.sin() / fps;
            yaw += yaw_rate / fps;
            let phase = 2.0 * std::f32::consts::PI * 1.0 * time;
            for (j, name) in names.iter().enumerate() {
                let side = if name.starts_with("left") { 1.0 } else { -1.0 };
                let a = if name.contains("hip_pitch") {
                    -0.2 + 0.25 * side * phase.sin()
                } else if name.contains("knee") {
                    0.4 + 0.2 * (side * phase.sin()).max(0.0)
                } else if name.contains("ankle_pitch") {
                    -0.2
                } else if name.contains("shoulder_pitch") {
                    -0.2 * side * phase.sin()
                } else {
                    robot.resolved.q0[j] as f32
                };
                q.push(a);
            }
        }
        let traj = Trajectory {
            fps,
            root_pos_w: &pos,
            root_quat_w: &quat,
            dof_pos: &q,
        };
        let mut clip: ReferenceClip = clip_from_trajectory(
            m,
            &robot.resolved.feet,
            &format!("gait_{k}"),
            &traj,
            &SignalOptions::default(),
        )
        .unwrap();
        // One gait period is 1 s: the clip is cyclic from frame 0 to frame 50.
        clip.cycle = Some([0, 50]);
        let file = format!("gait_{k}.safetensors");
        clip.save(&dir.join(&file)).unwrap();
        manifest.clips.push(Manifest::entry(&clip, &file, None));
    }
    manifest.save(dir).unwrap();
}
