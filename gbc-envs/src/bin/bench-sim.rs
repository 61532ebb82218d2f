//! Simulator benchmark: single-thread speed of a standing humanoid (and MuJoCo's on the same
//! machine), batched throughput, memory per world and fixture fidelity. One JSON line per
//! figure: `{"bench": "sim", "figure": ..., "value": ..., "unit": ..., "robot": ...}`.
//! Memory per world: `bytes_per_world` (what the backend allocates, plus the components) and
//! `resident_bytes_per_world` (the growth of the process's resident memory over building and
//! stepping the batch, divided by the worlds).
//!
//! ```text
//! bench-sim [--robot-toml assets/robots/h1_2/robot.toml] [--urdf PATH] [--fixture PATH]
//!           [--mujoco SCRIPT] [--worlds 1024] [--threads 2] [--seconds 10]
//!           [--backend rapier|mujoco]
//! ```
//! `--backend mujoco` (needs the `mujoco` feature) times this project's MuJoCo backend instead
//! of rapier, at its standing setting (4 substeps of 1.25 ms); every line names the backend.
//! `--urdf` overrides the URDF the robot.toml names (e.g. the mesh URDF in `shared/`);
//! `--fixture` (repeatable as `ROBOT=URDF=FIXTURE`) adds a fidelity replay; `--mujoco` runs
//! `SCRIPT --dt 0.005 --armature 0.01` and reports the ratio.

use anyhow::{Context, Result, bail};
use gbc_core::config::parse_toml;
use gbc_core::physics::{PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::description::{RobotDescription, resolve};
use gbc_core::robot::urdf::load_urdf;
use gbc_envs::env::BackendKind;
use gbc_envs::physics::RapierBackend;
use gbc_envs::physics::fidelity::replay_fixture;
use std::path::{Path, PathBuf};
use std::time::Instant;

struct Args {
    robot_toml: PathBuf,
    urdf: Option<PathBuf>,
    fixtures: Vec<(String, PathBuf, PathBuf)>,
    mujoco: Option<PathBuf>,
    backend: BackendKind,
    worlds: usize,
    threads: usize,
    seconds: f64,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        robot_toml: PathBuf::from("assets/robots/h1_2/robot.toml"),
        urdf: None,
        fixtures: Vec::new(),
        mujoco: None,
        backend: BackendKind::Rapier,
        worlds: 1024,
        threads: 2,
        seconds: 10.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--robot-toml" => a.robot_toml = val()?.into(),
            "--urdf" => a.urdf = Some(val()?.into()),
            "--mujoco" => a.mujoco = Some(val()?.into()),
            "--backend" => {
                a.backend = match val()?.as_str() {
                    "rapier" => BackendKind::Rapier,
                    "mujoco" => BackendKind::Mujoco,
                    other => bail!("--backend: `{other}` is not rapier or mujoco"),
                }
            }
            "--worlds" => a.worlds = val()?.parse().context("--worlds")?,
            "--threads" => a.threads = val()?.parse().context("--threads")?,
            "--seconds" => a.seconds = val()?.parse().context("--seconds")?,
            "--fixture" => {
                let v = val()?;
                let parts: Vec<&str> = v.splitn(3, '=').collect();
                if parts.len() != 3 {
                    bail!("--fixture wants ROBOT=URDF=FIXTURE, got `{v}`");
                }
                a.fixtures
                    .push((parts[0].into(), parts[1].into(), parts[2].into()));
            }
            other => bail!("unknown argument `{other}`"),
        }
    }
    Ok(a)
}

static BACKEND: std::sync::OnceLock<&'static str> = std::sync::OnceLock::new();

fn emit(figure: &str, value: f64, unit: &str, robot: &str) {
    let backend = BACKEND.get().copied().unwrap_or("rapier");
    println!(
        "{}",
        serde_json::json!({"bench": "sim", "figure": figure, "value": value, "unit": unit, "robot": robot, "backend": backend})
    );
}

struct Standing {
    sim: Box<dyn PhysicsBackend>,
    bytes_per_world: usize,
    comps: gbc_core::components::Components,
    q0: Vec<f32>,
    /// Root height at the start.
    z0: f32,
}

fn standing(args: &Args, worlds: usize, decimation: usize) -> Result<(Standing, String)> {
    let text = std::fs::read_to_string(&args.robot_toml)
        .with_context(|| format!("reading {}", args.robot_toml.display()))?;
    let desc: RobotDescription = parse_toml(&text, &args.robot_toml)?;
    let urdf = match &args.urdf {
        Some(u) => u.clone(),
        None => args
            .robot_toml
            .parent()
            .unwrap_or(Path::new("."))
            .join(&desc.urdf),
    };
    let model = load_urdf(&urdf)?;
    let res = resolve(&desc, &model, &args.robot_toml)?;
    let opts = PhysicsOptions {
        decimation,
        substeps: match args.backend {
            BackendKind::Rapier => 1,
            BackendKind::Mujoco => 4,
        },
        feet: res.feet.clone(),
        torso_link: res.torso_link,
        ..Default::default()
    };
    // The standing setting (as in `tests/backend_conformance.rs` and MuJoCo's reference script):
    // the training ankle gains cannot hold the robot upright under PD alone (an inverted
    // pendulum needs `2 kp > m g h`), and a fallen robot would time a different contact load.
    let drives = gbc_envs::physics::standing_drives(&res, &model);
    let (mut sim, bytes_per_world): (Box<dyn PhysicsBackend>, usize) = match args.backend {
        BackendKind::Rapier => {
            let s = RapierBackend::build(&model, &drives, &opts, worlds)?;
            let b = s.approx_bytes_per_world();
            (Box::new(s), b)
        }
        #[cfg(feature = "mujoco")]
        BackendKind::Mujoco => {
            let s =
                gbc_envs::physics::mujoco::MujocoBackend::build(&model, &drives, &opts, worlds)?;
            let b = s.approx_bytes_per_world();
            (Box::new(s), b)
        }
        #[cfg(not(feature = "mujoco"))]
        BackendKind::Mujoco => bail!("{}", gbc_envs::physics::NO_MUJOCO),
    };
    let mut comps = sim.new_components();
    let q0: Vec<f32> = res.q0.iter().map(|&x| x as f32).collect();
    let ids: Vec<usize> = (0..worlds).collect();
    let z = res.default_root_height as f32 + 0.005;
    sim.reset_worlds(
        &ids,
        &RobotStateBatch::repeat(worlds, [0.0, 0.0, z], [1.0, 0.0, 0.0, 0.0], &q0),
        &mut comps,
    )?;
    for row in comps.targets.pos.chunks_mut(q0.len()) {
        row.copy_from_slice(&q0);
    }
    Ok((
        Standing {
            sim,
            bytes_per_world,
            comps,
            q0,
            z0: z,
        },
        desc.name,
    ))
}

fn run_mujoco(script: &Path) -> Result<serde_json::Value> {
    let out = std::process::Command::new("python3")
        .arg(script)
        .args(["--dt", "0.005", "--armature", "0.01"])
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .context("no JSON line")?;
    Ok(serde_json::from_str(line)?)
}

fn main() -> Result<()> {
    gbc_core::logging::init_logging();
    let args = parse_args()?;
    let _ = BACKEND.set(match args.backend {
        BackendKind::Rapier => "rapier",
        BackendKind::Mujoco => "mujoco",
    });

    // Single thread, one world, decimation 1: physics steps per second of a standing robot.
    let pool1 = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let (mut st, robot) = standing(&args, 1, 1)?;
    let dt = st.sim.options().dt;
    let steps = (args.seconds / dt).round().max(1.0) as usize;
    let elapsed = pool1.install(|| {
        // Warm-up (contact settles), then timed.
        for _ in 0..200 {
            st.sim.step(&mut st.comps);
        }
        let t = Instant::now();
        for _ in 0..steps {
            st.sim.step(&mut st.comps);
        }
        t.elapsed().as_secs_f64()
    });
    if st.comps.invalid[0] != 0 {
        bail!("standing world diverged");
    }
    let z_end = st.comps.root.pos_w[2];
    if z_end < 0.8 * st.z0 {
        bail!(
            "the robot fell while timed (root z {z_end:.3} m from {:.3} m)",
            st.z0
        );
    }
    let sps = steps as f64 / elapsed;
    emit("steps_per_s", sps, "1/s", &robot);
    emit("realtime_factor", sps * dt, "x", &robot);
    tracing::info!(
        root_z = st.comps.root.pos_w[2],
        q0_len = st.q0.len(),
        "standing after timing"
    );

    if let Some(script) = &args.mujoco {
        match run_mujoco(script) {
            Ok(v) => {
                let m_sps = v["steps_per_s"].as_f64().unwrap_or(f64::NAN);
                let m_dt = v["dt"].as_f64().unwrap_or(0.005);
                emit("mujoco_realtime_factor", m_sps * m_dt, "x", &robot);
                emit(
                    "speed_ratio_vs_mujoco",
                    (sps * dt) / (m_sps * m_dt),
                    "x",
                    &robot,
                );
            }
            Err(e) => tracing::warn!("mujoco reference skipped: {e:#}"),
        }
    }

    // Batched: `worlds` worlds on `threads` threads, default decimation.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()?;
    let rss0 = resident_bytes();
    let (mut batch, _) = standing(&args, args.worlds, PhysicsOptions::default().decimation)?;
    let control_steps = 10usize;
    let elapsed = pool.install(|| {
        batch.sim.step(&mut batch.comps);
        let t = Instant::now();
        for _ in 0..control_steps {
            batch.sim.step(&mut batch.comps);
        }
        t.elapsed().as_secs_f64()
    });
    let invalid = batch.comps.invalid.iter().filter(|&&f| f != 0).count();
    if invalid > 0 {
        tracing::warn!(invalid, "worlds diverged in the batched run");
    }
    let dec = batch.sim.options().decimation as f64;
    let ctrl = (control_steps * args.worlds) as f64 / elapsed;
    emit(
        &format!("world_steps_per_s_{}", args.worlds),
        ctrl * dec,
        "1/s",
        &robot,
    );
    emit(
        &format!("control_steps_per_s_{}", args.worlds),
        ctrl,
        "1/s",
        &robot,
    );
    let bytes = batch.bytes_per_world + batch.comps.bytes_per_env();
    emit("bytes_per_world", bytes as f64, "B", &robot);
    // What the worlds hold in memory after stepping, as the kernel counts it: MuJoCo reserves
    // a large arena per world (in `bytes_per_world`) and touches little of it.
    if let (Some(a), Some(b)) = (rss0, resident_bytes()) {
        emit(
            "resident_bytes_per_world",
            b.saturating_sub(a) as f64 / args.worlds.max(1) as f64,
            "B",
            &robot,
        );
    }

    for (name, urdf, fixture) in &args.fixtures {
        let model = load_urdf(urdf)?;
        let r = replay_fixture(args.backend, &model, fixture, 0.005, 1, 2.0)?;
        emit("fidelity_rms_rad", r.rms_rad, "rad", name);
        emit("fidelity_max_abs_rad", r.max_abs_rad, "rad", name);
        emit(
            "fidelity_max_effort_excess",
            r.max_effort_excess,
            "N m",
            name,
        );
        emit("fixed_base_step_us", r.step_seconds * 1e6, "us", name);
    }
    Ok(())
}

/// Resident set size of this process (Linux `/proc/self/statm`, 4 KiB pages), `None` elsewhere.
fn resident_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}
