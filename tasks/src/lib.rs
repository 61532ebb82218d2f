//! GBC tasks: each task is a Rust module implementing the manager traits plus a TOML config
//! under `tasks/configs/` (selected with `task=NAME`), and the user-facing binaries `train` and
//! `play`.
//!
//! [`build_env`] turns a loaded task into the [`ManagerBasedRlEnv`] the trainer consumes;
//! [`registry`] is the built-in terms plus this crate's own ([`terms`]).

pub mod config;
pub mod report;
pub mod terms;

use gbc_core::robot::Robot;
use gbc_envs::env::ManagerBasedRlEnv;
use gbc_managers::TermRegistry;
use tch::Device;

use crate::config::LoadedTask;

/// Every term a task config may name: the built-ins of `gbc-managers` and those of [`terms`].
pub fn registry() -> TermRegistry {
    let mut r = TermRegistry::with_builtins();
    terms::register(&mut r);
    r
}

/// The task's device: `cpu`, `cuda` or `cuda:N`.
pub fn device(name: &str) -> gbc_core::Result<Device> {
    let bad = |m: String| gbc_core::CoreError::Invalid {
        context: "train.device".into(),
        message: m,
    };
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" => Ok(Device::cuda_if_available()),
        s => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) if tch::Cuda::is_available() => Ok(Device::Cuda(i)),
            Some(Ok(_)) => Err(bad(format!("`{s}`: libtorch sees no CUDA device"))),
            _ => Err(bad(format!("`{s}`: expected cpu, cuda or cuda:N"))),
        },
    }
}

/// Builds the environment of `task` for `robot`.
pub fn build_env(task: &LoadedTask, robot: &Robot) -> gbc_core::Result<ManagerBasedRlEnv> {
    let managers = task.config.managers(&task.source)?;
    ManagerBasedRlEnv::new(
        robot,
        &task.config.env,
        &managers,
        &registry(),
        task.config.train.seed,
        device(&task.config.train.device)?,
        &task.source,
    )
}
