//! Retargeting throughput and dataset load time. Prints one JSON line per figure:
//!
//! - `convert_s_per_motion_min`: seconds of compute (IK network and its refinement +
//!   post-processing + reference
//!   signals + mirror) per minute of 60 fps motion, over the whole built-in library at 60 fps;
//!   the IK network is the cached checkpoint when `checkpoint=PATH` is given, else an untrained
//!   one of the default architecture (the cost does not depend on the weights);
//! - `ik_network_s_per_motion_min`, `ik_refine_s_per_motion_min`: the network alone and its
//!   refinement (`convert.refine`) alone, one thread;
//! - `stream_latency_p50_ms`, `stream_latency_p99_ms`: per-frame latency of streaming
//!   retargeting (JSON line in -> JSON line out, in process) over every library frame at 60 fps;
//! - `contact_consistency`: agreement of the converted clips' foot-contact labels with the
//!   rapier world's ground contacts during kinematic replay (`gbc_envs::replay`; meaningful
//!   with a trained `checkpoint=`), with the two kinds of mismatch;
//! - `dataset_load_s_1000_clips`: `ReferenceDataset::load` of 1,000 clips (`frames=` per clip,
//!   default 250 = 5 s at 50 fps) written to a temporary folder.
//!
//! `cargo run --release -p gbc-retarget --bin bench-retarget [robot=h1_2] [frames=250]
//! [threads=1] [workers=N] [checkpoint=runs/cache/ik/....safetensors]` (`workers`: clips converted
//! at a time, default one per core; `threads`: torch intra-op threads when `workers=1`)

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;

use gbc_core::config::CliArgs;
use gbc_core::reference::signals::{SignalOptions, Trajectory, clip_from_trajectory};
use gbc_core::reference::{Manifest, ReferenceDataset};
use gbc_core::robot::load_robot;
use gbc_retarget::calibration::{CalibrationConfig, calibrate_cached};
use gbc_retarget::convert::{ConvertConfig, Converter, finish_clip, par_convert};
use gbc_retarget::human::skeleton::HumanSkeleton;
use gbc_retarget::ik::train::{IkConfig, IkModel};
use gbc_retarget::motion::library;

fn emit(figure: &str, value: f64, unit: &str) {
    println!(
        r#"{{"bench": "retarget", "figure": "{figure}", "value": {value:.4}, "unit": "{unit}"}}"#
    );
}

fn main() -> Result<()> {
    // libtorch's OpenMP workers otherwise spin against rayon's threads (re-executes once).
    gbc_core::runtime::ensure_passive_omp();
    gbc_core::runtime::tune_allocator();
    gbc_core::logging::init_logging();
    let mut args = CliArgs::parse(std::env::args().skip(1))?;
    let name = args.take_string("robot").unwrap_or_else(|| "h1_2".into());
    let frames: usize = args.take_parsed("frames")?.unwrap_or(250);
    let threads: i32 = args
        .take_parsed("threads")?
        // One intra-op thread: on the shared 2-core machine 2 threads measured ~5x slower
        // (OpenMP spin-waits against the other processes).
        .unwrap_or(1);
    tch::set_num_threads(threads);
    let workers: usize = args
        .take_parsed("workers")?
        .unwrap_or_else(rayon::current_num_threads);
    if workers < 1 {
        anyhow::bail!("workers={workers}: at least 1");
    }
    let toml_path = PathBuf::from(format!("assets/robots/{name}/robot.toml"));
    let robot = load_robot(&toml_path).with_context(|| toml_path.display().to_string())?;

    // Conversion of the library at 60 fps.
    let model = match args.take_string("checkpoint") {
        Some(p) => IkModel::load(Path::new(&p), &robot)?,
        None => {
            tracing::warn!(
                "no checkpoint=: an untrained IK network (the timings hold; contact_consistency \
                 and the poses do not mean much)"
            );
            let cal = calibrate_cached(
                &robot,
                &CalibrationConfig::default(),
                Path::new("runs/cache"),
            )?;
            IkModel::new(&robot, cal, IkConfig::for_robot(&robot))
        }
    };
    let skel = HumanSkeleton::default();
    let clips = library::clip_names()
        .iter()
        .map(|n| library::generate_with(n, &skel, 60.0))
        .collect::<gbc_retarget::Result<Vec<_>>>()?;
    let motion_min: f64 = clips.iter().map(|c| c.duration()).sum::<f64>() / 60.0;
    // The network alone, for the breakdown.
    let t = Instant::now();
    for c in &clips {
        let _ = model.predict(&gbc_retarget::ik::dataset::clip_poses(c, 1));
    }
    emit(
        "ik_network_s_per_motion_min",
        t.elapsed().as_secs_f64() / motion_min,
        "s/min",
    );
    let cfg = ConvertConfig::default();
    let conv = Converter::new(&robot, &model, &cfg.refine)?;
    // The refinement of the network's answer alone (`convert.refine`), on the same clips.
    let answers = clips
        .iter()
        .map(|c| {
            let set = gbc_retarget::ik::dataset::pose_set(
                gbc_retarget::ik::dataset::clip_poses(c, 1),
                &model.calibration,
                &conv.map,
            );
            (model.predict(&set.pose), set.target)
        })
        .collect::<Vec<_>>();
    let t = Instant::now();
    for (q, target) in &answers {
        let _ = conv.refiner.refine(q, target)?;
    }
    emit(
        "ik_refine_s_per_motion_min",
        t.elapsed().as_secs_f64() / motion_min,
        "s/min",
    );
    // Clips in parallel as `retarget` converts them (`workers=`, default one per core).
    let t = Instant::now();
    let raws = par_convert(&robot, &model, &cfg.refine, &clips, workers, |c, clip| {
        c.raw_clip(clip, &clip.name)
    })?
    .into_iter()
    .collect::<gbc_retarget::Result<Vec<_>>>()?;
    let ik_s = t.elapsed().as_secs_f64();
    let fin = conv.finisher();
    let t = Instant::now();
    let done = raws
        .into_par_iter()
        .map(|r| finish_clip(&fin, r, &cfg))
        .collect::<gbc_retarget::Result<Vec<_>>>()?;
    let pp_s = t.elapsed().as_secs_f64();
    let out_frames: usize = done.iter().map(|c| c.clip.num_frames).sum();
    emit(
        "convert_s_per_motion_min",
        (ik_s + pp_s) / motion_min,
        "s/min",
    );
    emit("convert_ik_s_per_motion_min", ik_s / motion_min, "s/min");
    emit(
        "convert_postprocess_s_per_motion_min",
        pp_s / motion_min,
        "s/min",
    );
    emit("convert_output_frames", out_frames as f64, "frames");

    // Kinematic replay of every converted clip in the rapier world: the contact labels vs the
    // simulator's ground contacts, over all (frame, foot) samples.
    let replays = done
        .par_iter()
        .map(|c| gbc_envs::replay::contact_consistency(&robot, &c.clip))
        .collect::<gbc_core::Result<Vec<_>>>()?;
    let samples: f64 = replays
        .iter()
        .map(|r| (r.frames * r.per_foot.len()) as f64)
        .sum();
    let agree: f64 = replays
        .iter()
        .map(|r| r.consistency * (r.frames * r.per_foot.len()) as f64)
        .sum();
    emit("contact_consistency", agree / samples.max(1.0), "fraction");
    let (lo, so): (usize, usize) = replays
        .iter()
        .fold((0, 0), |a, r| (a.0 + r.label_only, a.1 + r.sim_only));
    emit(
        "contact_label_only_fraction",
        lo as f64 / samples.max(1.0),
        "fraction",
    );
    emit(
        "contact_sim_only_fraction",
        so as f64 / samples.max(1.0),
        "fraction",
    );

    // Streaming: every library frame at 60 fps as a JSON line through `Streamer::push_json`
    // (parse, IK network on one frame and its refinement, causal filter, limits) and back to a JSON line; the
    // latency per frame, after 60 warm-up frames.
    let mut s = gbc_retarget::stream::Streamer::new(&robot, &model, &cfg.refine)?;
    let mut lat = Vec::new();
    let lines: Vec<String> = clips
        .iter()
        .flat_map(|c| {
            (0..c.num_frames()).map(move |f| {
                let frame = gbc_retarget::stream::PoseFrame {
                    poses: c.rotations[f][..22]
                        .iter()
                        .flat_map(|r| r.to_array())
                        .collect(),
                    trans: c.root_translation[f].to_array(),
                    t: None,
                };
                serde_json::to_string(&frame).unwrap_or_default()
            })
        })
        .collect();
    for (i, line) in lines.iter().enumerate() {
        let t = Instant::now();
        let out = s.push_json(line)?;
        let text = serde_json::to_string(&out)?;
        std::hint::black_box(text);
        if i >= 60 {
            lat.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    for (figure, p) in [
        ("stream_latency_p50_ms", 50.0),
        ("stream_latency_p99_ms", 99.0),
    ] {
        emit(figure, gbc_retarget::stream::percentile(&lat, p), "ms");
    }

    // Dataset load: 1,000 clips of a synthetic (in-place swaying) trajectory.
    let nd = robot.model.num_dofs();
    let fps = 50.0f32;
    let root_pos: Vec<[f32; 3]> = (0..frames)
        .map(|t| {
            [
                0.01 * t as f32,
                0.0,
                robot.resolved.default_root_height as f32,
            ]
        })
        .collect();
    let root_quat = vec![[1.0, 0.0, 0.0, 0.0]; frames];
    let dof_pos: Vec<f32> = (0..frames)
        .flat_map(|t| {
            let s = (t as f32 / fps * 2.0).sin();
            robot.resolved.q0.iter().map(move |q| *q as f32 + 0.1 * s)
        })
        .collect();
    debug_assert_eq!(dof_pos.len(), frames * nd);
    let base = clip_from_trajectory(
        &robot.model,
        &robot.resolved.feet,
        "synthetic",
        &Trajectory {
            fps,
            root_pos_w: &root_pos,
            root_quat_w: &root_quat,
            dof_pos: &dof_pos,
        },
        &SignalOptions::default(),
    )?;
    let dir = tempfile::tempdir()?;
    let mut man = Manifest::new(
        &robot.desc.name,
        fps,
        base.dof_names.clone(),
        base.link_names.clone(),
        base.feet.clone(),
    );
    let bytes = base.to_safetensors()?;
    let entries: Vec<_> = (0..1000)
        .into_par_iter()
        .map(|i| {
            let mut c = base.clone();
            c.name = format!("clip_{i:04}");
            let file = format!("{}.safetensors", c.name);
            c.save(&dir.path().join(&file))
                .map(|_| Manifest::entry(&c, &file, None))
        })
        .collect::<gbc_core::Result<_>>()?;
    man.clips = entries;
    man.save(dir.path())?;
    let t = Instant::now();
    let ds = ReferenceDataset::load(dir.path())?;
    let load_s = t.elapsed().as_secs_f64();
    assert_eq!(ds.clips.len(), 1000);
    emit("dataset_load_s_1000_clips", load_s, "s");
    emit("dataset_clip_bytes", bytes.len() as f64, "bytes");
    Ok(())
}
