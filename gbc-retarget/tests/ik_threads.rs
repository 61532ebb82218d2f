//! IK training is deterministic across intra-op thread counts. Its own test binary: tch's
//! global generator is shared by the tests of one process, which run in parallel.
mod common;

use common::{flat, quick_cal, robot};
use gbc_retarget::calibration::MappingIndex;
use gbc_retarget::ik::train::{IkConfig, build_datasets, library_split, train};
use tch::Tensor;

/// Same seed, same weights, whatever the intra-op thread count.
#[test]
fn ik_training_does_not_depend_on_the_thread_count() {
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    let mut cfg = IkConfig::default();
    cfg.train.steps = 10;
    cfg.train.batch_size = 64;
    cfg.train.random_poses = 200;
    cfg.train.clip_stride = 30;
    cfg.train.eval_every = 0;
    cfg.train.warmup_steps = 2;
    cfg.train.teacher_iterations = 10;
    let (clips, _) = library_split(&cfg.train).unwrap();
    let mut weights = vec![];
    for threads in [1, 2] {
        tch::set_num_threads(threads);
        let (tr, va) = build_datasets(&clips, &cal, &map, &cfg.train).unwrap();
        let (model, _) = train(&r, cal.clone(), cfg.clone(), &tr, &va).unwrap();
        let mut vars: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        weights.push(vars.iter().flat_map(|(_, t)| flat(t)).collect::<Vec<f64>>());
    }
    tch::set_num_threads(1);
    assert!(weights[0].len() > 50_000);
    assert!(
        weights[0] == weights[1],
        "the weights differ between 1 and 2 threads"
    );
}
