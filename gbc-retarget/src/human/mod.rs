//! The human side: the SMPL+H kinematic tree, the parametric rest skeleton, an SMPL+H model
//! file reader, frame conventions and forward kinematics (CPU and differentiable tch).

pub mod fk;
pub mod fk_tch;
pub mod frames;
pub mod skeleton;
pub mod smpl_model;

pub use fk::{Pose, forward_kinematics, forward_kinematics_batch, forward_kinematics_quat};
pub use skeleton::{
    HumanSkeleton, NUM_BODY_JOINTS, NUM_JOINTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, SkeletonParams,
    joint_index, parent,
};
pub use smpl_model::SmplModel;
