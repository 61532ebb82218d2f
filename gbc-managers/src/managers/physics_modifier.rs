//! PhysicsModifierManager: runs the physics modifier terms (e.g. the toddler assist) before the
//! physics step.
//!
//! With at least one term the manager owns `Components::external`: it is cleared and
//! re-accumulated from the terms every control step. The backend holds the wrenches constant
//! over the `decimation` physics substeps, so a modifier acts as a zero-order hold at the
//! control rate (Isaac Lab applies GBC's modifiers every substep; at 50 Hz control and a
//! force law driven by the root height this is the same to within one control step).

use gbc_core::Result;
use gbc_core::components::Components;

use crate::config::TermCfg;
use crate::registry::Registry;
use crate::term::{BuildCtx, PhysicsModifierTerm, TermCtx};

pub struct PhysicsModifierManager {
    names: Vec<String>,
    terms: Vec<Box<dyn PhysicsModifierTerm>>,
}

impl PhysicsModifierManager {
    pub fn build(
        cfgs: &[TermCfg],
        registry: &Registry<dyn PhysicsModifierTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let (mut names, mut terms) = (vec![], vec![]);
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("physics_modifiers[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.term.clone());
            if names.contains(&name) {
                return Err(b.error("name", format!("duplicate physics modifier `{name}`")));
            }
            terms.push(registry.build(&c.term, &c.params, b)?);
            names.push(name);
        }
        Ok(PhysicsModifierManager { names, terms })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn is_empty(&self) -> bool {
        self.terms.is_empty()
    }

    /// Writes the terms' wrenches into `comps.external` (nothing when there are no terms).
    pub fn apply(
        &mut self,
        env: &crate::EnvState,
        robot: &crate::RobotInfo,
        dt: f32,
        comps: &mut Components,
    ) {
        if self.terms.is_empty() {
            return;
        }
        let mut ext = std::mem::take(&mut comps.external);
        ext.force.fill(0.0);
        ext.torque.fill(0.0);
        let ctx = TermCtx {
            comps,
            env,
            robot,
            dt,
        };
        for t in &mut self.terms {
            t.apply(&ctx, &mut ext.force, &mut ext.torque);
        }
        comps.external = ext;
    }

    pub fn reset(&mut self, env_ids: &[usize]) {
        self.terms.iter_mut().for_each(|t| t.reset(env_ids));
    }
}

/// Exact resume: each term's own state.
impl gbc_core::snapshot::Stateful for PhysicsModifierManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        for (n, t) in self.names.iter().zip(&self.terms) {
            t.snapshot(&mut w.scope(&format!("term.{n}")));
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        for (n, t) in self.names.iter().zip(self.terms.iter_mut()) {
            t.restore(&mut r.scope(&format!("term.{n}")))?;
        }
        Ok(())
    }
}
