//! The managers (systems over the components).

pub mod action;
pub mod command;
pub mod curriculum;
pub mod event;
pub mod metric;
pub mod observation;
pub mod physics_modifier;
pub mod reward;
pub mod termination;

pub use action::ActionManager;
pub use command::CommandManager;
pub use curriculum::CurriculumManager;
pub use event::EventManager;
pub use metric::MetricManager;
pub use observation::{ObsGroup, ObservationManager};
pub use physics_modifier::PhysicsModifierManager;
pub use reward::RewardManager;
pub use termination::TerminationManager;
