//! `retarget fit|train|eval|replay robot=NAME [key=value ...]`: shape calibration, IK training and
//! evaluation (Hydra-style overrides of [`RetargetConfig`], e.g. `train.steps=2000`).
//!
//! - `fit`: calibrates (cached under `cache=DIR`, default `runs/cache`) and prints the errors.
//! - `train`: calibrates, trains the IK network, writes `out=PATH` (default
//!   `runs/ik/<robot>.safetensors`) and its learning curve beside it
//!   (`<robot>.learning_curve.png`), and prints train / val / held-out errors as JSON. The
//!   training frames come from the built-in library; `train.motions=["library","DIR"]` adds
//!   motion sets of any `input=` form (AMASS or BVH files, folders), and `run` trains its
//!   cached network with the same key.
//! - `eval input=FILE_OR_DIR [checkpoint=PATH]`: Table VI errors (train / val / test) as JSON;
//!   `input` is what `run` takes (a BVH or AMASS `.npz` file, a folder, library clips). `floor=true` adds the errors of
//!   per-frame optimisation IK (`val_floor`, `test_floor`, `floor_iterations=N` Adam steps from
//!   the network's answer, default 300): what the mapping table allows, and its jitter. The
//!   network's own answer is `train` / `val` / `test`; the answer the pipeline stores, refined
//!   by `convert.refine` (Gauss-Newton steps from it, `ik::refine`), is `val_refined` /
//!   `test_refined` with its jitter (`convert.refine.iterations=0` leaves them out).
//!
//! - `replay [dataset=DIR] [clip=NAME,...|clip=FILE.safetensors] [backend=rapier|mujoco]`:
//!   kinematic replay of dataset clips (default dataset `datasets/<robot>`) in the simulator (`gbc_envs::replay`), one JSON line per clip (contact consistency,
//!   label-only / sim-only samples, the median foot height of each kind, the deepest foot
//!   penetration) and a total line.
//!
//! - end to end (no subcommand, or `run`): `retarget robot=h1_2 input=DIR_OR_FILE_OR_LIBRARY
//!   output=datasets/h1_2`: calibration and IK training cached by a hash of their inputs,
//!   conversion of every clip (IK in sequence, post-processing in parallel), one safetensors
//!   file per clip (and its mirror) plus `manifest.json`, `report.json` and per-clip plots in
//!   `output/plots/`. `input` is a BVH / AMASS `.npz` file, a folder searched recursively, or
//!   built-in library clips: `library` (all) or `library:walk,squat`. Finished clips are not
//!   redone on a second run; the exit code is 1 when any clip failed. Overrides of the
//!   conversion go under `convert.` (e.g. `convert.postprocess.fps=30`).
//!
//! - `stream [checkpoint=PATH] [udp=127.0.0.1:9870]`: streaming retargeting, one JSON pose frame
//!   (`{"poses": [66 or 156 axis-angle values], "trans": [x, y, z], "t": optional}`, one AMASS
//!   row) per line on stdin, or per datagram on the UDP socket, answered with one JSON robot frame
//!   (`frame`, `root_pos`, `root_quat` wxyz, `dof_pos`, `t`) per line on stdout or per reply
//!   datagram; the IK network is `checkpoint=` or the cached one of `run`. The per-frame latency
//!   percentiles go to stderr at the end (stdin closed, or an empty datagram).
//!
//! `robot=` is a robot name under `robots=DIR` (default `assets/robots`) or a robot.toml path.
//! `threads=N` (default 2) sets libtorch's intra-op threads and rayon's pool, on which the
//! conversion's clips and the IK training's shards run; neither's result depends on it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use gbc_core::config::{CliArgs, apply_overrides, from_table};
use gbc_core::robot::description::{Robot, load_robot};
use gbc_retarget::MotionClip;
use gbc_retarget::calibration::MappingIndex;
use gbc_retarget::calibration::{CalibrationConfig, calibrate_cached};
use gbc_retarget::convert::pipeline::RunSpec;
use gbc_retarget::human::skeleton::NUM_BODY_JOINTS;
use gbc_retarget::ik::dataset::{clip_poses, pose_set};
use gbc_retarget::ik::optimize::{OptimizeConfig, optimize};
use gbc_retarget::ik::train::end_effector_errors_of;
use gbc_retarget::ik::train::{
    IkConfig, IkModel, build_datasets, error_stats, train, training_clips,
};
use gbc_retarget::ik::{ErrorStats, IkLosses, LossWeights, NetworkConfig, TrainConfig};
use serde::{Deserialize, Serialize};

/// Everything `retarget` can be configured with.
#[derive(Clone, Debug, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RetargetConfig {
    calibration: CalibrationConfig,
    network: NetworkConfig,
    loss: LossWeights,
    train: TrainConfig,
    convert: gbc_retarget::convert::ConvertConfig,
}

fn load(args: &mut CliArgs) -> Result<Robot> {
    let name = args.take_string("robot").context("missing `robot=NAME`")?;
    let dir = PathBuf::from(
        args.take_string("robots")
            .unwrap_or_else(|| "assets/robots".into()),
    );
    let path = if name.ends_with(".toml") {
        PathBuf::from(&name)
    } else {
        dir.join(&name).join("robot.toml")
    };
    load_robot(&path).with_context(|| format!("loading robot `{}`", path.display()))
}

/// The clips of an `input=` argument, resolved like `run` does (files, folders, `library`,
/// `library:NAME,...`).
fn read_inputs(input: &str) -> Result<Vec<MotionClip>> {
    gbc_retarget::convert::pipeline::resolve_inputs(input)?
        .iter()
        .map(|j| gbc_retarget::convert::pipeline::load_motion(&j.source).map_err(Into::into))
        .collect()
}

fn main() -> Result<()> {
    // libtorch's OpenMP workers otherwise spin against rayon's threads (re-executes once).
    gbc_core::runtime::ensure_passive_omp();
    gbc_core::runtime::tune_allocator();
    match run() {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    }
}

fn run() -> Result<i32> {
    gbc_core::logging::init_logging();
    let mut args = CliArgs::parse(std::env::args().skip(1))?;
    // 2 threads by default (libtorch's intra-op threads, and rayon's pool: the conversion's
    // clips and the IK training's shards); `threads=1` avoids OpenMP spin-waits on a busy
    // machine.
    let threads: i32 = args.take_parsed("threads")?.unwrap_or(2);
    if threads < 1 {
        anyhow::bail!("threads={threads}: at least 1");
    }
    tch::set_num_threads(threads);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads as usize)
        .build_global()
        .context("rayon's thread pool")?;
    let stage = args.positional.first().cloned().unwrap_or_default();
    let robot = load(&mut args)?;
    let cache = PathBuf::from(
        args.take_string("cache")
            .unwrap_or_else(|| "runs/cache".into()),
    );
    let default_ckpt = PathBuf::from(format!("runs/ik/{}.safetensors", robot.desc.name));
    let out = args
        .take_string("out")
        .or_else(|| args.take_string("output"))
        .map(PathBuf::from);
    let ckpt = args.take_string("checkpoint").map(PathBuf::from);
    let input = args.take_string("input");
    let udp = args.take_string("udp");
    let floor = args.take_string("floor").is_some_and(|v| v == "true");
    let floor_iterations = match args.take_string("floor_iterations") {
        Some(v) => v.parse::<usize>().map_err(|_| {
            anyhow::anyhow!("`floor_iterations={v}`: expected a whole number of iterations")
        })?,
        None => OptimizeConfig::default().iterations,
    };
    let dataset = args.take_string("dataset").map(PathBuf::from);
    let clip_names = args.take_string("clip");
    let backend = args.take_string("backend");
    // Overrides go onto the full default config, so overriding one field of a section keeps
    // the section's other (pipeline) defaults rather than the field type's own.
    let base = RetargetConfig {
        train: IkConfig::for_robot(&robot).train,
        ..Default::default()
    };
    let mut table =
        toml::Table::try_from(base).context("serializing the default retarget config")?;
    apply_overrides(&mut table, &args.overrides)?;
    let cfg: RetargetConfig = from_table(table, Path::new("<command line>"))?;
    match stage.as_str() {
        "" | "run" => {
            let input = input.context("missing `input=DIR_OR_FILE_OR_library`")?;
            let output = out.context("missing `output=DIR`")?;
            let ik = IkConfig {
                network: cfg.network,
                loss: cfg.loss,
                train: cfg.train,
            };
            let report = gbc_retarget::convert::pipeline::run(&RunSpec {
                robot: &robot,
                calibration: &cfg.calibration,
                ik: &ik,
                convert: &cfg.convert,
                cache: &cache,
                checkpoint: ckpt.as_deref(),
                input: &input,
                output: &output,
            })?;
            println!("{}", serde_json::to_string(&report.summary)?);
            return Ok(i32::from(report.summary.failed > 0));
        }
        "replay" => {
            // `clip=FILE.safetensors` replays one clip file; otherwise clips by name from
            // `dataset=DIR` (default `datasets/<robot>`).
            let one_file = clip_names
                .as_deref()
                .filter(|c| c.ends_with(".safetensors") && dataset.is_none())
                .map(PathBuf::from);
            let dir =
                dataset.unwrap_or_else(|| PathBuf::from(format!("datasets/{}", robot.desc.name)));
            let (clips, clip_names) = match one_file {
                Some(f) => (vec![gbc_core::reference::ReferenceClip::load(&f)?], None),
                None => (
                    gbc_core::reference::ReferenceDataset::load(&dir)?.clips,
                    clip_names,
                ),
            };
            let backend = backend.as_deref().unwrap_or("rapier");
            let kind = match backend {
                "rapier" => gbc_envs::env::BackendKind::Rapier,
                "mujoco" => gbc_envs::env::BackendKind::Mujoco,
                other => anyhow::bail!("backend=`{other}`: expected `rapier` or `mujoco`"),
            };
            let wanted: Option<Vec<&str>> = clip_names.as_deref().map(|c| c.split(',').collect());
            if let Some(w) = &wanted
                && let Some(missing) = w.iter().find(|n| !clips.iter().any(|c| c.name == **n))
            {
                let names: Vec<&str> = clips.iter().map(|c| c.name.as_str()).collect();
                anyhow::bail!(
                    "clip=`{missing}` is not in {} (clips: {})",
                    dir.display(),
                    names.join(", ")
                );
            }
            let mut sim = gbc_envs::replay::replay_backend(&robot, kind)?;
            let (mut agree, mut samples, mut pen) = (0.0, 0.0, 0.0f64);
            for clip in &clips {
                if wanted
                    .as_ref()
                    .is_some_and(|w| !w.contains(&clip.name.as_str()))
                {
                    continue;
                }
                let c = gbc_envs::replay::contact_consistency_with(sim.as_mut(), &robot, clip)?;
                let s = (c.frames * c.per_foot.len()) as f64;
                agree += c.consistency * s;
                samples += s;
                pen = pen.max(c.max_penetration_m);
                println!("{}", serde_json::json!({"clip": clip.name, "replay": c}));
            }
            println!(
                "{}",
                serde_json::json!({"robot": robot.desc.name, "backend": backend,
                    "contact_consistency": agree / samples.max(1.0), "samples": samples,
                    "max_penetration_m": pen})
            );
        }
        "fit" => {
            let cal = calibrate_cached(&robot, &cfg.calibration, &cache)?;
            println!("{}", serde_json::to_string(&cal)?);
        }
        "train" => {
            let cal = calibrate_cached(&robot, &cfg.calibration, &cache)?;
            let map = MappingIndex::new(&robot)?;
            let ik = IkConfig {
                network: cfg.network,
                loss: cfg.loss,
                train: cfg.train,
            };
            let (train_clips, test_clips) = training_clips(&ik.train)?;
            let (tr, va) = build_datasets(&train_clips, &cal, &map, &ik.train)?;
            let (model, report) = train(&robot, cal.clone(), ik, &tr, &va)?;
            let path = out.unwrap_or(default_ckpt);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)?;
            }
            model.save(&path)?;
            let png = gbc_retarget::ik::curve::curve_path(&path);
            gbc_retarget::ik::curve::plot_learning_curve(&png, &report.curve, &robot.desc.name)
                .map_err(|e| anyhow::anyhow!("{}: {e}", png.display()))?;
            let losses = IkLosses::new(&robot, tch::Device::Cpu)?;
            let test = if test_clips.is_empty() {
                None
            } else {
                let poses: Vec<_> = test_clips.iter().map(|c| clip_poses(c, 1)).collect();
                let set = pose_set(tch::Tensor::cat(&poses, 0), &cal, &map);
                Some(error_stats(&model, &robot, &losses, &set)?)
            };
            println!(
                "{}",
                serde_json::json!({"robot": robot.desc.name, "checkpoint": path, "report": report,
                    "held_out_library": test})
            );
        }
        "eval" => {
            let path = ckpt.unwrap_or(default_ckpt);
            let model = IkModel::load(&path, &robot)?;
            let map = MappingIndex::new(&robot)?;
            let losses = IkLosses::new(&robot, tch::Device::Cpu)?;
            let (train_clips, _) = training_clips(&model.config.train).with_context(|| {
                format!(
                    "{}: reading its training motions (`train.motions` {:?}) for the train and \
                     validation rows",
                    path.display(),
                    model.config.train.motions
                )
            })?;
            let (tr, va) =
                build_datasets(&train_clips, &model.calibration, &map, &model.config.train)?;
            let input = input.context("missing `input=FILE_OR_DIR`")?;
            let clips = read_inputs(&input)?;
            let poses: Vec<_> = clips.iter().map(|c| clip_poses(c, 1)).collect();
            let te = pose_set(tch::Tensor::cat(&poses, 0), &model.calibration, &map);
            let row = |s: &PoseSetRef| error_stats(&model, &robot, &losses, s);
            // The network's answer on the validation and test poses, predicted once for every
            // figure below (the floor and the refinement start from it).
            let va_q = model.predict(&va.pose);
            let te_q = model.predict(&te.pose);
            let va_errors = end_effector_errors_of(&robot, &losses, &va_q, &va.target)?;
            let te_errors = end_effector_errors_of(&robot, &losses, &te_q, &te.target)?;
            let mut table = serde_json::json!({"robot": robot.desc.name, "unit": "m",
                "train": row(&tr)?, "val": ErrorStats::of(&va_errors, va.len()),
                "test": ErrorStats::of(&te_errors, te.len())});
            // Which end effector carries the error (mean per link, test input).
            let ee = gbc_retarget::ik::train::end_effector_pairs(&robot, &losses.map);
            let mean_per_link = |errors: &tch::Tensor| -> serde_json::Value {
                let e = errors
                    .view([-1, ee.len() as i64])
                    .mean_dim(0, false, tch::Kind::Double);
                let per_link: serde_json::Map<String, serde_json::Value> = ee
                    .iter()
                    .enumerate()
                    .map(|(i, &p)| {
                        let name = robot.model.links[losses.map.link[p]].name.clone();
                        (name, e.double_value(&[i as i64]).into())
                    })
                    .collect();
                per_link.into()
            };
            table["test_mean_per_link"] = mean_per_link(&te_errors);
            // The network's answer clamped to the URDF limits (what the dataset stores with
            // `convert.refine.iterations=0`). A network trained without `L_limit` can look
            // better unclamped than it is.
            let clamped = losses.clamp_to_limits(&te_q);
            let e = end_effector_errors_of(&robot, &losses, &clamped, &te.target)?;
            table["test_clamped"] = serde_json::to_value(ErrorStats::of(&e, te.len()))?;
            table["test_out_of_limits"] = losses.out_of_limits_fraction(&te_q).into();
            // Smoothness: the mean `||f(p + n) - f(p)|| / ||n||` (rad per rad) at the
            // `L_disturb` noise, the quantity that loss penalises.
            let w = &model.config.loss;
            tch::manual_seed(0);
            let sens = tch::no_grad(|| {
                let q = model.net.forward(&te.pose);
                losses.sensitivity(&model.net, &te.pose, &q, w.noise_std)
            });
            table["test_sensitivity"] = sens.mean(tch::Kind::Double).double_value(&[]).into();
            // Jitter along the input clips: RMS joint acceleration of the raw answer (before
            // the pipeline's filters), beside the input pose's own (joint 0, the root, is
            // canonical there), in rad/s^2.
            let spans: Vec<(i64, f64)> = clips
                .iter()
                .map(|c| (c.num_frames() as i64, c.fps))
                .collect();
            let jitter = gbc_retarget::ik::train::accel_rms;
            if let Some(a) = jitter(&te_q, &spans) {
                table["test_accel_rms_rad_s2"] = a.into();
            }
            if let Some(a) = jitter(&te.pose.narrow(1, 1, NUM_BODY_JOINTS as i64 - 1), &spans) {
                table["test_input_accel_rms_rad_s2"] = a.into();
            }
            if floor {
                // Per-frame optimisation from the network's answer: what the mapping table and
                // the calibration allow at all.
                let cfg = OptimizeConfig {
                    iterations: floor_iterations,
                    ..Default::default()
                };
                for (name, set, init) in [
                    ("val_floor", &va, va_q.shallow_clone()),
                    ("test_floor", &te, te_q.shallow_clone()),
                ] {
                    let q = optimize(&robot, &losses, w, set, Some(&init), &cfg)?;
                    let e = end_effector_errors_of(&robot, &losses, &q, &set.target)?;
                    table[name] = serde_json::to_value(ErrorStats::of(&e, set.len()))?;
                    if name == "test_floor"
                        && let Some(a) = jitter(&q, &spans)
                    {
                        // Frame-by-frame solves do not know their neighbours: their jitter.
                        table["test_floor_accel_rms_rad_s2"] = a.into();
                    }
                }
            }
            if cfg.convert.refine.iterations > 0 {
                // The answer the pipeline stores: the network's, refined (`convert.refine`).
                let refiner = gbc_retarget::ik::refine::Refiner::new(
                    &robot,
                    &losses.map,
                    cfg.convert.refine.clone(),
                )?;
                let q = refiner.refine(&va_q, &va.target)?;
                let e = end_effector_errors_of(&robot, &losses, &q, &va.target)?;
                table["val_refined"] = serde_json::to_value(ErrorStats::of(&e, va.len()))?;
                let q = refiner.refine(&te_q, &te.target)?;
                let e = end_effector_errors_of(&robot, &losses, &q, &te.target)?;
                table["test_refined"] = serde_json::to_value(ErrorStats::of(&e, te.len()))?;
                table["test_refined_mean_per_link"] = mean_per_link(&e);
                if let Some(a) = jitter(&q, &spans) {
                    table["test_refined_accel_rms_rad_s2"] = a.into();
                }
            }
            println!("{table}");
        }
        "stream" => {
            let ik = IkConfig {
                network: cfg.network,
                loss: cfg.loss,
                train: cfg.train,
            };
            let input = String::new();
            let output = PathBuf::new();
            let (model, path) = gbc_retarget::convert::pipeline::ik_model(&RunSpec {
                robot: &robot,
                calibration: &cfg.calibration,
                ik: &ik,
                convert: &cfg.convert,
                cache: &cache,
                checkpoint: ckpt.as_deref(),
                input: &input,
                output: &output,
            })?;
            tracing::info!("streaming with the IK network {}", path.display());
            stream(&robot, &model, &cfg.convert.refine, udp.as_deref())?;
        }
        other => bail!("unknown stage `{other}`; use fit, train, eval, stream or run"),
    }
    Ok(0)
}

type PoseSetRef = gbc_retarget::ik::dataset::PoseSet;

/// `retarget stream`: one JSON pose frame per line on stdin (or per datagram on the UDP socket
/// `udp=ADDR`, answered to its sender), one JSON robot frame per line on stdout (or per reply
/// datagram). A bad frame gets `{"error": ...}` and the stream goes on. At the end (stdin
/// closed; for UDP, an empty datagram) the per-frame latency, from the frame read to its answer
/// written, is printed to stderr as benchmark JSON lines (`stream_latency_p50_ms`,
/// `stream_latency_p99_ms`).
fn stream(
    robot: &Robot,
    model: &IkModel,
    refine: &gbc_retarget::ik::refine::RefineConfig,
    udp: Option<&str>,
) -> Result<()> {
    use std::io::{BufRead, Write};
    use std::time::Instant;
    let mut s = gbc_retarget::stream::Streamer::new(robot, model, refine)?;
    let mut latency_ms = Vec::new();
    let answer = |s: &mut gbc_retarget::stream::Streamer, line: &str| -> String {
        match s.push_json(line.trim()) {
            Ok(f) => serde_json::to_string(&f).unwrap_or_default(),
            Err(e) => serde_json::json!({ "error": e.to_string() }).to_string(),
        }
    };
    match udp {
        None => {
            let stdin = std::io::stdin();
            let mut out = std::io::stdout().lock();
            for line in stdin.lock().lines() {
                let line = line?;
                let t0 = Instant::now();
                if line.trim().is_empty() {
                    continue;
                }
                let reply = answer(&mut s, &line);
                writeln!(out, "{reply}")?;
                out.flush()?;
                latency_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        Some(addr) => {
            let sock = std::net::UdpSocket::bind(addr)
                .with_context(|| format!("udp={addr}: cannot bind"))?;
            tracing::info!("listening on udp {}", sock.local_addr()?);
            let mut buf = vec![0u8; 65536];
            loop {
                let (n, from) = sock.recv_from(&mut buf)?;
                let t0 = Instant::now();
                if n == 0 {
                    break;
                }
                let reply = answer(&mut s, &String::from_utf8_lossy(&buf[..n]));
                sock.send_to(reply.as_bytes(), from)?;
                latency_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    for (figure, p) in [
        ("stream_latency_p50_ms", 50.0),
        ("stream_latency_p99_ms", 99.0),
    ] {
        eprintln!(
            r#"{{"bench": "retarget", "figure": "{figure}", "value": {:.4}, "unit": "ms", "frames": {}}}"#,
            gbc_retarget::stream::percentile(&latency_ms, p),
            latency_ms.len()
        );
    }
    Ok(())
}
