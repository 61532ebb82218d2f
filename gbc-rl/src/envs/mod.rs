//! Small batched environments for testing the trainer.

pub mod toy;
