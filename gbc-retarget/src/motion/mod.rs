//! Human motion input: the common [`MotionClip`] and its sources — AMASS `.npz`, BVH files and
//! the built-in procedural [`library`], and the `input=` forms that name them ([`inputs`]).

pub mod amass;
pub mod bvh;
pub mod clip;
pub mod inputs;
pub mod library;
pub(crate) mod npz;

pub use clip::MotionClip;
