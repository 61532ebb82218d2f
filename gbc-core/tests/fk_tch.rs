//! Differentiable tch FK on a hand-built model: hand-computed poses, an f64 glam reference chain,
//! and gradients (per-link Jacobians, root, scalar loss) against central finite differences.

mod fk_tch_common;

use fk_tch_common::*;
use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions, matrix_to_quat, quat_to_matrix};
use gbc_core::robot::model::Pose;
use glam::{DMat3, DQuat, DVec3};
use std::f64::consts::FRAC_PI_2;
use tch::{Device, Kind, Tensor};

#[test]
fn hand_computed_poses() {
    let model = chain_model();
    let fk = TchFk::new(&model, TchFkOptions::default()).expect("fk");
    assert_eq!((fk.num_links(), fk.num_dofs()), (6, 4));
    // q in dof order [yaw, wrist, slide, elbow].
    let q = tensor(&[FRAC_PI_2, FRAC_PI_2, 0.3, 0.0], &[1, 4], Kind::Float);
    let poses = fk.forward(&q, None, true).expect("forward");
    let pos = to_vec(&poses.pos);
    let rot = to_vec(&poses.rot);
    // By hand: l1 = (0,0,1), Rz90. l2 = l1 + Rz90 ((1,0,0) + Rx90 (0,0,0.3)) = (0.3, 1, 1),
    // R2 = Rz90 Rx90 = [[0,0,1],[1,0,0],[0,1,0]]. l3 = l2 + R2 (0,0.5,0) = (0.3, 1, 1.5).
    // l4 = l3 + R2 Rz90 (0.2,0,0) = l3 + R2 (0,0.2,0) = (0.3, 1, 1.7).
    let expect_pos = [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.3, 1.0, 1.0],
        [0.3, 1.0, 1.5],
        [0.3, 1.0, 1.7],
    ];
    for (l, e) in expect_pos.iter().enumerate() {
        for c in 0..3 {
            assert!(
                (pos[l * 3 + c] - e[c]).abs() < 1e-6,
                "link {l} pos {c}: {} vs {}",
                pos[l * 3 + c],
                e[c]
            );
        }
    }
    let r2 = [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    for k in 0..9 {
        assert!(
            (rot[2 * 9 + k] - r2[k]).abs() < 1e-6,
            "R2[{k}] = {}",
            rot[2 * 9 + k]
        );
    }
    // R3 = R2 Rz90 = [[0,0,1],[0,-1,0],[1,0,0]]; R4 = R3 Rx90 = [[0,1,0],[0,0,1],[1,0,0]].
    let r3 = [0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0];
    let r4 = [0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0];
    for k in 0..9 {
        assert!(
            (rot[3 * 9 + k] - r3[k]).abs() < 1e-6,
            "R3[{k}] = {}",
            rot[3 * 9 + k]
        );
        assert!(
            (rot[4 * 9 + k] - r4[k]).abs() < 1e-6,
            "R4[{k}] = {}",
            rot[4 * 9 + k]
        );
    }
    // Quaternion of R2 (120 deg about (1,1,1)/sqrt3): w = 0.5, x = y = z = 0.5.
    let quat = to_vec(poses.quat.as_ref().expect("quat"));
    for c in 0..4 {
        assert!(
            (quat[2 * 4 + c] - 0.5).abs() < 1e-6,
            "q2[{c}] = {}",
            quat[2 * 4 + c]
        );
    }
    // Branch link l5 at q = 0: l1 * origin(elbow).
    let o = model.joints[4].origin;
    let p5 = DVec3::new(0.0, 0.0, 1.0) + DQuat::from_rotation_z(FRAC_PI_2) * o.translation;
    for c in 0..3 {
        assert!((pos[5 * 3 + c] - p5[c]).abs() < 1e-6);
    }
}

#[test]
fn matches_reference_chain_with_root() {
    let model = chain_model();
    let fk = TchFk::new(&model, f64_opts()).expect("fk");
    let fk32 = TchFk::new(&model, TchFkOptions::default()).expect("fk f32");
    let mut rng = Rng(7);
    let b = 16usize;
    let q: Vec<f64> = (0..b * 4).map(|_| rng.next(-3.0, 3.0)).collect();
    let rp: Vec<f64> = (0..b * 3).map(|_| rng.next(-2.0, 2.0)).collect();
    // Unnormalized root quaternions: the FK normalizes them.
    let rq: Vec<f64> = (0..b * 4).map(|_| rng.next(-1.0, 1.0)).collect();
    let qt = tensor(&q, &[b as i64, 4], Kind::Double);
    let (pt, rt) = (
        tensor(&rp, &[b as i64, 3], Kind::Double),
        tensor(&rq, &[b as i64, 4], Kind::Double),
    );
    let poses = fk.forward(&qt, Some((&pt, &rt)), true).expect("forward");
    let poses32 = fk32
        .forward(
            &qt.to_kind(Kind::Float),
            Some((&pt.to_kind(Kind::Float), &rt.to_kind(Kind::Float))),
            true,
        )
        .expect("forward f32");
    let (pos, rot, quat) = (
        to_vec(&poses.pos),
        to_vec(&poses.rot),
        to_vec(poses.quat.as_ref().expect("q")),
    );
    let (pos32, quat32) = (
        to_vec(&poses32.pos),
        to_vec(poses32.quat.as_ref().expect("q")),
    );
    let (mut max_p, mut max_q, mut max_p32, mut max_q32) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for i in 0..b {
        let rquat =
            DQuat::from_xyzw(rq[i * 4 + 1], rq[i * 4 + 2], rq[i * 4 + 3], rq[i * 4]).normalize();
        let root = Pose {
            translation: DVec3::new(rp[i * 3], rp[i * 3 + 1], rp[i * 3 + 2]),
            rotation: rquat,
        };
        let reference = reference_fk(&model, &q[i * 4..i * 4 + 4], root);
        for (l, p) in reference.iter().enumerate() {
            let k = i * 6 + l;
            let m = DMat3::from_quat(p.rotation).transpose().to_cols_array();
            for c in 0..3 {
                max_p = max_p.max((pos[k * 3 + c] - p.translation[c]).abs());
                max_p32 = max_p32.max((pos32[k * 3 + c] - p.translation[c]).abs());
            }
            for c in 0..9 {
                max_q = max_q.max((rot[k * 9 + c] - m[c]).abs());
            }
            let e = [p.rotation.w, p.rotation.x, p.rotation.y, p.rotation.z];
            let dot: f64 = (0..4).map(|c| quat[k * 4 + c] * e[c]).sum();
            let s = dot.signum();
            for c in 0..4 {
                max_q = max_q.max((quat[k * 4 + c] - s * e[c]).abs());
                max_q32 = max_q32.max((quat32[k * 4 + c] - s * e[c]).abs());
            }
            assert!(quat[k * 4] >= 0.0, "w >= 0");
        }
    }
    assert!(
        max_p < 1e-12 && max_q < 1e-12,
        "f64: pos {max_p:e} rot/quat {max_q:e}"
    );
    assert!(
        max_p32 < 1e-5 && max_q32 < 1e-6,
        "f32: pos {max_p32:e} quat {max_q32:e}"
    );

    // The subset API agrees with the full output.
    let links = [5usize, 3, 0];
    let sub = to_vec(
        &fk.link_positions(&qt, Some((&pt, &rt)), &links)
            .expect("subset"),
    );
    for i in 0..b {
        for (n, &l) in links.iter().enumerate() {
            for c in 0..3 {
                assert!((sub[(i * 3 + n) * 3 + c] - pos[(i * 6 + l) * 3 + c]).abs() < 1e-14);
            }
        }
    }
}

#[test]
fn rejects_bad_inputs() {
    let model = chain_model();
    let fk = TchFk::new(&model, TchFkOptions::default()).expect("fk");
    let wrong_width = Tensor::zeros([2, 3], (Kind::Float, Device::Cpu));
    assert!(fk.forward(&wrong_width, None, false).is_err());
    let wrong_kind = Tensor::zeros([2, 4], (Kind::Double, Device::Cpu));
    assert!(fk.forward(&wrong_kind, None, false).is_err());
    let nan = tensor(&[0.0, f64::NAN, 0.0, 0.0], &[1, 4], Kind::Float);
    assert!(fk.forward(&nan, None, false).is_err());
    let q = Tensor::zeros([2, 4], (Kind::Float, Device::Cpu));
    let p = Tensor::zeros([3, 3], (Kind::Float, Device::Cpu));
    let r = Tensor::zeros([3, 4], (Kind::Float, Device::Cpu));
    assert!(
        fk.forward(&q, Some((&p, &r)), false).is_err(),
        "root batch mismatch"
    );
    assert!(
        fk.link_positions(&q, None, &[6]).is_err(),
        "link out of range"
    );
}

#[test]
fn quaternion_matrix_round_trip() {
    // Rotations near each Shepperd branch (w, x, y, z largest) and near 180 degrees.
    let quats = [
        [1.0, 0.0, 0.0, 0.0],
        [0.1, 0.9, -0.3, 0.2],
        [0.05, -0.2, 0.95, 0.1],
        [1e-9, 0.3, 0.2, -0.93],
        [0.0, 0.0, 0.0, 1.0],
        [-0.5, 0.5, 0.5, 0.5],
    ];
    let flat: Vec<f64> = quats.iter().flatten().copied().collect();
    let q = tensor(&flat, &[6, 4], Kind::Double);
    let back = to_vec(&matrix_to_quat(&quat_to_matrix(&q)));
    for (i, e) in quats.iter().enumerate() {
        let n = e.iter().map(|v| v * v).sum::<f64>().sqrt();
        let s = if e[0] < 0.0 { -1.0 } else { 1.0 };
        for c in 0..4 {
            assert!(
                (back[i * 4 + c] - s * e[c] / n).abs() < 1e-12,
                "quat {i}: {:?}",
                &back[i * 4..i * 4 + 4]
            );
        }
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    let err = jacobian_rel_error(&chain_model(), 4, 11);
    println!("chain: max rel Jacobian error {err:e}");
    assert!(err < 1e-6, "rel error {err:e}");
}

#[test]
fn scalar_loss_gradient_matches_finite_differences() {
    // Loss on positions, rotation matrices and quaternions of all links, with a floating root:
    // d loss / d (q, root position, root quaternion) by backward() vs central differences.
    let model = chain_model();
    let fk = TchFk::new(&model, f64_opts()).expect("fk");
    let mut rng = Rng(3);
    let b = 3i64;
    let q0: Vec<f64> = (0..b * 4).map(|_| rng.next(-2.0, 2.0)).collect();
    let p0: Vec<f64> = (0..b * 3).map(|_| rng.next(-1.0, 1.0)).collect();
    let r0: Vec<f64> = (0..b * 4).map(|_| rng.next(-1.0, 1.0)).collect();
    let target_p: Vec<f64> = (0..b * 6 * 3).map(|_| rng.next(-1.0, 1.0)).collect();
    let target_q: Vec<f64> = (0..b * 6 * 4).map(|_| rng.next(-1.0, 1.0)).collect();
    let tp = tensor(&target_p, &[b, 6, 3], Kind::Double);
    let tq = tensor(&target_q, &[b, 6, 4], Kind::Double);
    let loss = |q: &Tensor, p: &Tensor, r: &Tensor| {
        let poses = fk.forward(q, Some((p, r)), true).expect("forward");
        let quat = poses.quat.expect("quat");
        (poses.pos - &tp).square().sum(Kind::Double)
            + (quat - &tq).square().sum(Kind::Double) * 0.5
            + poses.rot.select(-1, 2).sum(Kind::Double)
    };
    let q = tensor(&q0, &[b, 4], Kind::Double).set_requires_grad(true);
    let p = tensor(&p0, &[b, 3], Kind::Double).set_requires_grad(true);
    let r = tensor(&r0, &[b, 4], Kind::Double).set_requires_grad(true);
    loss(&q, &p, &r).backward();
    let grads = [to_vec(&q.grad()), to_vec(&p.grad()), to_vec(&r.grad())];
    let base = [q0.clone(), p0.clone(), r0.clone()];
    let shapes = [[b, 4], [b, 3], [b, 4]];
    let h = 1e-6;
    let mut worst = 0.0f64;
    for which in 0..3 {
        for k in 0..base[which].len() {
            let eval = |delta: f64| {
                let mut v = base.clone();
                v[which][k] += delta;
                let t: Vec<Tensor> = (0..3)
                    .map(|w| tensor(&v[w], &shapes[w], Kind::Double))
                    .collect();
                loss(&t[0], &t[1], &t[2]).double_value(&[])
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            let ad = grads[which][k];
            let rel = (ad - fd).abs() / fd.abs().max(1.0);
            worst = worst.max(rel);
        }
    }
    println!("scalar loss: max rel gradient error {worst:e}");
    assert!(worst < 1e-6, "rel error {worst:e}");
}
