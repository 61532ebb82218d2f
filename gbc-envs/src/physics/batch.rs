//! [`RapierBackend`]: N independent rapier worlds, one per env, stepped in parallel.
//!
//! Each world is stepped single-threaded by one rayon task and only reads shared inputs, so the
//! result does not depend on the thread count or on scheduling. Outputs are written by each
//! world into its own preallocated buffers, then copied into the component arrays.

use gbc_core::components::Components;
use gbc_core::physics::{BaseMode, DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_core::snapshot::{SnapshotReader, SnapshotWriter};
use gbc_core::{CoreError, Result};
use rayon::prelude::*;

use super::rapier_world::{self, Layout, Sim};
use super::rows::{self, StepInputs};
use super::world::RobotWorld;

pub struct RapierBackend {
    layout: Layout,
    template: Sim,
    worlds: Vec<RobotWorld>,
    /// Scratch of `reset_worlds`: the row each world resets to.
    reset_rows: Vec<usize>,
}

impl RapierBackend {
    /// Bytes of heap held per world (rapier sets are estimated by their element counts).
    pub fn approx_bytes_per_world(&self) -> usize {
        let l = self.layout.num_links;
        let d = self.layout.dofs.len();
        let n = self.layout.mb_ndofs;
        // Multibody: mass matrix + LU (x2 augmented) + per-link jacobians (6 x n each).
        let mb = 4 * (4 * n * n + 6 * n * l + 8 * n);
        // Rigid bodies and colliders (~1 KiB each in rapier 0.36), own buffers.
        let sets = 1024 * (l + self.layout.robot_colliders.len() + 2);
        let own =
            4 * (6 * d + 3 * l + n) + std::mem::size_of::<RobotWorld>() + 4 * (16 * l + 3 * d);
        mb + sets + own
    }

    pub fn layout_dofs(&self) -> usize {
        self.layout.dofs.len()
    }

    /// Multibody generalized DoFs (root DoFs included).
    pub fn multibody_dofs(&self) -> usize {
        self.layout.mb_ndofs
    }

    fn copy_out(&self, i: usize, comps: &mut Components) {
        let w = &self.worlds[i];
        let o = &w.out;
        let (d, l, f) = (
            self.layout.dofs.len(),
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
            self.layout.dofs.len(),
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

impl PhysicsBackend for RapierBackend {
    fn build(
        model: &RobotModel,
        drives: &[DofDrive],
        options: &PhysicsOptions,
        num_worlds: usize,
    ) -> Result<Self> {
        let (layout, template) = rapier_world::build(model, drives, options)?;
        let worlds = (0..num_worlds)
            .map(|_| RobotWorld::new(&layout, &template))
            .collect();
        tracing::debug!(
            robot = %model.name,
            num_worlds,
            mb_dofs = layout.mb_ndofs,
            fixed = matches!(options.base, BaseMode::Fixed { .. }),
            "rapier backend built"
        );
        Ok(RapierBackend {
            layout,
            template,
            worlds,
            reset_rows: Vec::with_capacity(num_worlds),
        })
    }

    fn num_worlds(&self) -> usize {
        self.worlds.len()
    }

    fn num_dofs(&self) -> usize {
        self.layout.dofs.len()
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
            self.layout.dofs.len(),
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
        let (d, l) = (self.layout.dofs.len(), self.layout.num_links);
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
        let (d, l) = (self.layout.dofs.len(), self.layout.num_links);
        let (layout, template) = (&self.layout, &self.template);
        rows::reset_each(
            &mut self.worlds,
            ids,
            state,
            &comps.params,
            d,
            l,
            &mut self.reset_rows,
            |w, row, params| w.reset(layout, template, row, params),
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
        rows::save_worlds(w, &self.worlds, RobotWorld::save)
    }

    fn load_worlds(&mut self, r: &mut SnapshotReader, comps: &Components) -> Result<()> {
        self.check_components(comps)?;
        rows::load_worlds(r, &mut self.worlds, |_, w, b| w.load(b))
    }
}
