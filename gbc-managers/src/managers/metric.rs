//! MetricManager: evaluation quantities computed like reward terms but never rewarded, e.g. the
//! paper's tracking indices `exp(-||x - x_ref||^2 / sigma^2)` with a fixed `sigma = 0.4`
//! (Table VII), which the training rewards cannot serve as once a curriculum moves their
//! kernel width.
//!
//! Each step a metric's value is averaged over the envs that have a reference this step
//! (over every env when the task has no reference stream) and logged as `Metrics/{name}`.

use gbc_core::Result;

use crate::config::TermCfg;
use crate::registry::Registry;
use crate::term::{BuildCtx, RewardTerm, TermCtx};

pub struct MetricManager {
    names: Vec<String>,
    terms: Vec<Box<dyn RewardTerm>>,
    scratch: Vec<f32>,
    /// This step's mean per metric (NaN when no env had a reference).
    values: Vec<(String, f32)>,
}

impl MetricManager {
    pub fn build(
        cfgs: &[TermCfg],
        registry: &Registry<dyn RewardTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let (mut names, mut terms) = (Vec::new(), Vec::new());
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("metrics[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.term.clone());
            if names.contains(&name) {
                return Err(b.error("name", format!("duplicate metric name `{name}`")));
            }
            terms.push(registry.build(&c.term, &c.params, b)?);
            names.push(name);
        }
        Ok(MetricManager {
            values: names.iter().map(|n| (n.clone(), f32::NAN)).collect(),
            names,
            terms,
            scratch: vec![0.0; b.num_envs],
        })
    }

    pub fn compute(&mut self, ctx: &TermCtx, has_reference_stream: bool) {
        let mask = &ctx.env.reference.mask;
        for (t, term) in self.terms.iter_mut().enumerate() {
            term.compute(ctx, &mut self.scratch);
            let (mut sum, mut k) = (0.0f64, 0usize);
            for (e, &v) in self.scratch.iter().enumerate() {
                if (!has_reference_stream || mask.get(e).copied().unwrap_or(false)) && v.is_finite()
                {
                    sum += v as f64;
                    k += 1;
                }
            }
            self.values[t].1 = if k > 0 {
                (sum / k as f64) as f32
            } else {
                f32::NAN
            };
        }
    }

    pub fn reset(&mut self, env_ids: &[usize]) {
        for t in &mut self.terms {
            t.reset(env_ids);
        }
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// This step's `(name, mean)` per metric.
    pub fn values(&self) -> &[(String, f32)] {
        &self.values
    }
}
