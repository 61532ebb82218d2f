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
}

impl Default for OptimizeConfig {
    fn default() -> Self {
        Self {
            iterations: 300,
            lr: 0.05,
            batch: 2048,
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
    let mut out = vec![];
    let mut start = 0;
    while start < n {
        let len = cfg.batch.min(n - start);
        let target = set.target.narrow(0, start, len);
        let vs = nn::VarStore::new(Device::Cpu);
        let init_q = match init {
            Some(q) => q.narrow(0, start, len).to_kind(Kind::Float),
            None => q0.expand([len, dof], false).contiguous(),
        };
        let q = vs.root().var_copy("q", &init_q);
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
                losses.dist(robot, &q, &target)? * weights.dist + losses.limit(&q) * weights.limit;
            opt.zero_grad();
            loss.backward();
            opt.step();
        }
        out.push(q.detach());
        start += len;
    }
    Ok(Tensor::cat(&out, 0))
}
