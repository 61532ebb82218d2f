//! The AMP discriminator: trained on two separable transition distributions it scores the
//! reference ones as reference (style reward near 1) and the policy's as fake; the style
//! reward is zero where a transition is masked.

use gbc_rl::algorithms::{Amp, AmpConfig, AmpLoss};
use gbc_rl::rng::TrainerRng;
use tch::{Kind, Tensor};

fn run(loss: AmpLoss) {
    let dim = 3;
    let mut amp = Amp::new(
        AmpConfig {
            reward_scale: 1.0,
            hidden_dims: vec![32, 32],
            learning_rate: 3e-3,
            loss,
            ..Default::default()
        },
        dim,
        0,
    )
    .unwrap();
    let mut rng = TrainerRng::seed_from_u64(1);
    let mut ref_rng = TrainerRng::seed_from_u64(2);
    let policy_batch = |rng: &mut TrainerRng| rng.normal_tensor(&[64, dim as i64]) * 0.3 - 1.0;
    let mut reference =
        |n: usize| Some(ref_rng.normal_tensor(&[n as i64, 2 * dim as i64]) * 0.3 + 1.0);
    let valid = Tensor::from_slice(&(0..64).map(|i| i % 4 != 0).collect::<Vec<bool>>());
    for _ in 0..60 {
        let (s, s2) = (policy_batch(&mut rng), policy_batch(&mut rng));
        let r = amp.reward_and_record(&s, &s2, &valid);
        // Masked transitions get no style reward.
        let masked: Vec<f32> =
            Vec::try_from(r.index_select(0, &Tensor::from_slice(&[0i64, 4, 8]))).unwrap();
        assert_eq!(masked, [0.0, 0.0, 0.0]);
        let figs = amp.update(&mut reference).unwrap();
        assert!(figs.iter().any(|(k, _)| k == "grad_penalty"), "{figs:?}");
    }
    let real = TrainerRng::seed_from_u64(9).normal_tensor(&[256, 2 * dim as i64]) * 0.3 + 1.0;
    let fake = TrainerRng::seed_from_u64(10).normal_tensor(&[256, 2 * dim as i64]) * 0.3 - 1.0;
    let (sr, sf) = (amp.similarity_score(&real), amp.similarity_score(&fake));
    assert!(
        sr > sf + 0.3,
        "{loss:?}: similarity reference {sr} vs policy {sf}"
    );
    assert!(amp.logits(&real).mean(Kind::Float).double_value(&[]) > 0.0);

    // What a checkpoint keeps: a fresh discriminator loaded from it scores the same, and
    // continues with the same optimizer moments.
    let state: std::collections::BTreeMap<String, Tensor> =
        amp.checkpoint_state().into_iter().collect();
    assert!(
        state.keys().any(|k| k.starts_with("optimizer.exp_avg.")),
        "{:?}",
        state.keys()
    );
    let mut fresh = Amp::new(amp.config.clone(), dim, 99).unwrap();
    assert!(fresh.similarity_score(&real) != sr);
    fresh.load_checkpoint_state(&state).unwrap();
    assert_eq!(fresh.similarity_score(&real), sr);
    assert_eq!(fresh.similarity_score(&fake), sf);
    let mut wrong = Amp::new(amp.config.clone(), dim + 1, 0).unwrap();
    let e = wrong.load_checkpoint_state(&state).unwrap_err().to_string();
    assert!(e.contains("amp.param."), "{e}");
}

#[test]
fn the_discriminator_separates_reference_from_policy_transitions() {
    run(AmpLoss::LeastSquares);
    run(AmpLoss::Bce);
}
