//! BVH parsing (hand-computed known answers) and conversion of the CMU clip 131_01.

use std::path::{Path, PathBuf};

use approx::assert_abs_diff_eq;
use gbc_retarget::RetargetError;
use gbc_retarget::human::frames::SMPL_TO_WORLD;
use gbc_retarget::human::skeleton::{
    HumanSkeleton, NUM_JOINTS, SMPLH_JOINT_NAMES, joint, primary_child,
};
use gbc_retarget::motion::bvh::{
    Bvh, BvhConversion, BvhImport, BvhUnits, CMU_UNIT_METRES, JointMap, bvh_to_clip, lowest_sole,
};
use glam::DVec3;

fn cmu_path() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/mocap/cmu/131_01.bvh"
    ))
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
    assert!(
        close(p.positions[1], DVec3::new(10.0, 0.0, 0.0)),
        "{}",
        p.positions[1]
    );
}

#[test]
fn parse_errors_name_file_and_line() {
    let bad = TINY.replace(
        "CHANNELS 3 Xrotation Zrotation Yrotation",
        "CHANNELS 3 Xrotation Zrotation Wrotation",
    );
    let e = Bvh::parse(&bad, Path::new("bad.bvh"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.bvh:9") && e.contains("Wrotation"), "{e}");
    let short = TINY.trim_end().rsplit_once('\n').unwrap().0.to_string();
    let e = Bvh::parse(&short, Path::new("short.bvh"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("short.bvh") && e.contains("frame 2"), "{e}");
    let nan = TINY.replace("1 2 3 90", "1 nan 3 90");
    let e = Bvh::parse(&nan, Path::new("nan.bvh"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("nan.bvh:19") && e.contains("finite"), "{e}");
    let e = Bvh::parse(
        &TINY.replace("Frame Time: 0.5", "Frame Time: 0"),
        Path::new("t.bvh"),
    )
    .unwrap_err()
    .to_string();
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
    assert_eq!(
        bvh.joints.iter().map(|j| j.end_sites.len()).sum::<usize>(),
        7
    );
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
                (p[joint::L_ANKLE].z - skel.ankle_sole_height[0])
                    .min(p[joint::L_FOOT].z - skel.ball_sole_height[0]),
                (p[joint::R_ANKLE].z - skel.ankle_sole_height[1])
                    .min(p[joint::R_FOOT].z - skel.ball_sole_height[1]),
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
    // (The clip has a deep crouch around frame 382, hips at 8.8 of 17 units; standing and
    // walking frames dominate.)
    let mut z: Vec<f64> = clip.root_translation.iter().map(|t| t.z).collect();
    let z0 = z[0];
    let mean_z = z.iter().sum::<f64>() / z.len() as f64;
    z.sort_by(f64::total_cmp);
    let (min_z, median_z, max_z) = (z[0], z[z.len() / 2], z[z.len() - 1]);
    println!(
        "pelvis height frame0 {z0:.3} mean {mean_z:.3} median {median_z:.3} min {min_z:.3} max {max_z:.3} m; root scale {:.4}, ground shift {:.4} m",
        conv.root_scale, conv.ground_shift
    );
    assert!((0.8..1.1).contains(&z0), "standing pelvis height {z0}");
    assert!(
        (0.8..1.1).contains(&median_z),
        "median pelvis height {median_z}"
    );
    assert!(max_z < 1.1);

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
    let lowest = heights
        .iter()
        .flat_map(|h| h.iter())
        .fold(f64::INFINITY, |a, &b| a.min(b));
    println!(
        "stance samples {} of {}: sole height median {p50:.3} p95 {p95:.3} m; lowest sole {lowest:.3} m",
        stance_h.len(),
        2 * heights.len()
    );
    assert!(stance_h.len() > heights.len() / 2);
    assert!(
        p50.abs() < 0.01 && p95 < 0.05,
        "stance foot heights median {p50} p95 {p95}"
    );
    // The deepest point of the crouch (frames ~350-425) pushes the toes ~4 cm through the floor
    // in the source data itself (its toe End Site dips 6 cm below its standing level).
    assert!(lowest > -0.06, "lowest sole {lowest}");

    // Bone directions of every mapped SMPL bone follow the BVH bone.
    let positions = clip.joint_positions(&skel);
    let w = conv.bvh_to_world;
    assert!(
        w.dot(glam::DQuat::from_rotation_z(conv.heading_turn) * SMPL_TO_WORLD * conv.to_smpl_body)
            .abs()
            > 1.0 - 1e-12
    );
    // Ankles keep their flat-foot correspondence instead (see the bvh module doc), so they are
    // checked separately; the SMPL leaves (feet, head) have no bone.
    let mut worst = 1.0f64;
    let mut worst_ankle = 1.0f64;
    let mut checked = 0;
    for f in (0..clip.num_frames()).step_by(7) {
        let pose = bvh.pose(Some(f));
        for j in 1..NUM_JOINTS {
            let (Some(t), Some(c)) = (conv.bone_targets[j], primary_child(j)) else {
                continue;
            };
            let smpl = (positions[f][c] - positions[f][j]).normalize();
            let b = (w * (t.end_position(&pose) - pose.positions[t.start])).normalize();
            if j == joint::L_ANKLE || j == joint::R_ANKLE {
                worst_ankle = worst_ankle.min(smpl.dot(b));
            } else {
                worst = worst.min(smpl.dot(b));
            }
            checked += 1;
        }
    }
    println!(
        "bone-direction checks {checked}: worst cos {worst:.6} (ankle->foot {worst_ankle:.4})"
    );
    assert!(worst > 0.999, "worst bone cos {worst}");
    assert!(worst_ankle > 0.95, "worst ankle bone cos {worst_ankle}");
    let mapped_bones = (1..NUM_JOINTS)
        .filter(|&j| conv.bone_targets[j].is_some())
        .count();
    assert_eq!(
        mapped_bones, 18,
        "21 mapped non-root joints minus the leaves L_Foot, R_Foot, Head"
    );

    // Rest alignment: CMU's rest arms hang down, SMPL's are horizontal; in frame 0 (standing)
    // the upper arms must point down in the world.
    for (s, e) in [
        (joint::L_SHOULDER, joint::L_ELBOW),
        (joint::R_SHOULDER, joint::R_ELBOW),
    ] {
        let dir = (positions[0][e] - positions[0][s]).normalize();
        assert!(dir.z < -0.7, "{} points {dir}", SMPLH_JOINT_NAMES[s]);
    }
    // Lowest sole per frame is consistent with the helper.
    assert_abs_diff_eq!(
        lowest_sole(&skel, clip, 0),
        heights[0][0].min(heights[0][1]),
        epsilon = 1e-12
    );
}

#[test]
fn motionbuilder_names_and_user_maps() {
    // Rename the joints to the MotionBuilder-friendly CMU naming.
    let text = std::fs::read_to_string(cmu_path()).unwrap();
    let rename = [
        ("LeftHip", "LeftUpLeg"),
        ("LeftKnee", "LeftLeg"),
        ("LeftAnkle", "LeftFoot"),
        ("LeftToe", "LeftToeBase"),
        ("RightHip", "RightUpLeg"),
        ("RightKnee", "RightLeg"),
        ("RightAnkle", "RightFoot"),
        ("RightToe", "RightToeBase"),
        ("lowerback", "LowerBack"),
        ("Chest", "Spine"),
        ("Chest2", "Spine1"),
        ("lowerneck", "Neck"),
        ("Neck", "Neck1"),
        ("LeftCollar", "LeftShoulder"),
        ("LeftShoulder", "LeftArm"),
        ("LeftElbow", "LeftForeArm"),
        ("LeftWrist", "LeftHand"),
        ("RightCollar", "RightShoulder"),
        ("RightShoulder", "RightArm"),
        ("RightElbow", "RightForeArm"),
        ("RightWrist", "RightHand"),
        ("lhand", "LeftFingerBase"),
        ("rhand", "RightFingerBase"),
    ];
    let renamed: String = text
        .lines()
        .map(|l| {
            let t = l.trim_start();
            if let Some(name) = t.strip_prefix("JOINT ") {
                let name = name.trim();
                let new = rename
                    .iter()
                    .find(|(a, _)| *a == name)
                    .map_or(name, |(_, b)| *b);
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
    assert_eq!(
        map.entries,
        vec![(0, "Hips".to_string()), (3, "Chest".to_string())]
    );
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
    let bad = JointMap::from_toml_str(
        "[joints]\nPelvis = \"Hips\"\nL_Hip = \"LeftThigh\"\n",
        Path::new("user_map.toml"),
    )
    .unwrap();
    let e = bvh_to_clip(
        &bvh,
        &BvhImport {
            map: Some(bad),
            ..opts.clone()
        },
    )
    .unwrap_err();
    assert!(
        matches!(&e, RetargetError::UnknownBvhJoint { joint, .. } if joint == "LeftThigh"),
        "{e}"
    );
    assert!(e.to_string().contains("user_map.toml") && e.to_string().contains("L_Hip"));
    let e = JointMap::from_toml_str("[joints]\nLeftHip = \"Hips\"\n", Path::new("m.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("m.toml") && e.contains("LeftHip"), "{e}");
    let e = JointMap::from_toml_str("[joint]\nPelvis = \"Hips\"\n", Path::new("typo.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("typo.toml"), "{e}");
}

fn max_rotation_diff(a: &BvhConversion, b: &BvhConversion) -> f64 {
    a.clip
        .rotations
        .iter()
        .zip(b.clip.rotations.iter())
        .flat_map(|(x, y)| x.iter().zip(y.iter()).map(|(p, q)| (*p - *q).length()))
        .fold(0.0f64, f64::max)
}

fn max_root_diff(a: &BvhConversion, b: &BvhConversion) -> f64 {
    a.clip
        .root_translation
        .iter()
        .zip(b.clip.root_translation.iter())
        .map(|(p, q)| (*p - *q).length())
        .fold(0.0f64, f64::max)
}

#[test]
fn units_are_detected() {
    // The same clip in centimetres and in metres converts to the same motion.
    let (bvh, reference) = convert_cmu();
    for (metres_per_unit, name) in [(0.01, "cm"), (1.0, "m"), (0.0254, "inch")] {
        let k = CMU_UNIT_METRES / metres_per_unit;
        let mut scaled = bvh.clone();
        for j in &mut scaled.joints {
            j.offset *= k;
            for e in &mut j.end_sites {
                *e *= k;
            }
        }
        let root = &scaled.joints[0];
        let pos: Vec<usize> = root
            .channels
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                matches!(
                    c,
                    gbc_retarget::motion::bvh::Channel::Xposition
                        | gbc_retarget::motion::bvh::Channel::Yposition
                        | gbc_retarget::motion::bvh::Channel::Zposition
                )
            })
            .map(|(i, _)| root.channel_start + i)
            .collect();
        for f in 0..scaled.num_frames {
            for &c in &pos {
                scaled.motion[f * scaled.num_channels + c] *= k;
            }
        }
        let conv = bvh_to_clip(&scaled, &BvhImport::default()).unwrap();
        assert_eq!(conv.metres_per_unit, metres_per_unit, "{name}");
        assert!(max_rotation_diff(&conv, &reference) < 1e-9, "{name}");
        assert!(max_root_diff(&conv, &reference) < 1e-9, "{name}");
    }
}

#[test]
fn z_up_axes_are_detected() {
    // Turn the rig to z-up with Rx(+90°) (y -> z, z -> -y). A rotation about y by θ becomes one
    // about z by θ, one about z by θ one about y by -θ; positions (x, y, z) -> (x, -z, y).
    use gbc_retarget::motion::bvh::{BvhAxes, Channel};
    let (bvh, reference) = convert_cmu();
    let r = glam::DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2);
    let mut z_up = bvh.clone();
    for j in 0..z_up.joints.len() {
        let joint = z_up.joints[j].clone();
        z_up.joints[j].offset = r * joint.offset;
        for e in &mut z_up.joints[j].end_sites {
            *e = r * *e;
        }
        let mut channels = joint.channels.clone();
        for (i, c) in joint.channels.iter().enumerate() {
            let col = joint.channel_start + i;
            let (new, sign) = match c {
                Channel::Xposition => (Channel::Xposition, 1.0),
                Channel::Yposition => (Channel::Zposition, 1.0),
                Channel::Zposition => (Channel::Yposition, -1.0),
                Channel::Xrotation => (Channel::Xrotation, 1.0),
                Channel::Yrotation => (Channel::Zrotation, 1.0),
                Channel::Zrotation => (Channel::Yrotation, -1.0),
            };
            channels[i] = new;
            for f in 0..z_up.num_frames {
                z_up.motion[f * z_up.num_channels + col] *= sign;
            }
        }
        z_up.joints[j].channels = channels;
    }
    // Sanity: the z-up rig's frame-0 hips are high in z.
    let p = z_up.pose(Some(0));
    assert!(p.positions[0].z > 15.0);
    let conv = bvh_to_clip(&z_up, &BvhImport::default()).unwrap();
    assert!(
        conv.to_smpl_body.dot(r.inverse()).abs() > 1.0 - 1e-12,
        "{:?}",
        conv.to_smpl_body
    );
    assert!(max_rotation_diff(&conv, &reference) < 1e-9);
    assert!(max_root_diff(&conv, &reference) < 1e-9);
    // Forcing the wrong axes gives a different (lying) motion.
    let wrong = bvh_to_clip(
        &z_up,
        &BvhImport {
            axes: BvhAxes::ToSmplBody(glam::DQuat::IDENTITY),
            units: BvhUnits::MetresPerUnit(CMU_UNIT_METRES),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(max_rotation_diff(&wrong, &reference) > 0.1);
}
