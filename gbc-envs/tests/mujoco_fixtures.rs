//! The MuJoCo backend against the shared MuJoCo fixtures (`../shared/fixtures/README.md`):
//! forward kinematics of the exported MJCF, and the fixed-base PD dynamics replayed at 5 ms
//! with actuator PD under implicitfast (the "actuator PD" rows).
#![cfg(feature = "mujoco")]

use gbc_core::physics::{BaseMode, DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::mjcf::{self, MjcfBase, MjcfCollisions, MjcfOptions};
use gbc_core::robot::{RobotModel, UrdfOptions, load_urdf_with};
use gbc_envs::physics::mujoco::MujocoBackend;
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

/// Fixed-base PD tracking: replays the fixture's target trajectory through the backend at
/// dt = 5 ms and returns the RMS joint-angle error over all samples and joints.
fn dynamics_case(key: &str) -> (f64, f64) {
    let fix = fixture(&format!("dynamics/{key}_fixed_base_pd.json"));
    let model = robot(&fix);
    let names: Vec<&str> = fix["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        model.dof_names(),
        "fixture joint order = URDF DoF order"
    );
    let ctl = &fix["controller"];
    let (kp, kd) = (ctl["kp"].as_f64().unwrap(), ctl["kd"].as_f64().unwrap());
    let drives = DofDrive::uniform(&model, kp, kd);
    let effort = f64s(&ctl["effort_limit"]);
    for (d, e) in drives.iter().zip(&effort) {
        assert_eq!(d.effort_limit, *e);
    }
    let root = &fix["model"]["root_link_pose"];
    let (p, q) = (f64s(&root["pos"]), f64s(&root["quat_wxyz"]));
    let dt = 0.005;
    let options = PhysicsOptions {
        dt,
        decimation: 1,
        substeps: 1,
        base: BaseMode::Fixed {
            pos: [p[0], p[1], p[2]],
            quat: [q[0], q[1], q[2], q[3]],
        },
        ground: None,
        joint_limits: false,
        gravity: [0.0, 0.0, -9.81],
        max_speed: 1e3,
        ..Default::default()
    };
    let mut sim = MujocoBackend::build(&model, &drives, &options, 1).unwrap();
    let mut comps = sim.new_components();
    let tg = &fix["target"];
    let (q0, a, f, phi) = (
        f64s(&tg["q0"]),
        f64s(&tg["A"]),
        f64s(&tg["f_hz"]),
        f64s(&tg["phi"]),
    );
    let target = |t: f64| -> Vec<f32> {
        (0..q0.len())
            .map(|j| (q0[j] + a[j] * (2.0 * std::f64::consts::PI * f[j] * t + phi[j]).sin()) as f32)
            .collect()
    };
    let n = names.len();
    let state = RobotStateBatch::repeat(
        1,
        [p[0] as f32, p[1] as f32, p[2] as f32],
        [1.0, 0.0, 0.0, 0.0],
        &target(0.0),
    );
    sim.reset_worlds(&[0], &state, &mut comps).unwrap();
    let samples = fix["samples"].as_array().unwrap();
    let every = fix["integration"]["sample_every"].as_f64().unwrap();
    let per = (every / dt).round() as usize;
    let (mut sq, mut count) = (0.0f64, 0usize);
    for (s, sample) in samples.iter().enumerate() {
        if s > 0 {
            for k in 0..per {
                let t = ((s - 1) * per + k) as f64 * dt;
                comps.targets.pos.copy_from_slice(&target(t));
                sim.step(&mut comps);
            }
        }
        assert_eq!(comps.invalid[0], 0);
        let want = f64s(&sample["q"]);
        assert_eq!(want.len(), n);
        for (&got, &w) in comps.joints.pos[..n].iter().zip(&want) {
            let e = got as f64 - w;
            sq += e * e;
            count += 1;
        }
    }
    let rms = (sq / count as f64).sqrt();
    let reference = fix["integrator_checks"]["implicitfast_dt5e-3_actuator_pd"]["rms_q_rad"]
        .as_f64()
        .unwrap();
    eprintln!(
        "{key}: MuJoCo backend, implicitfast dt = 5 ms, actuator PD: RMS q error {rms:.3e} rad (fixture's MuJoCo run: {reference:.3e})"
    );
    (rms, reference)
}

#[test]
fn dynamics_h1_2_fixed_base_pd_at_5ms() {
    let (rms, reference) = dynamics_case("h1_2");
    assert!(rms <= 1.1 * reference, "{rms} vs {reference}");
}

#[test]
fn dynamics_g1_fixed_base_pd_at_5ms() {
    let (rms, reference) = dynamics_case("g1");
    assert!(rms <= 1.1 * reference, "{rms} vs {reference}");
}
