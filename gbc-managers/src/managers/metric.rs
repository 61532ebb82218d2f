//! MetricManager: evaluation quantities computed like reward terms but never rewarded, e.g. the
//! paper's tracking indices `exp(-||x - x_ref||^2 / sigma^2)` with a fixed `sigma = 0.4`
//! (Table VII), which the training rewards cannot serve as once a curriculum moves their
//! kernel width.
//!
//! Each step a metric's value is averaged over the envs of its `envs` setting (by default
//! those that have a reference this step; every env when the task has no reference stream)
//! and logged as `Metrics/{name}`.

use gbc_core::Result;

use crate::config::{MetricCfg, MetricEnvs};
use crate::registry::Registry;
use crate::term::{BuildCtx, RewardTerm, TermCtx};

pub struct MetricManager {
    names: Vec<String>,
    terms: Vec<Box<dyn RewardTerm>>,
    envs: Vec<MetricEnvs>,
    scratch: Vec<f32>,
    /// This step's mean per metric (NaN when no env had a reference).
    values: Vec<(String, f32)>,
}

impl MetricManager {
    pub fn build(
        cfgs: &[MetricCfg],
        registry: &Registry<dyn RewardTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let (mut names, mut terms, mut envs) = (Vec::new(), Vec::new(), Vec::new());
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("metrics[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.term.clone());
            if names.contains(&name) {
                return Err(b.error("name", format!("duplicate metric name `{name}`")));
            }
            terms.push(registry.build(&c.term, &c.params, b)?);
            names.push(name);
            envs.push(c.envs);
        }
        Ok(MetricManager {
            values: names.iter().map(|n| (n.clone(), f32::NAN)).collect(),
            names,
            terms,
            envs,
            scratch: vec![0.0; b.num_envs],
        })
    }

    pub fn compute(&mut self, ctx: &TermCtx, has_reference_stream: bool) {
        let mask = &ctx.env.reference.mask;
        for (t, term) in self.terms.iter_mut().enumerate() {
            term.compute(ctx, &mut self.scratch);
            let (mut sum, mut k) = (0.0f64, 0usize);
            let over = self.envs[t];
            for (e, &v) in self.scratch.iter().enumerate() {
                let has = mask.get(e).copied().unwrap_or(false);
                if over.includes(has, has_reference_stream) && v.is_finite() {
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

/// Exact resume: the last values and each term's own state.
impl gbc_core::snapshot::Stateful for MetricManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("values", &self.values);
        for (n, t) in self.names.iter().zip(&self.terms) {
            t.snapshot(&mut w.scope(&format!("term.{n}")));
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        r.get("values", &mut self.values)?;
        for (n, t) in self.names.iter().zip(self.terms.iter_mut()) {
            t.restore(&mut r.scope(&format!("term.{n}")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, table};

    #[test]
    fn metrics_average_over_their_envs() {
        let mut fx = Fixture::new(2, 2, 3);
        // Command errors: 1 m/s for env 0 (has a reference), 3 m/s for env 1 (none).
        fx.env.commands.vel = vec![1.0, 0.0, 0.0, 3.0, 0.0, 0.0];
        fx.comps.root.lin_vel_b = vec![0.0; 6];
        fx.env.reference.mask = vec![true, false];
        let mut reg = crate::registry::Registry::<dyn RewardTerm>::new("reward");
        crate::mdp::rewards::register(&mut reg);
        let cfg = |envs: MetricEnvs| MetricCfg {
            term: "lin_vel_xy_command_error".into(),
            name: Some(format!("{envs:?}")),
            params: table(""),
            envs,
        };
        let cfgs = [
            cfg(MetricEnvs::Reference),
            cfg(MetricEnvs::NoReference),
            cfg(MetricEnvs::All),
        ];
        let mut m = MetricManager::build(&cfgs, &reg, &mut fx.build()).unwrap();
        m.compute(&fx.ctx(), true);
        let v: Vec<f32> = m.values().iter().map(|(_, v)| *v).collect();
        assert_eq!(v, [1.0, 3.0, 2.0]);
        // Without a reference stream the default covers every env; `no_reference` none.
        m.compute(&fx.ctx(), false);
        assert_eq!(m.values()[0].1, 2.0);
        assert!(m.values()[1].1.is_nan());
    }
}
