//! [`RobotModel`] -> MJCF (MuJoCo XML) text, for the MuJoCo physics backend and for users who
//! want to inspect the exact model the simulator sees.
//!
//! Conventions of the exported model:
//! - every URDF link is a `<body>` of the same name (links on fixed joints too, so that link
//!   names and frames survive: MuJoCo's `xpos`/`xquat` of a body is the URDF link frame);
//!   a body's `pos`/`quat` is its parent joint's `<origin>`; the joint sits at the body origin;
//! - inertias are written explicitly (`<inertial fullinertia>`, `inertiafromgeom="false"`), so
//!   geoms carry no mass;
//! - geoms use MuJoCo's half sizes: box `size` = half extents, cylinder and capsule
//!   `size = "radius half_length"` along the local z axis (the URDF axis); convex hulls become
//!   `<mesh vertex>` assets (MuJoCo takes the hull of the points itself);
//! - with drives, each DoF gets a `<general>` actuator implementing
//!   `tau = clip(kp (u - q) ... )`, precisely `tau = clip(g u - kp q - kd qdot, +-effort)` with
//!   `g = kp` (or 1 where kp = 0): with `implicitfast` the `kd` term then enters the implicit
//!   velocity update instead of being an explicit, stiff force. [`actuator_ctrl`] turns a PD
//!   target into `u`.

use super::model::{JointKind, Pose, RobotModel, Shape};
use crate::error::{CoreError, Result};
use crate::physics::DofDrive;
use std::fmt::Write as _;

/// MuJoCo integrators the exporter can select.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MjcfIntegrator {
    Euler,
    Rk4,
    Implicit,
    ImplicitFast,
}

impl MjcfIntegrator {
    fn name(self) -> &'static str {
        match self {
            MjcfIntegrator::Euler => "Euler",
            MjcfIntegrator::Rk4 => "RK4",
            MjcfIntegrator::Implicit => "implicit",
            MjcfIntegrator::ImplicitFast => "implicitfast",
        }
    }
}

/// How the root body is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MjcfBase {
    /// A `<freejoint>` named [`MjcfOptions::free_joint_name`], initial pose as given.
    Floating { pos: [f64; 3], quat: [f64; 4] },
    /// Root body welded to the world at this pose (`[w, x, y, z]`).
    Fixed { pos: [f64; 3], quat: [f64; 4] },
}

/// Which pairs of geoms may collide (MuJoCo `contype`/`conaffinity` bits).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MjcfCollisions {
    /// No contacts at all (robot geoms get `contype = conaffinity = 0`).
    None,
    /// Robot against the ground only.
    GroundOnly,
    /// Robot against the ground and against itself (MuJoCo skips parent-child pairs).
    All,
}

#[derive(Clone, Debug, PartialEq)]
pub struct MjcfOptions {
    pub timestep: f64,
    pub integrator: MjcfIntegrator,
    pub gravity: [f64; 3],
    pub base: MjcfBase,
    pub free_joint_name: String,
    /// Ground plane at z = 0 with this friction coefficient; `None` for no ground.
    pub ground_friction: Option<f64>,
    /// Sliding friction of the robot's geoms.
    pub robot_friction: f64,
    pub collisions: MjcfCollisions,
    /// Write the URDF position limits (`limited="true" range`).
    pub joint_limits: bool,
    /// Per-DoF drives (in `q` order): actuators, armature and friction loss. `None`: no actuators.
    pub drives: Option<Vec<DofDrive>>,
    /// Write the URDF `<dynamics damping friction>` as joint damping / friction loss (added to
    /// the drive's friction).
    pub urdf_joint_dynamics: bool,
}

impl Default for MjcfOptions {
    fn default() -> Self {
        MjcfOptions {
            timestep: 0.005,
            integrator: MjcfIntegrator::ImplicitFast,
            gravity: [0.0, 0.0, -9.81],
            base: MjcfBase::Floating {
                pos: [0.0; 3],
                quat: [1.0, 0.0, 0.0, 0.0],
            },
            free_joint_name: "floating_base".into(),
            ground_friction: Some(1.0),
            robot_friction: 1.0,
            collisions: MjcfCollisions::GroundOnly,
            joint_limits: true,
            drives: None,
            urdf_joint_dynamics: false,
        }
    }
}

/// Control value `u` of the exported `<general>` actuator for a PD target:
/// `g u = kp q* + kd qd* + tau_ff` with `g = kp` (1 where `kp = 0`).
pub fn actuator_ctrl(drive: &DofDrive, q_target: f64, qd_target: f64, tau_ff: f64) -> f64 {
    let g = actuator_gain(drive.stiffness);
    (drive.stiffness * q_target + drive.damping * qd_target + tau_ff) / g
}

/// The actuator gain `g` used by the exporter for a stiffness `kp`.
pub fn actuator_gain(kp: f64) -> f64 {
    if kp > 0.0 { kp } else { 1.0 }
}

/// Name of the mesh asset of collision `k` of a link (unique: link names are unique).
pub fn hull_mesh_name(link: &str, k: usize) -> String {
    format!("{link}__hull{k}")
}

/// Writes `model` as an MJCF document.
pub fn to_mjcf(model: &RobotModel, opts: &MjcfOptions) -> Result<String> {
    let ctx = |what: &str| format!("MJCF export of {}: {what}", model.source.display());
    let bad = |what: &str, message: String| CoreError::Invalid {
        context: ctx(what),
        message,
    };
    if !(opts.timestep.is_finite() && opts.timestep > 0.0) {
        return Err(bad(
            "timestep",
            format!("must be > 0, got {}", opts.timestep),
        ));
    }
    if let Some(d) = &opts.drives
        && d.len() != model.num_dofs()
    {
        return Err(bad(
            "drives",
            format!("{} drives for {} DoFs", d.len(), model.num_dofs()),
        ));
    }
    if model.links.is_empty() {
        return Err(bad("links", "the model has no links".into()));
    }
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); model.links.len()];
    for (j, joint) in model.joints.iter().enumerate() {
        children[joint.parent].push(j);
    }
    let (robot_contype, robot_conaff, ground_contype, ground_conaff) = match opts.collisions {
        MjcfCollisions::None => (0, 0, 1, 1),
        MjcfCollisions::GroundOnly => (2, 1, 1, 2),
        MjcfCollisions::All => (3, 3, 1, 1),
    };
    let mut w = Writer::new(ctx(""));
    w.line(&format!("<mujoco model=\"{}\">", esc(&model.name)));
    w.line(
        "  <compiler angle=\"radian\" inertiafromgeom=\"false\" autolimits=\"false\" boundmass=\"0\" boundinertia=\"0\"/>",
    );
    let g = w.vec(&opts.gravity)?;
    let dt = w.num(opts.timestep)?;
    w.line(&format!(
        "  <option timestep=\"{dt}\" integrator=\"{}\" gravity=\"{g}\"/>",
        opts.integrator.name()
    ));
    // Assets: one mesh per convex hull.
    let mut assets = String::new();
    for link in &model.links {
        for (k, c) in link.collisions.iter().enumerate() {
            if let Shape::ConvexHull { points } = &c.shape {
                if points.len() < 4 {
                    return Err(bad(
                        &format!("link {} collision {}", link.name, c.source),
                        format!("a hull needs at least 4 points, got {}", points.len()),
                    ));
                }
                let mut v = String::new();
                for p in points {
                    if !v.is_empty() {
                        v.push(' ');
                    }
                    v.push_str(&w.vec(&p.to_array())?);
                }
                let _ = writeln!(
                    assets,
                    "    <mesh name=\"{}\" vertex=\"{v}\"/>",
                    esc(&hull_mesh_name(&link.name, k))
                );
            }
        }
    }
    if !assets.is_empty() {
        w.line("  <asset>");
        w.out.push_str(&assets);
        w.line("  </asset>");
    }
    w.line("  <worldbody>");
    if let Some(mu) = opts.ground_friction {
        let mu = w.num(mu)?;
        w.line(&format!(
            "    <geom name=\"ground\" type=\"plane\" size=\"0 0 1\" friction=\"{mu} 0.005 0.0001\" contype=\"{ground_contype}\" conaffinity=\"{ground_conaff}\"/>"
        ));
    }
    // Depth-first over the tree, without recursion (robots can be deep).
    enum Item {
        Open(usize),
        Close,
    }
    let mut stack = vec![Item::Open(0)];
    let mut depth = 2usize;
    while let Some(item) = stack.pop() {
        let link_idx = match item {
            Item::Close => {
                depth -= 1;
                w.line(&format!("{}</body>", "  ".repeat(depth)));
                continue;
            }
            Item::Open(l) => l,
        };
        let link = &model.links[link_idx];
        let ind = "  ".repeat(depth);
        let pose = match (link.parent_joint, opts.base) {
            (Some(j), _) => model.joints[j].origin,
            (None, MjcfBase::Floating { pos, quat } | MjcfBase::Fixed { pos, quat }) => Pose {
                translation: glam::DVec3::from_array(pos),
                rotation: glam::DQuat::from_xyzw(quat[1], quat[2], quat[3], quat[0]),
            },
        };
        w.line(&format!(
            "{ind}<body name=\"{}\" {}>",
            esc(&link.name),
            w.pose(&pose)?
        ));
        let ind2 = format!("{ind}  ");
        match link.parent_joint {
            None => {
                if matches!(opts.base, MjcfBase::Floating { .. }) {
                    w.line(&format!(
                        "{ind2}<freejoint name=\"{}\"/>",
                        esc(&opts.free_joint_name)
                    ));
                }
            }
            Some(j) => {
                let joint = &model.joints[j];
                let kind = match joint.kind {
                    JointKind::Revolute | JointKind::Continuous => Some("hinge"),
                    JointKind::Prismatic => Some("slide"),
                    JointKind::Fixed => None,
                };
                if let Some(kind) = kind {
                    let lim = &joint.limits;
                    let limited = opts.joint_limits
                        && joint.kind != JointKind::Continuous
                        && lim.lower.is_finite()
                        && lim.upper.is_finite();
                    let mut attrs = format!(
                        "name=\"{}\" type=\"{kind}\" axis=\"{}\"",
                        esc(&joint.name),
                        w.vec(&joint.axis.to_array())?
                    );
                    if limited {
                        let _ = write!(
                            attrs,
                            " limited=\"true\" range=\"{} {}\"",
                            w.num(lim.lower)?,
                            w.num(lim.upper)?
                        );
                    } else {
                        attrs.push_str(" limited=\"false\"");
                    }
                    let drive = joint.dof.and_then(|d| opts.drives.as_ref().map(|v| v[d]));
                    let (mut damping, mut friction, mut armature) = (0.0, 0.0, 0.0);
                    if let Some(d) = drive {
                        armature = d.armature;
                        friction = d.friction;
                    }
                    if opts.urdf_joint_dynamics {
                        damping += joint.damping;
                        friction += joint.friction;
                    }
                    let _ = write!(
                        attrs,
                        " damping=\"{}\" frictionloss=\"{}\" armature=\"{}\" stiffness=\"0\"",
                        w.num(damping)?,
                        w.num(friction)?,
                        w.num(armature)?
                    );
                    w.line(&format!("{ind2}<joint {attrs}/>"));
                }
            }
        }
        let inertial = &link.inertial;
        if !(inertial.mass >= 0.0 && inertial.mass.is_finite()) {
            return Err(bad(
                &format!("link {} inertial", link.name),
                format!("mass must be finite and >= 0, got {}", inertial.mass),
            ));
        }
        if inertial.mass > 0.0 {
            // MuJoCo takes `fullinertia` in the body frame (no `quat` beside it): rotate the
            // tensor from the inertial frame, I_link = R I R^T.
            let i = inertial.inertia;
            let t = glam::DMat3::from_cols_array(&[
                i[0], i[1], i[2], i[1], i[3], i[4], i[2], i[4], i[5],
            ]);
            let r = glam::DMat3::from_quat(inertial.origin.rotation.normalize());
            let il = r * t * r.transpose();
            // MuJoCo's order: ixx iyy izz ixy ixz iyz.
            let full = w.vec(&[
                il.x_axis.x,
                il.y_axis.y,
                il.z_axis.z,
                il.y_axis.x,
                il.z_axis.x,
                il.z_axis.y,
            ])?;
            w.line(&format!(
                "{ind2}<inertial pos=\"{}\" mass=\"{}\" fullinertia=\"{full}\"/>",
                w.vec(&inertial.origin.translation.to_array())?,
                w.num(inertial.mass)?
            ));
        }
        let mu = w.num(opts.robot_friction)?;
        for (k, c) in link.collisions.iter().enumerate() {
            let shape = match &c.shape {
                Shape::Box { half_extents } => {
                    format!("type=\"box\" size=\"{}\"", w.vec(&half_extents.to_array())?)
                }
                Shape::Sphere { radius } => format!("type=\"sphere\" size=\"{}\"", w.num(*radius)?),
                Shape::Cylinder { radius, length } => format!(
                    "type=\"cylinder\" size=\"{} {}\"",
                    w.num(*radius)?,
                    w.num(0.5 * length)?
                ),
                Shape::Capsule { radius, length } => format!(
                    "type=\"capsule\" size=\"{} {}\"",
                    w.num(*radius)?,
                    w.num(0.5 * length)?
                ),
                Shape::ConvexHull { .. } => format!(
                    "type=\"mesh\" mesh=\"{}\"",
                    esc(&hull_mesh_name(&link.name, k))
                ),
            };
            w.line(&format!(
                "{ind2}<geom {shape} {} friction=\"{mu} 0.005 0.0001\" contype=\"{robot_contype}\" conaffinity=\"{robot_conaff}\" group=\"3\"/>",
                w.pose(&c.origin)?
            ));
        }
        stack.push(Item::Close);
        for &j in children[link_idx].iter().rev() {
            stack.push(Item::Open(model.joints[j].child));
        }
        depth += 1;
    }
    w.line("  </worldbody>");
    if let Some(drives) = &opts.drives {
        w.line("  <actuator>");
        for (d, &j) in model.dofs.iter().enumerate() {
            let joint = &model.joints[j];
            let dr = &drives[d];
            let (kp, kd) = (dr.stiffness, dr.damping);
            if !(kp >= 0.0 && kd >= 0.0) {
                return Err(bad(
                    &format!("drive of joint {}", joint.name),
                    format!("stiffness and damping must be >= 0, got {kp}, {kd}"),
                ));
            }
            let force = if dr.effort_limit.is_finite() {
                format!(
                    " forcelimited=\"true\" forcerange=\"{} {}\"",
                    w.num(-dr.effort_limit)?,
                    w.num(dr.effort_limit)?
                )
            } else {
                " forcelimited=\"false\"".into()
            };
            w.line(&format!(
                "    <general name=\"{}\" joint=\"{}\" gaintype=\"fixed\" biastype=\"affine\" gainprm=\"{}\" biasprm=\"0 {} {}\" ctrllimited=\"false\"{force}/>",
                esc(&joint.name),
                esc(&joint.name),
                w.num(actuator_gain(kp))?,
                w.num(-kp)?,
                w.num(-kd)?
            ));
        }
        w.line("  </actuator>");
    }
    w.line("</mujoco>");
    Ok(w.out)
}

struct Writer {
    out: String,
    context: String,
}

impl Writer {
    fn new(context: String) -> Self {
        Writer {
            out: String::new(),
            context,
        }
    }

    fn line(&mut self, s: &str) {
        self.out.push_str(s);
        self.out.push('\n');
    }

    /// Shortest round-trip decimal of a finite number; NaN and inf are errors.
    fn num(&self, x: f64) -> Result<String> {
        if !x.is_finite() {
            return Err(CoreError::Invalid {
                context: self.context.clone(),
                message: format!("non-finite number {x} in the model"),
            });
        }
        // `{:e}` keeps tiny inertias short (Display would write every leading zero).
        let s = if x != 0.0 && (x.abs() < 1e-4 || x.abs() >= 1e15) {
            format!("{x:e}")
        } else {
            format!("{x}")
        };
        Ok(s)
    }

    fn vec(&self, v: &[f64]) -> Result<String> {
        let parts: Result<Vec<String>> = v.iter().map(|&x| self.num(x)).collect();
        Ok(parts?.join(" "))
    }

    fn pose(&self, p: &Pose) -> Result<String> {
        let q = p.rotation.normalize();
        Ok(format!(
            "pos=\"{}\" quat=\"{}\"",
            self.vec(&p.translation.to_array())?,
            self.vec(&[q.w, q.x, q.y, q.z])?
        ))
    }
}

/// XML attribute escaping.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            _ => o.push(c),
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::load_urdf_str;
    use std::path::Path;

    const URDF: &str = r#"<robot name="two&amp;link">
      <link name="base"><inertial><origin xyz="0 0 0.1"/><mass value="2"/>
        <inertia ixx="0.1" ixy="0.01" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>
        <collision><geometry><box size="0.2 0.4 0.6"/></geometry></collision></link>
      <link name="arm"><inertial><mass value="1"/>
        <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
        <collision><origin xyz="0 0 0.25"/><geometry><cylinder radius="0.05" length="0.5"/></geometry></collision></link>
      <link name="tip"/>
      <joint name="shoulder" type="revolute"><parent link="base"/><child link="arm"/>
        <origin xyz="0 0 0.3" rpy="0 0 1.5707963267948966"/><axis xyz="0 1 0"/>
        <limit lower="-1" upper="2" effort="30" velocity="5"/></joint>
      <joint name="tip_fixed" type="fixed"><parent link="arm"/><child link="tip"/>
        <origin xyz="0 0 0.5"/></joint>
    </robot>"#;

    fn model() -> RobotModel {
        load_urdf_str(URDF, Path::new("."), Path::new("two.urdf")).unwrap()
    }

    /// Collects (element name, attributes) of every start tag of a well-formed document.
    fn parse(text: &str) -> Vec<(String, std::collections::HashMap<String, String>)> {
        let mut p = xml::Parser::new();
        p.feed_str(text);
        let mut out = Vec::new();
        let mut depth = 0i32;
        for ev in p {
            match ev.expect("well-formed XML") {
                xml::Event::ElementStart(t) => {
                    depth += 1;
                    let attrs = t
                        .attributes
                        .iter()
                        .map(|((k, _), v)| (k.clone(), v.clone()))
                        .collect();
                    out.push((t.name.clone(), attrs));
                }
                xml::Event::ElementEnd(_) => depth -= 1,
                _ => {}
            }
        }
        assert_eq!(depth, 0, "unbalanced tags");
        out
    }

    #[test]
    fn exports_bodies_joints_geoms_and_actuators() {
        let m = model();
        let opts = MjcfOptions {
            drives: Some(vec![DofDrive {
                stiffness: 100.0,
                damping: 5.0,
                effort_limit: 30.0,
                armature: 0.01,
                friction: 0.0,
            }]),
            ..Default::default()
        };
        let text = to_mjcf(&m, &opts).unwrap();
        let tags = parse(&text);
        let bodies: Vec<&str> = tags
            .iter()
            .filter(|(n, _)| n == "body")
            .map(|(_, a)| a["name"].as_str())
            .collect();
        assert_eq!(bodies, ["base", "arm", "tip"]);
        let mujoco = tags.iter().find(|(n, _)| n == "mujoco").unwrap();
        assert_eq!(mujoco.1["model"], "two&link");
        let arm = tags
            .iter()
            .find(|(n, a)| n == "body" && a["name"] == "arm")
            .unwrap();
        assert_eq!(arm.1["pos"], "0 0 0.3");
        // Rz(pi/2): w = z = sqrt(1/2).
        let q: Vec<f64> = arm.1["quat"]
            .split(' ')
            .map(|s| s.parse().unwrap())
            .collect();
        let h = 0.5f64.sqrt();
        for (a, b) in q.iter().zip([h, 0.0, 0.0, h]) {
            assert!((a - b).abs() < 1e-15, "{q:?}");
        }
        let joint = tags.iter().find(|(n, _)| n == "joint").unwrap();
        assert_eq!(joint.1["range"], "-1 2");
        assert_eq!(joint.1["axis"], "0 1 0");
        assert_eq!(joint.1["armature"], "0.01");
        let geoms: Vec<_> = tags.iter().filter(|(n, _)| n == "geom").collect();
        assert_eq!(geoms[0].1["type"], "plane");
        assert_eq!(geoms[1].1["size"], "0.1 0.2 0.3"); // half extents
        assert_eq!(geoms[2].1["size"], "0.05 0.25"); // radius, half length
        let inertial = tags.iter().find(|(n, _)| n == "inertial").unwrap();
        assert_eq!(inertial.1["fullinertia"], "0.1 0.2 0.3 0.01 0 0");
        assert_eq!(inertial.1["pos"], "0 0 0.1");
        let act = tags.iter().find(|(n, _)| n == "general").unwrap();
        assert_eq!(act.1["gainprm"], "100");
        assert_eq!(act.1["biasprm"], "0 -100 -5");
        assert_eq!(act.1["forcerange"], "-30 30");
        assert_eq!(tags.iter().filter(|(n, _)| n == "freejoint").count(), 1);
    }

    #[test]
    fn rotated_inertia_is_written_in_the_link_frame() {
        let mut m = model();
        // Principal axes turned by 90 deg about z: the link-frame tensor swaps ixx and iyy.
        m.links[1].inertial.origin.rotation =
            glam::DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2);
        m.links[1].inertial.inertia = [0.01, 0.0, 0.0, 0.02, 0.0, 0.03];
        let text = to_mjcf(&m, &MjcfOptions::default()).unwrap();
        let tags = parse(&text);
        let inertials: Vec<_> = tags.iter().filter(|(n, _)| n == "inertial").collect();
        assert!(!inertials[1].1.contains_key("quat"));
        let full: Vec<f64> = inertials[1].1["fullinertia"]
            .split(' ')
            .map(|s| s.parse().unwrap())
            .collect();
        for (a, b) in full.iter().zip([0.02, 0.01, 0.03, 0.0, 0.0, 0.0]) {
            assert!((a - b).abs() < 1e-15, "{full:?}");
        }
    }

    #[test]
    fn actuator_ctrl_reproduces_the_pd_law() {
        let d = DofDrive {
            stiffness: 40.0,
            damping: 2.0,
            effort_limit: f64::INFINITY,
            armature: 0.0,
            friction: 0.0,
        };
        // g u - kp q - kd qd == kp (q* - q) + kd (qd* - qd) + ff
        let (qt, qdt, ff, q, qd) = (0.3, -1.0, 0.5, 0.1, 0.2);
        let u = actuator_ctrl(&d, qt, qdt, ff);
        let tau = actuator_gain(d.stiffness) * u - d.stiffness * q - d.damping * qd;
        let want = d.stiffness * (qt - q) + d.damping * (qdt - qd) + ff;
        assert!((tau - want).abs() < 1e-12);
        let d0 = DofDrive {
            stiffness: 0.0,
            ..d
        };
        let u = actuator_ctrl(&d0, qt, qdt, ff);
        assert!((u - (d.damping * qdt + ff)).abs() < 1e-12);
    }

    #[test]
    fn rejects_non_finite_numbers_and_wrong_drive_counts() {
        let mut m = model();
        m.links[1].inertial.mass = f64::NAN;
        assert!(to_mjcf(&m, &MjcfOptions::default()).is_err());
        let opts = MjcfOptions {
            drives: Some(vec![]),
            ..Default::default()
        };
        assert!(to_mjcf(&model(), &opts).is_err());
    }
}
