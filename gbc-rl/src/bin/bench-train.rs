//! Benchmark of the trainer: PPO update time per iteration of the MLP actor-critic and policy
//! inference time per environment step, on synthetic rollouts (1024 envs x 24 steps, 5 epochs x
//! 4 mini-batches by default), and the same update of rsl_rl in the same invocation for the
//! ratio. Prints one JSON line per figure on stdout.
//!
//! `cargo run --release -p gbc-rl --bin bench-train -- [--envs N] [--steps T] [--policy-obs D]
//!  [--critic-obs D] [--actions A] [--threads K] [--repeats R] [--no-rsl-rl] [--python EXE]`
//!
//! rsl_rl is run with `PYTHONPATH=$GBC_BENCH_PYTHONPATH` (default
//! `/tmp/gbc-bench-py:<workspace>/.libtorch`: `pip install --target /tmp/gbc-bench-py
//! --no-deps rsl-rl-lib==5.5.1 tensordict==0.15.3 numpy cloudpickle 'pyvers<0.3'` and the torch
//! 2.13 wheel unpacked in `.libtorch`).

use std::process::Command;
use std::time::Instant;

use gbc_core::vec_env::{ObsGroupSpec, ObservationSpec, Observations};
use gbc_rl::algorithms::{Ppo, PpoConfig};
use gbc_rl::modules::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
use gbc_rl::rng::TrainerRng;
use gbc_rl::runners::seed_torch;
use gbc_rl::storage::{RolloutStorage, Transition};

const RSL_RL_SCRIPT: &str = include_str!("bench_rsl_rl.py");

struct Args {
    envs: usize,
    steps: usize,
    policy_obs: usize,
    critic_obs: usize,
    actions: usize,
    threads: i32,
    repeats: usize,
    rsl_rl: bool,
    python: String,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        envs: 1024,
        steps: 24,
        policy_obs: 96,
        critic_obs: 128,
        actions: 23,
        threads: 2,
        repeats: 3,
        rsl_rl: true,
        python: "python3".into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = |name: &str| it.next().ok_or_else(|| format!("{name} needs a value"));
        let num = |s: String, name: &str| s.parse::<usize>().map_err(|e| format!("{name}: {e}"));
        match flag.as_str() {
            "--envs" => a.envs = num(val("--envs")?, "--envs")?,
            "--steps" => a.steps = num(val("--steps")?, "--steps")?,
            "--policy-obs" => a.policy_obs = num(val("--policy-obs")?, "--policy-obs")?,
            "--critic-obs" => a.critic_obs = num(val("--critic-obs")?, "--critic-obs")?,
            "--actions" => a.actions = num(val("--actions")?, "--actions")?,
            "--threads" => a.threads = num(val("--threads")?, "--threads")? as i32,
            "--repeats" => a.repeats = num(val("--repeats")?, "--repeats")?.max(1),
            "--python" => a.python = val("--python")?,
            "--no-rsl-rl" => a.rsl_rl = false,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

fn random_obs(rng: &mut TrainerRng, n: i64, dp: i64, dc: i64) -> Observations {
    Observations::new(
        vec![
            ("policy".into(), rng.normal_tensor(&[n, dp])),
            ("critic".into(), rng.normal_tensor(&[n, dc])),
        ],
        None,
    )
}

fn figure(figure: &str, value: f64, unit: &str, extra: serde_json::Value) {
    let mut o =
        serde_json::json!({"bench": "train", "figure": figure, "value": value, "unit": unit});
    if let (Some(m), Some(e)) = (o.as_object_mut(), extra.as_object()) {
        for (k, v) in e {
            m.insert(k.clone(), v.clone());
        }
    }
    println!("{o}");
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    gbc_core::logging::init_logging();
    let args = parse()?;
    seed_torch(0, args.threads);
    let (n, dp, dc) = (
        args.envs as i64,
        args.policy_obs as i64,
        args.critic_obs as i64,
    );
    let spec = ObservationSpec {
        groups: vec![
            ObsGroupSpec {
                name: "policy".into(),
                dim: args.policy_obs,
            },
            ObsGroupSpec {
                name: "critic".into(),
                dim: args.critic_obs,
            },
        ],
        reference_dim: None,
    };
    let net = MlpActorCriticConfig::default();
    let d_model = net.actor_hidden_dims.first().copied().unwrap_or(0);
    let mut policy = MlpActorCritic::new(&spec, args.actions, net, 0)?;
    let cfg = PpoConfig::default();
    let mut ppo = Ppo::new(cfg.clone(), &policy)?;
    let mut storage = RolloutStorage::new(&spec, args.envs, args.steps, args.actions);
    let mut rng = TrainerRng::seed_from_u64(0);

    let mut update_s = Vec::new();
    let mut infer_s = Vec::new();
    let mut obs = random_obs(&mut rng, n, dp, dc);
    for r in 0..=args.repeats {
        tch::no_grad(|| -> Result<(), Box<dyn std::error::Error>> {
            for _ in 0..args.steps {
                let t0 = Instant::now();
                let out = policy.act(&obs, &mut rng)?;
                infer_s.push(t0.elapsed().as_secs_f64());
                storage.record_observations(&obs)?;
                let next = random_obs(&mut rng, n, dp, dc);
                policy.update_normalization(&next);
                let rewards = rng.normal_tensor(&[n]);
                let dones = rng.uniform_tensor(&[n], 0.0, 1.0).lt(1.0 / 24.0);
                storage.add_transition(&Transition {
                    actions: &out.actions,
                    rewards: &rewards,
                    dones: &dones,
                    values: &out.value,
                    log_prob: &out.log_prob,
                    mean: &out.mean,
                    std: &out.std,
                })?;
                obs = next;
            }
            let last = policy.value(&obs)?;
            storage.compute_returns(&last, cfg.gamma, cfg.lam, true);
            Ok(())
        })?;
        let t0 = Instant::now();
        ppo.update(&mut policy, &storage, &mut rng, r)?;
        let dt = t0.elapsed().as_secs_f64();
        storage.clear();
        if r > 0 {
            update_s.push(dt);
        }
        tracing::info!(repeat = r, update_s = dt, "ppo update");
    }
    let fields = serde_json::json!({
        "backbone": "mlp", "d_model": d_model, "envs": args.envs, "steps": args.steps,
        "epochs": cfg.num_learning_epochs, "mini_batches": cfg.num_mini_batches,
        "policy_obs": args.policy_obs, "critic_obs": args.critic_obs, "actions": args.actions,
        "threads": args.threads,
    });
    let ours = median(update_s);
    figure("ppo_update_s", ours, "s", fields.clone());
    figure(
        "inference_ms_per_step",
        1e3 * median(infer_s),
        "ms",
        fields.clone(),
    );

    if args.rsl_rl {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let pypath = std::env::var("GBC_BENCH_PYTHONPATH")
            .unwrap_or_else(|_| format!("/tmp/gbc-bench-py:{}", root.join(".libtorch").display()));
        let script =
            std::env::temp_dir().join(format!("gbc_bench_rsl_rl_{}.py", std::process::id()));
        std::fs::write(&script, RSL_RL_SCRIPT)?;
        let out = Command::new(&args.python)
            .arg(&script)
            .args(
                [
                    args.envs,
                    args.steps,
                    args.policy_obs,
                    args.critic_obs,
                    args.actions,
                    args.threads as usize,
                    args.repeats,
                ]
                .map(|x| x.to_string()),
            )
            .env("PYTHONPATH", &pypath)
            .env("OMP_NUM_THREADS", args.threads.to_string())
            .output();
        let _ = std::fs::remove_file(&script);
        match out {
            Ok(o) if o.status.success() => {
                let text = String::from_utf8_lossy(&o.stdout);
                let line = text
                    .lines()
                    .rev()
                    .find(|l| l.starts_with('{'))
                    .unwrap_or("{}");
                let v: serde_json::Value = serde_json::from_str(line)?;
                if let Some(theirs) = v.get("rsl_rl_update_s").and_then(|x| x.as_f64()) {
                    figure("rsl_rl_update_s", theirs, "s", fields.clone());
                    figure(
                        "update_ratio_vs_rsl_rl",
                        ours / theirs,
                        "ratio",
                        fields.clone(),
                    );
                }
                if let Some(inf) = v
                    .get("rsl_rl_inference_ms_per_step")
                    .and_then(|x| x.as_f64())
                {
                    figure("rsl_rl_inference_ms_per_step", inf, "ms", fields);
                }
            }
            Ok(o) => {
                tracing::warn!(stderr = %String::from_utf8_lossy(&o.stderr), "rsl_rl benchmark failed; skipped")
            }
            Err(e) => {
                tracing::warn!(error = %e, python = %args.python, "could not run python; rsl_rl skipped")
            }
        }
    }
    Ok(())
}
