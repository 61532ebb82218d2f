//! The cyclic subsequence of a clip (paper III-A.3): the longest `(i, j)` with
//! `j - i >= min_fraction * n` and `||q_i - q_j|| <= eps`, so frames `[i, j)` loop seamlessly.
//!
//! kiddo's KD-tree needs a compile-time dimension, so frames are indexed by their
//! [`KD_DIMS`] highest-variance coordinates. A coordinate subset is an orthogonal projection,
//! which never lengthens a distance: the radius query in the projection returns every true
//! match (plus some extra), and each candidate is confirmed with the full distance. Search runs
//! over `i` ascending and stops as soon as no remaining `i` can beat the best span; per `i` only
//! candidates beyond the best span found so far are checked.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};

/// Dimensions of the KD-tree index.
pub const KD_DIMS: usize = 8;

/// Settings of [`find_cycle`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CycleConfig {
    pub enabled: bool,
    /// Largest distance between the first and last frame (joint space, rad).
    pub eps: f32,
    /// Shortest cycle as a fraction of the clip length.
    pub min_fraction: f32,
}

impl Default for CycleConfig {
    fn default() -> Self {
        CycleConfig {
            enabled: true,
            eps: 0.15,
            min_fraction: 0.2,
        }
    }
}

/// The longest cycle `[i, j]` of `n x width` frame-major features, or `None`. Ties (equal span)
/// go to the earliest `i`.
pub fn find_cycle(x: &[f32], width: usize, cfg: &CycleConfig) -> Option<[usize; 2]> {
    let n = x.len().checked_div(width)?;
    if n < 2 || !cfg.enabled || cfg.eps.is_nan() || cfg.eps < 0.0 {
        return None;
    }
    let min_len = ((cfg.min_fraction.max(0.0) * n as f32).ceil() as usize).max(1);
    if min_len >= n {
        return None;
    }
    let frame = |t: usize| &x[t * width..(t + 1) * width];
    let dims = top_variance_dims(x, width, n);
    let points: Vec<[f32; KD_DIMS]> = (0..n)
        .map(|t| {
            let f = frame(t);
            std::array::from_fn(|k| dims.get(k).map_or(0.0, |&d| f[d]))
        })
        .collect();
    let tree: ImmutableKdTree<f32, KD_DIMS> = ImmutableKdTree::new_from_slice(&points).ok()?;
    let eps2 = cfg.eps * cfg.eps;
    let mut best: Option<[usize; 2]> = None;
    for (i, point) in points.iter().enumerate() {
        let need = best.map_or(min_len, |[a, b]| (b - a + 1).max(min_len));
        // Early termination: the longest span left for this and every later i is n - 1 - i.
        if i + need > n - 1 {
            break;
        }
        let hits = tree
            .query(point)
            .within::<SquaredEuclidean<f32>>(eps2)
            .unsorted()
            .execute();
        let mut top = None;
        for h in hits {
            let j = h.item as usize;
            // Pruning: only spans that beat the best so far matter.
            if j < i + need || top.is_some_and(|t| j <= t) {
                continue;
            }
            let d2: f32 = frame(i)
                .iter()
                .zip(frame(j))
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            if d2 <= eps2 {
                top = Some(j);
            }
        }
        if let Some(j) = top {
            best = Some([i, j]);
        }
    }
    best
}

/// Indices of the (up to) [`KD_DIMS`] coordinates with the largest variance.
fn top_variance_dims(x: &[f32], width: usize, n: usize) -> Vec<usize> {
    let mut var: Vec<(f64, usize)> = (0..width)
        .map(|c| {
            let mean = (0..n).map(|t| x[t * width + c] as f64).sum::<f64>() / n as f64;
            let v = (0..n)
                .map(|t| (x[t * width + c] as f64 - mean).powi(2))
                .sum::<f64>();
            (v, c)
        })
        .collect();
    var.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    var.into_iter().take(KD_DIMS).map(|(_, c)| c).collect()
}

/// The brute-force answer of [`find_cycle`] (for tests and checks): every pair.
pub fn find_cycle_brute_force(x: &[f32], width: usize, cfg: &CycleConfig) -> Option<[usize; 2]> {
    let n = x.len().checked_div(width)?;
    if n < 2 || !cfg.enabled {
        return None;
    }
    let min_len = ((cfg.min_fraction.max(0.0) * n as f32).ceil() as usize).max(1);
    let mut best: Option<[usize; 2]> = None;
    for i in 0..n {
        for j in (i + min_len)..n {
            let d2: f32 = (0..width)
                .map(|c| (x[i * width + c] - x[j * width + c]).powi(2))
                .sum();
            let longer = best.is_none_or(|[a, b]| j - i > b - a);
            if d2 <= cfg.eps * cfg.eps && longer {
                best = Some([i, j]);
            }
        }
    }
    best
}
