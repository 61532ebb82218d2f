//! Black-box tests of the `train` binary's command line.

use std::process::Command;

mod common;

fn train(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .output()
        .expect("run train")
}

#[test]
fn saves_the_merged_config_with_overrides() {
    let dir = tempfile::tempdir().unwrap();
    let runs = format!("runs_dir={}", dir.path().display());
    let out = train(&[
        "task=h1_2_velocity",
        "train.seed=7",
        "env.num_envs=4",
        "train.max_iterations=2",
        "runner.num_steps_per_env=8",
        "algorithm.num_mini_batches=2",
        &runs,
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("seed = 7"), "{stdout}");
    assert!(stdout.contains("ppo: 2 iterations"), "{stdout}");
    assert!(stdout.contains("play it: cargo run"), "{stdout}");
    let task_dir = dir.path().join("h1_2_velocity");
    let run = std::fs::read_dir(&task_dir)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let saved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    let table: toml::Table = saved.parse().unwrap();
    assert_eq!(table["train"]["seed"].as_integer(), Some(7));
    assert_eq!(table["task"]["robot"].as_str(), Some("h1_2"));
    // What a run leaves behind: the training log with one row per iteration, TensorBoard
    // events, the final checkpoint and the learning curve.
    let csv = std::fs::read_to_string(run.join("progress.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(
        csv.lines()
            .next()
            .unwrap()
            .contains("Episode_Reward/track_lin_vel_xy_exp"),
        "{csv}"
    );
    let names: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for want in [
        "learning_curve.png",
        "rewards.png",
        "model_2.safetensors",
        "policy.pt",
        "policy.json",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    assert!(
        names.iter().any(|n| n.starts_with("events.out.tfevents")),
        "{names:?}"
    );
    let png = std::fs::read(run.join("learning_curve.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn bad_key_and_bad_task_are_explained() {
    let dir = tempfile::tempdir().unwrap();
    let runs = format!("runs_dir={}", dir.path().display());
    let out = train(&["task=h1_2_imitate", "train.sed=7", &runs]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("h1_2_imitate.toml") && err.contains("did you mean `seed`?"),
        "{err}"
    );
    let out = train(&["task=g1_imitat", &runs]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("did you mean `g1_imitate`?"), "{err}");
    // Nothing was written for the failed runs.
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

/// `train compare=` draws runs side by side from their progress.csv, and its bad arguments
/// are explained before anything is written.
#[test]
fn compare_draws_runs_on_one_figure() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = vec![];
    for (name, len) in [("a", "10"), ("b", "20")] {
        let d = dir.path().join(name);
        std::fs::create_dir(&d).unwrap();
        let csv = format!("iteration,Train/mean_episode_length\n1,{len}\n2,{len}\n");
        std::fs::write(d.join("progress.csv"), csv).unwrap();
        runs.push(d.display().to_string());
    }
    let cmp = format!("compare={}", runs.join(","));
    let png = dir.path().join("cmp.png");
    let out_arg = format!("out={}", png.display());
    let out = train(&[&cmp, "labels=A,B"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("out=FILE.png"),
        "{err}"
    );
    let out = train(&[&cmp, &out_arg, "labels=A"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("1 labels for 2 runs"), "{err}");
    let out = train(&[&cmp, &out_arg, "columns=Train/mean_episode_lengt"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("did you mean `Train/mean_episode_length`"),
        "{err}"
    );
    assert!(!png.exists());
    let out = train(&[&cmp, &out_arg, "labels=A,B", "smooth=2", "title=t"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
}

/// The default imitation task trains on a dataset (here a small one the test writes) and logs
/// the imitation terms and the curriculum levels (with the symmetry loss, symmetric data
/// augmentation and AMP on).
#[test]
fn imitation_task_trains_on_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, &data, 2, 3.0);
    let runs = format!("runs_dir={}", dir.path().join("runs").display());
    let ds = format!("dataset.path=\"{}\"", data.display());
    let args = [
        "task=h1_2_imitate",
        "env.num_envs=4",
        "stage.dagger_stage1.max_iterations=2",
        "stage.dagger_stage2.max_iterations=2",
        "algorithm.symmetry_loss_coef=0.1",
        "algorithm.symmetry_data_augmentation=true",
        "algorithm.amp.reward_scale=0.02",
        "runner.num_steps_per_env=8",
        "algorithm.num_mini_batches=2",
        "runner.save_interval=1",
        "runner.keep_episodes=2",
    ];
    let out = train(&[args.as_slice(), &[&ds, &runs]].concat());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // DAgger-MMPPO: stage 1 in the fixed-base world, then stage 2 with the teacher.
    assert!(
        stdout
            .contains("stage 1/2: `dagger_stage1`, 2 iterations, 4 envs (Fixed base, ground off)"),
        "{stdout}"
    );
    assert!(stdout.contains("dagger_stage2: 2 iterations"), "{stdout}");
    let run = std::fs::read_dir(dir.path().join("runs/h1_2_imitate"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    for (stage, extra) in [
        (
            "1_dagger_stage1",
            Some("Loss/reference_bc/reference_bc_mse"),
        ),
        ("2_dagger_stage2", Some("Loss/dagger/imitation_nll")),
    ] {
        let d = run.join(stage);
        let csv = std::fs::read_to_string(d.join("progress.csv")).unwrap();
        assert_eq!(csv.lines().count(), 3, "{csv}");
        let header = csv.lines().next().unwrap();
        for col in [
            "Episode_Reward/tracking_joint_pos",
            "Curriculum/sigma_joint_pos",
            "Curriculum/toddler",
            "Metrics/joint_pos_index",
            "Loss/symmetry/mirror_loss",
            "Loss/amp/loss",
            "AMP/style_reward",
        ]
        .into_iter()
        .chain(extra)
        {
            assert!(header.contains(col), "{stage}: {col} not in {header}");
        }
        for png in ["learning_curve.png", "rewards.png", "curriculum.png"] {
            let bytes = std::fs::read(d.join(png)).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{stage}/{png}");
        }
        assert!(d.join("model_2.safetensors").is_file(), "{stage}");
    }
    // `resume=` from stage 2's first checkpoint skips stage 1 and continues exactly: its one
    // remaining iteration logs what the uninterrupted run logged (all but the timings), with
    // the teacher, AMP, the symmetry loss and the episodes in flight restored.
    let again = format!("runs_dir={}", dir.path().join("resumed").display());
    let from = format!(
        "resume={}",
        run.join("2_dagger_stage2/model_1.safetensors").display()
    );
    let out = train(&[args.as_slice(), &[&ds, &again, &from]].concat());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("at iteration 1: 1 iterations to go") && !stdout.contains("stage 1/2"),
        "{stdout}"
    );
    let rerun = std::fs::read_dir(dir.path().join("resumed/h1_2_imitate"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let rows = |p: std::path::PathBuf| -> Vec<Vec<(String, String)>> {
        let csv = std::fs::read_to_string(p).unwrap();
        let mut lines = csv.lines();
        let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        lines
            .map(|l| {
                header
                    .iter()
                    .cloned()
                    .zip(l.split(',').map(String::from))
                    .filter(|(h, _)| !h.starts_with("Perf/"))
                    .collect()
            })
            .collect()
    };
    let original = rows(run.join("2_dagger_stage2/progress.csv"));
    let resumed = rows(rerun.join("2_dagger_stage2/progress.csv"));
    assert_eq!(resumed.len(), 1);
    assert_eq!(resumed[0], original[1], "the resumed iteration differs");

    // The exported actor loads in libtorch and maps an observation batch to actions.
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("policy.json")).unwrap()).unwrap();
    let module = tch::CModule::load(run.join("policy.pt")).unwrap();
    let obs_dim = spec["groups"][0][1].as_i64().unwrap();
    let ref_dim = spec["reference_dim"].as_i64().unwrap();
    let b = 3;
    let out = module
        .forward_ts(&[
            tch::Tensor::zeros([b, obs_dim], (tch::Kind::Float, tch::Device::Cpu)),
            tch::Tensor::zeros([b, ref_dim], (tch::Kind::Float, tch::Device::Cpu)),
            tch::Tensor::from_slice(&[true, false, true]),
        ])
        .unwrap();
    assert_eq!(out.size(), [b, spec["num_actions"].as_i64().unwrap()]);

    // The stage-2 checkpoint carries the AMP discriminator: play scores the played motion;
    // `judge=` scores with another checkpoint's discriminator instead.
    let play = |policy: &std::path::Path, judge: Option<&std::path::Path>| {
        let mut args = vec![
            format!("checkpoint={}", policy.display()),
            "episodes=2".into(),
            "managers.episode_length_s=0.5".into(),
        ];
        args.extend(judge.map(|j| format!("judge={}", j.display())));
        std::process::Command::new(env!("CARGO_BIN_EXE_play"))
            .args(args)
            .output()
            .unwrap()
    };
    let json_of = |out: &std::process::Output| {
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let line = stdout.lines().rev().find(|l| l.starts_with('{')).unwrap();
        serde_json::from_str::<serde_json::Value>(line).unwrap()
    };
    let similarity = |j: &serde_json::Value| {
        j["backends"]["rapier"]["metrics"]["amp_similarity"]
            .as_f64()
            .unwrap_or_else(|| panic!("no amp_similarity in {j}"))
    };
    let ck = run.join("2_dagger_stage2/model_2.safetensors");
    let sim = similarity(&json_of(&play(&ck, None)));
    assert!((0.0..=1.0).contains(&sim), "{sim}");

    // Judged by itself, the same score; the stage-1 policy judged by the stage-2
    // discriminator gets a score too.
    let j = json_of(&play(&ck, Some(&ck)));
    assert_eq!(j["judge"].as_str(), Some(ck.display().to_string().as_str()));
    assert_eq!(similarity(&j), sim, "{j}");
    let stage1 = run.join("1_dagger_stage1/model_2.safetensors");
    let s1 = similarity(&json_of(&play(&stage1, Some(&ck))));
    assert!((0.0..=1.0).contains(&s1), "{s1}");
    let missing = run.join("no_such_judge.safetensors");
    let out = play(&ck, Some(&missing));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("judge="), "{err}");
    assert!(err.contains("no_such_judge.safetensors"), "{err}");
}

/// `train.profile=full` (the paper's scale) trains the MMTransformer through both DAgger
/// stages; here shrunk back by explicit keys, which win over the profile.
#[test]
fn the_full_profile_trains_the_mm_transformer() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, &data, 2, 2.0);
    let runs = format!("runs_dir={}", dir.path().join("runs").display());
    let ds = format!("dataset.path=\"{}\"", data.display());
    let out = train(&[
        "task=h1_2_imitate",
        "train.profile=full",
        "train.device=cpu",
        "env.num_envs=4",
        "stage.dagger_stage1.max_iterations=1",
        "stage.dagger_stage2.max_iterations=1",
        "runner.num_steps_per_env=8",
        "algorithm.num_mini_batches=2",
        &ds,
        &runs,
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("class = \"mm_transformer\""), "{stdout}");
    assert!(stdout.contains("dagger_stage2: 1 iterations"), "{stdout}");
}
