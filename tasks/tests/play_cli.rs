//! Black-box tests of the `play` binary: a tiny run trained by `train`, played back on rapier
//! (and on MuJoCo too with the `mujoco` feature), and the errors for a missing or corrupt
//! checkpoint.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin(name: &str, args: &[&str]) -> Output {
    let exe = match name {
        "train" => env!("CARGO_BIN_EXE_train"),
        _ => env!("CARGO_BIN_EXE_play"),
    };
    Command::new(exe).args(args).output().expect("run binary")
}

fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Trains one PPO iteration on 4 envs and returns the run folder.
fn tiny_run(runs: &Path) -> PathBuf {
    let runs_arg = format!("runs_dir={}", runs.display());
    ok(&bin(
        "train",
        &[
            "task=h1_2_velocity",
            "env.num_envs=4",
            "train.max_iterations=1",
            "runner.num_steps_per_env=8",
            "algorithm.num_mini_batches=2",
            &runs_arg,
        ],
    ));
    std::fs::read_dir(runs.join("h1_2_velocity"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
}

/// Checks one backend's metrics for internal consistency and returns its mean length.
fn check_backend(m: &serde_json::Value, episodes: u64) -> f64 {
    assert_eq!(m["episodes"].as_u64(), Some(episodes), "{m}");
    let max_len = m["max_episode_length"].as_f64().unwrap();
    // episode_length_s = 0.5 at 50 Hz: the time-out is 25 control steps.
    assert_eq!(max_len, 25.0, "{m}");
    let len = m["mean_episode_length"].as_f64().unwrap();
    let success = m["success_rate"].as_f64().unwrap();
    assert!((1.0..=max_len).contains(&len), "{m}");
    assert!((0.0..=1.0).contains(&success), "{m}");
    // Timed-out episodes last exactly the time-out; the others are shorter.
    assert!(len >= success * max_len - 1e-9, "{m}");
    assert!((success < 1.0) || (len == max_len), "{m}");
    assert!((m["mean_episode_length_s"].as_f64().unwrap() - len * 0.02).abs() < 1e-9);
    // The per-term episode rewards (per second of the 0.5 s limit) add up to the return.
    let terms = m["episode_reward"].as_object().unwrap();
    assert!(terms.contains_key("track_lin_vel_xy_exp"), "{m}");
    let sum: f64 = terms.values().map(|v| v.as_f64().unwrap()).sum::<f64>() * 0.5;
    let ret = m["mean_episode_return"].as_f64().unwrap();
    assert!(
        (sum - ret).abs() < 1e-3 * (1.0 + ret.abs()),
        "terms {sum} vs return {ret}"
    );
    // Tracking index = term / |weight| (weight 1 in the task), in [0, 1] for an exp kernel
    // over at most a full-length episode.
    let idx = m["tracking_index"]["track_lin_vel_xy_exp"]
        .as_f64()
        .unwrap();
    assert_eq!(idx, terms["track_lin_vel_xy_exp"].as_f64().unwrap());
    assert!((0.0..=1.0).contains(&idx), "{m}");
    len
}

fn json_line(stdout: &str) -> serde_json::Value {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON line in {stdout}"));
    serde_json::from_str(line).unwrap()
}

#[test]
fn plays_a_trained_run_and_explains_bad_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let ck = run.join("model_1.safetensors");
    let ck_arg = format!("checkpoint={}", ck.display());
    let backend = if cfg!(feature = "mujoco") {
        "backend=both"
    } else {
        "backend=rapier"
    };
    let args = [
        "task=h1_2_velocity",
        ck_arg.as_str(),
        backend,
        "episodes=3",
        "managers.episode_length_s=0.5",
    ];
    let stdout = ok(&bin("play", &args));
    assert!(stdout.contains("mean episode length (steps)"), "{stdout}");
    assert!(stdout.contains("success (time-out) fraction"), "{stdout}");
    let j = json_line(&stdout);
    assert_eq!(j["play"], "h1_2_velocity");
    assert_eq!(j["iteration"].as_u64(), Some(1));
    let rapier_len = check_backend(&j["backends"]["rapier"], 3);
    if cfg!(feature = "mujoco") {
        check_backend(&j["backends"]["mujoco"], 3);
        assert!(
            stdout.lines().next().unwrap().contains("mujoco"),
            "{stdout}"
        );
    } else {
        assert!(j["backends"].get("mujoco").is_none());
    }
    // Deterministic: the same command, the same numbers.
    let again = json_line(&ok(&bin("play", &args)));
    assert_eq!(again, j);
    assert!(rapier_len > 0.0);

    // A checkpoint copied away from its run carries its config: no task= needed, same play.
    let alone = dir.path().join("alone");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(&ck, alone.join("model_1.safetensors")).unwrap();
    let moved = format!("checkpoint={}", alone.join("model_1.safetensors").display());
    let carried = json_line(&ok(&bin(
        "play",
        &[
            &moved,
            backend,
            "episodes=3",
            "managers.episode_length_s=0.5",
        ],
    )));
    assert_eq!(carried["play"], "h1_2_velocity");
    assert_eq!(carried["backends"], j["backends"]);

    // A missing checkpoint names the file.
    let missing = run.join("model_999.safetensors");
    let out = bin(
        "play",
        &[
            "task=h1_2_velocity",
            &format!("checkpoint={}", missing.display()),
        ],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&missing.display().to_string()), "{err}");
    // A corrupt one too (same folder, so the run's config.toml is found).
    let corrupt = run.join("model_7.safetensors");
    std::fs::write(&corrupt, b"not a safetensors file").unwrap();
    let out = bin(
        "play",
        &[
            "task=h1_2_velocity",
            &format!("checkpoint={}", corrupt.display()),
        ],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&corrupt.display().to_string()), "{err}");
    // A checkpoint of another task's run is refused.
    let out = bin("play", &["task=h1_2_imitate", &ck_arg]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("h1_2_velocity"), "{err}");
}

mod common;

/// `policy=reference` replays a dataset through the PD drives: in the welded stage-1 world it
/// tracks the reference joints closely (the ceiling of stage 1), and a checkpoint with it is
/// refused.
#[test]
fn replays_the_reference_through_the_pd_drives() {
    let dir = tempfile::tempdir().unwrap();
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, dir.path(), 2, 2.0);
    let ds = format!("dataset.path=\"{}\"", dir.path().display());
    let args = [
        "task=h1_2_imitate",
        "policy=reference",
        "stage=dagger_stage1",
        "lead_s=0.04",
        "episodes=2",
        "managers.episode_length_s=1.0",
        &ds,
    ];
    let j = json_line(&ok(&bin("play", &args)));
    assert_eq!(j["stage"], "dagger_stage1", "{j}");
    let m = &j["backends"]["rapier"];
    // Welded: nothing falls, every episode reaches the time-out.
    assert_eq!(m["success_rate"].as_f64(), Some(1.0), "{m}");
    let idx = m["metrics"]["joint_pos_index_per_joint"].as_f64().unwrap();
    assert!(idx > 0.9, "PD replay per-joint index {idx}: {m}");
    // The synthetic gait's root walks at 0.4 m/s; the welded robot's root does not move.
    let t = &m["travel"];
    let v_ref = t["reference_speed_m_s"].as_f64().unwrap();
    assert!((0.35..=0.41).contains(&v_ref), "{t}");
    let ratio = t["path_ratio"].as_f64().unwrap();
    assert!((0.0..0.05).contains(&ratio), "{t}");
    let err = t["final_position_error_m"].as_f64().unwrap();
    assert!((0.3..0.45).contains(&err), "{t}");
    // Per clip: the episodes that followed a reference, each a success, under the clip's name.
    let clips = m["clips"].as_object().unwrap();
    let followed: u64 = clips
        .values()
        .map(|c| c["episodes"].as_u64().unwrap())
        .sum();
    assert!((1..=2).contains(&followed), "{m}");
    for (name, c) in clips {
        assert!(name.starts_with("gait_"), "{name}");
        assert_eq!(c["success_rate"].as_f64(), Some(1.0), "{c}");
        assert_eq!(c["mean_episode_length"].as_f64(), Some(50.0), "{c}");
    }
    let out = bin(
        "play",
        &[
            "policy=reference",
            "checkpoint=/nonexistent.safetensors",
            &ds,
        ],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("takes no checkpoint"), "{err}");
}
