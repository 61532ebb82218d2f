//! Shared by the tch FK tests: a hand-built model, an f64 reference chain, small tensor helpers
//! and the finite-difference Jacobian check.
#![allow(dead_code)]

use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions};
use gbc_core::robot::model::{Inertial, Joint, JointKind, JointLimits, Link, Pose, RobotModel};
use glam::{DQuat, DVec3};
use std::f64::consts::FRAC_PI_2;
use tch::{Device, Kind, Tensor};

pub fn link(name: &str, parent_joint: Option<usize>) -> Link {
    Link {
        name: name.into(),
        parent_joint,
        inertial: Inertial::ZERO,
        collisions: Vec::new(),
    }
}

// One call per URDF <joint>, its fields in URDF order: clearer than a builder here.
#[allow(clippy::too_many_arguments)]
pub fn joint(
    name: &str,
    kind: JointKind,
    parent: usize,
    child: usize,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    dof: Option<usize>,
) -> Joint {
    Joint {
        name: name.into(),
        kind,
        parent,
        child,
        origin: Pose::from_xyz_rpy(xyz, rpy),
        axis: DVec3::from_array(axis).normalize(),
        limits: JointLimits {
            lower: -3.0,
            upper: 3.0,
            velocity: 10.0,
            effort: 10.0,
        },
        damping: 0.0,
        friction: 0.0,
        dof,
    }
}

/// base -yaw(revolute z)-> l1 -slide(prismatic z, rpy Rx 90)-> l2 -tool(fixed, rpy Rz 90)-> l3
/// -wrist(revolute x)-> l4, plus a branch l1 -elbow(revolute, oblique axis, general rpy)-> l5.
/// DoF order (URDF order) is deliberately not the tree order: [yaw, wrist, slide, elbow].
pub fn chain_model() -> RobotModel {
    let links = vec![
        link("base", None),
        link("l1", Some(0)),
        link("l2", Some(1)),
        link("l3", Some(2)),
        link("l4", Some(3)),
        link("l5", Some(4)),
    ];
    let joints = vec![
        joint(
            "yaw",
            JointKind::Revolute,
            0,
            1,
            [0.0, 0.0, 1.0],
            [0.0; 3],
            [0.0, 0.0, 1.0],
            Some(0),
        ),
        joint(
            "slide",
            JointKind::Prismatic,
            1,
            2,
            [1.0, 0.0, 0.0],
            [FRAC_PI_2, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            Some(2),
        ),
        joint(
            "tool",
            JointKind::Fixed,
            2,
            3,
            [0.0, 0.5, 0.0],
            [0.0, 0.0, FRAC_PI_2],
            [1.0, 0.0, 0.0],
            None,
        ),
        joint(
            "wrist",
            JointKind::Revolute,
            3,
            4,
            [0.2, 0.0, 0.0],
            [0.0; 3],
            [1.0, 0.0, 0.0],
            Some(1),
        ),
        joint(
            "elbow",
            JointKind::Continuous,
            1,
            5,
            [0.1, -0.2, 0.3],
            [0.3, -0.7, 1.1],
            [1.0, 2.0, -0.5],
            Some(3),
        ),
    ];
    RobotModel {
        name: "chain".into(),
        source: "hand-built".into(),
        links,
        joints,
        dofs: vec![0, 3, 1, 4],
    }
}

/// Independent f64 reference: chain `T_parent * T_origin * T_joint(q)` link by link with glam.
pub fn reference_fk(model: &RobotModel, q: &[f64], root: Pose) -> Vec<Pose> {
    let mut world = vec![root; model.links.len()];
    for j in &model.joints {
        let motion = match (j.kind, j.dof) {
            (JointKind::Prismatic, Some(d)) => Pose {
                translation: j.axis * q[d],
                rotation: DQuat::IDENTITY,
            },
            (JointKind::Revolute | JointKind::Continuous, Some(d)) => Pose {
                translation: DVec3::ZERO,
                rotation: DQuat::from_axis_angle(j.axis, q[d]),
            },
            _ => Pose::IDENTITY,
        };
        world[j.child] = world[j.parent].mul(&j.origin).mul(&motion);
    }
    world
}

pub fn to_vec(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).expect("tensor to vec")
}

pub fn tensor(v: &[f64], shape: &[i64], kind: Kind) -> Tensor {
    Tensor::from_slice(v).reshape(shape).to_kind(kind)
}

/// Deterministic uniform numbers in [lo, hi) (splitmix64).
pub struct Rng(pub u64);
impl Rng {
    pub fn next(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        lo + (hi - lo) * ((z >> 11) as f64 / (1u64 << 53) as f64)
    }
}

pub fn f64_opts() -> TchFkOptions {
    TchFkOptions {
        device: Device::Cpu,
        kind: Kind::Double,
        check_finite: true,
    }
}

/// Max |J_autograd - J_fd| / max |J_fd| of d link positions / d q, per config, on `model`.
pub fn jacobian_rel_error(model: &RobotModel, configs: usize, seed: u64) -> f64 {
    let fk = TchFk::new(model, f64_opts()).expect("fk");
    let (b, n, l) = (
        configs as i64,
        model.num_dofs() as i64,
        model.links.len() as i64,
    );
    let mut rng = Rng(seed);
    let q0: Vec<f64> = (0..b * n).map(|_| rng.next(-1.5, 1.5)).collect();
    let q = tensor(&q0, &[b, n], Kind::Double).set_requires_grad(true);
    let pos = fk.forward(&q, None, false).expect("forward").pos;
    // Autograd rows: configs are independent, so the grad of a batch sum is per-config.
    let mut jac_ad = vec![0.0; (b * l * 3 * n) as usize]; // [B, L, 3, n]
    for li in 0..l {
        for c in 0..3 {
            let out = pos.select(1, li).select(1, c).sum(Kind::Double);
            let g = Tensor::run_backward(&[out], &[&q], true, false);
            let g = to_vec(&g[0]);
            for i in 0..b {
                for d in 0..n {
                    jac_ad[(((i * l + li) * 3 + c) * n + d) as usize] = g[(i * n + d) as usize];
                }
            }
        }
    }
    let h = 1e-6;
    let mut worst = 0.0f64;
    let mut jac_fd = vec![0.0; jac_ad.len()];
    for d in 0..n {
        let shifted = |delta: f64| {
            let mut v = q0.clone();
            for i in 0..b {
                v[(i * n + d) as usize] += delta;
            }
            to_vec(
                &fk.forward(&tensor(&v, &[b, n], Kind::Double), None, false)
                    .expect("fd")
                    .pos,
            )
        };
        let (plus, minus) = (shifted(h), shifted(-h));
        for i in 0..b * l * 3 {
            jac_fd[(i * n + d) as usize] = (plus[i as usize] - minus[i as usize]) / (2.0 * h);
        }
    }
    let per = (l * 3 * n) as usize;
    for i in 0..b as usize {
        let (a, f) = (
            &jac_ad[i * per..(i + 1) * per],
            &jac_fd[i * per..(i + 1) * per],
        );
        let scale = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let err = a
            .iter()
            .zip(f)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(scale > 0.0);
        worst = worst.max(err / scale);
    }
    worst
}
