//! Known-answer tests of the managers, through the TOML config and the public API.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_managers::config::ManagersCfg;
use gbc_managers::registry::TermRegistry;
use gbc_managers::schedule::Managers;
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
