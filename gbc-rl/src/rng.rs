//! The trainer's random stream: xoshiro256++ seeded through SplitMix64.
//!
//! Action noise and mini-batch permutations are drawn here rather than from libtorch's global
//! generator because tch cannot read or restore that generator's state: with our own stream the
//! full state (four words) goes into the checkpoint and a resumed run continues the exact
//! sequence. Draws do not depend on the number of torch threads.

use tch::Tensor;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrainerRng {
    s: [u64; 4],
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl TrainerRng {
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut x = seed;
        Self {
            s: [
                splitmix64(&mut x),
                splitmix64(&mut x),
                splitmix64(&mut x),
                splitmix64(&mut x),
            ],
        }
    }

    /// Restores a state written by [`TrainerRng::state`]. An all-zero state (the one fixed point
    /// of xoshiro) is rejected.
    pub fn from_state(s: [u64; 4]) -> Option<Self> {
        if s == [0; 4] { None } else { Some(Self { s }) }
    }

    pub fn state(&self) -> [u64; 4] {
        self.s
    }

    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[0]
            .wrapping_add(self.s[3])
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform integer in `[0, n)` (Lemire's multiply-shift; bias below 2^-32 for our sizes).
    pub fn below(&mut self, n: u64) -> u64 {
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }

    /// Fills `out` with standard normal samples (Box-Muller, both outputs used).
    pub fn fill_normal(&mut self, out: &mut [f32]) {
        let mut chunks = out.chunks_exact_mut(2);
        for pair in &mut chunks {
            let (a, b) = self.normal_pair();
            pair[0] = a as f32;
            pair[1] = b as f32;
        }
        if let [last] = chunks.into_remainder() {
            *last = self.normal_pair().0 as f32;
        }
    }

    fn normal_pair(&mut self) -> (f64, f64) {
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let r = (-2.0 * (1.0 - self.uniform()).ln()).sqrt();
        let theta = std::f64::consts::TAU * self.uniform();
        (r * theta.cos(), r * theta.sin())
    }

    /// A `[shape]` f32 tensor of standard normal samples.
    pub fn normal_tensor(&mut self, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        let mut v = vec![0f32; n.max(0) as usize];
        self.fill_normal(&mut v);
        Tensor::from_slice(&v).reshape(shape)
    }

    /// A `[shape]` f32 tensor uniform in `[lo, hi)`.
    pub fn uniform_tensor(&mut self, shape: &[i64], lo: f64, hi: f64) -> Tensor {
        let n: i64 = shape.iter().product();
        let v: Vec<f32> = (0..n.max(0))
            .map(|_| (lo + (hi - lo) * self.uniform()) as f32)
            .collect();
        Tensor::from_slice(&v).reshape(shape)
    }

    /// A uniformly random permutation of `0..n` (Fisher-Yates) as an int64 tensor.
    pub fn permutation(&mut self, n: usize) -> Tensor {
        let mut idx: Vec<i64> = (0..n as i64).collect();
        for i in (1..n).rev() {
            let j = self.below(i as u64 + 1) as usize;
            idx.swap(i, j);
        }
        Tensor::from_slice(&idx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_moments_and_permutation() {
        let mut rng = TrainerRng::seed_from_u64(7);
        let mut v = vec![0f32; 200_000];
        rng.fill_normal(&mut v);
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        // Standard errors: 1/sqrt(n) ~ 0.0022 for the mean, sqrt(2/n) ~ 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "var {var}");

        let p: Vec<i64> = Vec::try_from(rng.permutation(1000)).unwrap();
        let mut sorted = p.clone();
        sorted.sort();
        assert_eq!(sorted, (0..1000).collect::<Vec<i64>>());
        assert_ne!(p, sorted);
    }

    #[test]
    fn state_round_trip_continues_the_stream() {
        let mut a = TrainerRng::seed_from_u64(1);
        a.next_u64();
        let mut b = TrainerRng::from_state(a.state()).unwrap();
        assert_eq!(a.next_u64(), b.next_u64());
        assert!(TrainerRng::from_state([0; 4]).is_none());
    }
}
