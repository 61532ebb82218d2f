//! Exact reset, thread-count determinism and divergence detection.

mod physics_common;

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_envs::physics::RapierBackend;
use physics_common::*;

fn drives() -> Vec<DofDrive> {
    vec![
        DofDrive {
            stiffness: 300.0,
            damping: 10.0,
            effort_limit: 200.0,
            armature: 0.01,
            friction: 0.1
        };
        4
    ]
}

fn options() -> PhysicsOptions {
    PhysicsOptions {
        feet: vec![2, 4],
        ..Default::default()
    }
}

/// Four different starting states of the walker, dropped from 2-8 cm above ground contact.
fn states(k: usize) -> RobotStateBatch {
    let mut s = RobotStateBatch::repeat(k, [0.0, 0.0, 0.6], [1.0, 0.0, 0.0, 0.0], &[0.0; 4]);
    for r in 0..k {
        let f = r as f32;
        s.root_pos[3 * r + 2] = 0.66 + 0.02 * f;
        s.root_lin_vel[3 * r] = 0.1 * f;
        s.root_ang_vel[3 * r + 2] = 0.2 * f;
        s.joint_pos[4 * r] = 0.1 * f;
        s.joint_pos[4 * r + 2] = -0.05 * f;
        s.joint_vel[4 * r + 1] = 0.01 * f;
    }
    s
}

fn targets(c: &mut Components, k: usize) {
    for (i, t) in c.targets.pos.iter_mut().enumerate() {
        *t = 0.2 * ((k as f32) * 0.05 + i as f32).sin();
    }
}

/// Every output array, as raw bits.
fn bits(c: &Components) -> Vec<u32> {
    [
        &c.root.pos_w,
        &c.root.quat_w,
        &c.root.lin_vel_w,
        &c.root.ang_vel_w,
        &c.root.lin_vel_b,
        &c.root.ang_vel_b,
        &c.root.projected_gravity_b,
        &c.joints.pos,
        &c.joints.vel,
        &c.joints.applied_torque,
        &c.links.pos_w,
        &c.links.quat_w,
        &c.links.lin_vel_w,
        &c.links.ang_vel_w,
        &c.contacts.force_norm,
    ]
    .iter()
    .flat_map(|v| v.iter().map(|x| x.to_bits()))
    .chain(c.contacts.foot_contact.iter().map(|&b| b as u32))
    .collect()
}

fn run(threads: usize, steps: usize) -> Vec<u32> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let model = walker();
        let mut sim = RapierBackend::build(&model, &drives(), &options(), 4).unwrap();
        let mut c = sim.new_components();
        sim.reset_worlds(&[0, 1, 2, 3], &states(4), &mut c).unwrap();
        for k in 0..steps {
            targets(&mut c, k);
            sim.step(&mut c);
        }
        assert!(c.invalid.iter().all(|&f| f == 0));
        bits(&c)
    })
}

#[test]
fn bit_identical_whatever_the_thread_count() {
    let a = run(1, 60);
    let b = run(2, 60);
    assert_eq!(a, b);
}

#[test]
fn reset_leaves_no_residual() {
    let model = walker();
    let s = states(4);
    // A: run 40 control steps (contacts, warm starts), then reset world 2 to state 3.
    let mut a = RapierBackend::build(&model, &drives(), &options(), 4).unwrap();
    let mut ca = a.new_components();
    a.reset_worlds(&[0, 1, 2, 3], &s, &mut ca).unwrap();
    for k in 0..40 {
        targets(&mut ca, k);
        a.step(&mut ca);
    }
    let row3 = RobotStateBatch {
        root_pos: s.root_pos[9..12].to_vec(),
        root_quat: s.root_quat[12..16].to_vec(),
        root_lin_vel: s.root_lin_vel[9..12].to_vec(),
        root_ang_vel: s.root_ang_vel[9..12].to_vec(),
        joint_pos: s.joint_pos[12..16].to_vec(),
        joint_vel: s.joint_vel[12..16].to_vec(),
    };
    a.reset_worlds(&[2], &row3, &mut ca).unwrap();
    // Reset writes exactly the state asked for.
    assert_eq!(&ca.joints.pos[8..12], &row3.joint_pos[..]);
    assert_eq!(&ca.joints.vel[8..12], &row3.joint_vel[..]);
    assert_eq!(&ca.root.pos_w[6..9], &row3.root_pos[..]);
    // B: a freshly built single world reset to the same state.
    let mut b = RapierBackend::build(&model, &drives(), &options(), 1).unwrap();
    let mut cb = b.new_components();
    b.reset_worlds(&[0], &row3, &mut cb).unwrap();
    for k in 0..30 {
        targets(&mut ca, k);
        targets(&mut cb, k);
        // Same targets for world 2 of A and world 0 of B.
        cb.targets.pos.copy_from_slice(&ca.targets.pos[8..12]);
        a.step(&mut ca);
        b.step(&mut cb);
        assert_eq!(
            ca.joints.pos[8..12]
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            cb.joints
                .pos
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            "step {k}"
        );
        assert_eq!(
            ca.links.pos_w[2 * 15..3 * 15]
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            cb.links
                .pos_w
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            "step {k}"
        );
        assert_eq!(&ca.root.lin_vel_w[6..9], &cb.root.lin_vel_w[..]);
    }
}

#[test]
fn exploding_world_is_flagged_and_contained() {
    let model = walker();
    let mut sim = RapierBackend::build(&model, &drives(), &options(), 2).unwrap();
    let mut c = sim.new_components();
    sim.reset_worlds(&[0, 1], &states(2), &mut c).unwrap();
    let mut reference = RapierBackend::build(&model, &drives(), &options(), 2).unwrap();
    let mut cr = reference.new_components();
    reference
        .reset_worlds(&[0, 1], &states(2), &mut cr)
        .unwrap();
    for k in 0..5 {
        if k == 3 {
            // A 1e9 N kick on world 1's torso.
            let (world, links) = (1, 5);
            c.external.force[world * links * 3] = 1e9;
        }
        let before = c.root.pos_w[3..6].to_vec();
        sim.step(&mut c);
        reference.step(&mut cr);
        // World 0 is untouched by world 1's trouble.
        assert_eq!(&c.joints.pos[0..4], &cr.joints.pos[0..4]);
        if k >= 3 {
            assert_eq!(c.invalid, vec![0, 1], "step {k}");
            // Outputs keep the last valid state.
            assert_eq!(&c.root.pos_w[3..6], &before[..]);
        } else {
            assert_eq!(c.invalid, vec![0, 0]);
        }
        assert!(bits(&c).iter().all(|&b| f32::from_bits(b).is_finite()));
    }
    c.external.force.fill(0.0);
    sim.reset_worlds(
        &[1],
        &RobotStateBatch::repeat(1, [0.0, 0.0, 0.7], [1.0, 0.0, 0.0, 0.0], &[0.0; 4]),
        &mut c,
    )
    .unwrap();
    assert_eq!(c.invalid, vec![0, 0]);
    sim.step(&mut c);
    assert_eq!(c.invalid, vec![0, 0]);
}

#[test]
fn bad_inputs_are_errors() {
    let model = walker();
    let mut sim = RapierBackend::build(&model, &drives(), &options(), 1).unwrap();
    let mut c = sim.new_components();
    let mut s = states(1);
    s.joint_pos[0] = f32::NAN;
    assert!(sim.reset_worlds(&[0], &s, &mut c).is_err());
    assert!(sim.reset_worlds(&[1], &states(1), &mut c).is_err());
    assert!(sim.reset_worlds(&[0], &states(2), &mut c).is_err());
    let mut bad = drives();
    bad[0].damping = -1.0;
    assert!(RapierBackend::build(&model, &bad, &options(), 1).is_err());
}
