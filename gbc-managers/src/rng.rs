//! Seeded per-environment random streams.
//!
//! Every randomized manager or term owns one [`EnvRngs`]: a ChaCha8 generator per environment,
//! all with the same key (derived from the run seed and a per-owner salt) and stream number =
//! environment index. Env `i` therefore draws the same numbers whatever other envs reset with
//! it, in whatever order or on however many threads they are processed.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One random stream per environment.
#[derive(Clone, Debug)]
pub struct EnvRngs {
    rngs: Vec<ChaCha8Rng>,
}

/// Mixes a run seed with a salt naming the owner (splitmix64 finalizer), so two owners with the
/// same run seed draw independent numbers.
pub fn derive_seed(seed: u64, salt: &str) -> u64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for b in salt.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3);
    }
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^ (h >> 31)
}

impl EnvRngs {
    pub fn new(num_envs: usize, seed: u64, salt: &str) -> Self {
        let key = derive_seed(seed, salt);
        let rngs = (0..num_envs)
            .map(|i| {
                let mut r = ChaCha8Rng::seed_from_u64(key);
                r.set_stream(i as u64);
                r
            })
            .collect();
        EnvRngs { rngs }
    }

    pub fn len(&self) -> usize {
        self.rngs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rngs.is_empty()
    }

    /// Uniform in `[lo, hi)` (`lo` when `lo == hi`; never panics).
    #[inline]
    pub fn uniform(&mut self, env: usize, lo: f32, hi: f32) -> f32 {
        let u: f32 = self.rngs[env].random();
        lo + (hi - lo) * u
    }

    /// Normal `N(mean, std^2)` by Box-Muller.
    #[inline]
    pub fn gaussian(&mut self, env: usize, mean: f32, std: f32) -> f32 {
        let r = &mut self.rngs[env];
        // 1 - u is in (0, 1], so the log is finite.
        let u1: f32 = 1.0 - r.random::<f32>();
        let u2: f32 = r.random();
        let z = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
        mean + std * z
    }

    /// True with probability `p`.
    #[inline]
    pub fn bernoulli(&mut self, env: usize, p: f32) -> bool {
        self.rngs[env].random::<f32>() < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_per_env_and_reproducible() {
        let mut a = EnvRngs::new(4, 7, "x");
        let mut b = EnvRngs::new(4, 7, "x");
        // Drawing env 3 first in `b` does not change env 1's numbers.
        let b3 = b.uniform(3, 0.0, 1.0);
        let a1 = a.uniform(1, 0.0, 1.0);
        let b1 = b.uniform(1, 0.0, 1.0);
        assert_eq!(a1, b1);
        assert_eq!(a.uniform(3, 0.0, 1.0), b3);
        assert_ne!(a1, b3);
        let mut c = EnvRngs::new(4, 7, "y");
        assert_ne!(c.uniform(1, 0.0, 1.0), a1);
        // Degenerate range.
        assert_eq!(a.uniform(0, 2.5, 2.5), 2.5);
    }

    #[test]
    fn gaussian_moments() {
        let mut r = EnvRngs::new(1, 1, "g");
        let n = 20000;
        let xs: Vec<f32> = (0..n).map(|_| r.gaussian(0, 1.0, 2.0)).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n as f32;
        assert!((mean - 1.0).abs() < 0.05, "{mean}");
        assert!((var.sqrt() - 2.0).abs() < 0.05, "{var}");
    }
}
