//! Fixed-base PD tracking against the MuJoCo fixtures (`shared/fixtures/dynamics`): 5 ms step,
//! 1 substep, 2 s. MuJoCo implicitfast at 5 ms gets 1.55e-3 (H1-2) / 1.84e-3 (G1) rad RMS.

mod physics_common;

use gbc_core::robot::urdf::load_urdf;
use gbc_envs::physics::fidelity::replay_fixture;
use physics_common::shared;

fn check(urdf: &str, fixture: &str, bound: f64) {
    let model = load_urdf(&shared().join(urdf)).unwrap();
    let r = replay_fixture(&model, &shared().join(fixture), 0.005, 1, 2.0).unwrap();
    eprintln!("{fixture}: {r:?}");
    assert_eq!(r.samples, 201);
    assert!(r.rms_rad <= bound, "RMS {} rad > {bound}", r.rms_rad);
    assert!(r.max_abs_rad < 10.0 * bound, "max {} rad", r.max_abs_rad);
}

#[test]
fn h1_2_tracks_the_mujoco_fixture() {
    check(
        "robots/unitree_h1_2/h1_2_handless.urdf",
        "fixtures/dynamics/h1_2_fixed_base_pd.json",
        3.1e-3,
    );
}

#[test]
fn g1_tracks_the_mujoco_fixture() {
    check(
        "robots/unitree_g1/g1_29dof_rev_1_0.urdf",
        "fixtures/dynamics/g1_fixed_base_pd.json",
        3.7e-3,
    );
}
