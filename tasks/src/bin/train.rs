//! `cargo run --release --bin train -- task=h1_2_imitate [key.path=value ...]`
//!
//! Loads the task config (printing the merged result and saving it in the run folder), loads
//! the robot, builds the manager-based environment and trains the policy with PPO, writing
//! progress.csv, TensorBoard events, checkpoints and a learning-curve PNG into the run folder.

use gbc_core::config::CliArgs;
use gbc_core::robot::description::load_robot;
use gbc_core::vec_env::VecEnv;
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use tasks::config::{load_task, robot_toml};

fn main() -> ExitCode {
    gbc_core::runtime::ensure_passive_omp();
    gbc_core::logging::init_logging();
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let mut cli = CliArgs::parse(std::env::args().skip(1))?;
    let runs_root = cli
        .take("runs_dir")
        .and_then(|v| v.as_str().map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("runs"));
    if let Some(extra) = cli.positional.first() {
        anyhow::bail!("unexpected argument `{extra}`: arguments are task=NAME and key.path=value");
    }
    let task = load_task(&cli, "h1_2_imitate")?;
    let merged = gbc_core::config::to_toml_string(&task.table);
    let run_dir = runs_root
        .join(&task.config.task.name)
        .join(gbc_core::io::timestamp());
    gbc_core::io::atomic_write(&run_dir.join("config.toml"), merged.as_bytes())?;
    println!(
        "# merged config of task `{}` (from {})\n{merged}",
        task.config.task.name,
        task.source.display()
    );
    tracing::info!(run_dir = %run_dir.display(), "run folder");

    let robot_path = robot_toml(&task.config.task.robot);
    let robot = load_robot(&robot_path)?;
    tracing::info!(
        robot = %robot.desc.name,
        dofs = robot.model.num_dofs(),
        links = robot.model.links.len(),
        mass_kg = format!("{:.2}", robot.model.total_mass()),
        "robot loaded from {}",
        robot_path.display()
    );

    let cfg = &task.config;
    let device = tasks::device(&cfg.train.device)?;
    if device != tch::Device::Cpu {
        tracing::warn!(
            "device {:?}: the env tensors go there; the trainer's storage is on the CPU",
            device
        );
    }
    gbc_rl::runners::seed_torch(cfg.train.seed, cfg.train.torch_threads);
    if let Some(dir) = tasks::ensure_dataset(&task, &robot)? {
        println!("reference dataset built in {}", dir.display());
    }
    let t0 = std::time::Instant::now();
    let env = tasks::build_env(&task, &robot)?;
    tracing::info!(
        num_envs = cfg.env.num_envs,
        backend = ?cfg.env.backend,
        obs = ?env.observation_spec(),
        actions = env.num_actions(),
        "environment built in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    for stage in &cfg.train.stages {
        match stage.as_str() {
            "ppo" => {}
            "dagger_stage1" | "dagger_stage2" => anyhow::bail!(
                "{}: train.stages: `{stage}` (DAgger-MMPPO) is not implemented yet (issue #8); \
                 use train.stages=[\"ppo\"]",
                task.source.display()
            ),
            other => anyhow::bail!(
                "{}: train.stages: unknown stage `{other}` (known: ppo)",
                task.source.display()
            ),
        }
    }
    let spec = env.observation_spec();
    let policy = gbc_rl::modules::factory::build_policy(
        &cfg.policy.policy_config(&task.source)?,
        &spec,
        env.num_actions(),
        cfg.train.seed,
    )?;
    tracing::info!(class = %cfg.policy.class, "policy built");
    let runner_cfg = RunnerConfig {
        log_dir: Some(run_dir.clone()),
        seed: cfg.train.seed,
        ..cfg.runner.clone()
    };
    let mut runner = OnPolicyRunner::new(env, policy, cfg.algorithm.clone(), runner_cfg)?;
    let stats = runner.learn(cfg.train.max_iterations)?;
    let col = |f: &dyn Fn(&gbc_rl::runners::IterationStats) -> f64| -> Vec<f64> {
        stats.iter().map(f).collect()
    };
    let curves = [
        (
            "mean episode return",
            col(&|s| s.mean_episode_return.unwrap_or(f64::NAN)),
        ),
        (
            "mean episode length (steps)",
            col(&|s| s.mean_episode_length.unwrap_or(f64::NAN)),
        ),
        ("mean step reward", col(&|s| s.mean_step_reward)),
    ];
    let png = run_dir.join("learning_curve.png");
    tasks::report::plot_curves(&png, &format!("{} (PPO)", cfg.task.name), &curves)?;
    let first = stats
        .first()
        .map(|s| s.mean_step_reward)
        .unwrap_or(f64::NAN);
    let last = stats.last().map(|s| s.mean_step_reward).unwrap_or(f64::NAN);
    let len = stats
        .last()
        .and_then(|s| s.mean_episode_length)
        .unwrap_or(f64::NAN);
    println!(
        "\ntrain: {} iterations of PPO on `{}` in {:.0} s; mean step reward {first:.4} -> \
         {last:.4}, mean episode length {len:.0} steps.\nrun folder: {} (config.toml, \
         progress.csv, TensorBoard events, checkpoints, learning_curve.png)",
        stats.len(),
        cfg.task.name,
        t0.elapsed().as_secs_f64(),
        run_dir.display()
    );
    Ok(())
}
