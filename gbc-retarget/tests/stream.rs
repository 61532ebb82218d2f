//! Streaming retargeting: a library clip pushed frame by frame gives the offline conversion's
//! IK joints through the causal 2:6:2 filter (and the scaled root), bad frames are refused with
//! the field named and leave the filters untouched, and the `retarget stream` CLI answers JSON
//! lines on stdin with one JSON line per frame.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

use gbc_core::robot::load_robot;
use gbc_retarget::calibration::Calibration;
use gbc_retarget::convert::Converter;
use gbc_retarget::human::skeleton::{HumanSkeleton, NUM_SEGMENTS};
use gbc_retarget::ik::train::{IkConfig, IkModel};
use gbc_retarget::motion::library;
use gbc_retarget::postprocess::moving_average_262;
use gbc_retarget::stream::{PoseFrame, Streamer, percentile};

fn robot() -> gbc_core::robot::Robot {
    load_robot(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/h1_2/robot.toml"
    )))
    .unwrap()
}

/// An untrained network with the calibration scale 0.9 (the plumbing does not depend on the
/// weights).
fn model(robot: &gbc_core::robot::Robot) -> IkModel {
    tch::manual_seed(0);
    let cal = Calibration {
        robot: robot.desc.name.clone(),
        alpha: 0.9,
        height: 1.7,
        scales: vec![1.0; NUM_SEGMENTS],
        offsets: HumanSkeleton::default()
            .offsets
            .iter()
            .map(|v| v.to_array())
            .collect(),
        max_error: 0.0,
        mean_error: 0.0,
        num_poses: 0,
        pair_max_error: vec![],
        hash: "test".into(),
    };
    IkModel::new(robot, cal, IkConfig::default())
}

fn frame(clip: &gbc_retarget::MotionClip, f: usize) -> PoseFrame {
    PoseFrame {
        poses: clip.rotations[f][..22]
            .iter()
            .flat_map(|r| r.to_array())
            .collect(),
        trans: clip.root_translation[f].to_array(),
        t: Some(f as f64),
    }
}

#[test]
fn streaming_matches_the_offline_ik_through_the_causal_filter() {
    let robot = robot();
    let model = model(&robot);
    let mut clip = library::generate("walk").unwrap();
    clip.rotations.truncate(40);
    clip.root_translation.truncate(40);
    let conv = Converter::new(&robot, &model).unwrap();
    let raw = conv.raw_clip(&clip, "walk").unwrap();
    let nd = robot.model.num_dofs();
    // Offline: the clamped IK joints through the causal filter.
    let want = moving_average_262(&raw.traj.dof_pos, nd);
    let root: Vec<f32> = raw.traj.root_pos.iter().flatten().copied().collect();
    let want_root = moving_average_262(&root, 3);
    let mut s = Streamer::new(&robot, &model);
    for f in 0..40 {
        let out = s.push(&frame(&clip, f)).unwrap();
        assert_eq!(out.frame, f as u64 + 1);
        assert_eq!(out.t, Some(f as f64));
        for j in 0..nd {
            let w = want[f * nd + j];
            assert!(
                (out.dof_pos[j] - w).abs() < 1e-4,
                "frame {f} dof {j}: {} vs {w}",
                out.dof_pos[j]
            );
        }
        for k in 0..3 {
            assert!((out.root_pos[k] - want_root[f * 3 + k]).abs() < 1e-5);
        }
        let q = raw.traj.root_quat[f];
        let dot: f32 = (0..4).map(|k| q[k] * out.root_quat[k]).sum();
        assert!(
            dot.abs() > 1.0 - 1e-5,
            "frame {f}: root {q:?} vs {:?}",
            out.root_quat
        );
    }
}

#[test]
fn bad_frames_are_refused_and_leave_the_filters_alone() {
    let robot = robot();
    let model = model(&robot);
    let clip = library::generate("squat").unwrap();
    let (mut a, mut b) = (Streamer::new(&robot, &model), Streamer::new(&robot, &model));
    a.push(&frame(&clip, 0)).unwrap();
    b.push(&frame(&clip, 0)).unwrap();
    let mut short = frame(&clip, 1);
    short.poses.truncate(60);
    let e = a.push(&short).unwrap_err().to_string();
    assert!(e.contains("poses") && e.contains("60 values"), "{e}");
    let mut nan = frame(&clip, 1);
    nan.trans[2] = f64::NAN;
    let e = a.push(&nan).unwrap_err().to_string();
    assert!(e.contains("trans[2]"), "{e}");
    let e = a
        .push_json("{\"poses\": [0.0], \"tarns\": [0, 0, 0]}")
        .unwrap_err()
        .to_string();
    assert!(e.contains("json") && e.contains("tarns"), "{e}");
    let (x, y) = (
        a.push(&frame(&clip, 1)).unwrap(),
        b.push(&frame(&clip, 1)).unwrap(),
    );
    assert_eq!(x.dof_pos, y.dof_pos);
    assert_eq!(x.frame, y.frame);
}

#[test]
fn nearest_rank_percentiles() {
    let v: Vec<f64> = (1..=100).map(f64::from).collect();
    assert_eq!(percentile(&v, 99.0), 99.0);
    assert_eq!(percentile(&v, 50.0), 50.0);
    assert_eq!(percentile(&v, 100.0), 100.0);
    assert_eq!(percentile(&[3.0], 99.0), 3.0);
    assert!(percentile(&[], 50.0).is_nan());
}

#[test]
fn the_stream_command_answers_json_lines() {
    let robot = robot();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ik.safetensors");
    model(&robot).save(&ckpt).unwrap();
    let clip = library::generate("wave").unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_retarget"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args([
            "stream",
            "robot=h1_2",
            &format!("checkpoint={}", ckpt.display()),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    {
        let stdin = child.stdin.as_mut().unwrap();
        for f in 0..20 {
            writeln!(
                stdin,
                "{}",
                serde_json::to_string(&frame(&clip, f)).unwrap()
            )
            .unwrap();
        }
        writeln!(stdin, "not json").unwrap();
    }
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 21, "{stdout}");
    assert_eq!(lines[19]["frame"], 20);
    assert_eq!(
        lines[0]["dof_pos"].as_array().unwrap().len(),
        robot.model.num_dofs()
    );
    // A bad line gets an error line, and the stream goes on.
    assert!(
        lines[20]["error"].as_str().unwrap().contains("json"),
        "{}",
        lines[20]
    );
    // The latency summary on stderr.
    assert!(stderr.contains("stream_latency_p99_ms"), "{stderr}");
}
