//! Replay of a fixed-base PD dynamics fixture (`fixtures/dynamics/*_fixed_base_pd.json`, made
//! with MuJoCo at 1e-5 s): same model, same targets, either backend at its control step;
//! reports the joint-angle error against the reference trajectory.

use gbc_core::physics::{BaseMode, DofDrive, PhysicsOptions, RobotStateBatch, SelfCollision};
use gbc_core::robot::RobotModel;
use gbc_core::{CoreError, Result};
use serde::Deserialize;
use std::path::Path;

use super::{NO_MUJOCO, build_backend};
use crate::env::BackendKind;

#[derive(Deserialize)]
struct Fixture {
    joint_names: Vec<String>,
    model: FixtureModel,
    controller: Controller,
    target: Target,
    samples: Vec<Sample>,
}

#[derive(Deserialize)]
struct FixtureModel {
    root_link_pose: RootPose,
    gravity: [f64; 3],
}

#[derive(Deserialize)]
struct RootPose {
    pos: [f64; 3],
    quat_wxyz: [f64; 4],
}

#[derive(Deserialize)]
struct Controller {
    kp: f64,
    kd: f64,
    effort_limit: Vec<f64>,
}

#[derive(Deserialize)]
struct Target {
    q0: Vec<f64>,
    #[serde(rename = "A")]
    a: Vec<f64>,
    f_hz: Vec<f64>,
    phi: Vec<f64>,
}

#[derive(Deserialize)]
struct Sample {
    t: f64,
    q: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct FidelityReport {
    /// RMS joint-angle error over all compared samples and joints (rad).
    pub rms_rad: f64,
    pub max_abs_rad: f64,
    /// Largest overshoot of an effort limit by the applied torque (N m), from the implicit
    /// damping's end-of-step velocity.
    pub max_effort_excess: f64,
    pub samples: usize,
    /// Mean wall time per physics step (s).
    pub step_seconds: f64,
}

/// Replays the fixture for `duration` s (at most the fixture's length) with physics step `dt`
/// in `backend` (both get the same drives, options and targets).
pub fn replay_fixture(
    backend: BackendKind,
    model: &RobotModel,
    fixture: &Path,
    dt: f64,
    substeps: usize,
    duration: f64,
) -> Result<FidelityReport> {
    let text = std::fs::read_to_string(fixture).map_err(|e| CoreError::io(fixture, e))?;
    let fx: Fixture = serde_json::from_str(&text).map_err(|e| CoreError::Config {
        path: fixture.to_path_buf(),
        field: "(json)".into(),
        message: e.to_string(),
    })?;
    let bad = |field: &str, message: String| CoreError::Config {
        path: fixture.to_path_buf(),
        field: field.into(),
        message,
    };
    let n = fx.joint_names.len();
    for (name, len) in [
        ("controller.effort_limit", fx.controller.effort_limit.len()),
        ("target.q0", fx.target.q0.len()),
        ("target.A", fx.target.a.len()),
        ("target.f_hz", fx.target.f_hz.len()),
        ("target.phi", fx.target.phi.len()),
    ] {
        if len != n {
            return Err(bad(name, format!("{len} values for {n} joints")));
        }
    }
    if n != model.num_dofs() {
        return Err(bad(
            "joint_names",
            format!("{n} joints, model has {} DoFs", model.num_dofs()),
        ));
    }
    // Fixture joint j -> model DoF.
    let map: Vec<usize> = fx
        .joint_names
        .iter()
        .map(|name| {
            model
                .dof_index(name)
                .ok_or_else(|| bad("joint_names", format!("`{name}` is not a DoF")))
        })
        .collect::<Result<_>>()?;

    let mut drives = DofDrive::uniform(model, fx.controller.kp, fx.controller.kd);
    for (j, &d) in map.iter().enumerate() {
        drives[d].effort_limit = fx.controller.effort_limit[j];
    }
    let per_sample = ((0.01 / dt).round() as usize).max(1);
    let options = PhysicsOptions {
        dt,
        decimation: 1,
        substeps,
        base: BaseMode::Fixed {
            pos: fx.model.root_link_pose.pos,
            quat: fx.model.root_link_pose.quat_wxyz,
        },
        ground: None,
        self_collision: SelfCollision::Off,
        joint_limits: false,
        gravity: fx.model.gravity,
        max_speed: 1e3,
        ..Default::default()
    };
    let mut sim =
        build_backend(backend, model, &drives, &options, 1)?.ok_or_else(|| CoreError::Invalid {
            context: fixture.display().to_string(),
            message: NO_MUJOCO.into(),
        })?;
    let mut comps = sim.new_components();
    let target = |t: f64, out: &mut [f32]| {
        for (j, &d) in map.iter().enumerate() {
            let tg = &fx.target;
            out[d] = (tg.q0[j]
                + tg.a[j] * (2.0 * std::f64::consts::PI * tg.f_hz[j] * t + tg.phi[j]).sin())
                as f32;
        }
    };
    let mut q0 = vec![0.0f32; n];
    target(0.0, &mut q0);
    sim.reset_worlds(
        &[0],
        &RobotStateBatch::repeat(1, [0.0; 3], [1.0, 0.0, 0.0, 0.0], &q0),
        &mut comps,
    )?;

    let steps = ((duration.min(fx.samples.last().map_or(0.0, |s| s.t)) / dt).round()) as usize;
    let effort: Vec<f64> = drives.iter().map(|d| d.effort_limit).collect();
    let (mut sum2, mut max_abs, mut count, mut excess) = (0.0f64, 0.0f64, 0usize, 0.0f64);
    let mut compare = |q: &[f32], sample: &Sample| {
        for (j, &d) in map.iter().enumerate() {
            let e = q[d] as f64 - sample.q[j];
            sum2 += e * e;
            max_abs = max_abs.max(e.abs());
            count += 1;
        }
    };
    compare(&comps.joints.pos, &fx.samples[0]);
    let start = std::time::Instant::now();
    for k in 0..steps {
        let t = k as f64 * dt;
        target(t, &mut comps.targets.pos);
        sim.step(&mut comps);
        if comps.invalid[0] != 0 {
            return Err(CoreError::Invalid {
                context: fixture.display().to_string(),
                message: format!("simulation diverged at t = {t:.3} s"),
            });
        }
        for (d, &tau) in comps.joints.applied_torque.iter().enumerate() {
            excess = excess.max(tau.abs() as f64 - effort[d]);
        }
        if (k + 1) % per_sample == 0 {
            let si = (k + 1) / per_sample;
            if let Some(s) = fx.samples.get(si) {
                compare(&comps.joints.pos, s);
            }
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    Ok(FidelityReport {
        rms_rad: (sum2 / count.max(1) as f64).sqrt(),
        max_abs_rad: max_abs,
        max_effort_excess: excess.max(0.0),
        samples: count / n.max(1),
        step_seconds: elapsed / steps.max(1) as f64,
    })
}
