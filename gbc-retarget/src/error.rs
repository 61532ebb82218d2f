//! Errors of the retargeting pipeline. Every variant names the file (or source) and the field,
//! key, joint or line at fault, so a user can fix the input without reading code.

use std::path::PathBuf;

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, RetargetError>;

#[derive(Debug, thiserror::Error)]
pub enum RetargetError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: key `{key}` is missing")]
    MissingKey { path: PathBuf, key: String },
    #[error("{path}: key `{key}`: {msg}")]
    BadArray {
        path: PathBuf,
        key: String,
        msg: String,
    },
    #[error("{path}: `{field}` has shape {got:?}, expected {expected}")]
    Shape {
        path: PathBuf,
        field: String,
        expected: String,
        got: Vec<u64>,
    },
    #[error("{path}: `{field}` is not finite (NaN or inf) at frame {frame}")]
    NonFinite {
        path: PathBuf,
        field: String,
        frame: usize,
    },
    #[error("{path}: `{field}` has zero frames")]
    NoFrames { path: PathBuf, field: String },
    #[error("{path}: `{field}` = {value} is not a valid frame rate (must be finite and > 0)")]
    BadFps {
        path: PathBuf,
        field: String,
        value: f64,
    },
    #[error("{path}: `{field}`: {msg}")]
    Invalid {
        path: PathBuf,
        field: String,
        msg: String,
    },
    #[error("{path}:{line}: BVH: {msg}")]
    Bvh {
        path: PathBuf,
        line: usize,
        msg: String,
    },
    #[error("{path}: joint map entry `{smpl}`: BVH joint `{joint}` does not exist in the BVH file")]
    UnknownBvhJoint {
        path: PathBuf,
        smpl: String,
        joint: String,
    },
    #[error("{path}: joint map: `{joint}` is not an SMPL+H joint name")]
    UnknownSmplJoint { path: PathBuf, joint: String },
    #[error("{path}: {msg}")]
    Parse { path: PathBuf, msg: String },
    #[error("unknown motion clip `{name}`; available: {available}")]
    UnknownClip { name: String, available: String },
    #[error("tch: {0}")]
    Tch(#[from] tch::TchError),
}

impl RetargetError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
