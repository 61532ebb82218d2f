//! GBC tasks: each task is a Rust module implementing the manager traits plus a TOML config
//! under `tasks/configs/` (selected with `task=NAME`), and the user-facing binaries `train` and
//! `play`.
//!
//! [`build_env`] turns a loaded task into the [`ManagerBasedRlEnv`] the trainer consumes;
//! [`registry`] is the built-in terms plus this crate's own ([`terms`]).

pub mod config;
pub mod report;
pub mod terms;

use std::path::PathBuf;
use std::sync::Arc;

use gbc_core::reference::ReferenceDataset;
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

/// The task's dataset folder: `dataset.path` with `{robot}` replaced by the robot name.
pub fn dataset_dir(task: &LoadedTask) -> Option<PathBuf> {
    let d = task.config.dataset.as_ref()?;
    Some(PathBuf::from(
        d.path.replace("{robot}", &task.config.task.robot),
    ))
}

/// Loads the task's reference dataset when its managers follow one.
pub fn load_reference(task: &LoadedTask) -> gbc_core::Result<Option<Arc<ReferenceDataset>>> {
    let managers = task.config.managers(&task.source)?;
    if managers.reference.is_none() {
        return Ok(None);
    }
    let dir = dataset_dir(task).ok_or_else(|| gbc_core::CoreError::Config {
        path: task.source.clone(),
        field: "dataset.path".into(),
        message: "the managers have a [managers.reference] section but the task names no dataset"
            .into(),
    })?;
    if !dir.join(gbc_core::reference::MANIFEST_FILE).is_file() {
        return Err(gbc_core::CoreError::Config {
            path: task.source.clone(),
            field: "dataset.path".into(),
            message: format!(
                "no reference dataset at {} (no {}); build it with `cargo run --release --bin \
                 retarget -- robot={} input=library output={}`",
                dir.display(),
                gbc_core::reference::MANIFEST_FILE,
                task.config.task.robot,
                dir.display()
            ),
        });
    }
    let t = std::time::Instant::now();
    let d = ReferenceDataset::load(&dir)?;
    tracing::info!(
        clips = d.clips.len(),
        frames = d.clips.iter().map(|c| c.num_frames).sum::<usize>(),
        "reference dataset {} loaded in {:.2} s",
        dir.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(Some(Arc::new(d)))
}

/// Builds the task's dataset with the retargeting pipeline (calibration and IK network cached
/// under `runs/cache`) when the task follows a reference and the dataset folder has no
/// manifest yet. Returns the folder when something was built.
pub fn ensure_dataset(task: &LoadedTask, robot: &Robot) -> anyhow::Result<Option<PathBuf>> {
    let managers = task.config.managers(&task.source)?;
    let (Some(_), Some(dir)) = (managers.reference.as_ref(), dataset_dir(task)) else {
        return Ok(None);
    };
    if dir.join(gbc_core::reference::MANIFEST_FILE).is_file() {
        return Ok(None);
    }
    let motions = task
        .config
        .dataset
        .as_ref()
        .map(|d| d.motions.clone())
        .unwrap_or_else(|| "library".into());
    tracing::info!(
        "no dataset at {}: retargeting `{motions}` to {} (first run only; calibration and the \
         IK network are cached in runs/cache)",
        dir.display(),
        robot.desc.name
    );
    // One intra-op thread: the IK training's shards and the conversion's clips run on rayon's
    // threads instead, one intra-op thread each, which keeps their results thread-count free.
    let threads = tch::get_num_threads();
    tch::set_num_threads(1);
    let ik = gbc_retarget::ik::train::IkConfig::for_robot(robot);
    let report = gbc_retarget::convert::pipeline::run(&gbc_retarget::convert::pipeline::RunSpec {
        robot,
        calibration: &Default::default(),
        ik: &ik,
        convert: &Default::default(),
        cache: std::path::Path::new("runs/cache"),
        checkpoint: None,
        input: &motions,
        output: &dir,
    });
    tch::set_num_threads(threads);
    let report = report?;
    if report.summary.converted + report.summary.resumed == 0 {
        anyhow::bail!(
            "retargeting `{motions}` produced no clip (see {})",
            dir.join(gbc_retarget::convert::pipeline::REPORT_FILE)
                .display()
        );
    }
    Ok(Some(dir))
}

/// Builds the environment of `task` for `robot` (loading its dataset if it follows one).
pub fn build_env(task: &LoadedTask, robot: &Robot) -> gbc_core::Result<ManagerBasedRlEnv> {
    let reference = load_reference(task)?;
    build_env_with(task, robot, reference)
}

/// [`build_env`] with an already loaded dataset.
pub fn build_env_with(
    task: &LoadedTask,
    robot: &Robot,
    reference: Option<Arc<ReferenceDataset>>,
) -> gbc_core::Result<ManagerBasedRlEnv> {
    let managers = task.config.managers(&task.source)?;
    ManagerBasedRlEnv::new(
        robot,
        &task.config.env,
        &managers,
        &registry(),
        reference,
        task.config.train.seed,
        device(&task.config.train.device)?,
        &task.source,
    )
}
