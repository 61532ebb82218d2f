//! The diagonal Gaussian action distribution of the policy.

use tch::{Kind, Tensor};

use crate::rng::TrainerRng;

const HALF_LOG_TWO_PI: f64 = 0.918_938_533_204_672_7;

/// A batch of diagonal Gaussians, `mean` and `std` both `[B, A]`.
#[derive(Debug)]
pub struct Gaussian {
    pub mean: Tensor,
    pub std: Tensor,
}

impl Gaussian {
    /// `mean + std * eps`, `eps ~ N(0, I)` drawn from the trainer's stream.
    pub fn sample(&self, rng: &mut TrainerRng) -> Tensor {
        let noise = rng.normal_tensor(&self.mean.size());
        &self.mean + &self.std * noise
    }

    /// Log-density of `actions` (`[B, A]`), summed over the action dimensions: `[B]`.
    pub fn log_prob(&self, actions: &Tensor) -> Tensor {
        let z = (actions - &self.mean) / &self.std;
        (z.square() * -0.5 - self.std.log() - HALF_LOG_TWO_PI).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        )
    }

    /// Differential entropy summed over the action dimensions: `[B]`,
    /// `sum_i (1/2 + log(2 pi)/2 + log std_i)`.
    pub fn entropy(&self) -> Tensor {
        (self.std.log() + 0.5 + HALF_LOG_TWO_PI).sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// `KL(old || new)` per sample, summed over actions, in rsl_rl's form (the `1e-5` guards the
/// logarithm): `sum log(sigma/sigma_old + 1e-5) + (sigma_old^2 + (mu_old - mu)^2) / (2 sigma^2) - 1/2`.
pub fn gaussian_kl(old_mu: &Tensor, old_sigma: &Tensor, mu: &Tensor, sigma: &Tensor) -> Tensor {
    ((sigma / old_sigma + 1e-5).log()
        + (old_sigma.square() + (old_mu - mu).square()) / (sigma.square() * 2.0)
        - 0.5)
        .sum_dim_intlist(-1, false, Kind::Float)
}
