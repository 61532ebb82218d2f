//! The project's own robot assets (`assets/robots/{h1_2,g1}`): mesh-free URDFs with primitive
//! collisions, and their robot.toml. Checked against the real Unitree URDFs and the MuJoCo FK
//! fixtures in `../shared`.

use gbc_core::kinematics::fk::forward_f64;
use gbc_core::math::dquat_from_wxyz;
use gbc_core::robot::simplify::{SimplifyOptions, simplify_urdf};
use gbc_core::robot::{
    Pose, Robot, RobotModel, Shape, UrdfOptions, load_robot, load_urdf, load_urdf_with,
};
use glam::{DMat3, DQuat, DVec3};
use serde_json::Value;
use std::path::{Path, PathBuf};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");
const ASSETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/robots");

struct Case {
    /// Folder under assets/robots and fixture name.
    key: &'static str,
    /// The real URDF, relative to shared/.
    real: &'static str,
    urdf: &'static str,
}

const H1_2: Case = Case {
    key: "h1_2",
    real: "robots/unitree_h1_2/h1_2_handless.urdf",
    urdf: "h1_2.urdf",
};
const G1: Case = Case {
    key: "g1",
    real: "robots/unitree_g1/g1_29dof_rev_1_0.urdf",
    urdf: "g1.urdf",
};

fn real_path(c: &Case) -> PathBuf {
    Path::new(SHARED).join(c.real)
}

fn asset_dir(c: &Case) -> PathBuf {
    Path::new(ASSETS).join(c.key)
}

fn authored(c: &Case) -> RobotModel {
    // Default options: a mesh reference would have to load; there must be none.
    load_urdf(&asset_dir(c).join(c.urdf)).unwrap()
}

/// Per config: joint angles by name, and per link: (name, position, rotation).
type Config = (Vec<(String, f64)>, Vec<(String, DVec3, DQuat)>);

fn fixture_configs(c: &Case) -> Vec<Config> {
    let path = Path::new(SHARED).join(format!("fixtures/fk/{}.json", c.key));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let f = |x: &Value| x.as_f64().unwrap();
    v["configs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|cfg| {
            let joints = cfg["joints"]
                .as_object()
                .unwrap()
                .iter()
                .map(|(n, a)| (n.clone(), f(a)))
                .collect();
            let links = cfg["links"]
                .as_object()
                .unwrap()
                .iter()
                .map(|(n, p)| {
                    let pos = p["pos"].as_array().unwrap();
                    let qu = p["quat_wxyz"].as_array().unwrap();
                    (
                        n.clone(),
                        DVec3::new(f(&pos[0]), f(&pos[1]), f(&pos[2])),
                        dquat_from_wxyz([f(&qu[0]), f(&qu[1]), f(&qu[2]), f(&qu[3])]),
                    )
                })
                .collect();
            (joints, links)
        })
        .collect()
}

fn q_by_name(model: &RobotModel, joints: &[(String, f64)]) -> Vec<f64> {
    let mut q = vec![f64::NAN; model.num_dofs()];
    for (n, a) in joints {
        q[model.dof_index(n).unwrap_or_else(|| panic!("no DoF {n}"))] = *a;
    }
    assert!(
        q.iter().all(|x| x.is_finite()),
        "a DoF without a fixture angle"
    );
    q
}

fn check_fk_against_fixtures(c: &Case) {
    let m = authored(c);
    let configs = fixture_configs(c);
    assert_eq!(configs.len(), 32);
    let mut worst = 0.0f64;
    let mut worst_rot = 0.0f64;
    for (joints, links) in &configs {
        let poses = forward_f64(&m, None, &q_by_name(&m, joints)).unwrap();
        assert_eq!(links.len(), m.links.len(), "same link set");
        for (name, pos, rot) in links {
            let li = m
                .link_index(name)
                .unwrap_or_else(|| panic!("authored URDF lacks link {name}"));
            worst = worst.max((poses[li].translation - *pos).length());
            worst_rot = worst_rot.max(poses[li].rotation.angle_between(*rot));
        }
    }
    assert!(
        worst < 1e-4,
        "{}: worst link position error {worst} m",
        c.key
    );
    assert!(
        worst_rot < 1e-6,
        "{}: worst link rotation error {worst_rot} rad",
        c.key
    );
}

#[test]
fn h1_2_fk_matches_the_mujoco_fixtures() {
    check_fk_against_fixtures(&H1_2);
}

#[test]
fn g1_fk_matches_the_mujoco_fixtures() {
    check_fk_against_fixtures(&G1);
}

/// Joints, limits, inertials: exactly the real robot's (the generator copies them verbatim).
fn check_same_robot(c: &Case) {
    let real = load_urdf_with(&real_path(c), &UrdfOptions::kinematics_only()).unwrap();
    let ours = authored(c);
    assert_eq!(real.name, ours.name);
    assert_eq!(real.dof_names(), ours.dof_names());
    assert_eq!(real.links.len(), ours.links.len());
    for (a, b) in real.links.iter().zip(&ours.links) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.inertial, b.inertial, "inertial of {}", a.name);
    }
    for (a, b) in real.joints.iter().zip(&ours.joints) {
        assert_eq!(a.name, b.name);
        assert_eq!(
            (a.kind, a.parent, a.child),
            (b.kind, b.parent, b.child),
            "{}",
            a.name
        );
        assert_eq!(a.origin, b.origin, "{}", a.name);
        assert_eq!(a.axis, b.axis, "{}", a.name);
        assert_eq!(a.limits, b.limits, "{}", a.name);
        assert_eq!(
            (a.damping, a.friction),
            (b.damping, b.friction),
            "{}",
            a.name
        );
    }
    let (mr, mo) = (real.total_mass(), ours.total_mass());
    assert!((mr - mo).abs() <= 0.01 * mr, "mass {mr} vs {mo}");
    assert_eq!(mr, mo);
}

#[test]
fn h1_2_joints_limits_and_inertials_are_the_real_ones() {
    check_same_robot(&H1_2);
    // README of the real robot: 66.984 kg.
    assert!((authored(&H1_2).total_mass() - 66.984).abs() < 1e-9);
}

#[test]
fn g1_joints_limits_and_inertials_are_the_real_ones() {
    check_same_robot(&G1);
    // README of the real robot: 33.341 kg.
    assert!((authored(&G1).total_mass() - 33.341).abs() < 1e-3);
}

/// Every link that collides in the real URDF collides in ours, with primitives only; no mesh is
/// referenced anywhere (visuals included).
fn check_primitives_only(c: &Case) {
    let text = std::fs::read_to_string(asset_dir(c).join(c.urdf)).unwrap();
    assert!(
        !text.contains("<mesh"),
        "{}: a mesh reference is left",
        c.key
    );
    assert!(
        !text.contains(".STL") && !text.contains(".stl"),
        "{}: a mesh file name is left",
        c.key
    );
    let real = load_urdf_with(&real_path(c), &UrdfOptions::default()).unwrap();
    let ours = authored(c);
    let mut meshed = 0;
    for (a, b) in real.links.iter().zip(&ours.links) {
        for col in &b.collisions {
            assert!(!matches!(col.shape, Shape::ConvexHull { .. }), "{}", b.name);
        }
        if a.collisions
            .iter()
            .any(|c| matches!(c.shape, Shape::ConvexHull { .. }))
        {
            meshed += 1;
            assert!(
                !b.collisions.is_empty(),
                "{}: {} lost its collision",
                c.key,
                a.name
            );
        }
        // The real primitives are kept as they are.
        let real_prims: Vec<_> = a
            .collisions
            .iter()
            .filter(|c| !matches!(c.shape, Shape::ConvexHull { .. }))
            .collect();
        for p in real_prims {
            assert!(
                b.collisions
                    .iter()
                    .any(|q| q.shape == p.shape && q.origin == p.origin),
                "{}: primitive of {} changed",
                c.key,
                a.name
            );
        }
    }
    assert!(meshed >= 15, "{}: only {meshed} meshed links?", c.key);
}

#[test]
fn h1_2_collisions_are_primitives_only() {
    check_primitives_only(&H1_2);
}

#[test]
fn g1_collisions_are_primitives_only() {
    check_primitives_only(&G1);
}

/// The committed URDF is what the generator makes from the real URDF with the committed
/// simplify.toml (the asset README's command), byte for byte.
fn check_regenerates(c: &Case) {
    let dir = asset_dir(c);
    let opts: SimplifyOptions =
        toml::from_str(&std::fs::read_to_string(dir.join("simplify.toml")).unwrap()).unwrap();
    let src = real_path(c);
    let xml = std::fs::read_to_string(&src).unwrap();
    let model = load_urdf(&src).unwrap();
    let name = src.file_name().unwrap().to_string_lossy().into_owned();
    let out = simplify_urdf(&xml, &name, &model, &opts).unwrap();
    let committed = std::fs::read_to_string(dir.join(c.urdf)).unwrap();
    assert!(
        out.urdf == committed,
        "{}: assets differ from the generator's output; rerun it (see README)",
        c.key
    );
    // Every fit covers most of its mesh's hull and does not bloat it (volumes on a grid).
    for f in &out.fits {
        assert!(
            f.coverage >= 0.65,
            "{}: {} covers only {:.0}% of its mesh",
            c.key,
            f.link,
            100.0 * f.coverage
        );
        assert!(
            f.excess <= 0.6,
            "{}: {} adds {:.0}% volume",
            c.key,
            f.link,
            100.0 * f.excess
        );
    }
}

#[test]
fn h1_2_asset_regenerates_from_the_real_urdf() {
    check_regenerates(&H1_2);
}

#[test]
fn g1_asset_regenerates_from_the_real_urdf() {
    check_regenerates(&G1);
}

// ---------------------------------------------------------------------------------------------
// robot.toml

fn robot(c: &Case) -> Robot {
    load_robot(&asset_dir(c).join("robot.toml")).unwrap()
}

/// Lowest world z of a collision shape at `pose`.
fn lowest_z(pose: &Pose, shape: &Shape) -> f64 {
    let corners = |h: DVec3| {
        let mut lo = f64::INFINITY;
        for s in 0..8 {
            let l = DVec3::new(
                if s & 1 == 0 { -h.x } else { h.x },
                if s & 2 == 0 { -h.y } else { h.y },
                if s & 4 == 0 { -h.z } else { h.z },
            );
            lo = lo.min(pose.transform_point(l).z);
        }
        lo
    };
    match shape {
        Shape::Box { half_extents } => corners(*half_extents),
        Shape::Sphere { radius } => pose.translation.z - radius,
        Shape::Capsule { radius, length } => {
            let a = pose.rotation * DVec3::new(0.0, 0.0, 0.5 * length);
            pose.translation.z - a.z.abs() - radius
        }
        Shape::Cylinder { radius, length } => {
            // Lowest point of the rim: centre - |axis_z| * L/2 - r * sqrt(1 - axis_z^2).
            let axis = pose.rotation * DVec3::Z;
            pose.translation.z
                - axis.z.abs() * 0.5 * length
                - radius * (1.0 - axis.z * axis.z).max(0.0).sqrt()
        }
        Shape::ConvexHull { points } => points
            .iter()
            .map(|p| pose.transform_point(*p).z)
            .fold(f64::INFINITY, f64::min),
    }
}

fn check_root_height(c: &Case) {
    let r = robot(c);
    let m = &r.model;
    let poses = forward_f64(m, None, &r.resolved.q0).unwrap();
    let low = |links: &mut dyn Iterator<Item = usize>| {
        links
            .flat_map(|l| m.links[l].collisions.iter().map(move |col| (l, col)))
            .map(|(l, col)| lowest_z(&poses[l].mul(&col.origin), &col.shape))
            .fold(f64::INFINITY, f64::min)
    };
    let feet_low = low(&mut r.resolved.feet.iter().copied());
    assert!(
        feet_low.is_finite(),
        "{}: feet without collision shapes",
        c.key
    );
    let others_low = low(&mut (0..m.links.len()).filter(|l| !r.resolved.feet.contains(l)));
    // In the default pose the feet are what touches the ground.
    assert!(
        others_low > feet_low + 0.02,
        "{}: {others_low} vs feet {feet_low}",
        c.key
    );
    let h = -feet_low;
    assert!(
        (r.desc.default_root_height - h).abs() < 1e-3,
        "{}: default_root_height {} but the feet reach {h:.6} below the pelvis",
        c.key,
        r.desc.default_root_height
    );
    // Level soles in the default pose: each foot frame's z axis within 0.02 rad of vertical.
    for &f in &r.resolved.feet {
        let up = poses[f].rotation * DVec3::Z;
        assert!(
            up.angle_between(DVec3::Z) < 0.02,
            "{}: foot {} tilted",
            c.key,
            m.links[f].name
        );
    }
}

#[test]
fn h1_2_default_root_height_puts_the_feet_on_the_ground() {
    check_root_height(&H1_2);
}

#[test]
fn g1_default_root_height_puts_the_feet_on_the_ground() {
    check_root_height(&G1);
}

const MIRROR: DMat3 = DMat3::from_cols(DVec3::X, DVec3::NEG_Y, DVec3::Z);

/// Max position / rotation disagreement between mirroring q through the description's map and
/// mirroring the resulting link frames (y -> -y), over the links whose frames are mirror images at
/// q = 0 (sensor frames mounted off-centre are not).
fn mirror_error(
    m: &RobotModel,
    dof_mirror: &[usize],
    dof_sign: &[f32],
    link_mirror: &[usize],
    qs: &[Vec<f64>],
) -> (f64, f64, usize) {
    let mirror_pose = |p: &Pose| Pose {
        translation: MIRROR * p.translation,
        rotation: DQuat::from_mat3(&(MIRROR * DMat3::from_quat(p.rotation) * MIRROR)),
    };
    let zero = forward_f64(m, None, &vec![0.0; m.num_dofs()]).unwrap();
    let symmetric: Vec<usize> = (0..m.links.len())
        .filter(|&l| {
            let a = mirror_pose(&zero[l]);
            let b = zero[link_mirror[l]];
            (a.translation - b.translation).length() < 1e-4
                && a.rotation.angle_between(b.rotation) < 1e-3
        })
        .collect();
    let (mut ep, mut er) = (0.0f64, 0.0f64);
    for q in qs {
        let mut qm = vec![0.0; q.len()];
        for i in 0..q.len() {
            qm[dof_mirror[i]] = dof_sign[i] as f64 * q[i];
        }
        let a = forward_f64(m, None, q).unwrap();
        let b = forward_f64(m, None, &qm).unwrap();
        for &l in &symmetric {
            let want = mirror_pose(&a[l]);
            let got = b[link_mirror[l]];
            ep = ep.max((want.translation - got.translation).length());
            er = er.max(want.rotation.angle_between(got.rotation));
        }
    }
    (ep, er, symmetric.len())
}

fn check_symmetry(c: &Case) {
    let r = robot(c);
    let m = &r.model;
    let rd = &r.resolved;
    let qs: Vec<Vec<f64>> = fixture_configs(c)
        .iter()
        .map(|(j, _)| q_by_name(m, j))
        .collect();
    let (ep, er, n) = mirror_error(m, &rd.dof_mirror, &rd.dof_sign, &rd.link_mirror, &qs);
    // Every link that moves is mirror-symmetric at q = 0 and so is checked.
    let moving = m.joints.iter().filter(|j| j.dof.is_some()).count();
    assert!(n > moving, "{}: only {n} links checked", c.key);
    assert!(
        ep < 1e-4 && er < 1e-4,
        "{}: mirror mismatch {ep} m / {er} rad",
        c.key
    );
    // Left/right partners by name.
    for (i, &p) in rd.dof_mirror.iter().enumerate() {
        let (a, b) = (m.dof_names()[i].to_string(), m.dof_names()[p].to_string());
        if let Some(rest) = a.strip_prefix("left_") {
            assert_eq!(b, format!("right_{rest}"));
        } else if !a.starts_with("right_") {
            assert_eq!(a, b, "centre joints mirror to themselves");
        }
    }
    // The check has teeth: one wrong sign (a pitch joint flipped) breaks it by centimetres.
    let knee = m.dof_index("left_knee_joint").unwrap();
    let mut bad = rd.dof_sign.clone();
    bad[knee] = -bad[knee];
    let (ep_bad, _, _) = mirror_error(m, &rd.dof_mirror, &bad, &rd.link_mirror, &qs);
    assert!(
        ep_bad > 0.01,
        "{}: a wrong sign went unnoticed ({ep_bad} m)",
        c.key
    );
}

#[test]
fn h1_2_symmetry_signs_agree_with_fk() {
    check_symmetry(&H1_2);
}

#[test]
fn g1_symmetry_signs_agree_with_fk() {
    check_symmetry(&G1);
}

/// The description resolves to the paper's mapping table and the cited gains / pose.
#[test]
fn h1_2_description_resolves_to_the_cited_values() {
    let r = robot(&H1_2);
    let (m, rd) = (&r.model, &r.resolved);
    let link = |i: usize| m.links[i].name.as_str();
    let mut table: Vec<(String, String, f64)> = rd
        .mapping
        .iter()
        .map(|p| (p.human.clone(), link(p.link).to_string(), p.weight))
        .collect();
    table.sort_by(|a, b| a.0.cmp(&b.0));
    let want = [
        ("L_Ankle", "left_ankle_pitch_link", 4.0),
        ("L_Elbow", "left_elbow_link", 1.5),
        ("L_Hip", "left_hip_yaw_link", 1.0),
        ("L_Knee", "left_knee_link", 1.5),
        ("L_Shoulder", "left_shoulder_pitch_link", 1.0),
        ("L_Wrist", "left_wrist_pitch_link", 2.0),
        ("Pelvis", "pelvis", 1.0),
        ("R_Ankle", "right_ankle_pitch_link", 4.0),
        ("R_Elbow", "right_elbow_link", 1.5),
        ("R_Hip", "right_hip_yaw_link", 1.0),
        ("R_Knee", "right_knee_link", 1.5),
        ("R_Shoulder", "right_shoulder_pitch_link", 1.0),
        ("R_Wrist", "right_wrist_pitch_link", 2.0),
    ];
    let want: Vec<(String, String, f64)> = want
        .iter()
        .map(|(h, l, w)| (h.to_string(), l.to_string(), *w))
        .collect();
    assert_eq!(table, want);
    let d = |n: &str| m.dof_index(n).unwrap();
    assert_eq!(rd.q0[d("left_knee_joint")], 0.79);
    assert_eq!(rd.q0[d("right_ankle_pitch_joint")], -0.52);
    assert_eq!(rd.q0[d("left_hip_roll_joint")], 0.0);
    assert_eq!(
        (
            rd.stiffness[d("left_knee_joint")],
            rd.damping[d("left_knee_joint")]
        ),
        (200.0, 5.0)
    );
    assert_eq!(
        (
            rd.stiffness[d("left_hip_yaw_joint")],
            rd.damping[d("left_hip_yaw_joint")]
        ),
        (150.0, 5.0)
    );
    assert_eq!(
        (
            rd.stiffness[d("right_wrist_yaw_joint")],
            rd.damping[d("right_wrist_yaw_joint")]
        ),
        (10.0, 2.0)
    );
    assert_eq!(
        (rd.stiffness[d("torso_joint")], rd.damping[d("torso_joint")]),
        (200.0, 5.0)
    );
    // URDF effort limits are kept.
    assert_eq!(rd.effort[d("left_knee_joint")], 300.0);
    let names: Vec<&str> = rd
        .single_dof_joints
        .iter()
        .map(|&i| m.dof_names()[i])
        .collect();
    assert_eq!(
        names,
        [
            "left_knee_joint",
            "right_knee_joint",
            "left_elbow_joint",
            "right_elbow_joint"
        ]
    );
}

#[test]
fn g1_description_resolves_to_the_cited_values() {
    let r = robot(&G1);
    let (m, rd) = (&r.model, &r.resolved);
    let link = |i: usize| m.links[i].name.as_str();
    let mut table: Vec<(String, String, f64)> = rd
        .mapping
        .iter()
        .map(|p| (p.human.clone(), link(p.link).to_string(), p.weight))
        .collect();
    table.sort_by(|a, b| a.0.cmp(&b.0));
    let want = [
        ("L_Ankle", "left_ankle_roll_link", 4.0),
        ("L_Elbow", "left_elbow_link", 1.5),
        ("L_Hip", "left_hip_roll_link", 1.0),
        ("L_Knee", "left_knee_link", 1.5),
        ("L_Shoulder", "left_shoulder_roll_link", 1.0),
        ("L_Wrist", "left_wrist_yaw_link", 2.0),
        ("Pelvis", "pelvis", 1.0),
        ("R_Ankle", "right_ankle_roll_link", 4.0),
        ("R_Elbow", "right_elbow_link", 1.5),
        ("R_Hip", "right_hip_roll_link", 1.0),
        ("R_Knee", "right_knee_link", 1.5),
        ("R_Shoulder", "right_shoulder_roll_link", 1.0),
        ("R_Wrist", "right_wrist_yaw_link", 2.0),
    ];
    let want: Vec<(String, String, f64)> = want
        .iter()
        .map(|(h, l, w)| (h.to_string(), l.to_string(), *w))
        .collect();
    assert_eq!(table, want);
    let d = |n: &str| m.dof_index(n).unwrap();
    assert_eq!(rd.q0[d("left_shoulder_roll_joint")], 0.16);
    assert_eq!(rd.q0[d("right_shoulder_roll_joint")], -0.16);
    assert_eq!(rd.q0[d("right_knee_joint")], 0.42);
    assert_eq!(
        (
            rd.stiffness[d("waist_roll_joint")],
            rd.damping[d("waist_roll_joint")]
        ),
        (200.0, 5.0)
    );
    assert_eq!(
        (
            rd.stiffness[d("left_ankle_roll_joint")],
            rd.damping[d("left_ankle_roll_joint")]
        ),
        (20.0, 2.0)
    );
    assert_eq!(
        (
            rd.stiffness[d("left_wrist_pitch_joint")],
            rd.armature[d("left_wrist_pitch_joint")]
        ),
        (40.0, 0.01)
    );
    // The centre joints that turn about x or z flip under the mirror; waist pitch does not.
    assert_eq!(rd.dof_sign[d("waist_yaw_joint")], -1.0);
    assert_eq!(rd.dof_sign[d("waist_roll_joint")], -1.0);
    assert_eq!(rd.dof_sign[d("waist_pitch_joint")], 1.0);
}
