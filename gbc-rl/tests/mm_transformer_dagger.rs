//! DAgger-MMPPO stage 2: the imitation term pulls the actor to the teacher; the LoRA teacher
//! follows the actor through its adapters only, less as `rho` anneals.

use std::collections::BTreeMap;

use gbc_core::vec_env::{
    ObsGroupSpec, ObservationSpec, Observations, POLICY_GROUP, ReferenceObservation,
};
use gbc_rl::modules::dagger::{DaggerConfig, LoraTeacher, imitation_loss, teacher_alignment_loss};
use gbc_rl::modules::{
    ActorCritic, Gaussian, LoraTarget, MmTransformerActorCritic, MmTransformerConfig,
    TokenizerConfig,
};
use gbc_rl::optim::{Adam, OptimizerKind};
use gbc_rl::rng::TrainerRng;
use tch::{Kind, Tensor};

fn net(seed: u64) -> MmTransformerActorCritic {
    let spec = ObservationSpec {
        groups: vec![ObsGroupSpec {
            name: POLICY_GROUP.into(),
            dim: 4,
        }],
        reference_dim: Some(4),
    };
    let c = MmTransformerConfig {
        d_model: 16,
        num_heads: 2,
        num_layers: 2,
        observation: TokenizerConfig::per_term(vec![2, 2]),
        reference: TokenizerConfig::per_term(vec![2, 2]),
        critic_hidden_dims: vec![16],
        ..Default::default()
    };
    MmTransformerActorCritic::new(&spec, 2, c, seed).unwrap()
}

fn batch() -> Observations {
    let mut rng = TrainerRng::seed_from_u64(3);
    let mask: Vec<bool> = (0..32).map(|i| i % 3 != 0).collect();
    Observations::new(
        vec![(POLICY_GROUP.into(), rng.normal_tensor(&[32, 4]))],
        Some(ReferenceObservation {
            obs: rng.normal_tensor(&[32, 4]),
            mask: Tensor::from_slice(&mask),
        }),
    )
}

fn sq_dist(a: &Tensor, b: &Tensor) -> f64 {
    (a - b)
        .square()
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float)
        .double_value(&[])
}

#[test]
fn loss_terms_match_hand_computed_values() {
    // N(0, 1) at a = 1 and N(1, 2) at a = 1: NLL 1/2 + ln(2 pi)/2 and ln 2 + ln(2 pi)/2.
    let g = Gaussian {
        mean: Tensor::from_slice(&[0.0f32, 1.0]).view([1, 2]),
        std: Tensor::from_slice(&[1.0f32, 2.0]).view([1, 2]),
    };
    let a = Tensor::from_slice(&[1.0f32, 1.0]).view([1, 2]);
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let expected = 0.5 + half_log_2pi + 2f64.ln() + half_log_2pi;
    let got = imitation_loss(&g, &a).double_value(&[]);
    assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    // (1 - 0.25) * mean(|(1,2)-(0,0)|^2, |(0,0)-(0,0)|^2) = 0.75 * 2.5
    let t = Tensor::from_slice(&[1.0f32, 2.0, 0.0, 0.0]).view([2, 2]);
    let l = teacher_alignment_loss(&t, &t.zeros_like(), 0.25).double_value(&[]);
    assert!((l - 0.75 * 2.5).abs() < 1e-6, "{l}");
    let c = DaggerConfig {
        rho_anneal_iterations: 100,
        ..Default::default()
    };
    assert_eq!(
        (c.rho(0), c.rho(50), c.rho(100), c.rho(500)),
        (0.0, 0.5, 1.0, 1.0)
    );
}

#[test]
fn the_imitation_term_pulls_the_actor_to_the_teacher() {
    let o = batch();
    let teacher = LoraTeacher::new(Box::new(net(2)), DaggerConfig::default(), 0).unwrap();
    let target = teacher.actions(&o).unwrap();
    let actor = net(1);
    let mut opt = Adam::new(actor.actor_parameters(), OptimizerKind::Adam);
    let d0 = tch::no_grad(|| sq_dist(&actor.act_inference(&o).unwrap(), &target));
    for _ in 0..60 {
        let dist = actor.distribution(&o).unwrap();
        opt.zero_grad();
        imitation_loss(&dist, &target).backward();
        opt.step(3e-3);
    }
    let d1 = tch::no_grad(|| sq_dist(&actor.act_inference(&o).unwrap(), &target));
    assert!(d1 < 0.2 * d0, "actor-teacher distance {d0} -> {d1}");
}

#[test]
fn the_lora_teacher_follows_the_actor_through_its_adapters_only() {
    let o = batch();
    let config = DaggerConfig {
        lora_targets: vec![LoraTarget::AttnOut, LoraTarget::Qkv],
        teacher_learning_rate: 3e-3,
        ..Default::default()
    };
    let mut teacher = LoraTeacher::new(Box::new(net(2)), config, 0).unwrap();
    let before: BTreeMap<String, Tensor> = teacher
        .net
        .state_dict()
        .into_iter()
        .map(|(n, t)| (n, t.copy()))
        .collect();
    let actor_actions = tch::no_grad(|| net(1).act_inference(&o).unwrap());

    // rho = 1: the teacher is frozen, nothing moves.
    let l = teacher.update(&o, &actor_actions, 1.0).unwrap();
    assert!(l == 0.0, "{l}");
    for (n, t) in teacher.net.state_dict() {
        if let Some(b) = before.get(&n) {
            assert!(t.equal(b), "{n} moved at rho = 1");
        }
    }
    let d0 = sq_dist(&teacher.actions(&o).unwrap(), &actor_actions);
    for _ in 0..40 {
        teacher.update(&o, &actor_actions, 0.0).unwrap();
    }
    let d1 = sq_dist(&teacher.actions(&o).unwrap(), &actor_actions);
    assert!(d1 < 0.5 * d0, "teacher-actor distance {d0} -> {d1}");
    let mut adapters_moved = 0;
    for (n, t) in teacher.net.state_dict() {
        match before.get(&n) {
            Some(b) if n.contains(".lora_") => adapters_moved += usize::from(!t.equal(b)),
            Some(b) => assert!(t.equal(b), "frozen {n} changed"),
            None => panic!("new tensor {n}"),
        }
    }
    assert!(
        adapters_moved >= 4,
        "{adapters_moved} adapter tensors moved"
    );
}
