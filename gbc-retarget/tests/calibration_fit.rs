//! Shape calibration on the shipped robots.
use std::path::PathBuf;

use gbc_core::robot::description::load_robot;
use gbc_retarget::calibration::{CalibrationConfig, calibrate};

fn robot_toml(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/robots"))
        .join(name)
        .join("robot.toml")
}

#[test]
fn calibration_beats_paper_h1_2_and_g1() {
    for (name, max_cm, mean_cm) in [("h1_2", 1.73, 0.86), ("g1", 1.06, 0.44)] {
        let robot = load_robot(&robot_toml(name)).unwrap();
        let cal = calibrate(&robot, &CalibrationConfig::default()).unwrap();
        eprintln!("{name}: {cal:?}");
        assert!(
            cal.max_error * 100.0 < max_cm,
            "{name}: max {}",
            cal.max_error
        );
        assert!(
            cal.mean_error * 100.0 < mean_cm,
            "{name}: mean {}",
            cal.mean_error
        );
    }
}
