//! tch FK on the real H1-2 and G1 URDFs against the MuJoCo fixtures (`shared/fixtures/fk`: all
//! 32 configs x all links, link frames, root at the origin), against the CPU f32 FK, and f64
//! gradients against finite differences.

mod fk_tch_common;

use fk_tch_common::*;
use gbc_core::kinematics::fk::{FkTree, POSE_DIM};
use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions};
use gbc_core::robot::RobotModel;
use gbc_core::robot::urdf::{UrdfOptions, load_urdf_with};
use serde_json::Value;
use std::path::PathBuf;
use tch::Kind;

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

struct Fixture {
    model: RobotModel,
    /// `[configs x dofs]` in model dof order.
    q: Vec<f64>,
    /// Per config, per model link: position and quaternion (w first).
    poses: Vec<Vec<([f64; 3], [f64; 4])>>,
}

fn floats(v: &Value, what: &str) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("{what}: not an array"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("{what}: not a number")))
        .collect()
}

fn load(robot: &str) -> Fixture {
    let path = PathBuf::from(SHARED).join(format!("fixtures/fk/{robot}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let json: Value = serde_json::from_str(&text).expect("fixture json");
    let urdf = PathBuf::from(SHARED).join(json["source_urdf"].as_str().expect("source_urdf"));
    let model = load_urdf_with(&urdf, &UrdfOptions::kinematics_only()).expect("load urdf");
    let link_names: Vec<&str> = json["link_names"]
        .as_array()
        .expect("link_names")
        .iter()
        .map(|v| v.as_str().expect("name"))
        .collect();
    assert_eq!(link_names.len(), model.links.len(), "{robot}: link count");
    let n = model.num_dofs();
    let mut q = Vec::new();
    let mut poses = Vec::new();
    for cfg in json["configs"].as_array().expect("configs") {
        let joints = cfg["joints"].as_object().expect("joints");
        assert_eq!(joints.len(), n, "{robot}: joints per config");
        let mut qc = vec![f64::NAN; n];
        for (name, v) in joints {
            let d = model
                .dof_index(name)
                .unwrap_or_else(|| panic!("{robot}: no dof {name}"));
            qc[d] = v.as_f64().expect("angle");
        }
        q.extend(qc);
        let links = cfg["links"].as_object().expect("links");
        let per: Vec<([f64; 3], [f64; 4])> = model
            .links
            .iter()
            .map(|l| {
                let e = &links[&l.name];
                let p = floats(&e["pos"], "pos");
                let r = floats(&e["quat_wxyz"], "quat");
                ([p[0], p[1], p[2]], [r[0], r[1], r[2], r[3]])
            })
            .collect();
        poses.push(per);
    }
    assert_eq!(poses.len(), 32, "{robot}: configs");
    Fixture { model, q, poses }
}

/// Max position and (sign-aligned) quaternion component error of `[B, L, 3]` / `[B, L, 4]`
/// flats against the fixture.
fn errors(fx: &Fixture, pos: &[f64], quat: &[f64]) -> (f64, f64) {
    let l = fx.model.links.len();
    let (mut ep, mut eq) = (0.0f64, 0.0f64);
    for (b, per) in fx.poses.iter().enumerate() {
        for (k, (p, r)) in per.iter().enumerate() {
            let i = b * l + k;
            for c in 0..3 {
                ep = ep.max((pos[i * 3 + c] - p[c]).abs());
            }
            let dot: f64 = (0..4).map(|c| quat[i * 4 + c] * r[c]).sum();
            let s = if dot < 0.0 { -1.0 } else { 1.0 };
            for c in 0..4 {
                eq = eq.max((quat[i * 4 + c] - s * r[c]).abs());
            }
        }
    }
    (ep, eq)
}

fn check_robot(robot: &str) {
    let fx = load(robot);
    let (b, n, l) = (fx.poses.len(), fx.model.num_dofs(), fx.model.links.len());

    for kind in [Kind::Float, Kind::Double] {
        let fk = TchFk::new(
            &fx.model,
            TchFkOptions {
                kind,
                ..TchFkOptions::default()
            },
        )
        .expect("fk");
        let q = tensor(&fx.q, &[b as i64, n as i64], kind);
        let poses = fk.forward(&q, None, true).expect("forward");
        let (ep, eq) = errors(
            &fx,
            &to_vec(&poses.pos),
            &to_vec(poses.quat.as_ref().expect("quat")),
        );
        println!("{robot} {kind:?}: max pos error {ep:.3e} m, max quat error {eq:.3e}");
        let tol = if kind == Kind::Float { 1e-5 } else { 1e-12 };
        assert!(
            ep <= tol && eq <= tol,
            "{robot} {kind:?}: pos {ep:e}, quat {eq:e}"
        );
        // Rotation matrices are those of the quaternions (orthonormal to rounding).
        let rot = to_vec(&poses.rot);
        let quat = to_vec(poses.quat.as_ref().expect("quat"));
        for i in 0..b * l {
            let m = glam::DMat3::from_quat(
                glam::DQuat::from_xyzw(
                    quat[i * 4 + 1],
                    quat[i * 4 + 2],
                    quat[i * 4 + 3],
                    quat[i * 4],
                )
                .normalize(),
            )
            .transpose()
            .to_cols_array();
            for c in 0..9 {
                assert!(
                    (rot[i * 9 + c] - m[c]).abs() < tol * 4.0,
                    "{robot} {kind:?}: rot vs quat"
                );
            }
        }
    }

    // Agreement with the CPU f32 FK.
    let tree = FkTree::new(&fx.model).expect("tree");
    let q32: Vec<f32> = fx.q.iter().map(|&v| v as f32).collect();
    let mut out = vec![0.0f32; b * l * POSE_DIM];
    tree.forward_batch(None, &q32, &mut out).expect("cpu fk");
    let fk = TchFk::new(&fx.model, TchFkOptions::default()).expect("fk");
    let poses = fk
        .forward(
            &tensor(&fx.q, &[b as i64, n as i64], Kind::Float),
            None,
            true,
        )
        .expect("fwd");
    let (pos, quat) = (
        to_vec(&poses.pos),
        to_vec(poses.quat.as_ref().expect("quat")),
    );
    let (mut ep, mut eq) = (0.0f64, 0.0f64);
    for i in 0..b * l {
        let o = &out[i * POSE_DIM..(i + 1) * POSE_DIM];
        for c in 0..3 {
            ep = ep.max((pos[i * 3 + c] - o[c] as f64).abs());
        }
        let dot: f64 = (0..4).map(|c| quat[i * 4 + c] * o[3 + c] as f64).sum();
        let s = if dot < 0.0 { -1.0 } else { 1.0 };
        for c in 0..4 {
            eq = eq.max((quat[i * 4 + c] - s * o[3 + c] as f64).abs());
        }
    }
    println!("{robot}: tch f32 vs CPU f32 FK: max pos diff {ep:.3e} m, max quat diff {eq:.3e}");
    assert!(
        ep < 1e-5 && eq < 1e-5,
        "{robot}: tch vs CPU FK: pos {ep:e}, quat {eq:e}"
    );

    // Subset positions equal the full output.
    let links: Vec<usize> = (0..l).rev().step_by(3).collect();
    let sub = to_vec(
        &fk.link_positions(
            &tensor(&fx.q, &[b as i64, n as i64], Kind::Float),
            None,
            &links,
        )
        .expect("sub"),
    );
    for i in 0..b {
        for (k, &li) in links.iter().enumerate() {
            for c in 0..3 {
                assert!(
                    (sub[(i * links.len() + k) * 3 + c] - pos[(i * l + li) * 3 + c]).abs() < 1e-6
                );
            }
        }
    }

    // f64 gradients of every link position against central differences.
    let err = jacobian_rel_error(&fx.model, 3, 42);
    println!("{robot}: max rel Jacobian error (autograd vs central FD, f64) {err:.3e}");
    assert!(err < 1e-6, "{robot}: Jacobian rel error {err:e}");
}

#[test]
fn h1_2_matches_mujoco_fixture() {
    check_robot("h1_2");
}

#[test]
fn g1_matches_mujoco_fixture() {
    check_robot("g1");
}
