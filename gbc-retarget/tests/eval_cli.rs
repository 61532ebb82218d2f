//! `retarget eval`: the error table of a checkpoint on a motion input, with the per-frame
//! optimisation floor, the refined answer (`convert.refine`) and the jitter of each. The network is untrained and the
//! calibration neutral: the figures' plumbing does not depend on the weights.

mod common;

use std::path::Path;
use std::process::Command;

use gbc_core::robot::load_robot;
use gbc_retarget::ik::train::{IkConfig, IkModel};

#[test]
fn eval_prints_errors_floor_and_jitter() {
    let toml = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/g1/robot.toml"
    ));
    let robot = load_robot(toml).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    tch::manual_seed(0);
    let cal = common::neutral_calibration(&robot, 1.0);
    // A small evaluation set: 2,000 random poses instead of 12,000.
    let mut cfg = IkConfig::default();
    cfg.train.random_poses = 2000;
    let ckpt = tmp.path().join("ik.safetensors");
    IkModel::new(&robot, cal, cfg).save(&ckpt).unwrap();
    let eval = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_retarget"))
            .arg(format!("robot={}", toml.display()))
            .arg("eval")
            .arg("threads=1")
            .arg("input=library:idle")
            .arg(format!("checkpoint={}", ckpt.display()))
            .args(extra)
            .env("OMP_WAIT_POLICY", "PASSIVE")
            .output()
            .unwrap()
    };
    let out = eval(&["floor=true", "floor_iterations=40"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let t: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let f = |k: &str, s: &str| {
        t[k][s]
            .as_f64()
            .unwrap_or_else(|| panic!("{k}.{s}: {text}"))
    };
    for split in [
        "train",
        "val",
        "test",
        "val_floor",
        "test_floor",
        "val_refined",
        "test_refined",
    ] {
        assert!(
            f(split, "median") > 0.0 && f(split, "median") <= f(split, "max"),
            "{split}"
        );
    }
    // 40 Adam steps from the untrained network's answer already fit far better than it, and
    // one Gauss-Newton step does better than the answer.
    assert!(f("test_floor", "mean") < 0.5 * f("test", "mean"), "{text}");
    assert!(f("test_refined", "mean") < f("test", "mean"), "{text}");
    for k in [
        "test_accel_rms_rad_s2",
        "test_floor_accel_rms_rad_s2",
        "test_refined_accel_rms_rad_s2",
        "test_input_accel_rms_rad_s2",
    ] {
        let v = t[k].as_f64().unwrap_or_else(|| panic!("{k}: {text}"));
        assert!(v.is_finite() && v >= 0.0, "{k} {v}");
    }
    assert_eq!(
        t["test_mean_per_link"].as_object().unwrap().len(),
        4,
        "{text}"
    );

    assert_eq!(
        t["test_refined_mean_per_link"].as_object().unwrap().len(),
        4
    );

    // Without the refinement, no refined figures; a misspelt refine key is refused by name.
    let out = eval(&["convert.refine.iterations=0"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let t: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert!(
        t.get("test_refined").is_none() && t.get("test").is_some(),
        "{text}"
    );
    let out = eval(&["convert.refine.proximl=1e-3"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("proximl") && err.contains("proximal"), "{err}");

    // A bad iteration count: an error naming the argument, no table.
    let out = eval(&["floor=true", "floor_iterations=many"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("floor_iterations"), "{err}");
}
