//! What the crate's PNG plots share: the project's plot font, atomic writes and an error type.

pub(crate) use gbc_core::io::{PLOT_FONT as FONT, atomic_write_with as write_atomically};

pub type PlotResult<T> = std::result::Result<T, Box<dyn std::error::Error>>;
