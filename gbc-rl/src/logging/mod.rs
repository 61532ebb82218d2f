//! Per-iteration scalar logs: a CSV table and TensorBoard event files.
//!
//! Both are append-only logs, flushed after every iteration, so a crash loses at most the
//! iteration in flight (the temp-and-rename rule is for files that are replaced, like
//! checkpoints).

pub mod csv;
pub mod tfevents;

pub use csv::CsvLogger;
pub use tfevents::EventWriter;
