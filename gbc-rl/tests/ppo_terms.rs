//! PPO loss terms, GAE, the adaptive learning rate, Adam and gradient clipping against values
//! computed by hand.

use gbc_rl::algorithms::ppo::{adapt_learning_rate, surrogate_loss, value_loss};
use gbc_rl::modules::Gaussian;
use gbc_rl::modules::distribution::gaussian_kl;
use gbc_rl::optim::{Adam, OptimizerKind, clip_grad_norm};
use gbc_rl::storage::{bootstrap_time_outs, compute_gae, normalize_advantages};
use tch::{Kind, Tensor};

fn t(v: &[f32]) -> Tensor {
    Tensor::from_slice(v)
}

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol, "{a} vs {b}");
}

fn vec(x: &Tensor) -> Vec<f32> {
    Vec::try_from(x.to_kind(Kind::Float).flatten(0, -1)).unwrap()
}

#[test]
fn surrogate_clips_the_ratio_on_the_pessimistic_side() {
    // ratios 1.5, 0.5, 1.0, 0.5 with advantages 1, 1, -2, -1 (clip 0.2):
    //  r=1.5, A=1  : max(-1.5, -1.2) = -1.2   (gain capped at 1 + eps)
    //  r=0.5, A=1  : max(-0.5, -0.8) = -0.5   (loss not capped)
    //  r=1.0, A=-2 : 2
    //  r=0.5, A=-1 : max(0.5, 0.8)   = 0.8    (capped at 1 - eps)
    // mean = (-1.2 - 0.5 + 2 + 0.8) / 4 = 0.275
    let ratios = [1.5f32, 0.5, 1.0, 0.5];
    let logp = t(&ratios).log();
    let old = Tensor::zeros([4], (Kind::Float, tch::Device::Cpu));
    let adv = t(&[1.0, 1.0, -2.0, -1.0]);
    close(
        surrogate_loss(&logp, &old, &adv, 0.2).double_value(&[]),
        0.275,
        1e-6,
    );
}

#[test]
fn value_loss_clipped_and_unclipped() {
    // V=[1,0,2], V_old=[.5,.5,2], R=[2,-1,1], clip .2:
    //  s1: V_c = .7: max((1-2)^2, (.7-2)^2) = 1.69
    //  s2: V_c = .3: max((0+1)^2, (.3+1)^2) = 1.69
    //  s3: V_c = 2 : 1
    let v = t(&[1.0, 0.0, 2.0]);
    let old = t(&[0.5, 0.5, 2.0]);
    let r = t(&[2.0, -1.0, 1.0]);
    close(
        value_loss(&v, &old, &r, 0.2, true).double_value(&[]),
        (1.69 + 1.69 + 1.0) / 3.0,
        1e-6,
    );
    close(
        value_loss(&v, &old, &r, 0.2, false).double_value(&[]),
        1.0,
        1e-6,
    );
}

#[test]
fn gaussian_entropy_log_prob_and_kl() {
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let d = Gaussian {
        mean: t(&[0.0, 1.0]).unsqueeze(0),
        std: t(&[0.5, 2.0]).unsqueeze(0),
    };
    // sum_i (1/2 + log(2 pi)/2 + log sigma_i), log .5 + log 2 = 0.
    close(
        d.entropy().double_value(&[0]),
        2.0 * (0.5 + half_log_2pi),
        1e-6,
    );
    // One std away in every dimension: sum_i (-1/2 - log sigma_i - log(2 pi)/2).
    let a = t(&[0.5, 3.0]).unsqueeze(0);
    close(
        d.log_prob(&a).double_value(&[0]),
        -1.0 - 2.0 * half_log_2pi,
        1e-6,
    );
    // KL(N(0,1) || N(1,1)) = 1/2 (+ the 1e-5 guard inside the log).
    let z = t(&[0.0]).unsqueeze(0);
    let o = t(&[1.0]).unsqueeze(0);
    close(
        gaussian_kl(&z, &o, &o, &o).double_value(&[0]),
        0.5 + (1.0f64 + 1e-5).ln(),
        1e-6,
    );
    // KL(N(0,1) || N(0,2)) = log 2 + 1/8 - 1/2.
    let two = t(&[2.0]).unsqueeze(0);
    close(
        gaussian_kl(&z, &o, &z, &two).double_value(&[0]),
        (2.0f64 + 1e-5).ln() + 0.125 - 0.5,
        1e-6,
    );
}

#[test]
fn gae_three_steps_with_time_out_and_termination() {
    // gamma 0.9, lambda 0.8. Env A: time-out after step 1; env B: terminated after step 2.
    let (gamma, lam) = (0.9, 0.8);
    let values = Tensor::stack(&[t(&[0.5, 0.2]), t(&[1.0, 0.4]), t(&[1.5, 0.6])], 0);
    let raw = Tensor::stack(&[t(&[1.0, 1.0]), t(&[2.0, 1.0]), t(&[3.0, 1.0])], 0);
    let b = |v: &[bool]| Tensor::from_slice(v);
    let terminated = [b(&[false, false]), b(&[false, false]), b(&[false, true])];
    let truncated = [b(&[false, false]), b(&[true, false]), b(&[false, false])];
    let mut rewards = Vec::new();
    let mut dones = Vec::new();
    for s in 0..3usize {
        let i = s as i64;
        rewards.push(bootstrap_time_outs(
            &raw.get(i),
            &values.get(i),
            &terminated[s],
            &truncated[s],
            gamma,
        ));
        dones.push(terminated[s].logical_or(&truncated[s]).to_kind(Kind::Float));
    }
    let rewards = Tensor::stack(&rewards, 0);
    // Time-out bootstrapping: r_1 = 2 + 0.9 * V_1 = 2.9 for env A.
    close(rewards.double_value(&[1, 0]), 2.9, 1e-6);
    let dones = Tensor::stack(&dones, 0);
    let last = t(&[2.0, 5.0]);
    let (ret, adv) = compute_gae(&rewards, &values, &dones, &last, gamma, lam);
    // Env A (backwards): d2 = 3 + .9*2 - 1.5 = 3.3; d1 = 2.9 - 1 = 1.9 (done);
    //   d0 = 1 + .9*1 - .5 = 1.4, A0 = 1.4 + .72*1.9 = 2.768.
    // Env B: d2 = 1 - .6 = .4 (terminated, last value ignored); d1 = 1 + .54 - .4 = 1.14,
    //   A1 = 1.14 + .72*.4 = 1.428; d0 = 1 + .36 - .2 = 1.16, A0 = 1.16 + .72*1.428 = 2.18816.
    let want_adv = [2.768, 2.18816, 1.9, 1.428, 3.3, 0.4];
    let want_ret = [3.268, 2.38816, 2.9, 1.828, 4.8, 1.0];
    for (i, (a, r)) in vec(&adv).iter().zip(vec(&ret)).enumerate() {
        close(*a as f64, want_adv[i], 1e-5);
        close(r as f64, want_ret[i], 1e-5);
    }
    // Both flags: termination wins, no bootstrap.
    let both = bootstrap_time_outs(&t(&[1.0]), &t(&[10.0]), &b(&[true]), &b(&[true]), gamma);
    close(both.double_value(&[0]), 1.0, 1e-9);
    // Normalization: zero mean, unit (unbiased) std.
    let n = normalize_advantages(&adv);
    close(n.mean(Kind::Float).double_value(&[]), 0.0, 1e-6);
    close(n.std(true).double_value(&[]), 1.0, 1e-6);
}

#[test]
fn adaptive_learning_rate_rule() {
    let (d, lo, hi) = (0.01, 1e-5, 1e-2);
    close(
        adapt_learning_rate(1e-3, 0.03, d, lo, hi),
        1e-3 / 1.5,
        1e-15,
    );
    close(adapt_learning_rate(1e-3, 0.001, d, lo, hi), 1.5e-3, 1e-15);
    close(adapt_learning_rate(1e-3, 0.01, d, lo, hi), 1e-3, 0.0);
    close(adapt_learning_rate(1e-3, 0.02, d, lo, hi), 1e-3, 0.0); // not strictly above 2x
    close(adapt_learning_rate(1e-3, 0.0, d, lo, hi), 1e-3, 0.0); // kl must be > 0 to grow
    close(adapt_learning_rate(1.2e-5, 1.0, d, lo, hi), 1e-5, 0.0);
    close(adapt_learning_rate(8e-3, 1e-4, d, lo, hi), 1e-2, 0.0);
}

#[test]
fn adam_and_adamw_steps() {
    // Constant gradient 0.5: bias-corrected Adam moves exactly lr per step.
    for (kind, want) in [
        (OptimizerKind::Adam, [0.9, 0.8]),
        (OptimizerKind::AdamW { weight_decay: 0.1 }, [0.89, 0.7811]),
    ] {
        let p = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
        let mut opt = Adam::new(vec![("p".into(), p.shallow_clone())], kind);
        for w in want {
            opt.zero_grad();
            (&p * 0.5).sum(Kind::Float).backward();
            opt.step(0.1);
            // AdamW: p <- p (1 - lr wd) - lr; 1*.99 - .1 = .89; .89*.99 - .1 = .7811.
            close(p.double_value(&[0]), w, 1e-6);
        }
        assert_eq!(opt.step_count(), 2);
    }
}

#[test]
fn gradient_norm_clipping() {
    let p = Tensor::from_slice(&[0.0f32, 0.0]).set_requires_grad(true);
    (&p * t(&[3.0, 4.0])).sum(Kind::Float).backward();
    let params = vec![("p".to_string(), p.shallow_clone())];
    close(clip_grad_norm(&params, 1.0), 5.0, 1e-6);
    let g = vec(&p.grad());
    close(g[0] as f64, 0.6, 1e-5);
    close(g[1] as f64, 0.8, 1e-5);
    // Below the bound: untouched.
    close(clip_grad_norm(&params, 10.0), 1.0, 1e-5);
}
