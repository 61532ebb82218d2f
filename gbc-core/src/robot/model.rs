//! The robot model shared by retargeting, simulation and training: a kinematic tree of links
//! and joints read from a URDF. All geometry is in f64 exactly as the URDF states it; the batched
//! FK converts to f32 once.

use glam::{DQuat, DVec3};
use std::path::PathBuf;

/// A rigid transform (parent frame <- child frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub translation: DVec3,
    pub rotation: DQuat,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        translation: DVec3::ZERO,
        rotation: DQuat::IDENTITY,
    };

    /// URDF `<origin xyz rpy>`: R = Rz(yaw) Ry(pitch) Rx(roll).
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
        let rotation = DQuat::from_rotation_z(rpy[2])
            * DQuat::from_rotation_y(rpy[1])
            * DQuat::from_rotation_x(rpy[0]);
        Pose {
            translation: DVec3::from_array(xyz),
            rotation,
        }
    }

    /// `self * other`: maps points of `other`'s child frame into `self`'s parent frame.
    pub fn mul(&self, other: &Pose) -> Pose {
        Pose {
            translation: self.translation + self.rotation * other.translation,
            rotation: (self.rotation * other.rotation).normalize(),
        }
    }

    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.translation + self.rotation * p
    }

    pub fn inverse(&self) -> Pose {
        let r = self.rotation.conjugate();
        Pose {
            translation: -(r * self.translation),
            rotation: r,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    /// Revolute without position limits.
    Continuous,
    Prismatic,
    Fixed,
}

impl JointKind {
    pub fn is_actuated(self) -> bool {
        !matches!(self, JointKind::Fixed)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Position limits (rad or m); `-inf..inf` for continuous joints.
    pub lower: f64,
    pub upper: f64,
    /// Velocity limit (rad/s or m/s); `inf` when the URDF gives none or 0.
    pub velocity: f64,
    /// Effort limit (N m or N); `inf` when the URDF gives none or 0.
    pub effort: f64,
}

#[derive(Clone, Debug)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    /// Index of the parent link in [`RobotModel::links`].
    pub parent: usize,
    /// Index of the child link in [`RobotModel::links`].
    pub child: usize,
    /// Parent link frame <- joint frame at q = 0 (URDF `<origin>`).
    pub origin: Pose,
    /// Unit axis in the joint frame (URDF `<axis>`, normalized; default x).
    pub axis: DVec3,
    pub limits: JointLimits,
    /// URDF `<dynamics damping friction>`.
    pub damping: f64,
    pub friction: f64,
    /// Position of this joint in the actuated-joint vector (`q`), `None` for fixed joints.
    pub dof: Option<usize>,
}

/// Mass properties in the link frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertial {
    pub mass: f64,
    /// Link frame <- inertial frame (centre of mass and principal-axes rotation).
    pub origin: Pose,
    /// Inertia tensor about the CoM in the inertial frame: [ixx, ixy, ixz, iyy, iyz, izz].
    pub inertia: [f64; 6],
}

impl Inertial {
    pub const ZERO: Inertial = Inertial {
        mass: 0.0,
        origin: Pose::IDENTITY,
        inertia: [0.0; 6],
    };
}

/// Collision geometry. Cylinders and capsules are along the local z axis (URDF convention);
/// `length` is the length of the cylindrical part.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    Box {
        half_extents: DVec3,
    },
    Sphere {
        radius: f64,
    },
    Cylinder {
        radius: f64,
        length: f64,
    },
    Capsule {
        radius: f64,
        length: f64,
    },
    /// Convex hull of a mesh, vertices in the collision frame (mesh scale applied).
    ConvexHull {
        points: Vec<DVec3>,
    },
}

#[derive(Clone, Debug)]
pub struct Collision {
    /// Link frame <- collision frame.
    pub origin: Pose,
    pub shape: Shape,
    /// Where the shape came from (`mesh:PATH`, or the primitive's URDF name), for messages.
    pub source: String,
}

#[derive(Clone, Debug)]
pub struct Link {
    pub name: String,
    /// The joint whose child this link is; `None` for the root.
    pub parent_joint: Option<usize>,
    pub inertial: Inertial,
    pub collisions: Vec<Collision>,
}

/// A robot's kinematic tree. Invariants (checked by the loader):
/// - `links[0]` is the root; links are in topological order (a parent precedes its children);
/// - `joints[j].child > joints[j].parent` and each non-root link has exactly one parent joint;
/// - `dofs` lists the actuated joints in URDF file order, and `joints[dofs[i]].dof == Some(i)`.
#[derive(Clone, Debug)]
pub struct RobotModel {
    pub name: String,
    /// The URDF file the model was read from (for messages).
    pub source: PathBuf,
    pub links: Vec<Link>,
    /// Joints in topological order of their child link.
    pub joints: Vec<Joint>,
    /// Indices into `joints` of the actuated joints, in URDF file order.
    pub dofs: Vec<usize>,
}

impl RobotModel {
    pub fn num_dofs(&self) -> usize {
        self.dofs.len()
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Index in the `q` vector of the actuated joint called `name`.
    pub fn dof_index(&self, name: &str) -> Option<usize> {
        self.joints
            .iter()
            .find(|j| j.name == name)
            .and_then(|j| j.dof)
    }

    pub fn dof_names(&self) -> Vec<&str> {
        self.dofs
            .iter()
            .map(|&j| self.joints[j].name.as_str())
            .collect()
    }

    pub fn total_mass(&self) -> f64 {
        self.links.iter().map(|l| l.inertial.mass).sum()
    }

    /// Parent link index of each link (`None` for the root).
    pub fn parent_link(&self, link: usize) -> Option<usize> {
        self.links[link].parent_joint.map(|j| self.joints[j].parent)
    }
}
