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

/// Exact resume: the key (shared by every stream) and each stream's word position.
impl gbc_core::snapshot::Stateful for EnvRngs {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        let key = self.rngs.first().map(|r| r.get_seed()).unwrap_or([0; 32]);
        w.bytes("key", &key);
        let pos: Vec<u64> = self
            .rngs
            .iter()
            .flat_map(|r| {
                let p = r.get_word_pos();
                [(p >> 64) as u64, p as u64]
            })
            .collect();
        w.u64s("word_pos", &pos);
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        let key: [u8; 32] = r
            .bytes("key", Some(32))?
            .try_into()
            .map_err(|_| r.error("key", "32 bytes expected"))?;
        let pos = r.u64s("word_pos", Some(2 * self.rngs.len()))?;
        for (i, (rng, p)) in self.rngs.iter_mut().zip(pos.chunks_exact(2)).enumerate() {
            let mut fresh = ChaCha8Rng::from_seed(key);
            fresh.set_stream(i as u64);
            fresh.set_word_pos(((p[0] as u128) << 64) | p[1] as u128);
            *rng = fresh;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restored_stream_draws_what_the_original_draws_next() {
        use gbc_core::snapshot::{Snapshot, Stateful};
        let mut a = EnvRngs::new(3, 7, "events");
        for e in 0..3 {
            for _ in 0..=e {
                a.gaussian(e, 0.0, 1.0);
            }
        }
        let mut snap = Snapshot::new();
        a.save_state(&mut snap.writer("rng"));
        let mut b = EnvRngs::new(3, 99, "other");
        b.load_state(&mut snap.reader("rng")).unwrap();
        snap.finish().unwrap();
        for e in 0..3 {
            for _ in 0..5 {
                assert_eq!(
                    a.uniform(e, 0.0, 1.0).to_bits(),
                    b.uniform(e, 0.0, 1.0).to_bits()
                );
            }
        }
    }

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
