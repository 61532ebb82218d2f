//! `cargo run --release --bin play -- task=h1_2_velocity checkpoint=PATH [backend=rapier|mujoco|both]
//! [episodes=N] [noise=false] [judge=PATH] [key.path=value ...]`
//!
//! `stage=NAME` plays in the world of that stage of the task (a stage's own checkpoints do
//! anyway). `play task=h1_2_imitate policy=reference [stage=dagger_stage1] [lead_s=0.04]` replays the
//! reference dataset through the PD drives instead (no checkpoint): the action is the one whose
//! joint target is the reference's joint position `lead_s` ahead (extrapolated with the
//! reference joint velocity). Its metrics are the ceiling a policy that only copies the
//! reference reaches under this physics (the PD lag, gravity, contacts), and with a floating base
//! it shows how far the retargeted motion is from being dynamically executable.
//!
//! Evaluates a trained policy: loads the run's `config.toml` beside the checkpoint when there is
//! one (else the task config), builds the environment (`env.num_envs` = min(episodes, 16)
//! unless overridden) at the checkpoint's curriculum levels (reward kernels, toddler assist;
//! `managers.physics_modifiers=[]` plays unassisted), builds the actor-critic of `[policy]` (the
//! factory `train` uses) with the checkpoint's weights and normalizer statistics, and runs the
//! deterministic policy (the action mean) until `episodes` episodes have ended on each backend.
//! With `backend=both` (sim-to-sim) the same policy runs in rapier and in MuJoCo (MuJoCo needs
//! the `mujoco` feature) and the metrics are printed side by side, as a table and as one JSON
//! line:
//! - mean episode length (steps and s) and the fraction of episodes that reached the time-out
//!   (success; an episode that is both terminated and timed out counts as terminated);
//! - mean episode return and, per reward term, `Episode_Reward/<term>`: the mean over the
//!   episodes of the term's episode sum per second of the episode limit (the quantity of the
//!   training log's extras, here over exactly the counted episodes);
//! - for the tracking terms (`track*`), the tracking index: that value divided by the term's
//!   |weight| (1 = perfect tracking over a full-length episode for an exp-kernel term);
//! - with an AMP-trained checkpoint, `Metrics/amp_similarity`: the trained discriminator's mean
//!   style reward over the played transitions of envs following a reference (1 = the
//!   discriminator cannot tell them from the reference). `judge=PATH` scores with the
//!   discriminator of another AMP-trained checkpoint instead, one frozen judge for policies
//!   trained with or without AMP (and for `policy=reference`, the replay's ceiling);
//! - per reference clip (`clips` in the JSON): episodes, success fraction and mean length of
//!   the counted episodes that followed it (the paper's success rate over clips).
//!
//! Episodes are counted without a bias towards short ones: env `i` contributes its first
//! `quota_i` episodes, the quotas summing to `episodes`. Observation noise is off by default
//! (`noise=true` keeps the task's); domain randomization stays as configured.

use anyhow::{Context, Result, bail};
use gbc_core::config::{self, CliArgs, Override};
use gbc_core::robot::description::load_robot;
use gbc_core::vec_env::VecEnv;
use gbc_envs::env::BackendKind;
use gbc_managers::reference::RefKey;
use gbc_rl::modules::actor_critic::ActorCritic;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use tasks::config::{LoadedTask, TaskConfig, load_task, robot_toml};

fn main() -> ExitCode {
    gbc_core::runtime::ensure_passive_omp();
    gbc_core::runtime::tune_allocator();
    gbc_core::logging::init_logging();
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The metrics of one backend.
#[derive(Debug, serde::Serialize)]
struct Metrics {
    episodes: usize,
    /// The time-out (steps).
    max_episode_length: usize,
    mean_episode_length: f64,
    mean_episode_length_s: f64,
    success_rate: f64,
    mean_episode_return: f64,
    /// `term -> mean episode sum / episode_length_s`.
    episode_reward: BTreeMap<String, f64>,
    /// `track* term -> episode_reward / |weight|`.
    tracking_index: BTreeMap<String, f64>,
    /// The task's `managers.metrics` (e.g. the paper's sigma-0.4 tracking indices), mean over
    /// all played steps of the per-step mean over the envs with a reference.
    metrics: BTreeMap<String, f64>,
    /// Whether the robot covers the ground its reference covers, over the counted episodes of
    /// envs with a reference; absent without one.
    travel: Option<Travel>,
    /// Per reference clip, over the counted episodes that followed it (the paper's success
    /// rate over clips); empty without a reference dataset.
    clips: BTreeMap<String, ClipStats>,
}

#[derive(Debug, serde::Serialize)]
struct ClipStats {
    episodes: usize,
    success_rate: f64,
    mean_episode_length: f64,
}

/// Horizontal path lengths of the root and of the reference root (re-integrated from each
/// episode's reset pose), summed over episodes. The per-step velocity index punishes the
/// sway and bob of a gait that walks at the right speed; this tells walking from standing.
#[derive(Debug, serde::Serialize)]
struct Travel {
    /// Sum of the root's path over the sum of the reference root's (1: walks as far).
    path_ratio: f64,
    /// The root's mean horizontal speed (m/s).
    root_speed_m_s: f64,
    /// The reference root's mean horizontal speed (m/s).
    reference_speed_m_s: f64,
    /// Mean horizontal distance between the root and the reference root at the episodes' last
    /// step (m).
    final_position_error_m: f64,
}

fn take_str(cli: &mut CliArgs, key: &str) -> Result<Option<String>> {
    match cli.take(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(v) => Ok(Some(v.to_string())),
    }
}

fn run() -> Result<()> {
    let mut cli = CliArgs::parse(std::env::args().skip(1))?;
    let replay = match take_str(&mut cli, "policy")?.as_deref() {
        None | Some("checkpoint") => false,
        Some("reference") => true,
        Some(other) => bail!("policy=`{other}`: expected reference (or checkpoint=PATH alone)"),
    };
    let checkpoint = take_str(&mut cli, "checkpoint")?.map(PathBuf::from);
    let stage = take_str(&mut cli, "stage")?;
    let lead_s = match cli.take("lead_s") {
        None => 0.0,
        Some(toml::Value::Float(x)) if x.is_finite() => x,
        Some(toml::Value::Integer(x)) => x as f64,
        Some(v) => bail!("lead_s={v}: expected a number of seconds"),
    };
    let checkpoint = match (replay, checkpoint) {
        (true, Some(c)) => bail!(
            "policy=reference replays the dataset and takes no checkpoint (got {})",
            c.display()
        ),
        (true, None) => None,
        (false, Some(c)) => Some(c),
        (false, None) => bail!(
            "checkpoint=PATH is required (a model_<it>.safetensors of a run), or \
             policy=reference to replay the dataset through the PD drives"
        ),
    };
    let backends = match take_str(&mut cli, "backend")?.as_deref() {
        None => None,
        Some("rapier") => Some(vec![BackendKind::Rapier]),
        Some("mujoco") => Some(vec![BackendKind::Mujoco]),
        Some("both") => Some(vec![BackendKind::Rapier, BackendKind::Mujoco]),
        Some(other) => bail!("backend=`{other}`: expected rapier, mujoco or both"),
    };
    let episodes = match cli.take("episodes") {
        None => 10,
        Some(toml::Value::Integer(n)) if n > 0 => n as usize,
        Some(v) => bail!("episodes={v}: expected a positive integer"),
    };
    // A checkpoint whose AMP discriminator scores this play instead of the played
    // checkpoint's own: one frozen judge for every policy (the paper's similarity score).
    let judge = take_str(&mut cli, "judge")?.map(PathBuf::from);
    let noise = match cli.take("noise") {
        None => false,
        Some(toml::Value::Boolean(b)) => b,
        Some(v) => bail!("noise={v}: expected true or false"),
    };
    if let Some(extra) = cli.positional.first() {
        bail!(
            "unexpected argument `{extra}`: arguments are task=NAME, checkpoint=PATH, \
             backend=..., episodes=N, noise=BOOL, judge=PATH and key.path=value"
        );
    }
    if let Some(c) = &checkpoint
        && !c.is_file()
    {
        bail!("{}: no such checkpoint file", c.display());
    }
    let task = match &checkpoint {
        Some(c) => load_config(&cli, c, episodes, noise, stage.as_deref())?,
        None => {
            let t = task_config(&cli, episodes, noise)?;
            match &stage {
                Some(s) => tasks::config::stage_task(&t, s)?,
                None => t,
            }
        }
    };
    let cfg = &task.config;
    let backends = backends.unwrap_or_else(|| vec![cfg.env.backend]);
    let robot = load_robot(&robot_toml(&cfg.task.robot))?;
    gbc_rl::runners::seed_torch(cfg.train.seed, cfg.train.torch_threads);
    let policy_cfg = cfg.policy.policy_config(&task.source)?;
    let ck = match &checkpoint {
        Some(c) => {
            let ck = gbc_rl::checkpoint::load(c)?;
            tracing::info!(
                iteration = ck.iteration,
                "checkpoint {} loaded",
                c.display()
            );
            Some(ck)
        }
        None => None,
    };
    let judge_ck = match &judge {
        None => None,
        Some(j) => {
            if !j.is_file() {
                bail!("judge={}: no such checkpoint file", j.display());
            }
            let jck = gbc_rl::checkpoint::load(j)?;
            if jck.amp.is_empty() {
                bail!(
                    "judge={}: the checkpoint has no AMP discriminator (train with \
                     algorithm.amp.reward_scale > 0)",
                    j.display()
                );
            }
            // The discriminator's widths and loss are those of the judge's own run.
            let jcfg = load_config(&CliArgs::default(), j, episodes, noise, None)
                .with_context(|| format!("judge={}", j.display()))?
                .config
                .algorithm
                .amp;
            tracing::info!(iteration = jck.iteration, "judge {} loaded", j.display());
            Some((j.clone(), jcfg, jck))
        }
    };
    let reference = tasks::load_reference(&task)?;
    let mut results: Vec<(BackendKind, Metrics)> = Vec::new();
    for &backend in &backends {
        let mut t = LoadedTask {
            config: cfg.clone(),
            table: task.table.clone(),
            source: task.source.clone(),
        };
        t.config.env.backend = backend;
        let mut env = tasks::build_env_with(&t, &robot, reference.clone())
            .with_context(|| format!("building the {backend:?} environment"))?;
        // The curriculum levels the policy was trained at (reward kernels, the toddler assist's
        // level); `managers.physics_modifiers=[]` plays without the assist.
        if let Some(ck) = &ck
            && !ck.env.is_empty()
        {
            match env.load_state_dict(&ck.env) {
                Ok(()) => {
                    let levels: Vec<String> = env
                        .managers()
                        .state
                        .curriculum
                        .iter()
                        .map(|(n, v)| format!("{n}={v:.3}"))
                        .collect();
                    tracing::info!("curriculum levels of the checkpoint: {}", levels.join(", "));
                }
                Err(e) => tracing::warn!(
                    "the checkpoint's curriculum state does not fit this config ({e}); \
                     playing at the initial levels"
                ),
            }
        }
        let mut policy = match &ck {
            Some(ck) => {
                let mut p = gbc_rl::modules::factory::build_policy(
                    &policy_cfg,
                    &env.observation_spec(),
                    env.num_actions(),
                    cfg.train.seed,
                )?;
                p.load_state_dict(&ck.policy).with_context(|| {
                    format!(
                        "{}: the checkpoint does not fit the policy of {}",
                        checkpoint.as_deref().unwrap_or(Path::new("?")).display(),
                        task.source.display()
                    )
                })?;
                p.set_training(false);
                Player::Policy(p)
            }
            None => Player::Reference { lead_s },
        };
        // The trained AMP discriminator scores the played motion (the similarity score): the
        // judge's when one is given, else the checkpoint's own.
        let amp = match (&judge_ck, &ck, env.amp_dim()) {
            (Some((path, jcfg, jck)), _, Some(dim)) => {
                let mut a = gbc_rl::algorithms::Amp::new(jcfg.clone(), dim, 0)?;
                a.load_checkpoint_state(&jck.amp).with_context(|| {
                    format!(
                        "judge={}: its discriminator does not fit this task's AMP states",
                        path.display()
                    )
                })?;
                Some(a)
            }
            (Some((path, ..)), _, None) => bail!(
                "judge={}: this task has no AMP states to score",
                path.display()
            ),
            (None, Some(ck), Some(dim)) if !ck.amp.is_empty() => {
                let mut a = gbc_rl::algorithms::Amp::new(cfg.algorithm.amp.clone(), dim, 0)?;
                a.load_checkpoint_state(&ck.amp)
                    .context("the checkpoint's AMP discriminator")?;
                Some(a)
            }
            _ => None,
        };
        let m = evaluate(
            &mut env,
            &mut policy,
            &t.config,
            &t.source,
            episodes,
            amp.as_ref(),
        )
        .with_context(|| format!("playing on {backend:?}"))?;
        results.push((backend, m));
    }
    print_table(&results);
    let json = serde_json::json!({
        "play": cfg.task.name,
        "checkpoint": checkpoint.as_ref().map(|c| c.display().to_string()),
        "policy": if ck.is_some() { "checkpoint".to_string() } else { format!("reference (lead_s {lead_s})") },
        "stage": stage,
        "judge": judge.as_ref().map(|j| j.display().to_string()),
        "iteration": ck.as_ref().map(|c| c.iteration),
        "episodes": episodes,
        "backends": results
            .iter()
            .map(|(b, m)| (backend_name(*b).to_string(), serde_json::to_value(m).unwrap_or_default()))
            .collect::<serde_json::Map<_, _>>(),
    });
    println!("{json}");
    Ok(())
}

fn backend_name(b: BackendKind) -> &'static str {
    match b {
        BackendKind::Rapier => "rapier",
        BackendKind::Mujoco => "mujoco",
    }
}

/// The run's `config.toml` beside the checkpoint when present (the config it was trained
/// with), else the task config; then play's defaults, then the user's overrides.
fn load_config(
    cli: &CliArgs,
    checkpoint: &Path,
    episodes: usize,
    noise: bool,
    stage: Option<&str>,
) -> Result<LoadedTask> {
    // A multi-stage run keeps its config at the run root and each stage's checkpoints in
    // `<k>_<stage>/`: such a checkpoint plays in its stage's world.
    let parent = checkpoint.parent();
    let stage_dir = parent
        .and_then(|d| d.file_name())
        .and_then(|n| n.to_str())
        .and_then(|n| n.split_once('_'))
        .filter(|(k, s)| k.parse::<usize>().is_ok() && tasks::config::STAGES.contains(s))
        .map(|(_, s)| s.to_string());
    let run_cfg = parent
        .map(|d| d.join("config.toml"))
        .filter(|p| p.is_file())
        .or_else(|| {
            stage_dir.as_ref()?;
            parent?
                .parent()
                .map(|d| d.join("config.toml"))
                .filter(|p| p.is_file())
        });
    // A checkpoint moved away from its run folder carries its config (`meta.config`).
    let carried = match (&run_cfg, cli.task.as_deref()) {
        (None, None) => gbc_rl::checkpoint::load(checkpoint)?.config,
        _ => None,
    };
    let (mut table, source) = match &run_cfg {
        Some(p) => {
            tracing::info!("config of the run: {}", p.display());
            (config::read_table(p)?, p.clone())
        }
        None if carried.is_some() => {
            let text = carried.unwrap_or_default();
            let table: toml::Table = text.parse().with_context(|| {
                format!("{}: meta.config is not a TOML table", checkpoint.display())
            })?;
            tracing::info!("config of the run: the one in {}", checkpoint.display());
            (table, checkpoint.to_path_buf())
        }
        None => {
            let Some(name) = cli.task.as_deref() else {
                bail!(
                    "{}: no config.toml beside the checkpoint; give the task it was trained \
                     on with task=NAME",
                    checkpoint.display()
                );
            };
            let bare = CliArgs {
                task: Some(name.to_string()),
                ..Default::default()
            };
            let t = load_task(&bare, name)?;
            tracing::warn!(
                "no config.toml beside {}: using the task config {}",
                checkpoint.display(),
                t.source.display()
            );
            (t.table, t.source)
        }
    };
    if let (Some(name), Some(_)) = (cli.task.as_deref(), &run_cfg) {
        let trained = table
            .get("task")
            .and_then(|t| t.get("name"))
            .and_then(|n| n.as_str())
            .unwrap_or_default();
        if trained != name && Path::new(name).file_stem().and_then(|s| s.to_str()) != Some(trained)
        {
            bail!(
                "task={name}, but the run of {} trained task `{trained}` ({})",
                checkpoint.display(),
                source.display()
            );
        }
    }
    for d in play_defaults(&table, episodes, noise) {
        Override::parse(&d)?.apply(&mut table)?;
    }
    config::apply_overrides(&mut table, &cli.overrides)?;
    let config: TaskConfig = config::from_table(table.clone(), &source)?;
    let task = LoadedTask {
        config,
        table,
        source,
    };
    // `stage=NAME` picks the world of a checkpoint outside a stage folder (a one-stage run).
    let stage_dir = stage_dir.filter(|_| run_cfg.is_some());
    match (stage_dir.as_deref(), stage) {
        (Some(d), Some(s)) if d != s => bail!(
            "stage={s}, but {} belongs to stage `{d}`",
            checkpoint.display()
        ),
        (Some(s), _) | (None, Some(s)) => {
            tracing::info!(stage = %s, "playing in the world of stage `{s}`");
            Ok(tasks::config::stage_task(&task, s)?)
        }
        (None, None) => Ok(task),
    }
}

/// The task config (no run): `task=NAME` (default `h1_2_imitate`), play's defaults, then the
/// user's overrides.
fn task_config(cli: &CliArgs, episodes: usize, noise: bool) -> Result<LoadedTask> {
    let name = cli.task.as_deref().unwrap_or("h1_2_imitate");
    let bare = CliArgs {
        task: Some(name.to_string()),
        ..Default::default()
    };
    let t = load_task(&bare, name)?;
    let mut table = t.table;
    for d in play_defaults(&table, episodes, noise) {
        Override::parse(&d)?.apply(&mut table)?;
    }
    config::apply_overrides(&mut table, &cli.overrides)?;
    let config: TaskConfig = config::from_table(table.clone(), &t.source)?;
    Ok(LoadedTask {
        config,
        table,
        source: t.source,
    })
}

/// `env.num_envs` = min(episodes, 16) and, unless `noise=true`, no observation noise.
fn play_defaults(table: &toml::Table, episodes: usize, noise: bool) -> Vec<String> {
    let mut defaults = vec![format!("env.num_envs={}", episodes.min(16))];
    if !noise {
        let groups: Vec<String> = table
            .get("managers")
            .and_then(|m| m.get("observations"))
            .and_then(|o| o.as_table())
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default();
        defaults.extend(
            groups
                .iter()
                .map(|g| format!("managers.observations.{g}.enable_noise=false")),
        );
    }
    defaults
}

/// What acts: a trained policy (its deterministic mean) or the reference replayed through the
/// PD drives.
enum Player {
    Policy(Box<dyn ActorCritic>),
    Reference { lead_s: f64 },
}

impl Player {
    fn act(
        &mut self,
        env: &gbc_envs::env::ManagerBasedRlEnv,
        obs: &gbc_core::vec_env::Observations,
    ) -> Result<tch::Tensor> {
        match self {
            Player::Policy(p) => Ok(tch::no_grad(|| p.act_inference(obs))?),
            Player::Reference { lead_s } => {
                let m = env.managers();
                let r = &m.state.reference;
                if r.frames.is_empty() || !r.frames.filled().contains(RefKey::DofPos) {
                    bail!("policy=reference: the task follows no reference with joint positions");
                }
                let (n, d) = (env.num_envs(), env.num_actions());
                let mut q = r.frames.get(RefKey::DofPos).to_vec();
                if *lead_s != 0.0 {
                    if !r.frames.filled().contains(RefKey::DofVel) {
                        bail!(
                            "lead_s needs the reference joint velocity, which no term of the task reads"
                        );
                    }
                    let v = r.frames.get(RefKey::DofVel);
                    q.iter_mut()
                        .zip(v)
                        .for_each(|(q, v)| *q += *lead_s as f32 * v);
                }
                // Envs without a reference hold the default pose.
                for e in 0..n {
                    if !r.mask[e] {
                        q[e * d..(e + 1) * d].copy_from_slice(&m.robot.q0);
                    }
                }
                let mut a = vec![0.0f32; n * d];
                m.action.actions_for_targets(&q, &mut a);
                Ok(tch::Tensor::from_slice(&a).view([n as i64, d as i64]))
            }
        }
    }
}

/// Runs the deterministic policy until every env has finished its quota of episodes.
fn evaluate(
    env: &mut gbc_envs::env::ManagerBasedRlEnv,
    policy: &mut Player,
    cfg: &TaskConfig,
    source: &Path,
    episodes: usize,
    amp: Option<&gbc_rl::algorithms::Amp>,
) -> Result<Metrics> {
    let n = env.num_envs();
    let quota: Vec<usize> = (0..n)
        .map(|i| episodes / n + usize::from(i < episodes % n))
        .collect();
    let max_len = env.max_episode_length().unwrap_or(usize::MAX);
    let names: Vec<String> = env.managers().reward.names().to_vec();
    let weights: BTreeMap<String, f32> = cfg
        .managers(source)?
        .rewards
        .iter()
        .map(|r| (r.name.clone().unwrap_or_else(|| r.term.clone()), r.weight))
        .collect();
    let episode_s = env.managers().episode_length_s as f64;
    let nt = names.len();
    let (mut len, mut ret, mut sums) = (vec![0usize; n], vec![0.0f64; n], vec![0.0f64; n * nt]);
    let mut done_count = vec![0usize; n];
    let (mut tot_len, mut tot_ret, mut successes) = (0usize, 0.0f64, 0usize);
    let mut tot_sums = vec![0.0f64; nt];
    let mut counted = 0usize;
    // Every env ends an episode at the latest at the time-out.
    let cap = max_len.saturating_add(1).saturating_mul(quota[0].max(1));
    let bar = gbc_core::logging::progress_bar(episodes as u64, "episodes");
    let mut obs = env.reset()?;
    let mut steps = 0usize;
    let mut metric_sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut amp_prev = env.amp_states();
    let mut amp_transitions: Vec<tch::Tensor> = Vec::new();
    // Per env: the root's and the reference root's last xy and path lengths this episode.
    let track_travel = {
        let r = &env.managers().state.reference;
        !r.frames.is_empty() && r.frames.filled().contains(RefKey::RootPosW)
    };
    let xy = |env: &gbc_envs::env::ManagerBasedRlEnv, e: usize| -> ([f32; 2], [f32; 2]) {
        let p = &env.components().root.pos_w[3 * e..3 * e + 2];
        let pr = env
            .managers()
            .state
            .reference
            .frames
            .row(RefKey::RootPosW, e);
        ([p[0], p[1]], [pr[0], pr[1]])
    };
    let mut last: Vec<([f32; 2], [f32; 2])> = if track_travel {
        (0..n).map(|e| xy(env, e)).collect()
    } else {
        Vec::new()
    };
    let mut path = vec![(0.0f64, 0.0f64); n];
    let mut had_ref = env.managers().state.reference.has_reference.clone();
    // The clip each env's episode follows (fixed at its reset).
    let clip_of = |env: &gbc_envs::env::ManagerBasedRlEnv, e: usize| {
        let b = env.managers().reference.as_ref()?.buffer()?;
        Some(b.clips()[b.clip_of(e)].name.clone())
    };
    let mut clip: Vec<Option<String>> = (0..n).map(|e| clip_of(env, e)).collect();
    // name -> (episodes, successes, steps)
    let mut per_clip: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
    let (mut tot_path, mut tot_path_ref, mut tot_final, mut travel_eps) = (0.0, 0.0, 0.0, 0usize);
    let mut travel_steps = 0usize;
    while counted < episodes {
        if steps >= cap {
            bail!(
                "{counted} of {episodes} episodes ended after {steps} steps (time-out {max_len})"
            );
        }
        let actions = policy.act(env, &obs)?;
        let out = env.step(&actions)?;
        obs = out.obs;
        steps += 1;
        if amp.is_some()
            && let (Some(prev), Some(next)) = (&amp_prev, env.amp_states())
        {
            // Transitions within an episode, where the env follows a reference.
            let mut valid = out.terminated.logical_or(&out.truncated).logical_not();
            if let Some(r) = &obs.reference {
                valid = valid.logical_and(&r.mask.to_kind(tch::Kind::Bool));
            }
            let idx = valid.nonzero().squeeze_dim(1);
            if idx.numel() > 0 {
                amp_transitions.push(tch::Tensor::cat(&[prev, &next], 1).index_select(0, &idx));
            }
            amp_prev = Some(next);
        }
        let m = env.managers();
        for (name, v) in m.metrics.values() {
            if v.is_finite() {
                let e = metric_sums.entry(name.clone()).or_insert((0.0, 0));
                e.0 += *v as f64;
                e.1 += 1;
            }
        }
        let (term, trunc) = (m.termination.terminated(), m.termination.truncated());
        let reward = m.reward.reward();
        for t in 0..nt {
            for (e, &v) in m.reward.step_values(t).iter().enumerate() {
                sums[e * nt + t] += v as f64;
            }
        }
        let dist = |a: [f32; 2], b: [f32; 2]| ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64);
        for e in 0..n {
            len[e] += 1;
            ret[e] += reward[e] as f64;
            let done = term[e] || trunc[e];
            // A finished env has been reset already, so its last pose is the one before this
            // step (one control step of travel short).
            let mut final_error = None;
            if track_travel {
                let now = xy(env, e);
                if done {
                    final_error = Some(dist(last[e].0, last[e].1));
                } else {
                    path[e].0 += dist(now.0, last[e].0);
                    path[e].1 += dist(now.1, last[e].1);
                }
                last[e] = now;
            }
            if !done {
                continue;
            }
            if done_count[e] < quota[e] {
                if let Some(f) = final_error
                    && had_ref[e]
                {
                    tot_path += path[e].0;
                    tot_path_ref += path[e].1;
                    tot_final += f;
                    travel_eps += 1;
                    travel_steps += len[e];
                }
                done_count[e] += 1;
                counted += 1;
                tot_len += len[e];
                tot_ret += ret[e];
                let success = trunc[e] && !term[e];
                successes += usize::from(success);
                if let Some(c) = clip[e].take()
                    && had_ref[e]
                {
                    let s = per_clip.entry(c).or_default();
                    s.0 += 1;
                    s.1 += usize::from(success);
                    s.2 += len[e];
                }
                for t in 0..nt {
                    tot_sums[t] += sums[e * nt + t];
                }
                bar.inc(1);
            }
            len[e] = 0;
            ret[e] = 0.0;
            sums[e * nt..(e + 1) * nt].fill(0.0);
            path[e] = (0.0, 0.0);
            had_ref[e] = m.state.reference.has_reference[e];
            clip[e] = clip_of(env, e);
        }
    }
    bar.finish_and_clear();
    let k = counted as f64;
    let control_dt = cfg.env.dt * cfg.env.decimation as f64;
    let episode_reward: BTreeMap<String, f64> = names
        .iter()
        .zip(&tot_sums)
        .map(|(name, s)| (name.clone(), s / k / episode_s))
        .collect();
    let tracking_index = episode_reward
        .iter()
        .filter(|(name, _)| name.starts_with("track"))
        .filter_map(|(name, v)| {
            let w = weights.get(name)?.abs() as f64;
            (w > 0.0).then(|| (name.clone(), v / w))
        })
        .collect();
    Ok(Metrics {
        episodes: counted,
        max_episode_length: max_len,
        mean_episode_length: tot_len as f64 / k,
        mean_episode_length_s: tot_len as f64 / k * control_dt,
        success_rate: successes as f64 / k,
        mean_episode_return: tot_ret / k,
        episode_reward,
        tracking_index,
        metrics: {
            let mut m: BTreeMap<String, f64> = metric_sums
                .into_iter()
                .map(|(k, (s, c))| (k, s / c.max(1) as f64))
                .collect();
            if let Some(a) = amp
                && !amp_transitions.is_empty()
            {
                m.insert(
                    "amp_similarity".into(),
                    a.similarity_score(&tch::Tensor::cat(&amp_transitions, 0)),
                );
            }
            m
        },
        travel: (travel_eps > 0 && tot_path_ref > 0.0).then(|| {
            let t = travel_steps as f64 * control_dt;
            Travel {
                path_ratio: tot_path / tot_path_ref,
                root_speed_m_s: tot_path / t,
                reference_speed_m_s: tot_path_ref / t,
                final_position_error_m: tot_final / travel_eps as f64,
            }
        }),
        clips: per_clip
            .into_iter()
            .map(|(name, (k, ok, steps))| {
                let stats = ClipStats {
                    episodes: k,
                    success_rate: ok as f64 / k as f64,
                    mean_episode_length: steps as f64 / k as f64,
                };
                (name, stats)
            })
            .collect(),
    })
}

fn print_table(results: &[(BackendKind, Metrics)]) {
    let mut rows: Vec<(String, Vec<f64>)> = vec![
        (
            "episodes".into(),
            results.iter().map(|r| r.1.episodes as f64).collect(),
        ),
        (
            "mean episode length (steps)".into(),
            results.iter().map(|r| r.1.mean_episode_length).collect(),
        ),
        (
            "mean episode length (s)".into(),
            results.iter().map(|r| r.1.mean_episode_length_s).collect(),
        ),
        (
            "success (time-out) fraction".into(),
            results.iter().map(|r| r.1.success_rate).collect(),
        ),
        (
            "mean episode return".into(),
            results.iter().map(|r| r.1.mean_episode_return).collect(),
        ),
    ];
    if results.iter().all(|r| !r.1.clips.is_empty()) {
        rows.push((
            "clips played".into(),
            results.iter().map(|r| r.1.clips.len() as f64).collect(),
        ));
        rows.push((
            "success fraction, mean over clips".into(),
            results
                .iter()
                .map(|r| {
                    let c = &r.1.clips;
                    c.values().map(|s| s.success_rate).sum::<f64>() / c.len() as f64
                })
                .collect(),
        ));
    }
    if results.iter().all(|r| r.1.travel.is_some()) {
        let t = |f: fn(&Travel) -> f64| -> Vec<f64> {
            results
                .iter()
                .map(|r| r.1.travel.as_ref().map_or(f64::NAN, f))
                .collect()
        };
        rows.push(("path ratio (root / reference)".into(), t(|t| t.path_ratio)));
        rows.push(("root speed (m/s)".into(), t(|t| t.root_speed_m_s)));
        rows.push(("reference speed (m/s)".into(), t(|t| t.reference_speed_m_s)));
        rows.push((
            "final position error (m)".into(),
            t(|t| t.final_position_error_m),
        ));
    }
    if let Some((_, first)) = results.first() {
        for name in first.metrics.keys() {
            rows.push((
                format!("Metrics/{name}"),
                results
                    .iter()
                    .map(|r| r.1.metrics.get(name).copied().unwrap_or(f64::NAN))
                    .collect(),
            ));
        }
        for name in first.tracking_index.keys() {
            rows.push((
                format!("tracking index {name}"),
                results
                    .iter()
                    .map(|r| r.1.tracking_index.get(name).copied().unwrap_or(f64::NAN))
                    .collect(),
            ));
        }
        for name in first.episode_reward.keys() {
            rows.push((
                format!("Episode_Reward/{name}"),
                results
                    .iter()
                    .map(|r| r.1.episode_reward.get(name).copied().unwrap_or(f64::NAN))
                    .collect(),
            ));
        }
    }
    let w = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
    let mut header = format!("{:<w$}", "metric");
    for (b, _) in results {
        header.push_str(&format!(" {:>12}", backend_name(*b)));
    }
    println!("{header}");
    for (name, vals) in rows {
        let mut line = format!("{name:<w$}");
        for v in vals {
            line.push_str(&format!(" {v:>12.4}"));
        }
        println!("{line}");
    }
}
