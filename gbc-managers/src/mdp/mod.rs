//! The library of terms (Isaac Lab `mdp` equivalents). Each term's formula is in its doc
//! comment; "body" quantities are in the root frame.

pub mod curriculum;
pub mod events;
pub mod imitation;
pub mod observations;
pub mod physics_modifiers;
pub mod rewards;
pub mod terminations;

use serde::Deserialize;

/// No parameters (an empty or absent `params` table).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoParams {}

/// Optional joint selection: full-match regexes over DoF names, all DoFs when empty.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointsParams {
    #[serde(default)]
    pub joints: Vec<String>,
}

#[inline]
pub(crate) fn row<T>(v: &[T], env: usize, width: usize) -> &[T] {
    &v[env * width..(env + 1) * width]
}
