//! Black-box tests of the `robot` inspection CLI.

use serde_json::Value;
use std::f64::consts::FRAC_1_SQRT_2;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");
const BIN: &str = env!("CARGO_BIN_EXE_robot");

fn run(args: &[&str]) -> Output {
    let out = Command::new(BIN).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "panic: {err}");
    out
}

fn ok_json(args: &[&str]) -> Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Exit code 1 and stderr containing each of `parts`.
fn fails(args: &[&str], parts: &[&str]) {
    let out = run(args);
    assert_eq!(out.status.code(), Some(1), "{args:?}");
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    for p in parts {
        assert!(err.contains(p), "`{p}` not in stderr: {err}");
    }
}

fn h1_2() -> (PathBuf, Value) {
    let fx: Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{SHARED}/fixtures/fk/h1_2.json")).unwrap(),
    )
    .unwrap();
    (
        PathBuf::from(SHARED).join(fx["source_urdf"].as_str().unwrap()),
        fx,
    )
}

#[test]
fn info_on_fixture_urdf() {
    let (urdf, fx) = h1_2();
    let v = ok_json(&["info", urdf.to_str().unwrap()]);
    assert_eq!(v["name"], "h1_2");
    assert_eq!(v["dof"], 27);
    assert_eq!(v["root"], "pelvis");
    assert_eq!(v["actuated_joints"], fx["joint_names"]);
    assert_eq!(v["links"].as_array().unwrap().len(), 32);
    assert_eq!(v["links"][0]["parent"], Value::Null);
    let lib =
        gbc_core::robot::load_urdf_with(&urdf, &gbc_core::robot::UrdfOptions::kinematics_only())
            .unwrap();
    assert!((v["total_mass"].as_f64().unwrap() - lib.total_mass()).abs() < 1e-12);
    let knee = v["joints"]
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["name"] == "left_knee_joint")
        .unwrap();
    assert_eq!(knee["type"], "revolute");
    assert_eq!(knee["parent"], "left_hip_roll_link");
    assert_eq!(knee["child"], "left_knee_link");
    assert_eq!(knee["limits"]["lower"], -0.12);
    assert_eq!(knee["limits"]["upper"], 2.19);
    // Each link reports its collision hulls (every H1-2 link with a mesh has one).
    let with_hulls = v["links"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|l| l["collisions"] != 0)
        .count();
    assert!(with_hulls >= 20);
}

#[test]
fn fk_on_fixture_urdf_matches_fixture() {
    let (urdf, fx) = h1_2();
    let tmp = tempfile::tempdir().unwrap();
    for c in [0usize, 9, 31] {
        let config = &fx["configs"][c];
        let jp = tmp.path().join(format!("q{c}.json"));
        std::fs::write(&jp, config["joints"].to_string()).unwrap();
        let v = ok_json(&[
            "fk",
            urdf.to_str().unwrap(),
            "--joints",
            jp.to_str().unwrap(),
        ]);
        let want = config["links"].as_object().unwrap();
        assert_eq!(v.as_object().unwrap().len(), want.len());
        let mut worst = 0.0f64;
        for (name, w) in want {
            let g = &v[name];
            for k in 0..3 {
                worst = worst
                    .max((g["pos"][k].as_f64().unwrap() - w["pos"][k].as_f64().unwrap()).abs());
            }
            // Both use w >= 0; compare up to sign anyway (w ~ 0 links).
            let (mut dp, mut dm) = (0.0f64, 0.0f64);
            for k in 0..4 {
                let (a, b) = (
                    g["quat_wxyz"][k].as_f64().unwrap(),
                    w["quat_wxyz"][k].as_f64().unwrap(),
                );
                dp = dp.max((a - b).abs());
                dm = dm.max((a + b).abs());
            }
            worst = worst.max(dp.min(dm));
        }
        assert!(worst < 1e-12, "config {c}: {worst}");
    }
}

const DUO: &str = r#"<robot name="duo">
  <link name="base"/>
  <link name="upper"><collision><geometry><mesh filename="package://duo/m/tet.obj" scale="2 2 2"/></geometry></collision></link>
  <link name="tip"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 1" rpy="0 0 0"/><axis xyz="0 0 -3"/>
    <limit lower="-2" upper="2" effort="10" velocity="3"/>
  </joint>
  <joint name="tip_fixed" type="fixed">
    <parent link="upper"/><child link="tip"/><origin xyz="0.5 0 0"/>
  </joint>
</robot>"#;

fn duo(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir.join("duo/m")).unwrap();
    std::fs::write(
        dir.join("duo/m/tet.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n",
    )
    .unwrap();
    let p = dir.join("duo/duo.urdf");
    std::fs::write(&p, DUO).unwrap();
    p
}

#[test]
fn info_and_fk_on_unseen_urdf() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = duo(tmp.path());
    let u = urdf.to_str().unwrap();
    let v = ok_json(&["info", u]);
    assert_eq!(v["dof"], 1);
    assert_eq!(v["actuated_joints"], serde_json::json!(["shoulder"]));
    assert_eq!(v["joints"][0]["axis"], serde_json::json!([0.0, 0.0, -1.0]));
    assert_eq!(v["joints"][1]["type"], "fixed");
    assert_eq!(v["links"][1]["collisions"], 1);
    assert_eq!(v["total_mass"], 0.0);
    // shoulder = +90 deg about -z: the tip (0.5 along x) swings to -y.
    let jp = tmp.path().join("q.json");
    std::fs::write(&jp, r#"{"shoulder": 1.5707963267948966}"#).unwrap();
    let f = ok_json(&["fk", u, "--joints", jp.to_str().unwrap()]);
    let pos: Vec<f64> = f["tip"]["pos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!((pos[0]).abs() < 1e-12 && (pos[1] + 0.5).abs() < 1e-12 && (pos[2] - 1.0).abs() < 1e-12);
    let q: Vec<f64> = f["tip"]["quat_wxyz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for (a, b) in q.iter().zip([FRAC_1_SQRT_2, 0.0, 0.0, -FRAC_1_SQRT_2]) {
        assert!((a - b).abs() < 1e-12, "{q:?}");
    }
    // No --joints: all zeros.
    let z = ok_json(&["fk", u]);
    assert_eq!(z["tip"]["pos"], serde_json::json!([0.5, 0.0, 1.0]));
}

#[test]
fn cli_errors_exit_1_without_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = duo(tmp.path());
    let u = urdf.to_str().unwrap();
    let jp = tmp.path().join("q.json");
    std::fs::write(&jp, r#"{"sholder": 0.3}"#).unwrap();
    fails(
        &["fk", u, "--joints", jp.to_str().unwrap()],
        &["sholder", "q.json", "did you mean `shoulder`"],
    );
    std::fs::write(&jp, r#"{"shoulder": "up"}"#).unwrap();
    fails(
        &["fk", u, "--joints", jp.to_str().unwrap()],
        &["shoulder", "not a finite number"],
    );
    std::fs::write(&jp, r#"{"tip_fixed": 0.1}"#).unwrap();
    fails(
        &["fk", u, "--joints", jp.to_str().unwrap()],
        &["tip_fixed", "fixed"],
    );
    std::fs::write(&jp, r#"[1, 2]"#).unwrap();
    fails(
        &["fk", u, "--joints", jp.to_str().unwrap()],
        &["q.json", "expected an object"],
    );
    std::fs::write(&jp, r#"{"shoulder": 0.3"#).unwrap();
    fails(
        &["fk", u, "--joints", jp.to_str().unwrap()],
        &["q.json", "invalid JSON"],
    );
    fails(
        &["fk", u, "--joints", "/nonexistent/q.json"],
        &["/nonexistent/q.json"],
    );
    fails(&["info", "/nonexistent/r.urdf"], &["/nonexistent/r.urdf"]);
    std::fs::write(
        &urdf,
        DUO.replace("package://duo/m/tet.obj", "package://duo/m/gone.obj"),
    )
    .unwrap();
    fails(&["info", u], &["duo.urdf", "gone.obj"]);
    let v = ok_json(&["info", u, "--skip-bad-meshes"]);
    assert_eq!(v["links"][1]["collisions"], 0);
    std::fs::write(&urdf, "<robot name=\"x\"><link name=\"a\"></robot>").unwrap();
    fails(&["info", u], &["duo.urdf", "<link name=\"a\">"]);
    fails(&["bogus"], &[]);
}

/// `export-mjcf` writes a model with one hinge per DoF, a free root, a ground plane and, with the
/// robot.toml, one actuator per DoF whose gain is the DoF's stiffness.
#[test]
fn export_mjcf_of_an_authored_robot() {
    let dir = tempfile::tempdir().unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/h1_2");
    let urdf = assets.join("h1_2.urdf");
    let out = dir.path().join("h1_2.xml");
    let v = ok_json(&[
        "export-mjcf",
        urdf.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--robot-toml",
        assets.join("robot.toml").to_str().unwrap(),
    ]);
    assert_eq!(v["dofs"], 27);
    assert_eq!(v["actuators"], 27);
    let xml = std::fs::read_to_string(&out).unwrap();
    assert!(
        xml.starts_with("<mujoco") || xml.contains("<mujoco "),
        "{}",
        &xml[..200]
    );
    assert_eq!(xml.matches("<freejoint").count(), 1);
    assert_eq!(xml.matches("type=\"plane\"").count(), 1);
    assert_eq!(xml.matches("<general ").count(), 27);
    assert!(xml.contains("name=\"left_knee_joint\""));
    // Fixed base, no ground: no free joint and no plane.
    let out2 = dir.path().join("fixed.xml");
    ok_json(&[
        "export-mjcf",
        urdf.to_str().unwrap(),
        "-o",
        out2.to_str().unwrap(),
        "--fixed-base",
        "--no-ground",
    ]);
    let xml = std::fs::read_to_string(&out2).unwrap();
    assert_eq!(xml.matches("<freejoint").count(), 0);
    assert_eq!(xml.matches("type=\"plane\"").count(), 0);
    assert_eq!(xml.matches("<general ").count(), 0);
    // A robot.toml of another robot is refused, naming the file and the field.
    let g1 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/g1/robot.toml");
    fails(
        &[
            "export-mjcf",
            urdf.to_str().unwrap(),
            "-o",
            dir.path().join("x.xml").to_str().unwrap(),
            "--robot-toml",
            g1.to_str().unwrap(),
        ],
        &["robot.toml", "urdf", "describes"],
    );
    assert!(!dir.path().join("x.xml").exists());
}
