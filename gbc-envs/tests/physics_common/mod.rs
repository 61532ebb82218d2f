//! Hand-built robot models and fixture helpers shared by the physics tests.
#![allow(dead_code)]

use gbc_core::robot::{
    Collision, Inertial, Joint, JointKind, JointLimits, Link, Pose, RobotModel, Shape,
};
use glam::{DQuat, DVec3};
use std::path::PathBuf;

pub fn shared() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared"))
}

pub fn inertial(mass: f64, com: [f64; 3], diag: [f64; 3]) -> Inertial {
    Inertial {
        mass,
        origin: Pose {
            translation: DVec3::from_array(com),
            rotation: DQuat::IDENTITY,
        },
        inertia: [diag[0], 0.0, 0.0, diag[1], 0.0, diag[2]],
    }
}

pub fn link(
    name: &str,
    parent_joint: Option<usize>,
    inertial: Inertial,
    shapes: Vec<Shape>,
) -> Link {
    Link {
        name: name.into(),
        parent_joint,
        inertial,
        collisions: shapes
            .into_iter()
            .map(|shape| Collision {
                origin: Pose::IDENTITY,
                shape,
                source: "test".into(),
            })
            .collect(),
    }
}

pub fn joint(
    name: &str,
    kind: JointKind,
    parent: usize,
    child: usize,
    origin: [f64; 3],
    axis: [f64; 3],
    dof: Option<usize>,
) -> Joint {
    Joint {
        name: name.into(),
        kind,
        parent,
        child,
        origin: Pose {
            translation: DVec3::from_array(origin),
            rotation: DQuat::IDENTITY,
        },
        axis: DVec3::from_array(axis),
        limits: JointLimits {
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            velocity: f64::INFINITY,
            effort: f64::INFINITY,
        },
        damping: 0.0,
        friction: 0.0,
        dof,
    }
}

/// A point-like bob of mass `m` at distance `l` below a pivot on a fixed base, hinge about y.
pub fn pendulum(m: f64, l: f64, i_cm: f64) -> RobotModel {
    RobotModel {
        name: "pendulum".into(),
        source: "pendulum.urdf".into(),
        links: vec![
            link("base", None, inertial(1.0, [0.0; 3], [0.01; 3]), vec![]),
            link(
                "bob",
                Some(0),
                inertial(m, [0.0, 0.0, -l], [i_cm; 3]),
                vec![],
            ),
        ],
        joints: vec![joint(
            "hinge",
            JointKind::Revolute,
            0,
            1,
            [0.0; 3],
            [0.0, 1.0, 0.0],
            Some(0),
        )],
        dofs: vec![0],
    }
}

/// A box of mass `m` and half extents `h`, with a massless marker link on a fixed joint
/// (a multibody needs one joint).
pub fn free_box(m: f64, h: [f64; 3]) -> RobotModel {
    let i = |a: f64, b: f64| m / 3.0 * (a * a + b * b);
    RobotModel {
        name: "box".into(),
        source: "box.urdf".into(),
        links: vec![
            link(
                "box",
                None,
                inertial(m, [0.0; 3], [i(h[1], h[2]), i(h[0], h[2]), i(h[0], h[1])]),
                vec![Shape::Box {
                    half_extents: DVec3::from_array(h),
                }],
            ),
            link("marker", Some(0), Inertial::ZERO, vec![]),
        ],
        joints: vec![joint(
            "marker_joint",
            JointKind::Fixed,
            0,
            1,
            [0.0, 0.0, h[2]],
            [1.0, 0.0, 0.0],
            None,
        )],
        dofs: vec![],
    }
}

/// A floating box torso with two revolute hips (y) and a prismatic shin on each leg (z);
/// capsule legs and box torso collide with the ground.
pub fn walker() -> RobotModel {
    let cap = |length: f64| Shape::Capsule {
        radius: 0.04,
        length,
    };
    let mut links = vec![link(
        "torso",
        None,
        inertial(10.0, [0.0, 0.0, 0.02], [0.1, 0.15, 0.2]),
        vec![Shape::Box {
            half_extents: DVec3::new(0.15, 0.1, 0.05),
        }],
    )];
    let mut joints = Vec::new();
    for (side, y) in [("left", 0.12), ("right", -0.12)] {
        let thigh = links.len();
        let mut l = link(
            &format!("{side}_thigh"),
            Some(joints.len()),
            inertial(2.0, [0.0, 0.0, -0.15], [0.02, 0.02, 0.002]),
            vec![cap(0.2)],
        );
        l.collisions[0].origin.translation = DVec3::new(0.0, 0.0, -0.15);
        links.push(l);
        joints.push(joint(
            &format!("{side}_hip"),
            JointKind::Revolute,
            0,
            thigh,
            [0.0, y, -0.05],
            [0.0, 1.0, 0.0],
            None,
        ));
        let shin = links.len();
        let mut l = link(
            &format!("{side}_shin"),
            Some(joints.len()),
            inertial(1.0, [0.0, 0.0, -0.15], [0.01, 0.01, 0.001]),
            vec![cap(0.2)],
        );
        l.collisions[0].origin.translation = DVec3::new(0.0, 0.0, -0.15);
        links.push(l);
        joints.push(joint(
            &format!("{side}_slide"),
            JointKind::Prismatic,
            thigh,
            shin,
            [0.0, 0.0, -0.3],
            [0.0, 0.0, 1.0],
            None,
        ));
    }
    let mut dofs = Vec::new();
    for (i, j) in joints.iter_mut().enumerate() {
        j.dof = Some(i);
        j.limits.effort = 200.0;
        dofs.push(i);
    }
    RobotModel {
        name: "walker".into(),
        source: "walker.urdf".into(),
        links,
        joints,
        dofs,
    }
}
