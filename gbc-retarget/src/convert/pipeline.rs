//! The end-to-end `retarget` run: inputs -> calibration (cached) -> IK network (cached) ->
//! conversion of every clip -> reference dataset + `report.json` + plots.
//!
//! Resume: each finished clip is recorded in `manifest.json` (written atomically after every
//! clip), keyed by the SHA-256 of its source; a clip whose entry, file(s) and source hash are
//! already there is not redone, as long as the pipeline config and the IK checkpoint are the
//! same as the manifest's (otherwise everything is redone).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use gbc_core::reference::{MANIFEST_FILE, Manifest, ReferenceClip};
use gbc_core::robot::description::Robot;

use super::{ClipReport, ConvertConfig, Converter, RawClip, finish_clip, plot};
use crate::calibration::{CalibrationConfig, MappingIndex, calibrate_cached};
use crate::ik::train::{IkConfig, IkModel, build_datasets, train, training_clips};
use crate::motion::inputs::hex;
pub use crate::motion::inputs::{Job, Source, load_motion, resolve_inputs, sanitize};

/// File name of the run report, beside `manifest.json`.
pub const REPORT_FILE: &str = "report.json";

/// What to run.
pub struct RunSpec<'a> {
    pub robot: &'a Robot,
    pub calibration: &'a CalibrationConfig,
    pub ik: &'a IkConfig,
    pub convert: &'a ConvertConfig,
    pub cache: &'a Path,
    /// Use this IK checkpoint instead of the cached / trained one.
    pub checkpoint: Option<&'a Path>,
    /// A file, a folder (searched recursively for `.bvh` / `.npz`), `library`,
    /// `library:NAME,NAME` or one library clip name.
    pub input: &'a str,
    pub output: &'a Path,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Converted,
    /// Already in the dataset from an earlier run.
    Resumed,
    Failed,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClipOutcome {
    pub name: String,
    pub source: String,
    pub status: Status,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<ClipReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub files: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plot: Option<String>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Summary {
    pub robot: String,
    pub output: String,
    pub clips: usize,
    pub converted: usize,
    pub resumed: usize,
    pub failed: usize,
    /// Seconds of motion in the dataset's clips of this input (without mirrors; resumed clips
    /// count with their earlier report).
    pub motion_s: f64,
    pub ee_error_mean_m: Option<f64>,
    pub with_cycle: usize,
    pub with_contacts: usize,
    pub warnings: usize,
    /// Calibration and IK network: loaded from the cache, or fitted and trained.
    pub ik_model_s: f64,
    pub ik_s: f64,
    pub postprocess_s: f64,
    /// Kinematic replay of the clips converted now (contact consistency).
    pub replay_s: f64,
    /// Agreement of the contact labels with the simulator's ground contacts during kinematic
    /// replay, over every (frame, foot) of the clips with a replay (paper: 94.8%).
    pub contact_consistency: Option<f64>,
    pub total_s: f64,
    /// Seconds of compute (IK + post-processing + writing) per minute of motion converted now.
    pub convert_s_per_motion_min: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub summary: Summary,
    pub ik_checkpoint: String,
    pub clips: Vec<ClipOutcome>,
}

fn source_name(s: &Source) -> String {
    match s {
        Source::File(f) => f.display().to_string(),
        Source::Library(n) => format!("library:{n}"),
    }
}

/// The trained IK network for `robot`: `checkpoint` if given, else the cache entry keyed by the
/// calibration and IK config, trained (and cached) when missing.
pub fn ik_model(spec: &RunSpec) -> Result<(IkModel, PathBuf)> {
    let robot = spec.robot;
    if let Some(p) = spec.checkpoint {
        let m = IkModel::load(p, robot).with_context(|| format!("loading {}", p.display()))?;
        return Ok((m, p.to_path_buf()));
    }
    let cal = calibrate_cached(robot, spec.calibration, spec.cache)?;
    let mut h = Sha256::new();
    h.update(b"gbc-ik-train-v1\0");
    h.update(cal.hash.as_bytes());
    h.update(serde_json::to_string(spec.ik)?.as_bytes());
    h.update(crate::motion::library::clip_names().join(",").as_bytes());
    // The default (the library alone) keys as before the key existed; motion files key by
    // their contents, so an edited take retrains.
    if !spec.ik.train.is_library_only() {
        for sha in crate::motion::inputs::motion_sets_sha256(&spec.ik.train.motions)? {
            h.update(sha.as_bytes());
        }
    }
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    let hash = hex(&h.finalize());
    let path =
        spec.cache
            .join("ik")
            .join(format!("{}-{}.safetensors", robot.desc.name, &hash[..16]));
    if path.is_file() {
        match IkModel::load(&path, robot) {
            Ok(m) => {
                tracing::info!("IK network from cache {}", path.display());
                return Ok((m, path));
            }
            Err(e) => tracing::warn!(
                "{}: unusable cached network ({e}), retraining",
                path.display()
            ),
        }
    }
    tracing::info!(
        "training the IK network ({} steps; cached at {})",
        spec.ik.train.steps,
        path.display()
    );
    let map = MappingIndex::new(robot)?;
    let (train_clips, _) = training_clips(&spec.ik.train)?;
    let (tr, va) = build_datasets(&train_clips, &cal, &map, &spec.ik.train)?;
    let (model, report) = train(robot, cal, spec.ik.clone(), &tr, &va)?;
    tracing::info!("IK trained: {}", serde_json::to_string(&report)?);
    model.save(&path)?;
    let png = crate::ik::curve::curve_path(&path);
    match crate::ik::curve::plot_learning_curve(&png, &report.curve, &robot.desc.name) {
        Ok(()) => tracing::info!("IK learning curve: {}", png.display()),
        Err(e) => tracing::warn!("{}: learning curve not drawn: {e}", png.display()),
    }
    Ok((model, path))
}

/// Revision of what the conversion computes from the same config and network; bumped with
/// every change of its output, so that a resumed run redoes datasets an older build wrote
/// (2: root grounding to `ground_height`, contact labels at 5 mm, the second planting pass).
pub const PIPELINE_REVISION: u32 = 2;

/// The pipeline identity stored in the manifest: a changed config, network or
/// [`PIPELINE_REVISION`] redoes all clips.
fn pipeline_json(spec: &RunSpec, ckpt_sha: &str) -> serde_json::Value {
    serde_json::json!({
        "convert": spec.convert,
        "ik_checkpoint_sha256": ckpt_sha,
        "revision": PIPELINE_REVISION,
        "version": format!("gbc-retarget {}", env!("CARGO_PKG_VERSION")),
    })
}

fn file_of(name: &str) -> String {
    format!("{name}.safetensors")
}

/// Runs the whole conversion; the report is also written to `output/report.json`.
pub fn run(spec: &RunSpec) -> Result<RunReport> {
    let t0 = Instant::now();
    let robot = spec.robot;
    let jobs = resolve_inputs(spec.input)?;
    let t_cal = Instant::now();
    let (model, ckpt) = ik_model(spec)?;
    let ik_model_s = t_cal.elapsed().as_secs_f64();
    let ckpt_sha = hex(&Sha256::digest(
        std::fs::read(&ckpt).with_context(|| format!("reading {}", ckpt.display()))?,
    ));
    let out = spec.output;
    std::fs::create_dir_all(out.join("plots"))
        .with_context(|| format!("creating {}", out.display()))?;
    let pipeline = pipeline_json(spec, &ckpt_sha);
    let fps = spec.convert.postprocess.fps as f32;
    let names = |v: Vec<&str>| v.into_iter().map(String::from).collect::<Vec<_>>();
    let fresh = || {
        let mut m = Manifest::new(
            &robot.desc.name,
            fps,
            names(robot.model.dof_names()),
            robot.model.links.iter().map(|l| l.name.clone()).collect(),
            robot
                .resolved
                .feet
                .iter()
                .map(|&f| robot.model.links[f].name.clone())
                .collect(),
        );
        m.pipeline = pipeline.clone();
        m
    };
    let manifest = match Manifest::load(out) {
        Ok(m) => {
            let f = fresh();
            let same = m.robot == f.robot
                && m.dof_names == f.dof_names
                && m.link_names == f.link_names
                && m.feet == f.feet
                && (m.fps - f.fps).abs() < 1e-6
                && m.pipeline == f.pipeline;
            if same {
                m
            } else {
                tracing::warn!(
                    "{}: robot or pipeline changed since the last run; converting every clip again",
                    out.join(MANIFEST_FILE).display()
                );
                f
            }
        }
        Err(_) => fresh(),
    };
    let done = |job: &Job, m: &Manifest| {
        let entry = m.clips.iter().find(|e| e.name == job.name);
        let ok = entry.is_some_and(|e| {
            e.source_sha256.as_deref() == Some(job.sha256.as_str()) && out.join(&e.file).is_file()
        });
        let mirror_ok = !spec.convert.mirror
            || m.clips.iter().any(|e| {
                e.mirror_of.as_deref() == Some(job.name.as_str()) && out.join(&e.file).is_file()
            });
        ok && mirror_ok
    };
    // Per-clip reports of the last run, kept for the clips resumed now.
    let previous: BTreeMap<String, ClipOutcome> = std::fs::read_to_string(out.join(REPORT_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| serde_json::from_value::<Vec<ClipOutcome>>(v["clips"].clone()).ok())
        .map(|v| v.into_iter().map(|o| (o.name.clone(), o)).collect())
        .unwrap_or_default();
    let mut outcomes: Vec<ClipOutcome> = vec![];
    let mut pending = vec![];
    for job in &jobs {
        if done(job, &manifest) {
            let old = previous.get(&job.name);
            let files = manifest
                .clips
                .iter()
                .filter(|e| e.name == job.name || e.mirror_of.as_deref() == Some(&job.name))
                .map(|e| e.file.clone())
                .collect();
            outcomes.push(ClipOutcome {
                name: job.name.clone(),
                source: source_name(&job.source),
                status: Status::Resumed,
                report: old.and_then(|o| o.report.clone()),
                error: None,
                files,
                plot: old.and_then(|o| o.plot.clone()),
            });
        } else {
            pending.push(job.clone());
        }
    }
    let manifest = Mutex::new(manifest);
    let failed = |job: &Job, e: String| ClipOutcome {
        name: job.name.clone(),
        source: source_name(&job.source),
        status: Status::Failed,
        report: None,
        error: Some(e),
        files: vec![],
        plot: None,
    };

    // Stage 1: reading and IK, clips in parallel (one network copy per core, see
    // `par_convert`), results in job order.
    let conv = Converter::new(robot, &model, &spec.convert.refine)?;
    let t_ik = Instant::now();
    let bar = gbc_core::logging::progress_bar(pending.len() as u64, "IK");
    let results = crate::convert::par_convert(
        robot,
        &model,
        &spec.convert.refine,
        &pending,
        rayon::current_num_threads(),
        |c, job| {
            let r = load_motion(&job.source).and_then(|m| c.raw_clip(&m, &job.name));
            bar.inc(1);
            r
        },
    )?;
    let mut raws: Vec<(Job, RawClip)> = vec![];
    for (job, r) in pending.iter().zip(results) {
        match r {
            Ok(raw) => raws.push((job.clone(), raw)),
            Err(e) => {
                tracing::warn!("{}: {e}", job.name);
                outcomes.push(failed(job, e.to_string()));
            }
        }
    }
    bar.finish_and_clear();
    let ik_s = t_ik.elapsed().as_secs_f64();

    // Stage 2, in parallel: post-processing, signals, files, plots.
    let t_pp = Instant::now();
    let fin = conv.finisher();
    let bar = gbc_core::logging::progress_bar(raws.len() as u64, "post-process");
    let done_now: Vec<(ClipOutcome, Option<ReferenceClip>)> = raws
        .into_par_iter()
        .map(|(job, raw)| {
            let r = (|| -> Result<(ClipOutcome, Option<ReferenceClip>)> {
                let c = finish_clip(&fin, raw, spec.convert)?;
                let mut clips: Vec<&ReferenceClip> = vec![&c.clip];
                clips.extend(c.mirror.as_ref());
                for clip in &clips {
                    clip.save(&out.join(file_of(&clip.name)))?;
                }
                let plot_rel = format!("plots/{}.png", job.name);
                let mut report = c.report.clone();
                let plot = match plot::plot_clip(&out.join(&plot_rel), &c.clip, &c.raw) {
                    Ok(()) => Some(plot_rel),
                    Err(e) => {
                        report.warnings.push(format!("plot failed: {e}"));
                        None
                    }
                };
                let mut m = manifest
                    .lock()
                    .map_err(|_| anyhow::anyhow!("manifest lock"))?;
                m.clips
                    .retain(|e| e.name != job.name && e.mirror_of.as_deref() != Some(&job.name));
                for clip in &clips {
                    m.clips.push(Manifest::entry(
                        clip,
                        &file_of(&clip.name),
                        Some(job.sha256.clone()),
                    ));
                }
                m.clips.sort_by(|a, b| a.name.cmp(&b.name));
                m.save(out)?;
                let outcome = ClipOutcome {
                    name: job.name.clone(),
                    source: source_name(&job.source),
                    status: Status::Converted,
                    report: Some(report),
                    error: None,
                    files: clips.iter().map(|c| file_of(&c.name)).collect(),
                    plot,
                };
                Ok((outcome, Some(c.clip)))
            })();
            bar.inc(1);
            r.unwrap_or_else(|e| {
                tracing::warn!("{}: {e:#}", job.name);
                (failed(&job, format!("{e:#}")), None)
            })
        })
        .collect();
    bar.finish_and_clear();
    let postprocess_s = t_pp.elapsed().as_secs_f64();

    // Stage 3, in parallel: kinematic replay in the simulator (contact consistency). A replay
    // that fails is a warning: the clip itself is fine.
    let t_replay = Instant::now();
    let bar = gbc_core::logging::progress_bar(done_now.len() as u64, "replay");
    let done_now: Vec<ClipOutcome> = done_now
        .into_par_iter()
        .map(|(mut o, clip)| {
            if let (Some(clip), Some(report)) = (clip, o.report.as_mut()) {
                match gbc_envs::replay::contact_consistency(robot, &clip) {
                    Ok(c) => report.contact_replay = Some(c),
                    Err(e) => report
                        .warnings
                        .push(format!("kinematic replay failed: {e}")),
                }
            }
            bar.inc(1);
            o
        })
        .collect();
    bar.finish_and_clear();
    let replay_s = t_replay.elapsed().as_secs_f64();
    outcomes.extend(done_now);
    outcomes.sort_by(|a, b| a.name.cmp(&b.name));

    let reports: Vec<&ClipReport> = outcomes.iter().filter_map(|o| o.report.as_ref()).collect();
    let motion_s: f64 = reports.iter().map(|r| r.duration_s as f64).sum();
    let count = |s: fn(&ClipOutcome) -> bool| outcomes.iter().filter(|o| s(o)).count();
    let mut summary = Summary {
        robot: robot.desc.name.clone(),
        output: out.display().to_string(),
        clips: outcomes.len(),
        converted: count(|o| matches!(o.status, Status::Converted)),
        resumed: count(|o| matches!(o.status, Status::Resumed)),
        failed: count(|o| matches!(o.status, Status::Failed)),
        motion_s,
        ee_error_mean_m: (!reports.is_empty())
            .then(|| reports.iter().map(|r| r.ee_error_mean_m).sum::<f64>() / reports.len() as f64),
        with_cycle: reports.iter().filter(|r| r.cycle.is_some()).count(),
        with_contacts: reports
            .iter()
            .filter(|r| r.contact_frames.iter().any(|&c| c > 0))
            .count(),
        warnings: reports.iter().map(|r| r.warnings.len()).sum(),
        ik_model_s,
        ik_s,
        postprocess_s,
        replay_s,
        contact_consistency: {
            let (agree, samples) = reports
                .iter()
                .filter_map(|r| r.contact_replay.as_ref())
                .map(|c| {
                    let s = (c.frames * c.per_foot.len()) as f64;
                    (c.consistency * s, s)
                })
                .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
            (samples > 0.0).then(|| agree / samples)
        },
        total_s: 0.0,
        convert_s_per_motion_min: {
            let fresh: f64 = outcomes
                .iter()
                .filter(|o| matches!(o.status, Status::Converted))
                .filter_map(|o| o.report.as_ref())
                .map(|r| r.duration_s as f64)
                .sum();
            (fresh > 0.0).then(|| (ik_s + postprocess_s) / (fresh / 60.0))
        },
    };
    summary.total_s = t0.elapsed().as_secs_f64();
    let report = RunReport {
        summary,
        ik_checkpoint: ckpt.display().to_string(),
        clips: outcomes,
    };
    gbc_core::io::atomic_write_json(&out.join(REPORT_FILE), &report)?;
    Ok(report)
}
