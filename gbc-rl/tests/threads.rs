//! Reproducibility across libtorch thread counts (own process: the thread count is global).

use gbc_core::vec_env::VecEnv;
use gbc_rl::algorithms::PpoConfig;
use gbc_rl::envs::toy::{PointMass, PointMassConfig};
use gbc_rl::modules::{MlpActorCritic, MlpActorCriticConfig};
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig, seed_torch};

fn run(threads: i32) -> Vec<(f64, f64, f64)> {
    seed_torch(11, threads);
    let env = PointMass::new(PointMassConfig {
        num_envs: 64,
        seed: 11,
        ..Default::default()
    });
    let net = MlpActorCriticConfig {
        actor_hidden_dims: vec![64, 64],
        critic_hidden_dims: vec![64, 64],
        ..Default::default()
    };
    let policy = MlpActorCritic::new(&env.observation_spec(), env.num_actions(), net, 11).unwrap();
    let cfg = RunnerConfig {
        progress: false,
        save_interval: 0,
        seed: 11,
        ..Default::default()
    };
    let mut r = OnPolicyRunner::new(env, policy, PpoConfig::default(), cfg).unwrap();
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
        .collect()
}

#[test]
fn one_and_two_threads_train_identically() {
    assert_eq!(run(1), run(2));
}
