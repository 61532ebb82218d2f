//! Sim-to-sim divergence of the physics alone: the same floating-base rollout in rapier and in
//! MuJoCo, from the same state, with the same joint targets, and how far apart the two
//! trajectories drift over time. This is the honest gap between the engines before any policy.
//!
//! ```text
//! sim2sim-divergence [OUT.png] [--robot-toml assets/robots/h1_2/robot.toml] [--stand 1.0]
//!                    [--random 2.0] [--amplitude 0.05] [--seed 0] [--every 0.1]
//! ```
//! Phase 1 (`--stand` s): PD holds the default pose of the robot.toml. Phase 2 (`--random` s):
//! every control step draws new joint targets `q0 + amplitude * U(-1, 1)` (clamped to the joint
//! limits) from one seeded stream, held for that control step, identical for both engines.
//! Every `--every` s one JSON line per figure goes to stdout:
//! `{"bench": "sim2sim", "figure": ..., "value": ..., "unit": ..., "t": ...}` with the figures
//! `root_pos_diff` (m, 3-D distance of the root frames), `root_height_diff` (m, signed,
//! rapier - MuJoCo), `root_orientation_diff` (rad, angle of the relative rotation) and
//! `joint_rms_diff` (rad, RMS over the DoFs), plus each engine's own root height
//! (`rapier_root_height`, `mujoco_root_height`, m); a plot of the three distances goes to
//! OUT.png. The default amplitude (0.05 rad) keeps H1-2 upright in both engines for the 2 s;
//! from ~0.1 rad the robot falls in both, and the gap then measures where it landed.
//!
//! Both engines get the same options: 5 ms physics step, 4 per control step (50 Hz), 4
//! substeps (MuJoCo integrates the PD stiffness explicitly and needs the 1.25 ms step for the
//! stiff standing servos, see `tests/backend_conformance.rs`). PD alone cannot hold a humanoid with
//! the training ankle gains (an inverted pendulum needs `2 kp > m g h` at the ankles), so the
//! load-bearing joints (names containing hip, knee, ankle, torso, waist) get kp = 1000,
//! kd = 20, as in the standing tests; `--training-gains` keeps the robot.toml gains instead.

use anyhow::{Context, Result, bail};
use gbc_core::components::Components;
use gbc_core::io::PLOT_FONT as FONT;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::description::{Robot, load_robot};
use gbc_envs::physics::RapierBackend;
use gbc_envs::physics::mujoco::MujocoBackend;
use glam::DQuat;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

struct Args {
    out: PathBuf,
    robot_toml: PathBuf,
    stand_s: f64,
    random_s: f64,
    amplitude: f64,
    seed: u64,
    every_s: f64,
    training_gains: bool,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        out: PathBuf::from("sim2sim_divergence.png"),
        robot_toml: PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/robots/h1_2/robot.toml"
        )),
        stand_s: 1.0,
        random_s: 2.0,
        amplitude: 0.05,
        seed: 0,
        every_s: 0.1,
        training_gains: false,
    };
    let mut out_given = false;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().with_context(|| format!("{flag} needs a value"));
        let num = |v: String, flag: &str| -> Result<f64> {
            let x: f64 = v
                .parse()
                .with_context(|| format!("{flag}: `{v}` is not a number"))?;
            if !(x.is_finite() && x >= 0.0) {
                bail!("{flag}: must be a finite number >= 0, got {v}");
            }
            Ok(x)
        };
        match flag.as_str() {
            "--robot-toml" => a.robot_toml = val()?.into(),
            "--stand" => a.stand_s = num(val()?, "--stand")?,
            "--random" => a.random_s = num(val()?, "--random")?,
            "--amplitude" => a.amplitude = num(val()?, "--amplitude")?,
            "--every" => a.every_s = num(val()?, "--every")?,
            "--seed" => {
                let v = val()?;
                a.seed = v
                    .parse()
                    .with_context(|| format!("--seed: `{v}` is not an unsigned integer"))?;
            }
            "--training-gains" => a.training_gains = true,
            "-h" | "--help" => {
                println!(
                    "sim2sim-divergence [OUT.png] [--robot-toml PATH] [--stand S] [--random S] \
                     [--amplitude RAD] [--seed N] [--every S] [--training-gains]"
                );
                std::process::exit(0);
            }
            s if !s.starts_with('-') && !out_given => {
                a.out = s.into();
                out_given = true;
            }
            other => bail!("unknown argument `{other}` (see --help)"),
        }
    }
    if a.every_s <= 0.0 {
        bail!("--every: must be > 0");
    }
    if a.out.extension().is_none_or(|e| e != "png") {
        bail!("{}: the plot path must end in .png", a.out.display());
    }
    Ok(a)
}

/// SplitMix64: a tiny, fully specified stream, so the target sequence is reproducible from the
/// seed alone (and the same for both engines by construction).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [-1, 1).
    fn symmetric(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// The divergence of the two engines at one instant.
#[derive(Clone, Copy, Debug)]
struct Sample {
    t: f64,
    root_pos: f64,
    root_height: f64,
    root_orientation: f64,
    joint_rms: f64,
    /// Each engine's own root height (m), to tell "both standing" from "both fallen".
    height: [f64; 2],
}

fn quat(c: &Components) -> DQuat {
    let q = &c.root.quat_w[..4];
    DQuat::from_xyzw(q[1] as f64, q[2] as f64, q[3] as f64, q[0] as f64).normalize()
}

fn sample(t: f64, a: &Components, b: &Components) -> Sample {
    let dp: Vec<f64> = (0..3)
        .map(|k| a.root.pos_w[k] as f64 - b.root.pos_w[k] as f64)
        .collect();
    let rel = quat(a).inverse() * quat(b);
    let d = a.num_dofs.max(1) as f64;
    let sq: f64 = a
        .joints
        .pos
        .iter()
        .zip(&b.joints.pos)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum();
    Sample {
        t,
        root_pos: dp.iter().map(|x| x * x).sum::<f64>().sqrt(),
        root_height: dp[2],
        // Angle of the relative rotation; |w| folds q and -q together.
        root_orientation: 2.0 * rel.w.abs().min(1.0).acos(),
        joint_rms: (sq / d).sqrt(),
        height: [a.root.pos_w[2] as f64, b.root.pos_w[2] as f64],
    }
}

/// Drives for the rollout (see the module documentation).
fn drives(robot: &Robot, training_gains: bool) -> Vec<DofDrive> {
    if training_gains {
        DofDrive::from_description(&robot.resolved)
    } else {
        gbc_envs::physics::standing_drives(&robot.resolved, &robot.model)
    }
}

fn print_sample(s: &Sample) {
    let figures = [
        ("root_pos_diff", s.root_pos, "m"),
        ("root_height_diff", s.root_height, "m"),
        ("root_orientation_diff", s.root_orientation, "rad"),
        ("joint_rms_diff", s.joint_rms, "rad"),
        ("rapier_root_height", s.height[0], "m"),
        ("mujoco_root_height", s.height[1], "m"),
    ];
    for (figure, value, unit) in figures {
        let line = serde_json::json!({
            "bench": "sim2sim",
            "figure": figure,
            "value": value,
            "unit": unit,
            "t": (s.t * 1e6).round() / 1e6,
        });
        println!("{line}");
    }
}

fn plot(path: &Path, title: &str, samples: &[Sample], stand_s: f64) -> Result<()> {
    gbc_core::io::atomic_write_with::<anyhow::Error>(path, |tmp| {
        let root = BitMapBackend::new(tmp, (900, 900)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, (FONT, 20))?;
        let panels = root.split_evenly((3, 1));
        type Figure = fn(&Sample) -> f64;
        let series: [(&str, Figure); 3] = [
            ("root position difference (m)", |s| s.root_pos),
            ("root orientation difference (rad)", |s| s.root_orientation),
            ("joint angle RMS difference (rad)", |s| s.joint_rms),
        ];
        let t_end = samples.last().map_or(1.0, |s| s.t).max(1e-3);
        for ((name, f), area) in series.iter().zip(panels.iter()) {
            let pts: Vec<(f64, f64)> = samples
                .iter()
                .map(|s| (s.t, f(s)))
                .filter(|p| p.1.is_finite())
                .collect();
            let hi = pts.iter().map(|p| p.1).fold(0.0f64, f64::max);
            let hi = if hi > 0.0 { 1.05 * hi } else { 1.0 };
            let mut chart = ChartBuilder::on(area)
                .caption(*name, (FONT, 16))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..t_end, 0.0..hi)?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .label_style((FONT, 13))
                .draw()?;
            chart.draw_series(LineSeries::new(pts, &BLUE))?;
            // Where the random targets start.
            chart.draw_series(LineSeries::new(
                [(stand_s, 0.0), (stand_s, hi)],
                &RED.mix(0.5),
            ))?;
        }
        root.present()?;
        Ok(())
    })
    .with_context(|| format!("{}: cannot write the plot", path.display()))
}

fn main() -> std::process::ExitCode {
    gbc_core::logging::init_logging();
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let args = parse_args()?;
    let robot = load_robot(&args.robot_toml)?;
    let drives = drives(&robot, args.training_gains);
    let options = PhysicsOptions {
        dt: 0.005,
        decimation: 4,
        substeps: 4,
        feet: robot.resolved.feet.clone(),
        torso_link: robot.resolved.torso_link,
        ..Default::default()
    };
    let control_dt = options.control_dt();
    let mut rapier = RapierBackend::build(&robot.model, &drives, &options, 1)?;
    let mut mujoco = MujocoBackend::build(&robot.model, &drives, &options, 1)?;
    let (mut ca, mut cb) = (rapier.new_components(), mujoco.new_components());
    let q0: Vec<f32> = robot.resolved.q0.iter().map(|&x| x as f32).collect();
    let start = RobotStateBatch::repeat(
        1,
        [0.0, 0.0, robot.resolved.default_root_height as f32],
        [1.0, 0.0, 0.0, 0.0],
        &q0,
    );
    rapier.reset_worlds(&[0], &start, &mut ca)?;
    mujoco.reset_worlds(&[0], &start, &mut cb)?;
    ca.targets.pos.copy_from_slice(&q0);
    cb.targets.pos.copy_from_slice(&q0);

    let stand_steps = (args.stand_s / control_dt).round() as usize;
    let random_steps = (args.random_s / control_dt).round() as usize;
    let every = ((args.every_s / control_dt).round() as usize).max(1);
    let limits: Vec<(f64, f64)> = robot
        .model
        .dofs
        .iter()
        .map(|&j| {
            let l = &robot.model.joints[j].limits;
            (l.lower, l.upper)
        })
        .collect();
    let mut rng = SplitMix64(args.seed);
    let mut samples = vec![sample(0.0, &ca, &cb)];
    print_sample(&samples[0]);
    let bar = gbc_core::logging::progress_bar((stand_steps + random_steps) as u64, "sim2sim");
    for k in 0..stand_steps + random_steps {
        if k >= stand_steps {
            for (d, &q) in q0.iter().enumerate() {
                let (lo, hi) = limits[d];
                let x = (q as f64 + args.amplitude * rng.symmetric()).clamp(lo, hi);
                ca.targets.pos[d] = x as f32;
            }
            cb.targets.pos.copy_from_slice(&ca.targets.pos);
        }
        rapier.step(&mut ca);
        mujoco.step(&mut cb);
        for (name, c) in [("rapier", &ca), ("mujoco", &cb)] {
            if c.invalid[0] != 0 {
                bail!(
                    "the {name} world went non-finite or exploded at t = {:.2} s",
                    (k + 1) as f64 * control_dt
                );
            }
        }
        bar.inc(1);
        if (k + 1) % every == 0 {
            let s = sample((k + 1) as f64 * control_dt, &ca, &cb);
            print_sample(&s);
            samples.push(s);
        }
    }
    bar.finish_and_clear();
    for (name, c) in [("rapier", &ca), ("mujoco", &cb)] {
        tracing::info!(
            "{name}: final root z {:.3} m, projected gravity z {:.3}",
            c.root.pos_w[2],
            c.root.projected_gravity_b[2]
        );
    }
    plot(
        &args.out,
        &format!(
            "{}: rapier vs MuJoCo ({} s standing, then random targets +-{} rad)",
            robot.desc.name, args.stand_s, args.amplitude
        ),
        &samples,
        args.stand_s,
    )?;
    tracing::info!("plot written to {}", args.out.display());
    Ok(())
}
