//! Hand-made component values for known-answer tests (also used by downstream crates' tests).

use std::collections::BTreeMap;
use std::sync::Arc;

use gbc_core::components::Components;
use gbc_core::reference::{Manifest, ReferenceClip, ReferenceDataset};

use crate::components::{EnvState, RobotInfo};
use crate::reference::{RefKey, ReferenceFrames};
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
        let mut env = EnvState::new(n, d, d, robot.feet.len(), 0, 100);
        env.reference.frames = ReferenceFrames::new(n, d, l, robot.feet.len());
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
            reference_keys: Default::default(),
            action_scale: 0.5,
            action_offset: self.robot.q0.clone(),
        }
    }
}

/// Parses a TOML inline table body, e.g. `"std = 0.5"`.
pub fn table(text: &str) -> toml::Table {
    text.parse()
        .unwrap_or_else(|e| panic!("bad test TOML `{text}`: {e}"))
}

/// `fill(key, frame, time, row)` of [`reference_clip`].
pub type FrameFill<'a> = dyn Fn(RefKey, usize, f32, &mut [f32]) + 'a;

/// A hand-made clip for `robot` (same DoF, link and foot names): `fill(key, frame, time, row)`
/// writes each frame's row, which starts zeroed with identity quaternions and gravity
/// `[0, 0, -1]`.
pub fn reference_clip(
    robot: &RobotInfo,
    name: &str,
    fps: f32,
    num_frames: usize,
    cycle: Option<[usize; 2]>,
    fill: &FrameFill<'_>,
) -> ReferenceClip {
    let (d, l) = (robot.num_dofs(), robot.link_names.len());
    let f = robot.feet.len();
    let mut data = BTreeMap::new();
    for key in RefKey::ALL {
        let w = key.width(d, l, f);
        let mut v = vec![0.0; num_frames * w];
        for (t, row) in v.chunks_exact_mut(w.max(1)).enumerate() {
            match key {
                RefKey::RootQuatW | RefKey::LinkQuatW => {
                    row.iter_mut().step_by(4).for_each(|x| *x = 1.0)
                }
                RefKey::ProjectedGravityB => row[2] = -1.0,
                _ => {}
            }
            fill(key, t, t as f32 / fps, row);
        }
        data.insert(key.name().to_string(), v);
    }
    ReferenceClip {
        name: name.to_string(),
        fps,
        num_frames,
        dof_names: robot.dof_names.clone(),
        link_names: robot.link_names.clone(),
        feet: robot
            .feet
            .iter()
            .map(|&k| robot.link_names[k].clone())
            .collect(),
        cycle,
        mirror_of: None,
        source: "testing".into(),
        data,
    }
}

/// An in-memory dataset of `clips` (all for `robot`, same fps).
pub fn reference_dataset(robot: &RobotInfo, clips: Vec<ReferenceClip>) -> Arc<ReferenceDataset> {
    let fps = clips.first().map_or(50.0, |c| c.fps);
    let feet = robot
        .feet
        .iter()
        .map(|&k| robot.link_names[k].clone())
        .collect();
    let mut manifest = Manifest::new(
        "test",
        fps,
        robot.dof_names.clone(),
        robot.link_names.clone(),
        feet,
    );
    for c in &clips {
        manifest
            .clips
            .push(Manifest::entry(c, &format!("{}.safetensors", c.name), None));
    }
    Arc::new(ReferenceDataset {
        dir: "test-dataset".into(),
        manifest,
        clips,
    })
}
