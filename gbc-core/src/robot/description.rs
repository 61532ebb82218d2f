//! `robot.toml`: what a URDF does not say about a robot. It sits beside the URDF and names it.
//!
//! ```toml
//! name = "h1_2"
//! urdf = "h1_2.urdf"                       # relative to this file
//! feet = ["left_ankle_roll_link", "right_ankle_roll_link"]
//! end_effectors = ["left_wrist_yaw_link", "right_wrist_yaw_link", "left_ankle_roll_link", "right_ankle_roll_link"]
//! base_link = "pelvis"                     # optional, default: the URDF root
//! torso_link = "torso_link"                # where a payload is added for domain randomization
//! default_root_height = 1.03               # pelvis height in the default pose on flat ground (m)
//! single_dof_joints = [".*_knee_joint", ".*_elbow_joint"]
//!
//! [default_pose]                           # joint-name regex -> angle (rad); others 0
//! ".*_hip_pitch_joint" = -0.4
//!
//! [[pd_gains]]                             # first matching entry wins; every DoF must match one
//! joints = ".*_hip_.*"
//! stiffness = 200.0
//! damping = 5.0
//! armature = 0.01                          # optional
//!
//! [[mapping]]                              # paper's joint-mapping table (human -> robot)
//! human = ".*_Hip"                        # SMPL+H joint name or regex (full match)
//! robot = ".*_hip_yaw_link"                # robot link regex (full match)
//! weight = 1.0
//!
//! [symmetry]
//! pairs = [["left_(.*)", "right_$1"]]      # regex on joint AND link names; the replacement gives the partner
//! sign_flip = [".*_roll_joint", ".*_yaw_joint", "torso_joint"]  # joints whose angle negates when mirrored
//! ```
//!
//! Mapping entries: `human` is a regex over the 52 SMPL+H joint names and `robot` a regex over
//! link names. Each entry expands to pairs by side: a human match starting with `L_` / `R_`
//! pairs with the robot match whose name contains the left / right side word (`left_` / `right_`
//! by default, `[symmetry] side_words`); an unsided human joint (`Pelvis`) needs exactly one robot
//! match. An entry whose regex matches nothing, or matches two robot links
//! for one human joint, is an error naming the entry.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    pub name: String,
    /// URDF path relative to the robot.toml.
    pub urdf: String,
    #[serde(default)]
    pub base_link: Option<String>,
    #[serde(default)]
    pub torso_link: Option<String>,
    pub feet: Vec<String>,
    #[serde(default)]
    pub end_effectors: Vec<String>,
    /// Root height in the default pose standing on flat ground (m).
    pub default_root_height: f64,
    #[serde(default)]
    pub single_dof_joints: Vec<String>,
    /// Joint-name regex -> angle (rad).
    #[serde(default)]
    pub default_pose: BTreeMap<String, f64>,
    pub pd_gains: Vec<PdGains>,
    #[serde(default)]
    pub mapping: Vec<MappingEntry>,
    pub symmetry: SymmetryConfig,
    /// Extra paired reference poses for shape calibration: joint-name regex -> angle (rad).
    #[serde(default)]
    pub calibration_poses: Vec<BTreeMap<String, f64>>,
    /// Training steps of this robot's IK network, where the retargeting default (6,000) falls
    /// short of it; `retarget train train.steps=N` still overrides it.
    #[serde(default)]
    pub ik_train_steps: Option<usize>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PdGains {
    /// Regex over joint names.
    pub joints: String,
    pub stiffness: f64,
    pub damping: f64,
    #[serde(default)]
    pub armature: f64,
    #[serde(default)]
    pub friction: f64,
    /// Overrides the URDF effort limit when set.
    #[serde(default)]
    pub effort_limit: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MappingEntry {
    /// SMPL+H joint name or regex.
    pub human: String,
    /// Robot link regex.
    pub robot: String,
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SymmetryConfig {
    /// Regex -> replacement pairs that map a left name to its right partner (and back by the
    /// reverse pair, generated automatically), applied to joint and link names.
    pub pairs: Vec<[String; 2]>,
    /// Regexes of joints whose angle negates under the sagittal mirror.
    #[serde(default)]
    pub sign_flip: Vec<String>,
    /// Substrings that mark a robot link as left / right, for pairing mapping entries by side.
    #[serde(default = "default_side_words")]
    pub side_words: [String; 2],
}

fn default_side_words() -> [String; 2] {
    ["left".to_string(), "right".to_string()]
}

// ---------------------------------------------------------------------------------------------
// Loading and resolving against the URDF

use super::model::RobotModel;
use super::urdf::{UrdfOptions, load_urdf_with};
use crate::error::{CoreError, Result};
use regex::Regex;
use std::path::{Path, PathBuf};

/// The 52 SMPL+H joints in SMPL+H order: 22 body joints, then 15 left-hand and 15 right-hand
/// joints (index, middle, pinky, ring, thumb; 1 = proximal).
pub const SMPL_H_JOINT_NAMES: [&str; 52] = [
    "Pelvis",
    "L_Hip",
    "R_Hip",
    "Spine1",
    "L_Knee",
    "R_Knee",
    "Spine2",
    "L_Ankle",
    "R_Ankle",
    "Spine3",
    "L_Foot",
    "R_Foot",
    "Neck",
    "L_Collar",
    "R_Collar",
    "Head",
    "L_Shoulder",
    "R_Shoulder",
    "L_Elbow",
    "R_Elbow",
    "L_Wrist",
    "R_Wrist", //
    "L_Index1",
    "L_Index2",
    "L_Index3",
    "L_Middle1",
    "L_Middle2",
    "L_Middle3",
    "L_Pinky1",
    "L_Pinky2",
    "L_Pinky3",
    "L_Ring1",
    "L_Ring2",
    "L_Ring3",
    "L_Thumb1",
    "L_Thumb2",
    "L_Thumb3",
    "R_Index1",
    "R_Index2",
    "R_Index3",
    "R_Middle1",
    "R_Middle2",
    "R_Middle3",
    "R_Pinky1",
    "R_Pinky2",
    "R_Pinky3",
    "R_Ring1",
    "R_Ring2",
    "R_Ring3",
    "R_Thumb1",
    "R_Thumb2",
    "R_Thumb3",
];

/// A robot: its URDF model, its `robot.toml` and that description resolved to indices.
#[derive(Clone, Debug)]
pub struct Robot {
    pub model: RobotModel,
    pub desc: RobotDescription,
    pub resolved: ResolvedDescription,
    /// The folder of the robot.toml.
    pub dir: PathBuf,
}

/// One row of the human -> robot joint-mapping table.
#[derive(Clone, Debug, PartialEq)]
pub struct MappingPair {
    /// SMPL+H joint name (one of [`SMPL_H_JOINT_NAMES`]).
    pub human: String,
    /// Index of the robot link in [`RobotModel::links`].
    pub link: usize,
    pub weight: f64,
}

/// [`RobotDescription`] with every regex and name resolved against the model. Per-DoF vectors
/// are in `q` order ([`RobotModel::dofs`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedDescription {
    pub stiffness: Vec<f64>,
    pub damping: Vec<f64>,
    pub armature: Vec<f64>,
    pub friction: Vec<f64>,
    /// `pd_gains.effort_limit` where set, else the URDF effort limit (`inf` when none).
    pub effort: Vec<f64>,
    /// Default joint positions (`default_pose`; 0 where no entry matches).
    pub q0: Vec<f64>,
    /// `calibration_poses`, each resolved like `default_pose`.
    pub calibration_q: Vec<Vec<f64>>,
    pub default_root_height: f64,
    pub base_link: usize,
    pub torso_link: Option<usize>,
    pub feet: Vec<usize>,
    pub end_effectors: Vec<usize>,
    /// DoF indices of the `single_dof_joints`, ascending.
    pub single_dof_joints: Vec<usize>,
    /// Mirror partner of each DoF (itself for centre joints).
    pub dof_mirror: Vec<usize>,
    /// -1 for `sign_flip` joints, else 1: `q_mirrored[dof_mirror[i]] = dof_sign[i] * q[i]`.
    pub dof_sign: Vec<f32>,
    /// Mirror partner of each link (itself for centre links).
    pub link_mirror: Vec<usize>,
    pub mapping: Vec<MappingPair>,
}

/// Reads a `robot.toml` and the URDF it names (meshes loaded), and resolves the description.
pub fn load_robot(toml_path: &Path) -> Result<Robot> {
    load_robot_with(toml_path, &UrdfOptions::default())
}

pub fn load_robot_with(toml_path: &Path, opts: &UrdfOptions) -> Result<Robot> {
    let text = std::fs::read_to_string(toml_path).map_err(|e| CoreError::io(toml_path, e))?;
    let desc: RobotDescription = crate::config::parse_toml(&text, toml_path)?;
    let dir = match toml_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let model = load_urdf_with(&dir.join(&desc.urdf), opts)?;
    let resolved = resolve(&desc, &model, toml_path)?;
    Ok(Robot {
        model,
        desc,
        resolved,
        dir,
    })
}

/// A full-match regex: `^(?:pattern)$`.
fn full_regex(pattern: &str, field: &str, path: &Path) -> Result<Regex> {
    Regex::new(&format!("^(?:{pattern})$")).map_err(|e| CoreError::Description {
        path: path.to_path_buf(),
        field: field.to_string(),
        message: format!("bad regex `{pattern}`: {e}"),
    })
}

/// Resolves `desc` against `model`; `path` (the robot.toml) is what errors name.
pub fn resolve(
    desc: &RobotDescription,
    model: &RobotModel,
    path: &Path,
) -> Result<ResolvedDescription> {
    let err = |field: String, message: String| CoreError::Description {
        path: path.to_path_buf(),
        field,
        message,
    };
    let dof_names = model.dof_names();
    let nd = dof_names.len();
    let link_names: Vec<&str> = model.links.iter().map(|l| l.name.as_str()).collect();

    // PD gains: first matching entry wins, every DoF must be covered, every entry used.
    let mut gain_of: Vec<Option<usize>> = vec![None; nd];
    for (gi, g) in desc.pd_gains.iter().enumerate() {
        let field = format!("pd_gains[{gi}].joints");
        let re = full_regex(&g.joints, &field, path)?;
        let mut any = false;
        for (d, name) in dof_names.iter().enumerate() {
            if re.is_match(name) {
                any = true;
                gain_of[d].get_or_insert(gi);
            }
        }
        if !any {
            return Err(err(
                field,
                format!("`{}` matches no actuated joint", g.joints),
            ));
        }
        for (what, v) in [
            ("stiffness", g.stiffness),
            ("damping", g.damping),
            ("armature", g.armature),
            ("friction", g.friction),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(err(
                    format!("pd_gains[{gi}].{what}"),
                    format!("{v} must be finite and >= 0"),
                ));
            }
        }
        if let Some(e) = g.effort_limit
            && (e.is_nan() || e <= 0.0)
        {
            return Err(err(
                format!("pd_gains[{gi}].effort_limit"),
                format!("{e} must be > 0"),
            ));
        }
    }
    let mut gains = Vec::with_capacity(nd);
    for (d, g) in gain_of.iter().enumerate() {
        match g {
            Some(gi) => gains.push(&desc.pd_gains[*gi]),
            None => {
                return Err(err(
                    "pd_gains".to_string(),
                    format!("no entry matches the actuated joint `{}`", dof_names[d]),
                ));
            }
        }
    }
    let effort: Vec<f64> = gains
        .iter()
        .zip(&model.dofs)
        .map(|(g, &j)| g.effort_limit.unwrap_or(model.joints[j].limits.effort))
        .collect();

    let resolve_pose = |field: &str, pose: &BTreeMap<String, f64>| -> Result<Vec<f64>> {
        let mut q = vec![0.0; nd];
        let mut set_by: Vec<Option<&str>> = vec![None; nd];
        for (pattern, &value) in pose {
            let f = format!("{field}.\"{pattern}\"");
            if !value.is_finite() {
                return Err(err(f, format!("{value} is not finite")));
            }
            let re = full_regex(pattern, &f, path)?;
            let mut any = false;
            for (d, name) in dof_names.iter().enumerate() {
                if !re.is_match(name) {
                    continue;
                }
                any = true;
                if let Some(prev) = set_by[d]
                    && q[d] != value
                {
                    return Err(err(
                        f,
                        format!("joint `{name}` is also set by `{prev}` to a different angle"),
                    ));
                }
                set_by[d] = Some(pattern);
                q[d] = value;
            }
            if !any {
                return Err(err(f, format!("`{pattern}` matches no actuated joint")));
            }
        }
        Ok(q)
    };
    let q0 = resolve_pose("default_pose", &desc.default_pose)?;
    let calibration_q = desc
        .calibration_poses
        .iter()
        .enumerate()
        .map(|(i, p)| resolve_pose(&format!("calibration_poses[{i}]"), p))
        .collect::<Result<Vec<_>>>()?;
    if !desc.default_root_height.is_finite() {
        return Err(err(
            "default_root_height".to_string(),
            "not finite".to_string(),
        ));
    }

    let link = |field: &str, name: &str| -> Result<usize> {
        model.link_index(name).ok_or_else(|| {
            let hint = crate::config::closest(name, link_names.iter().copied())
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            err(
                field.to_string(),
                format!("no link named `{name}` in the URDF{hint}"),
            )
        })
    };
    let base_link = match &desc.base_link {
        Some(n) => link("base_link", n)?,
        None => 0,
    };
    let torso_link = desc
        .torso_link
        .as_deref()
        .map(|n| link("torso_link", n))
        .transpose()?;
    let feet = desc
        .feet
        .iter()
        .enumerate()
        .map(|(i, n)| link(&format!("feet[{i}]"), n))
        .collect::<Result<Vec<_>>>()?;
    let end_effectors = desc
        .end_effectors
        .iter()
        .enumerate()
        .map(|(i, n)| link(&format!("end_effectors[{i}]"), n))
        .collect::<Result<Vec<_>>>()?;

    let mut single = vec![false; nd];
    for (i, pattern) in desc.single_dof_joints.iter().enumerate() {
        let f = format!("single_dof_joints[{i}]");
        let re = full_regex(pattern, &f, path)?;
        let hits: Vec<usize> = (0..nd).filter(|&d| re.is_match(dof_names[d])).collect();
        if hits.is_empty() {
            return Err(err(f, format!("`{pattern}` matches no actuated joint")));
        }
        hits.into_iter().for_each(|d| single[d] = true);
    }
    let single_dof_joints: Vec<usize> = (0..nd).filter(|&d| single[d]).collect();

    // Symmetry. Each pair maps a name it matches to its partner; the reverse direction is the
    // inverse of that map, so `["left_(.*)", "right_$1"]` needs no hand-written reverse regex.
    let pairs = desc
        .symmetry
        .pairs
        .iter()
        .enumerate()
        .map(|(i, [pat, rep])| {
            Ok((
                full_regex(pat, &format!("symmetry.pairs[{i}]"), path)?,
                rep.as_str(),
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    let mirror_names = |kind: &str, names: &[&str]| -> Result<Vec<usize>> {
        let index: std::collections::HashMap<&str, usize> =
            names.iter().enumerate().map(|(i, n)| (*n, i)).collect();
        let mut mirror: Vec<Option<usize>> = vec![None; names.len()];
        for (i, name) in names.iter().enumerate() {
            for (pi, (re, rep)) in pairs.iter().enumerate() {
                if !re.is_match(name) {
                    continue;
                }
                let partner = re.replace(name, *rep).into_owned();
                let f = format!("symmetry.pairs[{pi}]");
                let Some(&p) = index.get(partner.as_str()) else {
                    return Err(err(
                        f,
                        format!("maps {kind} `{name}` to `{partner}`, which does not exist"),
                    ));
                };
                for (a, b) in [(i, p), (p, i)] {
                    match mirror[a] {
                        Some(prev) if prev != b => {
                            return Err(err(
                                f,
                                format!(
                                    "{kind} `{}` would mirror to both `{}` and `{}`",
                                    names[a], names[prev], names[b]
                                ),
                            ));
                        }
                        _ => mirror[a] = Some(b),
                    }
                }
                break;
            }
        }
        Ok(mirror
            .iter()
            .enumerate()
            .map(|(i, m)| m.unwrap_or(i))
            .collect())
    };
    let dof_mirror = mirror_names("joint", &dof_names)?;
    let link_mirror = mirror_names("link", &link_names)?;
    let mut dof_sign = vec![1.0f32; nd];
    for (i, pattern) in desc.symmetry.sign_flip.iter().enumerate() {
        let f = format!("symmetry.sign_flip[{i}]");
        let re = full_regex(pattern, &f, path)?;
        let mut any = false;
        for d in 0..nd {
            if re.is_match(dof_names[d]) {
                dof_sign[d] = -1.0;
                any = true;
            }
        }
        if !any {
            return Err(err(f, format!("`{pattern}` matches no actuated joint")));
        }
    }
    for d in 0..nd {
        if dof_sign[d] != dof_sign[dof_mirror[d]] {
            return Err(err(
                "symmetry.sign_flip".to_string(),
                format!(
                    "`{}` and its mirror `{}` must both flip sign or both not",
                    dof_names[d], dof_names[dof_mirror[d]]
                ),
            ));
        }
    }

    let mapping = resolve_mapping(desc, &link_names, path)?;
    Ok(ResolvedDescription {
        stiffness: gains.iter().map(|g| g.stiffness).collect(),
        damping: gains.iter().map(|g| g.damping).collect(),
        armature: gains.iter().map(|g| g.armature).collect(),
        friction: gains.iter().map(|g| g.friction).collect(),
        effort,
        q0,
        calibration_q,
        default_root_height: desc.default_root_height,
        base_link,
        torso_link,
        feet,
        end_effectors,
        single_dof_joints,
        dof_mirror,
        dof_sign,
        link_mirror,
        mapping,
    })
}

/// Expands the `[[mapping]]` entries by side (see the module doc).
fn resolve_mapping(
    desc: &RobotDescription,
    link_names: &[&str],
    path: &Path,
) -> Result<Vec<MappingPair>> {
    let [left, right] = &desc.symmetry.side_words;
    let mut out: Vec<MappingPair> = Vec::new();
    let mut mapped_by: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
    for (ei, e) in desc.mapping.iter().enumerate() {
        let err = |field: &str, message: String| CoreError::Description {
            path: path.to_path_buf(),
            field: format!("mapping[{ei}].{field}"),
            message,
        };
        if !(e.weight.is_finite() && e.weight >= 0.0) {
            return Err(err(
                "weight",
                format!("{} must be finite and >= 0", e.weight),
            ));
        }
        let hre = full_regex(&e.human, &format!("mapping[{ei}].human"), path)?;
        let rre = full_regex(&e.robot, &format!("mapping[{ei}].robot"), path)?;
        let humans: Vec<&str> = SMPL_H_JOINT_NAMES
            .iter()
            .copied()
            .filter(|h| hre.is_match(h))
            .collect();
        if humans.is_empty() {
            return Err(err(
                "human",
                format!("`{}` matches no SMPL+H joint", e.human),
            ));
        }
        let robots: Vec<usize> = (0..link_names.len())
            .filter(|&l| rre.is_match(link_names[l]))
            .collect();
        if robots.is_empty() {
            return Err(err("robot", format!("`{}` matches no robot link", e.robot)));
        }
        for h in humans {
            let side = if h.starts_with("L_") {
                Some(left.as_str())
            } else if h.starts_with("R_") {
                Some(right.as_str())
            } else {
                None
            };
            let cands: Vec<usize> = robots
                .iter()
                .copied()
                .filter(|&l| side.is_none_or(|w| link_names[l].contains(w)))
                .collect();
            let link = match cands.as_slice() {
                [l] => *l,
                [] => {
                    return Err(err(
                        "robot",
                        format!(
                            "`{}` matches no {} link for human joint `{h}`",
                            e.robot,
                            side.map_or("".to_string(), |w| format!("`{w}` ")),
                        ),
                    ));
                }
                [a, b, ..] => {
                    return Err(err(
                        "robot",
                        format!(
                            "`{}` matches two robot links for human joint `{h}`: `{}` and `{}`",
                            e.robot, link_names[*a], link_names[*b]
                        ),
                    ));
                }
            };
            if let Some(prev) = mapped_by.insert(h, ei) {
                return Err(err(
                    "human",
                    format!("human joint `{h}` is already mapped by mapping[{prev}]"),
                ));
            }
            out.push(MappingPair {
                human: h.to_string(),
                link,
                weight: e.weight,
            });
        }
    }
    Ok(out)
}
