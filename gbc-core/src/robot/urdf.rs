//! URDF -> [`RobotModel`] (parsed by urdf-rs), with mesh paths resolved and errors naming the
//! file and the element.
//!
//! What the loader guarantees on top of urdf-rs (see the invariants of [`RobotModel`]):
//! - a single tree: exactly one root, every other link with exactly one parent joint, no cycles,
//!   no joint naming a missing link, unique link and joint names;
//! - links in depth-first order from the root (children in URDF joint order), joint `j` is the
//!   parent joint of link `j + 1`; `dofs` in URDF file order of the actuated joints;
//! - unit joint axes, limits with `inf` for "none", finite geometry and mass properties;
//! - mesh collisions reduced to convex hulls (or dropped / an error, per [`UrdfOptions`]).
//!
//! Real-world URDFs carry `<material>` elements without a name (Unitree's do); urdf-rs rejects
//! them, and visuals are irrelevant here, so unnamed materials get an empty name before parsing.

use super::mesh::{self, MeshError};
use super::model::*;
use crate::error::{CoreError, Result};
use glam::DVec3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// What to do with a collision mesh that cannot be read or reduced to a hull.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MeshFallback {
    /// Fail with [`CoreError::Mesh`] naming the URDF and the mesh.
    #[default]
    Error,
    /// Drop that collision shape with a warning.
    Skip,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UrdfOptions {
    /// Read mesh collisions into convex hulls. `false` drops every mesh collision without touching
    /// the files (kinematics-only users: retargeting, FK tools); primitives are always kept.
    pub load_meshes: bool,
    pub mesh_fallback: MeshFallback,
}

impl Default for UrdfOptions {
    fn default() -> Self {
        UrdfOptions {
            load_meshes: true,
            mesh_fallback: MeshFallback::Error,
        }
    }
}

impl UrdfOptions {
    /// Kinematics and inertia only: mesh collisions are not read.
    pub fn kinematics_only() -> Self {
        UrdfOptions {
            load_meshes: false,
            ..Default::default()
        }
    }
}

/// Reads a URDF file with the default options (meshes loaded, a bad mesh is an error).
pub fn load_urdf(path: &Path) -> Result<RobotModel> {
    load_urdf_with(path, &UrdfOptions::default())
}

pub fn load_urdf_with(path: &Path, opts: &UrdfOptions) -> Result<RobotModel> {
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::io(path, e))?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    load_urdf_str_with(&text, &dir, path, opts)
}

/// Parses URDF text. `base_dir` is where relative mesh paths (and `package://` searches) start;
/// `source` is the name used in messages and stored as [`RobotModel::source`].
pub fn load_urdf_str(text: &str, base_dir: &Path, source: &Path) -> Result<RobotModel> {
    load_urdf_str_with(text, base_dir, source, &UrdfOptions::default())
}

pub fn load_urdf_str_with(
    text: &str,
    base_dir: &Path,
    source: &Path,
    opts: &UrdfOptions,
) -> Result<RobotModel> {
    let err = |element: String, message: String| CoreError::Urdf {
        path: source.to_path_buf(),
        element,
        message,
    };
    let urdf = parse(text).map_err(|(e, m)| err(e, m))?;
    let base_dir = std::fs::canonicalize(base_dir).unwrap_or_else(|_| base_dir.to_path_buf());
    Builder {
        source,
        base_dir: &base_dir,
        opts,
        mesh_cache: HashMap::new(),
    }
    .build(&urdf)
}

// ---------------------------------------------------------------------------------------------
// XML -> urdf_rs::Robot

/// Parses the XML ourselves first so that syntax errors and truncation name the open elements,
/// tolerates unnamed materials, then lets urdf-rs deserialize; a deserialization error is
/// pinned to the top-level `<link>` / `<joint>` that causes it.
fn parse(text: &str) -> std::result::Result<urdf_rs::Robot, (String, String)> {
    let mut root = parse_xml(text)?;
    if root.name != "robot" {
        return Err((
            format!("<{}>", root.name),
            "the root element must be <robot>".to_string(),
        ));
    }
    name_unnamed_materials(&mut root);
    let fixed = root.to_string();
    match urdf_rs::read_from_string(&fixed) {
        Ok(r) => Ok(r),
        Err(whole) => {
            // Find the first top-level element that fails on its own.
            for child in root.children.iter() {
                let xml::Xml::ElementNode(el) = child else {
                    continue;
                };
                let probe = format!("<robot name=\"probe\">{el}</robot>");
                if let Err(e) = urdf_rs::read_from_string(&probe) {
                    let m = e.to_string();
                    let m = m.strip_prefix("custom: ").unwrap_or(&m).to_string();
                    return Err((describe(&el.name, el.get_attribute("name", None)), m));
                }
            }
            Err(("<robot>".to_string(), whole.to_string()))
        }
    }
}

fn describe(tag: &str, name: Option<&str>) -> String {
    match name {
        Some(n) => format!("<{tag} name=\"{n}\">"),
        None => format!("<{tag}>"),
    }
}

fn parse_xml(text: &str) -> std::result::Result<xml::Element, (String, String)> {
    let mut parser = xml::Parser::new();
    let mut builder = xml::ElementBuilder::new();
    parser.feed_str(text);
    // Open elements, for messages about truncated files and syntax errors.
    let mut open: Vec<String> = Vec::new();
    let path = |open: &[String]| {
        if open.is_empty() {
            "(document)".to_string()
        } else {
            open.join(" > ")
        }
    };
    for event in parser {
        // An end tag is checked against the element it closes, so name that one on error.
        let mut closing = false;
        match &event {
            Ok(xml::Event::ElementStart(tag)) => open.push(describe(
                &tag.name,
                tag.attributes
                    .get(&("name".to_string(), None))
                    .map(|s| s.as_str()),
            )),
            Ok(xml::Event::ElementEnd(_)) => closing = true,
            Err(e) => return Err((path(&open), format!("malformed XML: {e}"))),
            _ => {}
        }
        if let Some(done) = builder.handle_event(event) {
            return done.map_err(|e| (path(&open), format!("malformed XML: {e}")));
        }
        if closing {
            open.pop();
        }
    }
    if open.is_empty() {
        Err(("(document)".to_string(), "no XML element found".to_string()))
    } else {
        Err((
            path(&open),
            "file ends inside this element (truncated?)".to_string(),
        ))
    }
}

fn name_unnamed_materials(el: &mut xml::Element) {
    for child in el.children.iter_mut() {
        if let xml::Xml::ElementNode(c) = child {
            if c.name == "material" && c.get_attribute("name", None).is_none() {
                c.set_attribute("name".to_string(), None, String::new());
            }
            name_unnamed_materials(c);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// urdf_rs::Robot -> RobotModel

struct Builder<'a> {
    source: &'a Path,
    base_dir: &'a Path,
    opts: &'a UrdfOptions,
    /// Hull per (mesh file, scale bits): URDFs reuse a mesh for several links.
    mesh_cache: HashMap<(PathBuf, [u64; 3]), std::result::Result<Vec<DVec3>, String>>,
}

fn pose(p: &urdf_rs::Pose) -> Option<Pose> {
    let (xyz, rpy) = (*p.xyz, *p.rpy);
    if xyz.iter().chain(rpy.iter()).all(|v| v.is_finite()) {
        Some(Pose::from_xyz_rpy(xyz, rpy))
    } else {
        None
    }
}

impl Builder<'_> {
    fn err(&self, element: impl Into<String>, message: impl Into<String>) -> CoreError {
        CoreError::Urdf {
            path: self.source.to_path_buf(),
            element: element.into(),
            message: message.into(),
        }
    }

    fn build(mut self, urdf: &urdf_rs::Robot) -> Result<RobotModel> {
        let n = urdf.links.len();
        if n == 0 {
            return Err(self.err("<robot>", "no <link> elements"));
        }
        let mut link_of: HashMap<&str, usize> = HashMap::with_capacity(n);
        for (i, l) in urdf.links.iter().enumerate() {
            if link_of.insert(l.name.as_str(), i).is_some() {
                return Err(self.err(describe("link", Some(&l.name)), "duplicate link name"));
            }
        }
        let mut joint_names: HashMap<&str, usize> = HashMap::new();
        // parent_of[child link] = urdf joint index
        let mut parent_of: Vec<Option<usize>> = vec![None; n];
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (ji, j) in urdf.joints.iter().enumerate() {
            let el = describe("joint", Some(&j.name));
            if joint_names.insert(j.name.as_str(), ji).is_some() {
                return Err(self.err(el, "duplicate joint name"));
            }
            let p = *link_of.get(j.parent.link.as_str()).ok_or_else(|| {
                self.err(
                    &el,
                    format!("parent link \"{}\" does not exist", j.parent.link),
                )
            })?;
            let c = *link_of.get(j.child.link.as_str()).ok_or_else(|| {
                self.err(
                    &el,
                    format!("child link \"{}\" does not exist", j.child.link),
                )
            })?;
            if p == c {
                return Err(self.err(el, format!("link \"{}\" is its own parent", j.parent.link)));
            }
            if let Some(other) = parent_of[c] {
                return Err(self.err(
                    el,
                    format!(
                        "link \"{}\" already has parent joint \"{}\" (a link has one parent)",
                        j.child.link, urdf.joints[other].name
                    ),
                ));
            }
            parent_of[c] = Some(ji);
            children[p].push(ji);
        }
        let roots: Vec<usize> = (0..n).filter(|&i| parent_of[i].is_none()).collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => {
                return Err(self.err("<robot>", "no root link: every link is a child (cycle)"));
            }
            many => {
                let names: Vec<String> = many
                    .iter()
                    .take(5)
                    .map(|&i| format!("\"{}\"", urdf.links[i].name))
                    .collect();
                return Err(self.err(
                    "<robot>",
                    format!(
                        "{} root links (links that are no joint's child): {}; a URDF must be one tree",
                        many.len(),
                        names.join(", ")
                    ),
                ));
            }
        };

        // Depth-first pre-order from the root, children in URDF joint order.
        let mut order: Vec<usize> = Vec::with_capacity(n);
        let mut new_index = vec![usize::MAX; n];
        let mut stack = vec![root];
        while let Some(l) = stack.pop() {
            new_index[l] = order.len();
            order.push(l);
            for &ji in children[l].iter().rev() {
                let c = link_of[urdf.joints[ji].child.link.as_str()];
                stack.push(c);
            }
        }
        if order.len() != n {
            let stray = (0..n).find(|&i| new_index[i] == usize::MAX).unwrap_or(0);
            return Err(self.err(
                describe("link", Some(&urdf.links[stray].name)),
                "not reachable from the root link: the joints form a cycle",
            ));
        }

        // Actuated joints in URDF file order.
        let mut dof_of_urdf_joint: Vec<Option<usize>> = vec![None; urdf.joints.len()];
        let mut ndof = 0;
        for (ji, j) in urdf.joints.iter().enumerate() {
            if self.kind(j)?.is_actuated() {
                dof_of_urdf_joint[ji] = Some(ndof);
                ndof += 1;
            }
        }

        let mut links = Vec::with_capacity(n);
        let mut joints = Vec::with_capacity(n - 1);
        let mut dofs = vec![0usize; ndof];
        for (k, &l) in order.iter().enumerate() {
            let ul = &urdf.links[l];
            let parent_joint = if k == 0 { None } else { Some(k - 1) };
            if let Some(ji) = parent_of[l] {
                let joint = self.joint(
                    &urdf.joints[ji],
                    &link_of,
                    &new_index,
                    dof_of_urdf_joint[ji],
                )?;
                debug_assert_eq!(joint.child, k);
                if let Some(d) = joint.dof {
                    dofs[d] = joints.len();
                }
                joints.push(joint);
            }
            links.push(Link {
                name: ul.name.clone(),
                parent_joint,
                inertial: self.inertial(ul)?,
                collisions: self.collisions(ul)?,
            });
        }
        Ok(RobotModel {
            name: urdf.name.clone(),
            source: self.source.to_path_buf(),
            links,
            joints,
            dofs,
        })
    }

    fn kind(&self, j: &urdf_rs::Joint) -> Result<JointKind> {
        use urdf_rs::JointType as T;
        Ok(match j.joint_type {
            T::Revolute => JointKind::Revolute,
            T::Continuous => JointKind::Continuous,
            T::Prismatic => JointKind::Prismatic,
            T::Fixed => JointKind::Fixed,
            ref other => {
                return Err(self.err(
                    describe("joint", Some(&j.name)),
                    format!(
                        "joint type {other:?} is not supported (revolute, continuous, prismatic, fixed); \
                         a floating base is added by the simulator, not the URDF"
                    ),
                ));
            }
        })
    }

    fn joint(
        &self,
        j: &urdf_rs::Joint,
        link_of: &HashMap<&str, usize>,
        new_index: &[usize],
        dof: Option<usize>,
    ) -> Result<Joint> {
        let el = describe("joint", Some(&j.name));
        let kind = self.kind(j)?;
        let origin = pose(&j.origin)
            .ok_or_else(|| self.err(format!("{el} <origin>"), "non-finite xyz or rpy"))?;
        let raw = DVec3::from_array(*j.axis.xyz);
        let len = raw.length();
        let axis = if len.is_finite() && len > 1e-12 {
            raw / len
        } else if kind.is_actuated() {
            return Err(self.err(
                format!("{el} <axis>"),
                format!(
                    "axis xyz=\"{} {} {}\" has zero length or is not finite",
                    raw.x, raw.y, raw.z
                ),
            ));
        } else {
            DVec3::X
        };
        let lim = &j.limit;
        let check = |name: &str, v: f64| -> Result<()> {
            if v.is_nan() {
                Err(self.err(format!("{el} <limit>"), format!("{name} is NaN")))
            } else {
                Ok(())
            }
        };
        for (name, v) in [
            ("lower", lim.lower),
            ("upper", lim.upper),
            ("velocity", lim.velocity),
            ("effort", lim.effort),
        ] {
            check(name, v)?;
        }
        // 0 or absent means "no limit" for velocity / effort (URDF 1.0 writes 0 for absent).
        let unlimited = |v: f64| if v == 0.0 { f64::INFINITY } else { v.abs() };
        let (lower, upper) = match kind {
            JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
            JointKind::Fixed => (0.0, 0.0),
            _ => (lim.lower, lim.upper),
        };
        if lower > upper {
            return Err(self.err(
                format!("{el} <limit>"),
                format!("lower ({lower}) is greater than upper ({upper})"),
            ));
        }
        let limits = JointLimits {
            lower,
            upper,
            velocity: unlimited(lim.velocity),
            effort: unlimited(lim.effort),
        };
        let (damping, friction) = j
            .dynamics
            .as_ref()
            .map_or((0.0, 0.0), |d| (d.damping, d.friction));
        if !damping.is_finite() || !friction.is_finite() {
            return Err(self.err(format!("{el} <dynamics>"), "damping / friction not finite"));
        }
        if j.mimic.is_some() {
            tracing::warn!(
                urdf = %self.source.display(),
                joint = %j.name,
                "<mimic> is ignored: the joint is an independent DoF"
            );
        }
        Ok(Joint {
            name: j.name.clone(),
            kind,
            parent: new_index[link_of[j.parent.link.as_str()]],
            child: new_index[link_of[j.child.link.as_str()]],
            origin,
            axis,
            limits,
            damping,
            friction,
            dof,
        })
    }

    fn inertial(&self, l: &urdf_rs::Link) -> Result<Inertial> {
        let el = format!("{} <inertial>", describe("link", Some(&l.name)));
        let i = &l.inertial;
        let origin = pose(&i.origin).ok_or_else(|| self.err(&el, "non-finite origin"))?;
        let m = i.mass.value;
        if !(m.is_finite() && m >= 0.0) {
            return Err(self.err(&el, format!("mass {m} must be finite and >= 0")));
        }
        let t = &i.inertia;
        let inertia = [t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz];
        if inertia.iter().any(|v| !v.is_finite()) {
            return Err(self.err(&el, "non-finite inertia"));
        }
        Ok(Inertial {
            mass: m,
            origin,
            inertia,
        })
    }

    fn collisions(&mut self, l: &urdf_rs::Link) -> Result<Vec<Collision>> {
        let mut out = Vec::with_capacity(l.collision.len());
        for (ci, c) in l.collision.iter().enumerate() {
            let el = format!("{} <collision> #{ci}", describe("link", Some(&l.name)));
            let origin = pose(&c.origin).ok_or_else(|| self.err(&el, "non-finite origin"))?;
            let name = c.name.clone();
            let positive = |what: &str, v: f64| -> Result<f64> {
                if v.is_finite() && v > 0.0 {
                    Ok(v)
                } else {
                    Err(self.err(&el, format!("{what} = {v} must be positive and finite")))
                }
            };
            let (shape, src) = match &c.geometry {
                urdf_rs::Geometry::Box { size } => {
                    let s = DVec3::new(
                        positive("box size x", size[0])?,
                        positive("box size y", size[1])?,
                        positive("box size z", size[2])?,
                    );
                    (
                        Shape::Box {
                            half_extents: 0.5 * s,
                        },
                        "box",
                    )
                }
                urdf_rs::Geometry::Sphere { radius } => (
                    Shape::Sphere {
                        radius: positive("sphere radius", *radius)?,
                    },
                    "sphere",
                ),
                urdf_rs::Geometry::Cylinder { radius, length } => (
                    Shape::Cylinder {
                        radius: positive("cylinder radius", *radius)?,
                        length: positive("cylinder length", *length)?,
                    },
                    "cylinder",
                ),
                urdf_rs::Geometry::Capsule { radius, length } => (
                    Shape::Capsule {
                        radius: positive("capsule radius", *radius)?,
                        // A sphere-like capsule (length 0) is legal.
                        length: if *length == 0.0 {
                            0.0
                        } else {
                            positive("capsule length", *length)?
                        },
                    },
                    "capsule",
                ),
                urdf_rs::Geometry::Mesh { filename, scale } => {
                    if !self.opts.load_meshes {
                        continue;
                    }
                    let scale = scale.map_or(DVec3::ONE, |s| DVec3::from_array(*s));
                    match self.mesh_hull(filename, scale) {
                        Ok((points, resolved)) => {
                            out.push(Collision {
                                origin,
                                shape: Shape::ConvexHull { points },
                                source: format!("mesh:{}", resolved.display()),
                            });
                        }
                        Err(e) => match self.opts.mesh_fallback {
                            MeshFallback::Error => return Err(e),
                            MeshFallback::Skip => {
                                tracing::warn!("{e}; collision dropped ({el})");
                            }
                        },
                    }
                    continue;
                }
            };
            out.push(Collision {
                origin,
                shape,
                source: name.unwrap_or_else(|| src.to_string()),
            });
        }
        Ok(out)
    }

    fn mesh_hull(&mut self, filename: &str, scale: DVec3) -> Result<(Vec<DVec3>, PathBuf)> {
        let source: &Path = self.source;
        let mesh_err = |mesh: PathBuf, message: String| CoreError::Mesh {
            path: source.to_path_buf(),
            mesh,
            message,
        };
        let resolved = resolve_mesh_path(filename, self.base_dir).map_err(|tried| {
            let tried: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
            mesh_err(
                PathBuf::from(filename),
                format!("file not found (looked at: {})", tried.join(", ")),
            )
        })?;
        let key = (resolved.clone(), scale.to_array().map(f64::to_bits));
        let hull = self
            .mesh_cache
            .entry(key)
            .or_insert_with(|| {
                mesh::read_mesh_vertices(&resolved)
                    .and_then(|v| {
                        if v.is_empty() {
                            Err(MeshError::Read("no vertices".to_string()))
                        } else {
                            mesh::convex_hull_points(&v, scale)
                        }
                    })
                    .map_err(|e| e.to_string())
            })
            .clone();
        hull.map(|h| (h, resolved.clone()))
            .map_err(|m| mesh_err(resolved, m))
    }
}

/// Finds the file a URDF `<mesh filename>` refers to. `package://PKG/REST` is looked up as a
/// folder named `PKG` at or above `urdf_dir` (ROS workspaces), then as `REST` relative to
/// `urdf_dir` and its parent (URDFs copied out of their package). `file://` and plain paths are
/// relative to `urdf_dir` unless absolute. On failure returns the candidates tried.
pub fn resolve_mesh_path(
    filename: &str,
    urdf_dir: &Path,
) -> std::result::Result<PathBuf, Vec<PathBuf>> {
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(rest) = filename.strip_prefix("package://") {
        let (pkg, rel) = rest.split_once('/').unwrap_or((rest, ""));
        for dir in urdf_dir.ancestors() {
            if dir.file_name().is_some_and(|f| f == pkg) {
                candidates.push(dir.join(rel));
            }
            let sub = dir.join(pkg);
            if sub.is_dir() {
                candidates.push(sub.join(rel));
            }
        }
        candidates.push(urdf_dir.join(rel));
        if let Some(parent) = urdf_dir.parent() {
            candidates.push(parent.join(rel));
        }
    } else {
        let plain = filename.strip_prefix("file://").unwrap_or(filename);
        let p = Path::new(plain);
        candidates.push(if p.is_absolute() {
            p.to_path_buf()
        } else {
            urdf_dir.join(p)
        });
    }
    let mut seen = std::collections::HashSet::new();
    candidates.retain(|c| seen.insert(c.clone()));
    match candidates.iter().find(|c| c.is_file()) {
        Some(found) => Ok(found.clone()),
        None => Err(candidates),
    }
}
