//! Forward kinematics of the exported MJCF against the shared MuJoCo fixtures
//! (`../shared/fixtures/fk`). The dynamics fixtures run on every backend in
//! `backend_conformance.rs`.
#![cfg(feature = "mujoco")]

use gbc_core::robot::mjcf::{self, MjcfBase, MjcfCollisions, MjcfOptions};
use gbc_core::robot::{RobotModel, UrdfOptions, load_urdf_with};
use gbc_envs::physics::mujoco::mujoco_rs::mujoco_c as c;
use gbc_envs::physics::mujoco::mujoco_rs::prelude::{MjData, MjModel};
use serde_json::Value;
use std::ffi::CString;
use std::path::PathBuf;

fn shared() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared"))
}

fn fixture(rel: &str) -> Value {
    let p = shared().join("fixtures").join(rel);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

fn robot(fix: &Value) -> RobotModel {
    let urdf = shared().join(fix["source_urdf"].as_str().unwrap());
    load_urdf_with(&urdf, &UrdfOptions::kinematics_only()).unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn id(m: &MjModel, obj: c::mjtObj, name: &str) -> usize {
    let s = CString::new(name).unwrap();
    let i = unsafe { c::mj_name2id(m.ffi(), obj as i32, s.as_ptr()) };
    usize::try_from(i).unwrap_or_else(|_| panic!("{name} not in the MuJoCo model"))
}

fn fk_case(key: &str) {
    let fix = fixture(&format!("fk/{key}.json"));
    let model = robot(&fix);
    let opts = MjcfOptions {
        base: MjcfBase::Fixed {
            pos: [0.0; 3],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
        ground_friction: None,
        collisions: MjcfCollisions::None,
        ..Default::default()
    };
    let xml = mjcf::to_mjcf(&model, &opts).unwrap();
    let mj = MjModel::from_xml_string(&xml).unwrap();
    let mut data = MjData::new(&mj);
    let links: Vec<String> = fix["link_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect();
    assert_eq!(links.len(), model.links.len());
    let m = mj.ffi();
    let (nq, nbody) = (m.nq as usize, m.nbody as usize);
    let qadr = unsafe { std::slice::from_raw_parts(m.jnt_qposadr, m.njnt as usize) };
    let (mut max_p, mut max_q) = (0.0f64, 0.0f64);
    let configs = fix["configs"].as_array().unwrap();
    for cfg in configs {
        let d = unsafe { data.ffi_mut() };
        let qpos = unsafe { std::slice::from_raw_parts_mut(d.qpos, nq) };
        for (name, q) in cfg["joints"].as_object().unwrap() {
            qpos[qadr[id(&mj, c::mjtObj::mjOBJ_JOINT, name)] as usize] = q.as_f64().unwrap();
        }
        unsafe { c::mj_kinematics(m, d) };
        let xpos = unsafe { std::slice::from_raw_parts(d.xpos, 3 * nbody) };
        let xquat = unsafe { std::slice::from_raw_parts(d.xquat, 4 * nbody) };
        for name in &links {
            let b = id(&mj, c::mjtObj::mjOBJ_BODY, name);
            let want = &cfg["links"][name.as_str()];
            let (p, q) = (f64s(&want["pos"]), f64s(&want["quat_wxyz"]));
            for k in 0..3 {
                max_p = max_p.max((xpos[3 * b + k] - p[k]).abs());
            }
            // Up to sign.
            let dot: f64 = (0..4).map(|k| xquat[4 * b + k] * q[k]).sum();
            let s = dot.signum();
            for k in 0..4 {
                max_q = max_q.max((s * xquat[4 * b + k] - q[k]).abs());
            }
        }
    }
    eprintln!(
        "{key}: FK of the exported MJCF over {} configs x {} links: max |dpos| {max_p:.2e} m, max |dquat| {max_q:.2e}",
        configs.len(),
        links.len()
    );
    assert!(max_p < 1e-5 && max_q < 1e-5, "{max_p} {max_q}");
}

#[test]
fn fk_h1_2_matches_fixture() {
    fk_case("h1_2");
}

#[test]
fn fk_g1_matches_fixture() {
    fk_case("g1");
}
