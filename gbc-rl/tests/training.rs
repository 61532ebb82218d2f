//! End to end: PPO learns the point mass; runs are reproducible; checkpoints round-trip.

mod common;

use gbc_core::vec_env::VecEnv;
use gbc_rl::algorithms::PpoConfig;
use gbc_rl::envs::toy::{PointMass, PointMassConfig, PointMassTracking};
use gbc_rl::modules::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig, seed_torch};

fn small_net() -> MlpActorCriticConfig {
    MlpActorCriticConfig {
        actor_hidden_dims: vec![64, 64],
        critic_hidden_dims: vec![64, 64],
        ..Default::default()
    }
}

fn runner(
    seed: u64,
    num_envs: usize,
    log_dir: Option<std::path::PathBuf>,
) -> OnPolicyRunner<PointMass, MlpActorCritic> {
    seed_torch(seed, 1);
    let env = PointMass::new(PointMassConfig {
        num_envs,
        seed,
        ..Default::default()
    });
    let policy = MlpActorCritic::new(
        &env.observation_spec(),
        env.num_actions(),
        small_net(),
        seed,
    )
    .unwrap();
    let cfg = RunnerConfig {
        num_steps_per_env: 24,
        seed,
        log_dir,
        progress: false,
        save_interval: 0,
        ..Default::default()
    };
    OnPolicyRunner::new(env, policy, PpoConfig::default(), cfg).unwrap()
}

#[test]
fn ppo_learns_the_point_mass() {
    let mut r = runner(0, 256, None);
    let max_iterations = 150;
    let l = common::learn_point_mass(&mut r, max_iterations);
    let gap = (l.last - l.random) / (l.optimum - l.random);
    eprintln!(
        "point mass: random {:.3}, optimum {:.3}, PPO {:.3} ({:.1}% of the gap) after {:?} iterations",
        l.random,
        l.optimum,
        l.last,
        100.0 * gap,
        l.reached
    );
    assert!(
        l.reached.is_some(),
        "PPO reached {:.3} (random {:.3}, optimum {:.3}, target {:.3}) in {max_iterations} iterations",
        l.last,
        l.random,
        l.optimum,
        l.target
    );
}

#[test]
fn same_seeds_same_training() {
    let run = || {
        let mut r = runner(42, 64, None);
        r.learn(4)
            .unwrap()
            .into_iter()
            .map(|s| {
                (
                    s.update.value_loss,
                    s.update.surrogate_loss,
                    s.mean_step_reward,
                    s.update.learning_rate,
                )
            })
            .collect::<Vec<_>>()
    };
    let a = run();
    let b = run();
    assert_eq!(a, b);
}

/// `resume=` continues a run exactly: 3 iterations, a checkpoint, a fresh runner (another
/// seed, so nothing comes from its own construction) loaded from it, 3 more iterations give the
/// same bits as 6 iterations in one go: statistics, parameters, the episodes in flight (the
/// point mass's 32-step episodes straddle the 24-step rollouts, so the checkpoint falls
/// mid-episode).
#[test]
fn resume_continues_the_run_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let figures = |v: Vec<gbc_rl::runners::IterationStats>| {
        v.into_iter()
            .map(|s| {
                (
                    s.iteration,
                    s.mean_step_reward.to_bits(),
                    s.mean_episode_return.map(f64::to_bits),
                    s.update.value_loss.to_bits(),
                    s.update.surrogate_loss.to_bits(),
                    s.update.learning_rate.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    let mut straight = runner(11, 16, None);
    let all = figures(straight.learn(6).unwrap());

    let mut first = runner(11, 16, Some(dir.path().to_path_buf()));
    first.config.save_interval = 1;
    assert_eq!(figures(first.learn(3).unwrap()), all[..3]);
    let ck = dir.path().join("model_3.safetensors");
    // Every iteration's model; the episodes of the newest only (`keep_episodes` = 1).
    for it in 1..=3 {
        assert!(dir.path().join(format!("model_{it}.safetensors")).is_file());
        let ep = dir.path().join(format!("episodes_{it}.safetensors"));
        assert_eq!(ep.is_file(), it == 3, "{}", ep.display());
    }
    let (at, saved) =
        gbc_rl::checkpoint::load_episodes(gbc_rl::checkpoint::episodes_path(&ck)).unwrap();
    assert_eq!(at, 3);
    assert!(saved.get("pos").is_some() && saved.get("runner.episode_return").is_some());

    let mut resumed = runner(12, 16, None);
    resumed.load(&ck).unwrap();
    assert_eq!(figures(resumed.learn(3).unwrap()), all[3..]);
    let sa: std::collections::BTreeMap<_, _> = straight.policy.state_dict().into_iter().collect();
    for (k, t) in resumed.policy.state_dict() {
        assert!(t.equal(&sa[&k]), "{k} differs from the uninterrupted run");
    }

    // Another env count: the trainer state resumes, the episodes start afresh (a warning).
    let mut wider = runner(11, 32, None);
    wider.load(&ck).unwrap();
    assert_eq!(wider.iteration(), 3);
    wider.learn(1).unwrap();
}

#[test]
fn checkpoint_round_trip_and_logs() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = runner(5, 32, Some(dir.path().to_path_buf()));
    a.learn(3).unwrap();
    let ck = dir.path().join("model_3.safetensors");
    assert!(ck.is_file());
    // A fresh runner (other seed) loaded from the checkpoint matches the trained one.
    let mut b = runner(6, 32, None);
    b.load(&ck).unwrap();
    assert_eq!(b.iteration(), 3);
    assert_eq!(b.rng_state(), a.rng_state());
    assert_eq!(b.ppo.learning_rate, a.ppo.learning_rate);
    assert_eq!(b.ppo.optimizer.step_count(), a.ppo.optimizer.step_count());
    let sa: std::collections::BTreeMap<_, _> = a.policy.state_dict().into_iter().collect();
    for (k, t) in b.policy.state_dict() {
        assert!(t.equal(&sa[&k]), "{k} differs after load");
    }
    let oa: std::collections::BTreeMap<_, _> = a.ppo.optimizer.state_dict().into_iter().collect();
    for (k, t) in b.ppo.optimizer.state_dict() {
        assert!(t.equal(&oa[&k]), "optimizer {k} differs after load");
    }
    // Logs: one CSV row per iteration plus header, TensorBoard scalars for each iteration.
    let csv = std::fs::read_to_string(dir.path().join("progress.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    assert!(
        csv.lines()
            .next()
            .unwrap()
            .starts_with("iteration,Train/mean_reward")
    );
    let ev = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .find(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .unwrap();
    let scalars = gbc_rl::logging::tfevents::read_scalars(ev.path()).unwrap();
    let lr: Vec<_> = scalars
        .iter()
        .filter(|s| s.1 == "Loss/learning_rate")
        .map(|s| s.0)
        .collect();
    assert_eq!(lr, vec![1, 2, 3]);

    // A checkpoint for a different network is rejected, naming the field.
    seed_torch(0, 1);
    let env = PointMass::new(PointMassConfig {
        num_envs: 32,
        ..Default::default()
    });
    let other = MlpActorCritic::new(
        &env.observation_spec(),
        2,
        MlpActorCriticConfig {
            actor_hidden_dims: vec![8],
            critic_hidden_dims: vec![8],
            ..Default::default()
        },
        0,
    )
    .unwrap();
    let mut c = OnPolicyRunner::new(
        env,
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
        err.contains("model_3.safetensors") && err.contains("actor"),
        "{err}"
    );
}

#[test]
fn trains_with_the_reference_stream() {
    seed_torch(3, 1);
    let env = PointMassTracking::new(PointMassConfig {
        num_envs: 64,
        seed: 3,
        ..Default::default()
    });
    let policy = MlpActorCritic::new(
        &env.observation_spec(),
        2,
        MlpActorCriticConfig {
            use_reference: true,
            ..small_net()
        },
        3,
    )
    .unwrap();
    let cfg = RunnerConfig {
        progress: false,
        save_interval: 0,
        ..Default::default()
    };
    let mut r = OnPolicyRunner::new(env, policy, PpoConfig::default(), cfg).unwrap();
    let stats = r.learn(3).unwrap();
    let last = stats.last().unwrap();
    assert!(last.update.value_loss.is_finite() && last.extras.contains_key("reference_fraction"));
}

/// Wraps an environment so that it returns views of fixed buffers it overwrites in place every
/// step, as a large simulator would.
struct InPlace<E: VecEnv> {
    inner: E,
    buffers: Option<Vec<(String, tch::Tensor)>>,
}

impl<E: VecEnv> InPlace<E> {
    fn publish(&mut self, obs: gbc_core::vec_env::Observations) -> gbc_core::vec_env::Observations {
        let bufs = self.buffers.get_or_insert_with(|| {
            obs.groups
                .iter()
                .map(|(n, t)| (n.clone(), t.zeros_like()))
                .collect()
        });
        for ((_, dst), (_, src)) in bufs.iter_mut().zip(&obs.groups) {
            dst.copy_(src);
        }
        gbc_core::vec_env::Observations::new(
            bufs.iter()
                .map(|(n, t)| (n.clone(), t.shallow_clone()))
                .collect(),
            None,
        )
    }
}

impl<E: VecEnv> VecEnv for InPlace<E> {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn observation_spec(&self) -> gbc_core::vec_env::ObservationSpec {
        self.inner.observation_spec()
    }
    fn max_episode_length(&self) -> Option<usize> {
        self.inner.max_episode_length()
    }
    fn reset(&mut self) -> gbc_core::Result<gbc_core::vec_env::Observations> {
        let o = self.inner.reset()?;
        Ok(self.publish(o))
    }
    fn step(&mut self, actions: &tch::Tensor) -> gbc_core::Result<gbc_core::vec_env::StepResult> {
        let mut s = self.inner.step(actions)?;
        s.obs = self.publish(s.obs);
        Ok(s)
    }
}

#[test]
fn environments_that_overwrite_their_buffers_train_the_same() {
    let stats = |in_place: bool| {
        seed_torch(8, 1);
        let env = PointMass::new(PointMassConfig {
            num_envs: 32,
            seed: 8,
            ..Default::default()
        });
        let policy = MlpActorCritic::new(&env.observation_spec(), 2, small_net(), 8).unwrap();
        let cfg = RunnerConfig {
            progress: false,
            save_interval: 0,
            seed: 8,
            ..Default::default()
        };
        let out = if in_place {
            let mut r = OnPolicyRunner::new(
                InPlace {
                    inner: env,
                    buffers: None,
                },
                policy,
                PpoConfig::default(),
                cfg,
            )
            .unwrap();
            r.learn(2).unwrap()
        } else {
            let mut r = OnPolicyRunner::new(env, policy, PpoConfig::default(), cfg).unwrap();
            r.learn(2).unwrap()
        };
        out.into_iter()
            .map(|s| (s.update.value_loss, s.update.surrogate_loss))
            .collect::<Vec<_>>()
    };
    assert_eq!(stats(false), stats(true));
}
