//! IK network speed and training time (issue figures), one JSON line per figure:
//!
//! - `ik_frames_per_s`: batched inference, 4,096 poses per call through `IkModel::predict`
//!   (the CPU inference path, [`gbc_retarget::ik::inference`]) on `threads` threads (default
//!   2, this machine's cores); the median of 5 timings of 10 calls, each listed in `runs`;
//! - peer `ik_tch_frames_per_s`: the same calls through libtorch (`IkModel::predict_tch`, the
//!   network's own tch forward, in chunks of 256, on `threads` intra-op threads), and
//!   `ik_vs_tch_speed_ratio`;
//! - `ik_latency_p50_ms`, `ik_latency_p99_ms`: one pose per call (the streaming use,
//!   `IkInference::forward_one` on weights exported once), 2,000 calls after 100 warm-up
//!   calls, on one thread; peer `ik_tch_latency_p50_ms`, `ik_tch_latency_p99_ms` (the same
//!   pose through the tch forward) and `ik_vs_tch_latency_ratio` (of the p50s);
//! - `ik_refined_frames_per_s`, `ik_refined_latency_p50_ms`, `ik_refined_latency_p99_ms`: the
//!   same for the answer the pipeline stores (the network's refined by `convert.refine`, with
//!   the calibrated human targets it needs; [`gbc_retarget::ik::refine`]), the latency through
//!   `Streamer::push` (with the causal filter);
//! - peer `optimize_ik_frames_per_s`: per-frame optimisation IK through the same FK
//!   ([`gbc_retarget::ik::optimize`], 300 Adam iterations per frame, 2,048 frames solved
//!   together: the shape of GMR-style retargeters, which report 35-70 frames/s on desktop
//!   CPUs) and `ik_vs_optimize_speed_ratio`;
//! - `ik_train_s` (with `train=true`, the default): the default training run for the robot
//!   (library split, `IkConfig::for_robot`)
//!   and its held-out errors `ik_test_mean_m`, `ik_test_median_m`.
//!
//! `cargo run --release -p gbc-retarget --bin bench-ik [robot=h1_2] [threads=2]
//! [checkpoint=PATH] [train=false] [peers=false]`

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use gbc_core::config::CliArgs;
use gbc_core::robot::load_robot;
use gbc_retarget::calibration::{CalibrationConfig, MappingIndex, calibrate_cached};
use gbc_retarget::ik::IkLosses;
use gbc_retarget::ik::dataset::{clip_poses, pose_set, targets};
use gbc_retarget::ik::optimize::{OptimizeConfig, optimize};
use gbc_retarget::ik::refine::{RefineConfig, Refiner};
use gbc_retarget::ik::train::{
    IkConfig, IkModel, build_datasets, error_stats, train, training_clips,
};
use gbc_retarget::stream::{PoseFrame, Streamer, percentile};
use tch::{Device, Kind, Tensor};

fn emit(figure: &str, value: f64, unit: &str) {
    println!(r#"{{"bench": "ik", "figure": "{figure}", "value": {value:.4}, "unit": "{unit}"}}"#);
}

/// The median of `runs`, printed with each run.
fn emit_median(figure: &str, mut runs: Vec<f64>, unit: &str) -> f64 {
    let listed = runs
        .iter()
        .map(|r| format!("{r:.1}"))
        .collect::<Vec<_>>()
        .join(", ");
    runs.sort_by(f64::total_cmp);
    let m = runs[runs.len() / 2];
    println!(
        r#"{{"bench": "ik", "figure": "{figure}", "value": {m:.4}, "unit": "{unit}", "runs": [{listed}]}}"#
    );
    m
}

/// Frames per second of `f` on a batch of `n` poses: 5 timings of 10 calls.
fn frames_per_s(n: i64, f: impl Fn() -> Result<Tensor>) -> Result<Vec<f64>> {
    let _ = f()?;
    (0..5)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..10 {
                let q = f()?;
                assert_eq!(q.size()[0], n);
            }
            Ok((10 * n) as f64 / t.elapsed().as_secs_f64())
        })
        .collect()
}

fn main() -> Result<()> {
    // libtorch's OpenMP workers otherwise spin against rayon's threads (re-executes once).
    gbc_core::runtime::ensure_passive_omp();
    gbc_core::runtime::tune_allocator();
    gbc_core::logging::init_logging();
    let mut args = CliArgs::parse(std::env::args().skip(1))?;
    let name = args.take_string("robot").unwrap_or_else(|| "h1_2".into());
    let threads: usize = args.take_parsed("threads")?.unwrap_or(2);
    let do_train = args.take_string("train").is_none_or(|v| v != "false");
    // `peers=false` skips the two slow peers of the batched figures (tch, per-frame
    // optimisation: ~2 minutes here), for a quick look at this path's own figures.
    let peers = args.take_string("peers").is_none_or(|v| v != "false");
    // The inference path's chunks run on rayon's global pool.
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .context("thread pool")?;
    let toml_path = PathBuf::from(format!("assets/robots/{name}/robot.toml"));
    let robot = load_robot(&toml_path).with_context(|| toml_path.display().to_string())?;
    let cal = calibrate_cached(
        &robot,
        &CalibrationConfig::default(),
        Path::new("runs/cache"),
    )?;
    let map = MappingIndex::new(&robot)?;
    let losses = IkLosses::new(&robot, Device::Cpu)?;
    let cfg = IkConfig::for_robot(&robot);

    let (train_clips, test_clips) = training_clips(&cfg.train)?;
    let model = match args.take_string("checkpoint") {
        Some(p) => IkModel::load(Path::new(&p), &robot)?,
        None if do_train => {
            let (tr, va) = build_datasets(&train_clips, &cal, &map, &cfg.train)?;
            let (model, report) = train(&robot, cal.clone(), cfg.clone(), &tr, &va)?;
            emit("ik_train_s", report.train_s, "s");
            let poses: Vec<Tensor> = test_clips.iter().map(|c| clip_poses(c, 1)).collect();
            let test = pose_set(Tensor::cat(&poses, 0), &cal, &map);
            let s = error_stats(&model, &robot, &losses, &test)?;
            emit("ik_test_mean_m", s.mean, "m");
            emit("ik_test_median_m", s.median, "m");
            model
        }
        // The cost of inference does not depend on the weights.
        None => IkModel::new(&robot, cal.clone(), cfg.clone()),
    };

    // Poses of the training clips, tiled to a batch.
    let poses: Vec<Tensor> = train_clips.iter().map(|c| clip_poses(c, 1)).collect();
    let all = Tensor::cat(&poses, 0);
    let batch = all
        .repeat([4096 / all.size()[0] + 1, 1, 1])
        .narrow(0, 0, 4096);
    let n_batch = batch.size()[0];
    let ik_fps = emit_median(
        "ik_frames_per_s",
        frames_per_s(n_batch, || Ok(model.predict(&batch)))?,
        "frames/s",
    );
    tch::set_num_threads(threads as i32);
    if peers {
        let tch_fps = emit_median(
            "ik_tch_frames_per_s",
            frames_per_s(n_batch, || Ok(model.predict_tch(&batch)))?,
            "frames/s",
        );
        emit("ik_vs_tch_speed_ratio", ik_fps / tch_fps, "x");
    }

    // The answer the pipeline stores: the network's, refined (`convert.refine`): the human
    // targets (calibrated FK) and the Gauss-Newton steps on top of the network.
    let refiner = Refiner::new(&robot, &map, RefineConfig::default())?;
    let refined = |p: &Tensor| -> Result<Tensor> {
        let target = targets(p, &model.calibration, &map);
        Ok(refiner.refine(&model.predict(p), &target)?)
    };
    tch::set_num_threads(threads as i32);
    emit_median(
        "ik_refined_frames_per_s",
        frames_per_s(n_batch, || refined(&batch))?,
        "frames/s",
    );

    // Streaming: one pose per call, one thread: the network alone (its weights exported once,
    // `IkInference::forward_one`, as `Streamer` holds them), the same through libtorch (the
    // peer), and the stored answer through `Streamer::push` (network, refinement with the
    // calibrated targets, the causal filter).
    tch::set_num_threads(1);
    let n = all.size()[0];
    let flat: Vec<f64> = Vec::try_from(all.to_kind(Kind::Double).flatten(0, -1))?;
    let flat32: Vec<f32> = flat.iter().map(|&v| v as f32).collect();
    let net = model.inference();
    let mut q = vec![0.0f32; net.num_dofs()];
    let mut streamer = Streamer::new(&robot, &model, &RefineConfig::default())?;
    let mut p50 = [0.0; 3];
    for (m, name) in ["ik_latency", "ik_tch_latency", "ik_refined_latency"]
        .into_iter()
        .enumerate()
    {
        let mut lat = Vec::with_capacity(2000);
        for i in 0..2100 {
            let k = (i % n) as usize;
            let t = Instant::now();
            match m {
                0 => {
                    net.forward_one(&flat32[k * 66..(k + 1) * 66], &mut q);
                    std::hint::black_box(&q);
                }
                1 => {
                    let q = model.predict_tch(&all.narrow(0, k as i64, 1));
                    let _ = q.double_value(&[0, 0]);
                }
                _ => {
                    let f = PoseFrame {
                        poses: flat[k * 66..(k + 1) * 66].to_vec(),
                        trans: [0.0; 3],
                        t: None,
                    };
                    let _ = streamer.push(&f)?;
                }
            }
            if i >= 100 {
                lat.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        p50[m] = percentile(&lat, 50.0);
        emit(&format!("{name}_p50_ms"), p50[m], "ms");
        emit(&format!("{name}_p99_ms"), percentile(&lat, 99.0), "ms");
    }
    emit("ik_vs_tch_latency_ratio", p50[1] / p50[0], "x");

    if !peers {
        return Ok(());
    }
    tch::set_num_threads(threads as i32);
    // Peer: per-frame optimisation of the same objective.
    let set = pose_set(all.narrow(0, 0, n.min(2048)), &cal, &map);
    let t = Instant::now();
    let q = optimize(
        &robot,
        &losses,
        &cfg.loss,
        &set,
        None,
        &OptimizeConfig::default(),
    )?;
    let opt_fps = set.len() as f64 / t.elapsed().as_secs_f64();
    assert_eq!(q.kind(), Kind::Float);
    emit("optimize_ik_frames_per_s", opt_fps, "frames/s");
    emit("ik_vs_optimize_speed_ratio", ik_fps / opt_fps, "x");
    Ok(())
}
