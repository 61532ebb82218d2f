//! `cargo run --release --bin train -- task=h1_2_imitate [key.path=value ...]`
//!
//! Loads the task config (printing the merged result and saving it in the run folder), loads
//! the robot, then runs the stages of the task. Stages whose implementation has not landed yet
//! are reported as missing, with the issue that tracks them, instead of being faked.

use gbc_core::config::CliArgs;
use gbc_core::robot::description::load_robot;
use std::path::PathBuf;
use std::process::ExitCode;
use tasks::config::{load_task, robot_toml};

fn main() -> ExitCode {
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

    // The pipeline of an imitation task, in order, with what exists today.
    let steps: [(&str, bool, &str); 4] = [
        ("robot model + FK", true, "issue #2"),
        (
            "retarget the motion library into a reference dataset",
            false,
            "issues #3, #4",
        ),
        (
            "manager-based environments on rapier",
            false,
            "issues #5, #7",
        ),
        ("DAgger-MMPPO stage 1 then stage 2", false, "issues #8, #9"),
    ];
    let mut missing = Vec::new();
    for (what, done, issue) in steps {
        if done {
            println!("[done]    {what}");
        } else {
            println!("[missing] {what} ({issue})");
            missing.push(what);
        }
    }
    println!(
        "\ntrain: the config and robot of `{}` are valid; {} stage(s) of the pipeline are not \
         implemented yet, so no policy was trained. Run folder: {}",
        task.config.task.name,
        missing.len(),
        run_dir.display()
    );
    Ok(())
}
