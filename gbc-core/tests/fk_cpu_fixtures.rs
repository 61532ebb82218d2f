//! CPU forward kinematics (f32 batched and f64) against the MuJoCo fixtures of the real H1-2 and
//! G1 URDFs: every link of all 32 configurations.

use gbc_core::kinematics::fk::{FkTree, LinkPose, POSE_DIM, forward_f64};
use gbc_core::math::{dquat_from_wxyz, quat_component_diff, quat_component_diff_f64};
use gbc_core::robot::{Pose, RobotModel, UrdfOptions, load_urdf_with};
use glam::{DQuat, DVec3};
use serde_json::Value;
use std::path::PathBuf;

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

struct Fixture {
    model: RobotModel,
    joint_names: Vec<String>,
    /// Per config: q in `joint_names` order.
    q: Vec<Vec<f64>>,
    /// Per config, per fixture link: (link name, pos, quat wxyz).
    links: Vec<Vec<(String, DVec3, DQuat)>>,
}

fn fixture(robot: &str) -> Fixture {
    let path = PathBuf::from(SHARED).join(format!("fixtures/fk/{robot}.json"));
    let text = std::fs::read_to_string(&path).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let urdf = PathBuf::from(SHARED).join(v["source_urdf"].as_str().unwrap());
    let model = load_urdf_with(&urdf, &UrdfOptions::kinematics_only()).unwrap();
    let joint_names: Vec<String> = v["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap().to_string())
        .collect();
    let f = |x: &Value| x.as_f64().unwrap();
    let mut q = Vec::new();
    let mut links = Vec::new();
    for c in v["configs"].as_array().unwrap() {
        q.push(joint_names.iter().map(|n| f(&c["joints"][n])).collect());
        let mut ls = Vec::new();
        for (name, p) in c["links"].as_object().unwrap() {
            let pos = p["pos"].as_array().unwrap();
            let qu = p["quat_wxyz"].as_array().unwrap();
            ls.push((
                name.clone(),
                DVec3::new(f(&pos[0]), f(&pos[1]), f(&pos[2])),
                dquat_from_wxyz([f(&qu[0]), f(&qu[1]), f(&qu[2]), f(&qu[3])]),
            ));
        }
        links.push(ls);
    }
    assert_eq!(q.len(), 32);
    Fixture {
        model,
        joint_names,
        q,
        links,
    }
}

fn check_robot(robot: &str) {
    let fx = fixture(robot);
    let m = &fx.model;
    // q order of the model = the fixture's joint order (URDF file order).
    assert_eq!(m.dof_names(), fx.joint_names);
    // Same set of links.
    let mut a: Vec<&str> = m.links.iter().map(|l| l.name.as_str()).collect();
    let mut b: Vec<&str> = fx.links[0].iter().map(|l| l.0.as_str()).collect();
    a.sort();
    b.sort();
    assert_eq!(a, b);

    // f64 path.
    let (mut pos64, mut quat64) = (0.0f64, 0.0f64);
    for (q, want) in fx.q.iter().zip(&fx.links) {
        let poses = forward_f64(m, None, q).unwrap();
        for (name, p, r) in want {
            let l = m.link_index(name).unwrap();
            pos64 = pos64.max((poses[l].translation - *p).abs().max_element());
            quat64 = quat64.max(quat_component_diff_f64(poses[l].rotation, *r));
        }
    }

    // f32 batched path, all 32 configurations in one call.
    let tree = FkTree::new(m).unwrap();
    let (nl, nd) = (m.links.len(), m.num_dofs());
    let q32: Vec<f32> = fx.q.iter().flatten().map(|&x| x as f32).collect();
    let mut out = vec![0.0f32; fx.q.len() * nl * POSE_DIM];
    tree.forward_batch(None, &q32, &mut out).unwrap();
    let (mut pos32, mut quat32) = (0.0f64, 0.0f64);
    for (b, want) in fx.links.iter().enumerate() {
        for (name, p, r) in want {
            let l = m.link_index(name).unwrap();
            let o = &out[(b * nl + l) * POSE_DIM..][..POSE_DIM];
            let got = DVec3::new(o[0] as f64, o[1] as f64, o[2] as f64);
            pos32 = pos32.max((got - *p).abs().max_element());
            let rq = [r.w as f32, r.x as f32, r.y as f32, r.z as f32];
            quat32 = quat32.max(quat_component_diff([o[3], o[4], o[5], o[6]], rq) as f64);
        }
    }
    eprintln!(
        "{robot}: {} links x {} configs: f64 max |dpos| {pos64:.3e} m, max |dquat| {quat64:.3e}; \
         f32 batched max |dpos| {pos32:.3e} m, max |dquat| {quat32:.3e}",
        nl,
        fx.q.len()
    );
    assert!(
        pos64 <= 1e-12 && quat64 <= 1e-12,
        "f64 FK off: {pos64} {quat64}"
    );
    assert!(
        pos32 <= 1e-5 && quat32 <= 1e-5,
        "f32 FK off: {pos32} {quat32}"
    );

    // The single-configuration call gives bit-identical results to the batch.
    let mut single = vec![LinkPose::IDENTITY; nl];
    for b in [0, 7, 31] {
        tree.forward(None, &q32[b * nd..(b + 1) * nd], &mut single)
            .unwrap();
        for l in 0..nl {
            assert_eq!(
                single[l].to_array(),
                out[(b * nl + l) * POSE_DIM..][..POSE_DIM]
            );
        }
    }

    // A floating root: every pose is the root pose composed with the fixed-root pose.
    let root = Pose {
        translation: DVec3::new(0.3, -1.2, 0.95),
        rotation: DQuat::from_axis_angle(DVec3::new(0.2, -0.5, 1.0).normalize(), 0.8),
    };
    let r = root.rotation;
    let root7 = [
        root.translation.x as f32,
        root.translation.y as f32,
        root.translation.z as f32,
        r.w as f32,
        r.x as f32,
        r.y as f32,
        r.z as f32,
    ];
    let roots: Vec<f32> = (0..fx.q.len()).flat_map(|_| root7).collect();
    let mut out_root = vec![0.0f32; out.len()];
    tree.forward_batch(Some(&roots), &q32, &mut out_root)
        .unwrap();
    let mut worst = 0.0f64;
    for (b, q) in fx.q.iter().enumerate() {
        let based = forward_f64(m, Some(&root), q).unwrap();
        let fixed = forward_f64(m, None, q).unwrap();
        for l in 0..nl {
            let composed = root.mul(&fixed[l]);
            worst = worst.max(
                (based[l].translation - composed.translation)
                    .abs()
                    .max_element(),
            );
            let o = &out_root[(b * nl + l) * POSE_DIM..][..3];
            let got = DVec3::new(o[0] as f64, o[1] as f64, o[2] as f64);
            assert!((got - composed.translation).abs().max_element() < 2e-5);
        }
    }
    assert!(worst < 1e-12);
}

#[test]
fn h1_2_matches_mujoco_fixture() {
    check_robot("h1_2");
}

#[test]
fn g1_matches_mujoco_fixture() {
    check_robot("g1");
}

#[test]
fn batch_is_deterministic_across_thread_counts() {
    let fx = fixture("g1");
    let tree = FkTree::new(&fx.model).unwrap();
    let nd = fx.model.num_dofs();
    // 1000 configurations (enough to be split across threads), built from the fixture angles.
    let q: Vec<f32> = (0..1000)
        .flat_map(|b| {
            fx.q[b % 32]
                .iter()
                .map(move |&x| (x * (1.0 + b as f64 * 1e-4)) as f32)
        })
        .collect();
    assert_eq!(q.len(), 1000 * nd);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut out = vec![0.0f32; 1000 * tree.num_links * POSE_DIM];
        pool.install(|| tree.forward_batch(None, &q, &mut out).unwrap());
        out
    };
    let one = run(1);
    assert!(one.iter().all(|x| x.is_finite()));
    assert_eq!(one, run(3));
}

#[test]
fn wrong_buffer_sizes_are_errors_not_panics() {
    let fx = fixture("h1_2");
    let tree = FkTree::new(&fx.model).unwrap();
    let nl = tree.num_links;
    let mut out = vec![0.0f32; 2 * nl * POSE_DIM];
    assert!(tree.forward_batch(None, &[0.0; 27], &mut out).is_err());
    assert!(tree.forward_batch(None, &[0.0; 54], &mut out[1..]).is_err());
    assert!(
        tree.forward_batch(Some(&[0.0; 7]), &[0.0; 54], &mut out)
            .is_err()
    );
    let mut single = vec![LinkPose::IDENTITY; nl];
    assert!(tree.forward(None, &[0.0; 26], &mut single).is_err());
    assert!(forward_f64(&fx.model, None, &[0.0; 3]).is_err());
}
