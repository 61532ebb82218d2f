//! The error type of gbc-rl. Variants name the file and the field at fault where there is one.

use std::path::PathBuf;

pub type Result<T, E = RlError> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum RlError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A checkpoint that does not fit the model it is loaded into.
    #[error("{path}: {field}: {message}")]
    Checkpoint {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// A trainer setting out of its domain.
    #[error("config: {field}: {message}")]
    Config { field: String, message: String },
    /// NaN/inf reached the trainer (loss, reward, observation).
    #[error("non-finite value at iteration {iteration}: {what}")]
    NonFinite { iteration: usize, what: String },
    #[error(transparent)]
    Env(#[from] gbc_core::CoreError),
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

impl RlError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        RlError::Io {
            path: path.into(),
            source,
        }
    }
    pub fn config(field: &str, message: impl Into<String>) -> Self {
        RlError::Config {
            field: field.to_string(),
            message: message.into(),
        }
    }
}

/// Lets closures handed to environment-side helpers (which return `gbc_core::Result`) use `?`
/// on trainer calls.
impl From<RlError> for gbc_core::CoreError {
    fn from(e: RlError) -> Self {
        match e {
            RlError::Env(inner) => inner,
            other => gbc_core::CoreError::Invalid {
                context: "gbc-rl".into(),
                message: other.to_string(),
            },
        }
    }
}
