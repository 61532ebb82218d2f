//! IK training is deterministic across intra-op thread counts. Its own test binary: tch's
//! global generator and thread count are shared by the tests of one process, so the tests
//! here take turns.
mod common;

use std::sync::Mutex;

use common::{flat, quick_cal, robot, short_training};
use gbc_retarget::calibration::MappingIndex;
use gbc_retarget::ik::IkLosses;
use gbc_retarget::ik::optimize::{OptimizeConfig, optimize};
use gbc_retarget::ik::train::{IkConfig, build_datasets, train, training_clips};
use tch::Tensor;

/// Held by each test for its whole run.
static TURN: Mutex<()> = Mutex::new(());

/// Same seed, same weights, whatever the intra-op thread count.
#[test]
fn ik_training_does_not_depend_on_the_thread_count() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    let mut cfg = short_training(10, 2, 200, 30);
    cfg.train.teacher_iterations = 10;
    let (clips, _) = training_clips(&cfg.train).unwrap();
    // 2 shards: one per thread; 3 on two threads: this thread takes shards 0 and 2.
    for shards in [2, 3] {
        cfg.train.shards = shards;
        let mut weights = vec![];
        for threads in [1, 2] {
            tch::set_num_threads(threads);
            // The training's workers: as many as the rayon pool it is called from has.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads as usize)
                .build()
                .unwrap();
            let (model, _) = pool
                .install(|| {
                    let (tr, va) = build_datasets(&clips, &cal, &map, &cfg.train)?;
                    train(&r, cal.clone(), cfg.clone(), &tr, &va)
                })
                .unwrap();
            let mut vars: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            weights.push(vars.iter().flat_map(|(_, t)| flat(t)).collect::<Vec<f64>>());
        }
        tch::set_num_threads(1);
        assert!(weights[0].len() > 50_000);
        assert!(weights[0].iter().all(|v| v.is_finite()));
        assert!(
            weights[0] == weights[1],
            "{shards} shards: the weights differ between 1 and 2 threads"
        );
    }
}

/// The per-frame optimisation that labels the training poses gives the same answer on one
/// thread and on two (its batches are fixed; the threads only share them out).
#[test]
fn optimisation_labels_do_not_depend_on_the_thread_count() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    let mut cfg = IkConfig::default();
    cfg.train.random_poses = 150;
    cfg.train.clip_stride = 60;
    let (clips, _) = training_clips(&cfg.train).unwrap();
    let (tr, _) = build_datasets(&clips, &cal, &map, &cfg.train).unwrap();
    let losses = IkLosses::new(&r, tch::Device::Cpu).unwrap();
    let mut answers = vec![];
    for threads in [1, 2, 3] {
        let opt = OptimizeConfig {
            iterations: 20,
            batch: 40,
            threads,
            ..Default::default()
        };
        let q = optimize(&r, &losses, &cfg.loss, &tr, None, &opt).unwrap();
        assert_eq!(q.size(), [tr.len(), r.model.num_dofs() as i64]);
        answers.push(flat(&q));
    }
    assert!(
        tr.len() > 3 * 40,
        "too few poses for several batches per thread"
    );
    // The answer moved from the default pose: the solve ran.
    let q0: Vec<f64> = r.resolved.q0.clone();
    let moved = answers[0]
        .chunks(q0.len())
        .filter(|q| q.iter().zip(&q0).any(|(a, b)| (a - b).abs() > 1e-3))
        .count();
    assert!(moved > answers[0].len() / q0.len() / 2);
    assert!(answers[0] == answers[1] && answers[0] == answers[2]);
}
