//! Running mean/variance observation normalization (rsl_rl's `EmpiricalNormalization`).
//!
//! Statistics are pooled over the whole batch of environments (not per environment). Each
//! update merges the batch moments into the running ones exactly (parallel Welford / Chan et al.):
//! with `r = n_batch / n_total`,
//! `mean += r * (mean_b - mean)` and
//! `var = (1 - r) * var + r * var_b + r * (1 - r) * (mean_b - mean_old)^2`,
//! so after any sequence of updates `mean`/`var` equal the population moments of everything seen.
//! `normalize(x) = (x - mean) / (std + eps)`, `eps = 1e-2` (rsl_rl's default), which also keeps
//! constant features finite. Initial state: mean 0, var 1, count 0 (identity up to `eps`).

use tch::{Kind, Tensor};

#[derive(Debug)]
pub struct EmpiricalNormalization {
    pub mean: Tensor,
    pub var: Tensor,
    pub std: Tensor,
    /// Number of samples merged so far.
    pub count: i64,
    pub eps: f64,
    /// Stop updating once `count` reaches this (rsl_rl's `until`); `None`: never stop.
    pub until: Option<i64>,
}

impl EmpiricalNormalization {
    /// Default `eps` (rsl_rl: 1e-2).
    pub const DEFAULT_EPS: f64 = 1e-2;

    pub fn new(dim: usize) -> Self {
        let d = dim as i64;
        Self {
            mean: Tensor::zeros([d], (Kind::Float, tch::Device::Cpu)),
            var: Tensor::ones([d], (Kind::Float, tch::Device::Cpu)),
            std: Tensor::ones([d], (Kind::Float, tch::Device::Cpu)),
            count: 0,
            eps: Self::DEFAULT_EPS,
            until: None,
        }
    }

    pub fn dim(&self) -> i64 {
        self.mean.size()[0]
    }

    /// Merges the moments of `x` (`[B, D]`) into the running statistics.
    pub fn update(&mut self, x: &Tensor) {
        let b = x.size()[0];
        if b == 0 || self.until.is_some_and(|u| self.count >= u) {
            return;
        }
        tch::no_grad(|| {
            let x = x.to_kind(Kind::Float);
            self.count += b;
            let rate = b as f64 / self.count as f64;
            let mean_b = x.mean_dim(0, false, Kind::Float);
            let var_b = x.var_dim(0, false, false);
            let delta = &mean_b - &self.mean;
            let new_mean = &self.mean + &delta * rate;
            // var + r * (var_b - var + delta * (mean_b - new_mean)), the exact pooled variance.
            let new_var = &self.var + (&var_b - &self.var + &delta * (&mean_b - &new_mean)) * rate;
            self.mean = new_mean;
            self.std = new_var.sqrt();
            self.var = new_var;
        });
    }

    pub fn normalize(&self, x: &Tensor) -> Tensor {
        (x - &self.mean) / (&self.std + self.eps)
    }

    /// Inverse of [`Self::normalize`].
    pub fn denormalize(&self, y: &Tensor) -> Tensor {
        y * (&self.std + self.eps) + &self.mean
    }
}
