//! BVH reader and BVH → SMPL+H conversion.
//!
//! # Parser
//! Any hierarchy; per-joint channel lists in any order (3 or 6 channels, position channels
//! anywhere), `End Site`s, degrees. A joint's local transform is `T(offset + position channels)
//! · R(c₁) · R(c₂) · R(c₃)` with the rotation channels multiplied in the order listed.
//!
//! # Conversion to the SMPL skeleton (method)
//! BVH rigs and SMPL have different rest poses (CMU's arms hang down, SMPL's T-pose has them
//! horizontal) and different joint frames, so rotations cannot be copied. For each mapped SMPL
//! joint `j` ← BVH joint `b`, with `C` the BVH-frame → SMPL-body-frame axis change and
//! `W = SMPL_TO_WORLD · C`:
//! 1. *rest alignment* `A_j`: the shortest-arc rotation taking the SMPL T-pose bone direction of
//!    `j` (towards its primary child) to the BVH rest bone direction (towards the BVH joint
//!    mapped to that child, or the first non-coincident descendant / End Site), expressed in the
//!    SMPL body frame;
//! 2. `G_j = W · G_b · C⁻¹ · A_j` (the BVH global rotation carried through the rest
//!    alignment), so at the BVH rest pose the SMPL bone points along the BVH bone;
//! 3. *swing correction*: where the BVH bone spans intermediate joints, `G_j` is pre-multiplied
//!    by the shortest arc from its current bone direction to the BVH bone's world direction, so
//!    every mapped SMPL bone follows its BVH bone exactly while the twist comes from `G_b`;
//! 4. local rotations `L_j = G_parent(j)⁻¹ · G_j`; unmapped joints get identity local rotations.
//!
//! Ankles and feet are the exception: both rest poses stand on flat feet, but the foot "bones"
//! differ (SMPL's ankle → ball is pitched ~20° down, a CMU ankle → toe joint ~10°), so matching
//! their directions would tilt the SMPL foot. Their rest alignment only matches the heading
//! (rotation about the vertical) and they get no swing correction: flat maps to flat.
//!
//! The root follows the BVH root joint (metres, then scaled by the leg-length ratio SMPL/BVH so
//! that the SMPL skeleton's feet land where the BVH feet did), put on the ground
//! ([`ground_height`]: the median sole height of stationary feet → 0) and turned to face +x at
//! the start.
//!
//! Units: [`BvhUnits::Auto`] picks metres, centimetres, millimetres, inches or CMU skeleton units
//! (0.45 inch: `(1/0.45)·2.54/100` m) from the rest-pose hip height (assumed 0.9 m ± a factor of
//! two); pass [`BvhUnits::MetresPerUnit`] for anything else.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};
use serde::Deserialize;

use super::clip::MotionClip;
use crate::error::{Result, RetargetError};
use crate::human::fk::forward_kinematics_quat;
use crate::human::frames::{SMPL_TO_WORLD, frame_from_two, quat_to_axis_angle, shortest_arc};
use crate::human::skeleton::{
    HumanSkeleton, NUM_JOINTS, SMPLH_JOINT_NAMES, joint, joint_index, parent, primary_child,
};

/// CMU skeleton unit in metres (CMU FAQ: lengths are in inches / 0.45).
pub const CMU_UNIT_METRES: f64 = 2.54 / 100.0 / 0.45;

/// One BVH channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Self::Xposition,
            "yposition" => Self::Yposition,
            "zposition" => Self::Zposition,
            "xrotation" => Self::Xrotation,
            "yrotation" => Self::Yrotation,
            "zrotation" => Self::Zrotation,
            _ => return None,
        })
    }
}

/// A BVH joint.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    pub offset: DVec3,
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel in a frame row.
    pub channel_start: usize,
    /// Offsets of the `End Site`s below this joint.
    pub end_sites: Vec<DVec3>,
}

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    pub path: PathBuf,
    pub joints: Vec<BvhJoint>,
    pub frame_time: f64,
    pub num_frames: usize,
    pub num_channels: usize,
    /// `[num_frames * num_channels]`, file units and degrees.
    pub motion: Vec<f64>,
}

/// Global pose of a BVH frame (file units).
#[derive(Debug, Clone)]
pub struct BvhPose {
    pub rotations: Vec<DQuat>,
    pub positions: Vec<DVec3>,
}

struct Tokens<'a> {
    items: Vec<(usize, &'a str)>,
    pos: usize,
    path: &'a Path,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str, path: &'a Path) -> Self {
        let items = text
            .lines()
            .enumerate()
            .flat_map(|(i, l)| l.split_whitespace().map(move |t| (i + 1, t)))
            .collect();
        Self {
            items,
            pos: 0,
            path,
        }
    }
    /// Line of the token consumed last (the one an error is about).
    fn line(&self) -> usize {
        self.items
            .get(
                self.pos
                    .saturating_sub(1)
                    .min(self.items.len().saturating_sub(1)),
            )
            .map_or(0, |t| t.0)
    }
    fn err(&self, msg: impl Into<String>) -> RetargetError {
        RetargetError::Bvh {
            path: self.path.to_path_buf(),
            line: self.line(),
            msg: msg.into(),
        }
    }
    fn next(&mut self, what: &str) -> Result<&'a str> {
        let t = self
            .items
            .get(self.pos)
            .map(|t| t.1)
            .ok_or_else(|| self.err(format!("unexpected end of file, expected {what}")))?;
        self.pos += 1;
        Ok(t)
    }
    fn peek(&self) -> Option<&'a str> {
        self.items.get(self.pos).map(|t| t.1)
    }
    fn expect(&mut self, want: &str) -> Result<()> {
        let t = self.next(want)?;
        if t.eq_ignore_ascii_case(want) {
            Ok(())
        } else {
            Err(self.err(format!("expected `{want}`, found `{t}`")))
        }
    }
    fn number(&mut self, what: &str) -> Result<f64> {
        let t = self.next(what)?;
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.err(format!("expected a finite number for {what}, found `{t}`"))),
        }
    }
    fn vec3(&mut self, what: &str) -> Result<DVec3> {
        Ok(DVec3::new(
            self.number(what)?,
            self.number(what)?,
            self.number(what)?,
        ))
    }
}

impl Bvh {
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| RetargetError::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parses BVH text; `path` is used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut t = Tokens::new(text, path);
        t.expect("HIERARCHY")?;
        t.expect("ROOT")?;
        let mut joints = Vec::new();
        let mut num_channels = 0;
        Self::parse_joint(&mut t, None, &mut joints, &mut num_channels)?;
        if t.peek().is_some_and(|s| s.eq_ignore_ascii_case("ROOT")) {
            return Err(t.err("several ROOTs are not supported"));
        }
        t.expect("MOTION")?;
        t.expect("Frames:")?;
        let frames = t.number("Frames")?;
        if frames < 1.0 || frames.fract() != 0.0 {
            return Err(t.err(format!("Frames: {frames} (need a positive integer)")));
        }
        t.expect("Frame")?;
        t.expect("Time:")?;
        let frame_time = t.number("Frame Time")?;
        if frame_time <= 0.0 {
            return Err(t.err(format!("Frame Time {frame_time} must be > 0")));
        }
        let num_frames = frames as usize;
        let mut motion = Vec::with_capacity(num_frames * num_channels);
        for f in 0..num_frames {
            for _ in 0..num_channels {
                motion.push(t.number(&format!("a channel value of frame {f}"))?);
            }
        }
        if t.peek().is_some() {
            return Err(t.err(format!(
                "extra data after {num_frames} frames of {num_channels} channels"
            )));
        }
        Ok(Self {
            path: path.to_path_buf(),
            joints,
            frame_time,
            num_frames,
            num_channels,
            motion,
        })
    }

    fn parse_joint(
        t: &mut Tokens,
        parent: Option<usize>,
        joints: &mut Vec<BvhJoint>,
        num_channels: &mut usize,
    ) -> Result<()> {
        let name = t.next("a joint name")?.to_string();
        if joints.iter().any(|j: &BvhJoint| j.name == name) {
            return Err(t.err(format!("duplicate joint name `{name}`")));
        }
        t.expect("{")?;
        t.expect("OFFSET")?;
        let offset = t.vec3("OFFSET")?;
        t.expect("CHANNELS")?;
        let n = t.number("CHANNELS count")?;
        if n.fract() != 0.0
            || !(n == 3.0 || n == 6.0 || (parent.is_none() && (3.0..=6.0).contains(&n)))
        {
            return Err(t.err(format!("joint `{name}`: {n} channels (expected 3 or 6)")));
        }
        let mut channels = Vec::new();
        for _ in 0..n as usize {
            let c = t.next("a channel name")?;
            let ch = Channel::parse(c)
                .ok_or_else(|| t.err(format!("joint `{name}`: unknown channel `{c}`")))?;
            if channels.contains(&ch) {
                return Err(t.err(format!("joint `{name}`: channel `{c}` repeated")));
            }
            channels.push(ch);
        }
        let idx = joints.len();
        joints.push(BvhJoint {
            name,
            parent,
            offset,
            channels,
            channel_start: *num_channels,
            end_sites: Vec::new(),
        });
        *num_channels += n as usize;
        loop {
            let tok = t.next("JOINT, End Site or }")?;
            match tok {
                "}" => return Ok(()),
                s if s.eq_ignore_ascii_case("JOINT") => {
                    Self::parse_joint(t, Some(idx), joints, num_channels)?
                }
                s if s.eq_ignore_ascii_case("End") => {
                    t.expect("Site")?;
                    t.expect("{")?;
                    t.expect("OFFSET")?;
                    let o = t.vec3("End Site OFFSET")?;
                    t.expect("}")?;
                    joints[idx].end_sites.push(o);
                }
                other => {
                    return Err(t.err(format!("expected JOINT, End Site or `}}`, found `{other}`")));
                }
            }
        }
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    pub fn fps(&self) -> f64 {
        1.0 / self.frame_time
    }

    /// Local rotation and translation of joint `j` at frame `f` (`None` frame = rest pose).
    fn local(&self, j: usize, f: Option<usize>) -> (DQuat, DVec3) {
        let joint = &self.joints[j];
        let mut rot = DQuat::IDENTITY;
        let mut trans = joint.offset;
        if let Some(f) = f {
            let row = &self.motion[f * self.num_channels..(f + 1) * self.num_channels];
            for (k, ch) in joint.channels.iter().enumerate() {
                let v = row[joint.channel_start + k];
                match ch {
                    Channel::Xposition => trans.x += v,
                    Channel::Yposition => trans.y += v,
                    Channel::Zposition => trans.z += v,
                    Channel::Xrotation => rot *= DQuat::from_rotation_x(v.to_radians()),
                    Channel::Yrotation => rot *= DQuat::from_rotation_y(v.to_radians()),
                    Channel::Zrotation => rot *= DQuat::from_rotation_z(v.to_radians()),
                }
            }
        }
        (rot, trans)
    }

    /// Global pose of frame `f`, or of the rest pose (all channels zero) for `None`.
    pub fn pose(&self, f: Option<usize>) -> BvhPose {
        let n = self.joints.len();
        let mut rotations = vec![DQuat::IDENTITY; n];
        let mut positions = vec![DVec3::ZERO; n];
        for j in 0..n {
            let (r, t) = self.local(j, f);
            match self.joints[j].parent {
                Some(p) => {
                    positions[j] = positions[p] + rotations[p] * t;
                    rotations[j] = rotations[p] * r;
                }
                None => {
                    positions[j] = t;
                    rotations[j] = r;
                }
            }
        }
        BvhPose {
            rotations,
            positions,
        }
    }

    /// Children of joint `j` in file order.
    pub fn children(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.joints.len()).filter(move |&c| self.joints[c].parent == Some(j))
    }

    /// The far end of `j`'s bone: the first descendant (depth first, file order) or End Site
    /// whose rest position does not coincide with `j`'s, else `j`'s own End Site. Returns
    /// `(owner joint, End Site offset in the owner's frame or zero, rest vector from j)`.
    fn bone_end(&self, j: usize, rest: &BvhPose, eps: f64) -> Option<(usize, DVec3, DVec3)> {
        let mut stack: Vec<usize> = self.children(j).collect();
        stack.reverse();
        while let Some(c) = stack.pop() {
            let d = rest.positions[c] - rest.positions[j];
            if d.length() > eps {
                return Some((c, DVec3::ZERO, d));
            }
            if let Some(e) = self.joints[c]
                .end_sites
                .iter()
                .find(|e| (d + **e).length() > eps)
            {
                return Some((c, *e, d + *e));
            }
            let mut kids: Vec<usize> = self.children(c).collect();
            kids.reverse();
            stack.extend(kids);
        }
        self.joints[j]
            .end_sites
            .iter()
            .find(|e| e.length() > eps)
            .map(|e| (j, *e, *e))
    }
}

/// SMPL+H joint ← BVH joint names.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMap {
    pub name: String,
    /// Where the map came from (for error messages).
    pub source: PathBuf,
    /// `(SMPL+H joint index, BVH joint name)`.
    pub entries: Vec<(usize, String)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JointMapFile {
    name: Option<String>,
    /// SMPL+H joint name = BVH joint name.
    joints: BTreeMap<String, String>,
}

const CMU_3DSMAX: [(&str, &str); 22] = [
    ("Pelvis", "Hips"),
    ("L_Hip", "LeftHip"),
    ("R_Hip", "RightHip"),
    ("Spine1", "Chest"),
    ("L_Knee", "LeftKnee"),
    ("R_Knee", "RightKnee"),
    ("Spine2", "Chest2"),
    ("L_Ankle", "LeftAnkle"),
    ("R_Ankle", "RightAnkle"),
    ("Spine3", "lowerneck"),
    ("L_Foot", "LeftToe"),
    ("R_Foot", "RightToe"),
    ("Neck", "Neck"),
    ("L_Collar", "LeftCollar"),
    ("R_Collar", "RightCollar"),
    ("Head", "Head"),
    ("L_Shoulder", "LeftShoulder"),
    ("R_Shoulder", "RightShoulder"),
    ("L_Elbow", "LeftElbow"),
    ("R_Elbow", "RightElbow"),
    ("L_Wrist", "LeftWrist"),
    ("R_Wrist", "RightWrist"),
];

const CMU_MOTIONBUILDER: [(&str, &str); 22] = [
    ("Pelvis", "Hips"),
    ("L_Hip", "LeftUpLeg"),
    ("R_Hip", "RightUpLeg"),
    ("Spine1", "Spine"),
    ("L_Knee", "LeftLeg"),
    ("R_Knee", "RightLeg"),
    ("Spine2", "Spine1"),
    ("L_Ankle", "LeftFoot"),
    ("R_Ankle", "RightFoot"),
    ("Spine3", "Neck"),
    ("L_Foot", "LeftToeBase"),
    ("R_Foot", "RightToeBase"),
    ("Neck", "Neck1"),
    ("L_Collar", "LeftShoulder"),
    ("R_Collar", "RightShoulder"),
    ("Head", "Head"),
    ("L_Shoulder", "LeftArm"),
    ("R_Shoulder", "RightArm"),
    ("L_Elbow", "LeftForeArm"),
    ("R_Elbow", "RightForeArm"),
    ("L_Wrist", "LeftHand"),
    ("R_Wrist", "RightHand"),
];

impl JointMap {
    fn from_pairs(name: &str, pairs: &[(&str, &str)]) -> Self {
        Self {
            name: name.to_string(),
            source: PathBuf::from(format!("<built-in joint map {name}>")),
            entries: pairs
                .iter()
                .filter_map(|(s, b)| joint_index(s).map(|j| (j, b.to_string())))
                .collect(),
        }
    }
    /// CMU in the cgspeed "3dsMax-friendly" conversion (`LHipJoint/LeftHip/LeftKnee/…`, e.g.
    /// `131_01.bvh`).
    pub fn cmu_3dsmax() -> Self {
        Self::from_pairs("cmu_3dsmax", &CMU_3DSMAX)
    }
    /// CMU in the cgspeed "MotionBuilder-friendly" conversion
    /// (`LHipJoint/LeftUpLeg/LeftLeg/LeftFoot/LeftToeBase`, `LeftArm/LeftForeArm/LeftHand`).
    pub fn cmu_motionbuilder() -> Self {
        Self::from_pairs("cmu_motionbuilder", &CMU_MOTIONBUILDER)
    }
    pub fn builtin() -> Vec<Self> {
        vec![Self::cmu_3dsmax(), Self::cmu_motionbuilder()]
    }
    /// The built-in map whose every BVH joint exists in `bvh`.
    pub fn detect(bvh: &Bvh) -> Option<Self> {
        Self::builtin()
            .into_iter()
            .find(|m| m.entries.iter().all(|(_, b)| bvh.joint_index(b).is_some()))
    }

    /// Parses a TOML map: `name = "..."` (optional) and a `[joints]` table of
    /// `SMPL_joint = "BVH joint"`.
    pub fn from_toml_str(text: &str, source: &Path) -> Result<Self> {
        let file: JointMapFile = toml::from_str(text).map_err(|e| RetargetError::Parse {
            path: source.to_path_buf(),
            msg: e.to_string(),
        })?;
        let mut entries = Vec::new();
        for (smpl, bvh) in file.joints {
            let j = joint_index(&smpl).ok_or_else(|| RetargetError::UnknownSmplJoint {
                path: source.to_path_buf(),
                joint: smpl.clone(),
            })?;
            entries.push((j, bvh));
        }
        entries.sort_by_key(|e| e.0);
        Ok(Self {
            name: file.name.unwrap_or_else(|| "user".into()),
            source: source.to_path_buf(),
            entries,
        })
    }
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| RetargetError::io(path, e))?;
        Self::from_toml_str(&text, path)
    }

    /// Per SMPL joint, the BVH joint index; errors on names missing from `bvh` or a missing
    /// `Pelvis` entry.
    pub fn resolve(&self, bvh: &Bvh) -> Result<[Option<usize>; NUM_JOINTS]> {
        let mut out = [None; NUM_JOINTS];
        for (j, name) in &self.entries {
            let b = bvh
                .joint_index(name)
                .ok_or_else(|| RetargetError::UnknownBvhJoint {
                    path: self.source.clone(),
                    smpl: SMPLH_JOINT_NAMES[*j].to_string(),
                    joint: name.clone(),
                })?;
            out[*j] = Some(b);
        }
        if out[joint::PELVIS].is_none() {
            return Err(RetargetError::Invalid {
                path: self.source.clone(),
                field: "joints.Pelvis".into(),
                msg: "the map must give the BVH joint of the SMPL Pelvis".into(),
            });
        }
        Ok(out)
    }
}

/// Length unit of a BVH file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BvhUnits {
    Auto,
    MetresPerUnit(f64),
}

/// Orientation of the BVH coordinate frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BvhAxes {
    /// Detect up/left/forward from the mapped rest pose (pelvis → neck/head is up, right hip →
    /// left hip is left), snapped to the coordinate axes when within ~18°.
    Auto,
    /// The rotation taking BVH coordinates to the SMPL body frame (y up, x left, z forward);
    /// identity for y-up, z-forward rigs such as CMU.
    ToSmplBody(DQuat),
}

/// Options of [`bvh_to_clip`].
#[derive(Debug, Clone)]
pub struct BvhImport {
    /// `None`: detect one of the built-in maps.
    pub map: Option<JointMap>,
    pub units: BvhUnits,
    pub axes: BvhAxes,
    /// The SMPL skeleton the motion is meant for.
    pub skeleton: HumanSkeleton,
    /// Scale the root trajectory by the SMPL/BVH leg-length ratio.
    pub scale_to_skeleton: bool,
    /// Shift vertically so that the feet of `skeleton` touch z = 0.
    pub ground: bool,
    /// Rotate about z so that the first frame faces +x.
    pub face_forward_x: bool,
}

impl Default for BvhImport {
    fn default() -> Self {
        Self {
            map: None,
            units: BvhUnits::Auto,
            axes: BvhAxes::Auto,
            skeleton: HumanSkeleton::default(),
            scale_to_skeleton: true,
            ground: true,
            face_forward_x: true,
        }
    }
}

/// Candidate units for auto-detection: (metres per unit, name).
const UNIT_CANDIDATES: [(f64, &str); 5] = [
    (1.0, "m"),
    (0.01, "cm"),
    (0.001, "mm"),
    (0.0254, "inch"),
    (CMU_UNIT_METRES, "CMU unit"),
];

/// What the conversion decided, for logs and tests.
#[derive(Debug, Clone)]
pub struct BvhConversion {
    pub clip: MotionClip,
    pub map: JointMap,
    /// SMPL joint → BVH joint.
    pub resolved: [Option<usize>; NUM_JOINTS],
    /// Per SMPL joint whose bone follows a BVH bone: that bone.
    pub bone_targets: [Option<BoneTarget>; NUM_JOINTS],
    pub metres_per_unit: f64,
    /// BVH coordinates → SMPL body frame.
    pub to_smpl_body: DQuat,
    /// Root trajectory scale applied after the unit conversion.
    pub root_scale: f64,
    /// Vertical shift applied (m).
    pub ground_shift: f64,
    /// Rotation about z applied to face +x (rad).
    pub heading_turn: f64,
    /// Rotation taking BVH-coordinate directions to the clip world (axes, then heading turn).
    pub bvh_to_world: DQuat,
}

/// The BVH bone an SMPL bone follows: from joint `start` to joint `end` plus `end_site` (an
/// End Site offset in `end`'s frame; zero for the joint itself).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoneTarget {
    pub start: usize,
    pub end: usize,
    pub end_site: DVec3,
}

impl BoneTarget {
    /// Position (BVH coordinates) of the bone's far end.
    pub fn end_position(&self, pose: &BvhPose) -> DVec3 {
        pose.positions[self.end] + pose.rotations[self.end] * self.end_site
    }
}

fn snap_axis(v: DVec3) -> DVec3 {
    let a = v.abs();
    let (i, m) = if a.x >= a.y && a.x >= a.z {
        (0, a.x)
    } else if a.y >= a.z {
        (1, a.y)
    } else {
        (2, a.z)
    };
    if m < 0.95 * v.length() {
        return v.normalize();
    }
    let mut out = DVec3::ZERO;
    out[i] = v[i].signum();
    out
}

/// Converts a BVH clip to a [`MotionClip`] on the SMPL+H tree (see the module doc).
pub fn bvh_to_clip(bvh: &Bvh, opts: &BvhImport) -> Result<BvhConversion> {
    let map = match &opts.map {
        Some(m) => m.clone(),
        None => JointMap::detect(bvh).ok_or_else(|| RetargetError::Invalid {
            path: bvh.path.clone(),
            field: "joint map".into(),
            msg: format!(
                "none of the built-in maps ({}) fits this skeleton; give a TOML joint map",
                JointMap::builtin()
                    .iter()
                    .map(|m| m.name.clone())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?,
    };
    let resolved = map.resolve(bvh)?;
    let rest = bvh.pose(None);
    let invalid = |field: &str, msg: String| RetargetError::Invalid {
        path: bvh.path.clone(),
        field: field.to_string(),
        msg,
    };

    // Axes: BVH coordinates -> SMPL body frame.
    let to_body = match opts.axes {
        BvhAxes::ToSmplBody(q) => q,
        BvhAxes::Auto => {
            let pos = |j: usize| resolved[j].map(|b| rest.positions[b]);
            let pelvis = pos(joint::PELVIS).unwrap_or(DVec3::ZERO);
            let top = pos(joint::HEAD)
                .or(pos(joint::NECK))
                .or(pos(joint::SPINE3))
                .ok_or_else(|| {
                    invalid(
                        "axes",
                        "auto axes need Head, Neck or Spine3 in the joint map".into(),
                    )
                })?;
            let left = match (pos(joint::L_HIP), pos(joint::R_HIP)) {
                (Some(l), Some(r)) => l - r,
                _ => match (pos(joint::L_SHOULDER), pos(joint::R_SHOULDER)) {
                    (Some(l), Some(r)) => l - r,
                    _ => {
                        return Err(invalid(
                            "axes",
                            "auto axes need L_/R_Hip or L_/R_Shoulder in the joint map".into(),
                        ));
                    }
                },
            };
            let up = top - pelvis;
            if up.length() < 1e-9
                || left.length() < 1e-9
                || up.normalize().cross(left.normalize()).length() < 0.5
            {
                return Err(invalid(
                    "axes",
                    "cannot detect up/left from the rest pose; give BvhAxes::ToSmplBody".into(),
                ));
            }
            let up = snap_axis(up);
            let left = snap_axis(left - up * left.dot(up));
            frame_from_two(up, left, DVec3::Y, DVec3::X)
        }
    };

    // Units from the rest hip height along "up".
    let up_bvh = to_body.inverse() * DVec3::Y;
    let metres_per_unit = match opts.units {
        BvhUnits::MetresPerUnit(s) if s.is_finite() && s > 0.0 => s,
        BvhUnits::MetresPerUnit(s) => {
            return Err(invalid("units", format!("{s} metres per unit must be > 0")));
        }
        BvhUnits::Auto => {
            let root = rest.positions[0];
            let mut lowest = 0.0f64;
            for (j, jt) in bvh.joints.iter().enumerate() {
                lowest = lowest.min((rest.positions[j] - root).dot(up_bvh));
                for e in &jt.end_sites {
                    lowest = lowest.min((rest.positions[j] + *e - root).dot(up_bvh));
                }
            }
            let hip_height = -lowest;
            if hip_height <= 0.0 {
                return Err(invalid(
                    "units",
                    "no joint below the root in the rest pose; give BvhUnits::MetresPerUnit".into(),
                ));
            }
            let best = UNIT_CANDIDATES
                .iter()
                .min_by(|a, b| {
                    let ea = (hip_height * a.0 / 0.9).ln().abs();
                    let eb = (hip_height * b.0 / 0.9).ln().abs();
                    ea.total_cmp(&eb)
                })
                .map_or(1.0, |c| c.0);
            tracing::debug!(hip_height, metres_per_unit = best, "BVH units detected");
            best
        }
    };

    let skel = &opts.skeleton;
    let smpl_rest = skel.rest_positions();
    let eps = 1e-6 / metres_per_unit;
    // Bone targets and rest alignments.
    let mut targets: [Option<BoneTarget>; NUM_JOINTS] = [None; NUM_JOINTS];
    let mut align = [DQuat::IDENTITY; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let (Some(b), Some(c)) = (resolved[j], primary_child(j)) else {
            continue;
        };
        let direct = resolved[c].and_then(|bc| {
            let d = rest.positions[bc] - rest.positions[b];
            (d.length() > eps).then_some((bc, DVec3::ZERO, d))
        });
        let Some((end, end_site, d_rest)) = direct.or_else(|| bvh.bone_end(b, &rest, eps)) else {
            continue;
        };
        let d_smpl = smpl_rest[c] - smpl_rest[j];
        if d_smpl.length() < 1e-9 {
            continue;
        }
        targets[j] = Some(BoneTarget {
            start: b,
            end,
            end_site,
        });
        align[j] = if is_foot(j) {
            heading_arc(d_smpl, to_body * d_rest)
        } else {
            shortest_arc(d_smpl, to_body * d_rest)
        };
    }

    let w = SMPL_TO_WORLD * to_body;
    let n = bvh.num_frames;
    let mut rotations = Vec::with_capacity(n);
    let mut root_translation = Vec::with_capacity(n);
    for f in 0..n {
        let pose = bvh.pose(Some(f));
        let mut global = [DQuat::IDENTITY; NUM_JOINTS];
        let mut local = [DVec3::ZERO; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            let parent_g = parent(j).map_or(SMPL_TO_WORLD, |p| global[p]);
            let g = match resolved[j] {
                None => parent_g,
                Some(b) => {
                    let mut g = w * pose.rotations[b] * to_body.inverse() * align[j];
                    if let (Some(t), Some(c)) = (&targets[j], primary_child(j))
                        && j != joint::PELVIS
                        && !is_foot(j)
                    {
                        let want = w * (t.end_position(&pose) - pose.positions[b]);
                        let have = g * (smpl_rest[c] - smpl_rest[j]);
                        g = shortest_arc(have, want) * g;
                    }
                    g.normalize()
                }
            };
            global[j] = g;
            local[j] = match parent(j) {
                Some(p) => quat_to_axis_angle(global[p].inverse() * g),
                None => quat_to_axis_angle(g),
            };
        }
        rotations.push(local);
        let root_b = resolved[joint::PELVIS].unwrap_or(0);
        root_translation.push(w * pose.positions[root_b] * metres_per_unit);
    }

    // Leg-length ratio (SMPL / BVH), from the mapped hip-knee-ankle chains.
    let mut root_scale = 1.0;
    if opts.scale_to_skeleton {
        let chain = |h: usize, k: usize, a: usize| -> Option<f64> {
            let (h, k, a) = (resolved[h]?, resolved[k]?, resolved[a]?);
            let p = &rest.positions;
            Some(((p[k] - p[h]).length() + (p[a] - p[k]).length()) * metres_per_unit)
        };
        let bvh_leg = chain(joint::L_HIP, joint::L_KNEE, joint::L_ANKLE)
            .into_iter()
            .chain(chain(joint::R_HIP, joint::R_KNEE, joint::R_ANKLE))
            .collect::<Vec<_>>();
        if bvh_leg.is_empty() {
            return Err(invalid(
                "joint map",
                "scale_to_skeleton needs L_/R_Hip, Knee and Ankle mapped".into(),
            ));
        }
        let bvh_leg = bvh_leg.iter().sum::<f64>() / bvh_leg.len() as f64;
        let smpl_leg = 0.5 * (skel.leg_length(0) + skel.leg_length(1));
        root_scale = smpl_leg / bvh_leg;
        for t in &mut root_translation {
            *t *= root_scale;
        }
    }

    let name = bvh
        .path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut clip = MotionClip {
        name,
        source: Some(bvh.path.clone()),
        fps: bvh.fps(),
        root_translation,
        rotations,
        has_hands: false,
        betas: None,
        gender: None,
    };
    let mut heading_turn = 0.0;
    if opts.face_forward_x {
        let before = crate::human::frames::heading(crate::human::frames::axis_angle_to_quat(
            clip.rotations[0][0],
        ));
        clip.face_forward_x();
        heading_turn = -before;
    }
    let mut ground_shift = 0.0;
    if opts.ground {
        ground_shift = -ground_height(skel, &clip);
        for t in &mut clip.root_translation {
            t.z += ground_shift;
        }
    }
    clip.validate()?;
    Ok(BvhConversion {
        clip,
        map,
        resolved,
        bone_targets: targets,
        metres_per_unit,
        to_smpl_body: to_body,
        root_scale,
        ground_shift,
        heading_turn,
        bvh_to_world: DQuat::from_rotation_z(heading_turn) * w,
    })
}

/// Ankles and feet: their rest alignment only matches the heading (see [`bvh_to_clip`]).
fn is_foot(j: usize) -> bool {
    matches!(
        j,
        joint::L_ANKLE | joint::R_ANKLE | joint::L_FOOT | joint::R_FOOT
    )
}

/// Rotation about the body up axis (y) taking the horizontal part of `from` to that of `to`.
fn heading_arc(from: DVec3, to: DVec3) -> DQuat {
    let (a, b) = (DVec3::new(from.x, 0.0, from.z), DVec3::new(to.x, 0.0, to.z));
    if a.length() < 1e-9 || b.length() < 1e-9 {
        return DQuat::IDENTITY;
    }
    shortest_arc(a, b)
}

/// Ground height of a clip on `skel`: the median sole height of the feet while they stand
/// still (ball-of-foot horizontal speed < 0.2 m/s), else the 5th percentile of the per-frame
/// lowest sole.
pub fn ground_height(skel: &HumanSkeleton, clip: &MotionClip) -> f64 {
    let n = clip.num_frames();
    let poses: Vec<_> = (0..n)
        .map(|f| {
            forward_kinematics_quat(skel, &clip.local_quats(f), clip.root_translation[f]).positions
        })
        .collect();
    let mut stance = Vec::new();
    let mut lows = Vec::with_capacity(n);
    for f in 0..n {
        let (a, b) = (f.saturating_sub(1), (f + 1).min(n - 1));
        let dt = (b - a).max(1) as f64 / clip.fps;
        let mut low = f64::INFINITY;
        for side in 0..2 {
            let (ankle, ball) = if side == 0 {
                (joint::L_ANKLE, joint::L_FOOT)
            } else {
                (joint::R_ANKLE, joint::R_FOOT)
            };
            let p = &poses[f];
            let h = (p[ankle].z - skel.ankle_sole_height[side])
                .min(p[ball].z - skel.ball_sole_height[side]);
            low = low.min(h);
            let d = poses[b][ball] - poses[a][ball];
            if DVec3::new(d.x, d.y, 0.0).length() / dt < 0.2 {
                stance.push(h);
            }
        }
        lows.push(low);
    }
    let pick = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    if stance.len() >= n / 10 && !stance.is_empty() {
        pick(&mut stance, 0.5)
    } else {
        pick(&mut lows, 0.05)
    }
}

/// Lowest sole point (m, world z) of frame `f`: min over both feet of ankle / ball joint heights
/// minus their rest sole heights.
pub fn lowest_sole(skel: &HumanSkeleton, clip: &MotionClip, f: usize) -> f64 {
    let pose = forward_kinematics_quat(skel, &clip.local_quats(f), clip.root_translation[f]);
    let p = &pose.positions;
    [
        p[joint::L_ANKLE].z - skel.ankle_sole_height[0],
        p[joint::R_ANKLE].z - skel.ankle_sole_height[1],
        p[joint::L_FOOT].z - skel.ball_sole_height[0],
        p[joint::R_FOOT].z - skel.ball_sole_height[1],
    ]
    .into_iter()
    .fold(f64::INFINITY, f64::min)
}

/// Reads a BVH file and converts it with `opts`.
pub fn read_bvh(path: impl AsRef<Path>, opts: &BvhImport) -> Result<BvhConversion> {
    let bvh = Bvh::load(path)?;
    bvh_to_clip(&bvh, opts)
}
