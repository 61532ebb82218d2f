//! The task configs ([`gbc_managers::config::IMITATION_EXAMPLE`], `VELOCITY_EXAMPLE`) build on
//! the real H1-2 and G1 descriptions and run (the imitation one with a synthetic reference
//! dataset for each robot).

use std::path::Path;

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::{RobotModel, UrdfOptions, description::load_robot_with};
use gbc_managers::reference::{RefKey, quat_from_yaw};
use gbc_managers::{Managers, ManagersCfg, RobotInfo, TermRegistry, testing};

/// Worlds are put in their reset state and joints jump to their targets.
struct Kinematic {
    options: PhysicsOptions,
    n: usize,
    d: usize,
    l: usize,
    feet: Vec<usize>,
}

impl PhysicsBackend for Kinematic {
    fn build(
        _: &RobotModel,
        _: &[DofDrive],
        _: &PhysicsOptions,
        _: usize,
    ) -> gbc_core::Result<Self> {
        unreachable!()
    }
    fn num_worlds(&self) -> usize {
        self.n
    }
    fn num_dofs(&self) -> usize {
        self.d
    }
    fn num_links(&self) -> usize {
        self.l
    }
    fn options(&self) -> &PhysicsOptions {
        &self.options
    }
    fn new_components(&self) -> Components {
        Components::new(self.n, self.d, self.l, self.feet.clone())
    }
    fn step(&mut self, c: &mut Components) {
        c.joints.pos.copy_from_slice(&c.targets.pos);
    }
    fn reset_worlds(
        &mut self,
        ids: &[usize],
        s: &RobotStateBatch,
        c: &mut Components,
    ) -> gbc_core::Result<()> {
        let d = self.d;
        for (k, &e) in ids.iter().enumerate() {
            c.root.pos_w[3 * e..3 * e + 3].copy_from_slice(&s.root_pos[3 * k..3 * k + 3]);
            c.root.quat_w[4 * e..4 * e + 4].copy_from_slice(&s.root_quat[4 * k..4 * k + 4]);
            c.joints.pos[d * e..d * e + d].copy_from_slice(&s.joint_pos[d * k..d * k + d]);
        }
        Ok(())
    }
    fn write_outputs(&self, _: &mut Components) {}
}

fn robot(name: &str) -> RobotInfo {
    let p =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../assets/robots/{name}/robot.toml"));
    RobotInfo::from_robot(&load_robot_with(&p, &UrdfOptions::kinematics_only()).unwrap())
}

#[test]
fn imitation_config_builds_and_runs_on_h1_2_and_g1() {
    let cfg: ManagersCfg = gbc_core::config::parse_toml(
        gbc_managers::config::IMITATION_EXAMPLE,
        Path::new("imitate.toml"),
    )
    .unwrap();
    for name in ["h1_2", "g1"] {
        let info = robot(name);
        let (n, d, l) = (8, info.num_dofs(), info.link_names.len());
        let q0 = info.q0.clone();
        let h0 = info.default_root_height;
        // A slow turn-in-place walk around the default pose.
        let clip = testing::reference_clip(
            &info,
            "walk",
            50.0,
            151,
            Some([25, 125]),
            &|k, _, t, row| match k {
                RefKey::DofPos => row
                    .iter_mut()
                    .zip(&q0)
                    .enumerate()
                    .for_each(|(j, (x, q))| *x = q + 0.1 * (2.0 * t + j as f32).sin()),
                RefKey::RootHeight => row[0] = h0,
                RefKey::RootLinVelB => row[0] = 0.3,
                RefKey::RootAngVelB => row[2] = 0.1,
                RefKey::RootQuatW => row.copy_from_slice(&quat_from_yaw(0.1 * t)),
                _ => {}
            },
        );
        let ds = testing::reference_dataset(&info, vec![clip]);
        let feet = info.feet.clone();
        let mut m = Managers::build(
            &cfg,
            &TermRegistry::with_builtins(),
            info,
            n,
            0.02,
            3,
            Path::new("imitate.toml"),
        )
        .unwrap()
        .with_reference(ds)
        .unwrap();
        // dof_pos and root_lin_vel_b at 3 offsets, ang vel, gravity, height, 2 feet x [sin, cos],
        // 4 links x 3, the reference root relative to the robot (3) and the heading error (2).
        assert_eq!(
            m.reference_dim(),
            Some(3 * d + 9 + 3 + 3 + 1 + 4 + 12 + 3 + 2),
            "{name}"
        );
        let mut p = Kinematic {
            options: PhysicsOptions::default(),
            n,
            d,
            l,
            feet,
        };
        let mut c = p.new_components();
        m.reset_all(&mut p, &mut c).unwrap();
        for _ in 0..50 {
            m.step(&vec![0.0; n * d], &mut p, &mut c).unwrap();
            assert!(m.reward.reward().iter().all(|r| r.is_finite()));
            assert!(m.reference_obs().unwrap().iter().all(|x| x.is_finite()));
        }
        // The root stays where it was reset while the reference walks forward at 0.3 m/s and
        // turns left at 0.1 rad/s: after 1 s the reference root is ~0.3 m ahead and the heading
        // error ~0.1 rad, to the left.
        let r = m.reference.as_ref().unwrap();
        let pos = r.term_values("root_pos_rel_h").unwrap();
        let head = r.term_values("heading_rel").unwrap();
        let mask = m.reference_mask().to_vec();
        assert!(mask.iter().any(|&k| k), "{name}");
        for e in (0..n).filter(|&e| mask[e]) {
            let (x, y) = (pos[3 * e], pos[3 * e + 1]);
            assert!((0.2..0.4).contains(&x), "{name} env {e}: x {x}");
            assert!(y.abs() < 0.1, "{name} env {e}: y {y}");
            let (s, co) = (head[2 * e], head[2 * e + 1]);
            assert!(
                (0.05..0.15).contains(&s) && co > 0.98,
                "{name} env {e}: {s} {co}"
            );
        }
        let extras = m.extras();
        assert!(
            extras
                .iter()
                .any(|(k, _)| k == "Curriculum/sigma_joint_pos"),
            "{name}"
        );
        assert!(
            extras.iter().any(|(k, _)| k == "Curriculum/toddler"),
            "{name}"
        );
    }
}

#[test]
fn velocity_config_builds_and_runs_on_h1_2_and_g1() {
    let cfg: ManagersCfg = gbc_core::config::parse_toml(
        gbc_managers::config::VELOCITY_EXAMPLE,
        Path::new("velocity.toml"),
    )
    .unwrap();
    for name in ["h1_2", "g1"] {
        let info = robot(name);
        let (n, d, l) = (4, info.num_dofs(), info.link_names.len());
        let feet = info.feet.clone();
        let mut m = Managers::build(
            &cfg,
            &TermRegistry::with_builtins(),
            info,
            n,
            0.02,
            3,
            Path::new("velocity.toml"),
        )
        .unwrap();
        assert_eq!(m.reference_dim(), None);
        // ang vel, gravity, command (3 each), q, qd, action.
        assert_eq!(
            m.observation.group("policy").unwrap().dim(),
            9 + 3 * d,
            "{name}"
        );
        let mut p = Kinematic {
            options: PhysicsOptions::default(),
            n,
            d,
            l,
            feet,
        };
        let mut c = p.new_components();
        m.reset_all(&mut p, &mut c).unwrap();
        for _ in 0..20 {
            m.step(&vec![0.0; n * d], &mut p, &mut c).unwrap();
            assert!(m.reward.reward().iter().all(|r| r.is_finite()));
        }
    }
}
