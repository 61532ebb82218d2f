//! The running observation normalizer against batch statistics of everything it has seen.

use gbc_rl::modules::EmpiricalNormalization;
use gbc_rl::rng::TrainerRng;
use tch::{Kind, Tensor};

#[test]
fn running_moments_equal_the_pooled_batch_moments() {
    let mut rng = TrainerRng::seed_from_u64(3);
    let mut norm = EmpiricalNormalization::new(3);
    let mut seen = Vec::new();
    // Batches of different sizes, means and scales.
    for (b, shift, scale) in [
        (7i64, 0.0, 1.0),
        (50, 3.0, 0.5),
        (1, -2.0, 1.0),
        (300, 1.0, 4.0),
    ] {
        let x = rng.normal_tensor(&[b, 3]) * scale + shift;
        norm.update(&x);
        seen.push(x);
    }
    let all = Tensor::cat(&seen, 0);
    let mean = all.mean_dim(0, false, Kind::Float);
    let var = all.var_dim(0, false, false);
    assert_eq!(norm.count, 358);
    assert!(
        norm.mean.allclose(&mean, 1e-5, 1e-5, false),
        "{:?} vs {:?}",
        norm.mean,
        mean
    );
    assert!(
        norm.var.allclose(&var, 1e-4, 1e-5, false),
        "{:?} vs {:?}",
        norm.var,
        var
    );
    let y = norm.normalize(&all);
    let want = (&all - &mean) / (var.sqrt() + 1e-2);
    assert!(y.allclose(&want, 1e-4, 1e-4, false));
    assert!(norm.denormalize(&y).allclose(&all, 1e-4, 1e-4, false));
}

#[test]
fn until_freezes_the_statistics() {
    let mut norm = EmpiricalNormalization::new(1);
    norm.until = Some(2);
    norm.update(&Tensor::from_slice(&[1.0f32, 3.0]).unsqueeze(1));
    norm.update(&Tensor::from_slice(&[100.0f32]).unsqueeze(1));
    assert_eq!(norm.count, 2);
    assert!((norm.mean.double_value(&[0]) - 2.0).abs() < 1e-6);
    assert!((norm.var.double_value(&[0]) - 1.0).abs() < 1e-6);
}
