//! `cargo gbc <command>`: the two-command set-up of the README.
//!
//! Provisions libtorch 2.13.0 (the version tch 0.26 is built against) from the PyPI `torch`
//! wheel into `.libtorch/` and MuJoCo 3.17.0 (for mujoco-rs 7) from the PyPI `mujoco` wheel into
//! `.mujoco/`, idempotently, then hands over to cargo (`test` turns on `gbc-envs/mujoco`). This
//! crate links nothing heavy so that it builds before libtorch or MuJoCo exist.
//!
//! Commands: `setup`, `train [key=value ...]`, `test [cargo test args]`, `run BIN [args]`,
//! `bench NAME [args]`.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

const TORCH_VERSION: &str = "2.13.0";
/// CUDA runtime and CUPTI wheels that `libtorch_cpu.so` links against even without a GPU.
const CPU_EXTRA_WHEELS: &[&str] = &["nvidia-cuda-runtime==13.0.96", "nvidia-cuda-cupti==13.0.85"];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = workspace_root();
    let result = match args.first().map(String::as_str) {
        Some("setup") => provision_libtorch(&root).and_then(|_| provision_mujoco(&root)),
        Some("train") => provision_libtorch(&root)
            .and_then(|_| provision_mujoco(&root))
            .and_then(|_| {
                cargo(
                    &root,
                    &["run", "--release", "--bin", "train", "--"],
                    &args[1..],
                )
            }),
        Some("test") => provision_libtorch(&root)
            .and_then(|_| provision_mujoco(&root))
            .and_then(|_| {
                cargo(
                    &root,
                    &["test", "--workspace", "--features", "gbc-envs/mujoco"],
                    &args[1..],
                )
            }),
        Some("run") if args.len() >= 2 => provision_libtorch(&root)
            .and_then(|_| provision_mujoco(&root))
            .and_then(|_| {
                cargo(
                    &root,
                    &["run", "--release", "--bin", &args[1], "--"],
                    &args[2..],
                )
            }),
        Some("bench") if args.len() >= 2 => provision_libtorch(&root)
            .and_then(|_| provision_mujoco(&root))
            .and_then(|_| {
                let bin = format!("bench-{}", args[1].trim_start_matches("bench-"));
                cargo(
                    &root,
                    &["run", "--release", "--bin", &bin, "--"],
                    &args[2..],
                )
            }),
        _ => {
            eprintln!(
                "usage: cargo gbc <setup | train [key=value ...] | test [args] | run BIN [args] | bench NAME [args]>\n\
                 env: GBC_TORCH_CUDA=1 installs the full CUDA torch wheel (with its nvidia-* dependencies) instead of the CPU subset"
            );
            Err("no command".into())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cargo gbc: {e}");
            ExitCode::FAILURE
        }
    }
}

fn workspace_root() -> PathBuf {
    // CARGO_MANIFEST_DIR is xtask/ at compile time; the workspace is its parent.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn stamp_text() -> String {
    let cuda = std::env::var("GBC_TORCH_CUDA").is_ok_and(|v| v == "1");
    format!("torch=={TORCH_VERSION} cuda={cuda}\n")
}

/// `python -m pip install` into the private folder `target`, quietly, for both wheels.
fn pip_install(python: &str, target: &Path) -> Command {
    let mut cmd = Command::new(python);
    cmd.args([
        "-m",
        "pip",
        "install",
        "--disable-pip-version-check",
        "--quiet",
        "--target",
    ])
    .arg(target)
    // `target` is not the system's site-packages, so pip's warning about running as root does
    // not apply (an environment variable: pips before 22.1, without the option, ignore it).
    .env("PIP_ROOT_USER_ACTION", "ignore");
    cmd
}

/// Installs the torch wheel into `.libtorch/` unless a complete install with the same stamp is
/// already there. The install goes to a temporary folder first and is renamed into place, so an
/// interrupted download never leaves a half-provisioned `.libtorch/`.
fn provision_libtorch(root: &Path) -> Result<(), String> {
    let dest = root.join(".libtorch");
    let stamp = dest.join(".gbc-stamp");
    let want = stamp_text();
    if dest.join("torch/lib/libtorch_cpu.so").is_file()
        && std::fs::read_to_string(&stamp).is_ok_and(|s| s == want)
    {
        return Ok(());
    }
    let python = find_python()
        .ok_or("no python3 found: it is needed once, to fetch the torch wheel with pip")?;
    let tmp = root.join(".libtorch.partial");
    let _ = std::fs::remove_dir_all(&tmp);
    let cuda = want.contains("cuda=true");
    eprintln!(
        "cargo gbc: provisioning libtorch {TORCH_VERSION} ({}) from the PyPI torch wheel into {} (once; ~1.2 GB)",
        if cuda {
            "CUDA, with dependencies"
        } else {
            "CPU subset"
        },
        dest.display()
    );
    let mut cmd = pip_install(&python, &tmp);
    cmd.arg(format!("torch=={TORCH_VERSION}"));
    if !cuda {
        cmd.arg("--no-deps").args(CPU_EXTRA_WHEELS);
    }
    let status = cmd
        .status()
        .map_err(|e| format!("running {python} -m pip: {e}"))?;
    if !status.success() {
        return Err(format!(
            "pip install of torch=={TORCH_VERSION} failed ({status})"
        ));
    }
    if !tmp.join("torch/lib/libtorch_cpu.so").is_file() {
        return Err(format!(
            "{} has no torch/lib/libtorch_cpu.so after pip install",
            tmp.display()
        ));
    }
    std::fs::write(tmp.join(".gbc-stamp"), &want).map_err(|e| e.to_string())?;
    let _ = std::fs::remove_dir_all(&dest);
    std::fs::rename(&tmp, &dest)
        .map_err(|e| format!("moving {} into place: {e}", tmp.display()))?;
    eprintln!(
        "cargo gbc: libtorch ready at {}",
        dest.join("torch").display()
    );
    Ok(())
}

const MUJOCO_VERSION: &str = "3.17.0";

/// Installs the MuJoCo shared library (the version mujoco-rs 7.0.0 is built for) from the PyPI
/// `mujoco` wheel into `.mujoco/`, idempotently, temp folder + rename as for libtorch. Only
/// `libmujoco.so.X` and the C headers are used; no Python is needed afterwards.
///
/// mujoco-rs links `-lmujoco` from `MUJOCO_DYNAMIC_LINK_DIR` (`.cargo/config.toml`:
/// `.mujoco/lib`), which needs an unversioned `libmujoco.so`; the dynamic loader looks for the
/// library's soname (`libmujoco.so.X`) through the rpath that `gbc-core/build.rs` bakes in. Both
/// names are symlinks in `.mujoco/lib/` to the wheel's file.
fn provision_mujoco(root: &Path) -> Result<(), String> {
    let dest = root.join(".mujoco");
    let stamp = dest.join(".gbc-stamp");
    let want = format!("mujoco=={MUJOCO_VERSION}\n");
    if dest.join("lib/libmujoco.so").is_file()
        && std::fs::read_to_string(&stamp).is_ok_and(|s| s == want)
    {
        return Ok(());
    }
    let python = find_python()
        .ok_or("no python3 found: it is needed once, to fetch the mujoco wheel with pip")?;
    let tmp = root.join(".mujoco.partial");
    let _ = std::fs::remove_dir_all(&tmp);
    eprintln!(
        "cargo gbc: provisioning MuJoCo {MUJOCO_VERSION} from the PyPI mujoco wheel into {} (once; ~30 MB)",
        dest.display()
    );
    let status = pip_install(&python, &tmp)
        .arg("--no-deps")
        .arg(format!("mujoco=={MUJOCO_VERSION}"))
        .status()
        .map_err(|e| format!("running {python} -m pip: {e}"))?;
    if !status.success() {
        return Err(format!(
            "pip install of mujoco=={MUJOCO_VERSION} failed ({status})"
        ));
    }
    let so = format!("libmujoco.so.{MUJOCO_VERSION}");
    if !tmp.join("mujoco").join(&so).is_file() {
        return Err(format!(
            "{} has no mujoco/{so} after pip install",
            tmp.display()
        ));
    }
    let lib = tmp.join("lib");
    std::fs::create_dir_all(&lib).map_err(|e| format!("creating {}: {e}", lib.display()))?;
    // Relative links, so that the folder stays valid after the rename below.
    let link = |target: &str, name: &str| {
        std::os::unix::fs::symlink(target, lib.join(name))
            .map_err(|e| format!("linking {}: {e}", lib.join(name).display()))
    };
    link(&format!("../mujoco/{so}"), &so)?;
    link(&so, "libmujoco.so")?;
    std::fs::write(tmp.join(".gbc-stamp"), &want).map_err(|e| e.to_string())?;
    let _ = std::fs::remove_dir_all(&dest);
    std::fs::rename(&tmp, &dest)
        .map_err(|e| format!("moving {} into place: {e}", tmp.display()))?;
    eprintln!("cargo gbc: MuJoCo ready at {}", dest.join("lib").display());
    Ok(())
}

fn find_python() -> Option<String> {
    ["python3", "python"]
        .into_iter()
        .map(String::from)
        .find(|p| {
            Command::new(p)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
}

fn cargo(root: &Path, fixed: &[&str], extra: &[String]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    eprintln!("cargo gbc: cargo {} {}", fixed.join(" "), extra.join(" "));
    let status = Command::new(cargo)
        .current_dir(root)
        .args(fixed)
        .args(extra)
        .status()
        .map_err(|e| format!("running cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("cargo exited with {status}"))
    }
}
