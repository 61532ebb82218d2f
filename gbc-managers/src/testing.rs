//! Hand-made component values for known-answer tests (also used by downstream crates' tests).

use gbc_core::components::Components;

use crate::components::{EnvState, RobotInfo};
use crate::term::{BuildCtx, TermCtx};

/// A tiny robot: DoFs `j0..`, links `base, l1..`, feet the last two links.
pub fn robot(num_dofs: usize, num_links: usize) -> RobotInfo {
    RobotInfo {
        dof_names: (0..num_dofs).map(|i| format!("j{i}")).collect(),
        link_names: (0..num_links)
            .map(|i| {
                if i == 0 {
                    "base".to_string()
                } else {
                    format!("l{i}")
                }
            })
            .collect(),
        q0: (0..num_dofs).map(|i| 0.1 * i as f32).collect(),
        pos_lower: vec![-1.0; num_dofs],
        pos_upper: vec![1.0; num_dofs],
        feet: (num_links.saturating_sub(2)..num_links).collect(),
        torso_link: Some(0),
        default_root_height: 1.0,
    }
}

/// Components, manager state and robot for `n` envs.
pub struct Fixture {
    pub comps: Components,
    pub env: EnvState,
    pub robot: RobotInfo,
    pub dt: f32,
    pub curriculum: crate::components::CurriculumState,
}

impl Fixture {
    /// `n` envs, `d` DoFs (= action dims), `l` links (feet: the last two).
    pub fn new(n: usize, d: usize, l: usize) -> Self {
        let robot = robot(d, l);
        let comps = Components::new(n, d, l, robot.feet.clone());
        let env = EnvState::new(n, d, d, robot.feet.len(), 0, 100);
        Fixture {
            comps,
            env,
            robot,
            dt: 0.02,
            curriculum: Default::default(),
        }
    }

    pub fn ctx(&self) -> TermCtx<'_> {
        TermCtx {
            comps: &self.comps,
            env: &self.env,
            robot: &self.robot,
            dt: self.dt,
        }
    }

    pub fn build(&mut self) -> BuildCtx<'_> {
        BuildCtx {
            num_envs: self.env.num_envs,
            num_actions: self.env.actions.dim,
            robot: &self.robot,
            curriculum: &mut self.curriculum,
            seed: 0,
            source: "test.toml".into(),
            field: "term".into(),
        }
    }
}

/// Parses a TOML inline table body, e.g. `"std = 0.5"`.
pub fn table(text: &str) -> toml::Table {
    text.parse()
        .unwrap_or_else(|e| panic!("bad test TOML `{text}`: {e}"))
}
