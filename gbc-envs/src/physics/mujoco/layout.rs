//! The shared `mjModel` and the index maps between it and the [`RobotModel`]: robot link ->
//! MuJoCo body, DoF -> qpos / qvel address and actuator, and the nominal values that the
//! physical parameters ([`gbc_core::components::PhysicalParams`]) scale.

use gbc_core::physics::{BaseMode, DofDrive, PhysicsOptions, SelfCollision};
use gbc_core::robot::RobotModel;
use gbc_core::robot::mjcf::{self, MjcfBase, MjcfCollisions, MjcfIntegrator, MjcfOptions};
use gbc_core::{CoreError, Result};
use mujoco_rs::mujoco_c::{self as c, mjModel};
use mujoco_rs::prelude::MjModel;
use std::ffi::CString;
use std::sync::Arc;

/// Raw view of an `mjModel` array of `n` elements.
///
/// # Safety
/// `p` must point to at least `n` valid elements that outlive the returned slice.
pub(crate) unsafe fn arr<'a, T>(p: *const T, n: usize) -> &'a [T] {
    if n == 0 || p.is_null() {
        &[]
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts(p, n) }
    }
}

/// Mutable raw view; same contract as [`arr`], plus exclusive access.
pub(crate) unsafe fn arr_mut<'a, T>(p: *mut T, n: usize) -> &'a mut [T] {
    if n == 0 || p.is_null() {
        &mut []
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(p, n) }
    }
}

pub(crate) const NGAIN: usize = c::mjNGAIN as usize;
pub(crate) const NBIAS: usize = c::mjNBIAS as usize;

/// Everything a world needs besides its `mjData`.
pub(crate) struct Layout {
    pub options: PhysicsOptions,
    pub drives: Vec<DofDrive>,
    pub num_links: usize,
    /// MuJoCo body id of each robot link.
    pub link_body: Vec<usize>,
    /// Robot link of each MuJoCo body (a body that is no link maps to its nearest link
    /// ancestor; the world body and bodies outside the robot to `None`).
    pub body_link: Vec<Option<usize>>,
    pub dof_qpos: Vec<usize>,
    pub dof_qvel: Vec<usize>,
    pub dof_act: Vec<usize>,
    /// qpos / qvel address of the root's free joint (floating base).
    pub free: Option<(usize, usize)>,
    /// Geoms on robot bodies (their friction is scaled by `friction_scale`).
    pub robot_geoms: Vec<usize>,
    /// Physics steps per control step (`decimation * substeps`).
    pub steps_per_control: usize,
}

/// Converts a MuJoCo error into the crate's error type.
pub(crate) fn mj_err(context: &str, e: impl std::fmt::Display) -> CoreError {
    CoreError::Invalid {
        context: context.to_string(),
        message: e.to_string(),
    }
}

/// The exporter options that reproduce `options` in MJCF.
pub fn mjcf_options(options: &PhysicsOptions, drives: &[DofDrive]) -> MjcfOptions {
    let base = match options.base {
        BaseMode::Floating => MjcfBase::Floating {
            pos: [0.0; 3],
            quat: [1.0, 0.0, 0.0, 0.0],
        },
        BaseMode::Fixed { pos, quat } => MjcfBase::Fixed { pos, quat },
    };
    let collisions = match (options.ground.is_some(), options.self_collision) {
        (_, SelfCollision::NonAdjacent) => MjcfCollisions::All,
        (true, SelfCollision::Off) => MjcfCollisions::GroundOnly,
        (false, SelfCollision::Off) => MjcfCollisions::None,
    };
    MjcfOptions {
        timestep: options.dt / options.substeps as f64,
        integrator: MjcfIntegrator::ImplicitFast,
        gravity: options.gravity,
        base,
        ground_friction: options.ground.map(|g| g.friction),
        robot_friction: options.robot_friction,
        collisions,
        joint_limits: options.joint_limits,
        drives: Some(drives.to_vec()),
        ..MjcfOptions::default()
    }
}

fn name_id(m: &mjModel, obj: c::mjtObj, name: &str) -> Option<usize> {
    let cname = CString::new(name).ok()?;
    // SAFETY: `m` is a valid compiled model and `cname` a NUL-terminated string.
    let id = unsafe { c::mj_name2id(m, obj as i32, cname.as_ptr()) };
    usize::try_from(id).ok()
}

/// Builds the index maps of `model` inside a compiled `mj`. With `own_actuators`, the actuator
/// of each DoF is rewritten to the PD law of its drive (user MJCFs); exported models already
/// carry it.
pub(crate) fn build_layout(
    mj: &mut MjModel,
    model: &RobotModel,
    drives: &[DofDrive],
    options: &PhysicsOptions,
    source: &str,
    own_actuators: bool,
) -> Result<Layout> {
    let ctx = |what: &str| format!("MuJoCo model {source}: {what}");
    let bad = |what: &str, message: String| CoreError::Invalid {
        context: ctx(what),
        message,
    };
    options.validate(&ctx("options"))?;
    if drives.len() != model.num_dofs() {
        return Err(bad(
            "drives",
            format!("{} drives for {} DoFs", drives.len(), model.num_dofs()),
        ));
    }
    // SAFETY: exclusive access to a valid model; the arrays have the sizes MuJoCo documents.
    let m = unsafe { mj.ffi_mut() };
    let (nbody, njnt, nu, ngeom) = (
        m.nbody as usize,
        m.njnt as usize,
        m.nu as usize,
        m.ngeom as usize,
    );
    let (jnt_type, jnt_qposadr, jnt_dofadr, jnt_bodyid, body_parent, trnid, trntype, geom_body) = unsafe {
        (
            arr(m.jnt_type, njnt),
            arr(m.jnt_qposadr, njnt),
            arr(m.jnt_dofadr, njnt),
            arr(m.jnt_bodyid, njnt),
            arr(m.body_parentid, nbody),
            arr(m.actuator_trnid, 2 * nu),
            arr(m.actuator_trntype, nu),
            arr(m.geom_bodyid, ngeom),
        )
    };
    let mut link_body = Vec::with_capacity(model.links.len());
    for link in &model.links {
        let b = name_id(m, c::mjtObj::mjOBJ_BODY, &link.name).ok_or_else(|| {
            bad(
                &format!("link {}", link.name),
                "no body of that name".into(),
            )
        })?;
        link_body.push(b);
    }
    let mut body_link: Vec<Option<usize>> = vec![None; nbody];
    for (l, &b) in link_body.iter().enumerate() {
        body_link[b] = Some(l);
    }
    // Bodies are in tree order in MuJoCo (parent id < child id): inherit the parent's link.
    for b in 1..nbody {
        if body_link[b].is_none() {
            body_link[b] = body_link[body_parent[b] as usize];
        }
    }
    let root_body = link_body[0];
    let free_jnt = (0..njnt).find(|&j| {
        jnt_bodyid[j] as usize == root_body && jnt_type[j] == c::mjtJoint::mjJNT_FREE as i32
    });
    let free = match (options.base, free_jnt) {
        (BaseMode::Floating, Some(j)) => Some((jnt_qposadr[j] as usize, jnt_dofadr[j] as usize)),
        (BaseMode::Floating, None) => {
            return Err(bad(
                "root body",
                format!(
                    "a floating base needs a free joint on body {}",
                    model.links[0].name
                ),
            ));
        }
        (BaseMode::Fixed { .. }, Some(_)) => {
            return Err(bad(
                "root body",
                "a fixed base needs a model without a free joint on the root".into(),
            ));
        }
        (BaseMode::Fixed { .. }, None) => None,
    };
    let (mut dof_qpos, mut dof_qvel, mut dof_act) = (vec![], vec![], vec![]);
    for &j in &model.dofs {
        let name = &model.joints[j].name;
        let mj_j = name_id(m, c::mjtObj::mjOBJ_JOINT, name)
            .ok_or_else(|| bad(&format!("joint {name}"), "no joint of that name".into()))?;
        let t = jnt_type[mj_j];
        if t != c::mjtJoint::mjJNT_HINGE as i32 && t != c::mjtJoint::mjJNT_SLIDE as i32 {
            return Err(bad(
                &format!("joint {name}"),
                "must be a hinge or slide joint".into(),
            ));
        }
        let act = (0..nu)
            .find(|&a| trntype[a] == c::mjtTrn::mjTRN_JOINT as i32 && trnid[2 * a] as usize == mj_j)
            .ok_or_else(|| {
                bad(
                    &format!("joint {name}"),
                    "no actuator with a joint transmission on it".into(),
                )
            })?;
        dof_qpos.push(jnt_qposadr[mj_j] as usize);
        dof_qvel.push(jnt_dofadr[mj_j] as usize);
        dof_act.push(act);
    }
    if own_actuators {
        // SAFETY: as above; nu actuators with mjNGAIN / mjNBIAS parameters each.
        let (gaintype, biastype, dyntype, gain, bias, flim, frange, clim, gear) = unsafe {
            (
                arr_mut(m.actuator_gaintype, nu),
                arr_mut(m.actuator_biastype, nu),
                arr_mut(m.actuator_dyntype, nu),
                arr_mut(m.actuator_gainprm, NGAIN * nu),
                arr_mut(m.actuator_biasprm, NBIAS * nu),
                arr_mut(m.actuator_forcelimited, nu),
                arr_mut(m.actuator_forcerange, 2 * nu),
                arr_mut(m.actuator_ctrllimited, nu),
                arr_mut(m.actuator_gear, 6 * nu),
            )
        };
        for (d, &a) in dof_act.iter().enumerate() {
            let dr = &drives[d];
            gaintype[a] = c::mjtGain::mjGAIN_FIXED as i32;
            biastype[a] = c::mjtBias::mjBIAS_AFFINE as i32;
            dyntype[a] = c::mjtDyn::mjDYN_NONE as i32;
            gain[NGAIN * a..NGAIN * (a + 1)].fill(0.0);
            gain[NGAIN * a] = mjcf::actuator_gain(dr.stiffness);
            bias[NBIAS * a..NBIAS * (a + 1)].fill(0.0);
            bias[NBIAS * a + 1] = -dr.stiffness;
            bias[NBIAS * a + 2] = -dr.damping;
            clim[a] = false;
            gear[6 * a..6 * a + 6].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
            if dr.effort_limit.is_finite() {
                flim[a] = true;
                frange[2 * a] = -dr.effort_limit;
                frange[2 * a + 1] = dr.effort_limit;
            } else {
                flim[a] = false;
            }
        }
        m.opt.timestep = options.dt / options.substeps as f64;
        m.opt.gravity = options.gravity;
    }
    let robot_geoms = (0..ngeom)
        .filter(|&g| body_link[geom_body[g] as usize].is_some())
        .collect();
    Ok(Layout {
        options: options.clone(),
        drives: drives.to_vec(),
        num_links: model.links.len(),
        link_body,
        body_link,
        dof_qpos,
        dof_qvel,
        dof_act,
        free,
        robot_geoms,
        steps_per_control: options.decimation * options.substeps,
    })
}

/// The exported MJCF of `model`, compiled.
pub(crate) fn compile_exported(
    model: &RobotModel,
    drives: &[DofDrive],
    options: &PhysicsOptions,
) -> Result<(Arc<MjModel>, Layout)> {
    let source = model.source.display().to_string();
    options.validate(&format!("MuJoCo model {source}: options"))?;
    let xml = mjcf::to_mjcf(model, &mjcf_options(options, drives))?;
    let mut mj = MjModel::from_xml_string(&xml).map_err(|e| {
        mj_err(
            &format!("MuJoCo compile of the MJCF exported from {source}"),
            e,
        )
    })?;
    let layout = build_layout(&mut mj, model, drives, options, &source, false)?;
    Ok((Arc::new(mj), layout))
}
