//! TerminationManager: `terminated` (true terminal state) vs `truncated` (time-out) per env.
//!
//! A world the physics flagged invalid (`Components::invalid`) is always terminated, so an
//! exploded simulation ends its episode instead of feeding garbage to the trainer.

use gbc_core::Result;

use crate::components::EnvState;
use crate::config::TermCfg;
use crate::registry::Registry;
use crate::term::{BuildCtx, TermCtx, TerminationTerm};

pub struct TerminationManager {
    names: Vec<String>,
    terms: Vec<Box<dyn TerminationTerm>>,
    time_out: Vec<bool>,
    num_envs: usize,
    /// `[T, N]` each term's result this step.
    values: Vec<bool>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    /// `(name, count)` over the envs of the last reset (`Episode_Termination/{name}`); the last
    /// entry is `invalid_state`.
    episode_counts: Vec<(String, f32)>,
    invalid: Vec<bool>,
}

impl TerminationManager {
    pub fn build(
        cfgs: &[TermCfg],
        registry: &Registry<dyn TerminationTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let n = b.num_envs;
        let (mut names, mut terms, mut time_out) = (vec![], vec![], vec![]);
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("terminations[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.term.clone());
            if names.contains(&name) {
                return Err(b.error("name", format!("duplicate termination name `{name}`")));
            }
            let term = registry.build(&c.term, &c.params, b)?;
            time_out.push(term.is_time_out());
            terms.push(term);
            names.push(name);
        }
        let mut episode_counts: Vec<(String, f32)> =
            names.iter().map(|n| (n.clone(), 0.0)).collect();
        episode_counts.push(("invalid_state".to_string(), 0.0));
        Ok(TerminationManager {
            values: vec![false; names.len() * n],
            names,
            terms,
            time_out,
            num_envs: n,
            terminated: vec![false; n],
            truncated: vec![false; n],
            episode_counts,
            invalid: vec![false; n],
        })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Evaluates every term; results in [`Self::terminated`] / [`Self::truncated`].
    pub fn compute(&mut self, ctx: &TermCtx) {
        let n = self.num_envs;
        self.terminated.fill(false);
        self.truncated.fill(false);
        for (t, term) in self.terms.iter_mut().enumerate() {
            let v = &mut self.values[t * n..(t + 1) * n];
            term.compute(ctx, v);
            let dst = if self.time_out[t] {
                &mut self.truncated
            } else {
                &mut self.terminated
            };
            dst.iter_mut().zip(v.iter()).for_each(|(d, &x)| *d |= x);
        }
        for (e, &bad) in ctx.comps.invalid.iter().enumerate() {
            self.invalid[e] = bad != 0;
            self.terminated[e] |= bad != 0;
        }
    }

    /// Copies the results into the episode counters, where the reward terms read them.
    pub fn write(&self, env: &mut EnvState) {
        env.episode.terminated.copy_from_slice(&self.terminated);
        env.episode.truncated.copy_from_slice(&self.truncated);
    }

    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Appends the envs whose episode ends this step to `out` (cleared first), ascending.
    pub fn done_ids(&self, out: &mut Vec<usize>) {
        out.clear();
        out.extend((0..self.num_envs).filter(|&e| self.terminated[e] || self.truncated[e]));
    }

    /// `[N]` term `t` fired this step.
    pub fn term_values(&self, t: usize) -> &[bool] {
        &self.values[t * self.num_envs..(t + 1) * self.num_envs]
    }

    /// Counts, per term, how many of `env_ids` it ended; then resets the terms.
    pub fn reset(&mut self, env_ids: &[usize]) {
        let n = self.num_envs;
        let t_count = self.terms.len();
        for t in 0..t_count {
            let v = &self.values[t * n..(t + 1) * n];
            self.episode_counts[t].1 = env_ids.iter().filter(|&&e| v[e]).count() as f32;
            self.terms[t].reset(env_ids);
        }
        self.episode_counts[t_count].1 =
            env_ids.iter().filter(|&&e| self.invalid[e]).count() as f32;
    }

    pub fn episode_counts(&self) -> &[(String, f32)] {
        &self.episode_counts
    }

    pub fn num_envs(&self) -> usize {
        self.num_envs
    }
}

/// Exact resume: this step's flags and the last reset's counts, and each term's own state.
impl gbc_core::snapshot::Stateful for TerminationManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("values", &self.values);
        w.put("terminated", &self.terminated);
        w.put("truncated", &self.truncated);
        w.put("episode_counts", &self.episode_counts);
        w.put("invalid", &self.invalid);
        for (n, t) in self.names.iter().zip(&self.terms) {
            t.snapshot(&mut w.scope(&format!("term.{n}")));
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        r.get("values", &mut self.values)?;
        r.get("terminated", &mut self.terminated)?;
        r.get("truncated", &mut self.truncated)?;
        r.get("episode_counts", &mut self.episode_counts)?;
        r.get("invalid", &mut self.invalid)?;
        for (n, t) in self.names.iter().zip(self.terms.iter_mut()) {
            t.restore(&mut r.scope(&format!("term.{n}")))?;
        }
        Ok(())
    }
}
