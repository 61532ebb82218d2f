//! The README's "Quick start" holds exactly two commands (train the default task, run the test
//! suite), and CI runs that very test command.

use std::path::Path;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn quick_start_commands() -> Vec<String> {
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let section = readme
        .split("## Quick start")
        .nth(1)
        .expect("a Quick start section");
    let block = section.split("```sh").nth(1).expect("a sh code block");
    let block = block.split("```").next().expect("a closed code block");
    block
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(String::from)
        .collect()
}

#[test]
fn quick_start_has_train_then_test() {
    let cmds = quick_start_commands();
    assert_eq!(cmds.len(), 2, "{cmds:?}");
    assert!(
        cmds[0].contains("train") && cmds[0].contains("task=h1_2_imitate"),
        "{cmds:?}"
    );
    assert!(cmds[1].contains("test"), "{cmds:?}");
}

#[test]
fn ci_runs_the_readme_test_command() {
    let cmds = quick_start_commands();
    let ci = std::fs::read_to_string(root().join(".ci/run")).expect(".ci/run");
    assert!(
        ci.lines().any(|l| l.trim() == cmds[1]),
        "CI does not run `{}`",
        cmds[1]
    );
}

#[test]
fn cargo_alias_exists_for_the_commands() {
    let cfg =
        std::fs::read_to_string(root().join(".cargo/config.toml")).expect(".cargo/config.toml");
    assert!(
        cfg.contains("gbc = \"run --quiet --release --package xtask --\""),
        "{cfg}"
    );
}
