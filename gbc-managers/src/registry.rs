//! Term registries: name -> constructor from a TOML `params` table.
//!
//! A user term is added with [`Registry::register`] (typed params, deny-unknown-fields) and then
//! named in the TOML config like a built-in one:
//!
//! ```
//! use gbc_managers::TermRegistry;
//! use gbc_managers::term::{RewardTerm, TermCtx};
//!
//! #[derive(serde::Deserialize)]
//! #[serde(deny_unknown_fields)]
//! struct HeightParams {
//!     target: f32,
//! }
//!
//! /// `(z - target)^2` of the root height.
//! struct BaseHeightL2(f32);
//!
//! impl RewardTerm for BaseHeightL2 {
//!     fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
//!         for (e, o) in out.iter_mut().enumerate() {
//!             *o = (ctx.comps.root.pos_w[3 * e + 2] - self.0).powi(2);
//!         }
//!     }
//! }
//!
//! let mut registry = TermRegistry::with_builtins();
//! registry.rewards.register("base_height_l2", |p: HeightParams, _| Ok(Box::new(BaseHeightL2(p.target))));
//! assert!(registry.rewards.contains("base_height_l2"));
//! // In TOML: [[rewards]] term = "base_height_l2", weight = -10.0, params = { target = 0.98 }
//! ```

use std::collections::BTreeMap;

use gbc_core::Result;
use serde::de::DeserializeOwned;

use crate::term::{
    BuildCtx, CurriculumTerm, EventTerm, ObservationTerm, PhysicsModifierTerm, RewardTerm,
    TerminationTerm,
};

type Ctor<T> = Box<dyn Fn(&toml::Table, &mut BuildCtx) -> Result<Box<T>> + Send + Sync>;

/// Constructors of one kind of term, by name.
pub struct Registry<T: ?Sized> {
    kind: &'static str,
    ctors: BTreeMap<String, Ctor<T>>,
}

impl<T: ?Sized> Registry<T> {
    pub fn new(kind: &'static str) -> Self {
        Registry {
            kind,
            ctors: BTreeMap::new(),
        }
    }

    /// Registers `name` (replacing a previous one). `P` is the term's params struct, parsed
    /// from the TOML `params` table (missing table = empty table).
    pub fn register<P, F>(&mut self, name: &str, ctor: F)
    where
        P: DeserializeOwned + 'static,
        F: Fn(P, &mut BuildCtx) -> Result<Box<T>> + Send + Sync + 'static,
    {
        let f = move |table: &toml::Table, b: &mut BuildCtx| {
            let p: P = b.params(table)?;
            ctor(p, b)
        };
        self.ctors.insert(name.to_string(), Box::new(f));
    }

    pub fn contains(&self, name: &str) -> bool {
        self.ctors.contains_key(name)
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.ctors.keys().map(String::as_str)
    }

    /// Builds the term `name`; an unknown name is an error naming the closest known one and
    /// listing all of them.
    pub fn build(&self, name: &str, params: &toml::Table, b: &mut BuildCtx) -> Result<Box<T>> {
        match self.ctors.get(name) {
            Some(ctor) => ctor(params, b),
            None => {
                let hint = gbc_core::config::closest(name, self.names())
                    .map(|c| format!(" (did you mean `{c}`?)"))
                    .unwrap_or_default();
                let known: Vec<&str> = self.names().collect();
                Err(b.error(
                    "term",
                    format!(
                        "unknown {} term `{name}`{hint}; known: {}",
                        self.kind,
                        known.join(", ")
                    ),
                ))
            }
        }
    }
}

/// All term registries. [`TermRegistry::with_builtins`] holds the library in [`crate::mdp`].
pub struct TermRegistry {
    pub rewards: Registry<dyn RewardTerm>,
    pub terminations: Registry<dyn TerminationTerm>,
    pub observations: Registry<dyn ObservationTerm>,
    pub events: Registry<dyn EventTerm>,
    pub curriculum: Registry<dyn CurriculumTerm>,
    pub physics_modifiers: Registry<dyn PhysicsModifierTerm>,
}

impl Default for TermRegistry {
    fn default() -> Self {
        Self::with_builtins()
    }
}

impl TermRegistry {
    pub fn empty() -> Self {
        TermRegistry {
            rewards: Registry::new("reward"),
            terminations: Registry::new("termination"),
            observations: Registry::new("observation"),
            events: Registry::new("event"),
            curriculum: Registry::new("curriculum"),
            physics_modifiers: Registry::new("physics modifier"),
        }
    }

    pub fn with_builtins() -> Self {
        let mut r = Self::empty();
        crate::mdp::rewards::register(&mut r.rewards);
        crate::mdp::terminations::register(&mut r.terminations);
        crate::mdp::observations::register(&mut r.observations);
        crate::mdp::events::register(&mut r.events);
        crate::mdp::curriculum::register(&mut r.curriculum);
        crate::mdp::imitation::register_rewards(&mut r.rewards);
        crate::mdp::imitation::register_terminations(&mut r.terminations);
        crate::mdp::imitation::register_observations(&mut r.observations);
        crate::mdp::physics_modifiers::register(&mut r.physics_modifiers);
        r
    }
}
