//! `L_disturb`'s margin, in its own test binary: the checks reseed torch's global generator and
//! compare values drawn from it, which the other tests of a shared binary would interleave with
//! when they run on parallel threads (seen once in CI as a 1e-6 mismatch).

mod common;

use common::{quick_cal, robot};
use gbc_retarget::ik::IkLosses;
use gbc_retarget::ik::train::{IkConfig, IkModel};
use tch::{Device, Kind, Tensor};

#[test]
fn disturb_margin_frees_sensitivity_below_the_bound() {
    let r = robot("h1_2");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    let model = IkModel::new(&r, quick_cal(&r), IkConfig::default());
    let pose = Tensor::randn([16, 22, 3], (Kind::Float, Device::Cpu)) * 0.3;
    let q = tch::no_grad(|| model.net.forward(&pose));
    let at = |margin: f64| {
        tch::manual_seed(5);
        tch::no_grad(|| l.disturb(&model.net, &pose, &q, 0.02, margin)).double_value(&[])
    };
    tch::manual_seed(5);
    let s = tch::no_grad(|| l.sensitivity(&model.net, &pose, &q, 0.02));
    let (mean, max) = (
        s.mean(Kind::Double).double_value(&[]),
        s.max().double_value(&[]),
    );
    // Margin 0 is the plain mean ratio; a margin above every sample's ratio costs nothing;
    // in between, only the excess counts.
    assert!(
        (at(0.0) - mean).abs() < 1e-6 * mean.max(1.0),
        "{} vs {mean}",
        at(0.0)
    );
    assert_eq!(at(max + 1.0), 0.0);
    let mid = 0.5 * mean;
    let excess = (s - mid).relu().mean(Kind::Double).double_value(&[]);
    assert!((at(mid) - excess).abs() < 1e-6, "{} vs {excess}", at(mid));
    assert!(at(mid) < at(0.0));
}
