//! Task configs: `tasks/configs/NAME.toml`, with `inherits = "PARENT"` and command-line overrides.

use gbc_core::config::{self, CliArgs};
use gbc_core::{CoreError, Result};
use gbc_envs::env::EnvCfg;
use gbc_managers::ManagersCfg;
use gbc_rl::algorithms::ppo::PpoConfig;
use gbc_rl::modules::actor_critic::MlpActorCriticConfig;
use gbc_rl::modules::dagger::DaggerConfig;
use gbc_rl::modules::factory::PolicyConfig;
use gbc_rl::modules::mm_transformer::MmTransformerConfig;
use gbc_rl::runners::RunnerConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The folder of the built-in task configs.
pub fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("configs")
}

/// The folder of the built-in robot assets (`assets/robots/NAME/robot.toml`).
pub fn assets_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    dir.canonicalize().unwrap_or(dir)
}

/// Names of the built-in tasks (configs that are not only inherited from).
pub fn task_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(config_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter_map(|n| n.strip_suffix(".toml").map(str::to_string))
        .filter(|n| !n.starts_with("base_"))
        .collect();
    names.sort();
    names
}

/// A task: which robot, which data, the environment, the managers and the trainer.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    pub task: TaskSection,
    #[serde(default)]
    pub dataset: Option<DatasetSection>,
    pub train: TrainSection,
    #[serde(default)]
    pub env: EnvCfg,
    /// The managers' terms ([`gbc_managers::ManagersCfg`]), parsed by [`TaskConfig::managers`]
    /// so that errors carry the `managers.` prefix.
    #[serde(default)]
    pub managers: Option<toml::Table>,
    #[serde(default)]
    pub policy: PolicySection,
    #[serde(default)]
    pub algorithm: PpoConfig,
    #[serde(default)]
    pub runner: RunnerConfig,
    /// Per-stage settings (`[stage.dagger_stage1]`, ...) of the stages `train.stages` lists.
    #[serde(default)]
    pub stage: std::collections::BTreeMap<String, StageSection>,
    /// Compute profiles: `[profiles.NAME]` maps dotted key paths to values, applied when
    /// `train.profile = "NAME"` (before the command line's overrides, which win). The config as
    /// written is the `cpu2` profile (an empty table).
    #[serde(default)]
    pub profiles: std::collections::BTreeMap<String, toml::Table>,
}

/// The known training stages.
pub const STAGES: [&str; 3] = ["ppo", "dagger_stage1", "dagger_stage2"];

/// How one stage of `train.stages` differs from the task: its length, config overrides (the
/// stage-1 fixed-base world), reward weights and, for stage 2, the DAgger settings.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageSection {
    /// Iterations of this stage; default `train.max_iterations`.
    #[serde(default)]
    pub max_iterations: Option<usize>,
    /// Dotted key paths into this task config and their values while the stage runs, e.g.
    /// `"env.base" = "fixed"`; tables merge, other values (arrays included) replace.
    #[serde(default)]
    pub overrides: toml::Table,
    /// Reward weights by reward name (its `name`, else its `term`) while the stage runs.
    #[serde(default)]
    pub reward_weights: std::collections::BTreeMap<String, f64>,
    /// The action noise std at the start of the stage (every dimension), the mean kept from
    /// the previous stage's policy or the prior; default: the std that policy ended with (or
    /// the policy config's `init_noise_std` for a first stage).
    #[serde(default)]
    pub noise_std: Option<f64>,
    /// DAgger-MMPPO stage 2: the teacher's LoRA and the imitation loss.
    #[serde(default)]
    pub dagger: DaggerConfig,
    /// Cloning towards the expert action of an observation group (stage 1: the reference
    /// replayed through the PD drives); off unless its weight is set.
    #[serde(default)]
    pub reference_bc: gbc_rl::algorithms::ReferenceBcConfig,
    /// The policy with its reference masked pulled towards its own action with the reference
    /// (command following in the masked-reference mode); off unless its weight is set.
    #[serde(default)]
    pub masked_distill: gbc_rl::algorithms::MaskedDistillConfig,
}

impl TaskConfig {
    /// The typed `[managers]` table, or an error naming `source` and the field.
    pub fn managers(&self, source: &Path) -> Result<ManagersCfg> {
        let table = self.managers.clone().ok_or_else(|| CoreError::Config {
            path: source.to_path_buf(),
            field: "managers".into(),
            message: "the task has no [managers] table".into(),
        })?;
        gbc_managers::term::parse_params(&table, source, "managers")
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TaskSection {
    pub name: String,
    /// "imitation" or "velocity".
    pub kind: String,
    /// A robot under `assets/robots/`, or a path to a `robot.toml`.
    pub robot: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DatasetSection {
    pub path: String,
    #[serde(default = "d_motions")]
    pub motions: String,
}

fn d_motions() -> String {
    "library".into()
}

fn d_iterations() -> usize {
    300
}
fn d_threads() -> i32 {
    2
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainSection {
    pub seed: u64,
    pub profile: String,
    pub stages: Vec<String>,
    /// "cpu", "cuda" or "cuda:N".
    pub device: String,
    /// PPO iterations per stage.
    #[serde(default = "d_iterations")]
    pub max_iterations: usize,
    /// libtorch intra-op threads (fixed, so results do not depend on the machine).
    #[serde(default = "d_threads")]
    pub torch_threads: i32,
}

fn d_class() -> String {
    "mlp".into()
}

/// `[policy]`: which actor-critic (`class`) and the settings of each class.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySection {
    /// "mlp" or "mm_transformer".
    #[serde(default = "d_class")]
    pub class: String,
    #[serde(default)]
    pub mlp: MlpActorCriticConfig,
    #[serde(default)]
    pub mm_transformer: MmTransformerConfig,
}

impl Default for PolicySection {
    fn default() -> Self {
        PolicySection {
            class: d_class(),
            mlp: MlpActorCriticConfig::default(),
            mm_transformer: MmTransformerConfig::default(),
        }
    }
}

impl PolicySection {
    /// The trainer's policy config for `class`, or an error naming `source` and the field.
    pub fn policy_config(&self, source: &Path) -> Result<PolicyConfig> {
        match self.class.as_str() {
            "mlp" => Ok(PolicyConfig::Mlp(self.mlp.clone())),
            "mm_transformer" => Ok(PolicyConfig::MmTransformer(Box::new(
                self.mm_transformer.clone(),
            ))),
            other => Err(CoreError::Config {
                path: source.to_path_buf(),
                field: "policy.class".into(),
                message: format!("unknown class `{other}` (known: mlp, mm_transformer)"),
            }),
        }
    }
}

/// A task config as loaded: the typed form and the merged TOML it came from.
pub struct LoadedTask {
    pub config: TaskConfig,
    pub table: toml::Table,
    pub source: PathBuf,
}

/// Resolves `task=NAME` (a built-in name or a path to a TOML file), merges its parents, applies
/// the overrides and deserializes strictly.
pub fn load_task(cli: &CliArgs, default_task: &str) -> Result<LoadedTask> {
    let name = cli.task.as_deref().unwrap_or(default_task);
    let dir = config_dir();
    let resolve = |n: &str| {
        let p = Path::new(n);
        if p.extension().is_some_and(|e| e == "toml") && p.is_file() {
            return Some(p.to_path_buf());
        }
        Some(dir.join(format!("{n}.toml"))).filter(|p| p.is_file())
    };
    let source = resolve(name).ok_or_else(|| {
        let names = task_names();
        let hint = config::closest(name, names.iter().map(String::as_str))
            .map(|c| format!(" (did you mean `{c}`?)"))
            .unwrap_or_default();
        CoreError::Config {
            path: dir.clone(),
            field: "task".into(),
            message: format!(
                "no task named `{name}`{hint}; known tasks: {}",
                names.join(", ")
            ),
        }
    })?;
    let mut table = config::load_with_inherits(&source, &resolve)?;
    config::apply_overrides(&mut table, &cli.overrides)?;
    if apply_profile(&mut table, &source)? {
        // The command line wins over the profile.
        config::apply_overrides(&mut table, &cli.overrides)?;
    }
    let config: TaskConfig = config::from_table(table.clone(), &source)?;
    Ok(LoadedTask {
        config,
        table,
        source,
    })
}

/// Applies `[profiles.<train.profile>]` to `table`; true when it changed anything. A profile
/// the config does not define is an error naming the ones it does.
fn apply_profile(table: &mut toml::Table, source: &Path) -> Result<bool> {
    let name = table
        .get("train")
        .and_then(|t| t.get("profile"))
        .and_then(|p| p.as_str())
        .unwrap_or_default()
        .to_string();
    // Applied once: the merged config a run saves has the profile's values, not the tables
    // (loading it again must not apply them over the command line's).
    let Some(toml::Value::Table(profiles)) = table.remove("profiles") else {
        return Ok(false);
    };
    let err = |field: String, message: String| CoreError::Config {
        path: source.to_path_buf(),
        field,
        message,
    };
    let keys = match profiles.get(&name) {
        Some(toml::Value::Table(t)) => t.clone(),
        Some(_) => {
            return Err(err(
                format!("profiles.{name}"),
                "must be a table of key paths".into(),
            ));
        }
        None => {
            let names: Vec<&str> = profiles.keys().map(String::as_str).collect();
            let hint = config::closest(&name, names.iter().copied())
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            return Err(err(
                "train.profile".into(),
                format!(
                    "no profile `{name}`{hint}; the config defines {}",
                    names.join(", ")
                ),
            ));
        }
    };
    for (key, value) in &keys {
        let raw = format!("profiles.{name}.\"{key}\"");
        if value.is_table() {
            return Err(err(
                raw,
                "a profile maps key paths to values (`\"env.num_envs\" = 4096`), not tables".into(),
            ));
        }
        set_key_path(table, key, value, raw, source)?;
    }
    Ok(!keys.is_empty())
}

/// Sets the dotted key path `key` of `table` to `value` (a stage's `overrides`, a profile's
/// keys); errors name `raw` in `source`.
fn set_key_path(
    table: &mut toml::Table,
    key: &str,
    value: &toml::Value,
    raw: String,
    source: &Path,
) -> Result<()> {
    let err = |message: String| CoreError::Config {
        path: source.to_path_buf(),
        field: raw.clone(),
        message,
    };
    let path: Vec<String> = key.split('.').map(str::to_string).collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(err("empty segment in the key path".into()));
    }
    config::Override {
        path,
        value: value.clone(),
        raw: raw.clone(),
    }
    .apply(table)
    .map_err(|e| err(e.to_string()))
}

/// The config a stage runs with: the task's merged table with the stage's `overrides` and
/// `reward_weights` applied, deserialized again (so an override is checked like any key).
pub fn stage_task(task: &LoadedTask, stage: &str) -> Result<LoadedTask> {
    let Some(sec) = task.config.stage.get(stage) else {
        return Ok(LoadedTask {
            config: task.config.clone(),
            table: task.table.clone(),
            source: task.source.clone(),
        });
    };
    let err = |field: String, message: String| CoreError::Config {
        path: task.source.clone(),
        field,
        message,
    };
    let mut table = task.table.clone();
    for (key, value) in &sec.overrides {
        let raw = format!("stage.{stage}.overrides.\"{key}\"");
        set_key_path(&mut table, key, value, raw, &task.source)?;
    }
    if !sec.reward_weights.is_empty() {
        let rewards = table
            .get_mut("managers")
            .and_then(|m| m.as_table_mut())
            .and_then(|m| m.get_mut("rewards"))
            .and_then(|r| r.as_array_mut())
            .ok_or_else(|| {
                err(
                    format!("stage.{stage}.reward_weights"),
                    "the task has no managers.rewards".into(),
                )
            })?;
        for (name, w) in &sec.reward_weights {
            let mut found = false;
            for r in rewards.iter_mut().filter_map(|r| r.as_table_mut()) {
                let n = r
                    .get("name")
                    .or_else(|| r.get("term"))
                    .and_then(|v| v.as_str())
                    .unwrap_or_default();
                if n == name {
                    r.insert("weight".into(), toml::Value::Float(*w));
                    found = true;
                }
            }
            if !found {
                let names: Vec<String> = rewards
                    .iter()
                    .filter_map(|r| r.as_table())
                    .filter_map(|r| r.get("name").or_else(|| r.get("term")))
                    .filter_map(|v| v.as_str().map(str::to_string))
                    .collect();
                let hint = config::closest(name, names.iter().map(String::as_str))
                    .map(|c| format!(" (did you mean `{c}`?)"))
                    .unwrap_or_default();
                return Err(err(
                    format!("stage.{stage}.reward_weights.{name}"),
                    format!("no reward named `{name}`{hint}"),
                ));
            }
        }
    }
    let config: TaskConfig = config::from_table(table.clone(), &task.source)?;
    Ok(LoadedTask {
        config,
        table,
        source: task.source.clone(),
    })
}

/// Checks `train.stages` (known names, `[stage.X]` tables only for listed stages).
pub fn check_stages(task: &LoadedTask) -> Result<()> {
    let err = |field: String, message: String| CoreError::Config {
        path: task.source.clone(),
        field,
        message,
    };
    let stages = &task.config.train.stages;
    if stages.is_empty() {
        return Err(err(
            "train.stages".into(),
            "needs at least one stage".into(),
        ));
    }
    for s in stages {
        if !STAGES.contains(&s.as_str()) {
            let hint = config::closest(s, STAGES)
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            return Err(err(
                "train.stages".into(),
                format!("unknown stage `{s}`{hint}; known: {}", STAGES.join(", ")),
            ));
        }
    }
    for name in task.config.stage.keys() {
        if !STAGES.contains(&name.as_str()) {
            let hint = config::closest(name, STAGES)
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            return Err(err(format!("stage.{name}"), format!("unknown stage{hint}")));
        }
    }
    Ok(())
}

/// `assets/robots/NAME/robot.toml` for a robot name, or the path itself.
pub fn robot_toml(robot: &str) -> PathBuf {
    let p = Path::new(robot);
    if p.extension().is_some_and(|e| e == "toml") {
        p.to_path_buf()
    } else {
        assets_dir().join("robots").join(robot).join("robot.toml")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cli(args: &[&str]) -> CliArgs {
        CliArgs::parse(args.iter().map(|s| s.to_string())).unwrap()
    }

    #[test]
    fn every_builtin_task_loads() {
        let names = task_names();
        assert!(names.contains(&"h1_2_imitate".to_string()), "{names:?}");
        for n in names {
            let t = load_task(&cli(&[&format!("task={n}")]), "x").unwrap();
            assert_eq!(t.config.task.name, n);
        }
    }

    #[test]
    fn inherits_and_overrides() {
        let t = load_task(&cli(&["train.seed=7"]), "h1_2_imitate").unwrap();
        assert_eq!(t.config.train.seed, 7);
        assert_eq!(t.config.task.kind, "imitation");
        assert_eq!(
            t.config.train.stages,
            vec!["dagger_stage1", "dagger_stage2"]
        );
        // Stage 1 runs in the fixed-base world without ground, with its reward weights.
        let s1 = stage_task(&t, "dagger_stage1").unwrap();
        assert_eq!(s1.config.env.base, gbc_envs::env::BaseKind::Fixed);
        assert!(!s1.config.env.ground);
        assert_eq!(s1.config.train.seed, 7);
        let m = s1.config.managers(&s1.source).unwrap();
        let w = |cfg: &gbc_managers::ManagersCfg, n: &str| {
            cfg.rewards
                .iter()
                .find(|r| r.name.as_deref().unwrap_or(&r.term) == n)
                .map(|r| r.weight)
        };
        assert_eq!(w(&m, "tracking_lin_vel"), Some(0.0));
        assert_eq!(m.terminations.len(), 1);
        assert!(m.reference.as_ref().unwrap().base_state_from_reference);
        // Stage 2 is the task itself.
        let s2 = stage_task(&t, "dagger_stage2").unwrap();
        assert_eq!(s2.config.env.base, gbc_envs::env::BaseKind::Floating);
        let m2 = s2.config.managers(&s2.source).unwrap();
        assert_eq!(w(&m2, "tracking_lin_vel"), Some(1.0));
    }

    #[test]
    fn the_full_profile_scales_up_and_the_command_line_wins() {
        let t = load_task(&cli(&["task=h1_2_imitate", "train.profile=full"]), "x").unwrap();
        let c = &t.config;
        assert_eq!(c.env.num_envs, 4096);
        assert_eq!(c.train.device, "cuda");
        assert_eq!(c.policy.class, "mm_transformer");
        assert_eq!(c.stage["dagger_stage2"].max_iterations, Some(3000));
        // The profile as written is the file; an explicit key beats the profile.
        let t = load_task(
            &cli(&[
                "task=h1_2_imitate",
                "train.profile=full",
                "env.num_envs=256",
            ]),
            "x",
        )
        .unwrap();
        assert_eq!(t.config.env.num_envs, 256);
        let cpu = load_task(&cli(&["task=h1_2_imitate"]), "x").unwrap();
        assert_eq!(
            (cpu.config.env.num_envs, cpu.config.train.device.as_str()),
            (64, "cpu")
        );
        let v = load_task(&cli(&["task=h1_2_velocity", "train.profile=full"]), "x").unwrap();
        assert_eq!(
            (v.config.env.num_envs, v.config.train.max_iterations),
            (4096, 3000)
        );
        let Err(e) = load_task(&cli(&["task=h1_2_imitate", "train.profile=fulll"]), "x") else {
            panic!("an unknown profile loaded");
        };
        let e = e.to_string();
        assert!(
            e.contains("train.profile") && e.contains("did you mean `full`"),
            "{e}"
        );
    }

    /// The two-hour walking recipe is one profile of the H1-2 task; G1 does not define it and
    /// says so.
    #[test]
    fn the_walking_profile_is_the_long_run_recipe() {
        let t = load_task(&cli(&["task=h1_2_imitate", "train.profile=cpu2_walk"]), "x").unwrap();
        let c = &t.config;
        assert_eq!(c.env.backend, gbc_envs::env::BackendKind::Mujoco);
        assert_eq!((c.env.num_envs, c.train.torch_threads), (256, 2));
        assert_eq!(c.policy.mlp.actor_hidden_dims, vec![128, 128, 128]);
        assert_eq!(c.policy.mlp.critic_hidden_dims, vec![128, 128, 128]);
        assert_eq!(c.stage["dagger_stage2"].max_iterations, Some(5400));
        assert_eq!(
            crate::dataset_dir(&t).unwrap(),
            std::path::PathBuf::from("datasets/h1_2_walk")
        );
        let motions = &c.dataset.as_ref().unwrap().motions;
        assert!(motions.starts_with("library:walk,"), "{motions}");
        let Err(e) = load_task(&cli(&["task=g1_imitate", "train.profile=cpu2_walk"]), "x") else {
            panic!("g1_imitate has no walking profile");
        };
        assert!(e.to_string().contains("train.profile"), "{e}");
    }

    #[test]
    fn bad_stage_settings_are_explained() {
        let t = load_task(&cli(&["train.stages=[\"dagger_stage3\"]"]), "h1_2_imitate").unwrap();
        let e = check_stages(&t).unwrap_err().to_string();
        assert!(
            e.contains("did you mean `dagger_stage1`?")
                || e.contains("did you mean `dagger_stage2`?"),
            "{e}"
        );
        let t = load_task(
            &cli(&["stage.dagger_stage1.reward_weights.tracking_joint_poss=1.0"]),
            "h1_2_imitate",
        )
        .unwrap();
        let e = stage_task(&t, "dagger_stage1").err().unwrap().to_string();
        assert!(e.contains("did you mean `tracking_joint_pos`?"), "{e}");
        let t = load_task(
            &cli(&["stage.dagger_stage1.overrides.\"env.bse\"=\"fixed\""]),
            "h1_2_imitate",
        )
        .unwrap();
        let e = stage_task(&t, "dagger_stage1").err().unwrap().to_string();
        assert!(e.contains("bse"), "{e}");
    }

    #[test]
    fn unknown_task_and_key_are_explained() {
        let e = load_task(&cli(&["task=h1_2_imitat"]), "x")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("did you mean `h1_2_imitate`?"), "{e}");
        let e = load_task(&cli(&["train.sed=1"]), "h1_2_imitate")
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("train") && e.contains("did you mean `seed`?"),
            "{e}"
        );
    }
}
