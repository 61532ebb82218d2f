//! The MMTransformer actor-critic: masking of the reference stream, batch independence,
//! gradients, determinism, the factory and checkpoints.

use std::collections::BTreeMap;

use gbc_core::vec_env::{
    ObsGroupSpec, ObservationSpec, Observations, POLICY_GROUP, ReferenceObservation,
};
use gbc_rl::modules::transformer::{Encoder, ParamStore};
use gbc_rl::modules::{
    ActorCritic, CriticKind, MmTransformerActorCritic, MmTransformerConfig, PolicyConfig,
    TokenizerConfig, build_policy,
};
use gbc_rl::rng::TrainerRng;
use tch::{Kind, Tensor};

/// `policy` of width 4 (two terms of 2) and a reference of width 4 (two terms of 2), like the
/// point-mass tracking task.
fn spec() -> ObservationSpec {
    ObservationSpec {
        groups: vec![ObsGroupSpec {
            name: POLICY_GROUP.into(),
            dim: 4,
        }],
        reference_dim: Some(4),
    }
}

fn small() -> MmTransformerConfig {
    MmTransformerConfig {
        d_model: 16,
        num_heads: 2,
        num_layers: 2,
        observation: TokenizerConfig::per_term(vec![2, 2]),
        reference: TokenizerConfig::per_term(vec![2, 2]),
        critic_hidden_dims: vec![16],
        ..Default::default()
    }
}

fn obs(x: &Tensor, r: Option<(&Tensor, &[bool])>) -> Observations {
    Observations::new(
        vec![(POLICY_GROUP.into(), x.shallow_clone())],
        r.map(|(r, m)| ReferenceObservation {
            obs: r.shallow_clone(),
            mask: Tensor::from_slice(m),
        }),
    )
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

fn rows(t: &Tensor, idx: &[i64]) -> Tensor {
    t.index_select(0, &Tensor::from_slice(idx))
}

#[test]
fn masked_reference_rows_equal_the_observation_only_sequence() {
    let mut rng = TrainerRng::seed_from_u64(1);
    let x = rng.normal_tensor(&[6, 4]) * 2.0;
    let r = rng.normal_tensor(&[6, 4]) * 2.0;
    let mask = [true, false, true, false, false, true];
    for fused in [true, false] {
        let net = MmTransformerActorCritic::new(
            &spec(),
            3,
            MmTransformerConfig {
                fused_attention: fused,
                critic: CriticKind::Transformer,
                ..small()
            },
            7,
        )
        .unwrap();
        let with = net.distribution(&obs(&x, Some((&r, &mask)))).unwrap().mean;
        let without = net.distribution(&obs(&x, None)).unwrap().mean;
        let v_with = net.value(&obs(&x, Some((&r, &mask)))).unwrap();
        let v_without = net.value(&obs(&x, None)).unwrap();
        let off = [1, 3, 4];
        let on = [0, 2, 5];
        // Rows without a reference attend to [cls] E_obs only: the same numbers as a sequence
        // that never had [sep] E_ref (up to the rounding of a longer softmax sum).
        let d = max_abs_diff(&rows(&with, &off), &rows(&without, &off));
        assert!(d < 1e-5, "fused={fused}: masked rows differ by {d}");
        let d = max_abs_diff(&rows(&v_with, &off), &rows(&v_without, &off));
        assert!(d < 1e-5, "fused={fused}: masked critic rows differ by {d}");
        // Rows with a reference do read it.
        let d = max_abs_diff(&rows(&with, &on), &rows(&without, &on));
        assert!(
            d > 1e-3,
            "fused={fused}: the reference changed nothing ({d})"
        );

        // Whatever sits in the masked rows (large values, NaN) changes no output at all.
        let junk = Tensor::from_slice(&[0.0f32, 1e6, 0.0, 1e6, f32::NAN, 0.0]).view([6, 1]);
        let r2 = &r + junk.expand([6, 4], false);
        let with2 = net.distribution(&obs(&x, Some((&r2, &mask)))).unwrap().mean;
        assert!(with2.isfinite().all().int64_value(&[]) == 1);
        assert!(
            with2.equal(&with),
            "fused={fused}: masked reference values leaked"
        );
        // ...while changing a present reference changes that row only.
        let bump = Tensor::from_slice(&[0.0f32, 0.0, 0.5, 0.0, 0.0, 0.0]).view([6, 1]);
        let r3 = &r + bump.expand([6, 4], false);
        let with3 = net.distribution(&obs(&x, Some((&r3, &mask)))).unwrap().mean;
        assert!(max_abs_diff(&rows(&with3, &[2]), &rows(&with, &[2])) > 1e-4);
        let others = [0, 1, 3, 4, 5];
        let d = max_abs_diff(&rows(&with3, &others), &rows(&with, &others));
        assert!(
            d < 1e-6,
            "fused={fused}: row 2's reference moved other rows by {d}"
        );
    }
}

#[test]
fn rows_are_independent_of_the_rest_of_the_batch() {
    let mut rng = TrainerRng::seed_from_u64(2);
    let x = rng.normal_tensor(&[5, 4]);
    let r = rng.normal_tensor(&[5, 4]);
    let mask = [true, false, true, true, false];
    let net = MmTransformerActorCritic::new(&spec(), 2, small(), 3).unwrap();
    let full = net.distribution(&obs(&x, Some((&r, &mask)))).unwrap().mean;
    let values = net.value(&obs(&x, Some((&r, &mask)))).unwrap();
    for i in 0..5i64 {
        let xi = rows(&x, &[i]);
        let ri = rows(&r, &[i]);
        let one = net
            .distribution(&obs(&xi, Some((&ri, &mask[i as usize..=i as usize]))))
            .unwrap()
            .mean;
        let d = max_abs_diff(&one, &rows(&full, &[i]));
        assert!(d < 1e-5, "row {i} alone differs by {d}");
        let v = net
            .value(&obs(&xi, Some((&ri, &mask[i as usize..=i as usize]))))
            .unwrap();
        assert!(max_abs_diff(&v, &rows(&values, &[i])) < 1e-5);
    }
    // Replacing every other row leaves row 0 as it was.
    let x2 = Tensor::cat(&[rows(&x, &[0]), rng.normal_tensor(&[4, 4])], 0);
    let r2 = Tensor::cat(&[rows(&r, &[0]), rng.normal_tensor(&[4, 4])], 0);
    let other = net
        .distribution(&obs(&x2, Some((&r2, &mask))))
        .unwrap()
        .mean;
    assert!(max_abs_diff(&rows(&other, &[0]), &rows(&full, &[0])) < 1e-6);
}

#[test]
fn fused_and_explicit_attention_agree_and_cls_readout_equals_the_full_encoder() {
    let mut rng = TrainerRng::seed_from_u64(4);
    let x = rng.normal_tensor(&[8, 4]);
    let r = rng.normal_tensor(&[8, 4]);
    let mask = [true, false, true, true, false, false, true, false];
    let a = MmTransformerActorCritic::new(&spec(), 2, small(), 5).unwrap();
    let b = MmTransformerActorCritic::new(
        &spec(),
        2,
        MmTransformerConfig {
            fused_attention: false,
            ..small()
        },
        5,
    )
    .unwrap();
    let o = obs(&x, Some((&r, &mask)));
    let d = max_abs_diff(
        &a.distribution(&o).unwrap().mean,
        &b.distribution(&o).unwrap().mean,
    );
    assert!(d < 1e-5, "fused vs explicit: {d}");

    // The last layer's [cls]-only shortcut computes exactly the first row of the full pass.
    for fused in [true, false] {
        let mut ps = ParamStore::new(9);
        let enc = Encoder::new(&mut ps, "enc", 16, 4, 3, 32, fused);
        let tokens = rng.normal_tensor(&[3, 7, 16]);
        let keep = Tensor::from_slice(&[
            true, true, true, true, true, true, true, //
            true, true, true, false, false, false, false, //
            true, true, true, true, true, false, true,
        ])
        .view([3, 7]);
        for m in [None, Some(&keep)] {
            let full = enc.forward(&tokens, m).select(1, 0);
            let first = enc.forward_first(&tokens, m);
            let d = max_abs_diff(&full, &first);
            assert!(d < 1e-5, "fused={fused}, mask={}: {d}", m.is_some());
        }
    }
}

/// Every trainable tensor is reached by the gradient of the actor's and the critic's outputs,
/// and the trainable lists cover every tensor of the network.
fn assert_gradients_reach_everything(net: &MmTransformerActorCritic, o: &Observations) {
    let dist = net.distribution(o).unwrap();
    let value = net.value(o).unwrap();
    let loss = dist.mean.square().sum(Kind::Float)
        + dist.std.log().sum(Kind::Float)
        + value.square().sum(Kind::Float);
    loss.backward();
    let mut listed: Vec<String> = Vec::new();
    for (name, p) in net
        .actor_parameters()
        .into_iter()
        .chain(net.critic_parameters())
    {
        let g = p.grad();
        assert!(g.defined(), "{name}: no gradient");
        let norm = g.norm().double_value(&[]);
        assert!(
            norm > 0.0 && norm.is_finite(),
            "{name}: gradient norm {norm}"
        );
        listed.push(name);
    }
    let all: Vec<String> = net.parameters().iter().map(|(n, _)| n.clone()).collect();
    listed.sort();
    let mut sorted = all.clone();
    sorted.sort();
    assert_eq!(
        listed, sorted,
        "actor + critic parameters != all parameters"
    );
}

#[test]
fn gradients_reach_all_parameters() {
    let mut rng = TrainerRng::seed_from_u64(6);
    let x = rng.normal_tensor(&[6, 4]);
    let r = rng.normal_tensor(&[6, 4]);
    let mask = [true, false, true, false, true, true];
    let o = obs(&x, Some((&r, &mask)));
    // V1, MLP critic with the reference.
    let net = MmTransformerActorCritic::new(&spec(), 2, small(), 1).unwrap();
    assert_gradients_reach_everything(&net, &o);
    // V1 reshaped projection, transformer critic, hybrid MLP branch.
    let net = MmTransformerActorCritic::new(
        &spec(),
        2,
        MmTransformerConfig {
            observation: TokenizerConfig {
                tokens_per_term: 3,
                ..Default::default()
            },
            critic: CriticKind::Transformer,
            hybrid_mlp_dims: vec![8],
            ..small()
        },
        1,
    )
    .unwrap();
    assert_eq!(net.sequence_length(), 1 + 3 + 1 + 2);
    assert_eq!(net.hybrid_weight(), Some(0.5));
    assert_gradients_reach_everything(&net, &o);
    // V2: a history term through the temporal convolution, a term shared by two groups, and
    // the shared-encoder critic.
    let spec10 = ObservationSpec {
        groups: vec![ObsGroupSpec {
            name: POLICY_GROUP.into(),
            dim: 10,
        }],
        reference_dim: Some(4),
    };
    let net = MmTransformerActorCritic::new(
        &spec10,
        2,
        MmTransformerConfig {
            observation: TokenizerConfig {
                term_history: vec![3, 1],
                ..TokenizerConfig::grouped(vec![6, 4], vec![vec![0], vec![0, 1], vec![1]])
            },
            reference: TokenizerConfig::grouped(vec![2, 2], vec![vec![0, 1]]),
            critic: CriticKind::Shared,
            ..small()
        },
        1,
    )
    .unwrap();
    assert_eq!(net.sequence_length(), 1 + 3 + 1 + 1);
    let x10 = rng.normal_tensor(&[6, 10]);
    assert_gradients_reach_everything(&net, &obs(&x10, Some((&r, &mask))));
}

#[test]
fn bf16_matmuls_stay_close_to_f32_and_train_the_f32_weights() {
    let mut rng = TrainerRng::seed_from_u64(8);
    let x = rng.normal_tensor(&[16, 4]);
    let r = rng.normal_tensor(&[16, 4]);
    let mask: Vec<bool> = (0..16).map(|i| i % 2 == 0).collect();
    let o = obs(&x, Some((&r, &mask)));
    let f32_net = MmTransformerActorCritic::new(&spec(), 2, small(), 4).unwrap();
    let bf16_net = MmTransformerActorCritic::new(
        &spec(),
        2,
        MmTransformerConfig {
            bf16: true,
            ..small()
        },
        4,
    )
    .unwrap();
    let a = f32_net.distribution(&o).unwrap().mean;
    let b = bf16_net.distribution(&o).unwrap().mean;
    assert_eq!(b.kind(), Kind::Float);
    let scale = a.abs().max().double_value(&[]);
    let d = max_abs_diff(&a, &b);
    // bf16 keeps 8 mantissa bits: relative rounding ~4e-3 per product.
    assert!(
        d > 0.0 && d < 0.05 * scale,
        "bf16 vs f32: {d} (scale {scale})"
    );
    assert_gradients_reach_everything(&bf16_net, &o);
    for (n, p) in bf16_net.parameters() {
        assert_eq!(p.kind(), Kind::Float, "{n}");
    }
}

#[test]
fn same_seed_same_network_other_seed_other_network() {
    let a = MmTransformerActorCritic::new(&spec(), 2, small(), 11).unwrap();
    let b = MmTransformerActorCritic::new(&spec(), 2, small(), 11).unwrap();
    let c = MmTransformerActorCritic::new(&spec(), 2, small(), 12).unwrap();
    let sb: BTreeMap<_, _> = b.state_dict().into_iter().collect();
    let sc: BTreeMap<_, _> = c.state_dict().into_iter().collect();
    let mut differs = 0;
    for (k, t) in a.state_dict() {
        assert!(t.equal(&sb[&k]), "{k} differs for the same seed");
        if !t.equal(&sc[&k]) {
            differs += 1;
        }
    }
    assert!(
        differs > 10,
        "only {differs} tensors differ for another seed"
    );
    let mut rng = TrainerRng::seed_from_u64(0);
    let x = rng.normal_tensor(&[4, 4]);
    let r = rng.normal_tensor(&[4, 4]);
    let o = obs(&x, Some((&r, &[true, false, true, false])));
    let (mut r1, mut r2) = (TrainerRng::seed_from_u64(5), TrainerRng::seed_from_u64(5));
    let (o1, o2) = (a.act(&o, &mut r1).unwrap(), b.act(&o, &mut r2).unwrap());
    assert!(o1.actions.equal(&o2.actions) && o1.value.equal(&o2.value));
}

#[test]
fn normalization_uses_only_rows_with_a_reference() {
    let mut net = MmTransformerActorCritic::new(&spec(), 2, small(), 1).unwrap();
    let x = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0, 3.0, 4.0, 5.0, 6.0]).view([2, 4]);
    let r = Tensor::from_slice(&[1.0f32, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]).view([2, 4]);
    let r2 = Tensor::from_slice(&[3.0f32, 3.0, 3.0, 3.0, 0.0, 0.0, 0.0, 0.0]).view([2, 4]);
    net.update_normalization(&obs(&x, Some((&r, &[true, false]))));
    net.update_normalization(&obs(&x, Some((&r2, &[true, false]))));
    let n = net.normalizer(POLICY_GROUP).unwrap();
    assert_eq!(n.count, 4);
    let mean: Vec<f32> = Vec::try_from(&n.mean).unwrap();
    assert_eq!(mean, vec![2.0, 3.0, 4.0, 5.0]);
    let rn = net.reference_normalizer().unwrap();
    assert_eq!(rn.count, 2);
    let mean: Vec<f32> = Vec::try_from(&rn.mean).unwrap();
    let var: Vec<f32> = Vec::try_from(&rn.var).unwrap();
    assert_eq!((mean[0], var[0]), (2.0, 1.0));
    // Frozen in evaluation mode.
    net.set_training(false);
    net.update_normalization(&obs(&x, Some((&r, &[true, true]))));
    assert_eq!(net.reference_normalizer().unwrap().count, 2);
}

#[test]
fn factory_selects_by_class_and_rejects_unknown_fields() {
    let c: PolicyConfig = serde_json::from_str(
        r#"{"class": "mm_transformer", "d_model": 16, "num_heads": 2, "num_layers": 1,
            "observation": {"term_dims": [2, 2]}, "critic": "transformer"}"#,
    )
    .unwrap();
    assert_eq!(c.class_name(), "mm_transformer");
    let net = build_policy(&c, &spec(), 2, 0).unwrap();
    assert!(net.state_dict().iter().any(|(n, _)| n == "actor.cls"));
    assert!(
        net.critic_parameters()
            .iter()
            .any(|(n, _)| n.starts_with("critic.encoder.layers.0.attn"))
    );
    let m: PolicyConfig =
        serde_json::from_str(r#"{"class": "mlp", "actor_hidden_dims": [8]}"#).unwrap();
    assert_eq!(m.class_name(), "mlp");
    assert!(build_policy(&m, &spec(), 2, 0).is_ok());
    let bad = serde_json::from_str::<PolicyConfig>(r#"{"class": "mm_transformer", "dmodel": 8}"#);
    assert!(bad.unwrap_err().to_string().contains("dmodel"));
    let bad = serde_json::from_str::<PolicyConfig>(r#"{"class": "rnn"}"#);
    assert!(bad.is_err());
    // Config errors name the field.
    let err = MmTransformerActorCritic::new(
        &spec(),
        2,
        MmTransformerConfig {
            observation: TokenizerConfig::per_term(vec![2, 3]),
            ..small()
        },
        0,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("observation.term_dims"), "{err}");
    let err = MmTransformerActorCritic::new(
        &spec(),
        2,
        MmTransformerConfig {
            num_heads: 3,
            ..small()
        },
        0,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("num_heads"), "{err}");
}

/// A stage's `noise_std`: every action dimension gets the new std, the mean stays, for both
/// backbones and both std parameterizations; a non-positive std is refused by name.
#[test]
fn set_action_std_keeps_the_mean() {
    use gbc_rl::modules::{MlpActorCritic, MlpActorCriticConfig, NoiseStdType};
    let x = Tensor::randn([3, 4], (Kind::Float, tch::Device::Cpu));
    let r = Tensor::randn([3, 4], (Kind::Float, tch::Device::Cpu));
    let o = obs(&x, Some((&r, &[true, false, true])));
    for kind in [NoiseStdType::Scalar, NoiseStdType::Log] {
        let mmt = MmTransformerActorCritic::new(
            &spec(),
            2,
            MmTransformerConfig {
                init_noise_std: 0.6,
                noise_std_type: kind,
                ..small()
            },
            2,
        )
        .unwrap();
        let mlp = MlpActorCritic::new(
            &spec(),
            2,
            MlpActorCriticConfig {
                actor_hidden_dims: vec![8],
                critic_hidden_dims: vec![8],
                use_reference: true,
                init_noise_std: 0.6,
                noise_std_type: kind,
                ..Default::default()
            },
            2,
        )
        .unwrap();
        let nets: Vec<Box<dyn ActorCritic>> = vec![Box::new(mmt), Box::new(mlp)];
        for mut net in nets {
            let before = net.distribution(&o).unwrap();
            assert!(max_abs_diff(&before.std, &before.std.full_like(0.6)) < 1e-6);
            net.set_action_std(0.2).unwrap();
            let after = net.distribution(&o).unwrap();
            assert!(
                max_abs_diff(&after.std, &after.std.full_like(0.2)) < 1e-6,
                "{kind:?}"
            );
            assert_eq!(max_abs_diff(&after.mean, &before.mean), 0.0, "{kind:?}");
            let err = net.set_action_std(0.0).unwrap_err().to_string();
            assert!(err.contains("noise_std"), "{err}");
        }
    }
}
