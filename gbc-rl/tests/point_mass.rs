//! The toy environments: dynamics, time-outs, the analytic optimum, the reference stream.

use gbc_core::vec_env::{POLICY_GROUP, VecEnv};
use gbc_rl::envs::toy::{
    PointMass, PointMassConfig, PointMassTracking, evaluate_episode, optimal_return,
};
use gbc_rl::rng::TrainerRng;
use tch::{Kind, Tensor};

fn cfg(n: usize, seed: u64) -> PointMassConfig {
    PointMassConfig {
        num_envs: n,
        seed,
        ..Default::default()
    }
}

#[test]
fn greedy_policy_reaches_the_analytic_optimum() {
    let mut env = PointMass::new(cfg(64, 5));
    let c = env.config.clone();
    let obs = env.reset().unwrap();
    let d0: Vec<f32> = Vec::try_from(env.start_distance()).unwrap();
    let want = d0
        .iter()
        .map(|&d| optimal_return(d as f64, c.step_size, c.episode_length))
        .sum::<f64>()
        / d0.len() as f64;
    let mut total = Tensor::zeros([64], (Kind::Float, tch::Device::Cpu));
    let mut obs = obs;
    for step in 0..c.episode_length {
        let a = PointMass::greedy_action(&obs, c.step_size).unwrap();
        let s = env.step(&a).unwrap();
        total += &s.rewards;
        let timed_out = s.truncated.sum(Kind::Int64).int64_value(&[]);
        // Every episode times out together at the last step, never before; no terminations.
        assert_eq!(timed_out, if step + 1 == c.episode_length { 64 } else { 0 });
        assert_eq!(s.terminated.sum(Kind::Int64).int64_value(&[]), 0);
        obs = s.obs;
    }
    let got = total.mean(Kind::Float).double_value(&[]);
    assert!((got - want).abs() < 1e-4, "greedy {got}, analytic {want}");
    // After the time-out the environments were redrawn: new start distances.
    let d1: Vec<f32> = Vec::try_from(env.start_distance()).unwrap();
    assert_ne!(d0, d1);
}

#[test]
fn optimal_return_formula() {
    // d0 = 0.25, step 0.1: distances after each step .15, .05, 0, ... -> -0.2.
    assert!((optimal_return(0.25, 0.1, 32) + 0.2).abs() < 1e-12);
    assert_eq!(optimal_return(0.0, 0.1, 10), 0.0);
}

#[test]
fn actions_are_capped_to_unit_speed() {
    let mut env = PointMass::new(cfg(1, 0));
    let obs = env.reset().unwrap();
    let p0 = obs.require(POLICY_GROUP).unwrap().narrow(1, 0, 2);
    let s = env
        .step(&Tensor::from_slice(&[30.0f32, 40.0]).unsqueeze(0))
        .unwrap();
    let p1 = s.obs.require(POLICY_GROUP).unwrap().narrow(1, 0, 2);
    let moved = (&p1 - &p0).norm().double_value(&[]);
    assert!((moved - 0.1).abs() < 1e-6, "moved {moved}");
    assert!(
        env.step(&Tensor::zeros([1, 3], (Kind::Float, tch::Device::Cpu)))
            .is_err()
    );
    assert!(
        env.step(&Tensor::from_slice(&[f32::NAN, 0.0]).unsqueeze(0))
            .is_err()
    );
}

#[test]
fn reference_stream_is_masked_and_useful() {
    let mut env = PointMassTracking::new(PointMassConfig {
        num_envs: 512,
        reference_fraction: 0.5,
        seed: 9,
        ..Default::default()
    });
    assert_eq!(env.observation_spec().reference_dim, Some(4));
    let obs = env.reset().unwrap();
    let r = obs.reference.as_ref().unwrap();
    let mask = r.mask.to_kind(Kind::Float);
    let frac = mask.mean(Kind::Float).double_value(&[]);
    assert!((frac - 0.5).abs() < 0.1, "reference fraction {frac}");
    // Rows without a reference are zero.
    let off =
        (r.obs.abs().sum_dim_intlist(1, false, Kind::Float) * (mask.neg() + 1.0)).sum(Kind::Float);
    assert_eq!(off.double_value(&[]), 0.0);

    let step = env.config.step_size;
    // Greedy with the reference (where present) beats greedy on g_t alone.
    let with = evaluate_episode(&mut env, |o| PointMassTracking::greedy_action(o, step)).unwrap();
    let without = evaluate_episode(&mut env, |o| {
        let x = o.require(POLICY_GROUP)?;
        Ok((x.narrow(1, 2, 2) - x.narrow(1, 0, 2)) / step)
    })
    .unwrap();
    assert!(
        with > without + 0.5,
        "with reference {with}, without {without}"
    );
}

#[test]
fn same_seed_same_episodes() {
    let run = |seed| {
        let mut env = PointMass::new(cfg(16, seed));
        let mut rng = TrainerRng::seed_from_u64(0);
        evaluate_episode(&mut env, |_| Ok(rng.normal_tensor(&[16, 2]))).unwrap()
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}
