//! Streaming retargeting: a library clip pushed frame by frame gives the offline conversion's
//! IK joints through the causal 2:6:2 filter (and the scaled root), bad frames are refused with
//! the field named and leave the filters untouched, and the `retarget stream` CLI answers JSON
//! lines on stdin with one JSON line per frame, and UDP datagrams with one datagram each.

mod common;

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

use gbc_core::robot::load_robot;
use gbc_retarget::convert::Converter;
use gbc_retarget::human::skeleton::HumanSkeleton;
use gbc_retarget::ik::refine::RefineConfig;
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
    let cal = common::neutral_calibration(robot, 0.9);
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
    let conv = Converter::new(&robot, &model, &RefineConfig::default()).unwrap();
    let raw = conv.raw_clip(&clip, "walk").unwrap();
    let nd = robot.model.num_dofs();
    // Offline: the clamped IK joints through the causal filter.
    let want = moving_average_262(&raw.traj.dof_pos, nd);
    let root: Vec<f32> = raw.traj.root_pos.iter().flatten().copied().collect();
    let want_root = moving_average_262(&root, 3);
    let mut s = Streamer::new(&robot, &model, &RefineConfig::default()).unwrap();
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
    let (mut a, mut b) = (
        Streamer::new(&robot, &model, &RefineConfig::default()).unwrap(),
        Streamer::new(&robot, &model, &RefineConfig::default()).unwrap(),
    );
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

#[test]
fn the_stream_command_answers_udp_datagrams() {
    let robot = robot();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ik.safetensors");
    model(&robot).save(&ckpt).unwrap();
    let clip = library::generate("wave").unwrap();
    // A free loopback port (released just before the server binds it).
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(env!("CARGO_BIN_EXE_retarget"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args([
            "stream",
            "robot=h1_2",
            &format!("checkpoint={}", ckpt.display()),
            &format!("udp=127.0.0.1:{port}"),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(std::time::Duration::from_millis(200)))
        .unwrap();
    let server = format!("127.0.0.1:{port}");
    let mut buf = vec![0u8; 65536];
    let ask = |f: usize, buf: &mut [u8]| -> Option<serde_json::Value> {
        let msg = serde_json::to_string(&frame(&clip, f)).unwrap();
        sock.send_to(msg.as_bytes(), &server).unwrap();
        let (n, _) = sock.recv_from(buf).ok()?;
        Some(serde_json::from_slice(&buf[..n]).unwrap())
    };
    // Until the server listens (it loads the robot and the network first), datagrams are lost.
    let mut first = None;
    for _ in 0..300 {
        if let Some(v) = ask(0, &mut buf) {
            first = Some(v);
            break;
        }
    }
    let mut first = first.expect("no answer from the UDP server within 60 s");
    // A datagram of a timed-out try may have been answered late: take the last answer queued.
    while let Ok((n, _)) = sock.recv_from(&mut buf) {
        first = serde_json::from_slice(&buf[..n]).unwrap();
    }
    assert_eq!(
        first["dof_pos"].as_array().unwrap().len(),
        robot.model.num_dofs()
    );
    let start = first["frame"].as_u64().unwrap();
    for f in 1..10 {
        let v = ask(f, &mut buf).expect("an answer per datagram");
        assert_eq!(v["frame"].as_u64().unwrap(), start + f as u64);
    }
    sock.send_to(br#"{"poses": [1.0], "trans": [0, 0, 0]}"#, &server)
        .unwrap();
    let (n, _) = sock.recv_from(&mut buf).unwrap();
    let err: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
    assert!(err["error"].as_str().unwrap().contains("poses"), "{err}");
    // An empty datagram ends the stream; the latency summary goes to stderr.
    sock.send_to(b"", &server).unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("stream_latency_p99_ms"), "{stderr}");
}

/// Converting clips on several worker threads (each with its own copy of the network) gives
/// exactly the joints of one converter in sequence, in the order of the inputs.
#[test]
fn parallel_conversion_equals_the_sequential_one() {
    let robot = robot();
    let model = model(&robot);
    let skel = HumanSkeleton::default();
    let clips: Vec<_> = ["walk", "squat", "wave"]
        .iter()
        .map(|n| library::generate_with(n, &skel, 30.0).unwrap())
        .collect();
    let conv = Converter::new(&robot, &model, &RefineConfig::default()).unwrap();
    let one: Vec<Vec<f32>> = clips
        .iter()
        .map(|c| conv.raw_clip(c, &c.name).unwrap().traj.dof_pos)
        .collect();
    let par = gbc_retarget::convert::par_convert(
        &robot,
        &model,
        &RefineConfig::default(),
        &clips,
        2,
        |c, clip| c.raw_clip(clip, &clip.name).map(|r| r.traj.dof_pos),
    )
    .unwrap();
    assert_eq!(par.len(), 3);
    for (i, (a, b)) in one.iter().zip(par).enumerate() {
        assert_eq!(a, &b.unwrap(), "clip {i}");
    }
}
