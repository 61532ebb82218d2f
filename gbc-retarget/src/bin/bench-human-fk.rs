//! Human FK throughput: CPU (f64, per frame) and tch (batched forward + backward).
//! Prints one JSON line per figure. `cargo run --release -p gbc-retarget --bin bench-human-fk`.

use std::time::Instant;

use gbc_retarget::human::fk::forward_kinematics_batch;
use gbc_retarget::human::fk_tch;
use gbc_retarget::human::skeleton::{HumanSkeleton, NUM_JOINTS, NUM_SEGMENTS};
use gbc_retarget::motion::library;
use tch::{Device, Kind, Tensor};

fn emit(figure: &str, value: f64, unit: &str) {
    println!(
        r#"{{"bench": "human_fk", "figure": "{figure}", "value": {value:.4}, "unit": "{unit}"}}"#
    );
}

fn main() {
    let skel = HumanSkeleton::default();
    let clips = library::all();
    let frames: usize = clips.iter().map(|c| c.num_frames()).sum();
    // CPU: all library frames, repeated.
    let reps = 20;
    let t = Instant::now();
    let mut checksum = 0.0;
    for _ in 0..reps {
        for c in &clips {
            let p = forward_kinematics_batch(&skel, &c.rotations, &c.root_translation);
            checksum += p.last().map_or(0.0, |f| f[NUM_JOINTS - 1].z);
        }
    }
    let dt = t.elapsed().as_secs_f64();
    emit(
        "cpu_f64_frames_per_s",
        (reps * frames) as f64 / dt,
        "frames/s",
    );
    // tch: batch of B frames, forward + backward w.r.t. rotations and segment scales.
    // One intra-op thread: per-op work is tiny, and thread hand-offs dominate otherwise.
    tch::set_num_threads(1);
    tch::manual_seed(0);
    for &b in &[256i64, 4096] {
        let aa = (Tensor::rand([b, NUM_JOINTS as i64, 3], (Kind::Float, Device::Cpu)) - 0.5)
            .set_requires_grad(true);
        let root = Tensor::zeros([b, 3], (Kind::Float, Device::Cpu));
        let height = Tensor::from(1.7f32);
        let scales =
            Tensor::ones([NUM_SEGMENTS as i64], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let iters = 10;
        let t = Instant::now();
        for _ in 0..iters {
            let off = fk_tch::parametric_offsets(&height, &scales);
            let loss = fk_tch::forward_kinematics(&aa, &root, &off)
                .square()
                .sum(Kind::Float);
            loss.backward();
            checksum += loss.double_value(&[]);
        }
        let dt = t.elapsed().as_secs_f64() / iters as f64;
        emit(&format!("tch_cpu_fwd_bwd_ms_b{b}"), dt * 1e3, "ms");
    }
    eprintln!("checksum {checksum:.3}");
}
