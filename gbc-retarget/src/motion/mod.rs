//! Human motion input: the common [`MotionClip`] and its sources — AMASS `.npz`, BVH files and
//! the built-in procedural [`library`].

pub mod amass;
pub mod bvh;
pub mod clip;
pub mod library;
pub(crate) mod npz;

pub use clip::MotionClip;
