//! Black-box tests of the `train` binary's command line.

use std::process::Command;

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
    let out = train(&["task=h1_2_imitate", "train.seed=7", &runs]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("seed = 7"), "{stdout}");
    let task_dir = dir.path().join("h1_2_imitate");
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
