//! GBC tasks: each task is a Rust module implementing the manager traits plus a TOML config
//! under `tasks/configs/` (selected with `task=NAME`), and the user-facing binaries `train` and
//! `play`.

pub mod config;
