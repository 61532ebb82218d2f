//! Low-pass filters of the post-processing: the offline zero-phase Butterworth (designed here by
//! the bilinear transform, applied forward and backward with edge padding) and the causal 2:6:2
//! moving average of the streaming path.

use serde::{Deserialize, Serialize};

/// A digital IIR filter `a[0] y[t] = sum b[k] x[t-k] - sum_{k>0} a[k] y[t-k]`, `a[0] = 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Iir {
    pub b: Vec<f64>,
    pub a: Vec<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct C(f64, f64);

impl C {
    fn add(self, o: C) -> C {
        C(self.0 + o.0, self.1 + o.1)
    }
    fn sub(self, o: C) -> C {
        C(self.0 - o.0, self.1 - o.1)
    }
    fn mul(self, o: C) -> C {
        C(self.0 * o.0 - self.1 * o.1, self.0 * o.1 + self.1 * o.0)
    }
    fn div(self, o: C) -> C {
        let d = o.0 * o.0 + o.1 * o.1;
        C(
            (self.0 * o.0 + self.1 * o.1) / d,
            (self.1 * o.0 - self.0 * o.1) / d,
        )
    }
}

/// Coefficients of `prod (z - r_k)` in descending powers (`[1, c1, c2, ...]`).
fn poly(roots: &[C]) -> Vec<C> {
    let mut p = vec![C(1.0, 0.0)];
    for r in roots {
        let mut next = vec![C(0.0, 0.0); p.len() + 1];
        for (i, c) in p.iter().enumerate() {
            next[i] = next[i].add(*c);
            next[i + 1] = next[i + 1].sub(c.mul(*r));
        }
        p = next;
    }
    p
}

impl Iir {
    /// Butterworth low-pass of `order` with its -3 dB point at `cutoff_hz` for sampling rate
    /// `fs`: the analog prototype's poles on a circle of radius `2 fs tan(pi fc / fs)`
    /// (pre-warped so the cut-off lands exactly), mapped by the bilinear transform
    /// `z = (2 fs + s) / (2 fs - s)`, `order` zeros at `z = -1`, unit gain at DC.
    pub fn butterworth_lowpass(order: usize, cutoff_hz: f64, fs: f64) -> Option<Iir> {
        Self::butterworth_warped(order, cutoff_hz, fs, 1.0)
    }

    /// `radius_scale` multiplies the pre-warped analog cut-off (1 for the plain design).
    fn butterworth_warped(order: usize, fc: f64, fs: f64, radius_scale: f64) -> Option<Iir> {
        if order == 0 || !(fs > 0.0 && fc > 0.0 && fc < 0.5 * fs) {
            return None;
        }
        let wc = 2.0 * fs * (std::f64::consts::PI * fc / fs).tan() * radius_scale;
        let k2 = 2.0 * fs;
        let n = order as f64;
        let poles: Vec<C> = (0..order)
            .map(|k| {
                let th = std::f64::consts::PI * (2.0 * k as f64 + n + 1.0) / (2.0 * n);
                let s = C(wc * th.cos(), wc * th.sin());
                C(k2, 0.0).add(s).div(C(k2, 0.0).sub(s))
            })
            .collect();
        let a: Vec<f64> = poly(&poles).iter().map(|c| c.0).collect();
        let b0: Vec<f64> = poly(&vec![C(-1.0, 0.0); order])
            .iter()
            .map(|c| c.0)
            .collect();
        let gain = a.iter().sum::<f64>() / b0.iter().sum::<f64>();
        Some(Iir {
            b: b0.iter().map(|v| v * gain).collect(),
            a,
        })
    }

    /// Butterworth low-pass whose **forward-backward** (zero-phase) response is -3 dB at
    /// `cutoff_hz`: the double pass squares the magnitude, so the analog cut-off is widened by
    /// `(sqrt 2 - 1)^(-1 / 2 order)` before the bilinear transform.
    pub fn butterworth_lowpass_zero_phase(order: usize, cutoff_hz: f64, fs: f64) -> Option<Iir> {
        let scale = (2f64.sqrt() - 1.0).powf(-1.0 / (2.0 * order.max(1) as f64));
        Self::butterworth_warped(order, cutoff_hz, fs, scale)
    }

    /// Magnitude of the frequency response at `f_hz`.
    pub fn gain(&self, f_hz: f64, fs: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * f_hz / fs;
        let eval = |c: &[f64]| {
            c.iter().enumerate().fold(C(0.0, 0.0), |acc, (k, v)| {
                let a = -w * k as f64;
                acc.add(C(v * a.cos(), v * a.sin()))
            })
        };
        let h = eval(&self.b).div(eval(&self.a));
        (h.0 * h.0 + h.1 * h.1).sqrt()
    }

    fn order(&self) -> usize {
        self.a.len().max(self.b.len()) - 1
    }

    /// Steady-state internal state (transposed direct form II) for a constant input of 1:
    /// starting there makes a constant signal pass without a transient.
    fn steady_state(&self) -> Vec<f64> {
        let n = self.order();
        let at = |c: &[f64], k: usize| c.get(k).copied().unwrap_or(0.0);
        let dc = self.b.iter().sum::<f64>() / self.a.iter().sum::<f64>();
        let mut z = vec![0.0; n];
        let mut acc = 0.0;
        for k in (0..n).rev() {
            acc += at(&self.b, k + 1) - at(&self.a, k + 1) * dc;
            z[k] = acc;
        }
        z
    }

    /// Filters `x` in place, starting from state `z0 * x[0]`.
    fn run(&self, x: &mut [f64], z0: &[f64]) {
        let n = self.order();
        let at = |c: &[f64], k: usize| c.get(k).copied().unwrap_or(0.0);
        let Some(&first) = x.first() else { return };
        let mut z: Vec<f64> = z0.iter().map(|v| v * first).collect();
        for v in x.iter_mut() {
            let xin = *v;
            let y = at(&self.b, 0) * xin + z.first().copied().unwrap_or(0.0);
            for k in 0..n {
                let next = if k + 1 < n { z[k + 1] } else { 0.0 };
                z[k] = at(&self.b, k + 1) * xin - at(&self.a, k + 1) * y + next;
            }
            *v = y;
        }
    }

    /// Edge padding of [`Iir::filtfilt`]: `3 (order + 1)` frames per side.
    pub fn padlen(&self) -> usize {
        3 * (self.order() + 1)
    }

    /// Zero-phase filtering of one channel: odd extension of `padlen` frames at both ends
    /// (so the filter starts on the signal's local trend, not a step), forward pass, backward
    /// pass, padding removed. Needs more than `padlen` frames.
    pub fn filtfilt(&self, x: &[f32]) -> Option<Vec<f32>> {
        let n = x.len();
        let p = self.padlen();
        if n <= p {
            return None;
        }
        let (x0, xn) = (x[0] as f64, x[n - 1] as f64);
        let mut e = Vec::with_capacity(n + 2 * p);
        e.extend((1..=p).rev().map(|i| 2.0 * x0 - x[i] as f64));
        e.extend(x.iter().map(|&v| v as f64));
        e.extend((1..=p).map(|i| 2.0 * xn - x[n - 1 - i] as f64));
        let z0 = self.steady_state();
        self.run(&mut e, &z0);
        e.reverse();
        self.run(&mut e, &z0);
        e.reverse();
        Some(e[p..p + n].iter().map(|&v| v as f32).collect())
    }

    /// [`Iir::filtfilt`] over every channel of `n x width` frame-major data.
    pub fn filtfilt_channels(&self, x: &[f32], width: usize) -> Option<Vec<f32>> {
        let n = x.len().checked_div(width)?;
        let mut out = vec![0.0f32; x.len()];
        let mut col = vec![0.0f32; n];
        for c in 0..width {
            for t in 0..n {
                col[t] = x[t * width + c];
            }
            let f = self.filtfilt(&col)?;
            for t in 0..n {
                out[t * width + c] = f[t];
            }
        }
        Some(out)
    }
}

/// The offline low-pass settings (paper: order 2, cut-off 0.1 f_tgt).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ButterworthConfig {
    pub enabled: bool,
    pub order: usize,
    /// Cut-off as a fraction of the target frame rate.
    pub cutoff_ratio: f64,
    /// Put the -3 dB point of the zero-phase (double-pass) response at the cut-off, rather than
    /// that of one pass (which the double pass pushes to -6 dB).
    pub zero_phase_cutoff: bool,
}

impl Default for ButterworthConfig {
    fn default() -> Self {
        ButterworthConfig {
            enabled: true,
            order: 2,
            cutoff_ratio: 0.1,
            zero_phase_cutoff: true,
        }
    }
}

impl ButterworthConfig {
    /// The designed filter for sampling rate `fs`, `None` when disabled or the cut-off is not
    /// below Nyquist.
    pub fn design(&self, fs: f64) -> Option<Iir> {
        if !self.enabled {
            return None;
        }
        let fc = self.cutoff_ratio * fs;
        if self.zero_phase_cutoff {
            Iir::butterworth_lowpass_zero_phase(self.order, fc, fs)
        } else {
            Iir::butterworth_lowpass(self.order, fc, fs)
        }
    }
}

/// Weights of the causal moving average: current frame, previous, the one before.
pub const MA_262: [f32; 3] = [0.2, 0.6, 0.2];

/// The causal 2:6:2 moving average for streaming: `y[t] = 0.2 x[t] + 0.6 x[t-1] + 0.2 x[t-2]`
/// (a one-frame delay, no look-ahead). Before two frames have been seen the missing history is
/// the first frame, so a constant stream passes unchanged from the start.
#[derive(Clone, Debug, Default)]
pub struct MovingAverage262 {
    prev: Vec<f32>,
    prev2: Vec<f32>,
    seen: usize,
}

impl MovingAverage262 {
    pub fn new() -> Self {
        Self::default()
    }

    /// Filters one frame (any width; the width must stay the same) into `out`.
    pub fn push_into(&mut self, x: &[f32], out: &mut Vec<f32>) {
        if self.seen == 0 || self.prev.len() != x.len() {
            self.prev = x.to_vec();
            self.prev2 = x.to_vec();
            self.seen = 0;
        }
        out.clear();
        out.extend(
            x.iter()
                .zip(&self.prev)
                .zip(&self.prev2)
                .map(|((a, b), c)| MA_262[0] * a + MA_262[1] * b + MA_262[2] * c),
        );
        std::mem::swap(&mut self.prev2, &mut self.prev);
        self.prev.copy_from_slice(x);
        self.seen += 1;
    }

    pub fn push(&mut self, x: &[f32]) -> Vec<f32> {
        let mut out = Vec::with_capacity(x.len());
        self.push_into(x, &mut out);
        out
    }

    pub fn reset(&mut self) {
        self.seen = 0;
    }
}

/// The causal 2:6:2 filter over a whole `n x width` sequence (what streaming would emit).
pub fn moving_average_262(x: &[f32], width: usize) -> Vec<f32> {
    let mut f = MovingAverage262::new();
    let mut out = Vec::with_capacity(x.len());
    let mut row = Vec::with_capacity(width);
    for frame in x.chunks_exact(width.max(1)) {
        f.push_into(frame, &mut row);
        out.extend_from_slice(&row);
    }
    out
}
