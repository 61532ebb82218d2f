//! The end-to-end `retarget` pipeline on a small folder: good clips become a loadable dataset
//! (clips + mirrors + manifest + report + plots), bad clips (NaN, too short, unreadable) are
//! reported with their reason and leave no file, and a second run resumes without redoing.
//! The IK network is untrained (the pipeline's plumbing does not depend on its weights) and the
//! calibration neutral, so the test needs no training.

mod common;

use std::path::Path;

use gbc_core::reference::ReferenceDataset;
use gbc_core::robot::load_robot;
use gbc_retarget::convert::ConvertConfig;
use gbc_retarget::convert::pipeline::{RunSpec, run};
use gbc_retarget::ik::train::{IkConfig, IkModel};
use gbc_retarget::motion::amass::write_amass;
use gbc_retarget::motion::library;

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

#[test]
fn pipeline_converts_reports_failures_and_resumes() {
    let robot = load_robot(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/h1_2/robot.toml"
    )))
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let (inputs, out) = (tmp.path().join("in"), tmp.path().join("out"));
    std::fs::create_dir_all(inputs.join("sub")).unwrap();

    // Good: 3 s of two library clips (one in a subfolder). Too short: 5 frames.
    for (name, frames, file) in [
        ("walk", 90, "walk.npz"),
        ("squat", 90, "sub/squat.npz"),
        ("idle", 5, "short.npz"),
    ] {
        let mut c = library::generate(name).unwrap();
        c.rotations.truncate(frames);
        c.root_translation.truncate(frames);
        write_amass(&c, inputs.join(file)).unwrap();
    }
    // NaN: the CMU clip cut to 100 frames with one value not a number.
    let bvh = std::fs::read_to_string(format!("{SHARED}/mocap/cmu/131_01.bvh")).unwrap();
    let (head, motion) = bvh.split_once("MOTION").unwrap();
    let mut lines: Vec<String> = motion.lines().map(String::from).collect();
    let first = lines
        .iter()
        .position(|l| l.starts_with("Frame Time"))
        .unwrap()
        + 1;
    lines.truncate(first + 100);
    lines[first + 50] = lines[first + 50].replacen("0.0000", "nan", 1);
    let frames = lines.iter().position(|l| l.starts_with("Frames:")).unwrap();
    lines[frames] = "Frames: 100".into();
    std::fs::write(
        inputs.join("nan.bvh"),
        format!("{head}MOTION{}\n", lines.join("\n")),
    )
    .unwrap();
    // Unreadable.
    std::fs::write(inputs.join("broken.npz"), b"not a zip").unwrap();

    // An untrained network with a neutral calibration, saved as the checkpoint to use.
    tch::manual_seed(0);
    let cal = common::neutral_calibration(&robot, 1.0);
    let ckpt = tmp.path().join("ik.safetensors");
    IkModel::new(&robot, cal, IkConfig::default())
        .save(&ckpt)
        .unwrap();

    let input = inputs.to_string_lossy().to_string();
    let convert = ConvertConfig::default();
    let ik = IkConfig::default();
    let spec = RunSpec {
        robot: &robot,
        calibration: &Default::default(),
        ik: &ik,
        convert: &convert,
        cache: &tmp.path().join("cache"),
        checkpoint: Some(&ckpt),
        input: &input,
        output: &out,
    };
    let report = run(&spec).unwrap();
    let s = &report.summary;
    assert_eq!((s.clips, s.converted, s.failed, s.resumed), (5, 2, 3, 0));
    let reason = |name: &str| {
        let o = report.clips.iter().find(|o| o.name == name).unwrap();
        assert!(o.files.is_empty() && o.report.is_none(), "{name}");
        o.error.clone().unwrap()
    };
    assert!(
        reason("short").contains("need at least"),
        "{}",
        reason("short")
    );
    let nan = reason("nan");
    assert!(
        nan.contains("nan.bvh") && nan.to_lowercase().contains("finite"),
        "{nan}"
    );
    assert!(
        reason("broken").contains("broken.npz"),
        "{}",
        reason("broken")
    );

    let ds = ReferenceDataset::load(&out).unwrap();
    let mut names: Vec<&str> = ds.clips.iter().map(|c| c.name.as_str()).collect();
    names.sort();
    assert_eq!(
        names,
        ["sub__squat", "sub__squat_mirror", "walk", "walk_mirror"]
    );
    for c in &ds.clips {
        // 3 s at 30 fps resampled to 50 fps, ground-aligned (no foot below z = 0 by construction).
        assert_eq!(c.num_frames, 149);
        assert!((c.fps - 50.0).abs() < 1e-6);
    }
    let walk = report.clips.iter().find(|o| o.name == "walk").unwrap();
    let r = walk.report.as_ref().unwrap();
    assert_eq!((r.source_frames, r.frames), (90, 149));
    assert!(r.ee_error_mean_m.is_finite() && r.ee_error_mean_m > 0.0);
    assert!(out.join("plots/walk.png").is_file() && out.join("report.json").is_file());
    // Only whole files: the clips, their mirrors, the manifest and the report.
    let mut files: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    files.sort();
    assert_eq!(
        files,
        [
            "manifest.json",
            "plots",
            "report.json",
            "sub__squat.safetensors",
            "sub__squat_mirror.safetensors",
            "walk.safetensors",
            "walk_mirror.safetensors"
        ]
    );

    // Second run: the good clips are resumed, the bad ones fail again.
    let before = std::fs::metadata(out.join("walk.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    let again = run(&spec).unwrap();
    let s = &again.summary;
    assert_eq!((s.converted, s.resumed, s.failed), (0, 2, 3));
    let after = std::fs::metadata(out.join("walk.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after, "a finished clip was rewritten");
    // The resumed clips keep their report from the first run.
    let walk = again.clips.iter().find(|o| o.name == "walk").unwrap();
    assert_eq!(walk.report.as_ref().unwrap().frames, 149);
    assert!((again.summary.motion_s - report.summary.motion_s).abs() < 1e-9);
}
