//! The SMPL+H kinematic tree and this project's own parametric rest skeleton.
//!
//! # Tree
//! 52 joints in SMPL+H order: the 22 SMPL body joints, then 15 left-hand and 15 right-hand
//! joints (index, middle, pinky, ring, thumb; 3 each), with the parents of the public SMPL+H
//! `kintree_table` (checked against the published table: body
//! `[-1,0,0,0,1,2,3,4,5,6,7,8,9,9,9,12,13,14,16,17,18,19]`, every finger chain hanging off its
//! wrist, 20 or 21).
//!
//! # Rest frame (SMPL body frame)
//! The T-pose: y up, x towards the body's **left**, z **forward** (the direction the person
//! faces); arms horizontal along ±x, palms down. All local rotations are identity in this pose.
//! See [`crate::human::frames`] for the world frames.
//!
//! # Parametric skeleton (why not SMPL's)
//! SMPL's `J_regressor`/template are licence-restricted and are not shipped, so the default rest
//! offsets come from an anthropometric model. Segment lengths are fractions of body height `H`
//! after Winter, *Biomechanics and Motor Control of Human Movement* (4th ed., 2009, Fig. 4.1),
//! which reproduces Drillis & Contini (1966): hip joint 0.530H, knee 0.285H, ankle 0.039H,
//! shoulder 0.818H above the floor, shoulder width 0.259H, upper arm 0.186H, forearm 0.146H,
//! hand 0.108H, foot length 0.152H. Quantities the table does not give (spine subdivision, joint
//! centre depths, finger bases) are placed to follow the proportions of the SMPL joint layout.
//! Every offset belongs to one [`Segment`]; the parameter vector is
//! `[height, scale_0 .. scale_{N_SEGMENTS-1}]` (see [`SkeletonParams::to_vector`]); a symmetric
//! fit ties left and right through [`SkeletonParams::from_symmetric`] /
//! [`SYMMETRIC_INDEX`].

use glam::DVec3;

/// Number of SMPL+H joints.
pub const NUM_JOINTS: usize = 52;
/// Number of body joints (without the hands).
pub const NUM_BODY_JOINTS: usize = 22;

/// The 52 SMPL+H joint names, exactly as SMPL spells them.
pub const SMPLH_JOINT_NAMES: [&str; NUM_JOINTS] = gbc_core::robot::description::SMPL_H_JOINT_NAMES;

/// Parent of every joint (`-1` for the root), as in SMPL+H's `kintree_table[0]`.
pub const SMPLH_PARENTS: [i32; NUM_JOINTS] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 22, 23, 20, 25,
    26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49,
    50,
];

/// Parent index of joint `j`, `None` for the root.
pub fn parent(j: usize) -> Option<usize> {
    usize::try_from(SMPLH_PARENTS[j]).ok()
}

/// Index of an SMPL+H joint by name.
pub fn joint_index(name: &str) -> Option<usize> {
    SMPLH_JOINT_NAMES.iter().position(|n| *n == name)
}

/// Named indices used across the crate.
pub mod joint {
    pub const PELVIS: usize = 0;
    pub const L_HIP: usize = 1;
    pub const R_HIP: usize = 2;
    pub const SPINE1: usize = 3;
    pub const L_KNEE: usize = 4;
    pub const R_KNEE: usize = 5;
    pub const SPINE2: usize = 6;
    pub const L_ANKLE: usize = 7;
    pub const R_ANKLE: usize = 8;
    pub const SPINE3: usize = 9;
    pub const L_FOOT: usize = 10;
    pub const R_FOOT: usize = 11;
    pub const NECK: usize = 12;
    pub const L_COLLAR: usize = 13;
    pub const R_COLLAR: usize = 14;
    pub const HEAD: usize = 15;
    pub const L_SHOULDER: usize = 16;
    pub const R_SHOULDER: usize = 17;
    pub const L_ELBOW: usize = 18;
    pub const R_ELBOW: usize = 19;
    pub const L_WRIST: usize = 20;
    pub const R_WRIST: usize = 21;
    pub const L_MIDDLE1: usize = 25;
    pub const L_MIDDLE3: usize = 27;
    pub const R_MIDDLE1: usize = 40;
    pub const R_MIDDLE3: usize = 42;
}

/// The child that defines a joint's bone direction (the bone "owned" by the joint's rotation);
/// `None` for leaves. Joints with several children use the one continuing the chain.
pub fn primary_child(j: usize) -> Option<usize> {
    use joint::*;
    match j {
        PELVIS => Some(SPINE1),
        SPINE3 => Some(NECK),
        L_WRIST => Some(L_MIDDLE1),
        R_WRIST => Some(R_MIDDLE1),
        _ => (0..NUM_JOINTS).find(|&c| parent(c) == Some(j)),
    }
}

/// Body side of a segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Center,
    Left,
    Right,
}

/// Anthropometric segment kinds; the symmetric parameter vector has one scale per kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentKind {
    /// Pelvis joint to hip joint centre.
    Pelvis,
    Thigh,
    Shank,
    /// Ankle to the ball of the foot (SMPL `*_Foot`); also scales the sole heights.
    Foot,
    LowerSpine,
    MidSpine,
    UpperSpine,
    Neck,
    Head,
    /// Upper spine to the collar (sterno-clavicular region).
    Collar,
    /// Collar to the shoulder joint centre (clavicle).
    Clavicle,
    UpperArm,
    Forearm,
    /// Wrist to finger bases and the phalanges.
    Hand,
}

impl SegmentKind {
    pub const ALL: [SegmentKind; 14] = [
        Self::Pelvis,
        Self::Thigh,
        Self::Shank,
        Self::Foot,
        Self::LowerSpine,
        Self::MidSpine,
        Self::UpperSpine,
        Self::Neck,
        Self::Head,
        Self::Collar,
        Self::Clavicle,
        Self::UpperArm,
        Self::Forearm,
        Self::Hand,
    ];
    pub fn is_sided(self) -> bool {
        !matches!(
            self,
            Self::LowerSpine | Self::MidSpine | Self::UpperSpine | Self::Neck | Self::Head
        )
    }
}

/// Number of symmetric segment kinds.
pub const NUM_SEGMENT_KINDS: usize = 14;
/// Number of per-side segments (entries of the full scale vector).
pub const NUM_SEGMENTS: usize = 23;

/// A segment: a kind and a side. Its index in the full scale vector is [`Segment::index`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    pub kind: SegmentKind,
    pub side: Side,
}

impl Segment {
    /// All segments in scale-vector order: per kind, `Center` or `Left` then `Right`.
    pub fn all() -> Vec<Segment> {
        let mut v = Vec::with_capacity(NUM_SEGMENTS);
        for kind in SegmentKind::ALL {
            if kind.is_sided() {
                v.push(Segment {
                    kind,
                    side: Side::Left,
                });
                v.push(Segment {
                    kind,
                    side: Side::Right,
                });
            } else {
                v.push(Segment {
                    kind,
                    side: Side::Center,
                });
            }
        }
        v
    }
    pub fn index(self) -> usize {
        Segment::all().iter().position(|s| *s == self).unwrap_or(0)
    }
    pub fn name(self) -> String {
        match self.side {
            Side::Center => format!("{:?}", self.kind),
            Side::Left => format!("L_{:?}", self.kind),
            Side::Right => format!("R_{:?}", self.kind),
        }
    }
}

/// For each entry of the full scale vector, the index of its symmetric kind (left and right
/// share one), so `full = symmetric.index_select(SYMMETRIC_INDEX)`.
pub const SYMMETRIC_INDEX: [usize; NUM_SEGMENTS] = [
    0, 0, 1, 1, 2, 2, 3, 3, 4, 5, 6, 7, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13,
];

fn sided(kind: SegmentKind, left: bool) -> Segment {
    Segment {
        kind,
        side: if left { Side::Left } else { Side::Right },
    }
}

fn center(kind: SegmentKind) -> Segment {
    Segment {
        kind,
        side: Side::Center,
    }
}

/// Rest offset of each joint from its parent in units of body height, and the segment that
/// scales it (left side given; right side mirrors x). See the module doc for the sources.
pub fn unit_rest_offsets() -> [(DVec3, Segment); NUM_JOINTS] {
    use SegmentKind as K;
    let mut out = [(DVec3::ZERO, center(K::Pelvis)); NUM_JOINTS];
    // (joint, offset, kind) for the central and left joints; right joints mirror x.
    let body: [(usize, [f64; 3], SegmentKind); 13] = [
        (1, [0.052, -0.032, 0.0], K::Pelvis), // hip 0.529H above the floor (Winter 0.530H)
        (3, [0.0, 0.065, -0.010], K::LowerSpine),
        (4, [0.0, -0.245, 0.0], K::Thigh), // 0.530H - 0.285H
        (6, [0.0, 0.080, 0.004], K::MidSpine),
        (7, [0.0, -0.246, 0.0], K::Shank), // 0.285H - 0.039H
        (9, [0.0, 0.033, 0.012], K::UpperSpine),
        (10, [0.0, -0.027, 0.076], K::Foot), // ball of the foot, half the 0.152H foot length
        (12, [0.0, 0.100, -0.012], K::Neck),
        (13, [0.045, 0.070, -0.004], K::Collar),
        (15, [0.0, 0.052, 0.018], K::Head),
        (16, [0.085, 0.010, -0.006], K::Clavicle), // shoulder 0.819H high, 0.13H = 0.259H/2 wide
        (18, [0.186, 0.0, 0.0], K::UpperArm),
        (20, [0.146, 0.0, 0.0], K::Forearm),
    ];
    // Hand (left), relative to the wrist / previous phalanx; palm down, fingers along +x, the
    // thumb towards +z (forward). Middle finger: 0.055 + 0.022 + 0.015 + tip = 0.108H (Winter).
    let hand: [[f64; 3]; 15] = [
        [0.052, -0.002, 0.014],
        [0.020, 0.0, 0.0],
        [0.014, 0.0, 0.0],
        [0.055, 0.0, 0.003],
        [0.022, 0.0, 0.0],
        [0.015, 0.0, 0.0],
        [0.044, -0.004, -0.020],
        [0.014, 0.0, 0.0],
        [0.011, 0.0, 0.0],
        [0.050, -0.002, -0.009],
        [0.019, 0.0, 0.0],
        [0.013, 0.0, 0.0],
        [0.016, -0.008, 0.014],
        [0.016, -0.002, 0.012],
        [0.014, 0.0, 0.008],
    ];
    for (j, off, kind) in body {
        let v = DVec3::from_array(off);
        match SMPLH_JOINT_NAMES[j].strip_prefix("L_") {
            Some(rest) => {
                out[j] = (v, sided(kind, true));
                let right = format!("R_{rest}");
                if let Some(r) = joint_index(&right) {
                    out[r] = (DVec3::new(-v.x, v.y, v.z), sided(kind, false));
                }
            }
            None => out[j] = (v, center(kind)),
        }
    }
    for (k, off) in hand.iter().enumerate() {
        let v = DVec3::from_array(*off);
        out[22 + k] = (v, sided(K::Hand, true));
        out[37 + k] = (DVec3::new(-v.x, v.y, v.z), sided(K::Hand, false));
    }
    out
}

/// Height of the ankle joint and of the ball-of-foot joint above the sole in the rest pose, in
/// units of body height (scaled by the foot segment). Winter: ankle 0.039H.
pub const UNIT_ANKLE_SOLE_HEIGHT: f64 = 0.039;
pub const UNIT_BALL_SOLE_HEIGHT: f64 = 0.012;

/// The explicit parameter vector of the parametric skeleton: global body height (m) and one
/// multiplicative scale per [`Segment`] (1 = Winter's proportions).
#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonParams {
    pub height: f64,
    pub scales: [f64; NUM_SEGMENTS],
}

impl Default for SkeletonParams {
    /// A 1.70 m adult with Winter's proportions.
    fn default() -> Self {
        Self::with_height(1.70)
    }
}

impl SkeletonParams {
    pub fn with_height(height: f64) -> Self {
        Self {
            height,
            scales: [1.0; NUM_SEGMENTS],
        }
    }
    /// Build from one scale per [`SegmentKind`] (left = right).
    pub fn from_symmetric(height: f64, kind_scales: &[f64; NUM_SEGMENT_KINDS]) -> Self {
        let mut scales = [1.0; NUM_SEGMENTS];
        for (s, &k) in scales.iter_mut().zip(SYMMETRIC_INDEX.iter()) {
            *s = kind_scales[k];
        }
        Self { height, scales }
    }
    /// `[height, scales...]`, length `1 + NUM_SEGMENTS`.
    pub fn to_vector(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(1 + NUM_SEGMENTS);
        v.push(self.height);
        v.extend_from_slice(&self.scales);
        v
    }
    /// Inverse of [`Self::to_vector`]; `None` if the length is wrong.
    pub fn from_vector(v: &[f64]) -> Option<Self> {
        if v.len() != 1 + NUM_SEGMENTS {
            return None;
        }
        let mut scales = [0.0; NUM_SEGMENTS];
        scales.copy_from_slice(&v[1..]);
        Some(Self {
            height: v[0],
            scales,
        })
    }
    fn scale(&self, kind: SegmentKind, left: bool) -> f64 {
        let seg = if kind.is_sided() {
            sided(kind, left)
        } else {
            center(kind)
        };
        self.scales[seg.index()]
    }
    /// The rest skeleton these parameters describe.
    pub fn skeleton(&self) -> HumanSkeleton {
        let unit = unit_rest_offsets();
        let mut offsets = [DVec3::ZERO; NUM_JOINTS];
        for (o, (u, seg)) in offsets.iter_mut().zip(unit.iter()) {
            *o = *u * (self.height * self.scales[seg.index()]);
        }
        let sole = |left: bool| {
            let s = self.scale(SegmentKind::Foot, left) * self.height;
            (UNIT_ANKLE_SOLE_HEIGHT * s, UNIT_BALL_SOLE_HEIGHT * s)
        };
        let (la, lb) = sole(true);
        let (ra, rb) = sole(false);
        HumanSkeleton {
            offsets,
            ankle_sole_height: [la, ra],
            ball_sole_height: [lb, rb],
        }
    }
}

/// A rest skeleton on the SMPL+H tree: per-joint offsets from the parent in the SMPL T-pose
/// frame (m), plus the sole heights used for ground contact.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanSkeleton {
    pub offsets: [DVec3; NUM_JOINTS],
    /// Height of the left/right ankle joint above the sole in the rest pose (m).
    pub ankle_sole_height: [f64; 2],
    /// Height of the left/right ball-of-foot (`*_Foot`) joint above the sole (m).
    pub ball_sole_height: [f64; 2],
}

impl Default for HumanSkeleton {
    fn default() -> Self {
        SkeletonParams::default().skeleton()
    }
}

impl HumanSkeleton {
    /// Skeleton from rest joint positions (e.g. an SMPL model's regressed joints).
    pub fn from_rest_positions(pos: &[DVec3; NUM_JOINTS]) -> Self {
        let mut offsets = [DVec3::ZERO; NUM_JOINTS];
        for j in 1..NUM_JOINTS {
            if let Some(p) = parent(j) {
                offsets[j] = pos[j] - pos[p];
            }
        }
        // Sole heights: the foot joint's drop below the ankle plus a ball height of 45% of it
        // (the ratio of Winter's proportions used by the parametric model).
        let sole = |ankle: usize, foot: usize| {
            let drop = (pos[ankle].y - pos[foot].y).max(0.0);
            let ball =
                drop * UNIT_BALL_SOLE_HEIGHT / (UNIT_ANKLE_SOLE_HEIGHT - UNIT_BALL_SOLE_HEIGHT);
            (drop + ball, ball)
        };
        let (la, lb) = sole(joint::L_ANKLE, joint::L_FOOT);
        let (ra, rb) = sole(joint::R_ANKLE, joint::R_FOOT);
        Self {
            offsets,
            ankle_sole_height: [la, ra],
            ball_sole_height: [lb, rb],
        }
    }
    /// Rest joint positions with the pelvis at the origin (SMPL frame).
    pub fn rest_positions(&self) -> [DVec3; NUM_JOINTS] {
        let mut p = [DVec3::ZERO; NUM_JOINTS];
        for j in 1..NUM_JOINTS {
            if let Some(q) = parent(j) {
                p[j] = p[q] + self.offsets[j];
            }
        }
        p
    }
    /// Pelvis height above the floor when standing in the rest pose with flat feet.
    pub fn standing_pelvis_height(&self) -> f64 {
        let p = self.rest_positions();
        let l = -p[joint::L_ANKLE].y + self.ankle_sole_height[0];
        let r = -p[joint::R_ANKLE].y + self.ankle_sole_height[1];
        l.max(r)
    }
    /// Hip-to-ankle length of the left (0) or right (1) leg at full extension.
    pub fn leg_length(&self, side: usize) -> f64 {
        let (k, a) = if side == 0 {
            (joint::L_KNEE, joint::L_ANKLE)
        } else {
            (joint::R_KNEE, joint::R_ANKLE)
        };
        self.offsets[k].length() + self.offsets[a].length()
    }
}
