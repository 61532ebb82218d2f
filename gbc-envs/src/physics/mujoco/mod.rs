//! The MuJoCo physics backend (cargo feature `mujoco`): one compiled `mjModel` shared by all
//! worlds, one `mjData` per world, worlds stepped in parallel with rayon behind
//! [`gbc_core::physics::PhysicsBackend`].
//!
//! - the model is either the MJCF exported from the [`RobotModel`]
//!   ([`gbc_core::robot::mjcf::to_mjcf`], via [`PhysicsBackend::build`]) or a user's MJCF
//!   ([`MujocoBackend::from_mjcf_file`]) whose joints and bodies are matched to the robot's by
//!   name;
//! - the joint PD runs as MuJoCo actuators (`gain`/`affine bias`, force range = effort), so
//!   with `implicitfast` the damping is integrated implicitly;
//! - external wrenches go to `xfrc_applied` (world frame, at the body CoM);
//! - worlds with non-nominal physical parameters get their own model copy at reset.
//!
//! MuJoCo is loaded from `.mujoco/lib` (provisioned by `cargo gbc setup`, see xtask).

mod layout;
mod world;

pub use layout::mjcf_options;
/// The MuJoCo bindings this backend is built on (for tests and advanced users).
pub use mujoco_rs;

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_core::snapshot::{SnapshotReader, SnapshotWriter};
use gbc_core::{CoreError, Result};
use mujoco_rs::prelude::{MjData, MjModel};
use rayon::prelude::*;
use std::path::Path;
use std::sync::Arc;

use crate::physics::rows::{self, StepInputs};
use layout::Layout;
use world::World;

pub struct MujocoBackend {
    layout: Layout,
    model: Arc<MjModel>,
    worlds: Vec<World>,
    /// Scratch of `reset_worlds`: the row each world resets to.
    reset_rows: Vec<usize>,
}

impl MujocoBackend {
    /// Bytes of heap held per world (mean over the worlds; the shared model not counted).
    pub fn approx_bytes_per_world(&self) -> usize {
        let total: usize = self.worlds.iter().map(|w| w.heap_bytes(&self.model)).sum();
        total / self.worlds.len().max(1)
    }

    /// Loads a user's MJCF file (meshes relative to it) for `model`: every robot link must be a
    /// body of the same name and every DoF a hinge/slide joint of the same name with an actuator
    /// on it; those actuators are rewritten to the PD law of `drives`, and the timestep and
    /// gravity are taken from `options`. Ground, contacts and joint limits stay the file's.
    pub fn from_mjcf_file(
        path: &Path,
        model: &RobotModel,
        drives: &[DofDrive],
        options: &PhysicsOptions,
        num_worlds: usize,
    ) -> Result<Self> {
        if !path.is_file() {
            return Err(CoreError::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "MJCF file not found"),
            ));
        }
        let mj = MjModel::from_xml(path)
            .map_err(|e| layout::mj_err(&format!("{}: MuJoCo compile", path.display()), e))?;
        Self::from_compiled(
            mj,
            model,
            drives,
            options,
            num_worlds,
            &path.display().to_string(),
        )
    }

    /// As [`MujocoBackend::from_mjcf_file`], from MJCF text (no external assets).
    pub fn from_mjcf_str(
        xml: &str,
        model: &RobotModel,
        drives: &[DofDrive],
        options: &PhysicsOptions,
        num_worlds: usize,
    ) -> Result<Self> {
        let mj = MjModel::from_xml_string(xml)
            .map_err(|e| layout::mj_err("MJCF text: MuJoCo compile", e))?;
        Self::from_compiled(mj, model, drives, options, num_worlds, "MJCF text")
    }

    fn from_compiled(
        mut mj: MjModel,
        model: &RobotModel,
        drives: &[DofDrive],
        options: &PhysicsOptions,
        num_worlds: usize,
        source: &str,
    ) -> Result<Self> {
        let layout = layout::build_layout(&mut mj, model, drives, options, source, true)?;
        // Derived constants after the actuator rewrite.
        // SAFETY: exclusive access to a valid model; a temporary data is made and freed here.
        unsafe {
            let m = mj.ffi_mut();
            let tmp = mujoco_rs::mujoco_c::mj_makeData(m);
            if tmp.is_null() {
                return Err(layout::mj_err(source, "mj_makeData failed"));
            }
            mujoco_rs::mujoco_c::mj_setConst(m, tmp);
            mujoco_rs::mujoco_c::mj_deleteData(tmp);
        }
        Self::with_layout(Arc::new(mj), layout, num_worlds)
    }

    fn with_layout(model: Arc<MjModel>, layout: Layout, num_worlds: usize) -> Result<Self> {
        let check = |what: &str, l: usize| {
            if l >= layout.num_links {
                Err(CoreError::Invalid {
                    context: format!("MuJoCo backend: {what}"),
                    message: format!("link {l} out of range ({} links)", layout.num_links),
                })
            } else {
                Ok(())
            }
        };
        for &f in &layout.options.feet {
            check("feet", f)?;
        }
        if let Some(t) = layout.options.torso_link {
            check("torso_link", t)?;
        }
        let worlds = (0..num_worlds)
            .map(|_| World::new(&layout, &model))
            .collect::<Result<Vec<_>>>()?;
        Ok(MujocoBackend {
            layout,
            model,
            worlds,
            reset_rows: Vec::with_capacity(num_worlds),
        })
    }

    /// The shared compiled model (nominal parameters).
    pub fn mj_model(&self) -> &MjModel {
        &self.model
    }

    /// World `i`'s data (for inspection).
    pub fn mj_data(&self, i: usize) -> Option<&MjData<Arc<MjModel>>> {
        self.worlds.get(i).map(|w| w.data())
    }

    /// MuJoCo body id of each robot link.
    pub fn link_bodies(&self) -> &[usize] {
        &self.layout.link_body
    }

    fn copy_out(&self, i: usize, comps: &mut Components) {
        let w = &self.worlds[i];
        let o = &w.out;
        let (d, l, f) = (
            self.layout.dof_act.len(),
            self.layout.num_links,
            o.foot_contact.len(),
        );
        comps.root.pos_w[3 * i..3 * i + 3].copy_from_slice(&o.root_pos);
        comps.root.quat_w[4 * i..4 * i + 4].copy_from_slice(&o.root_quat);
        comps.root.lin_vel_w[3 * i..3 * i + 3].copy_from_slice(&o.root_lin_w);
        comps.root.ang_vel_w[3 * i..3 * i + 3].copy_from_slice(&o.root_ang_w);
        comps.root.lin_vel_b[3 * i..3 * i + 3].copy_from_slice(&o.root_lin_b);
        comps.root.ang_vel_b[3 * i..3 * i + 3].copy_from_slice(&o.root_ang_b);
        comps.root.projected_gravity_b[3 * i..3 * i + 3].copy_from_slice(&o.gravity_b);
        comps.joints.pos[d * i..d * (i + 1)].copy_from_slice(&o.q);
        comps.joints.vel[d * i..d * (i + 1)].copy_from_slice(&o.qd);
        comps.joints.applied_torque[d * i..d * (i + 1)].copy_from_slice(&o.tau);
        comps.links.pos_w[3 * l * i..3 * l * (i + 1)].copy_from_slice(&o.link_pos);
        comps.links.quat_w[4 * l * i..4 * l * (i + 1)].copy_from_slice(&o.link_quat);
        comps.links.lin_vel_w[3 * l * i..3 * l * (i + 1)].copy_from_slice(&o.link_lin);
        comps.links.ang_vel_w[3 * l * i..3 * l * (i + 1)].copy_from_slice(&o.link_ang);
        comps.contacts.force_norm[l * i..l * (i + 1)].copy_from_slice(&o.contact_norm);
        comps.contacts.foot_contact[f * i..f * (i + 1)].copy_from_slice(&o.foot_contact);
        comps.invalid[i] = u8::from(w.invalid);
    }

    fn check_components(&self, comps: &Components) -> Result<()> {
        let (n, d, l) = (
            self.worlds.len(),
            self.layout.dof_act.len(),
            self.layout.num_links,
        );
        if comps.num_envs != n || comps.num_dofs != d || comps.num_links != l {
            return Err(CoreError::Invalid {
                context: "physics components".into(),
                message: format!(
                    "sized for {} envs x {} dofs x {} links, backend has {n} x {d} x {l}",
                    comps.num_envs, comps.num_dofs, comps.num_links
                ),
            });
        }
        Ok(())
    }
}

impl PhysicsBackend for MujocoBackend {
    fn build(
        model: &RobotModel,
        drives: &[DofDrive],
        options: &PhysicsOptions,
        num_worlds: usize,
    ) -> Result<Self> {
        let (mj, layout) = layout::compile_exported(model, drives, options)?;
        tracing::debug!(robot = %model.name, num_worlds, "MuJoCo backend built");
        Self::with_layout(mj, layout, num_worlds)
    }

    fn num_worlds(&self) -> usize {
        self.worlds.len()
    }

    fn num_dofs(&self) -> usize {
        self.layout.dof_act.len()
    }

    fn num_links(&self) -> usize {
        self.layout.num_links
    }

    fn options(&self) -> &PhysicsOptions {
        &self.layout.options
    }

    fn new_components(&self) -> Components {
        let mut c = Components::new(
            self.worlds.len(),
            self.layout.dof_act.len(),
            self.layout.num_links,
            self.layout.options.feet.clone(),
        );
        self.write_outputs(&mut c);
        c
    }

    fn step(&mut self, comps: &mut Components) {
        if self.check_components(comps).is_err() {
            tracing::error!("physics step skipped: components sized for another backend");
            return;
        }
        let (d, l) = (self.layout.dof_act.len(), self.layout.num_links);
        let layout = &self.layout;
        let c = &*comps;
        self.worlds.par_iter_mut().enumerate().for_each(|(i, w)| {
            let inp = StepInputs::of(c, i, d, l);
            w.control_step(layout, &inp);
        });
        self.write_outputs(comps);
    }

    fn reset_worlds(
        &mut self,
        ids: &[usize],
        state: &RobotStateBatch,
        comps: &mut Components,
    ) -> Result<()> {
        self.check_components(comps)?;
        let (d, l) = (self.layout.dof_act.len(), self.layout.num_links);
        let (layout, model) = (&self.layout, &self.model);
        rows::reset_each(
            &mut self.worlds,
            ids,
            state,
            &comps.params,
            d,
            l,
            &mut self.reset_rows,
            |w, row, params| w.reset(layout, model, row, params),
        )?;
        for &i in ids {
            self.copy_out(i, comps);
        }
        Ok(())
    }

    fn write_outputs(&self, comps: &mut Components) {
        if self.check_components(comps).is_err() {
            return;
        }
        for i in 0..self.worlds.len() {
            self.copy_out(i, comps);
        }
    }

    fn can_save_worlds(&self) -> bool {
        true
    }

    fn save_worlds(&self, w: &mut SnapshotWriter) -> Result<()> {
        rows::save_worlds(w, &self.worlds, World::save)
    }

    /// The physical parameters of world `i` are `comps.params`' row `i` (what its last reset
    /// applied: the reset events write them just before the reset).
    fn load_worlds(&mut self, r: &mut SnapshotReader, comps: &Components) -> Result<()> {
        self.check_components(comps)?;
        let (d, l) = (self.layout.dof_act.len(), self.layout.num_links);
        let (layout, model) = (&self.layout, &self.model);
        rows::load_worlds(r, &mut self.worlds, |i, w, b| {
            w.load(
                layout,
                model,
                &rows::ParamsRow::of(&comps.params, i, d, l),
                b,
            )
        })
    }
}
