//! Domain randomization's payload may be negative (Isaac Lab's `add_mass` over [-5, 5] kg): both
//! backends must then simulate the lighter body, and refuse a payload that leaves no mass.
#![cfg(feature = "mujoco")]

use gbc_core::physics::{PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::load_urdf_str;
use gbc_envs::physics::RapierBackend;
use gbc_envs::physics::mujoco::MujocoBackend;
use std::path::Path;

/// A 2 kg box with a 0.5 kg block welded at its centre (2.5 kg, CoM at the root origin).
const BOX_URDF: &str = r#"<robot name="box">
  <link name="body"><inertial><origin xyz="0 0 0"/><mass value="2"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>
    <collision><geometry><box size="0.2 0.2 0.2"/></geometry></collision></link>
  <link name="block"><inertial><origin xyz="0 0 0"/><mass value="0.5"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="weld" type="fixed"><parent link="body"/><child link="block"/></joint>
</robot>"#;

/// Root x velocity after 10 ms of a 3 N push with `payload` added to the 2.5 kg robot's root.
fn push<B: PhysicsBackend>(payload: f32) -> gbc_core::Result<f64> {
    let model = load_urdf_str(BOX_URDF, Path::new("."), Path::new("box.urdf"))?;
    let options = PhysicsOptions {
        dt: 0.001,
        decimation: 10,
        ground: None,
        gravity: [0.0; 3],
        torso_link: Some(0),
        ..Default::default()
    };
    let mut sim = B::build(&model, &[], &options, 1)?;
    let mut c = sim.new_components();
    c.params.payload[0] = payload;
    let state = RobotStateBatch::repeat(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &[]);
    sim.reset_worlds(&[0], &state, &mut c)?;
    c.external.force[0] = 3.0;
    sim.step(&mut c);
    Ok(c.root.lin_vel_w[0] as f64)
}

#[test]
fn negative_payload_lightens_the_body_in_both_backends() {
    // v = F t / (m + payload) = 3 * 0.01 / 2.0.
    for v in [
        push::<MujocoBackend>(-0.5).unwrap(),
        push::<RapierBackend>(-0.5).unwrap(),
    ] {
        assert!((v - 0.015).abs() < 1e-5, "{v}");
    }
    let e = push::<MujocoBackend>(-2.5).err().unwrap().to_string();
    assert!(e.contains("payload") && e.contains("-2.5"), "{e}");
}
