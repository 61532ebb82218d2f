//! Optimisation-based IK: per-frame gradient descent on the joint positions through the same
//! differentiable FK and the same `L_dist + L_limit` as the network (no network, no smoothness
//! or symmetry terms).
//!
//! It is the floor of what any `f` can reach under the mapping table and the calibration (the
//! network's error is measured against it), and the shape of the optimisation retargeters this
//! field compares against (GMR and friends solve one such problem per frame).

use gbc_core::robot::description::Robot;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use super::dataset::PoseSet;
use super::losses::{IkLosses, LossWeights};
use super::train::cosine_decay;
use crate::error::{Result, RetargetError};

/// Settings of the per-frame solve.
#[derive(Clone, Debug)]
pub struct OptimizeConfig {
    pub iterations: usize,
    pub lr: f64,
    /// Frames solved together (independent problems, one batched FK).
    pub batch: i64,
    /// Threads solving batches at once, one intra-op thread each. The batches are the same
    /// whatever the count, so is the answer.
    pub threads: usize,
}

impl Default for OptimizeConfig {
    fn default() -> Self {
        Self {
            iterations: 300,
            lr: 0.05,
            batch: 2048,
            threads: 1,
        }
    }
}

/// Joint positions `[N, dof]` minimising `w_dist L_dist + w_limit L_limit` frame by frame,
/// started from `init` (`[N, dof]`, e.g. the network's answer) or from the default pose.
pub fn optimize(
    robot: &Robot,
    losses: &IkLosses,
    weights: &LossWeights,
    set: &PoseSet,
    init: Option<&Tensor>,
    cfg: &OptimizeConfig,
) -> Result<Tensor> {
    let n = set.len();
    let dof = robot.model.num_dofs() as i64;
    let q0: Vec<f32> = robot.resolved.q0.iter().map(|&v| v as f32).collect();
    let q0 = Tensor::from_slice(&q0).view([1, dof]);
    // The batches, each an independent problem: (targets, start).
    let mut batches = vec![];
    let mut start = 0;
    while start < n {
        let len = cfg.batch.min(n - start);
        let init_q = match init {
            Some(q) => q.narrow(0, start, len).to_kind(Kind::Float).contiguous(),
            None => q0.expand([len, dof], false).contiguous(),
        };
        batches.push((set.target.narrow(0, start, len).contiguous(), init_q));
        start += len;
    }
    let workers = cfg.threads.clamp(1, batches.len().max(1));
    if workers == 1 {
        let out = batches
            .iter()
            .map(|(t, q)| solve(robot, losses, weights, t, q, cfg))
            .collect::<Result<Vec<_>>>()?;
        return Ok(Tensor::cat(&out, 0));
    }
    // Worker `w` takes batches w, w + workers, ...; each has its own loss tensors (a tensor
    // may move between threads, not be shared by them).
    let mut shares: Vec<Vec<(usize, Tensor, Tensor)>> = (0..workers).map(|_| vec![]).collect();
    for (i, (t, q)) in batches.into_iter().enumerate() {
        shares[i % workers].push((i, t, q));
    }
    let prev = tch::get_num_threads();
    let parts: Vec<Joined<Tensor>> = std::thread::scope(|s| {
        let handles: Vec<_> = shares
            .into_iter()
            .map(|share| {
                s.spawn(move || -> Result<Vec<(usize, Tensor)>> {
                    // OpenMP's thread count is per thread: a new one would start teams
                    // of every core.
                    tch::set_num_threads(1);
                    let losses = IkLosses::new(robot, Device::Cpu)?;
                    share
                        .into_iter()
                        .map(|(i, t, q)| Ok((i, solve(robot, &losses, weights, &t, &q, cfg)?)))
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join()).collect()
    });
    tch::set_num_threads(prev);
    let out = gather(
        vec![],
        parts,
        "<IK optimisation>".into(),
        "worker thread",
        "a worker thread panicked",
    )?;
    Ok(Tensor::cat(&out, 0))
}

/// What a worker thread hands back: its results, each with its index, or its panic.
pub(crate) type Joined<T> = std::thread::Result<Result<Vec<(usize, T)>>>;

/// `own` and the workers' indexed results in index order; a worker's panic becomes an
/// `Invalid` error at `path` / `field`, a worker's error is passed on.
pub(crate) fn gather<T>(
    mut own: Vec<(usize, T)>,
    parts: Vec<Joined<T>>,
    path: std::path::PathBuf,
    field: &str,
    msg: &str,
) -> Result<Vec<T>> {
    for p in parts {
        match p {
            Ok(r) => own.extend(r?),
            Err(_) => {
                return Err(RetargetError::Invalid {
                    path,
                    field: field.into(),
                    msg: msg.into(),
                });
            }
        }
    }
    own.sort_by_key(|(i, _)| *i);
    Ok(own.into_iter().map(|(_, r)| r).collect())
}

/// One batch: Adam from `init_q` on the frames' independent problems.
fn solve(
    robot: &Robot,
    losses: &IkLosses,
    weights: &LossWeights,
    target: &Tensor,
    init_q: &Tensor,
    cfg: &OptimizeConfig,
) -> Result<Tensor> {
    let vs = nn::VarStore::new(Device::Cpu);
    let q = vs.root().var_copy("q", init_q);
    let mut opt = nn::Adam::default()
        .build(&vs, cfg.lr)
        .map_err(RetargetError::Tch)?;
    for it in 0..cfg.iterations {
        // Cosine decay to 5 %: big steps to find the basin, small ones to settle in it.
        opt.set_lr(cosine_decay(
            cfg.lr,
            it as f64 / cfg.iterations.max(1) as f64,
        ));
        // Adam scales each element by its own moments, so the frames stay independent
        // problems under a batch-mean loss.
        let loss =
            losses.dist(robot, &q, target)? * weights.dist + losses.limit(&q) * weights.limit;
        opt.zero_grad();
        loss.backward();
        opt.step();
    }
    Ok(q.detach())
}
