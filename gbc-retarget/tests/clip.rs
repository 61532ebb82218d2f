//! `MotionClip` validation: errors name the source and the field.

use std::path::PathBuf;

use gbc_retarget::RetargetError;
use gbc_retarget::human::skeleton::NUM_JOINTS;
use gbc_retarget::motion::MotionClip;
use glam::DVec3;

fn clip() -> MotionClip {
    MotionClip {
        name: "test".into(),
        source: Some(PathBuf::from("/data/clip.npz")),
        fps: 30.0,
        root_translation: vec![DVec3::ZERO; 3],
        rotations: vec![[DVec3::ZERO; NUM_JOINTS]; 3],
        has_hands: false,
        betas: None,
        gender: None,
    }
}

#[test]
fn validation() {
    clip().validate().unwrap();
    assert_eq!(clip().duration(), 2.0 / 30.0);
    for fps in [0.0, -30.0, f64::NAN, f64::INFINITY] {
        let mut c = clip();
        c.fps = fps;
        let e = c.validate().unwrap_err();
        assert!(matches!(e, RetargetError::BadFps { .. }));
        assert!(e.to_string().contains("/data/clip.npz") && e.to_string().contains("fps"));
    }
    let mut c = clip();
    c.rotations[2][17].y = f64::NAN;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("rotations") && e.contains("frame 2"), "{e}");
    let mut c = clip();
    c.root_translation[1].z = f64::NEG_INFINITY;
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.contains("root_translation") && e.contains("frame 1"),
        "{e}"
    );
    let mut c = clip();
    c.rotations.clear();
    c.root_translation.clear();
    assert!(matches!(c.validate(), Err(RetargetError::NoFrames { .. })));
    let mut c = clip();
    c.root_translation.pop();
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.contains("root_translation") && e.contains("2 frames"),
        "{e}"
    );
    let mut c = clip();
    c.source = None;
    c.betas = Some(vec![0.0, f64::NAN]);
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("<clip test>") && e.contains("betas"), "{e}");
}
