//! The MMTransformer trains identically with one and two libtorch threads (own process: the
//! thread count is global).
//!
//! MKL splits the long reduction of a large-K SGEMM (the weight gradient of a linear applied to
//! `[B, L, d]` tokens) across threads, so by default those gradients depend on the thread count
//! in the last bits. MKL's strict conditional-numerical-reproducibility mode (`MKL_CBWR =
//! "AUTO,STRICT"`) makes them independent of it; it is read at MKL's first call, so it is set
//! before any tensor op (when the environment has not set it already).

mod common;

use gbc_rl::algorithms::PpoConfig;

fn run(threads: i32) -> Vec<(f64, f64, f64)> {
    let mut r = common::tracking_mm_transformer(13, threads, 64, PpoConfig::default());
    r.learn(2)
        .unwrap()
        .into_iter()
        .map(|s| {
            (
                s.update.value_loss,
                s.update.surrogate_loss,
                s.mean_step_reward,
            )
        })
        .collect()
}

#[test]
fn one_and_two_threads_train_identically() {
    if std::env::var_os("MKL_CBWR").is_none() {
        // SAFETY: the only test of this binary, run before any other thread of it reads the
        // environment or libtorch is called.
        unsafe { std::env::set_var("MKL_CBWR", "AUTO,STRICT") };
    }
    assert_eq!(run(1), run(2));
}
