//! Cost of the managers' part of a control step (everything but the physics), for a humanoid
//! sized problem: 4096 envs, 27 DoFs, 30 links, the full example config plus more terms.
//! Prints one JSON line per figure.

use std::path::Path;
use std::time::Instant;

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_managers::{Managers, ManagersCfg, TermRegistry, testing};

const N: usize = 4096;
const D: usize = 27;
const L: usize = 30;

/// No dynamics: joints jump to their targets, one env falls per step (so resets are exercised).
struct Null {
    options: PhysicsOptions,
    t: usize,
}

impl PhysicsBackend for Null {
    fn build(
        _: &RobotModel,
        _: &[DofDrive],
        _: &PhysicsOptions,
        _: usize,
    ) -> gbc_core::Result<Self> {
        Err(gbc_core::CoreError::Invalid {
            context: "bench".into(),
            message: "not buildable".into(),
        })
    }
    fn num_worlds(&self) -> usize {
        N
    }
    fn num_dofs(&self) -> usize {
        D
    }
    fn num_links(&self) -> usize {
        L
    }
    fn options(&self) -> &PhysicsOptions {
        &self.options
    }
    fn new_components(&self) -> Components {
        Components::new(N, D, L, vec![L - 2, L - 1])
    }
    fn step(&mut self, c: &mut Components) {
        self.t += 1;
        c.joints.pos.copy_from_slice(&c.targets.pos);
        let e = (self.t * 7919) % N;
        c.root.pos_w[3 * e + 2] = 0.1;
    }
    fn reset_worlds(
        &mut self,
        ids: &[usize],
        s: &RobotStateBatch,
        c: &mut Components,
    ) -> gbc_core::Result<()> {
        for (k, &e) in ids.iter().enumerate() {
            c.root.pos_w[3 * e..3 * e + 3].copy_from_slice(&s.root_pos[3 * k..3 * k + 3]);
        }
        Ok(())
    }
    fn write_outputs(&self, _: &mut Components) {}
}

const EXTRA: &str = r#"
[[rewards]]
term = "lin_vel_z_l2"
weight = -2.0
[[rewards]]
term = "ang_vel_xy_l2"
weight = -0.05
[[rewards]]
term = "joint_torques_l2"
weight = -1e-5
[[rewards]]
term = "joint_acc_l2"
weight = -2.5e-7
[[rewards]]
term = "action_rate_l2"
weight = -0.01
[[rewards]]
term = "feet_air_time"
weight = 0.25
params = { threshold = 0.4 }
[[rewards]]
term = "feet_slide"
weight = -0.1
[[rewards]]
term = "joint_deviation_l1"
weight = -0.1
[[terminations]]
term = "base_height_below"
params = { min_height = 0.3 }
[[terminations]]
term = "bad_orientation"
params = { limit_angle = 1.0 }
[[observations.policy.terms]]
term = "projected_gravity"
noise = { kind = "uniform", min = -0.05, max = 0.05 }
[[observations.policy.terms]]
term = "velocity_commands"
[[observations.policy.terms]]
term = "joint_pos_rel"
noise = { kind = "uniform", min = -0.01, max = 0.01 }
[[observations.policy.terms]]
term = "joint_vel"
scale = 0.05
noise = { kind = "uniform", min = -1.5, max = 1.5 }
[[observations.policy.terms]]
term = "last_action"
"#;

const IMITATION: &str = r#"
[[rewards]]
term = "track_joint_pos_exp"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "track_joint_vel_exp"
weight = 0.5
params = { std = 2.0 }
[[rewards]]
term = "track_root_lin_vel_exp"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "track_link_pos_exp"
weight = 1.0
params = { std = 0.3 }
[[rewards]]
term = "gravity_orientation_l2"
weight = -1.0
[[rewards]]
term = "feet_contact_match"
weight = 0.2
[[terminations]]
term = "reference_deviation"
params = { max_height_error = 0.3, max_gravity_angle = 0.8 }
[[reference.terms]]
key = "root_lin_vel_b"
[[reference.terms]]
key = "projected_gravity_b"
[[reference.terms]]
key = "link_pos_b"
"#;

/// Ten 5 s clips at 50 fps with smooth joint motion and a slow walk (synthetic).
fn dataset() -> std::sync::Arc<gbc_core::reference::ReferenceDataset> {
    use gbc_managers::reference::RefKey;
    let robot = testing::robot(D, L);
    let clips = (0..10)
        .map(|c| {
            testing::reference_clip(
                &robot,
                &format!("c{c}"),
                50.0,
                251,
                Some([25, 225]),
                &|k, _, t, row| match k {
                    RefKey::DofPos => row
                        .iter_mut()
                        .enumerate()
                        .for_each(|(j, x)| *x = 0.3 * (t + 0.1 * (j + c) as f32).sin()),
                    RefKey::RootLinVelB => row[0] = 0.5,
                    RefKey::RootHeight => row[0] = 1.0,
                    _ => {}
                },
            )
        })
        .collect();
    testing::reference_dataset(&robot, clips)
}

/// Mean wall time of one managers step (s).
fn run(text: &str, reference: bool) -> anyhow::Result<(f64, Managers)> {
    let cfg: ManagersCfg = gbc_core::config::parse_toml(text, Path::new("bench.toml"))?;
    let reg = TermRegistry::with_builtins();
    let mut m = Managers::build(
        &cfg,
        &reg,
        testing::robot(D, L),
        N,
        0.02,
        0,
        Path::new("bench.toml"),
    )?;
    if reference {
        m = m.with_reference(dataset())?;
    }
    let mut p = Null {
        options: PhysicsOptions::default(),
        t: 0,
    };
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c)?;
    let actions = vec![0.1f32; N * D];
    for _ in 0..20 {
        m.step(&actions, &mut p, &mut c)?;
    }
    let steps = 200;
    let t0 = Instant::now();
    for _ in 0..steps {
        m.step(&actions, &mut p, &mut c)?;
    }
    Ok((t0.elapsed().as_secs_f64() / steps as f64, m))
}

fn main() -> anyhow::Result<()> {
    let text = gbc_managers::config::EXAMPLE.replace("\"pelvis\"", "\"base\"") + EXTRA;
    let (per_step, m) = run(&text, false)?;
    let line = |figure: &str, value: f64, unit: &str| {
        println!(
            r#"{{"bench": "managers", "figure": "{figure}", "value": {value:.4}, "unit": "{unit}"}}"#
        );
    };
    line("step_4096_envs", per_step * 1e3, "ms");
    line("per_env_step", per_step * 1e9 / N as f64, "ns");
    line(
        "policy_obs_dim",
        m.observation.group("policy").map_or(0, |g| g.dim()) as f64,
        "columns",
    );
    // Imitation: reference buffer lookup, root re-integration, reference stream and terms.
    let (per_step, m) = run(&(text + IMITATION), true)?;
    line("step_4096_envs_imitation", per_step * 1e3, "ms");
    line("per_env_step_imitation", per_step * 1e9 / N as f64, "ns");
    line(
        "reference_obs_dim",
        m.reference_dim().unwrap_or(0) as f64,
        "columns",
    );
    Ok(())
}
