//! Adam and AdamW written on tch tensors, with state a checkpoint can hold.
//!
//! tch's built-in optimizers cannot export their moment buffers, so a resumed run would restart
//! Adam from zero moments; this one keeps `exp_avg`, `exp_avg_sq` and the step count as named
//! tensors. The update is PyTorch's (`torch.optim.Adam` / `AdamW`, `amsgrad = false`):
//! `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
//! `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`;
//! AdamW first decays `p *= 1 - lr * weight_decay` (decoupled), Adam adds `weight_decay * p` to `g`.

use std::collections::BTreeMap;

use tch::Tensor;

use crate::{Result, RlError};

/// Which optimizer PPO uses.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum OptimizerKind {
    /// `torch.optim.Adam` defaults: betas (0.9, 0.999), eps 1e-8, no weight decay.
    #[default]
    Adam,
    /// `torch.optim.AdamW` with decoupled `weight_decay` (PyTorch's default 0.01).
    AdamW { weight_decay: f64 },
}

#[derive(Debug)]
pub struct Adam {
    params: Vec<(String, Tensor)>,
    exp_avg: Vec<Tensor>,
    exp_avg_sq: Vec<Tensor>,
    step: i64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    pub decoupled: bool,
}

impl Adam {
    pub fn new(params: Vec<(String, Tensor)>, kind: OptimizerKind) -> Self {
        let exp_avg = params.iter().map(|(_, p)| Tensor::zeros_like(p)).collect();
        let exp_avg_sq = params.iter().map(|(_, p)| Tensor::zeros_like(p)).collect();
        let (weight_decay, decoupled) = match kind {
            OptimizerKind::Adam => (0.0, false),
            OptimizerKind::AdamW { weight_decay } => (weight_decay, true),
        };
        Self {
            params,
            exp_avg,
            exp_avg_sq,
            step: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay,
            decoupled,
        }
    }

    pub fn step_count(&self) -> i64 {
        self.step
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in self.params.iter_mut() {
            p.zero_grad();
        }
    }

    /// One update with learning rate `lr`; parameters without a gradient are skipped.
    pub fn step(&mut self, lr: f64) {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let (b1, b2) = (self.beta1, self.beta2);
        tch::no_grad(|| {
            for (((_, p), m), v) in self
                .params
                .iter_mut()
                .zip(&mut self.exp_avg)
                .zip(&mut self.exp_avg_sq)
            {
                let mut g = p.grad();
                if !g.defined() {
                    continue;
                }
                if self.weight_decay != 0.0 {
                    if self.decoupled {
                        let _ = p.g_mul_scalar_(1.0 - lr * self.weight_decay);
                    } else {
                        g = &g + &*p * self.weight_decay;
                    }
                }
                let _ = m.g_mul_scalar_(b1);
                let _ = m.g_add_(&(&g * (1.0 - b1)));
                let _ = v.g_mul_scalar_(b2);
                let _ = v.g_add_(&(g.square() * (1.0 - b2)));
                let denom = v.sqrt() / bc2_sqrt + self.eps;
                let _ = p.g_sub_(&(&*m / denom * (lr / bc1)));
            }
        });
    }

    /// Named state: `step`, `exp_avg.<param>`, `exp_avg_sq.<param>`.
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut v = vec![("step".to_string(), Tensor::from_slice(&[self.step]))];
        for (((n, _), m), s) in self.params.iter().zip(&self.exp_avg).zip(&self.exp_avg_sq) {
            v.push((format!("exp_avg.{n}"), m.shallow_clone()));
            v.push((format!("exp_avg_sq.{n}"), s.shallow_clone()));
        }
        v
    }

    pub fn load_state_dict(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        let step = state
            .get("step")
            .ok_or_else(|| RlError::config("step", "missing from the optimizer state"))?;
        let mut new_m = Vec::new();
        let mut new_v = Vec::new();
        for (n, p) in &self.params {
            for (key, out) in [
                (format!("exp_avg.{n}"), &mut new_m),
                (format!("exp_avg_sq.{n}"), &mut new_v),
            ] {
                let t = state
                    .get(&key)
                    .ok_or_else(|| RlError::config(&key, "missing from the optimizer state"))?;
                if t.size() != p.size() {
                    return Err(RlError::config(
                        &key,
                        format!("shape {:?}, parameter has {:?}", t.size(), p.size()),
                    ));
                }
                out.push(t.to_kind(p.kind()).copy());
            }
        }
        self.step = step.int64_value(&[0]);
        self.exp_avg = new_m;
        self.exp_avg_sq = new_v;
        Ok(())
    }
}

/// Scales the gradients of `params` so their joint L2 norm is at most `max_norm`
/// (`torch.nn.utils.clip_grad_norm_`, factor `max_norm / (norm + 1e-6)` capped at 1).
/// Returns the norm before clipping.
pub fn clip_grad_norm(params: &[(String, Tensor)], max_norm: f64) -> f64 {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = params
            .iter()
            .map(|(_, p)| p.grad())
            .filter(|g| g.defined())
            .collect();
        if grads.is_empty() {
            return 0.0;
        }
        let sq: Vec<Tensor> = grads
            .iter()
            .map(|g| g.square().sum(tch::Kind::Float))
            .collect();
        let total = Tensor::stack(&sq, 0)
            .sum(tch::Kind::Float)
            .sqrt()
            .double_value(&[]);
        let coef = max_norm / (total + 1e-6);
        if coef < 1.0 {
            for mut g in grads {
                let _ = g.g_mul_scalar_(coef);
            }
        }
        total
    })
}

/// Linear schedule: `start` at iteration 0, `end` from `iterations` on (`iterations` > 0); the
/// stage-2 `rho` and imitation weight and the cloning weight anneal this way.
pub fn linear_anneal(start: f64, end: f64, iteration: usize, iterations: usize) -> f64 {
    let f = (iteration as f64 / iterations as f64).min(1.0);
    start + f * (end - start)
}
