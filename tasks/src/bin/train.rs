//! `cargo run --release --bin train -- task=h1_2_imitate [key.path=value ...]`
//!
//! Loads the task config (printing the merged result and saving it in the run folder), loads
//! the robot, builds the task's reference dataset if it is missing, then runs the stages of
//! `train.stages` in order, each in its own environment (the task config with the stage's
//! `[stage.NAME]` overrides):
//! - `ppo`: PPO on the task's environment;
//! - `dagger_stage1`: PPO in the simplified world of DAgger-MMPPO stage 1 (fixed base, ground
//!   off, base-state observations from the reference), giving the prior `pi_D`;
//! - `dagger_stage2`: PPO on full physics from `pi_D`, plus the imitation loss towards the
//!   frozen, LoRA-adapted `pi_D` teacher (paper Algorithm 2).
//!
//! A stage after the first starts from the previous stage's policy. Each stage writes
//! progress.csv, TensorBoard events, checkpoints and PNG plots (one sub-folder per stage when
//! there are several); the final actor is exported to TorchScript (`policy.pt`).
//! `resume=PATH` continues a run exactly (trainer, curricula and the episodes in flight) up to
//! the stage's iteration count: the stage the checkpoint's folder names (`2_dagger_stage2/`),
//! else the first; the stages before it are skipped. `prior=PATH` gives `dagger_stage2` its
//! prior when it is the first stage. `train plot=DIR` only redraws the PNG
//! plots of a run or stage folder from its `progress.csv` (a run stopped before its stage
//! ended has none); `train compare=DIR,DIR,... out=FILE.png` draws several runs' curves on one
//! figure.

use anyhow::Context;
use gbc_core::config::CliArgs;
use gbc_core::robot::description::load_robot;
use gbc_core::vec_env::VecEnv;
use gbc_rl::algorithms::{MaskedDistill, ReferenceBc};
use gbc_rl::modules::ActorCritic;
use gbc_rl::modules::dagger::{DaggerImitation, LoraTeacher};
use gbc_rl::runners::{IterationStats, OnPolicyRunner, RunnerConfig};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use tasks::config::{check_stages, load_task, robot_toml, stage_task};
use tch::Tensor;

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

fn path_arg(cli: &mut CliArgs, key: &str) -> anyhow::Result<Option<PathBuf>> {
    match cli.take(key) {
        None => Ok(None),
        Some(v) => v
            .as_str()
            .map(|s| Some(PathBuf::from(s)))
            .ok_or_else(|| anyhow::anyhow!("{key}=...: expected a path, got `{v}`")),
    }
}

/// `key=a,b,c` or `key=["a", "b"]` as a list of strings.
fn list_arg(cli: &mut CliArgs, key: &str) -> anyhow::Result<Option<Vec<String>>> {
    let Some(v) = cli.take(key) else {
        return Ok(None);
    };
    let items = match v {
        toml::Value::String(s) => s.split(',').map(|x| x.trim().to_string()).collect(),
        toml::Value::Array(a) => a
            .into_iter()
            .map(|x| match x {
                toml::Value::String(s) => Ok(s),
                other => Err(anyhow::anyhow!(
                    "{key}=...: expected strings, got `{other}`"
                )),
            })
            .collect::<anyhow::Result<Vec<_>>>()?,
        other => anyhow::bail!("{key}=...: expected a comma-separated list, got `{other}`"),
    };
    Ok(Some(items.into_iter().filter(|x| !x.is_empty()).collect()))
}

/// `train compare=DIR,DIR,... out=FILE.png [labels=A,B,...] [columns=COL,...] [smooth=N]
/// [until=ITERATION] [title=TEXT]`: the runs' curves on one figure (an ablation at a glance).
fn compare(cli: &mut CliArgs, runs: Vec<String>) -> anyhow::Result<()> {
    let out = path_arg(cli, "out")?
        .ok_or_else(|| anyhow::anyhow!("compare=...: give the figure's path with out=FILE.png"))?;
    let labels = list_arg(cli, "labels")?.unwrap_or_else(|| runs.clone());
    if labels.len() != runs.len() {
        anyhow::bail!(
            "labels=...: {} labels for {} runs in compare=",
            labels.len(),
            runs.len()
        );
    }
    let columns = list_arg(cli, "columns")?.unwrap_or_default();
    let smooth: usize = cli.take_parsed("smooth")?.unwrap_or(1);
    let until: Option<f64> = cli.take_parsed("until")?;
    let title = cli
        .take_string("title")
        .unwrap_or_else(|| "comparison".to_string());
    if let Some(o) = cli.overrides.first() {
        anyhow::bail!(
            "compare: unexpected argument `{}` (compare takes out=, labels=, columns=, smooth=, until=, title=)",
            o.path.join(".")
        );
    }
    let runs: Vec<(String, PathBuf)> = labels
        .into_iter()
        .zip(runs.into_iter().map(PathBuf::from))
        .collect();
    tasks::report::plot_compare(&out, &title, &runs, &columns, smooth, until)?;
    println!(
        "comparison of {} runs written to {}",
        runs.len(),
        out.display()
    );
    Ok(())
}

type StateDict = BTreeMap<String, Tensor>;

fn copy_state(policy: &dyn ActorCritic) -> StateDict {
    policy
        .state_dict()
        .into_iter()
        .map(|(n, t)| (n, t.detach().copy()))
        .collect()
}

/// The index of the stage a checkpoint at `path` belongs to: its folder is `<k>_<stage>` (a
/// run of several stages) with that stage at position `k - 1` of `stages`; 0 otherwise.
fn resumed_stage(path: &Path, stages: &[String]) -> usize {
    let folder = path
        .parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    folder
        .split_once('_')
        .and_then(|(k, name)| {
            let k: usize = k.parse().ok()?;
            (k >= 1 && stages.get(k - 1).map(String::as_str) == Some(name)).then_some(k - 1)
        })
        .unwrap_or(0)
}

fn run() -> anyhow::Result<()> {
    let mut cli = CliArgs::parse(std::env::args().skip(1))?;
    let runs_root = path_arg(&mut cli, "runs_dir")?.unwrap_or_else(|| PathBuf::from("runs"));
    let resume = path_arg(&mut cli, "resume")?;
    let prior_path = path_arg(&mut cli, "prior")?;
    if let Some(dir) = path_arg(&mut cli, "plot")? {
        for d in tasks::report::plot_from_csv(&dir)? {
            println!("plots redrawn in {}", d.display());
        }
        return Ok(());
    }
    if let Some(runs) = list_arg(&mut cli, "compare")? {
        return compare(&mut cli, runs);
    }
    if let Some(extra) = cli.positional.first() {
        anyhow::bail!("unexpected argument `{extra}`: arguments are task=NAME and key.path=value");
    }
    let task = load_task(&cli, "h1_2_imitate")?;
    check_stages(&task)?;
    let merged = gbc_core::config::to_toml_string(&task.table);
    let run_dir = runs_root
        .join(&task.config.task.name)
        .join(gbc_core::io::timestamp());
    gbc_core::io::atomic_write(&run_dir.join("config.toml"), merged.as_bytes())?;
    println!(
        "# merged config of task `{}` (from {})\n{merged}",
        task.config.task.name,
        task.source.display()
    );
    tracing::info!(run_dir = %run_dir.display(), "run folder");

    let robot_path = robot_toml(&task.config.task.robot);
    let robot = load_robot(&robot_path)?;
    tracing::info!(
        robot = %robot.desc.name,
        dofs = robot.model.num_dofs(),
        links = robot.model.links.len(),
        mass_kg = format!("{:.2}", robot.model.total_mass()),
        "robot loaded from {}",
        robot_path.display()
    );

    let cfg = &task.config;
    let device = tasks::device(&cfg.train.device)?;
    if device != tch::Device::Cpu {
        tracing::warn!(
            "device {:?}: the env tensors go there; the trainer's storage is on the CPU",
            device
        );
    }
    gbc_rl::runners::seed_torch(cfg.train.seed, cfg.train.torch_threads);
    if let Some(dir) = tasks::ensure_dataset(&task, &robot)? {
        println!("reference dataset built in {}", dir.display());
    }
    let reference = tasks::load_reference(&task)?;
    let policy_cfg = cfg.policy.policy_config(&task.source)?;
    let t_all = std::time::Instant::now();

    let mut prior: Option<StateDict> = match &prior_path {
        Some(p) => Some(gbc_rl::checkpoint::load(p)?.policy),
        None => None,
    };
    let stages = cfg.train.stages.clone();
    // A resumed run continues the stage its checkpoint belongs to (the stage folder
    // `<k>_<stage>` it sits in; the first stage otherwise) and skips those before it.
    let first = match &resume {
        Some(r) => resumed_stage(r, &stages),
        None => 0,
    };
    if first > 0 && prior.is_none() {
        // The stage-2 teacher's frozen weights come back from the checkpoint (`aux.dagger.
        // teacher.net.*`); the checkpoint's own policy only stands in for pi_D until then.
        let r = resume.as_ref().map(gbc_rl::checkpoint::load).transpose()?;
        if let Some(ck) = r {
            if stages[first] == "dagger_stage2"
                && !ck.aux.keys().any(|k| k.starts_with("dagger.teacher.net."))
            {
                anyhow::bail!(
                    "{}: this stage-2 checkpoint predates the teacher's weights in checkpoints: \
                     pass prior=PATH/model_N.safetensors (the stage-1 policy) as well",
                    ck.path.display()
                );
            }
            prior = Some(ck.policy);
        }
    }
    let mut summary = Vec::new();
    // The last stage's observation spec, action count and seed: what the export rebuilds the
    // policy for (its weights are `prior` after the loop).
    let mut last_stage: Option<(gbc_core::vec_env::ObservationSpec, usize, u64)> = None;
    for (k, stage) in stages.iter().enumerate().skip(first) {
        let st = stage_task(&task, stage)?;
        let scfg = &st.config;
        let iterations = scfg
            .stage
            .get(stage)
            .and_then(|s| s.max_iterations)
            .unwrap_or(scfg.train.max_iterations);
        let stage_dir = if stages.len() == 1 {
            run_dir.clone()
        } else {
            run_dir.join(format!("{}_{stage}", k + 1))
        };
        let t0 = std::time::Instant::now();
        let env = tasks::build_env_with(&st, &robot, reference.clone())
            .with_context(|| format!("stage `{stage}`: building the environment"))?;
        tracing::info!(
            stage = %stage,
            num_envs = scfg.env.num_envs,
            backend = ?scfg.env.backend,
            base = ?scfg.env.base,
            ground = scfg.env.ground,
            obs = ?env.observation_spec(),
            actions = env.num_actions(),
            "environment built in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        let spec = env.observation_spec();
        let na = env.num_actions();
        let mut policy =
            gbc_rl::modules::factory::build_policy(&policy_cfg, &spec, na, scfg.train.seed)?;
        if let Some(p) = &prior {
            policy
                .load_state_dict(p)
                .with_context(|| format!("stage `{stage}`: starting from the previous policy"))?;
        }
        if let Some(std) = scfg.stage.get(stage).and_then(|s| s.noise_std) {
            policy
                .set_action_std(std)
                .with_context(|| format!("{}: stage.{stage}.noise_std", task.source.display()))?;
        }
        let teacher = if stage == "dagger_stage2" {
            let p = prior.as_ref().ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: train.stages: `dagger_stage2` needs the stage-1 prior: list \
                     `dagger_stage1` before it, or pass prior=PATH/model_N.safetensors",
                    task.source.display()
                )
            })?;
            let mut t =
                gbc_rl::modules::factory::build_policy(&policy_cfg, &spec, na, scfg.train.seed)?;
            t.load_state_dict(p)?;
            let dagger = scfg
                .stage
                .get(stage)
                .map(|s| s.dagger.clone())
                .unwrap_or_default();
            Some(LoraTeacher::new(t, dagger, scfg.train.seed)?)
        } else {
            None
        };
        tracing::info!(stage = %stage, class = %scfg.policy.class, iterations, "policy built");
        let runner_cfg = RunnerConfig {
            log_dir: Some(stage_dir.clone()),
            seed: scfg.train.seed,
            ..scfg.runner.clone()
        };
        let mut runner = OnPolicyRunner::new(env, policy, scfg.algorithm.clone(), runner_cfg)?;
        runner.set_checkpoint_config(merged.clone());
        if let Some(t) = teacher {
            runner.add_auxiliary_loss(Box::new(DaggerImitation::new(t)));
        }
        if let Some(s) = scfg.stage.get(stage) {
            if s.reference_bc.enabled() {
                // Its schedule, like DAgger's teacher, continues from a resumed checkpoint.
                let term = ReferenceBc::new(s.reference_bc.clone())
                    .with_context(|| format!("stage.{stage}.reference_bc"))?;
                runner.add_auxiliary_loss(Box::new(term));
            }
            if s.masked_distill.enabled() {
                let term = MaskedDistill::new(s.masked_distill.clone())
                    .with_context(|| format!("stage.{stage}.masked_distill"))?;
                runner.add_auxiliary_loss(Box::new(term));
            }
        }
        let mut iterations = iterations;
        if k == first
            && let Some(r) = &resume
        {
            let saved = gbc_rl::checkpoint::load(r)?.config;
            if saved.as_deref().is_some_and(|c| c != merged) {
                tracing::warn!(
                    "{}: the checkpoint was trained with another config than this run's (its \
                     `meta.config` differs); the resumed run follows this one",
                    r.display()
                );
            }
            runner.load(r)?;
            // The run goes on to the stage's iteration count, as if it had not stopped (raise
            // `max_iterations` to train further).
            let done = runner.iteration();
            iterations = iterations.saturating_sub(done);
            println!(
                "resumed `{stage}` from {} at iteration {done}: {iterations} iterations to go",
                r.display()
            );
        }
        println!(
            "stage {}/{}: `{stage}`, {iterations} iterations, {} envs ({:?} base, ground {})",
            k + 1,
            stages.len(),
            scfg.env.num_envs,
            scfg.env.base,
            if scfg.env.ground { "on" } else { "off" }
        );
        let stats = runner.learn(iterations)?;
        tasks::report::plot_stage(&stage_dir, &format!("{} ({stage})", cfg.task.name), &stats)?;
        summary.push(stage_summary(
            stage,
            &stats,
            t0.elapsed().as_secs_f64(),
            &stage_dir,
        ));
        prior = Some(copy_state(&runner.policy));
        last_stage = Some((spec, na, scfg.train.seed));
    }

    let mut exported = None;
    if let (Some((spec, na, seed)), Some(state)) = (last_stage, &prior) {
        let mut p = gbc_rl::modules::factory::build_policy(&policy_cfg, &spec, na, seed)?;
        p.load_state_dict(state)?;
        p.set_training(false);
        let espec = gbc_rl::export::ExportSpec::new(&spec, &p.actor_groups(), na)?;
        let pt = run_dir.join("policy.pt");
        gbc_rl::export::export_torchscript(p.as_ref(), &espec, &pt)
            .context("exporting the policy to TorchScript")?;
        exported = Some(pt);
    }

    println!(
        "\ntrain: `{}` in {:.0} s",
        cfg.task.name,
        t_all.elapsed().as_secs_f64()
    );
    for line in &summary {
        println!("  {line}");
    }
    println!(
        "run folder: {} (config.toml; per stage: progress.csv, TensorBoard events, \
         model_<it>.safetensors, learning_curve.png, rewards.png, curriculum.png)",
        run_dir.display()
    );
    if let Some(pt) = exported {
        println!(
            "TorchScript policy: {} (inputs in {})",
            pt.display(),
            pt.with_extension("json").display()
        );
    }
    if let Some(ck) = last_checkpoint(&run_dir) {
        // Play rebuilds the run's world, so a MuJoCo run needs a MuJoCo build to play.
        let features = match cfg.env.backend {
            gbc_envs::env::BackendKind::Mujoco => " --features tasks/mujoco",
            _ => "",
        };
        println!(
            "play it: cargo run --release{features} --bin play -- checkpoint={} episodes=32",
            ck.display()
        );
    }
    Ok(())
}

fn stage_summary(stage: &str, stats: &[IterationStats], secs: f64, dir: &Path) -> String {
    let first = stats
        .first()
        .map(|s| s.mean_step_reward)
        .unwrap_or(f64::NAN);
    let last = stats.last().map(|s| s.mean_step_reward).unwrap_or(f64::NAN);
    let len = match stats
        .last()
        .and_then(|s| s.mean_episode_length)
        .filter(|l| l.is_finite())
    {
        Some(l) => format!("{l:.0} steps"),
        None => "- (no episode has ended yet)".to_string(),
    };
    format!(
        "{stage}: {} iterations in {secs:.0} s; mean step reward {first:.4} -> {last:.4}, \
         mean episode length {len} ({})",
        stats.len(),
        dir.display()
    )
}

/// The newest `model_<it>.safetensors` of the run (the last stage's last checkpoint).
fn last_checkpoint(run_dir: &Path) -> Option<PathBuf> {
    let mut dirs = vec![run_dir.to_path_buf()];
    let mut subs: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    subs.sort();
    dirs.extend(subs);
    let mut best: Option<(PathBuf, usize)> = None;
    for d in dirs.iter().rev() {
        for e in std::fs::read_dir(d).ok()?.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if let Some(it) = name
                .strip_prefix("model_")
                .and_then(|s| s.strip_suffix(".safetensors"))
                .and_then(|s| s.parse::<usize>().ok())
                && best.as_ref().is_none_or(|(_, b)| it > *b)
            {
                best = Some((e.path(), it));
            }
        }
        if best.is_some() {
            break;
        }
    }
    best.map(|(p, _)| p)
}
