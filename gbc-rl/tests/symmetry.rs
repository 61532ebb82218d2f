//! The symmetry (mirror) loss: gradient steps on it alone make a policy act mirrored on
//! mirrored observations; a runner asked for it on an env without a mirror explains why not.

use gbc_core::vec_env::{
    MirrorMap, ObsGroupSpec, ObservationSpec, Observations, POLICY_GROUP, SymmetrySpec,
};
use gbc_rl::algorithms::{PpoConfig, SymmetryLoss};
use gbc_rl::envs::toy::{PointMass, PointMassConfig};
use gbc_rl::modules::{ActorCritic, MlpActorCritic, MlpActorCriticConfig};
use gbc_rl::optim::{Adam, OptimizerKind};
use gbc_rl::rng::TrainerRng;
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig};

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
    let env = PointMass::new(PointMassConfig {
        num_envs: 8,
        ..Default::default()
    });
    let spec = gbc_core::vec_env::VecEnv::observation_spec(&env);
    let policy = MlpActorCritic::new(&spec, 2, MlpActorCriticConfig::default(), 0).unwrap();
    let cfg = PpoConfig {
        symmetry_loss_coef: 0.5,
        ..Default::default()
    };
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
    assert!(err.contains("symmetry_loss_coef"), "{err}");
}
