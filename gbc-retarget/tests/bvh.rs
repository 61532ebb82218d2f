//! BVH parsing (hand-computed known answers) and conversion of the CMU clip 131_01.

use std::path::{Path, PathBuf};

use approx::assert_abs_diff_eq;
use gbc_retarget::RetargetError;
use gbc_retarget::human::frames::SMPL_TO_WORLD;
use gbc_retarget::human::skeleton::{HumanSkeleton, NUM_JOINTS, SMPLH_JOINT_NAMES, joint, primary_child};
use gbc_retarget::motion::bvh::{
    Bvh, BvhConversion, BvhImport, BvhUnits, CMU_UNIT_METRES, JointMap, bvh_to_clip, lowest_sole,
};
use glam::DVec3;

fn cmu_path() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/mocap/cmu/131_01.bvh"))
}

const TINY: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.5
1 2 3 90 0 0 0 0 0
0 0 0 0 0 90 90 0 0
0 0 0 90 90 0 0 0 0
";

#[test]
fn parses_channels_in_file_order() {
    let bvh = Bvh::parse(TINY, Path::new("tiny.bvh")).unwrap();
    assert_eq!(bvh.joints.len(), 2);
    assert_eq!((bvh.num_frames, bvh.num_channels), (3, 9));
    assert_eq!(bvh.fps(), 2.0);
    assert_eq!(bvh.joints[1].end_sites, vec![DVec3::new(0.0, 5.0, 0.0)]);
    let close = |a: DVec3, b: DVec3| (a - b).length() < 1e-9;
    // Frame 0: root at (1,2,3), Ry(90) leaves the +y chest offset unchanged.
    let p = bvh.pose(Some(0));
    assert!(close(p.positions[1], DVec3::new(1.0, 12.0, 3.0)));
    // Frame 1: root Rz(90): chest offset (0,10,0) -> (-10,0,0); chest Rx(90) turns the End Site
    // (0,5,0) into (0,0,5), which Rz(90) keeps.
    let p = bvh.pose(Some(1));
    assert!(close(p.positions[1], DVec3::new(-10.0, 0.0, 0.0)));
    let end = p.positions[1] + p.rotations[1] * DVec3::new(0.0, 5.0, 0.0);
    assert!(close(end, DVec3::new(-10.0, 0.0, 5.0)), "{end}");
    // Frame 2: "Yrotation Xrotation Zrotation" = 90 90 0 means Ry(90)·Rx(90):
    // (0,10,0) -> Rx -> (0,0,10) -> Ry -> (10,0,0). (Rx·Ry would give (0,0,10).)
    let p = bvh.pose(Some(2));
    assert!(close(p.positions[1], DVec3::new(10.0, 0.0, 0.0)), "{}", p.positions[1]);
}

#[test]
fn parse_errors_name_file_and_line() {
    let bad = TINY.replace("CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 3 Xrotation Zrotation Wrotation");
    let e = Bvh::parse(&bad, Path::new("bad.bvh")).unwrap_err().to_string();
    assert!(e.contains("bad.bvh:9") && e.contains("Wrotation"), "{e}");
    let short = TINY.trim_end().rsplit_once('\n').unwrap().0.to_string();
    let e = Bvh::parse(&short, Path::new("short.bvh")).unwrap_err().to_string();
    assert!(e.contains("short.bvh") && e.contains("frame 2"), "{e}");
    let nan = TINY.replace("1 2 3 90", "1 nan 3 90");
    let e = Bvh::parse(&nan, Path::new("nan.bvh")).unwrap_err().to_string();
    assert!(e.contains("nan.bvh:19") && e.contains("finite"), "{e}");
    let e = Bvh::parse(&TINY.replace("Frame Time: 0.5", "Frame Time: 0"), Path::new("t.bvh")).unwrap_err().to_string();
    assert!(e.contains("Frame Time"), "{e}");
}

fn convert_cmu() -> (Bvh, BvhConversion) {
    let bvh = Bvh::load(cmu_path()).unwrap();
    let conv = bvh_to_clip(&bvh, &BvhImport::default()).unwrap();
    (bvh, conv)
}

#[test]
fn cmu_131_01_parses() {
    let bvh = Bvh::load(cmu_path()).unwrap();
    assert_eq!(bvh.num_frames, 994);
    assert_eq!(bvh.joints.len(), 31);
    assert_eq!(bvh.num_channels, 96);
    assert_abs_diff_eq!(bvh.fps(), 120.0, epsilon = 0.01);
    assert_eq!(bvh.joints[0].name, "Hips");
    assert_eq!(bvh.joints.iter().map(|j| j.end_sites.len()).sum::<usize>(), 7);
    // README: hips height in frame 0 is 16.90 units = 0.954 m.
    let p = bvh.pose(Some(0));
    assert_abs_diff_eq!(p.positions[0].y * CMU_UNIT_METRES, 0.954, epsilon = 0.001);
    // 3dsMax-friendly naming, detected.
    assert_eq!(JointMap::detect(&bvh).unwrap().name, "cmu_3dsmax");
}

/// Per-frame sole height of each foot and horizontal speed of each ankle on the SMPL skeleton.
fn foot_stats(skel: &HumanSkeleton, conv: &BvhConversion) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let clip = &conv.clip;
    let pos = clip.joint_positions(skel);
    let heights: Vec<[f64; 2]> = pos
        .iter()
        .map(|p| {
            [
                (p[joint::L_ANKLE].z - skel.ankle_sole_height[0]).min(p[joint::L_FOOT].z - skel.ball_sole_height[0]),
                (p[joint::R_ANKLE].z - skel.ankle_sole_height[1]).min(p[joint::R_FOOT].z - skel.ball_sole_height[1]),
            ]
        })
        .collect();
    let speeds: Vec<[f64; 2]> = (0..pos.len())
        .map(|f| {
            let (a, b) = (f.saturating_sub(1), (f + 1).min(pos.len() - 1));
            let dt = (b - a) as f64 / clip.fps;
            let sp = |j: usize| {
                let d = pos[b][j] - pos[a][j];
                DVec3::new(d.x, d.y, 0.0).length() / dt
            };
            [sp(joint::L_FOOT), sp(joint::R_FOOT)]
        })
        .collect();
    (heights, speeds)
}

#[test]
fn cmu_131_01_converts_to_plausible_smpl_motion() {
    let (bvh, conv) = convert_cmu();
    let clip = &conv.clip;
    let skel = HumanSkeleton::default();
    assert_eq!(clip.num_frames(), 994);
    assert_eq!(conv.metres_per_unit, CMU_UNIT_METRES);
    clip.validate().unwrap();

    // Pelvis height on the SMPL skeleton.
    let z: Vec<f64> = clip.root_translation.iter().map(|t| t.z).collect();
    let mean_z = z.iter().sum::<f64>() / z.len() as f64;
    let (min_z, max_z) = z.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    println!("pelvis height mean {mean_z:.3} min {min_z:.3} max {max_z:.3} m, root scale {:.3}", conv.root_scale);
    assert!((0.8..1.1).contains(&mean_z), "mean pelvis height {mean_z}");
    assert!(min_z > 0.75 && max_z < 1.15);

    // Walks forward (+x after face_forward_x).
    let d = *clip.root_translation.last().unwrap() - clip.root_translation[0];
    println!("displacement {d:.3} (|xy| {:.3} m)", d.truncate().length());
    assert!(d.x > 1.0, "forward displacement {}", d.x);
    assert!(d.x > 3.0 * d.y.abs());

    // Feet on the ground during stance (foot joint slower than 0.2 m/s).
    let (heights, speeds) = foot_stats(&skel, &conv);
    let mut stance_h = Vec::new();
    let mut stance_speed = Vec::new();
    for (h, s) in heights.iter().zip(speeds.iter()) {
        for side in 0..2 {
            if s[side] < 0.2 {
                stance_h.push(h[side]);
                stance_speed.push(s[side]);
            }
        }
    }
    stance_h.sort_by(f64::total_cmp);
    let p95 = stance_h[stance_h.len() * 95 / 100];
    let p50 = stance_h[stance_h.len() / 2];
    let lowest = heights.iter().flat_map(|h| h.iter()).fold(f64::INFINITY, |a, &b| a.min(b));
    println!(
        "stance samples {} of {}: sole height median {p50:.3} p95 {p95:.3} m; lowest sole {lowest:.3} m",
        stance_h.len(),
        2 * heights.len()
    );
    assert!(stance_h.len() > heights.len() / 2);
    assert!(p50.abs() < 0.03 && p95 < 0.06, "stance foot heights median {p50} p95 {p95}");
    assert!(lowest > -0.05);

    // Bone directions of every mapped SMPL bone follow the BVH bone.
    let positions = clip.joint_positions(&skel);
    let w = SMPL_TO_WORLD * conv.to_smpl_body;
    let mut worst = 1.0f64;
    let mut checked = 0;
    for f in (0..clip.num_frames()).step_by(7) {
        let pose = bvh.pose(Some(f));
        for j in 1..NUM_JOINTS {
            let (Some(t), Some(c)) = (conv.bone_targets[j], primary_child(j)) else {
                continue;
            };
            let smpl = (positions[f][c] - positions[f][j]).normalize();
            let b = (w * (t.end_position(&pose) - pose.positions[t.start])).normalize();
            worst = worst.min(smpl.dot(b));
            checked += 1;
        }
    }
    println!("bone-direction checks {checked}, worst cos {worst:.6}");
    assert!(worst > 0.95, "worst bone cos {worst}");
    let mapped_bones = (1..NUM_JOINTS).filter(|&j| conv.bone_targets[j].is_some()).count();
    assert!(mapped_bones >= 19, "{mapped_bones} mapped bones");

    // Rest alignment: CMU's rest arms hang down, SMPL's are horizontal; in frame 0 (standing)
    // the upper arms must point down in the world.
    for (s, e) in [(joint::L_SHOULDER, joint::L_ELBOW), (joint::R_SHOULDER, joint::R_ELBOW)] {
        let dir = (positions[0][e] - positions[0][s]).normalize();
        assert!(dir.z < -0.7, "{} points {dir}", SMPLH_JOINT_NAMES[s]);
    }
    // Lowest sole per frame is consistent with the helper.
    assert_abs_diff_eq!(lowest_sole(&skel, clip, 0), heights[0][0].min(heights[0][1]), epsilon = 1e-12);
}

#[test]
fn motionbuilder_names_and_user_maps() {
    // Rename the joints to the MotionBuilder-friendly CMU naming.
    let text = std::fs::read_to_string(cmu_path()).unwrap();
    let rename = [
        ("LeftHip", "LeftUpLeg"), ("LeftKnee", "LeftLeg"), ("LeftAnkle", "LeftFoot"), ("LeftToe", "LeftToeBase"),
        ("RightHip", "RightUpLeg"), ("RightKnee", "RightLeg"), ("RightAnkle", "RightFoot"), ("RightToe", "RightToeBase"),
        ("lowerback", "LowerBack"), ("Chest", "Spine"), ("Chest2", "Spine1"), ("lowerneck", "Neck"), ("Neck", "Neck1"),
        ("LeftCollar", "LeftShoulder"), ("LeftShoulder", "LeftArm"), ("LeftElbow", "LeftForeArm"), ("LeftWrist", "LeftHand"),
        ("RightCollar", "RightShoulder"), ("RightShoulder", "RightArm"), ("RightElbow", "RightForeArm"), ("RightWrist", "RightHand"),
        ("lhand", "LeftFingerBase"), ("rhand", "RightFingerBase"),
    ];
    let renamed: String = text
        .lines()
        .map(|l| {
            let t = l.trim_start();
            if let Some(name) = t.strip_prefix("JOINT ") {
                let name = name.trim();
                let new = rename.iter().find(|(a, _)| *a == name).map_or(name, |(_, b)| *b);
                format!("{}JOINT {new}\n", &l[..l.len() - t.len()])
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let mb = Bvh::parse(&renamed, Path::new("131_01_mb.bvh")).unwrap();
    assert_eq!(JointMap::detect(&mb).unwrap().name, "cmu_motionbuilder");
    let conv_mb = bvh_to_clip(&mb, &BvhImport::default()).unwrap();
    let (_, conv) = convert_cmu();
    let diff = conv_mb
        .clip
        .rotations
        .iter()
        .zip(conv.clip.rotations.iter())
        .flat_map(|(a, b)| a.iter().zip(b.iter()).map(|(x, y)| (*x - *y).length()))
        .fold(0.0f64, f64::max);
    assert!(diff < 1e-9, "same motion, different names: {diff}");

    // A user TOML map; an explicit scale.
    let toml = "name = \"tiny\"\n[joints]\nPelvis = \"Hips\"\nSpine1 = \"Chest\"\n";
    let map = JointMap::from_toml_str(toml, Path::new("tiny_map.toml")).unwrap();
    assert_eq!(map.entries, vec![(0, "Hips".to_string()), (3, "Chest".to_string())]);
    let bvh = Bvh::parse(TINY, Path::new("tiny.bvh")).unwrap();
    let opts = BvhImport {
        map: Some(map),
        units: BvhUnits::MetresPerUnit(0.01),
        axes: gbc_retarget::motion::bvh::BvhAxes::ToSmplBody(glam::DQuat::IDENTITY),
        scale_to_skeleton: false,
        ground: false,
        face_forward_x: false,
        ..Default::default()
    };
    let conv = bvh_to_clip(&bvh, &opts).unwrap();
    // Root: BVH (1,2,3) cm, y-up z-forward -> world (x = z, y = x, z = y).
    assert!((conv.clip.root_translation[0] - DVec3::new(0.03, 0.01, 0.02)).length() < 1e-12);
    assert_eq!(conv.clip.fps, 2.0);

    // Unknown BVH joint and unknown SMPL joint are reported by name.
    let bad = JointMap::from_toml_str("[joints]\nPelvis = \"Hips\"\nL_Hip = \"LeftThigh\"\n", Path::new("user_map.toml")).unwrap();
    let e = bvh_to_clip(&bvh, &BvhImport { map: Some(bad), ..opts.clone() }).unwrap_err();
    assert!(matches!(&e, RetargetError::UnknownBvhJoint { joint, .. } if joint == "LeftThigh"), "{e}");
    assert!(e.to_string().contains("user_map.toml") && e.to_string().contains("L_Hip"));
    let e = JointMap::from_toml_str("[joints]\nLeftHip = \"Hips\"\n", Path::new("m.toml")).unwrap_err().to_string();
    assert!(e.contains("m.toml") && e.contains("LeftHip"), "{e}");
    let e = JointMap::from_toml_str("[joint]\nPelvis = \"Hips\"\n", Path::new("typo.toml")).unwrap_err().to_string();
    assert!(e.contains("typo.toml"), "{e}");
}
