//! `robot.toml` resolution against the real H1-2 URDF: gains, default pose, links, symmetry,
//! mapping table; and bad descriptions that must name the file and the field.

use gbc_core::kinematics::fk::forward_f64;
use gbc_core::robot::description::{Robot, load_robot_with};
use gbc_core::robot::{SMPL_H_JOINT_NAMES, UrdfOptions, load_robot};
use glam::DVec3;
use std::path::{Path, PathBuf};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

fn h1_2_toml() -> String {
    let urdf = PathBuf::from(SHARED).join("robots/unitree_h1_2/h1_2_handless.urdf");
    format!(
        r#"
name = "h1_2"
urdf = "{}"
feet = ["left_ankle_roll_link", "right_ankle_roll_link"]
end_effectors = ["left_wrist_yaw_link", "right_wrist_yaw_link", "left_ankle_roll_link", "right_ankle_roll_link"]
torso_link = "torso_link"
default_root_height = 1.03
single_dof_joints = [".*_knee_joint", ".*_elbow_joint"]
calibration_poses = [{{ ".*_shoulder_roll_joint" = 0.0, "left_elbow_joint" = 1.2, "right_elbow_joint" = 1.2 }}]

[default_pose]
".*_hip_pitch_joint" = -0.4
".*_knee_joint" = 0.8
".*_ankle_pitch_joint" = -0.4

[[pd_gains]]
joints = ".*_hip_pitch_joint"
stiffness = 300.0
damping = 6.0

[[pd_gains]]
joints = ".*_hip_.*|.*_knee_joint"
stiffness = 200.0
damping = 5.0
armature = 0.01

[[pd_gains]]
joints = ".*_ankle_.*"
stiffness = 40.0
damping = 2.0
effort_limit = 50.0

[[pd_gains]]
joints = "torso_joint|.*_shoulder_.*|.*_elbow_joint|.*_wrist_.*"
stiffness = 100.0
damping = 2.0
friction = 0.1

[[mapping]]
human = "Pelvis"
robot = "pelvis"

[[mapping]]
human = ".*_Hip"
robot = ".*_hip_roll_link"

[[mapping]]
human = "[LR]_Knee"
robot = ".*_knee_link"

[[mapping]]
human = ".*_Ankle"
robot = ".*_ankle_roll_link"
weight = 2.0

[[mapping]]
human = ".*_Elbow"
robot = ".*_elbow_link"

[[mapping]]
human = ".*_Wrist"
robot = ".*_wrist_yaw_link"

[[mapping]]
human = "Spine3"
robot = "torso_link"

[symmetry]
pairs = [["left_(.*)", "right_$1"]]
sign_flip = [".*_roll_joint", ".*_yaw_joint", "torso_joint"]
"#,
        urdf.display()
    )
}

fn write(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("robot.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn load(text: &str) -> (tempfile::TempDir, PathBuf, gbc_core::Result<Robot>) {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(tmp.path(), text);
    let r = load_robot_with(&p, &UrdfOptions::kinematics_only());
    (tmp, p, r)
}

#[test]
fn h1_2_description_resolves() {
    let (_tmp, _p, r) = load(&h1_2_toml());
    let robot = r.unwrap();
    let (m, r) = (&robot.model, &robot.resolved);
    let d = |n: &str| m.dof_index(n).unwrap();
    let l = |n: &str| m.link_index(n).unwrap();
    // First matching pd_gains entry wins.
    assert_eq!(r.stiffness[d("left_hip_pitch_joint")], 300.0);
    assert_eq!(r.damping[d("left_hip_pitch_joint")], 6.0);
    assert_eq!(r.armature[d("left_hip_pitch_joint")], 0.0);
    assert_eq!(r.stiffness[d("right_hip_yaw_joint")], 200.0);
    assert_eq!(r.armature[d("left_knee_joint")], 0.01);
    assert_eq!(r.stiffness[d("torso_joint")], 100.0);
    assert_eq!(r.friction[d("left_wrist_yaw_joint")], 0.1);
    assert_eq!(r.effort[d("left_ankle_pitch_joint")], 50.0);
    let hip = m.joints[m.joint_index("left_hip_yaw_joint").unwrap()]
        .limits
        .effort;
    assert_eq!(r.effort[d("left_hip_yaw_joint")], hip);
    assert!(hip.is_finite() && hip > 0.0);
    // Default pose and calibration pose.
    assert_eq!(r.q0[d("right_hip_pitch_joint")], -0.4);
    assert_eq!(r.q0[d("left_knee_joint")], 0.8);
    assert_eq!(r.q0[d("torso_joint")], 0.0);
    assert_eq!(r.q0.iter().filter(|&&x| x != 0.0).count(), 6);
    assert_eq!(r.calibration_q.len(), 1);
    assert_eq!(r.calibration_q[0][d("right_elbow_joint")], 1.2);
    // Links.
    assert_eq!(r.base_link, 0);
    assert_eq!(r.torso_link, Some(l("torso_link")));
    assert_eq!(
        r.feet,
        [l("left_ankle_roll_link"), l("right_ankle_roll_link")]
    );
    assert_eq!(r.end_effectors.len(), 4);
    let mut single = vec![
        d("left_knee_joint"),
        d("right_knee_joint"),
        d("left_elbow_joint"),
        d("right_elbow_joint"),
    ];
    single.sort();
    assert_eq!(r.single_dof_joints, single);
    // Symmetry: an involution pairing left with right, centre joints / links on themselves.
    assert_eq!(
        r.dof_mirror[d("left_hip_yaw_joint")],
        d("right_hip_yaw_joint")
    );
    assert_eq!(
        r.dof_mirror[d("right_wrist_pitch_joint")],
        d("left_wrist_pitch_joint")
    );
    assert_eq!(r.dof_mirror[d("torso_joint")], d("torso_joint"));
    for i in 0..m.num_dofs() {
        assert_eq!(r.dof_mirror[r.dof_mirror[i]], i);
    }
    assert_eq!(r.dof_sign[d("left_hip_roll_joint")], -1.0);
    assert_eq!(r.dof_sign[d("torso_joint")], -1.0);
    assert_eq!(r.dof_sign[d("left_knee_joint")], 1.0);
    assert_eq!(r.link_mirror[l("left_knee_link")], l("right_knee_link"));
    assert_eq!(r.link_mirror[0], 0);
    assert_eq!(r.link_mirror[l("logo_link")], l("logo_link"));
    // Mapping, expanded by side.
    assert_eq!(r.mapping.len(), 12);
    let find = |h: &str| r.mapping.iter().find(|p| p.human == h).unwrap();
    assert_eq!(find("L_Hip").link, l("left_hip_roll_link"));
    assert_eq!(find("R_Hip").link, l("right_hip_roll_link"));
    assert_eq!(find("Pelvis").link, 0);
    assert_eq!(find("R_Ankle").weight, 2.0);
    assert_eq!(find("Spine3").link, l("torso_link"));
    assert!(
        r.mapping
            .iter()
            .all(|p| SMPL_H_JOINT_NAMES.contains(&p.human.as_str()))
    );
}

/// The mirror maps say what the sagittal mirror does to a configuration; check it physically:
/// FK of the mirrored configuration puts each link's partner at the reflected position.
#[test]
fn mirrored_configuration_mirrors_link_positions() {
    let (_tmp, _p, r) = load(&h1_2_toml());
    let robot = r.unwrap();
    let (m, r) = (&robot.model, &robot.resolved);
    let n = m.num_dofs();
    let q: Vec<f64> = (0..n).map(|i| 0.3 * ((i as f64) * 1.7).sin()).collect();
    let mut qm = vec![0.0; n];
    for i in 0..n {
        qm[r.dof_mirror[i]] = r.dof_sign[i] as f64 * q[i];
    }
    let a = forward_f64(m, None, &q).unwrap();
    let b = forward_f64(m, None, &qm).unwrap();
    let zero = forward_f64(m, None, &vec![0.0; n]).unwrap();
    let reflect = |p: DVec3| DVec3::new(p.x, -p.y, p.z);
    let (mut worst, mut checked) = (0.0f64, 0);
    for l in 0..m.links.len() {
        let partner = r.link_mirror[l];
        // Sensors (imu, camera) sit off the sagittal plane on the real robot: skip links that are
        // not mirror images of their partner already in the zero pose.
        if (zero[partner].translation - reflect(zero[l].translation))
            .abs()
            .max_element()
            > 1e-9
        {
            eprintln!("  skipped (asymmetric at rest): {}", m.links[l].name);
            continue;
        }
        checked += 1;
        worst = worst.max(
            (b[partner].translation - reflect(a[l].translation))
                .abs()
                .max_element(),
        );
    }
    eprintln!("h1_2 mirror: {checked} links, max link position deviation {worst:.3e} m");
    assert!(checked >= 28);
    assert!(worst < 1e-9, "mirror maps do not mirror the robot: {worst}");
}

#[test]
fn synthetic_robot_with_meshes_via_load_robot() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = r#"<robot name="duo">
      <link name="trunk"><inertial><mass value="3"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <link name="left_leg"><collision><geometry><box size="0.1 0.1 0.4"/></geometry></collision></link>
      <link name="right_leg"><collision><geometry><box size="0.1 0.1 0.4"/></geometry></collision></link>
      <joint name="left_hip" type="revolute"><parent link="trunk"/><child link="left_leg"/>
        <origin xyz="0 0.1 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="30" velocity="5"/></joint>
      <joint name="right_hip" type="revolute"><parent link="trunk"/><child link="right_leg"/>
        <origin xyz="0 -0.1 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="30" velocity="5"/></joint>
    </robot>"#;
    std::fs::create_dir_all(tmp.path().join("urdf")).unwrap();
    std::fs::write(tmp.path().join("urdf/duo.urdf"), urdf).unwrap();
    let toml = r#"
name = "duo"
urdf = "urdf/duo.urdf"
feet = ["left_leg", "right_leg"]
default_root_height = 0.5
[default_pose]
"left_hip" = 0.2
"right_hip" = 0.2
[[pd_gains]]
joints = ".*"
stiffness = 10.0
damping = 1.0
[[mapping]]
human = "[LR]_Hip"
robot = ".*_leg"
[symmetry]
pairs = [["left_(.*)", "right_${1}"]]
side_words = ["left", "right"]
"#;
    let p = write(tmp.path(), toml);
    let robot = load_robot(&p).unwrap();
    assert_eq!(robot.dir, tmp.path());
    assert_eq!(robot.resolved.q0, [0.2, 0.2]);
    assert_eq!(robot.resolved.dof_mirror, [1, 0]);
    assert_eq!(robot.resolved.dof_sign, [1.0, 1.0]);
    assert_eq!(robot.resolved.effort, [30.0, 30.0]);
    assert_eq!(robot.resolved.mapping.len(), 2);
    assert_eq!(robot.resolved.mapping[0].link, 1);
    assert_eq!(robot.resolved.mapping[1].link, 2);
}

/// Loads a mutated description and checks the error names the file and every part in `parts`.
fn bad(from: &str, to: &str, parts: &[&str]) {
    let base = h1_2_toml();
    assert!(base.contains(from), "test bug: `{from}` not in the toml");
    let (_tmp, path, r) = load(&base.replacen(from, to, 1));
    let msg = match r {
        Ok(_) => panic!("accepted: {from} -> {to}"),
        Err(e) => e.to_string(),
    };
    eprintln!("{msg}");
    assert!(
        msg.contains(&path.display().to_string()),
        "no file in: {msg}"
    );
    for p in parts {
        assert!(msg.contains(p), "`{p}` not in: {msg}");
    }
}

#[test]
fn unknown_key() {
    bad(
        "stiffness = 300.0",
        "stifness = 300.0",
        &["stifness", "did you mean `stiffness`"],
    );
    bad("torso_link = ", "torso_links = ", &["torso_links"]);
}

#[test]
fn wrong_type() {
    bad(
        "stiffness = 300.0",
        "stiffness = \"high\"",
        &["pd_gains[0].stiffness"],
    );
    bad(
        "default_root_height = 1.03",
        "default_root_height = [1]",
        &["default_root_height"],
    );
}

#[test]
fn mapping_regex_matching_nothing() {
    bad(
        "robot = \".*_knee_link\"",
        "robot = \".*_shin_link\"",
        &["mapping[2].robot", "`.*_shin_link` matches no robot link"],
    );
    bad(
        "human = \"Spine3\"",
        "human = \"Spine4\"",
        &["mapping[6].human", "matches no SMPL+H joint"],
    );
}

#[test]
fn mapping_matching_two_links() {
    bad(
        "human = \"Spine3\"\nrobot = \"torso_link\"",
        "human = \"Spine3\"\nrobot = \"torso_link|pelvis\"",
        &[
            "mapping[6].robot",
            "matches two robot links",
            "`Spine3`",
            "`pelvis`",
            "`torso_link`",
        ],
    );
    // Anchored: `knee` alone does not match `left_knee_link`.
    bad(
        "robot = \".*_knee_link\"",
        "robot = \"knee\"",
        &["mapping[2].robot"],
    );
    bad(
        "human = \"[LR]_Knee\"",
        "human = \"[LR]_Hip\"",
        &[
            "mapping[2].human",
            "`L_Hip` is already mapped by mapping[1]",
        ],
    );
}

#[test]
fn gains_and_names() {
    bad(
        "joints = \"torso_joint|",
        "joints = \"",
        &["pd_gains", "`torso_joint`"],
    );
}

#[test]
fn resolution_errors_name_field_and_value() {
    bad(
        "joints = \".*_ankle_.*\"",
        "joints = \".*_toe_.*\"",
        &["pd_gains[2].joints", "matches no actuated joint"],
    );
    bad(
        "feet = [\"left_ankle_roll_link\", \"right_ankle_roll_link\"]",
        "feet = [\"left_ankle_roll_link\", \"right_foot\"]",
        &["feet[1]", "`right_foot`"],
    );
    bad(
        "torso_link = \"torso_link\"",
        "torso_link = \"torso\"",
        &["torso_link", "did you mean `torso_link`"],
    );
    bad(
        "\".*_knee_joint\" = 0.8",
        "\".*_kne_joint\" = 0.8",
        &["default_pose", ".*_kne_joint", "matches no actuated joint"],
    );
    bad(
        "joints = \".*_hip_pitch_joint\"",
        "joints = \"(.*_hip\"",
        &["pd_gains[0].joints", "bad regex"],
    );
    bad(
        "pairs = [[\"left_(.*)\", \"right_$1\"]]",
        "pairs = [[\"(.*)_link\", \"$1_body\"]]",
        &["symmetry.pairs[0]", "does not exist"],
    );
    bad(
        "[\".*_roll_joint\"",
        "[\"left_.*_roll_joint\"",
        &["symmetry.sign_flip", "must both flip sign"],
    );
    bad(
        "single_dof_joints = [\".*_knee_joint\"",
        "single_dof_joints = [\".*_shin_joint\"",
        &["single_dof_joints[0]"],
    );
}
