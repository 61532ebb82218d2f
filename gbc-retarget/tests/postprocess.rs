//! Post-processing steps on signals with known answers: the Butterworth design (scipy's
//! coefficients, -3 dB at the cut-off), zero-phase filtering of sines, the 2:6:2 impulse
//! response, SLERP and resampling, and the cycle of a periodic signal.

use gbc_core::math::{quat_angle_between, quat_from_axis_angle};
use gbc_retarget::postprocess::cycle::{CycleConfig, find_cycle, find_cycle_brute_force};
use gbc_retarget::postprocess::filter::{
    ButterworthConfig, Iir, MovingAverage262, moving_average_262,
};
use gbc_retarget::postprocess::resample::{resample_linear, resample_quat, resampled_len, slerp};
use gbc_retarget::postprocess::{PostprocessConfig, RobotTrajectory, postprocess};
use std::f64::consts::PI;

#[test]
fn butterworth_design_matches_scipy_and_is_3db_at_cutoff() {
    // scipy.signal.butter(2, 0.2): fc = 5 Hz at fs = 50 Hz.
    let f = Iir::butterworth_lowpass(2, 5.0, 50.0).unwrap();
    let b = [0.067_455_27, 0.134_910_55, 0.067_455_27];
    let a = [1.0, -1.142_980_5, 0.412_801_6];
    for (x, y) in f.b.iter().zip(b).chain(f.a.iter().zip(a)) {
        assert!((x - y).abs() < 1e-7, "{f:?}");
    }
    assert!((f.gain(0.0, 50.0) - 1.0).abs() < 1e-12);
    assert!((f.gain(5.0, 50.0) - 0.5f64.sqrt()).abs() < 1e-9);
    // -40 dB/decade for order 2, far above the cut-off (bilinear: zero at Nyquist).
    assert!(f.gain(24.9, 50.0) < 1e-3);
    // Other orders and rates: the cut-off is exact thanks to the pre-warping.
    for (order, fc, fs) in [(1, 3.0, 30.0), (3, 6.0, 60.0), (4, 12.0, 50.0)] {
        let f = Iir::butterworth_lowpass(order, fc, fs).unwrap();
        assert!(
            (f.gain(fc, fs) - 0.5f64.sqrt()).abs() < 1e-9,
            "order {order}"
        );
        assert_eq!(f.a.len(), order + 1);
    }
    assert!(
        Iir::butterworth_lowpass(2, 30.0, 50.0).is_none(),
        "above Nyquist"
    );
    assert!(Iir::butterworth_lowpass(0, 5.0, 50.0).is_none());
}

/// Amplitude and phase of `x` at frequency `f` over frames `[a, b)` by least squares on
/// `sin` and `cos`.
fn fit_sine(x: &[f32], f: f64, fs: f64, a: usize, b: usize) -> (f64, f64) {
    let (mut ss, mut cc, mut sc, mut xs, mut xc) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (t, &v) in x.iter().enumerate().take(b).skip(a) {
        let w = 2.0 * PI * f * t as f64 / fs;
        let (s, c) = w.sin_cos();
        ss += s * s;
        cc += c * c;
        sc += s * c;
        xs += v as f64 * s;
        xc += v as f64 * c;
    }
    let det = ss * cc - sc * sc;
    let ka = (xs * cc - xc * sc) / det;
    let kb = (xc * ss - xs * sc) / det;
    ((ka * ka + kb * kb).sqrt(), kb.atan2(ka))
}

#[test]
fn zero_phase_sine_at_cutoff_is_3db_without_lag() {
    let fs = 50.0;
    let cfg = ButterworthConfig::default();
    let f = cfg.design(fs).unwrap();
    let fc = cfg.cutoff_ratio * fs;
    let n = 1000;
    let x: Vec<f32> = (0..n)
        .map(|t| (2.0 * PI * fc * t as f64 / fs).sin() as f32)
        .collect();
    let y = f.filtfilt(&x).unwrap();
    let (amp, phase) = fit_sine(&y, fc, fs, 100, n - 100);
    assert!((amp - 0.5f64.sqrt()).abs() < 2e-3, "gain {amp}");
    assert!(phase.abs() < 1e-3, "phase lag {phase} rad");
    // The single-pass-cut-off variant is -3 dB per pass: -6 dB forward-backward.
    let single = ButterworthConfig {
        zero_phase_cutoff: false,
        ..cfg.clone()
    };
    let y = single.design(fs).unwrap().filtfilt(&x).unwrap();
    let (amp, phase) = fit_sine(&y, fc, fs, 100, n - 100);
    assert!(
        (amp - 0.5).abs() < 2e-3 && phase.abs() < 1e-3,
        "{amp} {phase}"
    );
    // A slow sine passes unchanged everywhere, edges included (odd-extension padding).
    let slow: Vec<f32> = (0..200)
        .map(|t| (0.3 + (2.0 * PI * 0.4 * t as f64 / fs).sin()) as f32)
        .collect();
    let y = f.filtfilt(&slow).unwrap();
    let worst = slow
        .iter()
        .zip(&y)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(worst < 5e-3, "slow sine changed by {worst}");
    // A constant passes exactly (steady-state start); a ramp too inside, and at the edges to 1%
    // of its per-frame step (the start state assumes a constant; the padding absorbs the rest).
    let flat = vec![0.7f32; 40];
    let y = f.filtfilt(&flat).unwrap();
    assert!(y.iter().all(|v| (v - 0.7).abs() < 1e-6), "{y:?}");
    let ramp: Vec<f32> = (0..60).map(|t| 1.0 + 0.01 * t as f32).collect();
    let y = f.filtfilt(&ramp).unwrap();
    assert!(
        ramp.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-4),
        "{y:?}"
    );
    assert!(
        ramp[10..50]
            .iter()
            .zip(&y[10..50])
            .all(|(a, b)| (a - b).abs() < 1e-5)
    );
    // Too short for the padding.
    assert!(f.filtfilt(&ramp[..f.padlen()]).is_none());
}

#[test]
fn moving_average_262_impulse_response() {
    let mut x = vec![0.0f32; 6];
    x[1] = 1.0;
    let y = moving_average_262(&x, 1);
    assert_eq!(y, vec![0.0, 0.2, 0.6, 0.2, 0.0, 0.0]);
    // Two channels, streaming one frame at a time; a constant passes from the first frame.
    let mut f = MovingAverage262::new();
    assert_eq!(f.push(&[3.0, -1.0]), vec![3.0, -1.0]);
    let y = f.push(&[3.0, 4.0]);
    assert!(
        (y[0] - 3.0).abs() < 1e-6 && (y[1] - 0.0).abs() < 1e-6,
        "{y:?}"
    );
    let y = f.push(&[3.0, 4.0]);
    assert!((y[1] - 3.0).abs() < 1e-6, "{y:?}");
}

#[test]
fn slerp_midpoint_and_resampling() {
    let a = [1.0, 0.0, 0.0, 0.0];
    let b = quat_from_axis_angle([0.0, 0.0, 1.0], PI as f32 / 2.0);
    let m = slerp(a, b, 0.5);
    let want = quat_from_axis_angle([0.0, 0.0, 1.0], PI as f32 / 4.0);
    assert!(quat_angle_between(m, want) < 1e-6, "{m:?}");
    // The shorter arc, whatever the sign of b.
    let m = slerp(a, b.map(|v| -v), 0.5);
    assert!(quat_angle_between(m, want) < 1e-6);
    assert!(
        quat_angle_between(
            slerp(a, b, 0.25),
            quat_from_axis_angle([0.0, 0.0, 1.0], PI as f32 / 8.0)
        ) < 1e-6
    );

    // 3 s at 30 fps -> 50 fps: 151 frames; a constant yaw rate stays exact.
    assert_eq!(resampled_len(91, 30.0, 50.0), 151);
    assert_eq!(resampled_len(10, 30.0, 30.0), 10);
    let rate = 1.3f32;
    let q: Vec<[f32; 4]> = (0..91)
        .map(|t| quat_from_axis_angle([0.0, 0.0, 1.0], rate * t as f32 / 30.0))
        .collect();
    let r = resample_quat(&q, 30.0, 50.0);
    assert_eq!(r.len(), 151);
    for (k, qk) in r.iter().enumerate() {
        let want = quat_from_axis_angle([0.0, 0.0, 1.0], rate * k as f32 / 50.0);
        assert!(quat_angle_between(*qk, want) < 2e-5, "frame {k}");
    }
    // Linear interpolation is exact on a ramp (two channels).
    let x: Vec<f32> = (0..91).flat_map(|t| [t as f32 / 30.0, 2.0]).collect();
    let y = resample_linear(&x, 2, 30.0, 50.0);
    assert_eq!(y.len(), 151 * 2);
    for k in 0..151 {
        assert!((y[2 * k] - k as f32 / 50.0).abs() < 1e-5 && y[2 * k + 1] == 2.0);
    }
}

/// 20 lead-in frames far from the loop, then a periodic signal of period 40 in 12 channels.
fn lead_in_then_periodic(n: usize) -> Vec<f32> {
    let width = 12;
    let mut x = Vec::with_capacity(n * width);
    for t in 0..n {
        for c in 0..width {
            let v = if t < 20 {
                3.0 + 0.1 * t as f32 + c as f32
            } else {
                let ph = 2.0 * PI * (t - 20) as f64 / 40.0;
                ((c + 1) as f64 * 0.2 * (ph + c as f64).sin()) as f32
            };
            x.push(v);
        }
    }
    x
}

#[test]
fn cycle_of_a_periodic_signal_is_found_exactly() {
    let x = lead_in_then_periodic(150);
    let cfg = CycleConfig {
        eps: 1e-3,
        ..CycleConfig::default()
    };
    // Frames 20..149 are periodic: the longest loop starts at 20 and ends 3 periods later.
    assert_eq!(find_cycle(&x, 12, &cfg), Some([20, 140]));
    assert_eq!(find_cycle_brute_force(&x, 12, &cfg), Some([20, 140]));
    // Shorter than the minimum length (0.2 n): no cycle.
    let short = lead_in_then_periodic(60);
    let strict = CycleConfig {
        min_fraction: 0.7,
        ..cfg.clone()
    };
    assert_eq!(find_cycle(&short, 12, &strict), None);
}

#[test]
fn cycle_search_agrees_with_brute_force_on_a_random_walk() {
    // A deterministic random walk (LCG) in 10 channels: many near-returns, few exact ones.
    let (n, width) = (300, 10);
    let mut s = 12345u64;
    let mut v = vec![0.0f32; width];
    let mut x = Vec::with_capacity(n * width);
    for _ in 0..n {
        for c in v.iter_mut() {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *c += ((s >> 33) as f32 / (1u64 << 31) as f32 - 0.5) * 0.2;
        }
        x.extend_from_slice(&v);
    }
    for eps in [0.2f32, 0.5, 1.0, 2.0] {
        let cfg = CycleConfig {
            eps,
            ..CycleConfig::default()
        };
        assert_eq!(
            find_cycle(&x, width, &cfg),
            find_cycle_brute_force(&x, width, &cfg),
            "eps {eps}"
        );
    }
}

fn trajectory(n: usize, fps: f64) -> RobotTrajectory {
    RobotTrajectory {
        fps,
        root_pos: (0..n).map(|t| [t as f32 / fps as f32, 0.0, 1.0]).collect(),
        root_quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        dof_pos: (0..n).flat_map(|t| [(t as f32 * 0.1).sin(), 2.0]).collect(),
        num_dofs: 2,
    }
}

#[test]
fn chain_resamples_filters_clamps_and_rejects_bad_clips() {
    let cfg = PostprocessConfig::default();
    let (raw, filt) = postprocess(
        "ok",
        &trajectory(91, 30.0),
        &cfg,
        Some((&[-0.5, -1.0], &[0.5, 1.0])),
    )
    .unwrap();
    assert_eq!(raw.num_frames(), 151);
    assert_eq!(filt.num_frames(), 151);
    assert!(
        filt.dof_pos
            .chunks(2)
            .all(|f| f[0].abs() <= 0.5 && f[1] == 1.0)
    );
    // Root translation is a ramp: the zero-phase filter leaves it in place.
    assert!(
        (filt.root_pos[75][0] - 1.5).abs() < 1e-4,
        "{:?}",
        filt.root_pos[75]
    );

    let e = postprocess("tiny", &trajectory(10, 30.0), &cfg, None).unwrap_err();
    assert!(
        e.to_string().contains("tiny") && e.to_string().contains("need at least"),
        "{e}"
    );
    let mut nan = trajectory(91, 30.0);
    nan.dof_pos[41] = f32::NAN;
    let e = postprocess("nan", &nan, &cfg, None).unwrap_err();
    assert!(
        e.to_string().contains("dof_pos") && e.to_string().contains("frame 20"),
        "{e}"
    );
}
