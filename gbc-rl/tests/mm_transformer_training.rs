//! The MMTransformer under PPO: it learns the point-mass tracking task (and uses the reference
//! to do so), runs reproduce, checkpoints round-trip through the runner, LoRA adapters train
//! alone.

use std::collections::BTreeMap;

use gbc_core::vec_env::VecEnv;
use gbc_rl::algorithms::PpoConfig;
use gbc_rl::envs::toy::{PointMassConfig, PointMassTracking, evaluate_episode};
use gbc_rl::modules::{
    ActorCritic, LoraTarget, MmTransformerActorCritic, MmTransformerConfig, PolicyConfig,
    TokenizerConfig, build_policy,
};
use gbc_rl::optim::{Adam, OptimizerKind};
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig, seed_torch};
use tch::{Kind, Tensor};

fn net_config() -> MmTransformerConfig {
    MmTransformerConfig {
        d_model: 32,
        num_heads: 4,
        num_layers: 2,
        // policy = [p, g_t], reference = [g_t+1, g_t+2]: one token per 2-D point.
        observation: TokenizerConfig::per_term(vec![2, 2]),
        reference: TokenizerConfig::per_term(vec![2, 2]),
        critic_hidden_dims: vec![64, 64],
        ..Default::default()
    }
}

fn env(num_envs: usize, seed: u64, reference_fraction: f64) -> PointMassTracking {
    PointMassTracking::new(PointMassConfig {
        num_envs,
        seed,
        reference_fraction,
        ..Default::default()
    })
}

fn runner(
    seed: u64,
    num_envs: usize,
    log_dir: Option<std::path::PathBuf>,
) -> OnPolicyRunner<PointMassTracking, Box<dyn ActorCritic>> {
    seed_torch(seed, 1);
    let e = env(num_envs, seed, 0.5);
    let policy = build_policy(
        &PolicyConfig::MmTransformer(Box::new(net_config())),
        &e.observation_spec(),
        e.num_actions(),
        seed,
    )
    .unwrap();
    let cfg = RunnerConfig {
        seed,
        log_dir,
        progress: false,
        save_interval: 0,
        ..Default::default()
    };
    OnPolicyRunner::new(e, policy, PpoConfig::default(), cfg).unwrap()
}

fn eval(policy: &mut Box<dyn ActorCritic>, env: &mut PointMassTracking) -> f64 {
    policy.set_training(false);
    let r = evaluate_episode(env, |o| Ok(policy.act_inference(o)?)).unwrap();
    policy.set_training(true);
    r
}

#[test]
fn ppo_with_the_mm_transformer_learns_tracking_and_uses_the_reference() {
    let step = PointMassConfig::default().step_size;
    let mut eval_ref = env(512, 777, 1.0);
    let mut eval_none = env(512, 778, 0.0);
    let optimum =
        evaluate_episode(&mut eval_ref, |o| PointMassTracking::greedy_action(o, step)).unwrap();
    let mut r = runner(0, 256, None);
    let before = eval(&mut r.policy, &mut eval_ref);
    let max_iterations = 60;
    let mut last = before;
    let mut reached = None;
    for it in 1..=max_iterations {
        r.learn(1).unwrap();
        if it % 10 == 0 {
            last = eval(&mut r.policy, &mut eval_ref);
            if last >= before + 0.9 * (optimum - before) {
                reached = Some(it);
                break;
            }
        }
    }
    let without = eval(&mut r.policy, &mut eval_none);
    eprintln!(
        "mm_transformer tracking: initial {before:.3}, optimum {optimum:.3}, trained {last:.3} \
         with the reference, {without:.3} without, after {reached:?} iterations"
    );
    assert!(
        reached.is_some(),
        "return {last:.3} after {max_iterations} iterations (initial {before:.3}, optimum {optimum:.3})"
    );
    // The reference tells where the goal will be; without it the point can only chase.
    assert!(
        last > without + 0.5,
        "with reference {last:.3}, without {without:.3}"
    );
}

#[test]
fn same_seeds_same_training() {
    let run = || {
        let mut r = runner(42, 32, None);
        r.learn(2)
            .unwrap()
            .into_iter()
            .map(|s| {
                (
                    s.update.value_loss,
                    s.update.surrogate_loss,
                    s.mean_step_reward,
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

/// `resume=` with the MMTransformer and the reference stream (half the episodes have one, so the
/// key-padding mask varies): 2 iterations, a checkpoint, 2 more in a fresh runner give the bits
/// of 4 in one go.
#[test]
fn resume_continues_the_mm_transformer_run_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let figures = |v: Vec<gbc_rl::runners::IterationStats>| {
        v.into_iter()
            .map(|s| {
                (
                    s.mean_step_reward.to_bits(),
                    s.update.value_loss.to_bits(),
                    s.update.surrogate_loss.to_bits(),
                    s.update.learning_rate.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    let mut straight = runner(9, 32, None);
    let all = figures(straight.learn(4).unwrap());
    let mut first = runner(9, 32, Some(dir.path().to_path_buf()));
    assert_eq!(figures(first.learn(2).unwrap()), all[..2]);
    let mut resumed = runner(10, 32, None);
    resumed
        .load(dir.path().join("model_2.safetensors"))
        .unwrap();
    assert_eq!(figures(resumed.learn(2).unwrap()), all[2..]);
    let sa: BTreeMap<_, _> = straight.policy.state_dict().into_iter().collect();
    for (k, t) in resumed.policy.state_dict() {
        assert!(t.equal(&sa[&k]), "{k} differs from the uninterrupted run");
    }
}

#[test]
fn checkpoints_round_trip_through_the_runner() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = runner(5, 32, Some(dir.path().to_path_buf()));
    a.learn(2).unwrap();
    let ck = dir.path().join("model_2.safetensors");
    assert!(ck.is_file());
    let mut b = runner(6, 32, None);
    b.load(&ck).unwrap();
    assert_eq!(b.iteration(), 2);
    let sa: BTreeMap<_, _> = a.policy.state_dict().into_iter().collect();
    let sb = b.policy.state_dict();
    assert_eq!(sa.len(), sb.len());
    for (k, t) in sb {
        assert!(t.equal(&sa[&k]), "{k} differs after load");
    }
    assert!(sa.contains_key("reference_normalizer.mean"));
    assert!(sa["reference_normalizer.count"].int64_value(&[0]) > 0);
    // The loaded policy acts like the saved one.
    let o = a.env.reset().unwrap();
    a.policy.set_training(false);
    b.policy.set_training(false);
    let (ma, mb) = tch::no_grad(|| {
        (
            a.policy.act_inference(&o).unwrap(),
            b.policy.act_inference(&o).unwrap(),
        )
    });
    assert!(ma.equal(&mb));

    // A network of another shape is rejected, naming the tensor.
    let e = env(32, 0, 0.5);
    let other = build_policy(
        &PolicyConfig::MmTransformer(Box::new(MmTransformerConfig {
            d_model: 16,
            ..net_config()
        })),
        &e.observation_spec(),
        2,
        0,
    )
    .unwrap();
    let mut c = OnPolicyRunner::new(
        e,
        other,
        PpoConfig::default(),
        RunnerConfig {
            progress: false,
            ..Default::default()
        },
    )
    .unwrap();
    let err = c.load(&ck).unwrap_err().to_string();
    assert!(
        err.contains("model_2.safetensors") && err.contains("actor."),
        "{err}"
    );
}

#[test]
fn lora_adapters_start_at_zero_and_train_alone() {
    let e = env(64, 1, 0.5);
    let mut net = MmTransformerActorCritic::new(&e.observation_spec(), 2, net_config(), 3).unwrap();
    let mut envs = env(64, 1, 0.5);
    let o = envs.reset().unwrap();
    let before = tch::no_grad(|| net.distribution(&o).unwrap().mean);
    let frozen: BTreeMap<String, Tensor> = net
        .state_dict()
        .into_iter()
        .map(|(n, t)| (n, t.copy()))
        .collect();
    let added = net
        .add_lora(4, 8.0, &[LoraTarget::AttnOut, LoraTarget::Ffn])
        .unwrap();
    assert_eq!(
        added,
        2 * 3,
        "2 layers x (attention output + 2 FFN linears)"
    );
    let after = tch::no_grad(|| net.distribution(&o).unwrap().mean);
    assert!(
        after.equal(&before),
        "a fresh adapter must not change the output"
    );
    let params = net.actor_parameters();
    assert_eq!(params.len(), 2 * added);
    assert!(params.iter().all(|(n, _)| n.contains(".lora_")));
    assert!(net.critic_parameters().is_empty());

    // Fit the actor to a shifted copy of its own output through the adapters only.
    let target = &before + Tensor::from_slice(&[0.5f32, -0.5]);
    let mut opt = Adam::new(params, OptimizerKind::Adam);
    let loss = |net: &MmTransformerActorCritic| {
        (net.distribution(&o).unwrap().mean - &target)
            .square()
            .mean(Kind::Float)
    };
    let l0 = tch::no_grad(|| loss(&net).double_value(&[]));
    for _ in 0..30 {
        opt.zero_grad();
        loss(&net).backward();
        opt.step(1e-2);
    }
    let l1 = tch::no_grad(|| loss(&net).double_value(&[]));
    assert!(l1 < 0.2 * l0, "loss {l0} -> {l1}");
    for (n, t) in net.state_dict() {
        match frozen.get(&n) {
            Some(old) => assert!(t.equal(old), "frozen tensor {n} changed"),
            None => assert!(n.contains(".lora_"), "unexpected new tensor {n}"),
        }
    }
}
