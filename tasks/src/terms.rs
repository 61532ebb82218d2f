//! Task-specific terms: how a user extends the framework. A term is a plain type implementing a
//! trait of `gbc_managers::term`; [`register`] adds it to the registry under a name, and a task
//! config uses it like a built-in:
//!
//! ```toml
//! [[managers.rewards]]
//! term = "feet_too_close"
//! weight = -1.0
//! params = { min_distance = 0.2 }
//! ```

use gbc_managers::TermRegistry;
use gbc_managers::term::{RewardTerm, TermCtx};
use serde::Deserialize;

/// Adds this crate's terms to `registry`.
pub fn register(registry: &mut TermRegistry) {
    registry
        .rewards
        .register("feet_too_close", |p: FeetTooCloseParams, b| {
            if p.min_distance.is_nan() || p.min_distance < 0.0 {
                return Err(b.error("params.min_distance", "must be >= 0"));
            }
            if b.robot.feet.len() != 2 {
                return Err(b.error(
                    "term",
                    format!("needs exactly 2 feet, the robot has {}", b.robot.feet.len()),
                ));
            }
            Ok(Box::new(FeetTooClose {
                min_distance: p.min_distance,
            }))
        });
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeetTooCloseParams {
    /// Smallest horizontal distance between the feet before the penalty starts (m).
    pub min_distance: f32,
}

/// `max(min_distance - ||p_left - p_right||_xy, 0)`: feet crossing or stepping on each other.
pub struct FeetTooClose {
    min_distance: f32,
}

impl RewardTerm for FeetTooClose {
    fn compute(&mut self, ctx: &TermCtx, out: &mut [f32]) {
        let l = ctx.comps.num_links;
        let feet = &ctx.comps.contacts.feet;
        for (e, o) in out.iter_mut().enumerate() {
            let p = |k: usize| &ctx.comps.links.pos_w[(e * l + feet[k]) * 3..][..2];
            let (a, b) = (p(0), p(1));
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            *o = (self.min_distance - d).max(0.0);
        }
    }
}
