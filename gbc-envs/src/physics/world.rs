//! Stepping, reset and state read-out of one world.

use gbc_core::{CoreError, Result};
use glam::{Quat, Vec3};
use rapier3d::prelude::*;

use super::pd::{self, PdCommand};
use super::rapier_world::{Layout, Sim, scaled_mass};
use super::rows::{ParamsRow, ResetRow, StepInputs};

/// A world's outputs, in the component arrays' per-env layout.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct WorldOutputs {
    pub root_pos: [f32; 3],
    pub root_quat: [f32; 4],
    pub root_lin_w: [f32; 3],
    pub root_ang_w: [f32; 3],
    pub root_lin_b: [f32; 3],
    pub root_ang_b: [f32; 3],
    pub gravity_b: [f32; 3],
    pub q: Vec<f32>,
    pub qd: Vec<f32>,
    pub tau: Vec<f32>,
    pub link_pos: Vec<f32>,
    pub link_quat: Vec<f32>,
    pub link_lin: Vec<f32>,
    pub link_ang: Vec<f32>,
    pub contact_norm: Vec<f32>,
    pub foot_contact: Vec<u8>,
}

impl WorldOutputs {
    fn new(d: usize, l: usize, f: usize) -> Self {
        WorldOutputs {
            root_pos: [0.0; 3],
            root_quat: [1.0, 0.0, 0.0, 0.0],
            root_lin_w: [0.0; 3],
            root_ang_w: [0.0; 3],
            root_lin_b: [0.0; 3],
            root_ang_b: [0.0; 3],
            gravity_b: [0.0, 0.0, -1.0],
            q: vec![0.0; d],
            qd: vec![0.0; d],
            tau: vec![0.0; d],
            link_pos: vec![0.0; 3 * l],
            link_quat: vec![0.0; 4 * l],
            link_lin: vec![0.0; 3 * l],
            link_ang: vec![0.0; 3 * l],
            contact_norm: vec![0.0; l],
            foot_contact: vec![0; f],
        }
    }
}

pub(crate) struct RobotWorld {
    pub sim: Sim,
    pipeline: PhysicsPipeline,
    ccd: CCDSolver,
    /// Effective (randomized) gains per DoF.
    kp: Vec<f32>,
    kd: Vec<f32>,
    effort: Vec<f32>,
    cmds: Vec<PdCommand>,
    torque_sum: Vec<f32>,
    contact: Vec<Vec3>,
    disp: Vec<f32>,
    pub invalid: bool,
    pub out: WorldOutputs,
}

/// What [`RobotWorld::save`] writes: everything but the pipeline's per-step scratch (a fresh
/// pipeline steps a restored world to the same bits, as it does after a reset).
#[derive(serde::Serialize)]
struct SavedRef<'a> {
    sim: &'a Sim,
    kp: &'a [f32],
    kd: &'a [f32],
    effort: &'a [f32],
    cmds: &'a [PdCommand],
    torque_sum: &'a [f32],
    contact: &'a [Vec3],
    disp: &'a [f32],
    invalid: bool,
    out: &'a WorldOutputs,
}

/// [`SavedRef`] read back (postcard encodes a slice and a `Vec` alike).
#[derive(serde::Deserialize)]
struct Saved {
    sim: Sim,
    kp: Vec<f32>,
    kd: Vec<f32>,
    effort: Vec<f32>,
    cmds: Vec<PdCommand>,
    torque_sum: Vec<f32>,
    contact: Vec<Vec3>,
    disp: Vec<f32>,
    invalid: bool,
    out: WorldOutputs,
}

fn quat_wxyz(q: Quat) -> [f32; 4] {
    [q.w, q.x, q.y, q.z]
}

impl RobotWorld {
    pub fn new(layout: &Layout, template: &Sim) -> Self {
        let d = layout.dofs.len();
        let mut w = RobotWorld {
            sim: template.clone(),
            pipeline: PhysicsPipeline::new(),
            ccd: CCDSolver::new(),
            kp: layout.drives.iter().map(|d| d.stiffness as f32).collect(),
            kd: layout.drives.iter().map(|d| d.damping as f32).collect(),
            effort: layout
                .drives
                .iter()
                .map(|d| d.effort_limit as f32)
                .collect(),
            cmds: vec![PdCommand::default(); d],
            torque_sum: vec![0.0; d],
            contact: vec![Vec3::ZERO; layout.num_links],
            disp: vec![0.0; layout.mb_ndofs],
            invalid: false,
            out: WorldOutputs::new(d, layout.num_links, layout.options.feet.len()),
        };
        w.update_outputs(layout);
        w
    }

    /// One control step: `decimation` physics steps holding the inputs.
    pub fn control_step(&mut self, layout: &Layout, inp: &StepInputs) {
        if self.invalid {
            return;
        }
        self.torque_sum.fill(0.0);
        let n = layout.options.decimation;
        for k in 0..n {
            self.physics_step(layout, inp, k + 1 == n);
            if !self.state_is_valid(layout) {
                self.invalid = true;
                return;
            }
        }
        let inv = 1.0 / n as f32;
        self.torque_sum.iter_mut().for_each(|t| *t *= inv);
        self.update_outputs(layout);
    }

    fn physics_step(&mut self, layout: &Layout, inp: &StepInputs, last: bool) {
        let sim = &mut self.sim;
        let Some(mb) = sim.multibody_joints.get_multibody_mut(layout.mb_index) else {
            return;
        };
        // PD commands from the step-start state.
        for (i, slot) in layout.dofs.iter().enumerate() {
            let q = mb
                .link(slot.mb_link)
                .map_or(0.0, |l| l.joint().coords()[slot.coord_axis]);
            let qd = mb.generalized_velocity()[slot.vel_index];
            let cmd = pd::command(
                self.kp[i],
                self.kd[i],
                self.effort[i],
                inp.q_target[i],
                inp.qd_target[i],
                inp.tau_ff[i],
                q,
                qd,
            );
            mb.damping_mut()[slot.vel_index] = cmd.damping;
            self.cmds[i] = cmd;
        }
        // Forces are persistent in rapier: rewrite them every step.
        for (li, &h) in layout.link_bodies.iter().enumerate() {
            let rb = &mut sim.bodies[h];
            rb.reset_forces(false);
            rb.reset_torques(false);
            let f = Vec3::from_slice(&inp.force[3 * li..3 * li + 3]);
            let t = Vec3::from_slice(&inp.torque[3 * li..3 * li + 3]);
            if f != Vec3::ZERO {
                rb.add_force(f, false);
            }
            if t != Vec3::ZERO {
                rb.add_torque(t, false);
            }
        }
        for (slot, cmd) in layout.dofs.iter().zip(&self.cmds) {
            if cmd.explicit == 0.0 {
                continue;
            }
            let child = &sim.bodies[layout.link_bodies[slot.child_link]];
            let axis_w = *child.rotation() * slot.axis_child;
            if slot.prismatic {
                // Equal and opposite forces on one line: the parent gets the force at the
                // child's CoM so no spurious moment acts on the rest of the tree.
                let f = axis_w * cmd.explicit;
                let point = child.center_of_mass();
                sim.bodies[layout.link_bodies[slot.child_link]].add_force(f, false);
                sim.bodies[layout.link_bodies[slot.parent_link]]
                    .add_force_at_point(-f, point, false);
            } else {
                let t = axis_w * cmd.explicit;
                sim.bodies[layout.link_bodies[slot.child_link]].add_torque(t, false);
                sim.bodies[layout.link_bodies[slot.parent_link]].add_torque(-t, false);
            }
        }
        self.pipeline.step(
            sim.gravity,
            &sim.params,
            &mut sim.islands,
            &mut sim.broad_phase,
            &mut sim.narrow_phase,
            &mut sim.bodies,
            &mut sim.colliders,
            &mut sim.impulse_joints,
            &mut sim.multibody_joints,
            &mut sim.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        if let Some(mb) = sim.multibody_joints.get_multibody(layout.mb_index) {
            let v = mb.generalized_velocity();
            for (i, slot) in layout.dofs.iter().enumerate() {
                self.torque_sum[i] += pd::applied(self.cmds[i], v[slot.vel_index]);
            }
        }
        if last {
            self.accumulate_contacts(layout);
        }
    }

    fn accumulate_contacts(&mut self, layout: &Layout) {
        self.contact.fill(Vec3::ZERO);
        let inv_dt = 1.0 / self.sim.params.dt;
        for pair in self.sim.narrow_phase.contact_pairs() {
            if !pair.has_any_active_contact() {
                continue;
            }
            let f = pair.total_impulse() * inv_dt;
            for (c, sign) in [(pair.collider1, 1.0), (pair.collider2, -1.0)] {
                if let Some(col) = self.sim.colliders.get(c) {
                    let link = col.user_data as usize;
                    if link >= 1 && link <= layout.num_links {
                        self.contact[link - 1] += f * sign;
                    }
                }
            }
        }
    }

    fn state_is_valid(&self, layout: &Layout) -> bool {
        if !self.pipeline.quarantine().is_empty() {
            return false;
        }
        let Some(mb) = self.sim.multibody_joints.get_multibody(layout.mb_index) else {
            return false;
        };
        let max = layout.options.max_speed as f32;
        if !mb
            .generalized_velocity()
            .iter()
            .all(|v| v.is_finite() && v.abs() <= max)
        {
            return false;
        }
        layout.link_bodies.iter().all(|&h| {
            let p = self.sim.bodies[h].position();
            p.translation.is_finite() && p.rotation.is_finite()
        }) && layout.dofs.iter().all(|s| {
            mb.link(s.mb_link)
                .is_some_and(|l| l.joint().coords()[s.coord_axis].is_finite())
        })
    }

    /// Writes the current rapier state into `self.out`.
    pub fn update_outputs(&mut self, layout: &Layout) {
        let Some(mb) = self.sim.multibody_joints.get_multibody(layout.mb_index) else {
            return;
        };
        let v = mb.generalized_velocity();
        let out = &mut self.out;
        for li in 0..layout.num_links {
            let Some(link) = mb.link(layout.mb_links[li]) else {
                continue;
            };
            let body = link.local_to_world();
            let rb = &self.sim.bodies[layout.link_bodies[li]];
            // Body velocity (CoM linear, angular) = J v, from the final generalized velocities.
            let jac = mb.body_jacobian(layout.mb_links[li]);
            let mut tw = [0.0f32; 6];
            for (r, t) in tw.iter_mut().enumerate() {
                let mut s = 0.0;
                for c in 0..v.len() {
                    s += jac[(r, c)] * v[c];
                }
                *t = s;
            }
            let lin_com = Vec3::new(tw[0], tw[1], tw[2]);
            let ang = Vec3::new(tw[3], tw[4], tw[5]);
            let rot = body.rotation;
            let origin = body.translation - rot * layout.body_offset[li];
            let com = body.translation + rot * rb.local_center_of_mass();
            let lin = lin_com + ang.cross(origin - com);
            out.link_pos[3 * li..3 * li + 3].copy_from_slice(&origin.to_array());
            out.link_quat[4 * li..4 * li + 4].copy_from_slice(&quat_wxyz(rot));
            out.link_lin[3 * li..3 * li + 3].copy_from_slice(&lin.to_array());
            out.link_ang[3 * li..3 * li + 3].copy_from_slice(&ang.to_array());
            out.contact_norm[li] = self.contact[li].length();
        }
        out.root_pos.copy_from_slice(&out.link_pos[0..3]);
        out.root_quat.copy_from_slice(&out.link_quat[0..4]);
        out.root_lin_w.copy_from_slice(&out.link_lin[0..3]);
        out.root_ang_w.copy_from_slice(&out.link_ang[0..3]);
        let rq = Quat::from_xyzw(
            out.root_quat[1],
            out.root_quat[2],
            out.root_quat[3],
            out.root_quat[0],
        );
        let inv = rq.inverse();
        out.root_lin_b = (inv * Vec3::from_array(out.root_lin_w)).to_array();
        out.root_ang_b = (inv * Vec3::from_array(out.root_ang_w)).to_array();
        out.gravity_b = (inv * Vec3::NEG_Z).to_array();
        for (i, slot) in layout.dofs.iter().enumerate() {
            out.q[i] = mb
                .link(slot.mb_link)
                .map_or(0.0, |l| l.joint().coords()[slot.coord_axis]);
            out.qd[i] = v[slot.vel_index];
        }
        out.tau.copy_from_slice(&self.torque_sum);
        let threshold = layout.options.contact_threshold as f32;
        for (f, &link) in layout.options.feet.iter().enumerate() {
            out.foot_contact[f] = u8::from(out.contact_norm[link] > threshold);
        }
    }

    /// The world as bytes (postcard), for exact resume.
    pub fn save(&self) -> std::result::Result<Vec<u8>, String> {
        postcard::to_allocvec(&SavedRef {
            sim: &self.sim,
            kp: &self.kp,
            kd: &self.kd,
            effort: &self.effort,
            cmds: &self.cmds,
            torque_sum: &self.torque_sum,
            contact: &self.contact,
            disp: &self.disp,
            invalid: self.invalid,
            out: &self.out,
        })
        .map_err(|e| e.to_string())
    }

    /// Restores [`RobotWorld::save`]; the bytes must be of a world of the same robot and
    /// options (checked by gravity, time step, solver iterations and the body, collider and DoF
    /// counts), else nothing changes.
    pub fn load(&mut self, bytes: &[u8]) -> std::result::Result<(), String> {
        let s: Saved = postcard::from_bytes(bytes).map_err(|e| format!("not a world: {e}"))?;
        let same = s.sim.gravity == self.sim.gravity
            && s.sim.params.dt == self.sim.params.dt
            && s.sim.params.num_solver_iterations == self.sim.params.num_solver_iterations
            && s.sim.bodies.len() == self.sim.bodies.len()
            && s.sim.colliders.len() == self.sim.colliders.len()
            && s.sim.multibody_joints.multibodies().count()
                == self.sim.multibody_joints.multibodies().count()
            && s.kp.len() == self.kp.len()
            && s.kd.len() == self.kd.len()
            && s.effort.len() == self.effort.len()
            && s.cmds.len() == self.cmds.len()
            && s.torque_sum.len() == self.torque_sum.len()
            && s.contact.len() == self.contact.len()
            && s.disp.len() == self.disp.len()
            && s.out.q.len() == self.out.q.len()
            && s.out.link_pos.len() == self.out.link_pos.len()
            && s.out.foot_contact.len() == self.out.foot_contact.len();
        if !same {
            return Err(format!(
                "a world of another robot or physics options ({} bodies, {} DoFs; this one has \
                 {}, {}; or another gravity, time step or solver iterations)",
                s.sim.bodies.len(),
                s.kp.len(),
                self.sim.bodies.len(),
                self.kp.len()
            ));
        }
        self.sim = s.sim;
        self.pipeline = PhysicsPipeline::new();
        self.ccd = CCDSolver::new();
        self.kp = s.kp;
        self.kd = s.kd;
        self.effort = s.effort;
        self.cmds = s.cmds;
        self.torque_sum = s.torque_sum;
        self.contact = s.contact;
        self.disp = s.disp;
        self.invalid = s.invalid;
        self.out = s.out;
        Ok(())
    }

    /// Puts the world exactly in `row` with parameters `params`: a fresh copy of the template,
    /// so nothing of its history (contacts, warm starts, solver caches) remains.
    pub fn reset(
        &mut self,
        layout: &Layout,
        template: &Sim,
        row: &ResetRow,
        params: &ParamsRow,
    ) -> Result<()> {
        let all_finite = [
            row.root_pos,
            row.root_quat,
            row.root_lin_vel,
            row.root_ang_vel,
            row.q,
            row.qd,
        ]
        .iter()
        .all(|s| s.iter().all(|x| x.is_finite()))
            && params
                .mass_scale
                .iter()
                .chain(params.com_offset)
                .chain(params.kp_scale)
                .chain(params.kd_scale)
                .all(|x| x.is_finite())
            && params.payload.is_finite()
            && params.friction_scale.is_finite();
        if !all_finite {
            return Err(CoreError::Invalid {
                context: "physics reset".into(),
                message: "non-finite state or physical parameter".into(),
            });
        }
        if (params.payload != 0.0 || params.com_offset.iter().any(|&c| c != 0.0))
            && layout.options.torso_link.is_none()
        {
            return Err(CoreError::Invalid {
                context: "physics reset".into(),
                message: "payload / CoM offset randomization needs `torso_link` in the options"
                    .into(),
            });
        }
        self.sim.clone_from(template);
        self.pipeline = PhysicsPipeline::new();
        self.ccd = CCDSolver::new();
        self.invalid = false;
        self.torque_sum.fill(0.0);
        self.contact.fill(Vec3::ZERO);

        // Physical parameters.
        for (li, &h) in layout.link_bodies.iter().enumerate() {
            let torso = layout.options.torso_link == Some(li);
            let (payload, shift) = if torso {
                (params.payload, Vec3::from_slice(params.com_offset))
            } else {
                (0.0, Vec3::ZERO)
            };
            let scale = params.mass_scale[li];
            if scale != 1.0 || torso {
                let mp = scaled_mass(&layout.nominal_mass[li], scale, payload, shift);
                self.sim.bodies[h].set_additional_mass_properties(mp, false);
            }
        }
        if params.friction_scale != 1.0 {
            for &c in &layout.robot_colliders {
                let col = &mut self.sim.colliders[c];
                col.set_friction(col.friction() * params.friction_scale);
            }
        }
        for (i, d) in layout.drives.iter().enumerate() {
            self.kp[i] = d.stiffness as f32 * params.kp_scale[i];
            self.kd[i] = d.damping as f32 * params.kd_scale[i];
        }

        // Root pose: the rapier root body sits at the root link's CoM.
        let rq = Quat::from_xyzw(
            row.root_quat[1],
            row.root_quat[2],
            row.root_quat[3],
            row.root_quat[0],
        );
        if rq.length_squared() < 1e-12 {
            return Err(CoreError::Invalid {
                context: "physics reset".into(),
                message: "zero root quaternion".into(),
            });
        }
        let rq = rq.normalize();
        let root_origin = Vec3::from_slice(row.root_pos);
        if layout.floating {
            let body = Pose::from_parts(root_origin + rq * layout.body_offset[0], rq);
            self.sim.bodies[layout.link_bodies[0]].set_position(body, false);
        }

        let sim = &mut self.sim;
        let Some(mb) = sim.multibody_joints.get_multibody_mut(layout.mb_index) else {
            return Err(CoreError::Invalid {
                context: "physics reset".into(),
                message: "no multibody".into(),
            });
        };
        // Joint coordinates: subtract the current ones first so that the result is exactly `q`
        // (x + (-x) = 0 exactly, then 0 + q = q).
        self.disp.fill(0.0);
        for slot in &layout.dofs {
            let c = mb
                .link(slot.mb_link)
                .map_or(0.0, |l| l.joint().coords()[slot.coord_axis]);
            self.disp[slot.vel_index] = -c;
        }
        mb.apply_displacements(&self.disp);
        self.disp.fill(0.0);
        for (i, slot) in layout.dofs.iter().enumerate() {
            self.disp[slot.vel_index] = row.q[i];
        }
        mb.apply_displacements(&self.disp);
        mb.forward_kinematics(&sim.bodies, true);
        mb.update_rigid_bodies(&mut sim.bodies, true);

        let mut v = mb.generalized_velocity_mut();
        v.fill(0.0);
        if layout.floating {
            // Generalized root velocity is the CoM's, in the world frame.
            let w = Vec3::from_slice(row.root_ang_vel);
            let com_minus_origin = rq * layout.body_offset[0];
            let lin = Vec3::from_slice(row.root_lin_vel) + w.cross(com_minus_origin);
            for k in 0..3 {
                v[k] = lin[k];
                v[3 + k] = w[k];
            }
        }
        for (i, slot) in layout.dofs.iter().enumerate() {
            v[slot.vel_index] = row.qd[i];
        }
        for (i, slot) in layout.dofs.iter().enumerate() {
            mb.damping_mut()[slot.vel_index] = self.kd[i];
        }
        self.update_outputs(layout);
        Ok(())
    }
}
