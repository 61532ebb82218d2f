//! One rapier world holding one robot as a reduced-coordinate multibody.
//!
//! Layout choices (why):
//! - **Multibody joints**, not impulse joints: the joint-space dynamics is solved exactly each
//!   step, so a 5 ms step with one substep tracks the MuJoCo fixture; impulse joints drift apart
//!   under large PD torques unless substepped ~12x.
//! - Each rapier body frame is the URDF link frame, except the root whose frame is moved to its
//!   centre of mass: rapier's free root joint integrates the body-frame origin with the CoM
//!   velocity, which is only consistent when the two coincide.
//! - Colliders have zero density: mass, CoM and inertia come from the URDF `<inertial>` only.
//! - The PD damping is implicit (multibody joint damping, folded into the mass matrix as
//!   `dt kd`), the stiffness term explicit (see [`super::pd`]).

use gbc_core::physics::{BaseMode, DofDrive, PhysicsOptions, SelfCollision};
use gbc_core::robot::{Inertial, JointKind, Pose as ModelPose, RobotModel, Shape};
use gbc_core::{CoreError, Result};
use glam::{DMat3, DQuat, DVec3, Quat, Vec3};
use rapier3d::prelude::*;

/// Collider `user_data` of the ground; robot colliders carry `link index + 1`.
const GROUND_USER_DATA: u128 = 0;
/// Half size of the ground box (m).
const GROUND_HALF_EXTENT: f32 = 500.0;

/// What one DoF of the model is in the rapier multibody.
#[derive(Clone, Debug)]
pub(crate) struct DofSlot {
    pub child_link: usize,
    pub parent_link: usize,
    pub prismatic: bool,
    /// Index of the DoF in the multibody's generalized velocity vector.
    pub vel_index: usize,
    /// Index of the coordinate in the joint's 6-vector of coordinates (3 for AngX, 0 for LinX).
    pub coord_axis: usize,
    /// Rapier multibody link id of the child.
    pub mb_link: usize,
    /// Joint axis in the child link frame (unit).
    pub axis_child: Vec3,
}

/// Mass properties of a link in its rapier body frame, before randomization.
#[derive(Clone, Copy, Debug)]
pub struct NominalMass {
    pub mass: f32,
    /// Centre of mass in the body frame.
    pub com: Vec3,
    /// Principal moments of inertia about the CoM.
    pub principal: Vec3,
    /// Body frame <- principal axes.
    pub frame: Quat,
}

/// Everything about the world's layout that is the same for every copy.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    pub num_links: usize,
    pub link_bodies: Vec<RigidBodyHandle>,
    pub mb_links: Vec<usize>,
    pub mb_index: MultibodyIndex,
    /// Body frame origin in the link frame (non-zero only for the root).
    pub body_offset: Vec<Vec3>,
    pub nominal_mass: Vec<NominalMass>,
    pub dofs: Vec<DofSlot>,
    pub drives: Vec<DofDrive>,
    /// Robot colliders and their nominal friction.
    pub robot_colliders: Vec<ColliderHandle>,
    pub floating: bool,
    /// Generalized DoFs of the multibody (6 root DoFs first when floating).
    pub mb_ndofs: usize,
    pub options: PhysicsOptions,
}

/// The cloneable state of one rapier world (serialized whole for exact resume).
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Sim {
    pub gravity: Vector,
    pub params: IntegrationParameters,
    pub islands: IslandManager,
    pub broad_phase: BroadPhaseBvh,
    pub narrow_phase: NarrowPhase,
    pub bodies: RigidBodySet,
    pub colliders: ColliderSet,
    pub impulse_joints: ImpulseJointSet,
    pub multibody_joints: MultibodyJointSet,
    pub soft_bodies: SoftBodySet,
}

fn v3(v: DVec3) -> Vec3 {
    v.as_vec3()
}

fn pose_f32(p: &ModelPose) -> Pose {
    Pose::from_parts(v3(p.translation), p.rotation.as_quat().normalize())
}

fn invalid(model: &RobotModel, element: String, message: String) -> CoreError {
    CoreError::Urdf {
        path: model.source.clone(),
        element,
        message,
    }
}

/// Mass properties of an URDF `<inertial>` in a body frame offset by `offset` from the link
/// frame: the full tensor is rotated into the link frame and diagonalized (principal axes).
pub fn nominal_mass(inertial: &Inertial, offset: DVec3) -> NominalMass {
    let [ixx, ixy, ixz, iyy, iyz, izz] = inertial.inertia;
    let i_inertial = DMat3::from_cols_array(&[ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz]);
    let r = DMat3::from_quat(inertial.origin.rotation);
    let i_link = r * i_inertial * r.transpose();
    let m = nalgebra::Matrix3::from_fn(|i, j| i_link.col(j)[i]);
    let eig = nalgebra::SymmetricEigen::new(m);
    let mut cols = [DVec3::ZERO; 3];
    for (k, col) in cols.iter_mut().enumerate() {
        let c = eig.eigenvectors.column(k);
        *col = DVec3::new(c[0], c[1], c[2]).normalize_or(DVec3::AXES[k]);
    }
    // A proper rotation: flip the last axis of a left-handed eigenbasis.
    if cols[0].cross(cols[1]).dot(cols[2]) < 0.0 {
        cols[2] = -cols[2];
    }
    let frame = DQuat::from_mat3(&DMat3::from_cols(cols[0], cols[1], cols[2])).normalize();
    let principal = DVec3::new(
        eig.eigenvalues[0].max(0.0),
        eig.eigenvalues[1].max(0.0),
        eig.eigenvalues[2].max(0.0),
    );
    NominalMass {
        mass: inertial.mass.max(0.0) as f32,
        com: v3(inertial.origin.translation - offset),
        principal: principal.as_vec3(),
        frame: frame.as_quat(),
    }
}

/// Randomized mass properties: mass and inertia scaled, plus a payload point mass at the CoM
/// and a CoM shift (body frame).
pub(crate) fn scaled_mass(
    n: &NominalMass,
    scale: f32,
    payload: f32,
    com_shift: Vec3,
) -> MassProperties {
    let mass = n.mass * scale + payload;
    MassProperties::with_principal_inertia_frame(
        n.com + com_shift,
        mass,
        n.principal * scale,
        n.frame,
    )
}

fn collider_for(model: &RobotModel, link: usize, ci: usize) -> Result<ColliderBuilder> {
    let col = &model.links[link].collisions[ci];
    let element = || {
        format!(
            "link `{}` collision {ci} ({})",
            model.links[link].name, col.source
        )
    };
    let positive = |x: f64, what: &str| -> Result<f32> {
        if x.is_finite() && x > 0.0 {
            Ok(x as f32)
        } else {
            Err(invalid(
                model,
                element(),
                format!("{what} must be finite and > 0, got {x}"),
            ))
        }
    };
    Ok(match &col.shape {
        Shape::Box { half_extents } => ColliderBuilder::cuboid(
            positive(half_extents.x, "box size")?,
            positive(half_extents.y, "box size")?,
            positive(half_extents.z, "box size")?,
        ),
        Shape::Sphere { radius } => ColliderBuilder::ball(positive(*radius, "radius")?),
        // rapier's cylinder is along y, URDF's along z: rotated in `link_collider_pose`.
        Shape::Cylinder { radius, length } => ColliderBuilder::cylinder(
            positive(*length, "length")? / 2.0,
            positive(*radius, "radius")?,
        ),
        Shape::Capsule { radius, length } => {
            let half = if *length == 0.0 {
                0.0
            } else {
                positive(*length, "length")? / 2.0
            };
            ColliderBuilder::capsule_z(half, positive(*radius, "radius")?)
        }
        Shape::ConvexHull { points } => {
            let pts: Vec<Vector> = points.iter().map(|p| v3(*p)).collect();
            ColliderBuilder::convex_hull(&pts).ok_or_else(|| {
                invalid(
                    model,
                    element(),
                    format!("degenerate convex hull of {} points", pts.len()),
                )
            })?
        }
    })
}

fn link_collider_pose(model: &RobotModel, link: usize, ci: usize, offset: DVec3) -> Pose {
    let col = &model.links[link].collisions[ci];
    let mut p = ModelPose {
        translation: -offset,
        rotation: DQuat::IDENTITY,
    }
    .mul(&col.origin);
    if matches!(col.shape, Shape::Cylinder { .. }) {
        p = p.mul(&ModelPose {
            translation: DVec3::ZERO,
            rotation: DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2),
        });
    }
    pose_f32(&p)
}

/// Builds the template world (zero configuration, root at the origin or the fixed pose).
pub(crate) fn build(
    model: &RobotModel,
    drives: &[DofDrive],
    options: &PhysicsOptions,
) -> Result<(Layout, Sim)> {
    options.validate(&model.source.display().to_string())?;
    if drives.len() != model.num_dofs() {
        return Err(CoreError::Invalid {
            context: model.source.display().to_string(),
            message: format!("{} drives for {} DoFs", drives.len(), model.num_dofs()),
        });
    }
    if model.links.is_empty() {
        return Err(invalid(model, "robot".into(), "no links".into()));
    }
    for (i, d) in drives.iter().enumerate() {
        let ok = d.stiffness.is_finite()
            && d.stiffness >= 0.0
            && d.damping.is_finite()
            && d.damping >= 0.0
            && d.effort_limit > 0.0
            && d.armature.is_finite()
            && d.armature >= 0.0
            && d.friction.is_finite()
            && d.friction >= 0.0;
        if !ok {
            return Err(CoreError::Invalid {
                context: format!(
                    "{}: drive of `{}`",
                    model.source.display(),
                    model.dof_names()[i]
                ),
                message: format!("gains must be finite and >= 0 (effort > 0): {d:?}"),
            });
        }
    }
    for &f in options.feet.iter().chain(options.torso_link.iter()) {
        if f >= model.links.len() {
            return Err(CoreError::Invalid {
                context: model.source.display().to_string(),
                message: format!("link index {f} out of range ({} links)", model.links.len()),
            });
        }
    }

    let floating = matches!(options.base, BaseMode::Floating);
    let g = options.gravity;
    let params = IntegrationParameters {
        dt: options.dt as f32,
        num_solver_iterations: options.substeps,
        ..Default::default()
    };
    let mut sim = Sim {
        gravity: Vector::new(g[0] as f32, g[1] as f32, g[2] as f32),
        params,
        islands: IslandManager::new(),
        broad_phase: BroadPhaseBvh::new(),
        narrow_phase: NarrowPhase::new(),
        bodies: RigidBodySet::new(),
        colliders: ColliderSet::new(),
        impulse_joints: ImpulseJointSet::new(),
        multibody_joints: MultibodyJointSet::new(),
        soft_bodies: SoftBodySet::new(),
    };

    let robot_group = Group::GROUP_1;
    let ground_group = Group::GROUP_2;
    let robot_filter = match options.self_collision {
        SelfCollision::Off => ground_group,
        SelfCollision::NonAdjacent => ground_group | robot_group,
    };

    // Link poses at q = 0 (world <- link), needed to place the bodies before the joints exist.
    let root_pose = match options.base {
        BaseMode::Floating => ModelPose::IDENTITY,
        BaseMode::Fixed { pos, quat } => ModelPose {
            translation: DVec3::from_array(pos),
            rotation: DQuat::from_xyzw(quat[1], quat[2], quat[3], quat[0]).normalize(),
        },
    };
    let mut link_world = vec![root_pose; model.links.len()];
    for j in &model.joints {
        link_world[j.child] = link_world[j.parent].mul(&j.origin);
    }

    let root_com = model.links[0].inertial.origin.translation;
    let mut body_offset = vec![DVec3::ZERO; model.links.len()];
    body_offset[0] = root_com;

    let mut link_bodies = Vec::with_capacity(model.links.len());
    let mut nominal = Vec::with_capacity(model.links.len());
    let mut robot_colliders = Vec::new();
    for (li, link) in model.links.iter().enumerate() {
        let off = body_offset[li];
        let nm = nominal_mass(&link.inertial, off);
        let body_pose = link_world[li].mul(&ModelPose {
            translation: off,
            rotation: DQuat::IDENTITY,
        });
        let builder = if li == 0 && !floating {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic()
        };
        let rb = builder
            .pose(pose_f32(&body_pose))
            .additional_mass_properties(scaled_mass(&nm, 1.0, 0.0, Vec3::ZERO))
            .can_sleep(false)
            .build();
        let h = sim.bodies.insert(rb);
        for ci in 0..link.collisions.len() {
            let c = collider_for(model, li, ci)?
                .position(link_collider_pose(model, li, ci, off))
                .density(0.0)
                .friction(options.robot_friction as f32)
                .restitution(options.robot_restitution as f32)
                .collision_groups(InteractionGroups::new(
                    robot_group,
                    robot_filter,
                    InteractionTestMode::And,
                ))
                .user_data(li as u128 + 1)
                .build();
            robot_colliders.push(sim.colliders.insert_with_parent(c, h, &mut sim.bodies));
        }
        link_bodies.push(h);
        nominal.push(nm);
    }

    if let Some(ground) = options.ground {
        let gb = sim.bodies.insert(RigidBodyBuilder::fixed().build());
        // A thick box rather than a half-space: box-vs-hull contacts are clipped polygon
        // manifolds (flat feet rest on their whole sole).
        let c = ColliderBuilder::cuboid(GROUND_HALF_EXTENT, GROUND_HALF_EXTENT, 1.0)
            .position(Pose::from_translation(Vector::new(0.0, 0.0, -1.0)))
            .friction(ground.friction as f32)
            .restitution(ground.restitution as f32)
            .collision_groups(InteractionGroups::new(
                ground_group,
                robot_group,
                InteractionTestMode::And,
            ))
            .user_data(GROUND_USER_DATA)
            .build();
        sim.colliders.insert_with_parent(c, gb, &mut sim.bodies);
    }

    // Joints, parent before child.
    let mut dof_joint = vec![usize::MAX; model.num_dofs()];
    for (ji, j) in model.joints.iter().enumerate() {
        let align = DQuat::from_rotation_arc(DVec3::X, j.axis.normalize_or(DVec3::X));
        let frame1 = ModelPose {
            translation: -body_offset[j.parent],
            rotation: DQuat::IDENTITY,
        }
        .mul(&j.origin)
        .mul(&ModelPose {
            translation: DVec3::ZERO,
            rotation: align,
        });
        let frame2 = ModelPose {
            translation: -body_offset[j.child],
            rotation: align,
        };
        let (mask, axis) = match j.kind {
            JointKind::Revolute | JointKind::Continuous => {
                (JointAxesMask::LOCKED_REVOLUTE_AXES, Some(JointAxis::AngX))
            }
            JointKind::Prismatic => (JointAxesMask::LOCKED_PRISMATIC_AXES, Some(JointAxis::LinX)),
            JointKind::Fixed => (JointAxesMask::LOCKED_FIXED_AXES, None),
        };
        let mut b = GenericJointBuilder::new(mask)
            .local_frame1(pose_f32(&frame1))
            .local_frame2(pose_f32(&frame2))
            .contacts_enabled(false);
        if let Some(axis) = axis {
            let (lo, hi) = (j.limits.lower, j.limits.upper);
            if options.joint_limits
                && j.kind != JointKind::Continuous
                && lo.is_finite()
                && hi.is_finite()
            {
                if lo > hi {
                    return Err(invalid(
                        model,
                        format!("joint `{}` limit", j.name),
                        format!("lower {lo} > upper {hi}"),
                    ));
                }
                b = b.limits(axis, [lo as f32, hi as f32]);
            }
        }
        sim.multibody_joints
            .insert(link_bodies[j.parent], link_bodies[j.child], b.build(), true)
            .ok_or_else(|| {
                invalid(
                    model,
                    format!("joint `{}`", j.name),
                    "rapier rejected the joint".into(),
                )
            })?;
        if let Some(d) = j.dof {
            dof_joint[d] = ji;
        }
    }

    let root_link_id = sim
        .multibody_joints
        .rigid_body_link(link_bodies[0])
        .copied()
        .ok_or_else(|| invalid(model, "robot".into(), "needs at least one joint".into()))?;
    let mb_index = root_link_id.multibody;
    let mb_links: Vec<usize> = link_bodies
        .iter()
        .map(|h| sim.multibody_joints.rigid_body_link(*h).map(|l| l.id))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| invalid(model, "robot".into(), "the links are not one tree".into()))?;

    let mb = sim
        .multibody_joints
        .get_multibody_mut(mb_index)
        .ok_or_else(|| invalid(model, "robot".into(), "no multibody".into()))?;
    mb.set_self_contacts_enabled(options.self_collision == SelfCollision::NonAdjacent);
    // Settle the DoF layout (adds the free root's 6 DoFs), then put the bodies at q = 0.
    mb.forward_kinematics(&sim.bodies, true);
    mb.update_rigid_bodies(&mut sim.bodies, true);
    let mb_ndofs = mb.ndofs();

    let mut dofs = Vec::with_capacity(model.num_dofs());
    for (d, &ji) in dof_joint.iter().enumerate() {
        let j = &model.joints[ji];
        let link = mb.link(mb_links[j.child]).ok_or_else(|| {
            invalid(
                model,
                format!("joint `{}`", j.name),
                "missing multibody link".into(),
            )
        })?;
        let prismatic = j.kind == JointKind::Prismatic;
        dofs.push(DofSlot {
            child_link: j.child,
            parent_link: j.parent,
            prismatic,
            vel_index: link.assembly_id(),
            coord_axis: if prismatic { 0 } else { 3 },
            mb_link: mb_links[j.child],
            axis_child: v3(j.axis.normalize_or(DVec3::X)),
        });
        debug_assert_eq!(model.joints[ji].dof, Some(d));
    }
    // Rapier gives every angular DoF a default damping of 0.1: replace by the drives'.
    mb.damping_mut().fill(0.0);
    for (slot, d) in dofs.iter().zip(drives) {
        mb.damping_mut()[slot.vel_index] = d.damping as f32;
        mb.armature_mut()[slot.vel_index] = d.armature as f32;
        mb.frictions_mut()[slot.vel_index] = d.friction as f32;
    }

    let layout = Layout {
        num_links: model.links.len(),
        link_bodies,
        mb_links,
        mb_index,
        body_offset: body_offset.iter().map(|o| v3(*o)).collect(),
        nominal_mass: nominal,
        dofs,
        drives: drives.to_vec(),
        robot_colliders,
        floating,
        mb_ndofs,
        options: options.clone(),
    };
    Ok((layout, sim))
}
