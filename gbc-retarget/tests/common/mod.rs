#![allow(dead_code)] // Each test binary uses a subset of the helpers.
//! Helpers shared by the IK test binaries.
use std::path::PathBuf;

use gbc_core::robot::description::{Robot, load_robot};
use gbc_retarget::calibration::{Calibration, CalibrationConfig, calibrate};
use gbc_retarget::ik::train::IkConfig;
use tch::{Kind, Tensor};

/// A robot of `assets/robots` by name.
pub fn robot(name: &str) -> Robot {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/robots"))
        .join(name)
        .join("robot.toml");
    load_robot(&p).unwrap()
}

/// Every element of `t` as f64, row-major.
pub fn flat(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

/// A shape calibration with 300 iterations (enough for the tests, fast).
pub fn quick_cal(r: &Robot) -> Calibration {
    calibrate(
        r,
        &CalibrationConfig {
            iterations: 300,
            ..Default::default()
        },
    )
    .unwrap()
}

/// The skeleton's default offsets at global scale `alpha`, with no fit behind them: for tests
/// whose plumbing does not depend on the calibration.
pub fn neutral_calibration(r: &Robot, alpha: f64) -> Calibration {
    use gbc_retarget::human::skeleton::{HumanSkeleton, NUM_SEGMENTS};
    Calibration {
        robot: r.desc.name.clone(),
        alpha,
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
    }
}

/// The default IK config cut to a short training run: `steps` steps of 64 poses, the first
/// `warmup_steps` warming up, on the library at `clip_stride` plus `random_poses` random
/// poses, evaluated only at the end.
pub fn short_training(
    steps: usize,
    warmup_steps: usize,
    random_poses: i64,
    clip_stride: usize,
) -> IkConfig {
    let mut cfg = IkConfig::default();
    cfg.train.steps = steps;
    cfg.train.batch_size = 64;
    cfg.train.random_poses = random_poses;
    cfg.train.clip_stride = clip_stride;
    cfg.train.eval_every = 0;
    cfg.train.warmup_steps = warmup_steps;
    cfg
}
