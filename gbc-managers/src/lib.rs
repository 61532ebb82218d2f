//! Managers and the library of terms (Isaac Lab `ManagerBasedRLEnv` style).
//!
//! Components are data, managers are systems (the ECS split): the physics arrays live in
//! [`gbc_core::components::Components`], the managers' own per-env state (actions, episode
//! counters, commands, reference stream and frames, joint/foot history, root kicks, curriculum levels)
//! in [`components::EnvState`]. Each manager reads and writes them in the fixed order
//! [`schedule::STEP_ORDER`], run by [`schedule::Managers::step`]:
//!
//! action -> physics modifiers (external forces) -> physics (decimated, in the backend) ->
//! counters (and reference time) -> terminations -> rewards -> resets (stats, curriculum, reset
//! events, reference assignment, physics reset, manager resets) -> commands (reference
//! velocities where available) -> interval events (root kicks applied) -> reference
//! observation -> observations.
//!
//! Imitation: [`mod@reference`] holds the reference data buffer (every clip in contiguous memory,
//! one assignment per env shared by everything), the reference observation manager, and the
//! frames the imitation terms of [`mdp::imitation`] read.
//!
//! Terms are plain Rust types implementing the traits of [`term`] ([`term::RewardTerm`],
//! [`term::TerminationTerm`], [`term::ObservationTerm`], [`term::EventTerm`],
//! [`term::CurriculumTerm`]), registered by name in a [`registry::TermRegistry`] with a typed
//! params struct, and configured from TOML ([`config`]) as lists of named terms. The library of
//! built-in terms is [`mdp`].
//!
//! The managers see only components and the [`gbc_core::physics::PhysicsBackend`] trait, never
//! an engine. Buffers are allocated when a manager is built; a step allocates nothing. Random
//! draws come from seeded per-env streams ([`rng::EnvRngs`]), so results do not depend on which
//! envs reset together or on the thread count.

pub mod amp;
pub mod components;
pub mod config;
pub mod managers;
pub mod mdp;
pub mod reference;
pub mod registry;
pub mod rng;
pub mod schedule;
pub mod term;
#[doc(hidden)]
pub mod testing;

pub use components::{EnvState, RobotInfo};
pub use config::ManagersCfg;
pub use reference::{RefDataBuffer, RefKey, ReferenceFrames, ReferenceObservationManager};
pub use registry::TermRegistry;
pub use schedule::{Managers, STEP_ORDER, Stage};
pub use term::{BuildCtx, TermCtx};
