//! The robot model: URDF -> [`RobotModel`], plus the `robot.toml` description beside it.

pub mod description;
pub mod mesh;
pub mod mjcf;
pub mod model;
pub mod simplify;
pub mod urdf;

pub use description::{
    MappingPair, ResolvedDescription, Robot, RobotDescription, SMPL_H_JOINT_NAMES, load_robot,
};
pub use model::*;
pub use urdf::{MeshFallback, UrdfOptions, load_urdf, load_urdf_str, load_urdf_with};
