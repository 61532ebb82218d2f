//! Policy export for deployment: the deterministic actor traced to TorchScript, with the
//! observation normalization folded in (its statistics become constants of the graph), loadable
//! by Python's `torch.jit.load` and by libtorch C++ (`torch::jit::load`) without this crate.
//!
//! The traced module's `forward` takes the raw (unnormalized) actor inputs in this order and
//! returns the `[B, A]` action mean:
//! - one `[B, D_g]` f32 tensor per actor observation group, in [`ExportSpec::groups`] order;
//! - with a reference stream: `[B, D_ref]` f32 reference observation, then `[B]` bool mask
//!   (rows where the mask is false are ignored, whatever they hold).
//!
//! Tracing records one path through the network: the example batch mixes rows with and without
//! a reference so the masking ops are part of the graph.

use std::path::{Path, PathBuf};

use gbc_core::vec_env::{ObservationSpec, Observations, ReferenceObservation};
use tch::{CModule, Device, Kind, Tensor};

use crate::modules::ActorCritic;
use crate::{Result, RlError};

/// What the exported module expects; written beside it as `<name>.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExportSpec {
    /// `(group name, width)` of the inputs, in argument order.
    pub groups: Vec<(String, usize)>,
    /// Width of the reference observation input; `None`: the module takes no reference.
    pub reference_dim: Option<usize>,
    pub num_actions: usize,
}

impl ExportSpec {
    /// The inputs of an actor that reads `groups` of an environment with `spec`.
    pub fn new(spec: &ObservationSpec, groups: &[String], num_actions: usize) -> Result<Self> {
        let mut g = Vec::with_capacity(groups.len());
        for name in groups {
            let d = spec.group_dim(name).ok_or_else(|| {
                RlError::config(
                    "export.groups",
                    format!("the environment has no observation group `{name}`"),
                )
            })?;
            g.push((name.clone(), d));
        }
        Ok(Self {
            groups: g,
            reference_dim: spec.reference_dim,
            num_actions,
        })
    }

    fn observations(&self, inputs: &[Tensor]) -> Observations {
        let k = self.groups.len();
        let groups = self
            .groups
            .iter()
            .zip(inputs)
            .map(|((n, _), t)| (n.clone(), t.shallow_clone()))
            .collect();
        let reference = self.reference_dim.map(|_| ReferenceObservation {
            obs: inputs[k].shallow_clone(),
            mask: inputs[k + 1].shallow_clone(),
        });
        Observations::new(groups, reference)
    }

    /// A deterministic example batch of `b` rows (half with a reference).
    pub fn example_inputs(&self, b: i64) -> Vec<Tensor> {
        let mut v: Vec<Tensor> = self
            .groups
            .iter()
            .enumerate()
            .map(|(i, (_, d))| {
                (Tensor::arange(b * *d as i64, (Kind::Float, Device::Cpu))
                    * (0.013 + 0.001 * i as f64))
                    .sin()
                    .view([b, *d as i64])
            })
            .collect();
        if let Some(r) = self.reference_dim {
            v.push(
                (Tensor::arange(b * r as i64, (Kind::Float, Device::Cpu)) * 0.029)
                    .cos()
                    .view([b, r as i64]),
            );
            v.push(
                Tensor::arange(b, (Kind::Int64, Device::Cpu))
                    .remainder(2)
                    .eq(0),
            );
        }
        v
    }
}

/// Traces `policy`'s deterministic actor into a TorchScript module. The policy's tensors stop
/// requiring gradients (TorchScript cannot hold a constant that does): export a copy loaded from
/// a checkpoint, not the network being trained.
pub fn trace_actor(policy: &dyn ActorCritic, spec: &ExportSpec) -> Result<CModule> {
    for (_, t) in policy.state_dict() {
        let _ = t.set_requires_grad(false);
    }
    let inputs = spec.example_inputs(4);
    let mut failure = None;
    let mut closure = |xs: &[Tensor]| -> Vec<Tensor> {
        match policy.act_inference(&spec.observations(xs)) {
            Ok(a) => vec![a],
            Err(e) => {
                failure = Some(e);
                vec![Tensor::zeros([1], (Kind::Float, Device::Cpu))]
            }
        }
    };
    let module =
        tch::no_grad(|| CModule::create_by_tracing("Actor", "forward", &inputs, &mut closure))
            .map_err(|e| RlError::config("export", format!("tracing the actor failed: {e}")))?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(module)
}

/// The module's output for `inputs` (what a deployment would compute).
pub fn run_module(module: &CModule, inputs: &[Tensor]) -> Result<Tensor> {
    module
        .forward_ts(inputs)
        .map_err(|e| RlError::config("export", format!("running the exported actor: {e}")))
}

/// Traces the actor and writes `path` (TorchScript) and `path.json` (the [`ExportSpec`]), both
/// atomically. Returns the JSON path.
pub fn export_torchscript(
    policy: &dyn ActorCritic,
    spec: &ExportSpec,
    path: &Path,
) -> Result<PathBuf> {
    let module = trace_actor(policy, spec)?;
    let tmp = path.with_extension("pt.tmp");
    module
        .save(&tmp)
        .map_err(|e| RlError::config("export", format!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, path).map_err(|e| RlError::io(path, e))?;
    let json_path = path.with_extension("json");
    let text =
        serde_json::to_string_pretty(spec).map_err(|e| RlError::config("export", e.to_string()))?;
    gbc_core::io::atomic_write(&json_path, text.as_bytes())?;
    Ok(json_path)
}

/// Loads an exported module (as a deployment would: no trainer types involved).
pub fn load_torchscript(path: &Path) -> Result<CModule> {
    CModule::load(path).map_err(|e| RlError::config("export", format!("{}: {e}", path.display())))
}
