//! Known answers on hand-built models: pendulum, free fall, a box resting on the ground,
//! external forces.

mod physics_common;

use gbc_core::physics::{BaseMode, DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_envs::physics::RapierBackend;
use glam::{Quat, Vec3};
use physics_common::*;

fn fixed_at_origin() -> BaseMode {
    BaseMode::Fixed {
        pos: [0.0, 0.0, 2.0],
        quat: [1.0, 0.0, 0.0, 0.0],
    }
}

fn no_drive(n: usize) -> Vec<DofDrive> {
    vec![
        DofDrive {
            stiffness: 0.0,
            damping: 0.0,
            effort_limit: f64::INFINITY,
            armature: 0.0,
            friction: 0.0
        };
        n
    ]
}

/// theta'' = -(m g l / I) sin(theta), integrated with RK4 at 1e-5 s (the exact solution to ~1e-9).
fn pendulum_reference(theta0: f64, w2: f64, t_end: f64) -> f64 {
    let h = 1e-5;
    let f = |th: f64, om: f64| (om, -w2 * th.sin());
    let (mut th, mut om) = (theta0, 0.0);
    let n = (t_end / h).round() as usize;
    for _ in 0..n {
        let (k1a, k1b) = f(th, om);
        let (k2a, k2b) = f(th + 0.5 * h * k1a, om + 0.5 * h * k1b);
        let (k3a, k3b) = f(th + 0.5 * h * k2a, om + 0.5 * h * k2b);
        let (k4a, k4b) = f(th + h * k3a, om + h * k3b);
        th += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a);
        om += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b);
    }
    th
}

#[test]
fn pendulum_matches_the_nonlinear_ode() {
    let (m, l, i_cm) = (2.0, 0.5, 1e-3);
    let model = pendulum(m, l, i_cm);
    let opts = PhysicsOptions {
        dt: 0.001,
        decimation: 10,
        base: fixed_at_origin(),
        ground: None,
        joint_limits: false,
        ..Default::default()
    };
    let mut sim = RapierBackend::build(&model, &no_drive(1), &opts, 1).unwrap();
    let mut c = sim.new_components();
    let theta0 = 1.0f32;
    sim.reset_worlds(
        &[0],
        &RobotStateBatch::repeat(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &[theta0]),
        &mut c,
    )
    .unwrap();
    let w2 = m * 9.81 * l / (i_cm + m * l * l);
    let mut max_err = 0.0f64;
    for k in 1..=200 {
        sim.step(&mut c);
        let t = k as f64 * 0.01;
        let reference = pendulum_reference(theta0 as f64, w2, t);
        max_err = max_err.max((c.joints.pos[0] as f64 - reference).abs());
    }
    // Period ~1.5 s: 2 s covers more than one swing. First-order scheme at 1 ms.
    assert!(max_err < 1.5e-2, "pendulum max error {max_err} rad");
    // Bob position from the link pose: pivot at (0, 0, 2), bob frame = pivot frame.
    let th = c.joints.pos[0];
    let q = Quat::from_xyzw(
        c.links.quat_w[5],
        c.links.quat_w[6],
        c.links.quat_w[7],
        c.links.quat_w[4],
    );
    let bob = Vec3::from_slice(&c.links.pos_w[3..6]) + q * Vec3::new(0.0, 0.0, -0.5);
    let expected = Vec3::new(-0.5 * th.sin(), 0.0, 2.0 - 0.5 * th.cos());
    assert!(
        (bob - expected).length() < 1e-4,
        "bob {bob} expected {expected}"
    );
}

#[test]
fn free_fall_follows_the_parabola_and_spin_is_conserved() {
    // CoM offset from the root frame and a spin about a principal axis: exercises the root
    // frame / CoM bookkeeping.
    let mut model = free_box(3.0, [0.1, 0.2, 0.3]);
    model.links[0].inertial.origin.translation = glam::DVec3::new(0.05, -0.02, 0.1);
    let opts = PhysicsOptions {
        ground: None,
        ..Default::default()
    };
    let dt = opts.dt as f32;
    let mut sim = RapierBackend::build(&model, &[], &opts, 1).unwrap();
    let mut c = sim.new_components();
    let (v0, w0) = (Vec3::new(1.0, -0.5, 2.0), Vec3::new(0.0, 0.0, 3.0));
    let com_local = Vec3::new(0.05, -0.02, 0.1);
    // Give the CoM velocity v0: origin velocity = v0 - w x (R c).
    let origin_vel = v0 - w0.cross(com_local);
    let mut st = RobotStateBatch::repeat(1, [0.0, 0.0, 10.0], [1.0, 0.0, 0.0, 0.0], &[]);
    st.root_lin_vel = origin_vel.to_array().to_vec();
    st.root_ang_vel = w0.to_array().to_vec();
    sim.reset_worlds(&[0], &st, &mut c).unwrap();
    let com0 = Vec3::new(0.0, 0.0, 10.0) + com_local;
    let g = Vec3::new(0.0, 0.0, -9.81);
    for k in 1..=50usize {
        sim.step(&mut c);
        let n = (4 * k) as f32;
        let t = n * dt;
        let q = Quat::from_xyzw(
            c.root.quat_w[1],
            c.root.quat_w[2],
            c.root.quat_w[3],
            c.root.quat_w[0],
        );
        let com = Vec3::from_slice(&c.root.pos_w) + q * com_local;
        // Symplectic Euler closed form: x_n = x0 + v0 n dt + g dt^2 n (n + 1) / 2.
        let discrete = com0 + v0 * t + g * (dt * dt * n * (n + 1.0) / 2.0);
        let analytic = com0 + v0 * t + g * (t * t / 2.0);
        assert!(
            (com - discrete).length() < 2e-3,
            "t={t}: com {com} vs {discrete}"
        );
        assert!(
            (com - analytic).length() <= 9.81 * dt * t / 2.0 + 2e-3,
            "t={t}"
        );
        let w = Vec3::from_slice(&c.root.ang_vel_w);
        assert!((w - w0).length() < 1e-3, "spin {w}");
        // Yaw angle = w t.
        let (axis, angle) = q.to_axis_angle();
        let yaw = if axis.z < 0.0 { -angle } else { angle };
        let expected = (3.0 * t + std::f32::consts::PI).rem_euclid(2.0 * std::f32::consts::PI)
            - std::f32::consts::PI;
        let diff = (yaw - expected + std::f32::consts::PI).rem_euclid(2.0 * std::f32::consts::PI)
            - std::f32::consts::PI;
        assert!(diff.abs() < 1e-3, "t={t}: yaw {yaw} vs {expected}");
        // Origin velocity reported consistently with the CoM velocity.
        let v_origin = Vec3::from_slice(&c.root.lin_vel_w);
        let v_com = v_origin + w.cross(q * com_local);
        assert!(
            (v_com - (v0 + g * t)).length() < 2e-3,
            "t={t}: v_com {v_com}"
        );
    }
}

#[test]
fn box_rests_on_the_ground() {
    let h = [0.2, 0.15, 0.1];
    let model = free_box(5.0, h);
    let opts = PhysicsOptions::default();
    let mut sim = RapierBackend::build(&model, &[], &opts, 1).unwrap();
    let mut c = sim.new_components();
    let st = RobotStateBatch::repeat(1, [0.3, -0.2, 0.1], [1.0, 0.0, 0.0, 0.0], &[]);
    sim.reset_worlds(&[0], &st, &mut c).unwrap();
    let (mut zmin, mut zmax) = (f32::MAX, f32::MIN);
    let mut max_xy = 0.0f32;
    for k in 0..150 {
        sim.step(&mut c);
        if k >= 25 {
            zmin = zmin.min(c.root.pos_w[2]);
            zmax = zmax.max(c.root.pos_w[2]);
        }
        let dx = c.root.pos_w[0] - 0.3;
        let dy = c.root.pos_w[1] + 0.2;
        max_xy = max_xy.max((dx * dx + dy * dy).sqrt());
    }
    assert!(zmax - zmin < 1e-3, "height jitter {} m", zmax - zmin);
    assert!((zmax - 0.1).abs() < 5e-3, "rests at {zmax}");
    assert!(max_xy < 1e-3, "slid {max_xy} m");
    // It carries its weight: contact force = m g.
    let f = c.contacts.force_norm[0];
    assert!(
        (f - 5.0 * 9.81).abs() < 0.05 * 5.0 * 9.81,
        "contact force {f}"
    );
}

#[test]
fn external_force_accelerates_the_body() {
    let model = free_box(2.0, [0.1, 0.1, 0.1]);
    let opts = PhysicsOptions {
        ground: None,
        gravity: [0.0; 3],
        ..Default::default()
    };
    let mut sim = RapierBackend::build(&model, &[], &opts, 2).unwrap();
    let mut c = sim.new_components();
    let st = RobotStateBatch::repeat(2, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &[]);
    sim.reset_worlds(&[0, 1], &st, &mut c).unwrap();
    // World 1 only: 4 N along x on the box (2 kg) and 0.1 N m about z.
    c.external.force[2 * 3] = 4.0;
    c.external.torque[2 * 3 + 2] = 0.1;
    for _ in 0..10 {
        sim.step(&mut c);
    }
    let t = 10.0 * 0.02;
    assert!(
        (c.root.lin_vel_w[3] - 2.0 * t).abs() < 1e-4,
        "v = {}",
        c.root.lin_vel_w[3]
    );
    let izz = 2.0 / 3.0 * (0.01 + 0.01);
    assert!(
        (c.root.ang_vel_w[5] - 0.1 / izz * t).abs() < 1e-3,
        "w = {}",
        c.root.ang_vel_w[5]
    );
    assert_eq!(&c.root.lin_vel_w[0..3], &[0.0, 0.0, 0.0]);
}
