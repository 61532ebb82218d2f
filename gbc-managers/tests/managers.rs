//! Known-answer tests of the managers, through the TOML config and the public API.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_managers::config::ManagersCfg;
use gbc_managers::reference::RefKey;
use gbc_managers::registry::TermRegistry;
use gbc_managers::schedule::{Managers, STEP_ORDER, Stage};
use gbc_managers::term::{RewardTerm, TermCtx};
use gbc_managers::testing;
use serde::Deserialize;

const DT: f32 = 0.02;

fn cfg(text: &str) -> ManagersCfg {
    gbc_core::config::parse_toml(text, Path::new("env.toml")).unwrap()
}

fn build(text: &str, n: usize, registry: &TermRegistry) -> gbc_core::Result<Managers> {
    let cfg: ManagersCfg = gbc_core::config::parse_toml(text, Path::new("env.toml"))?;
    Managers::build(
        &cfg,
        registry,
        testing::robot(2, 3),
        n,
        DT,
        42,
        Path::new("env.toml"),
    )
}

/// A stand-in physics: joints jump to their targets, env `e`'s root sinks `sink[e]` per step.
struct FakePhysics {
    sink: Vec<f32>,
    options: PhysicsOptions,
    resets: Vec<Vec<usize>>,
    /// `comps.external.force` as each step saw it.
    forces: Vec<Vec<f32>>,
}

impl PhysicsBackend for FakePhysics {
    fn build(
        _: &RobotModel,
        _: &[DofDrive],
        _: &PhysicsOptions,
        _: usize,
    ) -> gbc_core::Result<Self> {
        unreachable!("built directly in the tests")
    }
    fn num_worlds(&self) -> usize {
        self.sink.len()
    }
    fn num_dofs(&self) -> usize {
        2
    }
    fn num_links(&self) -> usize {
        3
    }
    fn options(&self) -> &PhysicsOptions {
        &self.options
    }
    fn new_components(&self) -> Components {
        Components::new(self.sink.len(), 2, 3, vec![1, 2])
    }
    fn step(&mut self, c: &mut Components) {
        self.forces.push(c.external.force.clone());
        for e in 0..self.sink.len() {
            for j in 0..2 {
                let q = c.targets.pos[2 * e + j];
                c.joints.vel[2 * e + j] = (q - c.joints.pos[2 * e + j]) / DT;
                c.joints.pos[2 * e + j] = q;
            }
            c.root.pos_w[3 * e + 2] -= self.sink[e];
        }
    }
    fn reset_worlds(
        &mut self,
        ids: &[usize],
        s: &RobotStateBatch,
        c: &mut Components,
    ) -> gbc_core::Result<()> {
        for (k, &e) in ids.iter().enumerate() {
            c.root.pos_w[3 * e..3 * e + 3].copy_from_slice(&s.root_pos[3 * k..3 * k + 3]);
            c.root.quat_w[4 * e..4 * e + 4].copy_from_slice(&s.root_quat[4 * k..4 * k + 4]);
            c.root.ang_vel_w[3 * e..3 * e + 3].copy_from_slice(&s.root_ang_vel[3 * k..3 * k + 3]);
            c.root.lin_vel_w[3 * e..3 * e + 3].copy_from_slice(&s.root_lin_vel[3 * k..3 * k + 3]);
            c.joints.pos[2 * e..2 * e + 2].copy_from_slice(&s.joint_pos[2 * k..2 * k + 2]);
            c.joints.vel[2 * e..2 * e + 2].copy_from_slice(&s.joint_vel[2 * k..2 * k + 2]);
        }
        self.resets.push(ids.to_vec());
        Ok(())
    }
    fn write_outputs(&self, _: &mut Components) {}
}

fn physics(sink: Vec<f32>) -> FakePhysics {
    FakePhysics {
        sink,
        options: PhysicsOptions::default(),
        resets: vec![],
        forces: vec![],
    }
}

// ---------------------------------------------------------------------------------------------
// A user's custom reward: implement the trait, register it, name it in TOML.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HeightParams {
    target: f32,
}

/// `-(z - target)^2` of the root height.
struct BaseHeightL2 {
    target: f32,
    calls: Arc<AtomicUsize>,
}

impl RewardTerm for BaseHeightL2 {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        self.calls.fetch_add(1, Ordering::Relaxed);
        for (e, o) in out.iter_mut().enumerate() {
            *o = (ctx.comps.root.pos_w[3 * e + 2] - self.target).powi(2);
        }
    }
}

fn registry_with_custom(calls: Arc<AtomicUsize>) -> TermRegistry {
    let mut r = TermRegistry::with_builtins();
    r.rewards
        .register("base_height_l2", move |p: HeightParams, _| {
            Ok(Box::new(BaseHeightL2 {
                target: p.target,
                calls: calls.clone(),
            }))
        });
    r
}

#[test]
fn custom_reward_term_from_toml_weighted_by_dt_and_summed() {
    let calls = Arc::new(AtomicUsize::new(0));
    let reg = registry_with_custom(calls.clone());
    let text = r#"
        episode_length_s = 1.0
        [[rewards]]
        term = "base_height_l2"
        name = "height"
        weight = -2.0
        params = { target = 1.0 }
        [[rewards]]
        term = "alive"
        weight = 0.0
        [[rewards]]
        term = "termination_penalty"
        weight = -10.0
    "#;
    let mut m = build(text, 2, &reg).unwrap();
    let mut p = physics(vec![0.0, 0.0]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap(); // roots at z = 1.0 (default_root_height)
    c.root.pos_w[2] = 1.5;
    c.root.pos_w[5] = 0.9;
    m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    // r = w * dt * (z - 1)^2: env 0: -2 * 0.02 * 0.25 = -0.01, env 1: -2 * 0.02 * 0.01.
    let r = m.reward.reward();
    assert!(
        (r[0] + 0.01).abs() < 1e-7 && (r[1] + 0.0004).abs() < 1e-7,
        "{r:?}"
    );
    assert_eq!(m.reward.names(), ["height", "alive", "termination_penalty"]);
    assert_eq!(m.reward.step_values(1), [0.0, 0.0]); // zero weight: skipped
    m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    assert!((m.reward.episode_sums(0)[0] + 0.02).abs() < 1e-7);
    assert_eq!(calls.load(Ordering::Relaxed), 2);

    // Unknown param and unknown term name: file, field and a suggestion.
    let bad = text.replace("target = 1.0", "targt = 1.0");
    let e = build(&bad, 2, &reg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("env.toml: rewards[0].params") && e.contains("did you mean `target`?"),
        "{e}"
    );
    let bad = text.replace("\"base_height_l2\"", "\"base_heigth_l2\"");
    let e = build(&bad, 2, &reg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("env.toml: rewards[0].term") && e.contains("did you mean `base_height_l2`?"),
        "{e}"
    );
    assert!(e.contains("track_lin_vel_xy_exp"), "lists known names: {e}");
}

#[test]
fn episode_flow_terminations_resets_and_extras() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 0.1   # 5 steps of 0.02 s
        [[rewards]]
        term = "alive"
        weight = 1.0
        [[terminations]]
        term = "time_out"
        [[terminations]]
        term = "base_height_below"
        name = "fell"
        params = { min_height = 0.75 }
        [observations.policy]
        [[observations.policy.terms]]
        term = "joint_pos_rel"
    "#;
    // Env 0 stands still, env 1 sinks 0.1 per step: below 0.75 at its 3rd step.
    let mut m = build(text, 2, &reg).unwrap();
    let mut p = physics(vec![0.0, 0.1]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    assert_eq!(p.resets, [vec![0, 1]]);
    assert_eq!(m.state.episode.max_length, 5);
    let mut done_at = vec![];
    for step in 1..=5 {
        m.step(&[0.5, -0.5, 0.5, -0.5], &mut p, &mut c).unwrap();
        if !m.reset_ids().is_empty() {
            done_at.push((
                step,
                m.reset_ids().to_vec(),
                m.termination.terminated().to_vec(),
                m.termination.truncated().to_vec(),
            ));
        }
    }
    // Step 3: env 1 fell (terminated, alive reward 0). Step 5: env 0 timed out (truncated).
    assert_eq!(
        done_at[0],
        (3, vec![1], vec![false, true], vec![false, false])
    );
    assert_eq!(
        done_at[1],
        (5, vec![0], vec![false, false], vec![true, false])
    );
    assert_eq!(p.resets, [vec![0, 1], vec![1], vec![0]]);
    // At the step-5 reset env 0 had 5 alive steps: sum 5 * 1 * 0.02 = 0.1; / 0.1 s = 1.0.
    assert_eq!(m.reward.episode_means()[0].0, "alive");
    assert!((m.reward.episode_means()[0].1 - 1.0).abs() < 1e-5);
    assert_eq!(
        m.termination.episode_counts()[0],
        ("time_out".to_string(), 1.0)
    );
    assert_eq!(m.termination.episode_counts()[1], ("fell".to_string(), 0.0));
    // After the reset env 0 observes its reset pose (q = q0, so q - q0 = 0); env 1 is mid-episode
    // at its targets (scale 1, offset q0): q - q0 = a.
    let obs = m.observation.group("policy").unwrap().buffer();
    assert_eq!(&obs[0..2], &[0.0, 0.0]);
    assert!(
        (obs[2] - 0.5).abs() < 1e-6 && (obs[3] + 0.5).abs() < 1e-6,
        "{obs:?}"
    );
    assert_eq!(m.state.episode.length, [0, 2]);
    // Invalid worlds are terminated. At this step env 1 also falls again (3rd step since its
    // reset).
    c.invalid[0] = 1;
    m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    assert_eq!(m.reset_ids(), [0, 1]);
    assert_eq!(m.termination.terminated(), [true, true]);
    assert_eq!(m.termination.episode_counts()[1], ("fell".to_string(), 1.0));
    assert_eq!(
        m.termination.episode_counts()[2],
        ("invalid_state".to_string(), 1.0)
    );
}

#[test]
fn observation_noise_clip_scale_history_and_concatenation() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 10.0
        [observations.policy]
        [[observations.policy.terms]]
        term = "joint_vel"
        clip = [-1.0, 1.0]
        scale = 0.5
        history_length = 3
        [[observations.policy.terms]]
        term = "projected_gravity"
        noise = { kind = "uniform", min = -0.1, max = 0.1 }
        [observations.critic]
        enable_noise = false
        [[observations.critic.terms]]
        term = "projected_gravity"
        noise = { kind = "gaussian", std = 1.0 }
    "#;
    let mut m = build(text, 2, &reg).unwrap();
    let mut m2 = build(text, 2, &reg).unwrap();
    let p = physics(vec![0.0, 0.0]);
    let mut c = p.new_components();
    let g = m.observation.group("policy").unwrap();
    assert_eq!(g.dim(), 2 * 3 + 3);
    assert_eq!(
        g.layout().collect::<Vec<_>>(),
        [("joint_vel", 6), ("projected_gravity", 3)]
    );
    let seq = [[0.4, 3.0], [1.0, -0.2], [-0.6, 0.0]];
    let ctx_obs = |m: &mut Managers, c: &Components| {
        let ctx = TermCtx {
            comps: c,
            env: &m.state,
            robot: &m.robot,
            dt: DT,
        };
        m.observation.compute(&ctx);
    };
    for (k, v) in seq.iter().enumerate() {
        c.joints.vel[0..2].copy_from_slice(v);
        ctx_obs(&mut m, &c);
        ctx_obs(&mut m2, &c);
        let o = m.observation.group("policy").unwrap().buffer();
        let row = &o[0..9];
        // clip to [-1, 1] then * 0.5; oldest first; the first push fills the whole history.
        let p = |v: [f32; 2]| [v[0].clamp(-1.0, 1.0) * 0.5, v[1].clamp(-1.0, 1.0) * 0.5];
        let want: Vec<f32> = match k {
            0 => [p(seq[0]), p(seq[0]), p(seq[0])].concat(),
            1 => [p(seq[0]), p(seq[0]), p(seq[1])].concat(),
            _ => [p(seq[0]), p(seq[1]), p(seq[2])].concat(),
        };
        assert_eq!(&row[0..6], want.as_slice(), "step {k}");
        // Uniform noise within +-0.1 of the true gravity [0, 0, -1], nonzero.
        let g = &row[6..9];
        assert!(g[0].abs() <= 0.1 && g[1].abs() <= 0.1 && (g[2] + 1.0).abs() <= 0.1 && g[0] != 0.0);
        // Same seed, same numbers.
        assert_eq!(o, m2.observation.group("policy").unwrap().buffer());
    }
    // Critic: noise disabled.
    assert_eq!(
        m.observation.group("critic").unwrap().buffer(),
        [0.0, 0.0, -1.0, 0.0, 0.0, -1.0]
    );
    // Reset env 0: its history refills with the next value; env 1 keeps its own.
    m.observation.reset(&[0]);
    c.joints.vel[0..2].copy_from_slice(&[0.2, 0.2]);
    ctx_obs(&mut m, &c);
    let o = m.observation.group("policy").unwrap().buffer();
    assert_eq!(&o[0..6], &[0.1; 6]);
    assert_eq!(&o[9..15], &[0.0; 6]);
}

#[test]
fn actions_scale_offset_clip_and_previous() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 10.0
        [actions.joint_pos]
        scale = 0.5
        clip = 1.0
    "#;
    let mut m = build(text, 1, &reg).unwrap();
    let mut c = Components::new(1, 2, 3, vec![1, 2]);
    // q0 = [0, 0.1]; a = [4, -0.4] -> clip [1, -0.4] -> [0 + 0.5, 0.1 - 0.2].
    m.action.process(&[4.0, -0.4], &mut m.state).unwrap();
    m.action.apply(&m.state, &mut c);
    assert!((c.targets.pos[0] - 0.5).abs() < 1e-7 && (c.targets.pos[1] + 0.1).abs() < 1e-7);
    m.action.process(&[0.0, 1.0], &mut m.state).unwrap();
    assert_eq!(m.state.actions.prev, [4.0, -0.4]);
    assert_eq!(m.state.actions.raw, [0.0, 1.0]);
    let e = m
        .action
        .process(&[0.0, f32::NAN], &mut m.state)
        .unwrap_err()
        .to_string();
    assert!(e.contains("env 0, dim 1"), "{e}");
    assert_eq!(m.state.actions.raw, [0.0, 1.0]); // untouched on error
    let no_offset = text.replace("clip = 1.0", "use_default_offset = false");
    let mut m = build(&no_offset, 1, &reg).unwrap();
    m.action.process(&[1.0, 1.0], &mut m.state).unwrap();
    assert_eq!(m.state.actions.processed, [0.5, 0.5]);
}

#[test]
fn velocity_command_ranges_standing_and_resampling() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 100.0
        [commands.base_velocity]
        resampling_time_range = [0.1, 0.1]
        rel_standing_envs = 0.25
        lin_vel_x = [0.5, 1.0]
        lin_vel_y = [-0.2, 0.2]
        ang_vel_z = [-1.0, -1.0]
    "#;
    let n = 400;
    let mut m = build(text, n, &reg).unwrap();
    let mut p = physics(vec![0.0; n]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    let check = |m: &Managers| {
        let mut standing = 0;
        for e in 0..n {
            let v = &m.state.commands.vel[3 * e..3 * e + 3];
            if m.state.commands.standing[e] {
                standing += 1;
                assert_eq!(v, [0.0, 0.0, 0.0]);
            } else {
                assert!(
                    (0.5..1.0).contains(&v[0]) && (-0.2..0.2).contains(&v[1]) && v[2] == -1.0,
                    "{v:?}"
                );
            }
        }
        standing
    };
    let s = check(&m);
    assert!((60..140).contains(&s), "standing fraction {s}/{n}");
    let first = m.state.commands.vel.clone();
    // 0.1 s = 5 steps: unchanged for 4 steps, resampled at the 5th.
    for _ in 0..4 {
        m.step(&vec![0.0; 2 * n], &mut p, &mut c).unwrap();
    }
    assert_eq!(m.state.commands.vel, first);
    m.step(&vec![0.0; 2 * n], &mut p, &mut c).unwrap();
    assert_ne!(m.state.commands.vel, first);
    check(&m);
}

#[test]
fn interval_push_and_curriculum_levels() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 100.0
        [commands.base_velocity]
        resampling_time_range = [100.0, 100.0]
        lin_vel_x = [1.0, 1.0]
        lin_vel_y = [0.0, 0.0]
        ang_vel_z = [0.0, 0.0]
        range_level = "cmd_scale"
        [[events]]
        term = "push_by_setting_velocity"
        mode = "interval"
        interval_range_s = [0.06, 0.06]
        params = { x = [1.0, 1.0] }
        [[events]]
        term = "add_payload"
        mode = "startup"
        params = { range = [3.0, 3.0] }
        [[curriculum]]
        term = "linear_ramp"
        params = { level = "cmd_scale", start_value = 0.5, end_value = 1.0, start_step = 0, end_step = 10 }
    "#;
    let mut m = build(text, 2, &reg).unwrap();
    let mut p = physics(vec![0.0; 2]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    assert_eq!(c.params.payload, [3.0, 3.0]);
    // Level 0.5 at the first reset: command x = 1.0 * 0.5.
    assert_eq!(m.state.commands.vel[0], 0.5);
    for _ in 0..2 {
        m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    }
    assert_eq!(p.resets.len(), 1);
    m.step(&[0.0; 4], &mut p, &mut c).unwrap(); // 3 * 0.02 = 0.06 s: push
    assert_eq!(p.resets[1], [0, 1]);
    assert_eq!(c.root.lin_vel_w[0], 1.0);
    assert!(!m.state.kicks.pending[0] && m.state.kicks.lin_vel_w[0] == 0.0);
    // Unknown level name: error with suggestion.
    let bad = text.replace("range_level = \"cmd_scale\"", "range_level = \"cmd_scal\"");
    let e = build(&bad, 2, &reg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("commands.base_velocity.level") && e.contains("did you mean `cmd_scale`?"),
        "{e}"
    );
}

#[test]
fn config_rejects_unknown_keys() {
    let e = gbc_core::config::parse_toml::<ManagersCfg>(
        "episode_length_s = 1.0\n[[rewards]]\nterm = \"alive\"\nwieght = 1.0\n",
        Path::new("env.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("did you mean `weight`?"), "{e}");
    let c = cfg(
        "episode_length_s = 1.0\n[[events]]\nterm = \"add_payload\"\nmode = \"reset\"\ninterval_range_s = [1.0, 2.0]\nparams = { range = [0.0, 1.0] }\n",
    );
    let e = Managers::build(
        &c,
        &TermRegistry::with_builtins(),
        testing::robot(2, 3),
        1,
        DT,
        0,
        Path::new("env.toml"),
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(e.contains("events[0].interval_range_s"), "{e}");
}

#[test]
fn same_seed_same_rollout() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 0.2
        [commands.base_velocity]
        resampling_time_range = [0.04, 0.1]
        rel_standing_envs = 0.1
        lin_vel_x = [-1.0, 1.0]
        lin_vel_y = [-1.0, 1.0]
        ang_vel_z = [-1.0, 1.0]
        [[rewards]]
        term = "track_lin_vel_xy_exp"
        weight = 1.0
        params = { std = 0.5 }
        [[terminations]]
        term = "time_out"
        [observations.policy]
        [[observations.policy.terms]]
        term = "velocity_commands"
        noise = { kind = "gaussian", std = 0.1 }
    "#;
    let run = || {
        let mut m = build(text, 8, &reg).unwrap();
        let mut p = physics(vec![0.0; 8]);
        let mut c = p.new_components();
        m.reset_all(&mut p, &mut c).unwrap();
        let mut trace = vec![];
        for _ in 0..25 {
            m.step(&[0.1; 16], &mut p, &mut c).unwrap();
            trace.extend_from_slice(m.reward.reward());
            trace.extend_from_slice(m.observation.group("policy").unwrap().buffer());
        }
        trace
    };
    assert_eq!(run(), run());
}

#[test]
fn documented_example_builds() {
    let text = gbc_managers::config::EXAMPLE.replace("\"pelvis\"", "\"base\"");
    let m = build(&text, 4, &TermRegistry::with_builtins()).unwrap();
    // 20 s at 0.02 s; policy = base_ang_vel with 5 steps of history.
    assert_eq!(m.state.episode.max_length, 1000);
    assert_eq!(m.observation.group("policy").unwrap().dim(), 15);
    assert_eq!(m.reward.names(), ["tracking_lin_vel"]);
    assert_eq!(m.termination.names(), ["time_out", "illegal_contact"]);
    let level = m.state.curriculum.id("command_range").unwrap();
    assert_eq!(m.state.curriculum.get(level), 0.5);
    // dof_pos (2 DoFs) at 3 offsets; root_height is for rewards only.
    assert_eq!(m.reference_dim(), Some(6));
    assert_eq!(m.physics_modifiers.names(), ["toddler_assist"]);
    assert!(
        STEP_ORDER
            .iter()
            .position(|s| *s == Stage::PhysicsModifiers)
            == STEP_ORDER
                .iter()
                .position(|s| *s == Stage::Action)
                .map(|i| i + 1)
    );
    assert!(
        STEP_ORDER
            .iter()
            .position(|s| *s == Stage::PhysicsModifiers)
            < STEP_ORDER.iter().position(|s| *s == Stage::Physics)
    );
}

#[test]
fn curriculum_level_scales_a_reward_weight() {
    let text = r#"
        episode_length_s = 1.0
        [[curriculum]]
        term = "linear_ramp"
        params = { level = "w", start_value = 0.0, end_value = 1.0, start_step = 0, end_step = 4 }
        [[rewards]]
        term = "alive"
        weight = 2.0
        weight_level = "w"
    "#;
    let mut m = build(text, 1, &TermRegistry::with_builtins()).unwrap();
    let mut p = physics(vec![0.0]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    let w = m.state.curriculum.id("w").unwrap();
    // The level is 0 until a curriculum update; set it as a curriculum term would.
    m.state.curriculum.set(w, 0.5);
    m.step(&[0.0; 2], &mut p, &mut c).unwrap();
    // 2.0 * 0.5 * dt * 1.
    assert!((m.reward.reward()[0] - 0.02).abs() < 1e-7);
}

// ---------------------------------------------------------------------------------------------
// Reference motion.

/// Clip `c`: duration `1 + 0.2 c` s at 50 fps; dof_pos = `[10 c + t, -(10 c + t)]`, root height
/// `0.8 + 0.05 c`, body velocity `(0.5 + 0.1 c, 0, 0)`, yaw rate 0.2, yaw `0.1 c + 0.2 t`.
fn clip(c: usize) -> gbc_core::reference::ReferenceClip {
    let r = testing::robot(2, 3);
    let cf = c as f32;
    testing::reference_clip(
        &r,
        &format!("clip{c}"),
        50.0,
        51 + 10 * c,
        None,
        &|k, _, t, row| match k {
            RefKey::DofPos => row.copy_from_slice(&[10.0 * cf + t, -(10.0 * cf + t)]),
            RefKey::DofVel => row.copy_from_slice(&[1.0, -1.0]),
            RefKey::RootHeight => row[0] = 0.8 + 0.05 * cf,
            RefKey::RootLinVelB => row[0] = 0.5 + 0.1 * cf,
            RefKey::RootAngVelB => row[2] = 0.2,
            RefKey::RootQuatW => {
                row.copy_from_slice(&gbc_managers::reference::quat_from_yaw(0.1 * cf + 0.2 * t))
            }
            _ => {}
        },
    )
}

/// The value of clip `c`'s dof 0 at clip time `t` (recurrent: wraps over the whole clip).
fn dof0(c: usize, t: f32) -> f32 {
    let dur = 1.0 + 0.2 * c as f64;
    10.0 * c as f32 + (t as f64).rem_euclid(dur) as f32
}

fn near_wrapped(v: f32, c: usize, t: f32) -> bool {
    let dur = 1.0 + 0.2 * c as f32;
    let d = (v - dof0(c, t)).abs();
    d < 1e-3 || (d - dur).abs() < 1e-3
}

const REF_CFG: &str = r#"
    episode_length_s = 0.2   # 10 steps
    [[terminations]]
    term = "time_out"
    [[terminations]]
    term = "base_height_below"
    name = "fell"
    params = { min_height = 0.5 }
    [[rewards]]
    term = "track_joint_pos_exp"
    weight = 1.0
    params = { std = 0.5 }
    [observations.policy]
    [[observations.policy.terms]]
    term = "reference_key"
    params = { key = "dof_pos" }
    [observations.critic]
    [[observations.critic.terms]]
    term = "reference_key"
    params = { key = "dof_pos" }
    [[observations.critic.terms]]
    term = "reference_key"
    name = "ref_height"
    params = { key = "root_height" }
    [reference]
    no_reference_fraction = 0.25
    [[reference.terms]]
    key = "dof_pos"
    offsets_s = [0.0, 0.4]
    [[reference.terms]]
    key = "root_height"
    name = "h_noisy"
    noise = { kind = "uniform", min = -0.1, max = 0.1 }
    [[reference.terms]]
    key = "root_height"
    observe = false
"#;

/// The original framework lets each observation group re-draw its clip and may take the reset
/// pose from another clip than the one followed. Here: one assignment per env, the reset state
/// is the reference state of that clip at that time, and every consumer (reference stream,
/// policy and critic groups, rewards, commands) reads that same assignment, across resets.
#[test]
fn reset_state_and_every_consumer_follow_one_reference_assignment() {
    let n = 16;
    let reg = TermRegistry::with_builtins();
    let robot = testing::robot(2, 3);
    let ds = testing::reference_dataset(&robot, vec![clip(0), clip(1), clip(2)]);
    let mut m = build(REF_CFG, n, &reg).unwrap().with_reference(ds).unwrap();
    assert_eq!(m.reference_dim(), Some(2 * 2 + 1));
    // Env 3 sinks and falls early; the others time out: resets at different steps.
    let mut sink = vec![0.0; n];
    sink[3] = 0.1;
    let mut p = physics(sink);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    let (mut with, mut without, mut resets_checked) = (0, 0, 0);
    for step in 0..=25 {
        if step > 0 {
            m.step(&vec![0.0; 2 * n], &mut p, &mut c).unwrap();
        }
        let b = m.reference.as_ref().unwrap().buffer().unwrap();
        let dim = m.reference_dim().unwrap();
        let obs = m.reference_obs().unwrap();
        let pol = m.observation.group("policy").unwrap().buffer();
        let cri = m.observation.group("critic").unwrap().buffer();
        let fr = &m.state.reference.frames;
        for e in 0..n {
            let just_reset = step == 0 || m.reset_ids().contains(&e);
            let row = &obs[e * dim..(e + 1) * dim];
            if !b.has_reference(e) {
                without += just_reset as usize;
                assert!(!m.reference_mask()[e]);
                assert!(row.iter().all(|&x| x == 0.0), "masked rows are zero");
                assert_eq!(&pol[2 * e..2 * e + 2], &[0.0, 0.0]);
                if just_reset {
                    assert_eq!(
                        &c.joints.pos[2 * e..2 * e + 2],
                        &robot.q0[..],
                        "default pose"
                    );
                }
                continue;
            }
            with += just_reset as usize;
            assert!(m.reference_mask()[e]);
            let (k, t0) = (b.clip_of(e), b.start_of(e));
            let t = t0 + m.state.episode.length[e] as f32 * DT;
            let v = fr.row(RefKey::DofPos, e)[0];
            assert!(
                near_wrapped(v, k, t),
                "step {step} env {e}: {v} vs clip {k} at {t}"
            );
            // The stream (offset 0 and +0.4 s), policy and critic all show the same clip.
            assert_eq!(row[0], v);
            assert!(
                near_wrapped(row[2], k, t + 0.4),
                "look-ahead {} vs {}",
                row[2],
                dof0(k, t + 0.4)
            );
            assert_eq!(&pol[2 * e..2 * e + 2], &row[0..2]);
            assert_eq!(&cri[3 * e..3 * e + 2], &row[0..2]);
            let h = 0.8 + 0.05 * k as f32;
            assert!((cri[3 * e + 2] - h).abs() < 1e-6);
            assert!(
                (row[4] - h).abs() <= 0.1 + 1e-6 && row[4] != h,
                "noisy height {}",
                row[4]
            );
            let hv = m
                .reference
                .as_ref()
                .unwrap()
                .term_values("root_height")
                .unwrap();
            assert!((hv[e] - h).abs() < 1e-6);
            // Commands follow the reference's velocity.
            let cmd = &m.state.commands.vel[3 * e..3 * e + 3];
            assert!((cmd[0] - (0.5 + 0.1 * k as f32)).abs() < 1e-5 && (cmd[2] - 0.2).abs() < 1e-5);
            if just_reset {
                resets_checked += 1;
                // Reference-state initialization from that same clip and time.
                let q = &c.joints.pos[2 * e..2 * e + 2];
                assert!((q[0] - dof0(k, t0)).abs() < 1e-4 && (q[1] + dof0(k, t0)).abs() < 1e-4);
                assert_eq!(&c.joints.vel[2 * e..2 * e + 2], &[1.0, -1.0]);
                assert!((c.root.pos_w[3 * e + 2] - h).abs() < 1e-6);
                let yaw = 0.1 * k as f32 + 0.2 * t0;
                let vw = &c.root.lin_vel_w[3 * e..3 * e + 3];
                let s = 0.5 + 0.1 * k as f32;
                assert!(
                    (vw[0] - s * yaw.cos()).abs() < 1e-3 && (vw[1] - s * yaw.sin()).abs() < 1e-3
                );
                // The reference root starts at the reset root.
                let rp = fr.row(RefKey::RootPosW, e);
                assert!((0..3).all(|i| (rp[i] - c.root.pos_w[3 * e + i]).abs() < 1e-5));
            }
        }
    }
    assert!(with > 20 && without > 2, "with {with}, without {without}");
    assert!(
        resets_checked > n,
        "resets after step 0 were checked: {resets_checked}"
    );
    // Extras carry the reward, termination and reference figures.
    let extras = m.extras();
    let keys: Vec<&str> = extras.iter().map(|(k, _)| k.as_str()).collect();
    assert!(
        keys.contains(&"Episode_Reward/track_joint_pos_exp"),
        "{keys:?}"
    );
    assert!(keys.contains(&"Episode_Termination/fell"), "{keys:?}");
    assert!(keys.contains(&"Reference/available_fraction"), "{keys:?}");
}

/// A gait's command: the pelvis yaw rate and forward speed swing with every step (period 0.5 s
/// here); `command_window_s` averages the swing out of the overriding command, 0 keeps it.
#[test]
fn command_override_averages_the_gait_over_the_window() {
    use std::f32::consts::TAU;
    let n = 8;
    let reg = TermRegistry::with_builtins();
    let robot = testing::robot(2, 3);
    let swing = |t: f32| (TAU * t / 0.5).sin();
    let clip = testing::reference_clip(&robot, "gait", 50.0, 101, None, &|k, _, t, row| match k {
        RefKey::RootHeight => row[0] = 0.8,
        RefKey::RootLinVelB => row.copy_from_slice(&[0.5 + 0.3 * swing(t), 0.1 * swing(t), 0.0]),
        RefKey::RootAngVelB => row[2] = 0.2 + 0.5 * swing(t),
        RefKey::RootQuatW => row.copy_from_slice(&gbc_managers::reference::quat_from_yaw(0.0)),
        _ => {}
    });
    let ds = testing::reference_dataset(&robot, vec![clip]);
    let text = |window: f32| {
        format!(
            "episode_length_s = 10.0\n[[terminations]]\nterm = \"time_out\"\n\
             [reference]\ncommand_window_s = {window}\n[[reference.terms]]\nkey = \"dof_pos\"\n"
        )
    };
    let (mut swung, mut checked) = (0.0f32, 0);
    for window in [0.0, 1.0] {
        let mut m = build(&text(window), n, &reg)
            .unwrap()
            .with_reference(ds.clone())
            .unwrap();
        let mut p = physics(vec![0.0; n]);
        let mut c = p.new_components();
        m.reset_all(&mut p, &mut c).unwrap();
        for _ in 0..60 {
            m.step(&vec![0.0; 2 * n], &mut p, &mut c).unwrap();
            let b = m.reference.as_ref().unwrap().buffer().unwrap();
            for e in 0..n {
                let t = b.time_of(e).rem_euclid(2.0);
                let cmd = &m.state.commands.vel[3 * e..3 * e + 3];
                if window == 0.0 {
                    // The current frame (interpolated between the 50 fps frames).
                    assert!(
                        (cmd[2] - (0.2 + 0.5 * swing(t))).abs() < 0.03,
                        "{cmd:?} at {t}"
                    );
                    swung = swung.max((cmd[2] - 0.2).abs());
                } else if b.time_of(e) >= 0.5 {
                    // 21 samples over two periods: the swing averages out but for one end.
                    let want = [0.5, 0.0, 0.2];
                    let err = (0..3).map(|i| (cmd[i] - want[i]).abs()).fold(0.0, f32::max);
                    assert!(err < 0.03, "window {window}: {cmd:?} at {t}");
                    checked += 1;
                }
            }
        }
    }
    assert!(swung > 0.4, "the instantaneous command swings ({swung})");
    assert!(checked > 100, "{checked}");
    let bad = build(&text(-1.0), n, &reg).err().unwrap().to_string();
    assert!(bad.contains("command_window_s"), "{bad}");
}

#[test]
fn reference_config_errors_are_named() {
    let reg = TermRegistry::with_builtins();
    let bad = REF_CFG.replace(
        "key = \"dof_pos\"\n    offsets_s",
        "key = \"dof_poss\"\n    offsets_s",
    );
    let e = build(&bad, 2, &reg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("reference.terms[0].key") && e.contains("did you mean `dof_pos`?"),
        "{e}"
    );
    let bad = REF_CFG.replace("no_reference_fraction", "no_reference_fractoin");
    let e = gbc_core::config::parse_toml::<ManagersCfg>(&bad, Path::new("env.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("did you mean `no_reference_fraction`?"), "{e}");
    let world = "episode_length_s = 1.0\n[reference]\n[[reference.terms]]\nkey = \"link_pos_w\"\noffsets_s = [0.4]\n";
    let e = build(world, 2, &reg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("reference.terms[0].offsets_s"), "{e}");
    // A dataset without a [reference] section is an error, not silently ignored.
    let robot = testing::robot(2, 3);
    let ds = testing::reference_dataset(&robot, vec![clip(0)]);
    let e = build("episode_length_s = 1.0", 2, &reg)
        .unwrap()
        .with_reference(ds)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("no [reference] section"), "{e}");
}

#[test]
fn toddler_assist_is_written_before_the_physics_step() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 10.0
        [[physics_modifiers]]
        term = "toddler_assist"
        params = { stiffness = 1000.0, damping = 50.0, offset = -0.1, h_max = 0.2, f_max = 300.0 }
    "#;
    let mut m = build(text, 2, &reg).unwrap();
    let mut p = physics(vec![0.0, 0.0]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap(); // roots at the default height 1.0: threshold 0.9
    c.root.pos_w[5] = 0.85;
    c.root.lin_vel_w[5] = -1.0;
    c.external.force[2] = 7.0; // stale: the manager owns the wrenches
    m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    // Env 1, link 0 (torso): 1000 * 0.05 + 50 * 1 = 100 N up; env 0 above the threshold.
    let f = &p.forces[0];
    assert_eq!(f[2], 0.0);
    assert!((f[9 + 2] - 100.0).abs() < 1e-3, "{f:?}");
    assert_eq!(f.iter().filter(|&&x| x != 0.0).count(), 1);
}

/// `singular`: the reference ends after the clip's last frame; `reference_ended` cuts the
/// episode as a time-out and the env restarts its clip.
#[test]
fn singular_reference_ends_the_episode_as_a_time_out() {
    let reg = TermRegistry::with_builtins();
    let robot = testing::robot(2, 3);
    // 6 frames at 50 fps: 0.1 s.
    let short = testing::reference_clip(&robot, "short", 50.0, 6, None, &|k, _, t, row| {
        if k == RefKey::DofPos {
            row.fill(t);
        }
        if k == RefKey::RootHeight {
            row[0] = 1.0;
        }
    });
    let text = r#"
        episode_length_s = 10.0
        [[terminations]]
        term = "reference_ended"
        [reference]
        mode = "singular"
        random_start = false
        [[reference.terms]]
        key = "dof_pos"
    "#;
    let ds = testing::reference_dataset(&robot, vec![short]);
    let mut m = build(text, 1, &reg).unwrap().with_reference(ds).unwrap();
    let mut p = physics(vec![0.0]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    for step in 1..=5 {
        m.step(&[0.0; 2], &mut p, &mut c).unwrap();
        assert!(
            m.reference_mask()[0] && m.reset_ids().is_empty(),
            "step {step}"
        );
        let t = step as f32 * DT;
        assert!((m.reference_obs().unwrap()[0] - t).abs() < 1e-5);
    }
    m.step(&[0.0; 2], &mut p, &mut c).unwrap(); // t = 0.12 > 0.1
    assert_eq!(m.reset_ids(), [0]);
    assert_eq!(
        (m.termination.truncated(), m.termination.terminated()),
        (&[true][..], &[false][..])
    );
    // Restarted at the clip's start, reference available again.
    assert!(m.reference_mask()[0]);
    assert_eq!(m.reference_obs().unwrap(), [0.0, 0.0]);
}

#[test]
fn fall_rate_anneal_counts_finished_episodes_only() {
    let reg = TermRegistry::with_builtins();
    let text = r#"
        episode_length_s = 0.1   # 5 steps of 0.02 s
        [[terminations]]
        term = "time_out"
        [[terminations]]
        term = "base_height_below"
        name = "fell"
        params = { min_height = 0.75 }
        [[curriculum]]
        term = "fall_rate_anneal"
        params = { level = "toddler", initial = 1.0, min = 0.0, step = 0.1, fall_rate_threshold = 0.5, window = 2, raise_above = 0.7 }
    "#;
    let mut m = build(text, 2, &reg).unwrap();
    let level = m.state.curriculum.id("toddler").unwrap();
    // Both envs stand: the start-up reset of the 2 envs (one window) must not count.
    let mut p = physics(vec![0.0, 0.0]);
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    assert_eq!(m.state.curriculum.get(level), 1.0);
    // Both time out at step 5: a window of 2 episodes without a fall anneals one step.
    for _ in 0..5 {
        m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    }
    assert_eq!(m.reset_ids(), [0, 1]);
    assert!((m.state.curriculum.get(level) - 0.9).abs() < 1e-6);
    // Now both sink and fall at their 3rd step: fall rate 1 > 0.7 steps back up.
    p.sink = vec![0.1, 0.1];
    for _ in 0..3 {
        m.step(&[0.0; 4], &mut p, &mut c).unwrap();
    }
    assert_eq!(m.termination.terminated(), [true, true]);
    assert!((m.state.curriculum.get(level) - 1.0).abs() < 1e-6);
}
