//! The TOML schema of the managers (every table denies unknown keys). Lists keep their order:
//! observation terms are concatenated in the order written.
//!
//! A complete example is [`EXAMPLE`] (built by a test).

use std::collections::BTreeMap;

/// A complete manager config using every manager (built by a test).
pub const EXAMPLE: &str = r#"
episode_length_s = 20.0

[actions.joint_pos]
scale = 0.25
use_default_offset = true
clip = 100.0                  # raw action clip, +-clip (optional)

[commands.base_velocity]
resampling_time_range = [10.0, 10.0]
rel_standing_envs = 0.02
lin_vel_x = [-1.0, 1.0]
lin_vel_y = [-0.5, 0.5]
ang_vel_z = [-1.0, 1.0]
range_level = "command_range" # optional: ranges scaled by this curriculum level

[[rewards]]
term = "track_lin_vel_xy_exp"
name = "tracking_lin_vel"     # optional, default = term (the logging key)
weight = 1.0
params = { std = 0.5 }

[[terminations]]
term = "time_out"

[[terminations]]
term = "illegal_contact"
params = { links = ["pelvis"], threshold = 1.0 }

[observations.policy]
enable_noise = true
[[observations.policy.terms]]
term = "base_ang_vel"
scale = 0.25
noise = { kind = "uniform", min = -0.2, max = 0.2 }
clip = [-100.0, 100.0]
history_length = 5

[[events]]
term = "push_by_setting_velocity"
mode = "interval"
interval_range_s = [10.0, 15.0]
params = { x = [-0.5, 0.5], y = [-0.5, 0.5] }

[[curriculum]]
term = "reward_threshold_step"
params = { level = "command_range", initial = 0.5, reward = "tracking_lin_vel", threshold = 0.8, step = 0.1, min = 0.0, max = 1.0 }
"#;

use serde::Deserialize;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManagersCfg {
    /// Episode limit (s); the time-out is `ceil(episode_length_s / control_dt)` steps.
    pub episode_length_s: f32,
    #[serde(default)]
    pub actions: ActionsCfg,
    #[serde(default)]
    pub commands: CommandsCfg,
    #[serde(default)]
    pub rewards: Vec<RewardTermCfg>,
    #[serde(default)]
    pub terminations: Vec<TermCfg>,
    /// Observation groups by name (`policy`, `critic`, ...).
    #[serde(default)]
    pub observations: BTreeMap<String, ObsGroupCfg>,
    #[serde(default)]
    pub events: Vec<EventTermCfg>,
    #[serde(default)]
    pub curriculum: Vec<TermCfg>,
}

/// A term without extra settings (terminations, curriculum).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TermCfg {
    /// Registered term name.
    pub term: String,
    /// Instance name (logging key); default: `term`.
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub params: toml::Table,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardTermCfg {
    pub term: String,
    #[serde(default)]
    pub name: Option<String>,
    pub weight: f32,
    /// Optional curriculum level multiplying the weight.
    #[serde(default)]
    pub weight_level: Option<String>,
    #[serde(default)]
    pub params: toml::Table,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum NoiseCfg {
    /// Additive `U(min, max)`.
    Uniform { min: f32, max: f32 },
    /// Additive `N(mean, std^2)`.
    Gaussian {
        #[serde(default)]
        mean: f32,
        std: f32,
    },
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObsTermCfg {
    pub term: String,
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub params: toml::Table,
    #[serde(default)]
    pub noise: Option<NoiseCfg>,
    /// `[min, max]` applied after the noise, before the scale.
    #[serde(default)]
    pub clip: Option<[f32; 2]>,
    #[serde(default = "one")]
    pub scale: f32,
    /// Steps of history kept (1 = current only); overrides the group's.
    #[serde(default)]
    pub history_length: Option<usize>,
}

fn one() -> f32 {
    1.0
}

fn yes() -> bool {
    true
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObsGroupCfg {
    pub terms: Vec<ObsTermCfg>,
    /// Turns the terms' noise off (e.g. a privileged critic group, or play).
    #[serde(default = "yes")]
    pub enable_noise: bool,
    /// History length of the terms that do not set their own.
    #[serde(default)]
    pub history_length: Option<usize>,
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionsCfg {
    #[serde(default)]
    pub joint_pos: JointPositionActionCfg,
}

/// `target = offset + scale * clip(a, -clip, clip)`, offset = `q0` with `use_default_offset`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointPositionActionCfg {
    #[serde(default = "one")]
    pub scale: f32,
    #[serde(default = "yes")]
    pub use_default_offset: bool,
    #[serde(default)]
    pub clip: Option<f32>,
}

impl Default for JointPositionActionCfg {
    fn default() -> Self {
        JointPositionActionCfg {
            scale: 1.0,
            use_default_offset: true,
            clip: None,
        }
    }
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandsCfg {
    #[serde(default)]
    pub base_velocity: Option<VelocityCommandCfg>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityCommandCfg {
    /// Seconds between resamples, drawn per env from this range.
    pub resampling_time_range: [f32; 2],
    /// Probability that a resampled env gets the zero command.
    #[serde(default)]
    pub rel_standing_envs: f32,
    pub lin_vel_x: [f32; 2],
    pub lin_vel_y: [f32; 2],
    pub ang_vel_z: [f32; 2],
    #[serde(default)]
    pub range_level: Option<String>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum EventMode {
    /// Once, for all envs, when the env is built.
    Startup,
    /// For the envs being reset, before the physics reset (physical parameters apply there).
    Reset,
    /// Per env, every `interval_range_s` seconds (redrawn after each firing).
    Interval,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventTermCfg {
    pub term: String,
    #[serde(default)]
    pub name: Option<String>,
    pub mode: EventMode,
    #[serde(default)]
    pub interval_range_s: Option<[f32; 2]>,
    #[serde(default)]
    pub params: toml::Table,
}
