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

fn main() -> anyhow::Result<()> {
    let text = gbc_managers::config::EXAMPLE.replace("\"pelvis\"", "\"base\"") + EXTRA;
    let cfg: ManagersCfg = gbc_core::config::parse_toml(&text, Path::new("bench.toml"))?;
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
    let per_step = t0.elapsed().as_secs_f64() / steps as f64;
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
    Ok(())
}
