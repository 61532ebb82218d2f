//! CurriculumManager: runs the curriculum terms when envs reset.
//!
//! Design: a curriculum term *declares* a named scalar level in `EnvState::curriculum` when it is
//! built; any other term or manager that should follow the curriculum names that level in its
//! config (`weight_level` of a reward, `range_level` of the velocity command, or a term's own
//! `level` parameter) and resolves it to a `LevelId` at build time, then reads the value every
//! step. Curriculum terms are built first, so an unknown level name is a config error with a
//! "did you mean".

use gbc_core::Result;

use crate::components::EnvState;
use crate::config::TermCfg;
use crate::registry::Registry;
use crate::term::{BuildCtx, CurriculumCtx, CurriculumTerm};

pub struct CurriculumManager {
    names: Vec<String>,
    terms: Vec<Box<dyn CurriculumTerm>>,
}

impl CurriculumManager {
    pub fn build(
        cfgs: &[TermCfg],
        registry: &Registry<dyn CurriculumTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let (mut names, mut terms) = (vec![], vec![]);
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("curriculum[{i}]");
            terms.push(registry.build(&c.term, &c.params, b)?);
            names.push(c.name.clone().unwrap_or_else(|| c.term.clone()));
        }
        Ok(CurriculumManager { names, terms })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// `(term name, counters)` of the terms that keep any.
    pub fn term_states(&self) -> Vec<(String, Vec<f64>)> {
        self.names
            .iter()
            .zip(&self.terms)
            .map(|(n, t)| (n.clone(), t.state()))
            .filter(|(_, s)| !s.is_empty())
            .collect()
    }

    /// Restores the counters of term `name`.
    pub fn load_term_state(&mut self, name: &str, s: &[f64]) -> std::result::Result<(), String> {
        let i = self
            .names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| format!("no curriculum term `{name}`"))?;
        self.terms[i].load_state(s)
    }

    /// Updates the levels from the episodes that just ended (`env_ids`).
    pub fn update(
        &mut self,
        env: &mut EnvState,
        env_ids: &[usize],
        episode_rewards: &[(String, f32)],
        episode_rewards_normalized: &[(String, f32)],
    ) {
        let mut levels = std::mem::take(&mut env.curriculum);
        let ctx = CurriculumCtx {
            env,
            env_ids,
            episode_rewards,
            episode_rewards_normalized,
        };
        for t in &mut self.terms {
            t.update(&ctx, &mut levels);
        }
        env.curriculum = levels;
    }
}
