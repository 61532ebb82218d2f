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
//!           [--backend rapier|mujoco] [--repeats 5] [--no-mujoco] [--no-fixtures]
//! ```
//! `--backend mujoco` (needs the `mujoco` feature) times this project's MuJoCo backend instead
//! of rapier, at its standing setting (4 substeps of 1.25 ms); every line names the backend.
//! `--urdf` overrides the URDF the robot.toml names (e.g. the mesh URDF in `shared/`);
//! `--fixture` (repeatable as `ROBOT=URDF=FIXTURE`) adds a fidelity replay (`fidelity_rms_rad`,
//! and MuJoCo's own error on that fixture as `mujoco_fidelity_rms_rad`); `--mujoco` runs
//! `SCRIPT --dt 0.005 --armature 0.01` after each single-thread timing, twice: on this
//! simulator's own robot exported to MJCF (the same primitive colliders, gains and limits:
//! `speed_ratio_vs_mujoco`, the like-for-like headline) and on the script's mesh model
//! (`speed_ratio_vs_mujoco_mesh`). Timings run `--repeats` times (default 5) in the one
//! invocation; each figure is the median, its `runs` field lists every run. Where the
//! repository's `shared/` folder sits beside the checkout, its MuJoCo script and the H1-2 and
//! G1 dynamics fixtures are the defaults (`--no-mujoco`, `--no-fixtures` leave them out).

use anyhow::{Context, Result, bail};
use gbc_core::config::parse_toml;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_core::robot::description::{
    ResolvedDescription as ResolvedRobot, RobotDescription, resolve,
};
use gbc_core::robot::mjcf::{MjcfBase, MjcfOptions, to_mjcf};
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
    repeats: usize,
    no_mujoco: bool,
    no_fixtures: bool,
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
        repeats: 5,
        no_mujoco: false,
        no_fixtures: false,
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
            "--repeats" => a.repeats = val()?.parse().context("--repeats")?,
            "--no-mujoco" => a.no_mujoco = true,
            "--no-fixtures" => a.no_fixtures = true,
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
    // The peers of the issue's figures, where the repository's `shared/` data sits beside the
    // checkout (as here and in CI); a user's machine without it gets this simulator's figures.
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    let script = shared.join("bench/mujoco_speed.py");
    if a.mujoco.is_none() && !a.no_mujoco && script.is_file() {
        a.mujoco = Some(script);
    }
    if a.fixtures.is_empty() && !a.no_fixtures {
        for (robot, urdf) in [
            ("h1_2", "robots/unitree_h1_2/h1_2_handless.urdf"),
            ("g1", "robots/unitree_g1/g1_29dof_rev_1_0.urdf"),
        ] {
            let fixture = shared.join(format!("fixtures/dynamics/{robot}_fixed_base_pd.json"));
            if fixture.is_file() {
                a.fixtures.push((robot.into(), shared.join(urdf), fixture));
            }
        }
    }
    Ok(a)
}

/// MuJoCo's own error on a fixture at 5 ms with the PD as an implicit actuator (the bar's
/// reference), as the fixture records it.
fn mujoco_fixture_rms(fixture: &Path) -> Result<f64> {
    let text = std::fs::read_to_string(fixture)
        .with_context(|| format!("reading {}", fixture.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", fixture.display()))?;
    v["integrator_checks"]["implicitfast_dt5e-3_actuator_pd"]["rms_q_rad"]
        .as_f64()
        .with_context(|| {
            format!(
                "{}: integrator_checks.implicitfast_dt5e-3_actuator_pd.rms_q_rad missing",
                fixture.display()
            )
        })
}

static BACKEND: std::sync::OnceLock<&'static str> = std::sync::OnceLock::new();

fn emit(figure: &str, value: f64, unit: &str, robot: &str) {
    let backend = BACKEND.get().copied().unwrap_or("rapier");
    println!(
        "{}",
        serde_json::json!({"bench": "sim", "figure": figure, "value": value, "unit": unit, "robot": robot, "backend": backend})
    );
}

/// The median of `runs` as the figure, every run alongside it (`runs`).
fn emit_runs(figure: &str, runs: &[f64], unit: &str, robot: &str) {
    let backend = BACKEND.get().copied().unwrap_or("rapier");
    println!(
        "{}",
        serde_json::json!({"bench": "sim", "figure": figure, "value": median(runs), "unit": unit, "robot": robot, "backend": backend, "runs": runs})
    );
}

fn median(xs: &[f64]) -> f64 {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

struct Standing {
    sim: Box<dyn PhysicsBackend>,
    bytes_per_world: usize,
    comps: gbc_core::components::Components,
    /// Root height at the start.
    z0: f32,
}

/// The robot of `--robot-toml` (with the URDF of `--urdf` when given), resolved.
fn load(args: &Args) -> Result<(RobotDescription, RobotModel, ResolvedRobot)> {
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
    Ok((desc, model, res))
}

/// The simulated robot as MJCF (its primitive colliders, gains and limits), so MuJoCo's script
/// times the very model this simulator steps: the like-for-like ratio.
fn export_mjcf(args: &Args) -> Result<PathBuf> {
    let (desc, model, res) = load(args)?;
    let pos = [0.0, 0.0, res.default_root_height];
    let opts = MjcfOptions {
        base: MjcfBase::Floating {
            pos,
            quat: [1.0, 0.0, 0.0, 0.0],
        },
        ground_friction: Some(1.0),
        drives: Some(DofDrive::from_description(&res)),
        ..MjcfOptions::default()
    };
    let xml = to_mjcf(&model, &opts)?;
    let path = std::env::temp_dir().join(format!(
        "gbc-bench-sim-{}-{}.xml",
        std::process::id(),
        desc.name
    ));
    gbc_core::io::atomic_write(&path, xml.as_bytes())?;
    Ok(path)
}

fn standing(args: &Args, worlds: usize, decimation: usize) -> Result<(Standing, String)> {
    let (desc, model, res) = load(args)?;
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
            z0: z,
        },
        desc.name,
    ))
}

/// MuJoCo's reference script at its stable 5 ms setting, on its own (mesh) model or `model`.
fn run_mujoco(script: &Path, model: Option<&Path>) -> Result<serde_json::Value> {
    let mut cmd = std::process::Command::new("python3");
    cmd.arg(script)
        .args(["--dt", "0.005", "--armature", "0.01"]);
    if let Some(m) = model {
        cmd.arg("--model").arg(m);
    }
    let out = cmd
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

    // Single thread, one world, decimation 1: physics steps per second of a standing robot,
    // `--repeats` times, each against MuJoCo's script on the same model (like for like) and on
    // its mesh model, interleaved so both see the same machine.
    let pool1 = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let like_model = match &args.mujoco {
        Some(_) => Some(export_mjcf(&args)?),
        None => None,
    };
    let (mut sps_runs, mut mj_like, mut mj_mesh) = (Vec::new(), Vec::new(), Vec::new());
    let (mut robot, mut dt) = (String::new(), 0.005);
    for repeat in 0..args.repeats.max(1) {
        let (mut st, name) = standing(&args, 1, 1)?;
        robot = name;
        dt = st.sim.options().dt;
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
        sps_runs.push(steps as f64 / elapsed);
        tracing::info!(
            repeat,
            steps_per_s = steps as f64 / elapsed,
            root_z = z_end,
            "standing, timed"
        );
        if let Some(script) = &args.mujoco {
            let rf = |v: serde_json::Value| {
                v["steps_per_s"].as_f64().unwrap_or(f64::NAN) * v["dt"].as_f64().unwrap_or(0.005)
            };
            match run_mujoco(script, like_model.as_deref()) {
                Ok(v) => mj_like.push(rf(v)),
                Err(e) => tracing::warn!("mujoco on this simulator's model skipped: {e:#}"),
            }
            match run_mujoco(script, None) {
                Ok(v) => mj_mesh.push(rf(v)),
                Err(e) => tracing::warn!("mujoco on its mesh model skipped: {e:#}"),
            }
        }
    }
    if let Some(p) = &like_model {
        let _ = std::fs::remove_file(p);
    }
    emit_runs("steps_per_s", &sps_runs, "1/s", &robot);
    let rf_runs: Vec<f64> = sps_runs.iter().map(|s| s * dt).collect();
    emit_runs("realtime_factor", &rf_runs, "x", &robot);
    // Ratios per repeat (each against the MuJoCo run beside it), then their median.
    let ratio = |mj: &[f64]| -> Vec<f64> { rf_runs.iter().zip(mj).map(|(a, b)| a / b).collect() };
    if !mj_like.is_empty() {
        emit_runs("mujoco_realtime_factor", &mj_like, "x", &robot);
        emit_runs("speed_ratio_vs_mujoco", &ratio(&mj_like), "x", &robot);
    }
    if !mj_mesh.is_empty() {
        emit_runs("mujoco_mesh_realtime_factor", &mj_mesh, "x", &robot);
        emit_runs("speed_ratio_vs_mujoco_mesh", &ratio(&mj_mesh), "x", &robot);
    }

    // Batched: `worlds` worlds on `threads` threads, default decimation, `--repeats` timings.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()?;
    let rss0 = resident_bytes();
    let (mut batch, _) = standing(&args, args.worlds, PhysicsOptions::default().decimation)?;
    let control_steps = 10usize;
    let mut ctrl_runs = Vec::new();
    pool.install(|| batch.sim.step(&mut batch.comps));
    for _ in 0..args.repeats.max(1) {
        let elapsed = pool.install(|| {
            let t = Instant::now();
            for _ in 0..control_steps {
                batch.sim.step(&mut batch.comps);
            }
            t.elapsed().as_secs_f64()
        });
        ctrl_runs.push((control_steps * args.worlds) as f64 / elapsed);
    }
    let invalid = batch.comps.invalid.iter().filter(|&&f| f != 0).count();
    if invalid > 0 {
        tracing::warn!(invalid, "worlds diverged in the batched run");
    }
    let dec = batch.sim.options().decimation as f64;
    let world_runs: Vec<f64> = ctrl_runs.iter().map(|c| c * dec).collect();
    emit_runs(
        &format!("world_steps_per_s_{}", args.worlds),
        &world_runs,
        "1/s",
        &robot,
    );
    emit_runs(
        &format!("control_steps_per_s_{}", args.worlds),
        &ctrl_runs,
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
        emit(
            &format!("resident_bytes_{}_worlds", args.worlds),
            b.saturating_sub(a) as f64,
            "B",
            &robot,
        );
    }

    for (name, urdf, fixture) in &args.fixtures {
        let model = load_urdf(urdf)?;
        let r = replay_fixture(args.backend, &model, fixture, 0.005, 1, 2.0)?;
        emit("fidelity_rms_rad", r.rms_rad, "rad", name);
        match mujoco_fixture_rms(fixture) {
            Ok(m) => {
                emit("mujoco_fidelity_rms_rad", m, "rad", name);
                emit("fidelity_ratio_vs_mujoco", r.rms_rad / m, "x", name);
            }
            Err(e) => tracing::warn!("{e:#}"),
        }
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
