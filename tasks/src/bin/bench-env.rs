//! `cargo run --release --bin bench-env -- [task=h1_2_velocity] [env.num_envs=1024] [steps=200]`
//!
//! The whole environment loop (managers + physics) with random actions: control steps per
//! second over all envs, and the share of the step spent outside the physics (goal < 10%).
//! Prints one JSON line per figure.

use std::time::Instant;

use gbc_core::config::CliArgs;
use gbc_core::robot::description::load_robot;
use gbc_core::vec_env::VecEnv;
use tasks::config::{load_task, robot_toml};
use tch::{Device, Kind, Tensor};

fn main() -> anyhow::Result<()> {
    gbc_core::runtime::ensure_passive_omp();
    gbc_core::runtime::tune_allocator();
    gbc_core::logging::init_logging();
    let mut cli = CliArgs::parse(std::env::args().skip(1))?;
    let steps = cli
        .take("steps")
        .and_then(|v| v.as_integer())
        .unwrap_or(200) as usize;
    // Default size of the figure; a user's `env.num_envs=` comes later and wins.
    cli.overrides
        .insert(0, gbc_core::config::Override::parse("env.num_envs=1024")?);
    let task = load_task(&cli, "h1_2_velocity")?;
    let robot = load_robot(&robot_toml(&task.config.task.robot))?;
    let mut env = tasks::build_env(&task, &robot)?;
    let (n, a) = (env.num_envs() as i64, env.num_actions() as i64);
    tch::manual_seed(0);
    env.reset()?;
    // Warm-up: the first steps include the first resets and page faults.
    for _ in 0..10 {
        env.step(&(Tensor::randn([n, a], (Kind::Float, Device::Cpu)) * 0.3))?;
    }
    env.reset_timers();
    let bar = gbc_core::logging::progress_bar(steps as u64, "bench-env");
    let mut actions_s = 0.0;
    let t0 = Instant::now();
    for _ in 0..steps {
        let ta = Instant::now();
        let act = Tensor::randn([n, a], (Kind::Float, Device::Cpu)) * 0.3;
        actions_s += ta.elapsed().as_secs_f64();
        env.step(&act)?;
        bar.inc(1);
    }
    let wall = t0.elapsed().as_secs_f64() - actions_s;
    bar.finish_and_clear();
    let t = env.timers();
    let total = t.total.as_secs_f64();
    let physics = t.physics.as_secs_f64();
    let emit = |figure: &str, value: f64, unit: &str| {
        println!(
            "{{\"bench\": \"env\", \"figure\": \"{figure}\", \"value\": {value:.6}, \"unit\": \"{unit}\", \"task\": \"{}\", \"num_envs\": {n}, \"backend\": \"{:?}\"}}",
            task.config.task.name, task.config.env.backend
        )
    };
    emit(
        "control_steps_per_s",
        (steps as f64 * n as f64) / wall,
        "env_steps/s",
    );
    emit("manager_time_share", (total - physics) / total, "fraction");
    emit("physics_ms_per_step", 1e3 * physics / steps as f64, "ms");
    emit("env_ms_per_step", 1e3 * total / steps as f64, "ms");
    // The physics timer wraps exactly the backend's batched step (all worlds, decimation
    // substeps, state written to the components), i.e. bare stepping of the same worlds; the
    // rest of the env step is this framework's overhead around it.
    let peer = match task.config.env.backend {
        gbc_envs::env::BackendKind::Mujoco => "overhead_vs_bare_mujoco",
        gbc_envs::env::BackendKind::Rapier => "overhead_vs_bare_rapier",
    };
    emit(peer, total / physics - 1.0, "fraction");
    Ok(())
}
