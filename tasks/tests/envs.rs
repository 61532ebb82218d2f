//! The built-in tasks' environments on rapier: random actions for 10,000 env steps each with
//! no NaN and sensible episode statistics, and a custom reward term registered from this crate.

use gbc_core::config::CliArgs;
use gbc_core::robot::description::load_robot;
use gbc_core::vec_env::VecEnv;
use tasks::config::{load_task, robot_toml};
use tch::{Kind, Tensor};

mod common;

fn task(args: &[&str]) -> (tasks::config::LoadedTask, gbc_core::robot::Robot) {
    let cli = CliArgs::parse(args.iter().map(|s| s.to_string())).unwrap();
    let t = load_task(&cli, "h1_2_imitate").unwrap();
    let robot = load_robot(&robot_toml(&t.config.task.robot)).unwrap();
    (t, robot)
}

/// Mean of a finite tensor, failing on NaN or infinity.
fn finite_mean(t: &Tensor, what: &str) -> f64 {
    let bad = t.isfinite().logical_not().sum(Kind::Int64).int64_value(&[]);
    assert_eq!(bad, 0, "{what}: {bad} non-finite values");
    t.to_kind(Kind::Double).mean(Kind::Double).double_value(&[])
}

fn random_rollout(name: &str) {
    const N: usize = 8;
    const STEPS: usize = 1250; // x 8 envs = 10,000 env steps
    let data = tempfile::tempdir().unwrap();
    let mut args = vec![
        format!("task={name}"),
        format!("env.num_envs={N}"),
        format!("dataset.path=\"{}\"", data.path().display()),
    ];
    if name.ends_with("_imitate") {
        // Unassisted: the toddler assist (up to 1 kN) holds a humanoid up even under random
        // targets, and this rollout is about falls, terminations and resets.
        args.push("managers.physics_modifiers=[]".into());
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (t, robot) = task(&args);
    let imitation = t.config.task.kind == "imitation";
    if imitation {
        common::write_dataset(&robot, data.path(), 3, 4.0);
    }
    let mut env = tasks::build_env(&t, &robot).unwrap();
    let a = env.num_actions() as i64;
    assert_eq!(a as usize, robot.model.num_dofs());
    let obs = env.reset().unwrap();
    let spec = env.observation_spec();
    for g in &spec.groups {
        assert_eq!(
            obs.require(&g.name).unwrap().size(),
            [N as i64, g.dim as i64]
        );
    }
    // Imitation tasks carry the reference stream with its availability mask; the velocity task
    // has none.
    assert_eq!(spec.reference_dim.is_some(), imitation, "{spec:?}");
    if let (Some(dim), Some(r)) = (spec.reference_dim, &obs.reference) {
        assert_eq!(r.obs.size(), [N as i64, dim as i64]);
        assert_eq!(r.mask.size(), [N as i64]);
    }
    let mut with_reference = 0.0f64;
    tch::manual_seed(3);
    let (mut episodes, mut terminated, mut steps_in_finished) = (0i64, 0i64, 0i64);
    let mut length = [0i64; N];
    let mut reward_sum = 0.0;
    for _ in 0..STEPS {
        let actions = Tensor::randn([N as i64, a], (Kind::Float, tch::Device::Cpu)) * 0.5;
        let r = env.step(&actions).unwrap();
        r.obs.check_finite(name).unwrap();
        let term: Vec<bool> = Vec::try_from(&r.terminated).unwrap();
        let trunc: Vec<bool> = Vec::try_from(&r.truncated).unwrap();
        if let Some(r) = &r.obs.reference {
            // The observation of a done env is the first of its next episode: count how many
            // new episodes were assigned a reference.
            finite_mean(&r.obs, "reference");
            let m: Vec<f32> = Vec::try_from(&r.mask).unwrap();
            for e in 0..N {
                if term[e] || trunc[e] {
                    with_reference += f64::from(m[e]);
                }
            }
        }
        reward_sum += finite_mean(&r.rewards, "rewards");
        for e in 0..N {
            length[e] += 1;
            if term[e] || trunc[e] {
                episodes += 1;
                terminated += i64::from(term[e]);
                steps_in_finished += length[e];
                length[e] = 0;
            }
        }
    }
    let max_len = env.max_episode_length().unwrap() as i64;
    assert_eq!(max_len, 1000, "20 s at 50 Hz");
    // A humanoid under random joint targets falls: episodes end by termination, not only by
    // time-out, and last between a few control steps and the limit.
    assert!(
        episodes >= N as i64,
        "{name}: only {episodes} episodes ended"
    );
    assert!(terminated > 0, "{name}: no episode terminated");
    let mean_len = steps_in_finished as f64 / episodes as f64;
    assert!(
        (5.0..=max_len as f64).contains(&mean_len),
        "{name}: mean episode length {mean_len}"
    );
    // The falls are what the reward says: the termination penalty dominates a random policy.
    assert!(reward_sum.is_finite());
    let extras = env
        .step(&Tensor::zeros(
            [N as i64, a],
            (Kind::Float, tch::Device::Cpu),
        ))
        .unwrap()
        .extras;
    assert!(
        extras.keys().any(|k| k.starts_with("Episode_Reward/")),
        "{extras:?}"
    );
    if imitation {
        // no_reference_fraction = 0.2: most new episodes follow a clip, some follow commands
        // (by time the share is lower: without a reference nothing ends an episode early).
        let share = with_reference / episodes as f64;
        assert!(
            episodes >= 50 && (0.6..0.95).contains(&share),
            "{name}: {episodes} episodes, reference share {share}"
        );
    }
    eprintln!(
        "{name}: {episodes} episodes ({terminated} terminated, {with_reference} with a reference), \
         mean length {mean_len:.1} steps, \
         mean step reward {:.4}",
        reward_sum / STEPS as f64
    );
}

#[test]
fn h1_2_velocity_random_actions() {
    random_rollout("h1_2_velocity");
}

#[test]
fn h1_2_imitate_random_actions() {
    random_rollout("h1_2_imitate");
}

#[test]
fn g1_imitate_random_actions() {
    random_rollout("g1_imitate");
}

/// `feet_too_close` (tasks/src/terms.rs) is named in TOML like a built-in term; its value is
/// recomputed here from the link positions.
#[test]
fn custom_reward_term_from_toml() {
    let (mut t, robot) = task(&["task=h1_2_velocity", "env.num_envs=2"]);
    let m = t.config.managers.as_mut().unwrap();
    let rewards = m["rewards"].as_array_mut().unwrap();
    rewards.clear();
    rewards.push(toml::Value::Table(
        r#"term = "feet_too_close"
weight = -1.0
params = { min_distance = 0.5 }"#
            .parse::<toml::Table>()
            .unwrap(),
    ));
    let mut env = tasks::build_env(&t, &robot).unwrap();
    env.reset().unwrap();
    let a = env.num_actions() as i64;
    let r = env
        .step(&Tensor::zeros([2, a], (Kind::Float, tch::Device::Cpu)))
        .unwrap();
    let rewards: Vec<f32> = Vec::try_from(&r.rewards).unwrap();
    let c = env.components();
    let feet = &robot.resolved.feet;
    let l = c.num_links;
    for (e, got) in rewards.iter().enumerate() {
        let p = |f: usize| &c.links.pos_w[(e * l + f) * 3..][..2];
        let d = ((p(feet[0])[0] - p(feet[1])[0]).powi(2) + (p(feet[0])[1] - p(feet[1])[1]).powi(2))
            .sqrt();
        // H1-2 stands with its feet ~0.4 m apart: inside the 0.5 m margin.
        assert!(d > 0.2 && d < 0.5, "feet distance {d}");
        let want = -(0.5 - d) * 0.02; // weight * dt
        assert!((got - want).abs() < 1e-6, "env {e}: {got} vs {want}");
    }
    // A bad parameter is an error naming the field.
    let m = t.config.managers.as_mut().unwrap();
    m["rewards"].as_array_mut().unwrap()[0]["params"]["min_distance"] = toml::Value::Float(-1.0);
    let err = tasks::build_env(&t, &robot).err().unwrap().to_string();
    assert!(
        err.contains("min_distance") && err.contains(">= 0"),
        "{err}"
    );
}

/// An imitation task without its dataset says where it looked and how to build it.
#[test]
fn missing_dataset_is_explained() {
    let (t, robot) = task(&["task=h1_2_imitate", "dataset.path=\"/nonexistent/ds\""]);
    let err = tasks::build_env(&t, &robot).err().unwrap().to_string();
    for part in ["dataset.path", "/nonexistent/ds", "retarget"] {
        assert!(err.contains(part), "`{part}` not in: {err}");
    }
}

/// The imitation env mirrors every observation group, the reference stream and the actions
/// through H1-2's symmetry map: each map is an involution of the right width, and the
/// mirrored reset batch is finite.
#[test]
fn imitation_env_has_a_left_right_mirror() {
    let dir = tempfile::tempdir().unwrap();
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, dir.path(), 2, 2.0);
    let cli = gbc_core::config::CliArgs::parse([
        "task=h1_2_imitate".to_string(),
        "env.num_envs=4".to_string(),
        format!("dataset.path=\"{}\"", dir.path().display()),
    ])
    .unwrap();
    let task = tasks::config::load_task(&cli, "h1_2_imitate").unwrap();
    let mut env = tasks::build_env(&task, &robot).unwrap();
    let sym = env
        .symmetry()
        .expect("every term of the imitation task mirrors");
    let spec = env.observation_spec();
    let involution = |m: &gbc_core::vec_env::MirrorMap, width: usize, what: &str| {
        assert_eq!(m.len(), width, "{what}");
        for i in 0..m.len() {
            let j = m.src[i];
            assert_eq!(m.src[j], i, "{what}: column {i}");
            assert_eq!(m.sign[i] * m.sign[j], 1.0, "{what}: column {i}");
        }
    };
    for g in &spec.groups {
        let (_, m) = sym.groups.iter().find(|(n, _)| *n == g.name).unwrap();
        involution(m, g.dim, &g.name);
    }
    involution(
        sym.reference.as_ref().unwrap(),
        spec.reference_dim.unwrap(),
        "reference",
    );
    involution(&sym.actions, env.num_actions(), "actions");
    // Left and right really swap: H1-2's first DoF is a left hip joint.
    assert_ne!(sym.actions.src[0], 0);
    let obs = env.reset().unwrap();
    let m = sym.mirror_observations(&obs).unwrap();
    let back = sym.mirror_observations(&m).unwrap();
    for ((_, a), (_, b)) in obs.groups.iter().zip(&back.groups) {
        assert!(a.allclose(b, 0.0, 0.0, false));
    }
}

/// The training state a checkpoint carries (curriculum levels, their terms' counters, the
/// global step) goes out of one env and into a fresh one; a state of another config is refused
/// with the entry named and leaves the env unchanged.
#[test]
fn env_training_state_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, dir.path(), 2, 2.0);
    let ds = format!("dataset.path=\"{}\"", dir.path().display());
    let (t, robot) = task(&[
        "task=h1_2_imitate",
        "env.num_envs=4",
        &ds,
        "managers.reference.adaptive_sampling={floor=0.2,memory=50.0}",
    ]);
    let mut a = tasks::build_env(&t, &robot).unwrap();
    a.reset().unwrap();
    for _ in 0..5 {
        a.step(&Tensor::zeros(
            [4, a.num_actions() as i64],
            (Kind::Float, tch::Device::Cpu),
        ))
        .unwrap();
    }
    let m = a.managers_mut();
    let id = m.state.curriculum.id("toddler").unwrap();
    m.state.curriculum.set(id, 0.35);
    let state: std::collections::BTreeMap<String, Vec<f64>> = a.state_dict().into_iter().collect();
    assert_eq!(state["common_step"], vec![5.0]);
    assert!((state["curriculum.level.toddler"][0] - 0.35).abs() < 1e-6);
    assert_eq!(state["curriculum.term.sigma_joint_pos"].len(), 2);
    // [episodes, falls, released]
    assert_eq!(state["curriculum.term.fall_rate_anneal"].len(), 3);

    let mut b = tasks::build_env(&t, &robot).unwrap();
    b.load_state_dict(&state).unwrap();
    let back: std::collections::BTreeMap<String, Vec<f64>> = b.state_dict().into_iter().collect();
    assert_eq!(back, state);

    let mut bad = state.clone();
    bad.insert("curriculum.level.nonexistent".into(), vec![1.0]);
    let e = b.load_state_dict(&bad).unwrap_err().to_string();
    assert!(e.contains("curriculum.level.nonexistent"), "{e}");
    let mut bad = state.clone();
    bad.insert("curriculum.term.sigma_joint_pos".into(), vec![99.0, -1.0]);
    let fresh = tasks::build_env(&t, &robot).unwrap().state_dict();
    let mut c = tasks::build_env(&t, &robot).unwrap();
    let e = c.load_state_dict(&bad).unwrap_err().to_string();
    assert!(e.contains("sigma_joint_pos"), "{e}");
    assert_eq!(c.state_dict(), fresh, "a refused state changes nothing");
    // A checkpoint from before `release_at` kept [episodes, falls]: it loads, not released.
    let mut old = state.clone();
    let counters = state["curriculum.term.fall_rate_anneal"][..2].to_vec();
    old.insert("curriculum.term.fall_rate_anneal".into(), counters.clone());
    let mut d = tasks::build_env(&t, &robot).unwrap();
    d.load_state_dict(&old).unwrap();
    let back: std::collections::BTreeMap<String, Vec<f64>> = d.state_dict().into_iter().collect();
    assert_eq!(
        back["curriculum.term.fall_rate_anneal"],
        [counters, vec![0.0]].concat()
    );
    // Adaptive sampling (on here, off by default) keeps one failure rate per clip; a checkpoint
    // without them (older, or trained with it off) loads and starts from 0; a count that does
    // not fit is refused.
    let rates = &state["reference.clip_failure_rate"];
    let clips = a
        .managers_mut()
        .reference
        .as_ref()
        .unwrap()
        .buffer()
        .unwrap()
        .clips()
        .len();
    assert_eq!(rates.len(), clips);
    let mut old = state.clone();
    old.remove("reference.clip_failure_rate");
    tasks::build_env(&t, &robot)
        .unwrap()
        .load_state_dict(&old)
        .unwrap();
    let mut bad = state.clone();
    bad.insert("reference.clip_failure_rate".into(), vec![0.5; clips + 1]);
    let e = tasks::build_env(&t, &robot)
        .unwrap()
        .load_state_dict(&bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("clip_failure_rate"), "{e}");
}

/// DAgger stage 1's expert group holds the action whose PD target is the reference pose:
/// mapped through the action manager it lands on the reference joint positions.
#[test]
fn stage1_expert_action_hits_the_reference_pose() {
    let dir = tempfile::tempdir().unwrap();
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, dir.path(), 2, 2.0);
    let ds = format!("dataset.path=\"{}\"", dir.path().display());
    let (t, robot) = task(&[
        "task=h1_2_imitate",
        "env.num_envs=3",
        &ds,
        "stage.dagger_stage1.overrides.\"managers.observations.expert\".terms=[{term=\"reference_action\"}]",
    ]);
    let t = tasks::config::stage_task(&t, "dagger_stage1").unwrap();
    let mut env = tasks::build_env(&t, &robot).unwrap();
    let obs = env.reset().unwrap();
    let expert = obs.require("expert").unwrap();
    let m = env.managers();
    let (n, d) = (3, env.num_actions());
    let a = Vec::<f32>::try_from(expert.view([-1])).unwrap();
    let q = m
        .state
        .reference
        .frames
        .get(gbc_managers::reference::RefKey::DofPos);
    for e in 0..n {
        assert!(m.state.reference.mask[e]);
        for j in 0..d {
            let target = m.action.offset()[j] + m.action.scale() * a[e * d + j];
            assert!((target - q[e * d + j]).abs() < 1e-5, "env {e} dof {j}");
        }
    }
}

/// Joint targets that wander enough to make the humanoid fall now and then (resets, reference
/// draws and randomization inside the window), the same on every run.
fn wandering_actions(step: usize, n: usize, a: usize) -> Tensor {
    let v: Vec<f32> = (0..n * a)
        .map(|k| {
            let x = (k * 7919 + step * 104_729) as f32;
            0.8 * (x * 0.618_034).sin() * (1.0 + (step as f32 * 0.05).cos())
        })
        .collect();
    Tensor::from_slice(&v).view([n as i64, a as i64])
}

/// Everything one step returns, as bits.
fn step_bits(r: &gbc_core::vec_env::StepResult) -> Vec<Vec<u8>> {
    let mut out: Vec<Tensor> = r
        .obs
        .groups
        .iter()
        .map(|(_, t)| t.shallow_clone())
        .collect();
    if let Some(x) = &r.obs.reference {
        out.push(x.obs.shallow_clone());
        out.push(x.mask.shallow_clone());
    }
    out.push(r.rewards.shallow_clone());
    out.push(r.terminated.to_kind(Kind::Uint8));
    out.push(r.truncated.to_kind(Kind::Uint8));
    out.iter()
        .map(|t| {
            let t = t.contiguous().view([-1]);
            let mut b = vec![0u8; t.numel() * t.kind().elt_size_in_bytes()];
            t.to_kind(t.kind()).copy_data_u8(&mut b, t.numel());
            b
        })
        .collect()
}

/// Exact resume of the environments: 60 steps, a snapshot, 120 more steps; a fresh env restored
/// from the snapshot gives the same 120 steps bit for bit (observations with their histories and
/// noise, the reference stream and mask, rewards, terminations), across falls and resets.
fn episodes_resume_bit_for_bit(task_name: &str, extra: &[&str], falls: bool) {
    const N: usize = 6;
    let data = tempfile::tempdir().unwrap();
    let robot =
        gbc_core::robot::description::load_robot(&tasks::config::robot_toml("h1_2")).unwrap();
    common::write_dataset(&robot, data.path(), 3, 3.0);
    let mut args = vec![
        format!("task={task_name}"),
        format!("env.num_envs={N}"),
        format!("dataset.path=\"{}\"", data.path().display()),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let cli = CliArgs::parse(args.iter().map(|s| s.to_string())).unwrap();
    let t = load_task(&cli, task_name).unwrap();
    let mut a = match tasks::build_env(&t, &robot) {
        Ok(e) => e,
        Err(e) if e.to_string().contains("mujoco") && !cfg!(feature = "mujoco") => {
            eprintln!("{task_name} {extra:?}: skipped, MuJoCo is not built in ({e})");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let na = a.num_actions();
    a.reset().unwrap();
    let mut resets = 0;
    for s in 0..60 {
        let r = a.step(&wandering_actions(s, N, na)).unwrap();
        resets += r
            .terminated
            .logical_or(&r.truncated)
            .sum(Kind::Int64)
            .int64_value(&[]);
    }
    let snap = a
        .save_episodes()
        .unwrap()
        .expect("the env snapshots its episodes");
    let state = a.state_dict();
    let mut expected = Vec::new();
    for s in 60..180 {
        let r = a.step(&wandering_actions(s, N, na)).unwrap();
        resets += r
            .terminated
            .logical_or(&r.truncated)
            .sum(Kind::Int64)
            .int64_value(&[]);
        expected.push(step_bits(&r));
    }
    assert!(
        resets > 0 || !falls,
        "{task_name}: no episode ended, the resets go untested"
    );
    eprintln!("{task_name} {extra:?}: {resets} episodes ended");

    let mut b = tasks::build_env(&t, &robot).unwrap();
    b.reset().unwrap();
    b.load_state_dict(&state.into_iter().collect()).unwrap();
    b.load_episodes(snap.clone()).unwrap();
    for (k, s) in (60..180).enumerate() {
        let r = b.step(&wandering_actions(s, N, na)).unwrap();
        assert!(
            step_bits(&r) == expected[k],
            "{task_name} {extra:?}: step {s} differs after the restore"
        );
    }

    // A snapshot of another env count is refused, naming the key.
    let cli = CliArgs::parse(
        args.iter()
            .map(|s| s.replace(&format!("env.num_envs={N}"), "env.num_envs=4")),
    )
    .unwrap();
    let t4 = load_task(&cli, task_name).unwrap();
    let mut c = tasks::build_env(&t4, &robot).unwrap();
    let e = c.load_episodes(snap).unwrap_err().to_string();
    assert!(e.contains("episode.") && e.contains("expected"), "{e}");
}

#[test]
fn imitation_episodes_resume_bit_for_bit() {
    episodes_resume_bit_for_bit("h1_2_imitate", &["managers.physics_modifiers=[]"], true);
    // With the toddler assist (which holds the robot up) and its curriculum level.
    episodes_resume_bit_for_bit("h1_2_imitate", &[], false);
}

#[test]
fn velocity_episodes_resume_bit_for_bit() {
    episodes_resume_bit_for_bit("h1_2_velocity", &[], true);
    episodes_resume_bit_for_bit("h1_2_velocity", &["env.backend=\"mujoco\""], true);
}
