//! The MuJoCo backend behind the physics trait: analytic free-body response to external
//! wrenches, exact reset, thread-count independence, and a user MJCF matched by name (the
//! standing test runs on every backend in `backend_conformance.rs`).
#![cfg(feature = "mujoco")]

use gbc_core::physics::{BaseMode, DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::mjcf::{self, MjcfBase, MjcfCollisions, MjcfOptions};
use gbc_core::robot::{UrdfOptions, load_robot, load_urdf_str, load_urdf_with};
use gbc_envs::physics::mujoco::MujocoBackend;
use std::path::{Path, PathBuf};

fn workspace() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// One box link, 2 kg, diagonal inertia (0.1, 0.2, 0.3), CoM offset from the link frame.
const BOX_URDF: &str = r#"<robot name="box">
  <link name="body"><inertial><origin xyz="0.1 0 0"/><mass value="2"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>
    <collision><geometry><box size="0.2 0.2 0.2"/></geometry></collision></link>
</robot>"#;

#[test]
fn free_body_under_an_external_wrench_follows_newton_euler() {
    let model = load_urdf_str(BOX_URDF, Path::new("."), Path::new("box.urdf")).unwrap();
    let options = PhysicsOptions {
        dt: 0.001,
        decimation: 10,
        ground: None,
        gravity: [0.0; 3],
        ..Default::default()
    };
    let mut sim = MujocoBackend::build(&model, &[], &options, 1).unwrap();
    let mut comps = sim.new_components();
    comps.external.force.copy_from_slice(&[4.0, 0.0, -2.0]);
    sim.step(&mut comps);
    // 10 ms at F = (4, 0, -2) N on 2 kg: v_com = F t / m. No torque, the body does not spin,
    // so the link origin moves with the CoM.
    let t = 0.01f64;
    let v: Vec<f64> = comps.root.lin_vel_w.iter().map(|&x| x as f64).collect();
    assert!((v[0] - 4.0 * t / 2.0).abs() < 1e-6, "{v:?}");
    assert!((v[2] + 2.0 * t / 2.0).abs() < 1e-6, "{v:?}");
    // x(t) = F t^2 / (2m) up to the first-order integrator: within one step's worth.
    let x = comps.root.pos_w[0] as f64;
    assert!((x - 4.0 * t * t / 4.0).abs() < 4.0 * t * 0.001 / 2.0, "{x}");
    // A torque about z alone: omega_z = tau t / Izz (principal axes, no gyroscopic term).
    let state = RobotStateBatch::repeat(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &[]);
    sim.reset_worlds(&[0], &state, &mut comps).unwrap();
    comps.external.force.fill(0.0);
    comps.external.torque.copy_from_slice(&[0.0, 0.0, 0.6]);
    sim.step(&mut comps);
    let w = comps.root.ang_vel_w[2] as f64;
    assert!((w - 0.6 * t / 0.3).abs() < 1e-6, "{w}");
}

fn h1_2() -> gbc_core::robot::Robot {
    load_robot(&workspace().join("assets/robots/h1_2/robot.toml")).unwrap()
}

/// Control at 20 ms; physics at 1.25 ms (4 substeps of the 5 ms step). MuJoCo treats the
/// stiffness term of the kp = 1000 leg servos explicitly (implicitfast makes only the damping
/// implicit): measured here, H1-2 topples after ~1.5 s at 5 ms and at 2.5 ms, and stands at
/// 1.25 ms.
fn standing_options(r: &gbc_core::robot::Robot) -> PhysicsOptions {
    PhysicsOptions {
        dt: 0.005,
        decimation: 4,
        substeps: 4,
        feet: r.resolved.feet.clone(),
        torso_link: r.resolved.torso_link,
        ..Default::default()
    }
}

fn standing_state(r: &gbc_core::robot::Robot, k: usize) -> RobotStateBatch {
    let q0: Vec<f32> = r.resolved.q0.iter().map(|&x| x as f32).collect();
    RobotStateBatch::repeat(
        k,
        [0.0, 0.0, r.resolved.default_root_height as f32],
        [1.0, 0.0, 0.0, 0.0],
        &q0,
    )
}

/// Two worlds: world 1 is run, reset, and must then reproduce world 0's fresh trajectory bit
/// for bit; world results do not depend on the rayon thread count either.
#[test]
fn reset_is_exact_and_threads_do_not_matter() {
    let r = h1_2();
    let drives = DofDrive::from_description(&r.resolved);
    let options = standing_options(&r);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut sim = MujocoBackend::build(&r.model, &drives, &options, 2).unwrap();
            let mut comps = sim.new_components();
            let state = standing_state(&r, 2);
            sim.reset_worlds(&[0, 1], &state, &mut comps).unwrap();
            let q0: Vec<f32> = r.resolved.q0.iter().map(|&x| x as f32).collect();
            let d = q0.len();
            comps.targets.pos = q0.repeat(2);
            // Disturb world 1, then reset it to the same state as world 0.
            comps.external.force[0] = 300.0;
            for _ in 0..20 {
                sim.step(&mut comps);
            }
            comps.external.force.fill(0.0);
            let one = RobotStateBatch::repeat(
                1,
                [0.0, 0.0, r.resolved.default_root_height as f32],
                [1.0, 0.0, 0.0, 0.0],
                &q0,
            );
            sim.reset_worlds(&[0, 1], &standing_state(&r, 2), &mut comps)
                .unwrap();
            // Only world 1 gets history beyond this point before its second reset.
            for _ in 0..7 {
                sim.step(&mut comps);
            }
            sim.reset_worlds(&[1], &one, &mut comps).unwrap();
            sim.reset_worlds(&[0], &one, &mut comps).unwrap();
            for _ in 0..30 {
                sim.step(&mut comps);
            }
            let w0 = comps.joints.pos[..d].to_vec();
            let w1 = comps.joints.pos[d..].to_vec();
            assert_eq!(w0, w1, "reset is not exact");
            assert_eq!(comps.root.pos_w[..3], comps.root.pos_w[3..]);
            comps.joints.pos.clone()
        })
    };
    assert_eq!(run(1), run(2));
}

/// A user MJCF: the exported model with plain `<motor>` actuators instead of the PD ones. The
/// backend matches joints and bodies by name, rewrites the motors to the drives' PD law and
/// must then reproduce the exported model's trajectory exactly.
#[test]
fn user_mjcf_is_matched_by_name_and_gets_the_pd_actuators() {
    let urdf = workspace().join("../shared/robots/unitree_g1/g1_29dof_rev_1_0.urdf");
    let model = load_urdf_with(&urdf, &UrdfOptions::kinematics_only()).unwrap();
    let drives = DofDrive::uniform(&model, 80.0, 3.0);
    let options = PhysicsOptions {
        dt: 0.005,
        decimation: 2,
        base: BaseMode::Fixed {
            pos: [0.0, 0.0, 1.0],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
        ground: None,
        gravity: [0.0; 3],
        ..Default::default()
    };
    let opts = MjcfOptions {
        drives: None,
        base: MjcfBase::Fixed {
            pos: [0.0, 0.0, 1.0],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
        ground_friction: None,
        collisions: MjcfCollisions::None,
        timestep: 0.01, // overridden by the options
        ..gbc_envs::physics::mujoco::mjcf_options(&options, &drives)
    };
    let mut xml = mjcf::to_mjcf(&model, &opts).unwrap();
    // Motors in reverse order: the match must go by joint, not by position.
    let motors: String = model
        .dof_names()
        .iter()
        .rev()
        .map(|n| format!("    <motor name=\"m_{n}\" joint=\"{n}\" gear=\"3\"/>\n"))
        .collect();
    xml = xml.replace(
        "</mujoco>",
        &format!("  <actuator>\n{motors}  </actuator>\n</mujoco>"),
    );
    let mut user = MujocoBackend::from_mjcf_str(&xml, &model, &drives, &options, 1).unwrap();
    let mut exported = MujocoBackend::build(&model, &drives, &options, 1).unwrap();
    let (mut cu, mut ce) = (user.new_components(), exported.new_components());
    let target: Vec<f32> = (0..model.num_dofs())
        .map(|i| 0.1 * ((i % 5) as f32 - 2.0))
        .collect();
    cu.targets.pos.copy_from_slice(&target);
    ce.targets.pos.copy_from_slice(&target);
    for _ in 0..100 {
        user.step(&mut cu);
        exported.step(&mut ce);
    }
    assert_eq!(cu.joints.pos, ce.joints.pos);
    assert_eq!(cu.joints.applied_torque, ce.joints.applied_torque);
    // And it moved towards the target (from up to 0.2 rad away).
    let err: f32 = cu
        .joints
        .pos
        .iter()
        .zip(&target)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(err < 0.05, "{err}");
    // A user model missing a joint is an error naming it.
    let broken = xml
        .replace("<joint name=\"left_knee_joint\"", "<joint name=\"renamed\"")
        .replace("joint=\"left_knee_joint\"", "joint=\"renamed\"");
    let e = MujocoBackend::from_mjcf_str(&broken, &model, &drives, &options, 1)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("left_knee_joint"), "{e}");
}
