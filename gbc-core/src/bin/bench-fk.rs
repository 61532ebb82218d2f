//! FK throughput: the CPU f32 batched FK (`FkTree`, rayon over all cores) and the tch FK
//! (forward only, and forward + backward of a scalar loss) at a batch of 4096 configurations.
//!
//! `bench-fk [URDF] [--device cpu|cuda] [--runs N]`. Without a URDF: `assets/robots/h1_2/h1_2.urdf`
//! if present, else the shared H1-2 URDF (meshes not read). Prints one JSON line per figure on
//! stdout (median over the runs); the chosen URDF and settings go to stderr.

use anyhow::{Context, Result, bail};
use gbc_core::kinematics::fk::{FkTree, POSE_DIM};
use gbc_core::kinematics::fk_tch::{TchFk, TchFkOptions};
use gbc_core::robot::RobotModel;
use gbc_core::robot::urdf::{UrdfOptions, load_urdf_with};
use std::path::PathBuf;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

const BATCH: usize = 4096;
/// Each timed run repeats the work until at least this long, for a stable rate.
const MIN_RUN_S: f64 = 0.25;

fn default_urdf() -> Result<PathBuf> {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let own = root.join("assets/robots/h1_2/h1_2.urdf");
    if own.is_file() {
        return Ok(own);
    }
    let shared = root.join("../shared/robots/unitree_h1_2/h1_2_handless.urdf");
    if shared.is_file() {
        return Ok(shared);
    }
    bail!(
        "no URDF given and neither {} nor {} exists",
        own.display(),
        shared.display()
    )
}

/// Deterministic configurations uniform within the joint limits (unbounded joints: +-pi).
fn configs(model: &RobotModel, batch: usize) -> Vec<f32> {
    let mut state = 0x5EED_u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut q = Vec::with_capacity(batch * model.num_dofs());
    for _ in 0..batch {
        for &j in &model.dofs {
            let lim = model.joints[j].limits;
            let (lo, hi) = if lim.lower.is_finite() && lim.upper.is_finite() {
                (lim.lower, lim.upper)
            } else {
                (-std::f64::consts::PI, std::f64::consts::PI)
            };
            q.push((lo + (hi - lo) * next()) as f32);
        }
    }
    q
}

/// Median configs/s over `runs` runs of `work` (each call does `BATCH` configurations).
fn rate(runs: usize, sync: &dyn Fn(), mut work: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..3 {
        work()?;
    }
    sync();
    let mut rates = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        let mut iters = 0usize;
        while start.elapsed().as_secs_f64() < MIN_RUN_S {
            work()?;
            iters += 1;
            if iters.is_multiple_of(4) {
                sync();
            }
        }
        sync();
        rates.push((iters * BATCH) as f64 / start.elapsed().as_secs_f64());
    }
    rates.sort_by(f64::total_cmp);
    Ok(rates[rates.len() / 2])
}

fn emit(figure: &str, value: f64) {
    println!(
        "{}",
        serde_json::json!({"bench": "fk", "figure": figure, "value": value, "unit": "configs/s", "batch": BATCH})
    );
}

fn main() -> Result<()> {
    gbc_core::logging::init_logging();
    let mut urdf = None;
    let mut device = Device::Cpu;
    let mut runs = 7usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--device" => match args.next().as_deref() {
                Some("cpu") => device = Device::Cpu,
                Some("cuda") => device = Device::Cuda(0),
                other => bail!("--device: expected cpu or cuda, got {other:?}"),
            },
            "--runs" => {
                let v = args.next().context("--runs needs a value")?;
                runs = v
                    .parse()
                    .with_context(|| format!("--runs: {v:?} is not a count"))?;
                if runs < 5 {
                    bail!("--runs: at least 5 (the figure is a median)");
                }
            }
            _ if urdf.is_none() && !a.starts_with("--") => urdf = Some(PathBuf::from(a)),
            _ => bail!(
                "unexpected argument {a:?}; usage: bench-fk [URDF] [--device cpu|cuda] [--runs N]"
            ),
        }
    }
    if device.is_cuda() && !tch::Cuda::is_available() {
        bail!("--device cuda: no CUDA device visible to libtorch");
    }
    let urdf = match urdf {
        Some(p) => p,
        None => default_urdf()?,
    };
    let model = load_urdf_with(&urdf, &UrdfOptions::kinematics_only())
        .with_context(|| format!("loading {}", urdf.display()))?;
    tch::set_num_threads(2);
    // libgomp's threads spin between ops by default; on a loaded machine (more runnable threads
    // than cores) that makes every small libtorch op orders of magnitude slower. The policy is
    // read when libgomp loads, so it can only be set from outside.
    if std::env::var_os("OMP_WAIT_POLICY").is_none() {
        eprintln!(
            "bench-fk: OMP_WAIT_POLICY is unset (spinning OpenMP threads); on a busy machine run with OMP_WAIT_POLICY=PASSIVE"
        );
    }
    eprintln!(
        "bench-fk: {} ({} links, {} dofs), batch {BATCH}, {runs} runs, rayon threads {}, torch threads 2, tch device {device:?}",
        urdf.display(),
        model.links.len(),
        model.num_dofs(),
        rayon::current_num_threads()
    );
    let q = configs(&model, BATCH);

    // CPU f32 FK.
    let tree = FkTree::new(&model)?;
    let mut out = vec![0.0f32; BATCH * model.links.len() * POSE_DIM];
    let cpu = rate(runs, &|| {}, || Ok(tree.forward_batch(None, &q, &mut out)?))?;
    emit("cpu_f32_configs_per_s", cpu);

    // tch FK.
    let fk = TchFk::new(
        &model,
        TchFkOptions {
            device,
            kind: Kind::Float,
            check_finite: true,
        },
    )?;
    let qt = Tensor::from_slice(&q)
        .reshape([BATCH as i64, model.num_dofs() as i64])
        .to_device(device);
    let sync = move || {
        if let Device::Cuda(i) = device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    let fwd = rate(runs, &sync, || {
        let _guard = tch::no_grad_guard();
        let poses = fk.forward(&qt, None, false)?;
        std::hint::black_box(&poses.pos);
        Ok(())
    })?;
    emit("tch_fwd_configs_per_s", fwd);
    let fwd_bwd = rate(runs, &sync, || {
        let qg = qt.detach().set_requires_grad(true);
        let poses = fk.forward(&qg, None, false)?;
        // A retargeting-like loss on positions and orientations.
        let loss = poses.pos.square().sum(Kind::Float) + poses.rot.select(-1, 0).sum(Kind::Float);
        loss.backward();
        let _grad = std::hint::black_box(qg.grad());
        Ok(())
    })?;
    emit("tch_fwd_bwd_configs_per_s", fwd_bwd);
    Ok(())
}
