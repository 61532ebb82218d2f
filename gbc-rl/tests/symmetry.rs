//! The symmetry (mirror) loss: gradient steps on it alone make a policy act mirrored on
//! mirrored observations. Symmetric data augmentation: the update trains on the mirrored
//! mini-batch as well, the policy comes out more symmetric, and PPO still learns. A runner
//! asked for either on an env without a mirror explains why not.

mod common;

use std::sync::{Arc, Mutex};

use gbc_core::vec_env::{
    MirrorMap, ObsGroupSpec, ObservationSpec, Observations, POLICY_GROUP, SymmetrySpec, VecEnv,
};
use gbc_rl::algorithms::{AuxiliaryLoss, PpoConfig, SymmetryLoss};
use gbc_rl::envs::toy::{PointMass, PointMassConfig, PointMassTracking};
use gbc_rl::modules::distribution::Gaussian;
use gbc_rl::modules::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
use gbc_rl::optim::{Adam, OptimizerKind};
use gbc_rl::rng::TrainerRng;
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig, seed_torch};
use tch::Tensor;

/// 4 observations `[v_x, v_y, q_left, q_right]` and 2 actions `[a_left, a_right]`: mirroring
/// flips `v_y` and swaps left and right.
fn spec() -> (ObservationSpec, SymmetrySpec) {
    let obs = ObservationSpec {
        groups: vec![ObsGroupSpec {
            name: POLICY_GROUP.into(),
            dim: 4,
        }],
        reference_dim: None,
    };
    let sym = SymmetrySpec {
        groups: vec![(
            POLICY_GROUP.into(),
            MirrorMap {
                src: vec![0, 1, 3, 2],
                sign: vec![1.0, -1.0, 1.0, 1.0],
            },
        )],
        reference: None,
        actions: MirrorMap {
            src: vec![1, 0],
            sign: vec![1.0, 1.0],
        },
    };
    (obs, sym)
}

#[test]
fn the_mirror_loss_makes_the_policy_symmetric() {
    let (obs_spec, sym) = spec();
    let policy = MlpActorCritic::new(
        &obs_spec,
        2,
        MlpActorCriticConfig {
            actor_hidden_dims: vec![32, 32],
            critic_hidden_dims: vec![8],
            obs_normalization: false,
            ..Default::default()
        },
        1,
    )
    .unwrap();
    let loss = SymmetryLoss::new(sym, 1.0);
    let mut rng = TrainerRng::seed_from_u64(2);
    let batch = Observations::new(
        vec![(POLICY_GROUP.into(), rng.normal_tensor(&[256, 4]))],
        None,
    );
    let measure = || {
        tch::no_grad(|| {
            let mean = policy.distribution(&batch).unwrap().mean;
            loss.asymmetry(&policy, &batch, &mean)
                .unwrap()
                .double_value(&[])
        })
    };
    let before = measure();
    let mut opt = Adam::new(policy.actor_parameters(), OptimizerKind::Adam);
    for _ in 0..200 {
        let mean = policy.distribution(&batch).unwrap().mean;
        let l = loss.asymmetry(&policy, &batch, &mean).unwrap();
        opt.zero_grad();
        l.backward();
        opt.step(3e-3);
    }
    let after = measure();
    assert!(before > 1e-3, "{before}");
    assert!(after < 0.05 * before, "asymmetry {before} -> {after}");
}

#[test]
fn a_runner_without_a_mirror_explains() {
    for (field, cfg) in [
        (
            "symmetry_loss_coef",
            PpoConfig {
                symmetry_loss_coef: 0.5,
                ..Default::default()
            },
        ),
        (
            "symmetry_data_augmentation",
            PpoConfig {
                symmetry_data_augmentation: true,
                ..Default::default()
            },
        ),
    ] {
        // The tracking task has no mirror (its reference stream has no map).
        let env = PointMassTracking::new(PointMassConfig {
            num_envs: 8,
            ..Default::default()
        });
        let spec = env.observation_spec();
        let policy = MlpActorCritic::new(&spec, 2, MlpActorCriticConfig::default(), 0).unwrap();
        let err = OnPolicyRunner::new(
            env,
            policy,
            cfg,
            RunnerConfig {
                progress: false,
                ..Default::default()
            },
        )
        .err()
        .expect("no mirror")
        .to_string();
        assert!(err.contains(field), "{err}");
    }
}

/// Counts the rows of every mini-batch shard the update shows an auxiliary loss.
struct Rows(Arc<Mutex<Vec<i64>>>);

impl AuxiliaryLoss for Rows {
    fn name(&self) -> &str {
        "rows"
    }
    fn loss(
        &mut self,
        _policy: &dyn ActorCritic,
        obs: &Observations,
        _actor: &Gaussian,
    ) -> gbc_rl::Result<Option<Tensor>> {
        self.0.lock().unwrap().push(obs.batch_size());
        Ok(None)
    }
}

fn point_mass_runner(
    augmentation: bool,
    num_envs: usize,
    update_shards: usize,
) -> OnPolicyRunner<PointMass, MlpActorCritic> {
    seed_torch(3, 1);
    let env = PointMass::new(PointMassConfig {
        num_envs,
        seed: 3,
        ..Default::default()
    });
    let net = MlpActorCriticConfig {
        actor_hidden_dims: vec![64, 64],
        critic_hidden_dims: vec![64, 64],
        ..Default::default()
    };
    let policy = MlpActorCritic::new(&env.observation_spec(), 2, net, 3).unwrap();
    let cfg = PpoConfig {
        symmetry_data_augmentation: augmentation,
        update_shards,
        ..Default::default()
    };
    let runner = RunnerConfig {
        progress: false,
        save_interval: 0,
        seed: 3,
        ..Default::default()
    };
    OnPolicyRunner::new(env, policy, cfg, runner).unwrap()
}

/// `mean_{b,i} (mu(M_o o_b) - M_a mu(o_b))_i^2` on fresh point-mass observations.
fn asymmetry(r: &OnPolicyRunner<PointMass, MlpActorCritic>) -> f64 {
    let sym = r.env.symmetry().unwrap();
    let mut probe = PointMass::new(PointMassConfig {
        num_envs: 2048,
        seed: 99,
        ..Default::default()
    });
    let obs = probe.reset().unwrap();
    let loss = SymmetryLoss::new(sym, 1.0);
    tch::no_grad(|| {
        let mean = r.policy.distribution(&obs).unwrap().mean;
        loss.asymmetry(&r.policy, &obs, &mean)
            .unwrap()
            .double_value(&[])
    })
}

#[test]
fn data_augmentation_trains_on_the_mirrored_batch() {
    // 50 envs x 24 steps / 4 mini-batches = 300 rows, 600 with the mirror.
    // In two shards the second holds only mirrored rows (no entropy or KL of its own): the
    // figures are the same up to rounding.
    let mut figures = Vec::new();
    for (shards, want) in [(1, vec![600; 20]), (2, vec![300; 40])] {
        let mut r = point_mass_runner(true, 50, shards);
        let rows = Arc::new(Mutex::new(Vec::new()));
        r.add_auxiliary_loss(Box::new(Rows(rows.clone())));
        let stats = r.learn(1).unwrap();
        assert_eq!(*rows.lock().unwrap(), want);
        let u = &stats[0].update;
        assert!(u.entropy.is_finite() && u.kl.is_finite(), "{u:?}");
        figures.push((u.entropy, u.kl, u.value_loss));
    }
    let (a, b) = (figures[0], figures[1]);
    assert!(
        (a.0 - b.0).abs() < 1e-4 * a.0.abs().max(1.0),
        "{a:?} vs {b:?}"
    );
    assert!(
        (a.2 - b.2).abs() < 1e-3 * a.2.abs().max(1.0),
        "{a:?} vs {b:?}"
    );

    // The same budget with and without: the augmented policy acts more symmetrically.
    let mut plain = point_mass_runner(false, 128, 0);
    let mut mirrored = point_mass_runner(true, 128, 0);
    plain.learn(15).unwrap();
    mirrored.learn(15).unwrap();
    let (a, b) = (asymmetry(&plain), asymmetry(&mirrored));
    eprintln!("asymmetry after 15 iterations: plain {a:.5}, augmented {b:.5}");
    assert!(b < 0.5 * a, "augmented {b} vs plain {a}");
}

#[test]
fn ppo_with_data_augmentation_learns_the_point_mass() {
    let mut r = point_mass_runner(true, 256, 0);
    let l = common::learn_point_mass(&mut r, 150);
    eprintln!(
        "augmented PPO: {:.3} (optimum {:.3}, random {:.3}) at {:?}",
        l.last, l.optimum, l.random, l.reached
    );
    assert!(
        l.reached.is_some(),
        "reached {:.3}, target {:.3}",
        l.last,
        l.target
    );
}
