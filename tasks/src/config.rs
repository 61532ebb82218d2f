//! Task configs: `tasks/configs/NAME.toml`, with `inherits = "PARENT"` and command-line overrides.

use gbc_core::config::{self, CliArgs};
use gbc_core::{CoreError, Result};
use gbc_envs::env::EnvCfg;
use gbc_managers::ManagersCfg;
use gbc_rl::algorithms::ppo::PpoConfig;
use gbc_rl::modules::actor_critic::MlpActorCriticConfig;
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
    let config: TaskConfig = config::from_table(table.clone(), &source)?;
    Ok(LoadedTask {
        config,
        table,
        source,
    })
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
        assert_eq!(t.config.train.stages, vec!["ppo"]);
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
