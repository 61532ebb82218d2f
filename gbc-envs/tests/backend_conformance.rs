//! The physics bars of the physics issue, run by the same code on every backend (rapier always,
//! MuJoCo with the `mujoco` feature):
//!
//! - fixed-base PD tracking against `shared/fixtures/dynamics` (5 ms step, 1 substep, 2 s);
//!   the bar for this project's backend is twice MuJoCo's own error at 5 ms (the fixture's
//!   `implicitfast_dt5e-3_actuator_pd` row: 1.55e-3 rad H1-2, 1.84e-3 rad G1), and our MuJoCo
//!   backend must land within 10 % of that row;
//! - standing: the floating robot (the project's primitive-collider model from `robot.toml`,
//!   the one the environments simulate) in its default pose on the ground, PD holding that pose
//!   for 20 s: root height within 3 cm of the start, feet sliding under 1 cm, both feet carrying
//!   the weight.
//!
//! Gains for standing: `gbc_envs::physics::standing_drives` (load-bearing joints at kp = 1000,
//! kd = 20, the MuJoCo reference bench's servos; the arms keep robot.toml's).

mod physics_common;

use gbc_core::components::Components;
use gbc_core::physics::{PhysicsOptions, RobotStateBatch};
use gbc_core::robot::{Robot, UrdfOptions, load_robot, load_urdf_with};
use gbc_envs::env::BackendKind;
use gbc_envs::physics::fidelity::replay_fixture;
use gbc_envs::physics::{build_backend, standing_drives};
use physics_common::shared;
use std::path::PathBuf;

fn workspace() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// `(fixture key, URDF under shared/)`.
fn fixture_robot(key: &str) -> (PathBuf, PathBuf) {
    let urdf = match key {
        "h1_2" => "robots/unitree_h1_2/h1_2_handless.urdf",
        "g1" => "robots/unitree_g1/g1_29dof_rev_1_0.urdf",
        _ => unreachable!("no fixture for {key}"),
    };
    (
        shared().join(format!("fixtures/dynamics/{key}_fixed_base_pd.json")),
        shared().join(urdf),
    )
}

/// MuJoCo's own RMS error at 5 ms with the PD as an implicit actuator, from the fixture.
fn mujoco_reference_rms(fixture: &std::path::Path) -> f64 {
    let text = std::fs::read_to_string(fixture).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["integrator_checks"]["implicitfast_dt5e-3_actuator_pd"]["rms_q_rad"]
        .as_f64()
        .expect("fixture row implicitfast_dt5e-3_actuator_pd")
}

fn tracks_the_fixture(backend: BackendKind, key: &str) {
    let (fixture, urdf) = fixture_robot(key);
    let model = load_urdf_with(&urdf, &UrdfOptions::kinematics_only()).unwrap();
    let r = replay_fixture(backend, &model, &fixture, 0.005, 1, 2.0).unwrap();
    let mujoco = mujoco_reference_rms(&fixture);
    let bound = match backend {
        BackendKind::Rapier => 2.0 * mujoco,
        BackendKind::Mujoco => 1.1 * mujoco,
    };
    eprintln!(
        "{key} {backend:?}: RMS {:.3e} rad (bar {bound:.3e}; MuJoCo's row {mujoco:.3e}), max {:.3e} rad",
        r.rms_rad, r.max_abs_rad
    );
    assert_eq!(r.samples, 201);
    assert!(r.rms_rad <= bound, "RMS {} rad > {bound}", r.rms_rad);
    assert!(r.max_abs_rad < 10.0 * bound, "max {} rad", r.max_abs_rad);
}

/// Each engine at the setting where it stands (the physics issue compares speed at those):
/// rapier's implicit-damping multibody at one 5 ms step; MuJoCo treats the kp = 1000 stiffness
/// explicitly (implicitfast makes only the damping implicit) and needs 4 substeps of 1.25 ms
/// (measured: at 5 ms and 2.5 ms H1-2 topples after ~1.5 s).
fn standing_options(backend: BackendKind, r: &Robot) -> PhysicsOptions {
    PhysicsOptions {
        substeps: match backend {
            BackendKind::Rapier => 1,
            BackendKind::Mujoco => 4,
        },
        feet: r.resolved.feet.clone(),
        torso_link: r.resolved.torso_link,
        ..Default::default()
    }
}

fn stands_for_20_s(backend: BackendKind, robot: &str) {
    let r = load_robot(&workspace().join(format!("assets/robots/{robot}/robot.toml"))).unwrap();
    let options = standing_options(backend, &r);
    let mut sim = build_backend(
        backend,
        &r.model,
        &standing_drives(&r.resolved, &r.model),
        &options,
        1,
    )
    .unwrap()
    .expect("backend compiled in");
    let mut c = sim.new_components();
    let q0: Vec<f32> = r.resolved.q0.iter().map(|&x| x as f32).collect();
    let h0 = r.resolved.default_root_height;
    let start = RobotStateBatch::repeat(1, [0.0, 0.0, h0 as f32], [1.0, 0.0, 0.0, 0.0], &q0);
    sim.reset_worlds(&[0], &start, &mut c).unwrap();
    c.targets.pos.copy_from_slice(&q0);
    let feet = r.resolved.feet.clone();
    let foot_xy = |c: &Components, f: usize| [c.links.pos_w[3 * f], c.links.pos_w[3 * f + 1]];
    let feet0: Vec<[f32; 2]> = feet.iter().map(|&f| foot_xy(&c, f)).collect();
    let steps = (20.0 / options.control_dt()).round() as usize;
    let last_second = (1.0 / options.control_dt()).round() as usize;
    let (mut max_dz, mut max_slide, mut feet_force) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..steps {
        sim.step(&mut c);
        assert_eq!(c.invalid[0], 0, "world flagged invalid at step {k}");
        max_dz = max_dz.max((c.root.pos_w[2] as f64 - h0).abs());
        for (i, &f) in feet.iter().enumerate() {
            let p = foot_xy(&c, f);
            let s = ((p[0] - feet0[i][0]).powi(2) + (p[1] - feet0[i][1]).powi(2)).sqrt();
            max_slide = max_slide.max(s as f64);
        }
        if k + last_second >= steps {
            let f: f32 = feet.iter().map(|&f| c.contacts.force_norm[f]).sum();
            feet_force += f as f64 / last_second as f64;
        }
    }
    let weight = r.model.total_mass() * 9.81;
    eprintln!(
        "{robot} {backend:?} standing 20 s: max |root z - {h0}| {:.2} cm, max foot slide {:.2} mm, feet carry {:.0} of {weight:.0} N",
        100.0 * max_dz,
        1000.0 * max_slide,
        feet_force
    );
    assert!(max_dz < 0.03, "root height moved {max_dz} m");
    assert!(max_slide < 0.01, "feet slid {max_slide} m");
    assert!(
        c.contacts.foot_contact.iter().all(|&f| f == 1),
        "both feet in contact: {:?}",
        c.contacts.foot_contact
    );
    // Standing still, the feet carry the weight (both engines measured within 1 %).
    assert!(
        (feet_force - weight).abs() < 0.05 * weight,
        "feet carry {feet_force} N of {weight} N"
    );
}

/// One test per (check, robot, backend); the MuJoCo ones exist with the `mujoco` feature.
macro_rules! per_backend {
    ($($name:ident => $body:expr;)*) => {
        mod rapier {
            use super::*;
            $(#[test] fn $name() { let b = BackendKind::Rapier; ($body)(b) })*
        }
        #[cfg(feature = "mujoco")]
        mod mujoco {
            use super::*;
            $(#[test] fn $name() { let b = BackendKind::Mujoco; ($body)(b) })*
        }
    };
}

per_backend! {
    h1_2_tracks_the_dynamics_fixture => |b| tracks_the_fixture(b, "h1_2");
    g1_tracks_the_dynamics_fixture => |b| tracks_the_fixture(b, "g1");
    h1_2_stands_for_20_s => |b| stands_for_20_s(b, "h1_2");
    g1_stands_for_20_s => |b| stands_for_20_s(b, "g1");
}
