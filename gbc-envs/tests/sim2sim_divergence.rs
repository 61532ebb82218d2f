//! Black-box test of `sim2sim-divergence`: H1-2 standing 1 s then 0.5 s of random targets in
//! rapier and MuJoCo from the same state. While standing, both engines must agree on the root
//! to a few millimetres (both hold the same static pose on the same flat ground); under random
//! targets the gap must stay finite and grow.
#![cfg(feature = "mujoco")]

use std::collections::BTreeMap;
use std::process::Command;

/// `figure -> [(t, value)]` from the JSON lines of one run.
type Series = BTreeMap<String, Vec<(f64, f64)>>;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sim2sim-divergence"))
        .args(args)
        .output()
        .expect("run sim2sim-divergence")
}

fn parse(stdout: &str) -> Series {
    let mut out = Series::new();
    for line in stdout.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| {
            panic!("not a JSON line ({e}): {line}");
        });
        assert_eq!(v["bench"], "sim2sim", "{line}");
        let fig = v["figure"].as_str().unwrap().to_string();
        let t = v["t"].as_f64().unwrap();
        // A NaN would not even serialize as a number: `as_f64` fails on `null`.
        let x = v["value"].as_f64().unwrap_or_else(|| panic!("{line}"));
        assert!(x.is_finite(), "{line}");
        out.entry(fig).or_default().push((t, x));
    }
    out
}

#[test]
fn engines_agree_while_standing_and_drift_apart_under_random_targets() {
    let dir = tempfile_dir();
    let png = dir.join("div.png");
    let png_arg = png.to_string_lossy().into_owned();
    let args = [
        png_arg.as_str(),
        "--stand",
        "1.0",
        "--random",
        "0.5",
        "--every",
        "0.1",
        "--seed",
        "3",
    ];
    let out = run(&args);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = parse(&stdout);
    for f in [
        "root_pos_diff",
        "root_height_diff",
        "root_orientation_diff",
        "joint_rms_diff",
        "rapier_root_height",
        "mujoco_root_height",
    ] {
        // t = 0, 0.1, ..., 1.5: 16 samples.
        assert_eq!(s[f].len(), 16, "{f}: {:?}", s[f]);
    }
    // Same start state: no difference at t = 0.
    for f in ["root_pos_diff", "root_orientation_diff", "joint_rms_diff"] {
        assert_eq!(s[f][0], (0.0, 0.0), "{f}");
    }
    let standing = |f: &str| -> Vec<f64> {
        s[f].iter()
            .filter(|(t, _)| *t <= 1.0 + 1e-9)
            .map(|p| p.1)
            .collect()
    };
    let max = |v: &[f64]| v.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    // Standing: the root heights agree within 5 mm, the roots within 1 cm and 0.02 rad, the
    // joints within 5 mrad RMS; and both stand (root within 3 cm of robot.toml's height).
    let dz = max(&standing("root_height_diff"));
    assert!(dz < 0.005, "root heights differ by {dz} m while standing");
    let dp = max(&standing("root_pos_diff"));
    assert!(dp < 0.01, "roots differ by {dp} m while standing");
    let da = max(&standing("root_orientation_diff"));
    assert!(da < 0.02, "orientations differ by {da} rad while standing");
    let dq = max(&standing("joint_rms_diff"));
    assert!(dq < 0.005, "joints differ by {dq} rad RMS while standing");
    let h0 = 0.9626; // assets/robots/h1_2/robot.toml default_root_height
    for f in ["rapier_root_height", "mujoco_root_height"] {
        let dev = standing(f)
            .iter()
            .fold(0.0f64, |a, &h| a.max((h - h0).abs()));
        assert!(dev < 0.03, "{f}: {dev} m off the standing height");
    }
    // Random targets: the gap grows beyond anything seen while standing (the engines resolve
    // the same impulsive PD excitation differently: contacts, solver, integrator).
    let last = |f: &str| s[f].last().unwrap().1;
    let random: Vec<f64> = s["joint_rms_diff"][11..].iter().map(|p| p.1).collect();
    let grown = max(&random);
    assert!(
        grown > 2.0 * last_standing(&s, "joint_rms_diff"),
        "joint gap did not grow: {grown} vs {}",
        last_standing(&s, "joint_rms_diff")
    );
    assert!(
        last("root_pos_diff") > last_standing(&s, "root_pos_diff"),
        "{:?}",
        s["root_pos_diff"]
    );
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[1..4], b"PNG");

    // Same seed, same numbers (both engines are deterministic on one world).
    let again = run(&args);
    assert_eq!(String::from_utf8_lossy(&again.stdout), stdout);
    let _ = std::fs::remove_dir_all(&dir);
}

fn last_standing(s: &Series, f: &str) -> f64 {
    s[f].iter()
        .rfind(|(t, _)| *t <= 1.0 + 1e-9)
        .map_or(f64::NAN, |p| p.1)
}

#[test]
fn bad_arguments_are_explained() {
    let out = run(&["--amplitude", "nan"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--amplitude"), "{err}");
    let out = run(&["--robot-toml", "/nonexistent/robot.toml", "--stand", "0"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/robot.toml"), "{err}");
    let out = run(&["plot.jpg"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("plot.jpg") && err.contains(".png"), "{err}");
}

/// A fresh folder under the target's temp dir (no tempfile dev-dependency in this crate).
fn tempfile_dir() -> std::path::PathBuf {
    let d = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("sim2sim-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
