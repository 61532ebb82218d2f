//! URDF loading: the real H1-2 / G1 files with their meshes, a never-seen synthetic robot with
//! hand-computed FK, and bad input that must give errors naming the file and the element.

use gbc_core::CoreError;
use gbc_core::kinematics::fk::{FkTree, LinkPose, forward_f64};
use gbc_core::robot::urdf::resolve_mesh_path;
use gbc_core::robot::{
    JointKind, MeshFallback, RobotModel, Shape, UrdfOptions, load_urdf, load_urdf_str,
    load_urdf_with,
};
use glam::{DQuat, DVec3};
use serde_json::Value;
use std::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2};
use std::path::{Path, PathBuf};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

fn fixture_joint_names(robot: &str) -> Vec<String> {
    let text = std::fs::read_to_string(format!("{SHARED}/fixtures/fk/{robot}.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    v["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap().to_string())
        .collect()
}

/// Sum of every `<mass value="...">` in the file, read independently of the loader.
fn masses_in_text(text: &str) -> f64 {
    let re = regex::Regex::new(r#"<mass\s+value\s*=\s*"([^"]+)""#).unwrap();
    re.captures_iter(text)
        .map(|c| c[1].trim().parse::<f64>().unwrap())
        .sum()
}

fn check_real(robot: &str, rel: &str, dof: usize) -> RobotModel {
    let path = PathBuf::from(SHARED).join(rel);
    let t = std::time::Instant::now();
    let m = load_urdf(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(m.num_dofs(), dof);
    assert_eq!(m.dof_names(), fixture_joint_names(robot));
    assert_eq!(m.links[0].name, "pelvis");
    // Invariants of the model.
    for (j, joint) in m.joints.iter().enumerate() {
        assert_eq!(joint.child, j + 1);
        assert!(joint.parent < joint.child);
        assert_eq!(m.links[joint.child].parent_joint, Some(j));
        assert!((joint.axis.length() - 1.0).abs() < 1e-12);
    }
    for (i, &j) in m.dofs.iter().enumerate() {
        assert_eq!(m.joints[j].dof, Some(i));
    }
    // Collisions outside comments, counted independently of the loader: every mesh became a
    // non-empty hull whose lower bounding-box corner is that of the STL's vertices; the
    // primitives stayed primitives.
    let uncommented = regex::Regex::new(r"(?s)<!--.*?-->")
        .unwrap()
        .replace_all(&text, "");
    let blocks: Vec<&str> = regex::Regex::new(r"(?s)<collision.*?</collision>")
        .unwrap()
        .find_iter(&uncommented)
        .map(|b| b.as_str())
        .collect();
    let n_mesh = blocks.iter().filter(|b| b.contains("<mesh")).count();
    let all: Vec<&Shape> = m
        .links
        .iter()
        .flat_map(|l| l.collisions.iter().map(|c| &c.shape))
        .collect();
    assert_eq!(all.len(), blocks.len());
    assert_eq!(
        all.iter()
            .filter(|s| matches!(s, Shape::ConvexHull { .. }))
            .count(),
        n_mesh
    );
    let hulls = n_mesh;
    for l in &m.links {
        for c in &l.collisions {
            let Shape::ConvexHull { points } = &c.shape else {
                continue;
            };
            assert!(
                points.len() >= 4,
                "{}: {} hull points",
                l.name,
                points.len()
            );
            let file = c.source.strip_prefix("mesh:").unwrap();
            let mut f = std::fs::File::open(file).unwrap();
            let raw = stl_io::read_stl(&mut f).unwrap();
            let lo = raw.vertices.iter().fold(DVec3::INFINITY, |a, v| {
                a.min(DVec3::new(v.0[0] as f64, v.0[1] as f64, v.0[2] as f64))
            });
            let hlo = points.iter().fold(DVec3::INFINITY, |a, p| a.min(*p));
            assert!(
                (lo - hlo).abs().max_element() < 1e-6,
                "{}: hull bbox",
                l.name
            );
            assert!(points.len() < raw.vertices.len());
        }
    }
    let mass = m.total_mass();
    assert!((mass - masses_in_text(&text)).abs() < 1e-9);
    assert!(mass > 20.0 && mass < 80.0, "implausible mass {mass}");
    let hull_pts: usize = m
        .links
        .iter()
        .flat_map(|l| &l.collisions)
        .map(|c| match &c.shape {
            Shape::ConvexHull { points } => points.len(),
            _ => 0,
        })
        .sum();
    eprintln!(
        "{robot}: {} links, {} dofs, total mass {mass:.4} kg, {hulls} mesh hulls ({hull_pts} points), loaded in {:.2?}",
        m.links.len(),
        m.num_dofs(),
        t.elapsed()
    );
    m
}

#[test]
fn h1_2_loads_with_meshes() {
    let m = check_real("h1_2", "robots/unitree_h1_2/h1_2_handless.urdf", 27);
    assert_eq!(m.links.len(), 32);
    let knee = &m.joints[m.joint_index("left_knee_joint").unwrap()];
    assert_eq!(knee.kind, JointKind::Revolute);
    assert_eq!((knee.limits.lower, knee.limits.upper), (-0.12, 2.19));
}

#[test]
fn g1_loads_with_meshes() {
    let m = check_real("g1", "robots/unitree_g1/g1_29dof_rev_1_0.urdf", 29);
    assert_eq!(m.links.len(), 39);
}

// ------------------------------------------------------------------------------------------
// A synthetic robot nobody has seen: files in a temp ROS-like package.

const CUBE_STL: &str = "solid cube\n";

/// ASCII STL of the cube [-0.5, 0.5]^3 (12 triangles).
fn cube_stl() -> String {
    let mut s = String::from(CUBE_STL);
    let c = |i: u32| if i == 0 { -0.5 } else { 0.5 };
    // Two triangles per face, axis a fixed at side v.
    for a in 0..3 {
        for v in 0..2u32 {
            let (b, d) = ((a + 1) % 3, (a + 2) % 3);
            let corner = |i: u32, j: u32| {
                let mut p = [0.0f64; 3];
                p[a] = c(v);
                p[b] = c(i);
                p[d] = c(j);
                format!("      vertex {} {} {}\n", p[0], p[1], p[2])
            };
            for tri in [[(0, 0), (1, 0), (1, 1)], [(0, 0), (1, 1), (0, 1)]] {
                s.push_str("  facet normal 0 0 0\n    outer loop\n");
                for (i, j) in tri {
                    s.push_str(&corner(i, j));
                }
                s.push_str("    endloop\n  endfacet\n");
            }
        }
    }
    s.push_str("endsolid cube\n");
    s
}

/// Links and joints are deliberately listed out of tree order: the elbow joint comes first in
/// the file, so the DoF order (file order) differs from the tree order.
const ARM_URDF: &str = r#"<?xml version="1.0"?>
<robot name="arm3">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="tool">
    <inertial><mass value="0.5"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <visual><geometry><box size="1 1 1"/></geometry><material><color rgba="1 0 0 1"/></material></visual>
    <collision><origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><mesh filename="package://arm_pkg/meshes/cube.stl" scale="2 1 1"/></geometry></collision>
  </link>
  <joint name="j_elbow" type="continuous">
    <origin xyz="0.2 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="slider"/><child link="arm"/>
    <axis xyz="1 1 0"/>
  </joint>
  <link name="base">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="2"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>
    <collision><geometry><cylinder radius="0.1" length="0.2"/></geometry></collision>
    <collision name="bumper"><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="arm">
    <inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <collision><geometry><mesh filename="../meshes/tet.obj"/></geometry></collision>
    <collision><geometry><capsule radius="0.02" length="0.3"/></geometry></collision>
  </link>
  <link name="slider"/>
  <link name="marker"/>
  <joint name="j_marker" type="fixed">
    <origin xyz="0 -0.1 0" rpy="0 1.5707963267948966 0"/>
    <parent link="base"/><child link="marker"/>
  </joint>
  <joint name="j_slide" type="prismatic">
    <origin xyz="0 0 0.1" rpy="0 0 1.5707963267948966"/>
    <parent link="base"/><child link="slider"/>
    <axis xyz="0 0 2"/>
    <limit lower="-0.5" upper="0.5" effort="0" velocity="0"/>
    <dynamics damping="0.7" friction="0.1"/>
  </joint>
  <joint name="j_tool" type="fixed">
    <origin xyz="0 0.3 0" rpy="0 0 0"/>
    <parent link="arm"/><child link="tool"/>
  </joint>
</robot>
"#;

const TET_OBJ: &str = "# tetrahedron\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0.1 0.1 0.1\nf 1 2 3\n";

/// `dir/arm_pkg/{urdf/arm3.urdf, meshes/cube.stl, meshes/tet.obj}`; returns the URDF path.
fn write_arm(dir: &Path, urdf: &str) -> PathBuf {
    let pkg = dir.join("arm_pkg");
    std::fs::create_dir_all(pkg.join("urdf")).unwrap();
    std::fs::create_dir_all(pkg.join("meshes")).unwrap();
    std::fs::write(pkg.join("meshes/cube.stl"), cube_stl()).unwrap();
    std::fs::write(pkg.join("meshes/tet.obj"), TET_OBJ).unwrap();
    let p = pkg.join("urdf/arm3.urdf");
    std::fs::write(&p, urdf).unwrap();
    p
}

fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
    (a - b).abs().max_element() < tol
}

#[test]
fn synthetic_arm_structure() {
    let tmp = tempfile::tempdir().unwrap();
    let path = write_arm(tmp.path(), ARM_URDF);
    let m = load_urdf(&path).unwrap();
    assert_eq!(m.name, "arm3");
    let names: Vec<&str> = m.links.iter().map(|l| l.name.as_str()).collect();
    // Depth-first from the root, siblings in joint file order (j_marker before j_slide).
    assert_eq!(names, ["base", "marker", "slider", "arm", "tool"]);
    let jn: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(jn, ["j_marker", "j_slide", "j_elbow", "j_tool"]);
    assert_eq!(m.dof_names(), ["j_elbow", "j_slide"]);
    let slide = &m.joints[m.joint_index("j_slide").unwrap()];
    assert_eq!(slide.kind, JointKind::Prismatic);
    assert_eq!(slide.axis, DVec3::Z);
    assert_eq!((slide.limits.lower, slide.limits.upper), (-0.5, 0.5));
    assert!(slide.limits.velocity.is_infinite() && slide.limits.effort.is_infinite());
    assert_eq!((slide.damping, slide.friction), (0.7, 0.1));
    let elbow = &m.joints[m.joint_index("j_elbow").unwrap()];
    assert_eq!(elbow.kind, JointKind::Continuous);
    assert!(elbow.limits.lower == f64::NEG_INFINITY && elbow.limits.upper == f64::INFINITY);
    assert!(close(
        elbow.axis,
        DVec3::new(FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0),
        1e-15
    ));
    assert_eq!(m.total_mass(), 3.5);
    let base = &m.links[0];
    assert_eq!(base.inertial.inertia, [0.1, 0.0, 0.0, 0.2, 0.0, 0.3]);
    assert_eq!(base.inertial.origin.translation, DVec3::new(0.0, 0.0, 0.1));
    assert_eq!(
        base.collisions[0].shape,
        Shape::Cylinder {
            radius: 0.1,
            length: 0.2
        }
    );
    assert_eq!(base.collisions[1].shape, Shape::Sphere { radius: 0.05 });
    assert_eq!(base.collisions[1].source, "bumper");
    // package:// mesh with scale: the 8 corners of a 2 x 1 x 1 box.
    let tool = &m.links[m.link_index("tool").unwrap()];
    let Shape::ConvexHull { points } = &tool.collisions[0].shape else {
        panic!("not a hull")
    };
    assert_eq!(points.len(), 8);
    assert!(points.iter().all(|p| p.abs() == DVec3::new(1.0, 0.5, 0.5)));
    assert_eq!(
        tool.collisions[0].origin.translation,
        DVec3::new(0.0, 0.0, 0.05)
    );
    // Relative OBJ: the interior point is not on the hull.
    let arm = &m.links[m.link_index("arm").unwrap()];
    let Shape::ConvexHull { points } = &arm.collisions[0].shape else {
        panic!("not a hull")
    };
    assert_eq!(points.len(), 4);
    assert_eq!(
        arm.collisions[1].shape,
        Shape::Capsule {
            radius: 0.02,
            length: 0.3
        }
    );
    // Without meshes: only the primitives are left.
    let k = load_urdf_with(&path, &UrdfOptions::kinematics_only()).unwrap();
    assert_eq!(k.links.iter().map(|l| l.collisions.len()).sum::<usize>(), 3);
}

#[test]
fn synthetic_arm_fk_matches_hand_computation() {
    let tmp = tempfile::tempdir().unwrap();
    let m = load_urdf(&write_arm(tmp.path(), ARM_URDF)).unwrap();
    // q in dof order: [j_elbow, j_slide].
    let q = [FRAC_PI_2, 0.25];
    let poses = forward_f64(&m, None, &q).unwrap();
    let at = |n: &str| poses[m.link_index(n).unwrap()];
    // marker: (0,-0.1,0), pitched 90 deg: its x axis points down.
    assert!(close(
        at("marker").translation,
        DVec3::new(0.0, -0.1, 0.0),
        1e-15
    ));
    assert!(close(
        at("marker").rotation * DVec3::X,
        DVec3::new(0.0, 0.0, -1.0),
        1e-15
    ));
    // slider: 0.1 up, yawed 90 deg, then 0.25 along its (unit) z.
    assert!(close(
        at("slider").translation,
        DVec3::new(0.0, 0.0, 0.35),
        1e-15
    ));
    assert!(close(at("slider").rotation * DVec3::X, DVec3::Y, 1e-15));
    // arm: 0.2 along the slider's x (= world y); rotation Rz(90) Rx(90) R((1,1,0)/sqrt2, 90).
    let arm = at("arm");
    assert!(close(arm.translation, DVec3::new(0.0, 0.2, 0.35), 1e-15));
    let h = 0.5;
    let s = FRAC_1_SQRT_2;
    assert!(close(arm.rotation * DVec3::X, DVec3::new(-s, h, h), 1e-15));
    assert!(close(arm.rotation * DVec3::Y, DVec3::new(s, h, h), 1e-15));
    assert!(close(
        arm.rotation * DVec3::Z,
        DVec3::new(0.0, s, -s),
        1e-15
    ));
    // tool: 0.3 along the arm's y.
    assert!(close(
        at("tool").translation,
        DVec3::new(0.3 * s, 0.35, 0.5),
        1e-15
    ));
    assert!(at("tool").rotation.angle_between(arm.rotation) < 1e-12);

    // The f32 tree gives the same, with and without a floating root.
    let tree = FkTree::new(&m).unwrap();
    let mut out = vec![LinkPose::IDENTITY; m.links.len()];
    tree.forward(None, &[FRAC_PI_2 as f32, 0.25], &mut out)
        .unwrap();
    let tool = out[m.link_index("tool").unwrap()];
    assert!(close(
        DVec3::from_array(tool.pos.map(f64::from)),
        DVec3::new(0.3 * s, 0.35, 0.5),
        1e-6
    ));
    // Root 1 m up and yawed 180 deg: x, y negate, z shifts.
    let yaw = DQuat::from_rotation_z(std::f64::consts::PI);
    let root = [
        0.0,
        0.0,
        1.0,
        yaw.w as f32,
        yaw.x as f32,
        yaw.y as f32,
        yaw.z as f32,
    ];
    tree.forward(Some(&root), &[FRAC_PI_2 as f32, 0.25], &mut out)
        .unwrap();
    let tool = out[m.link_index("tool").unwrap()];
    assert!(close(
        DVec3::from_array(tool.pos.map(f64::from)),
        DVec3::new(-0.3 * s, -0.35, 1.5),
        1e-6
    ));
    // A prismatic move is pure translation: at q_slide = -0.5 the slider sits at z = -0.4.
    let p = forward_f64(&m, None, &[0.0, -0.5]).unwrap();
    assert!(close(
        p[m.link_index("slider").unwrap()].translation,
        DVec3::new(0.0, 0.0, -0.4),
        1e-15
    ));
}

#[test]
fn package_paths_resolve_from_several_layouts() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = write_arm(tmp.path(), ARM_URDF);
    let dir = urdf.parent().unwrap();
    let want = tmp.path().join("arm_pkg/meshes/cube.stl");
    assert_eq!(
        resolve_mesh_path("package://arm_pkg/meshes/cube.stl", dir).unwrap(),
        want
    );
    // A package name that is no folder: REST relative to the URDF's parent.
    assert_eq!(
        resolve_mesh_path("package://other/meshes/cube.stl", dir).unwrap(),
        want
    );
    let abs = format!("file://{}", want.display());
    assert_eq!(
        resolve_mesh_path(&abs, Path::new("/nonexistent")).unwrap(),
        want
    );
    assert_eq!(
        resolve_mesh_path(want.to_str().unwrap(), Path::new("/")).unwrap(),
        want
    );
    assert!(resolve_mesh_path("package://arm_pkg/meshes/nope.stl", dir).is_err());
    // From a string with an explicit base dir.
    let m = load_urdf_str(ARM_URDF, dir, Path::new("inline.urdf")).unwrap();
    assert_eq!(m.source, PathBuf::from("inline.urdf"));
}

// ------------------------------------------------------------------------------------------
// Bad input: an error naming the file and the element, never a panic.

fn load_bad(name: &str, text: &str) -> (PathBuf, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_arm(tmp.path(), ARM_URDF)
        .parent()
        .unwrap()
        .to_path_buf();
    let out = load_bad_in(&dir, name, text);
    drop(tmp);
    out
}

/// Writes `text` as `dir/name` and loads it, expecting an error that names the file.
fn load_bad_in(dir: &Path, name: &str, text: &str) -> (PathBuf, String) {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let msg = match load_urdf(&path) {
        Ok(_) => panic!("{name}: loaded a bad URDF"),
        Err(e) => e.to_string(),
    };
    assert!(
        msg.contains(&path.display().to_string()),
        "{name}: message lacks the file: {msg}"
    );
    eprintln!("{name}: {msg}");
    (path, msg)
}

fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "`{p}` not in: {msg}");
    }
}

#[test]
fn malformed_xml() {
    let (_, m) = load_bad(
        "mal1.urdf",
        "<robot name=\"r\">\n  <link name=\"a\">\n  </robot>\n",
    );
    assert_has(&m, &["<link name=\"a\">", "malformed XML"]);
    let (_, m) = load_bad(
        "mal2.urdf",
        "<robot name=\"r\">\n  <link name=a/>\n</robot>\n",
    );
    assert_has(&m, &["<robot name=\"r\">", "Line: 2"]);
    let (_, m) = load_bad("mal3.urdf", "");
    assert_has(&m, &["no XML element"]);
    let (_, m) = load_bad("mal4.urdf", "<sdf><model/></sdf>");
    assert_has(&m, &["<sdf>", "<robot>"]);
}

#[test]
fn truncated_urdf() {
    let full = std::fs::read_to_string(format!("{SHARED}/robots/unitree_h1_2/h1_2_handless.urdf"))
        .unwrap();
    let cut = &full[..full.find("name=\"left_knee_joint\"").unwrap() + 40];
    let (_, m) = load_bad("trunc.urdf", cut);
    assert_has(
        &m,
        &[
            "<robot name=\"h1_2\"> > <joint name=\"left_knee_joint\">",
            "truncated",
        ],
    );
}

#[test]
fn element_level_schema_errors_are_pinned() {
    // A joint without <child>: urdf-rs's message plus which joint.
    let text = ARM_URDF.replace(
        "<parent link=\"arm\"/><child link=\"tool\"/>",
        "<parent link=\"arm\"/>",
    );
    let (_, m) = load_bad("nochild.urdf", &text);
    assert_has(&m, &["<joint name=\"j_tool\">", "child"]);
    let text = ARM_URDF.replace("<mass value=\"2\"/>", "<mass value=\"heavy\"/>");
    let (_, m) = load_bad("badmass.urdf", &text);
    assert_has(&m, &["<link name=\"base\">"]);
}

#[test]
fn missing_mesh() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_arm(tmp.path(), ARM_URDF)
        .parent()
        .unwrap()
        .to_path_buf();
    let text = ARM_URDF.replace("meshes/cube.stl", "meshes/gone.stl");
    let (path, m) = load_bad_in(&dir, "nomesh.urdf", &text);
    assert_has(&m, &["package://arm_pkg/meshes/gone.stl", "not found"]);
    let skip = UrdfOptions {
        load_meshes: true,
        mesh_fallback: MeshFallback::Skip,
    };
    let model = load_urdf_with(&path, &skip).unwrap();
    assert!(
        model.links[model.link_index("tool").unwrap()]
            .collisions
            .is_empty()
    );
    assert!(matches!(load_urdf(&path), Err(CoreError::Mesh { .. })));
    // Unsupported format: an error naming the file, or dropped under Skip.
    let dae = ARM_URDF.replace("../meshes/tet.obj", "../meshes/tet.dae");
    std::fs::write(dir.join("../meshes/tet.dae"), "<COLLADA/>").unwrap();
    let (path, m) = load_bad_in(&dir, "dae.urdf", &dae);
    assert_has(&m, &["tet.dae", "unsupported mesh format"]);
    let model = load_urdf_with(&path, &skip).unwrap();
    assert_eq!(
        model.links[model.link_index("arm").unwrap()]
            .collisions
            .len(),
        1
    );
    // A file that is not an STL.
    std::fs::write(dir.join("../meshes/cube.stl"), "not an stl").unwrap();
    let (_, m) = load_bad_in(&dir, "badstl.urdf", ARM_URDF);
    assert_has(&m, &["cube.stl"]);
}

#[test]
fn joint_with_missing_link() {
    let text = ARM_URDF.replace(
        "<parent link=\"arm\"/><child link=\"tool\"/>",
        "<parent link=\"arm\"/><child link=\"tol\"/>",
    );
    let (_, m) = load_bad("missing_link.urdf", &text);
    assert_has(
        &m,
        &[
            "<joint name=\"j_tool\">",
            "child link \"tol\" does not exist",
        ],
    );
}

#[test]
fn two_roots() {
    let text = ARM_URDF.replace(
        "<link name=\"marker\"/>",
        "<link name=\"marker\"/><link name=\"orphan\"/>",
    );
    let (_, m) = load_bad("two_roots.urdf", &text);
    assert_has(&m, &["<robot>", "2 root links", "\"base\"", "\"orphan\""]);
}

#[test]
fn zero_axis() {
    let text = ARM_URDF.replace("<axis xyz=\"1 1 0\"/>", "<axis xyz=\"0 0 0\"/>");
    let (_, m) = load_bad("zero_axis.urdf", &text);
    assert_has(&m, &["<joint name=\"j_elbow\"> <axis>", "zero length"]);
}

#[test]
fn tree_violations() {
    // A link with two parents.
    let text = ARM_URDF.replace(
        "<link name=\"marker\"/>",
        "<link name=\"marker\"/><joint name=\"j_extra\" type=\"fixed\"><parent link=\"base\"/><child link=\"arm\"/></joint>",
    );
    let (_, m) = load_bad("two_parents.urdf", &text);
    assert_has(
        &m,
        &[
            "<joint name=\"j_extra\">",
            "already has parent joint \"j_elbow\"",
        ],
    );
    // A cycle detached from the root.
    let cyc = r#"<robot name="c"><link name="r"/><link name="a"/><link name="b"/>
      <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>
      <joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#;
    let (_, m) = load_bad("cycle.urdf", cyc);
    assert_has(&m, &["cycle"]);
    // Every link a child: no root.
    let (_, m) = load_bad("noroot.urdf", &cyc.replace("<link name=\"r\"/>", ""));
    assert_has(&m, &["no root link"]);
    // Floating joints belong to the simulator.
    let text = ARM_URDF.replace("type=\"prismatic\"", "type=\"floating\"");
    let (_, m) = load_bad("floating.urdf", &text);
    assert_has(
        &m,
        &["<joint name=\"j_slide\">", "Floating", "not supported"],
    );
    // Limits the wrong way round.
    let text = ARM_URDF.replace(
        "lower=\"-0.5\" upper=\"0.5\"",
        "lower=\"0.5\" upper=\"-0.5\"",
    );
    let (_, m) = load_bad("limits.urdf", &text);
    assert_has(
        &m,
        &["<joint name=\"j_slide\"> <limit>", "greater than upper"],
    );
    // Duplicate names.
    let text = ARM_URDF.replace(
        "<link name=\"marker\"/>",
        "<link name=\"marker\"/><link name=\"marker\"/>",
    );
    let (_, m) = load_bad("dup.urdf", &text);
    assert_has(&m, &["<link name=\"marker\">", "duplicate"]);
    // Non-positive primitive size.
    let text = ARM_URDF.replace("<sphere radius=\"0.05\"/>", "<sphere radius=\"-1\"/>");
    let (_, m) = load_bad("neg_sphere.urdf", &text);
    assert_has(
        &m,
        &["<link name=\"base\"> <collision> #1", "sphere radius"],
    );
}

#[test]
fn nonexistent_file_is_io_error() {
    let e = load_urdf(Path::new("/nonexistent/robot.urdf")).unwrap_err();
    assert!(matches!(e, CoreError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/robot.urdf"));
}

#[test]
fn garbage_never_panics() {
    // Prefixes of a valid URDF and a few mutations: each must be Ok or Err, never a panic.
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_arm(tmp.path(), ARM_URDF)
        .parent()
        .unwrap()
        .to_path_buf();
    for cut in (0..ARM_URDF.len()).step_by(97) {
        let _ = load_urdf_str(&ARM_URDF[..cut], &dir, Path::new("cut.urdf"));
    }
    for (a, b) in [
        ("0.2 0 0", "nan 0 0"),
        ("1 1 0", "inf 1 0"),
        ("value=\"1\"", "value=\"-1\""),
        ("<robot", "<robot <"),
    ] {
        let r = load_urdf_str(&ARM_URDF.replace(a, b), &dir, Path::new("mut.urdf"));
        assert!(r.is_err(), "{a} -> {b} accepted");
    }
}
