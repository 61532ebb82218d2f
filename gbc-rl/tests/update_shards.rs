//! The data-parallel PPO update (`PpoConfig::update_shards`): the shards' summed gradients
//! give the whole mini-batch's step, the result does not depend on how many threads ran the
//! shards, and auxiliary losses see every shard in order. (Own process: libtorch's thread
//! count is global.)

mod common;

use std::sync::{Arc, Mutex};

use gbc_core::vec_env::{Observations, VecEnv};
use gbc_rl::Result;
use gbc_rl::algorithms::{AuxiliaryLoss, PpoConfig, Schedule};
use gbc_rl::envs::toy::{PointMass, PointMassConfig};
use gbc_rl::modules::distribution::Gaussian;
use gbc_rl::modules::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig, seed_torch};
use tch::{Kind, Tensor};

/// A small penalty on the action mean that records the rows of every call.
struct Recorder {
    rows: Arc<Mutex<Vec<i64>>>,
}

impl AuxiliaryLoss for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }
    fn loss(
        &mut self,
        _policy: &dyn ActorCritic,
        obs: &Observations,
        actor: &Gaussian,
    ) -> Result<Option<Tensor>> {
        self.rows
            .lock()
            .expect("recorder lock")
            .push(obs.batch_size());
        Ok(Some(actor.mean.square().mean(Kind::Float) * 0.1))
    }
}

struct Outcome {
    params: Vec<(String, Tensor)>,
    losses: Vec<(f64, f64, f64)>,
    rows: Vec<i64>,
}

fn train(threads: i32, shards: usize, with_aux: bool) -> Outcome {
    seed_torch(5, threads);
    let env = PointMass::new(PointMassConfig {
        num_envs: 50,
        seed: 5,
        ..Default::default()
    });
    let net = MlpActorCriticConfig {
        actor_hidden_dims: vec![64, 64],
        critic_hidden_dims: vec![64, 64],
        ..Default::default()
    };
    let policy = MlpActorCritic::new(&env.observation_spec(), env.num_actions(), net, 5).unwrap();
    let ppo = PpoConfig {
        update_shards: shards,
        // A fixed rate, so rounding-level differences cannot flip the adaptive rule.
        schedule: Schedule::Fixed,
        ..Default::default()
    };
    let cfg = RunnerConfig {
        progress: false,
        save_interval: 0,
        seed: 5,
        ..Default::default()
    };
    let mut r = OnPolicyRunner::new(env, policy, ppo, cfg).unwrap();
    let rows = Arc::new(Mutex::new(Vec::new()));
    if with_aux {
        r.add_auxiliary_loss(Box::new(Recorder { rows: rows.clone() }));
    }
    let stats = r.learn(1).unwrap();
    let losses = stats
        .iter()
        .map(|s| {
            (
                s.update.value_loss,
                s.update.surrogate_loss,
                s.update.entropy,
            )
        })
        .collect();
    let rows = rows.lock().unwrap().clone();
    Outcome {
        params: r.policy.state_dict(),
        losses,
        rows,
    }
}

fn max_difference(a: &[(String, Tensor)], b: &[(String, Tensor)]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|((na, ta), (nb, tb))| {
            assert_eq!(na, nb);
            (ta - tb).abs().max().double_value(&[])
        })
        .fold(0.0, f64::max)
}

#[test]
fn shards_match_the_whole_batch_and_ignore_the_thread_count() {
    let whole = train(2, 1, false);
    let two_threads = train(2, 2, false);
    let one_thread = train(1, 2, false);
    // Same step as the whole batch up to float rounding (Adam's first steps move each
    // parameter by about the learning rate, 1e-3).
    let d = max_difference(&whole.params, &two_threads.params);
    assert!(
        d < 1e-5,
        "sharded vs whole batch: max parameter difference {d}"
    );
    let (a, b) = (whole.losses[0], two_threads.losses[0]);
    assert!(
        (a.0 - b.0).abs() <= 1e-4 * a.0.abs().max(1.0),
        "{a:?} vs {b:?}"
    );
    assert!(
        (a.2 - b.2).abs() <= 1e-5 * a.2.abs().max(1.0),
        "{a:?} vs {b:?}"
    );
    // Bit for bit, whether the two shards ran side by side or one after the other.
    assert_eq!(max_difference(&two_threads.params, &one_thread.params), 0.0);
    assert_eq!(two_threads.losses, one_thread.losses);
}

#[test]
fn auxiliary_losses_see_every_shard_in_order() {
    let two_threads = train(2, 2, true);
    let one_thread = train(1, 2, true);
    let whole = train(2, 1, true);
    // 50 envs x 24 steps / 4 mini-batches = 300 rows: shards of 150, 5 epochs x 4 batches.
    assert_eq!(whole.rows, vec![300; 20]);
    assert_eq!(two_threads.rows, vec![150; 40]);
    assert_eq!(one_thread.rows, two_threads.rows);
    assert_eq!(max_difference(&two_threads.params, &one_thread.params), 0.0);
    let d = max_difference(&whole.params, &two_threads.params);
    assert!(
        d < 1e-5,
        "with an auxiliary loss: max parameter difference {d}"
    );
}

#[test]
fn by_default_the_policy_picks_the_shards() {
    // The MLP takes one shard (300 rows per mini-batch), the MMTransformer two of 150.
    let mlp = train(2, 0, true);
    assert_eq!(mlp.rows, vec![300; 20]);

    let mut r = common::tracking_mm_transformer(5, 2, 50, PpoConfig::default());
    assert_eq!(r.policy.preferred_update_shards(), 2);
    let rows = Arc::new(Mutex::new(Vec::new()));
    r.add_auxiliary_loss(Box::new(Recorder { rows: rows.clone() }));
    r.learn(1).unwrap();
    assert_eq!(*rows.lock().unwrap(), vec![150; 40]);
}
