//! Benchmark of the trainer: PPO update time per iteration of an actor-critic and policy
//! inference time per environment step, on synthetic rollouts (1024 envs x 24 steps, 5 epochs x
//! 4 mini-batches by default), and the same update of a Python peer in the same invocation for
//! the ratio: rsl_rl for the MLP, a plain PyTorch `nn.TransformerEncoder` actor-critic of the same
//! shape for the MMTransformer. Prints one JSON line per figure on stdout.
//!
//! `cargo run --release -p gbc-rl --bin bench-train -- [--backbone mlp|mm_transformer]
//!  [--envs N] [--steps T] [--policy-obs D] [--critic-obs D] [--actions A] [--threads K]
//!  [--repeats R] [--shards S (0: the policy's preference)] [--no-rsl-rl]
//!  [--python EXE]` and, for the MMTransformer, `[--d-model D]
//!  [--layers L] [--heads H] [--obs-tokens K] [--ref-obs D] [--ref-tokens K]
//!  [--reference-fraction F] [--critic mlp|transformer|shared] [--no-fused] [--bf16]`. The default
//!  MMTransformer shape is the issue's: 18 tokens (`[cls]`, 8 observation tokens, `[sep]`,
//!  8 reference tokens), d_model 64, 2 layers, 4 heads, MLP critic.
//!
//! The peers run with `PYTHONPATH=$GBC_BENCH_PYTHONPATH` (default
//! `/tmp/gbc-bench-py:<workspace>/.libtorch`: `pip install --target /tmp/gbc-bench-py
//! --no-deps rsl-rl-lib==5.5.1 tensordict==0.15.3 numpy cloudpickle 'pyvers<0.3'` and the torch
//! 2.13 wheel unpacked in `.libtorch`; a CUDA wheel also needs its CUDA libraries, or stubs of
//! them, on `LD_LIBRARY_PATH`: `python3 gbc-rl/src/bin/make_cuda_stubs.py` writes those to
//! `/tmp/cudastubs`). `--no-rsl-rl` skips the peer.

use std::process::Command;
use std::time::Instant;

use gbc_core::vec_env::ReferenceObservation;
use gbc_core::vec_env::{ObsGroupSpec, ObservationSpec, Observations};
use gbc_rl::algorithms::{Ppo, PpoConfig};
use gbc_rl::modules::{
    ActorCritic, CriticKind, MlpActorCriticConfig, MmTransformerConfig, PolicyConfig,
    TokenizerConfig, build_policy,
};
use gbc_rl::rng::TrainerRng;
use gbc_rl::runners::seed_torch;
use gbc_rl::storage::{RolloutStorage, Transition};

const RSL_RL_SCRIPT: &str = include_str!("bench_rsl_rl.py");
const TORCH_MMT_SCRIPT: &str = include_str!("bench_mmt_torch.py");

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
    backbone: String,
    d_model: i64,
    layers: usize,
    heads: i64,
    obs_tokens: usize,
    ref_obs: usize,
    ref_tokens: usize,
    reference_fraction: f64,
    critic: String,
    fused: bool,
    bf16: bool,
    shards: usize,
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
        backbone: "mlp".into(),
        d_model: 64,
        layers: 2,
        heads: 4,
        obs_tokens: 8,
        ref_obs: 64,
        ref_tokens: 8,
        reference_fraction: 1.0,
        critic: "mlp".into(),
        fused: true,
        bf16: false,
        shards: PpoConfig::default().update_shards,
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
            "--backbone" => a.backbone = val("--backbone")?,
            "--d-model" => a.d_model = num(val("--d-model")?, "--d-model")? as i64,
            "--layers" => a.layers = num(val("--layers")?, "--layers")?,
            "--heads" => a.heads = num(val("--heads")?, "--heads")? as i64,
            "--obs-tokens" => a.obs_tokens = num(val("--obs-tokens")?, "--obs-tokens")?,
            "--ref-obs" => a.ref_obs = num(val("--ref-obs")?, "--ref-obs")?,
            "--ref-tokens" => a.ref_tokens = num(val("--ref-tokens")?, "--ref-tokens")?,
            "--reference-fraction" => {
                a.reference_fraction = val("--reference-fraction")?
                    .parse::<f64>()
                    .map_err(|e| format!("--reference-fraction: {e}"))?
            }
            "--critic" => a.critic = val("--critic")?,
            "--no-fused" => a.fused = false,
            "--bf16" => a.bf16 = true,
            "--shards" => a.shards = num(val("--shards")?, "--shards")?,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

/// Synthetic observations; with `reference = Some((D_ref, fraction))` also a reference stream
/// present in a random `fraction` of the rows.
fn random_obs(
    rng: &mut TrainerRng,
    n: i64,
    dp: i64,
    dc: i64,
    reference: Option<(i64, f64)>,
) -> Observations {
    let groups = vec![
        ("policy".into(), rng.normal_tensor(&[n, dp])),
        ("critic".into(), rng.normal_tensor(&[n, dc])),
    ];
    let reference = reference.map(|(dr, f)| {
        let mask = rng.uniform_tensor(&[n], 0.0, 1.0).lt(f);
        ReferenceObservation {
            obs: rng.normal_tensor(&[n, dr]) * mask.to_kind(tch::Kind::Float).unsqueeze(1),
            mask,
        }
    });
    Observations::new(groups, reference)
}

/// `width` split into `k` terms as even as possible (the first `width % k` one wider).
fn even_terms(width: usize, k: usize) -> Vec<usize> {
    let k = k.clamp(1, width.max(1));
    (0..k)
        .map(|i| width / k + usize::from(i < width % k))
        .collect()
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
    gbc_core::runtime::tune_allocator();
    gbc_core::logging::init_logging();
    let args = parse()?;
    seed_torch(0, args.threads);
    let (n, dp, dc) = (
        args.envs as i64,
        args.policy_obs as i64,
        args.critic_obs as i64,
    );
    let mmt = match args.backbone.as_str() {
        "mlp" => false,
        "mm_transformer" => true,
        other => return Err(format!("--backbone {other}: expected mlp or mm_transformer").into()),
    };
    let reference = mmt.then_some((args.ref_obs as i64, args.reference_fraction));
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
        reference_dim: mmt.then_some(args.ref_obs),
    };
    let net = if mmt {
        let critic = match args.critic.as_str() {
            "mlp" => CriticKind::Mlp,
            "transformer" => CriticKind::Transformer,
            "shared" => CriticKind::Shared,
            other => {
                return Err(
                    format!("--critic {other}: expected mlp, transformer or shared").into(),
                );
            }
        };
        PolicyConfig::MmTransformer(Box::new(MmTransformerConfig {
            d_model: args.d_model,
            num_heads: args.heads,
            num_layers: args.layers,
            observation: TokenizerConfig::per_term(even_terms(args.policy_obs, args.obs_tokens)),
            reference: TokenizerConfig::per_term(even_terms(args.ref_obs, args.ref_tokens)),
            critic,
            critic_observation: TokenizerConfig::per_term(even_terms(
                args.critic_obs,
                args.obs_tokens,
            )),
            fused_attention: args.fused,
            bf16: args.bf16,
            ..Default::default()
        }))
    } else {
        PolicyConfig::Mlp(MlpActorCriticConfig::default())
    };
    let d_model = match &net {
        PolicyConfig::Mlp(c) => c.actor_hidden_dims.first().copied().unwrap_or(0),
        PolicyConfig::MmTransformer(c) => c.d_model,
    };
    let mut policy = build_policy(&net, &spec, args.actions, 0)?;
    let cfg = PpoConfig {
        update_shards: args.shards,
        ..Default::default()
    };
    let shards = cfg.shards_for(&policy);
    let mut ppo = Ppo::new(cfg.clone(), &policy)?;
    let mut storage = RolloutStorage::new(&spec, args.envs, args.steps, args.actions);
    let mut rng = TrainerRng::seed_from_u64(0);

    let mut update_s = Vec::new();
    let mut infer_s = Vec::new();
    let mut obs = random_obs(&mut rng, n, dp, dc, reference);
    for r in 0..=args.repeats {
        tch::no_grad(|| -> Result<(), Box<dyn std::error::Error>> {
            for _ in 0..args.steps {
                let t0 = Instant::now();
                let out = policy.act(&obs, &mut rng)?;
                infer_s.push(t0.elapsed().as_secs_f64());
                storage.record_observations(&obs)?;
                let next = random_obs(&mut rng, n, dp, dc, reference);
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
    let mut fields = serde_json::json!({
        "backbone": args.backbone, "d_model": d_model, "envs": args.envs, "steps": args.steps,
        "epochs": cfg.num_learning_epochs, "mini_batches": cfg.num_mini_batches,
        "policy_obs": args.policy_obs, "critic_obs": args.critic_obs, "actions": args.actions,
        "threads": args.threads, "update_shards": shards,
    });
    if mmt && let Some(m) = fields.as_object_mut() {
        let tokens = 2 + args.obs_tokens.min(args.policy_obs) + args.ref_tokens.min(args.ref_obs);
        for (k, v) in [
            ("layers", serde_json::json!(args.layers)),
            ("heads", serde_json::json!(args.heads)),
            ("tokens", serde_json::json!(tokens)),
            ("ref_obs", serde_json::json!(args.ref_obs)),
            (
                "reference_fraction",
                serde_json::json!(args.reference_fraction),
            ),
            ("critic", serde_json::json!(args.critic)),
            ("fused_attention", serde_json::json!(args.fused)),
            ("bf16", serde_json::json!(args.bf16)),
        ] {
            m.insert(k.into(), v);
        }
    }
    let ours = median(update_s);
    figure("ppo_update_s", ours, "s", fields.clone());
    figure(
        "inference_ms_per_step",
        1e3 * median(infer_s),
        "ms",
        fields.clone(),
    );

    if args.rsl_rl && mmt {
        torch_peer(&args, ours, &fields)?;
    } else if args.rsl_rl {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let pypath = std::env::var("GBC_BENCH_PYTHONPATH")
            .unwrap_or_else(|_| format!("/tmp/gbc-bench-py:{}", root.join(".libtorch").display()));
        let script = write_script("bench_rsl_rl.py", RSL_RL_SCRIPT)?;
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
        remove_script(&script);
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

/// The plain PyTorch MMTransformer-shaped actor-critic on the same shapes (`bench_mmt_torch.py`).
fn torch_peer(
    args: &Args,
    ours: f64,
    fields: &serde_json::Value,
) -> Result<(), Box<dyn std::error::Error>> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let pypath = std::env::var("GBC_BENCH_PYTHONPATH")
        .unwrap_or_else(|_| format!("/tmp/gbc-bench-py:{}", root.join(".libtorch").display()));
    let script = write_script("bench_mmt_torch.py", TORCH_MMT_SCRIPT)?;
    let out = Command::new(&args.python)
        .arg(&script)
        .args([
            args.envs.to_string(),
            args.steps.to_string(),
            args.policy_obs.to_string(),
            args.critic_obs.to_string(),
            args.actions.to_string(),
            args.threads.to_string(),
            args.repeats.to_string(),
            args.d_model.to_string(),
            args.layers.to_string(),
            args.heads.to_string(),
            args.obs_tokens.to_string(),
            args.ref_obs.to_string(),
            args.ref_tokens.to_string(),
            args.reference_fraction.to_string(),
            args.critic.clone(),
        ])
        .env("PYTHONPATH", &pypath)
        .env("OMP_NUM_THREADS", args.threads.to_string())
        .output();
    remove_script(&script);
    match out {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            let line = text
                .lines()
                .rev()
                .find(|l| l.starts_with('{'))
                .unwrap_or("{}");
            let v: serde_json::Value = serde_json::from_str(line)?;
            if let Some(theirs) = v.get("pytorch_update_s").and_then(|x| x.as_f64()) {
                figure("pytorch_update_s", theirs, "s", fields.clone());
                figure(
                    "update_ratio_vs_pytorch",
                    ours / theirs,
                    "ratio",
                    fields.clone(),
                );
            }
            if let Some(inf) = v
                .get("pytorch_inference_ms_per_step")
                .and_then(|x| x.as_f64())
            {
                figure("pytorch_inference_ms_per_step", inf, "ms", fields.clone());
            }
        }
        Ok(o) => {
            tracing::warn!(stderr = %String::from_utf8_lossy(&o.stderr), "PyTorch benchmark failed; skipped")
        }
        Err(e) => {
            tracing::warn!(error = %e, python = %args.python, "could not run python; PyTorch peer skipped")
        }
    }
    Ok(())
}

/// Writes a peer script into a fresh private directory: Python puts the script's directory first
/// on `sys.path`, so next to other files in the shared temp dir a stray `inspect.py` (say) would
/// shadow the standard library.
fn write_script(name: &str, text: &str) -> std::io::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("gbc_bench_{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join(name);
    std::fs::write(&path, text)?;
    Ok(path)
}

fn remove_script(path: &std::path::Path) {
    let _ = std::fs::remove_file(path);
    if let Some(dir) = path.parent() {
        let _ = std::fs::remove_dir(dir);
    }
}
