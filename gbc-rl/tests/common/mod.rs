//! Helpers shared by the trainer's integration tests: the point-mass learning bar and a small
//! MMTransformer on the tracking point mass.
// Each test binary uses its own part of this module.
#![allow(dead_code)]

use gbc_core::vec_env::VecEnv;
use gbc_rl::algorithms::PpoConfig;
use gbc_rl::envs::toy::{PointMass, PointMassConfig, PointMassTracking, evaluate_episode};
use gbc_rl::modules::{
    ActorCritic, MmTransformerActorCritic, MmTransformerConfig, TokenizerConfig,
};
use gbc_rl::rng::TrainerRng;
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig, seed_torch};

/// Where a learning run on the point mass got to.
pub struct PointMassLearning {
    pub random: f64,
    pub optimum: f64,
    /// 90 % of the way from `random` to `optimum`.
    pub target: f64,
    /// The last evaluated return.
    pub last: f64,
    /// The first evaluated iteration at or above `target`.
    pub reached: Option<usize>,
}

/// Trains `r` for up to `max_iterations`, evaluating the deterministic policy every 10 on 1024
/// fresh episodes (seed 777), until its return reaches 90 % of the gap between a random policy
/// and the greedy optimum.
pub fn learn_point_mass<P: ActorCritic>(
    r: &mut OnPolicyRunner<PointMass, P>,
    max_iterations: usize,
) -> PointMassLearning {
    let eval_cfg = PointMassConfig {
        num_envs: 1024,
        seed: 777,
        ..Default::default()
    };
    let step = eval_cfg.step_size;
    let mut eval_env = PointMass::new(eval_cfg);
    let optimum = evaluate_episode(&mut eval_env, |o| PointMass::greedy_action(o, step)).unwrap();
    let mut rng = TrainerRng::seed_from_u64(1);
    let random = evaluate_episode(&mut eval_env, |_| Ok(rng.normal_tensor(&[1024, 2]))).unwrap();
    let target = random + 0.9 * (optimum - random);
    let mut last = f64::NEG_INFINITY;
    let mut reached = None;
    for it in 1..=max_iterations {
        r.learn(1).unwrap();
        if it % 10 == 0 {
            r.policy.set_training(false);
            last = evaluate_episode(&mut eval_env, |o| Ok(r.policy.act_inference(o)?)).unwrap();
            r.policy.set_training(true);
            if last >= target {
                reached = Some(it);
                break;
            }
        }
    }
    PointMassLearning {
        random,
        optimum,
        target,
        last,
        reached,
    }
}

/// A d_model-32 MMTransformer (one token per 2-D point) on the tracking point mass, `seed`
/// for the environment, the network, libtorch and the runner.
pub fn tracking_mm_transformer(
    seed: u64,
    threads: i32,
    num_envs: usize,
    ppo: PpoConfig,
) -> OnPolicyRunner<PointMassTracking, MmTransformerActorCritic> {
    seed_torch(seed, threads);
    let env = PointMassTracking::new(PointMassConfig {
        num_envs,
        seed,
        ..Default::default()
    });
    let net = MmTransformerConfig {
        d_model: 32,
        num_heads: 4,
        observation: TokenizerConfig::per_term(vec![2, 2]),
        reference: TokenizerConfig::per_term(vec![2, 2]),
        critic_hidden_dims: vec![32],
        ..Default::default()
    };
    let policy =
        MmTransformerActorCritic::new(&env.observation_spec(), env.num_actions(), net, seed)
            .unwrap();
    let cfg = RunnerConfig {
        progress: false,
        save_interval: 0,
        seed,
        ..Default::default()
    };
    OnPolicyRunner::new(env, policy, ppo, cfg).unwrap()
}
