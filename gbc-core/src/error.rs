//! The error type of gbc-core. Every variant names the file and, where there is one, the field
//! or element at fault.

use std::path::PathBuf;

pub type Result<T, E = CoreError> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A config (TOML) file or override that does not fit its schema.
    #[error("{path}: {field}: {message}")]
    Config {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// A URDF that cannot be turned into a robot model.
    #[error("{path}: {element}: {message}")]
    Urdf {
        path: PathBuf,
        element: String,
        message: String,
    },
    /// A mesh file referenced by a URDF.
    #[error("{path}: mesh {mesh}: {message}")]
    Mesh {
        path: PathBuf,
        mesh: PathBuf,
        message: String,
    },
    /// A robot.toml that does not fit its URDF.
    #[error("{path}: {field}: {message}")]
    Description {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{context}: {message}")]
    Invalid { context: String, message: String },
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

impl CoreError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        CoreError::Io {
            path: path.into(),
            source,
        }
    }
}
