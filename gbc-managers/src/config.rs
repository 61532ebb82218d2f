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

[reference]                   # optional: imitation (needs a dataset, `Managers::with_reference`)
mode = "recurrent"            # or "singular"
root_integration = "yaw_aligned"
no_reference_fraction = 0.1   # envs that follow velocity commands instead
reset_from_reference = true   # reference-state initialization
[[reference.terms]]
key = "dof_pos"
offsets_s = [0.0, 0.4, 0.8]   # look-ahead
noise = { kind = "gaussian", std = 0.01 }
[[reference.terms]]
key = "root_height"
observe = false               # for rewards only

[[physics_modifiers]]
term = "toddler_assist"
params = { stiffness = 2000.0, damping = 100.0, offset = -0.1, h_max = 0.3, f_max = 500.0 }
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
    /// Evaluation metrics: reward terms computed every step and logged as `Metrics/{name}`,
    /// never added to the reward.
    #[serde(default)]
    pub metrics: Vec<MetricCfg>,
    /// Observation groups by name (`policy`, `critic`, ...).
    #[serde(default)]
    pub observations: BTreeMap<String, ObsGroupCfg>,
    #[serde(default)]
    pub events: Vec<EventTermCfg>,
    #[serde(default)]
    pub curriculum: Vec<TermCfg>,
    /// The reference motion (imitation tasks); absent for pure velocity-command tasks.
    #[serde(default)]
    pub reference: Option<ReferenceCfg>,
    /// Physics modifiers (e.g. the toddler assist), applied before the physics step.
    #[serde(default)]
    pub physics_modifiers: Vec<TermCfg>,
}

/// One metric: a reward term and the envs it is averaged over.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricCfg {
    pub term: String,
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub params: toml::Table,
    #[serde(default)]
    pub envs: MetricEnvs,
}

/// Which envs a metric averages over each step.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum MetricEnvs {
    /// Those with a reference this step (every env when the task has no reference stream).
    #[default]
    Reference,
    /// Those without one (command following in an imitation task).
    NoReference,
    All,
}

impl MetricEnvs {
    /// Whether an env whose reference mask is `has` belongs to the set, in a task that has a
    /// reference stream or not.
    pub fn includes(self, has: bool, has_reference_stream: bool) -> bool {
        match self {
            MetricEnvs::All => true,
            MetricEnvs::Reference => !has_reference_stream || has,
            MetricEnvs::NoReference => has_reference_stream && !has,
        }
    }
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
    /// The envs it rewards (0 elsewhere): every env when unset; `"no_reference"` for command
    /// following in an imitation task, whose masked envs the imitation terms score 0.
    #[serde(default)]
    pub envs: Option<MetricEnvs>,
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

/// How the reference time is mapped into a clip.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceMode {
    /// Past the clip's cycle `[i, j)` the time wraps back into the cycle (the whole clip when
    /// it has no cycle); the reference never ends.
    #[default]
    Recurrent,
    /// Past the last frame the reference is unavailable (mask 0, values held at the end).
    Singular,
}

/// How the reference root pose is re-integrated from the clip's differential quantities.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum RootIntegration {
    /// Heading integrated from the body angular velocity, roll and pitch taken from the clip's
    /// orientation (no tilt drift).
    #[default]
    YawAligned,
    /// Full orientation integrated from the body angular velocity.
    Full,
}

/// How the clip of a reset env is drawn.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ClipWeighting {
    #[default]
    Uniform,
    /// Probability proportional to the clip's duration.
    Duration,
}

/// `[reference.adaptive_sampling]`: a clip's draw weight is its `clip_weighting` weight times
/// `floor + failure_rate`, the failure rate a running mean over the clip's last `memory`
/// episodes (an episode fails when it ends terminated, not timed out). Every clip starts at 0:
/// the plain weighting until the first episodes end. The rates are part of the training state
/// (checkpointed with the curricula).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveSamplingCfg {
    /// Weight of a clip that never fails, against `floor + 1` for one that always does.
    #[serde(default = "d_floor")]
    pub floor: f32,
    /// Episodes of a clip the running mean remembers (its rate is `1 / memory`).
    #[serde(default = "d_memory")]
    pub memory: f32,
}

fn d_floor() -> f32 {
    0.2
}

fn d_memory() -> f32 {
    50.0
}

/// `[reference]`: the reference data buffer and the reference observation stream.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceCfg {
    #[serde(default)]
    pub mode: ReferenceMode,
    #[serde(default)]
    pub root_integration: RootIntegration,
    /// Probability that a reset env gets no reference (it follows the velocity commands).
    #[serde(default)]
    pub no_reference_fraction: f32,
    /// Reference-state initialization: reset envs start in the reference state of their clip
    /// at their start time (DeepMimic RSI). Otherwise they start in the default pose.
    #[serde(default = "yes")]
    pub reset_from_reference: bool,
    /// Start time drawn uniformly in the clip (else 0).
    #[serde(default = "yes")]
    pub random_start: bool,
    #[serde(default)]
    pub clip_weighting: ClipWeighting,
    /// Failure-weighted clip draw: the clips the policy falls on are drawn more often.
    #[serde(default)]
    pub adaptive_sampling: Option<AdaptiveSamplingCfg>,
    /// Where a reference is available, the velocity command is the reference's body-frame
    /// `[v_x, v_y, w_z]`.
    #[serde(default = "yes")]
    pub override_commands: bool,
    /// The overriding command is the reference's velocity averaged over this window (s),
    /// centred on the current time: a command is a gait's velocity, while the pelvis yaw rate
    /// swings with every step. 0 (the default): the current frame's velocity. Near a clip's
    /// start the window is cut there (one-sided).
    #[serde(default)]
    pub command_window_s: f32,
    /// Turns the terms' noise off.
    #[serde(default = "yes")]
    pub enable_noise: bool,
    /// Keep the mirrored clips (`mirror_of` set) of the dataset: symmetric data augmentation,
    /// the mirroring itself done by the retargeting pipeline.
    #[serde(default = "yes")]
    pub include_mirrored: bool,
    /// DAgger-MMPPO stage 1 (paper Algorithm 1): in the fixed-base world the base does not
    /// move, so the base-state observation terms (`base_lin_vel`, `base_ang_vel`,
    /// `projected_gravity`) read the reference's base state instead, for envs with a reference.
    /// The prior then learns joint motion conditioned on the base motion it will see in stage 2.
    #[serde(default)]
    pub base_state_from_reference: bool,
    /// Reference observation terms, concatenated in this order (those with `observe = true`).
    #[serde(default)]
    pub terms: Vec<RefTermCfg>,
}

/// One reference observation term: a dataset key at one or more time offsets.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RefTermCfg {
    /// Dataset key (`dof_pos`, `root_lin_vel_b`, `link_pos_b`, ...).
    pub key: String,
    #[serde(default)]
    pub name: Option<String>,
    /// Look-ahead offsets (s); one block of columns per offset. World-frame keys only at 0.
    #[serde(default = "zero_offsets")]
    pub offsets_s: Vec<f32>,
    /// In the reference observation; `false` = computed for rewards/inspection only.
    #[serde(default = "yes")]
    pub observe: bool,
    /// Full-match regexes over link names (`link_*` keys) or DoF names (`dof_*` keys).
    #[serde(default)]
    pub links: Vec<String>,
    #[serde(default)]
    pub joints: Vec<String>,
    #[serde(default)]
    pub noise: Option<NoiseCfg>,
    #[serde(default)]
    pub clip: Option<[f32; 2]>,
    #[serde(default = "one")]
    pub scale: f32,
}

fn zero_offsets() -> Vec<f32> {
    vec![0.0]
}

/// The manager config of the imitation tasks (GBC paper Sec. IV, Table III), written for any
/// humanoid whose feet are `*_ankle_roll_link`, hands `*_wrist_yaw_link` and torso `torso_link`
/// (Unitree H1-2 and G1). Built on both robots by a test.
pub const IMITATION_EXAMPLE: &str = r#"
episode_length_s = 20.0

[actions.joint_pos]
scale = 0.25
use_default_offset = true
clip = 100.0

# Envs without a reference (no_reference_fraction) follow these commands; the others get the
# reference's velocity as their command.
[commands.base_velocity]
resampling_time_range = [10.0, 10.0]
rel_standing_envs = 0.02
lin_vel_x = [-1.0, 1.0]
lin_vel_y = [-0.5, 0.5]
ang_vel_z = [-1.0, 1.0]

[reference]
mode = "recurrent"
root_integration = "yaw_aligned"
no_reference_fraction = 0.2
reset_from_reference = true
random_start = true
clip_weighting = "duration"
override_commands = true
command_window_s = 1.0
include_mirrored = true
enable_noise = true
[[reference.terms]]
key = "dof_pos"
offsets_s = [0.0, 0.4, 0.8]
noise = { kind = "gaussian", std = 0.01 }
[[reference.terms]]
key = "root_lin_vel_b"
offsets_s = [0.0, 0.4, 0.8]
[[reference.terms]]
key = "root_ang_vel_b"
[[reference.terms]]
key = "projected_gravity_b"
[[reference.terms]]
key = "root_height"
[[reference.terms]]
key = "feet_phase"
[[reference.terms]]
key = "link_pos_b"
links = [".*_ankle_roll_link", ".*_wrist_yaw_link"]
# Where the reference root is, seen from the robot (heading frame, clipped at 1 m), and the
# heading error: without them the policy cannot tell that it has drifted off the path.
[[reference.terms]]
key = "root_pos_rel_h"
clip = [-1.0, 1.0]
[[reference.terms]]
key = "heading_rel"

# Standard-deviation curriculum (sigma levels, threshold ratio 0.7 held for 2000 control steps)
# and the toddler assist annealing.
[[curriculum]]
term = "std_levels"
name = "sigma_lin_vel"
params = { level = "sigma_lin_vel", levels = [0.5, 0.45, 0.42, 0.4, 0.35], reward = "tracking_lin_vel", threshold = 0.7, sustain_steps = 2000 }
[[curriculum]]
term = "std_levels"
name = "sigma_ang_vel"
params = { level = "sigma_ang_vel", levels = [0.5, 0.45, 0.42, 0.4, 0.35], reward = "tracking_ang_vel", threshold = 0.7, sustain_steps = 2000 }
[[curriculum]]
term = "std_levels"
name = "sigma_joint_pos"
params = { level = "sigma_joint_pos", levels = [0.75, 0.6, 0.5, 0.45, 0.4], reward = "tracking_joint_pos", threshold = 0.7, sustain_steps = 2000 }
[[curriculum]]
term = "fall_rate_anneal"
params = { level = "toddler", initial = 1.0, min = 0.0, step = 0.05, fall_rate_threshold = 0.2, window = 1024 }

# Imitation rewards (Table III).
[[rewards]]
term = "track_joint_pos_exp"
name = "tracking_joint_pos"
weight = 2.0
params = { std_level = "sigma_joint_pos" }
[[rewards]]
term = "track_joint_vel_exp"
name = "tracking_joint_vel"
weight = 0.5
params = { std = 2.0, reduce = "mean" }
[[rewards]]
term = "track_root_lin_vel_exp"
name = "tracking_lin_vel"
weight = 1.0
params = { std_level = "sigma_lin_vel" }
[[rewards]]
term = "track_root_ang_vel_exp"
name = "tracking_ang_vel"
weight = 1.0
params = { std_level = "sigma_ang_vel" }
[[rewards]]
term = "track_link_pos_exp"
name = "tracking_link_pos"
weight = 1.0
params = { std = 0.3, reduce = "mean", links = [".*_ankle_roll_link", ".*_wrist_yaw_link"] }
[[rewards]]
term = "track_heading_exp"
name = "tracking_heading"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "track_root_pos_exp"
name = "tracking_root_pos"
weight = 0.5
params = { std = 0.5 }
[[rewards]]
term = "track_link_vel_exp"
name = "tracking_link_vel"
weight = 0.5
params = { std = 1.0, reduce = "mean", links = [".*_ankle_roll_link", ".*_wrist_yaw_link"] }
[[rewards]]
term = "track_root_height_exp"
name = "target_height"
weight = 0.5
params = { std = 0.1 }
# Command following of the envs without a reference (the masked-reference mode), which the
# imitation terms score 0: without these they learn only to stay up (measured: command error
# 0.57 m/s with the reference masked, standing still scores 0.58).
[[rewards]]
term = "track_lin_vel_xy_exp"
name = "cmd_lin_vel"
weight = 2.0
envs = "no_reference"
params = { std = 0.5 }
[[rewards]]
term = "track_ang_vel_z_exp"
name = "cmd_ang_vel"
weight = 2.0
envs = "no_reference"
params = { std = 0.5 }
[[rewards]]
term = "gravity_orientation_l2"
weight = -1.0
[[rewards]]
term = "ee_orientation_l2"
weight = -0.2
params = { links = [".*_wrist_yaw_link"] }
[[rewards]]
term = "deviation_rate_l2"
name = "joint_deviation_rate"
weight = -1e-4
params = { key = "dof_pos" }
[[rewards]]
term = "feet_contact_match"
weight = 0.25
# Task rewards.
[[rewards]]
term = "termination_penalty"
weight = -200.0
[[rewards]]
term = "joint_torques_l2"
weight = -1e-5
[[rewards]]
term = "joint_acc_l2"
weight = -2.5e-7
[[rewards]]
term = "action_rate_l2"
weight = -0.01
[[rewards]]
term = "joint_pos_limits"
weight = -1.0
params = { soft_factor = 0.95 }
[[rewards]]
term = "feet_slide"
weight = -0.1

[[terminations]]
term = "time_out"
[[terminations]]
term = "illegal_contact"
params = { links = ["torso_link"], threshold = 1.0 }
[[terminations]]
term = "reference_deviation"
params = { max_height_error = 0.3, max_gravity_angle = 0.8 }
[[terminations]]
term = "bad_orientation"
params = { limit_angle = 1.2 }

[observations.policy]
[[observations.policy.terms]]
term = "base_ang_vel"
scale = 0.25
noise = { kind = "uniform", min = -0.2, max = 0.2 }
[[observations.policy.terms]]
term = "projected_gravity"
noise = { kind = "uniform", min = -0.05, max = 0.05 }
[[observations.policy.terms]]
term = "velocity_commands"
[[observations.policy.terms]]
term = "joint_pos_rel"
noise = { kind = "uniform", min = -0.01, max = 0.01 }
[[observations.policy.terms]]
term = "joint_vel"
scale = 0.05
noise = { kind = "uniform", min = -1.5, max = 1.5 }
[[observations.policy.terms]]
term = "last_action"

[observations.critic]
enable_noise = false
[[observations.critic.terms]]
term = "base_lin_vel"
[[observations.critic.terms]]
term = "base_ang_vel"
[[observations.critic.terms]]
term = "projected_gravity"
[[observations.critic.terms]]
term = "velocity_commands"
[[observations.critic.terms]]
term = "joint_pos_rel"
[[observations.critic.terms]]
term = "joint_vel"
[[observations.critic.terms]]
term = "last_action"
[[observations.critic.terms]]
term = "reference_key"
name = "ref_dof_pos"
params = { key = "dof_pos" }
[[observations.critic.terms]]
term = "reference_key"
name = "ref_root_height"
params = { key = "root_height" }

# Domain randomization (paper ranges).
[[events]]
term = "randomize_mass_scale"
mode = "startup"
params = { range = [0.8, 1.2] }
[[events]]
term = "randomize_friction"
mode = "startup"
params = { range = [0.5, 1.25] }
[[events]]
term = "add_payload"
mode = "reset"
params = { range = [-5.0, 5.0] }
[[events]]
term = "randomize_actuator_gains"
mode = "reset"
params = { stiffness_range = [0.8, 1.2], damping_range = [0.8, 1.2] }
[[events]]
term = "push_by_setting_velocity"
mode = "interval"
interval_range_s = [10.0, 15.0]
params = { x = [-0.5, 0.5], y = [-0.5, 0.5] }

# Toddler assist, annealed by the `toddler` level as falls become rare.
[[physics_modifiers]]
term = "toddler_assist"
params = { stiffness = 2000.0, damping = 200.0, offset = -0.05, h_max = 0.2, f_max = 400.0, level = "toddler" }
"#;

/// The manager config of the velocity-command task (no reference; the RL task of the paper's
/// Table IV), for the same robots as [`IMITATION_EXAMPLE`]. Built on H1-2 and G1 by a test.
pub const VELOCITY_EXAMPLE: &str = r#"
episode_length_s = 20.0

[actions.joint_pos]
scale = 0.25
use_default_offset = true
clip = 100.0

[commands.base_velocity]
resampling_time_range = [10.0, 10.0]
rel_standing_envs = 0.02
lin_vel_x = [-1.0, 1.0]
lin_vel_y = [-0.5, 0.5]
ang_vel_z = [-1.0, 1.0]

[[rewards]]
term = "track_lin_vel_xy_exp"
name = "tracking_lin_vel"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "track_ang_vel_z_exp"
name = "tracking_ang_vel"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "alive"
weight = 0.15
[[rewards]]
term = "termination_penalty"
weight = -200.0
[[rewards]]
term = "lin_vel_z_l2"
weight = -0.2
[[rewards]]
term = "ang_vel_xy_l2"
weight = -0.05
[[rewards]]
term = "flat_orientation_l2"
weight = -1.0
[[rewards]]
term = "joint_torques_l2"
weight = -1e-5
[[rewards]]
term = "joint_acc_l2"
weight = -2.5e-7
[[rewards]]
term = "action_rate_l2"
weight = -0.01
[[rewards]]
term = "joint_pos_limits"
weight = -1.0
params = { soft_factor = 0.95 }
[[rewards]]
term = "feet_air_time"
weight = 0.25
params = { threshold = 0.4 }
[[rewards]]
term = "feet_slide"
weight = -0.1
[[rewards]]
term = "joint_deviation_l1"
name = "joint_deviation_arms"
weight = -0.1
params = { joints = [".*_shoulder_.*", ".*_elbow_.*", ".*_wrist_.*"] }

[[terminations]]
term = "time_out"
[[terminations]]
term = "illegal_contact"
params = { links = ["torso_link"], threshold = 1.0 }
[[terminations]]
term = "bad_orientation"
params = { limit_angle = 1.0 }

[observations.policy]
[[observations.policy.terms]]
term = "base_ang_vel"
scale = 0.25
noise = { kind = "uniform", min = -0.2, max = 0.2 }
[[observations.policy.terms]]
term = "projected_gravity"
noise = { kind = "uniform", min = -0.05, max = 0.05 }
[[observations.policy.terms]]
term = "velocity_commands"
[[observations.policy.terms]]
term = "joint_pos_rel"
noise = { kind = "uniform", min = -0.01, max = 0.01 }
[[observations.policy.terms]]
term = "joint_vel"
scale = 0.05
noise = { kind = "uniform", min = -1.5, max = 1.5 }
[[observations.policy.terms]]
term = "last_action"

[observations.critic]
enable_noise = false
[[observations.critic.terms]]
term = "base_lin_vel"
[[observations.critic.terms]]
term = "base_ang_vel"
[[observations.critic.terms]]
term = "projected_gravity"
[[observations.critic.terms]]
term = "velocity_commands"
[[observations.critic.terms]]
term = "joint_pos_rel"
[[observations.critic.terms]]
term = "joint_vel"
[[observations.critic.terms]]
term = "last_action"

[[events]]
term = "randomize_mass_scale"
mode = "startup"
params = { range = [0.8, 1.2] }
[[events]]
term = "randomize_friction"
mode = "startup"
params = { range = [0.5, 1.25] }
[[events]]
term = "add_payload"
mode = "reset"
params = { range = [-5.0, 5.0] }
[[events]]
term = "randomize_actuator_gains"
mode = "reset"
params = { stiffness_range = [0.8, 1.2], damping_range = [0.8, 1.2] }
[[events]]
term = "push_by_setting_velocity"
mode = "interval"
interval_range_s = [10.0, 15.0]
params = { x = [-0.5, 0.5], y = [-0.5, 0.5] }
"#;
