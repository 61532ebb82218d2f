//! One MuJoCo world (one `mjData`): control step, exact reset, divergence detection and the
//! read-out of its state in the frames of [`gbc_core::components`].

use gbc_core::physics::DofDrive;
use gbc_core::robot::mjcf;
use gbc_core::{CoreError, Result};
use glam::{DQuat, DVec3};
use mujoco_rs::mujoco_c::{self as c, mjData, mjModel};
use mujoco_rs::prelude::{MjData, MjModel};
use std::sync::Arc;

use super::layout::{Layout, NBIAS, NGAIN, arr, arr_mut, mj_err};
use crate::physics::rows::{ParamsRow, ResetRow, StepInputs};

impl ParamsRow<'_> {
    fn is_nominal(&self) -> bool {
        self.mass_scale.iter().all(|&s| s == 1.0)
            && self.payload == 0.0
            && self.com_offset.iter().all(|&x| x == 0.0)
            && self.friction_scale == 1.0
            && self.kp_scale.iter().all(|&s| s == 1.0)
            && self.kd_scale.iter().all(|&s| s == 1.0)
    }

    fn validate(&self) -> std::result::Result<(), String> {
        let pos = |v: f32| v.is_finite() && v >= 0.0;
        if !self.mass_scale.iter().all(|&s| s.is_finite() && s > 0.0) {
            return Err("mass_scale must be finite and > 0".into());
        }
        // A negative payload removes mass (Isaac Lab's `add_mass` over [-5, 5] kg, as rapier
        // accepts it); the torso mass left is checked where the model is randomized.
        if !self.payload.is_finite() || !self.com_offset.iter().all(|x| x.is_finite()) {
            return Err("payload and com_offset must be finite".into());
        }
        if !pos(self.friction_scale)
            || !self.kp_scale.iter().all(|&s| pos(s))
            || !self.kd_scale.iter().all(|&s| pos(s))
        {
            return Err("friction / kp / kd scales must be finite and >= 0".into());
        }
        Ok(())
    }
}

/// The state of one world in component-array layout (f32).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct Outputs {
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

impl Outputs {
    fn new(d: usize, l: usize, f: usize) -> Self {
        Outputs {
            root_quat: [1.0, 0.0, 0.0, 0.0],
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
            ..Default::default()
        }
    }
}

pub(crate) struct World {
    /// The model this world's data belongs to: the shared one, or a copy with this world's
    /// physical parameters.
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    /// Effective PD gains (drive x scale) and actuator gain `g` per DoF.
    kp: Vec<f64>,
    kd: Vec<f64>,
    gain: Vec<f64>,
    tau_acc: Vec<f64>,
    pub invalid: bool,
    pub out: Outputs,
    scratch: Outputs,
}

impl World {
    /// Heap of this world's `mjData` (its main buffer and arena; MuJoCo allocates both at
    /// `mj_makeData`), plus its own model copy when it has one.
    pub(crate) fn heap_bytes(&self, shared: &Arc<MjModel>) -> usize {
        let d = self.data.ffi();
        let own_model = if Arc::ptr_eq(&self.model, shared) {
            0
        } else {
            usize::try_from(self.model.ffi().nbuffer).unwrap_or(0)
        };
        usize::try_from(d.nbuffer).unwrap_or(0)
            + usize::try_from(d.narena).unwrap_or(0)
            + own_model
            + 8 * (self.kp.len() * 3)
    }
}

fn quat_of(q: &[f64]) -> DQuat {
    DQuat::from_xyzw(q[1], q[2], q[3], q[0])
}

impl World {
    pub fn new(lay: &Layout, shared: &Arc<MjModel>) -> Result<Self> {
        let data =
            MjData::try_new(shared.clone()).map_err(|e| mj_err("MuJoCo world: mj_makeData", e))?;
        let d = lay.dof_act.len();
        let out = Outputs::new(d, lay.num_links, lay.options.feet.len());
        let kp: Vec<f64> = lay.drives.iter().map(|dr| dr.stiffness).collect();
        let mut w = World {
            model: shared.clone(),
            data,
            gain: kp.iter().map(|&k| mjcf::actuator_gain(k)).collect(),
            kd: lay.drives.iter().map(|dr| dr.damping).collect(),
            kp,
            tau_acc: vec![0.0; d],
            invalid: false,
            scratch: out.clone(),
            out,
        };
        // Zero configuration (root at the origin or at the fixed pose), at rest.
        let (m, dat) = w.raw();
        // SAFETY: valid model and its data.
        unsafe { c::mj_forward(m, dat) };
        let mut out = std::mem::take(&mut w.out);
        w.read(lay, &mut out);
        w.out = out;
        Ok(w)
    }

    fn raw(&mut self) -> (*const mjModel, *mut mjData) {
        let m = self.model.ffi() as *const mjModel;
        // SAFETY: exclusive access through &mut self; MuJoCo only writes the data.
        let d = unsafe { self.data.ffi_mut() as *mut mjData };
        (m, d)
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// One control step; a world flagged invalid is left alone.
    pub fn control_step(&mut self, lay: &Layout, inp: &StepInputs) {
        if self.invalid {
            return;
        }
        let (m, d) = self.raw();
        // SAFETY: `m`/`d` are a valid model and its data; array sizes from the model.
        let (mr, dr) = unsafe { (&*m, &mut *d) };
        let (nu, nbody, nq, nv) = (
            mr.nu as usize,
            mr.nbody as usize,
            mr.nq as usize,
            mr.nv as usize,
        );
        let (ctrl, xfrc) = unsafe { (arr_mut(dr.ctrl, nu), arr_mut(dr.xfrc_applied, 6 * nbody)) };
        let mut finite = true;
        for (i, &a) in lay.dof_act.iter().enumerate() {
            let dv = DofDrive {
                stiffness: self.kp[i],
                damping: self.kd[i],
                ..lay.drives[i]
            };
            let u = mjcf::actuator_ctrl(
                &dv,
                inp.q_target[i] as f64,
                inp.qd_target[i] as f64,
                inp.tau_ff[i] as f64,
            );
            finite &= u.is_finite();
            ctrl[a] = u;
        }
        xfrc.fill(0.0);
        for (l, &b) in lay.link_body.iter().enumerate() {
            for k in 0..3 {
                xfrc[6 * b + k] = inp.force[3 * l + k] as f64;
                xfrc[6 * b + 3 + k] = inp.torque[3 * l + k] as f64;
            }
        }
        finite &= xfrc.iter().all(|x| x.is_finite());
        if !finite {
            tracing::warn!(
                "MuJoCo world: non-finite joint target or external wrench; world flagged invalid"
            );
            self.invalid = true;
            return;
        }
        let bad_qacc = c::mjtWarning::mjWARN_BADQACC as usize;
        let warned0 = dr.warning[bad_qacc].number;
        self.tau_acc.fill(0.0);
        for _ in 0..lay.steps_per_control {
            // SAFETY: as above.
            unsafe { c::mj_step(m, d) };
            let force = unsafe { arr((*d).actuator_force, nu) };
            for (i, &a) in lay.dof_act.iter().enumerate() {
                self.tau_acc[i] += force[a];
            }
        }
        // SAFETY: as above.
        let dr = unsafe { &mut *d };
        let (qpos, qvel) = unsafe { (arr(dr.qpos, nq), arr(dr.qvel, nv)) };
        // MuJoCo resets the data itself on a bad acceleration: the warning counter tells.
        if dr.warning[bad_qacc].number != warned0 || !qpos.iter().chain(qvel).all(|x| x.is_finite())
        {
            self.invalid = true;
            return;
        }
        // Contacts and constraint forces of the last step stay valid; positions and velocities
        // are brought to the end of the step for the read-out.
        unsafe {
            c::mj_kinematics(m, d);
            c::mj_comPos(m, d);
            c::mj_comVel(m, d);
        }
        let mut out = std::mem::take(&mut self.scratch);
        self.read(lay, &mut out);
        let n = lay.steps_per_control as f64;
        for (t, &acc) in out.tau.iter_mut().zip(&self.tau_acc) {
            *t = (acc / n) as f32;
        }
        let max = lay.options.max_speed as f32;
        let fast = out
            .link_lin
            .iter()
            .chain(&out.link_ang)
            .chain(&out.qd)
            .any(|v| v.is_nan() || v.abs() > max);
        if fast {
            self.invalid = true;
            self.scratch = out;
            return;
        }
        self.scratch = std::mem::replace(&mut self.out, out);
    }

    /// The world as bytes (postcard) for exact resume: MuJoCo's integration state (positions,
    /// velocities, actuator and warm-start state, applied forces, time), the torque accumulated
    /// over the last control step, the invalid flag and the last read-out.
    pub fn save(&self) -> std::result::Result<Vec<u8>, String> {
        let m = self.model.ffi() as *const mjModel;
        let d = self.data.ffi() as *const mjData;
        let sig = c::mjtState::mjSTATE_INTEGRATION as i32;
        // SAFETY: valid model and its data; the buffer has mj_stateSize entries.
        let n = unsafe { c::mj_stateSize(m, sig) } as usize;
        let mut state = vec![0.0f64; n];
        unsafe { c::mj_getState(m, d, state.as_mut_ptr(), sig) };
        postcard::to_allocvec(&(&state, &self.tau_acc, self.invalid, &self.out))
            .map_err(|e| e.to_string())
    }

    /// Restores [`World::save`] with the world's physical parameters `params` (a model copy is
    /// made as at reset when they are not nominal).
    pub fn load(
        &mut self,
        lay: &Layout,
        shared: &Arc<MjModel>,
        params: &ParamsRow,
        bytes: &[u8],
    ) -> std::result::Result<(), String> {
        type Saved = (Vec<f64>, Vec<f64>, bool, Outputs);
        let (state, tau_acc, invalid, out): Saved =
            postcard::from_bytes(bytes).map_err(|e| format!("not a world: {e}"))?;
        params.validate()?;
        if tau_acc.len() != self.tau_acc.len()
            || out.q.len() != self.out.q.len()
            || out.link_pos.len() != self.out.link_pos.len()
            || out.foot_contact.len() != self.out.foot_contact.len()
        {
            return Err(format!(
                "a world of another robot ({} DoFs, this one has {})",
                tau_acc.len(),
                self.tau_acc.len()
            ));
        }
        let sig = c::mjtState::mjSTATE_INTEGRATION as i32;
        // SAFETY: valid model.
        let n = unsafe { c::mj_stateSize(shared.ffi(), sig) } as usize;
        if state.len() != n {
            return Err(format!("{} state values, this model has {n}", state.len()));
        }
        self.set_params(lay, shared, params)
            .map_err(|e| e.to_string())?;
        let (m, d) = self.raw();
        // SAFETY: valid model and data, `state` of the model's state size; then the same
        // read-out kinematics as at the end of a control step.
        unsafe {
            c::mj_setState(m, d, state.as_ptr(), sig);
            c::mj_kinematics(m, d);
            c::mj_comPos(m, d);
            c::mj_comVel(m, d);
        }
        self.tau_acc = tau_acc;
        self.invalid = invalid;
        self.out = out;
        Ok(())
    }

    /// The gains and, when the parameters are not nominal, this world's own model copy (a new
    /// `mjData` when the model changes).
    fn set_params(
        &mut self,
        lay: &Layout,
        shared: &Arc<MjModel>,
        params: &ParamsRow,
    ) -> Result<()> {
        let d = lay.dof_act.len();
        for i in 0..d {
            self.kp[i] = lay.drives[i].stiffness * params.kp_scale[i] as f64;
            self.kd[i] = lay.drives[i].damping * params.kd_scale[i] as f64;
            self.gain[i] = mjcf::actuator_gain(self.kp[i]);
        }
        let model = if params.is_nominal() {
            shared.clone()
        } else {
            Arc::new(self.randomized_model(lay, shared, params)?)
        };
        if !Arc::ptr_eq(&model, &self.model) {
            self.data = MjData::try_new(model.clone())
                .map_err(|e| mj_err("MuJoCo reset: mj_makeData", e))?;
            self.model = model;
        }
        Ok(())
    }

    /// Puts the world exactly in `row` with the physical parameters `params`.
    pub fn reset(
        &mut self,
        lay: &Layout,
        shared: &Arc<MjModel>,
        row: &ResetRow,
        params: &ParamsRow,
    ) -> Result<()> {
        let bad = |message: String| CoreError::Invalid {
            context: "MuJoCo reset".into(),
            message,
        };
        params.validate().map_err(bad)?;
        let all = row
            .root_pos
            .iter()
            .chain(row.root_quat)
            .chain(row.root_lin_vel)
            .chain(row.root_ang_vel)
            .chain(row.q)
            .chain(row.qd);
        if !all.clone().all(|x| x.is_finite()) {
            return Err(bad("non-finite value in the reset state".into()));
        }
        let d = lay.dof_act.len();
        self.set_params(lay, shared, params)?;
        let (m, dp) = self.raw();
        // SAFETY: valid model and data; sizes from the model.
        unsafe { c::mj_resetData(m, dp) };
        let (mr, dr) = unsafe { (&*m, &mut *dp) };
        let (qpos, qvel) = unsafe {
            (
                arr_mut(dr.qpos, mr.nq as usize),
                arr_mut(dr.qvel, mr.nv as usize),
            )
        };
        if let Some((qa, va)) = lay.free {
            let q = [
                row.root_quat[0] as f64,
                row.root_quat[1] as f64,
                row.root_quat[2] as f64,
                row.root_quat[3] as f64,
            ];
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm.is_nan() || norm <= 1e-6 {
                return Err(bad("root quaternion has zero norm".into()));
            }
            for k in 0..3 {
                qpos[qa + k] = row.root_pos[k] as f64;
                qvel[va + k] = row.root_lin_vel[k] as f64;
            }
            for k in 0..4 {
                qpos[qa + 3 + k] = q[k] / norm;
            }
            // Free-joint angular velocity is in the body frame; the state's is in the world's.
            let r = quat_of(&qpos[qa + 3..qa + 7]);
            let w_b = r.conjugate()
                * DVec3::new(
                    row.root_ang_vel[0] as f64,
                    row.root_ang_vel[1] as f64,
                    row.root_ang_vel[2] as f64,
                );
            qvel[va + 3..va + 6].copy_from_slice(&w_b.to_array());
        }
        for i in 0..d {
            qpos[lay.dof_qpos[i]] = row.q[i] as f64;
            qvel[lay.dof_qvel[i]] = row.qd[i] as f64;
        }
        // SAFETY: as above.
        unsafe { c::mj_forward(m, dp) };
        let mut out = std::mem::take(&mut self.out);
        self.read(lay, &mut out);
        out.tau.fill(0.0);
        self.out = out;
        self.invalid = false;
        Ok(())
    }

    /// A copy of the shared model with this world's masses, CoM offset, friction and gains.
    fn randomized_model(
        &self,
        lay: &Layout,
        shared: &Arc<MjModel>,
        p: &ParamsRow,
    ) -> Result<MjModel> {
        let mut mm: MjModel = (**shared).clone();
        // SAFETY: exclusive access to a valid model copy; sizes from the model.
        let m = unsafe { mm.ffi_mut() };
        let (nbody, ngeom, nu) = (m.nbody as usize, m.ngeom as usize, m.nu as usize);
        let (mass, inertia, ipos, friction, gain, bias) = unsafe {
            (
                arr_mut(m.body_mass, nbody),
                arr_mut(m.body_inertia, 3 * nbody),
                arr_mut(m.body_ipos, 3 * nbody),
                arr_mut(m.geom_friction, 3 * ngeom),
                arr_mut(m.actuator_gainprm, NGAIN * nu),
                arr_mut(m.actuator_biasprm, NBIAS * nu),
            )
        };
        for (l, &b) in lay.link_body.iter().enumerate() {
            let s = p.mass_scale[l] as f64;
            mass[b] *= s;
            inertia[3 * b..3 * b + 3].iter_mut().for_each(|x| *x *= s);
        }
        if let Some(t) = lay.options.torso_link {
            let b = lay.link_body[t];
            // A point mass at the CoM: mass only, no inertia about the CoM.
            mass[b] += p.payload as f64;
            if mass[b] <= 0.0 {
                return Err(CoreError::Invalid {
                    context: "MuJoCo reset".into(),
                    message: format!(
                        "payload {} kg leaves the torso link a mass of {} kg (must stay > 0)",
                        p.payload, mass[b]
                    ),
                });
            }
            for k in 0..3 {
                ipos[3 * b + k] += p.com_offset[k] as f64;
            }
        }
        for &g in &lay.robot_geoms {
            friction[3 * g] *= p.friction_scale as f64;
        }
        for (i, &a) in lay.dof_act.iter().enumerate() {
            gain[NGAIN * a] = self.gain[i];
            bias[NBIAS * a + 1] = -self.kp[i];
            bias[NBIAS * a + 2] = -self.kd[i];
        }
        // Derived constants (subtree masses, inverse weights of the constraint solver).
        unsafe {
            let tmp = c::mj_makeData(m);
            if tmp.is_null() {
                return Err(mj_err("MuJoCo reset", "mj_makeData failed"));
            }
            c::mj_setConst(m, tmp);
            c::mj_deleteData(tmp);
        }
        Ok(mm)
    }

    /// Reads positions, velocities and contact forces (as computed in the data) into `out`.
    fn read(&mut self, lay: &Layout, out: &mut Outputs) {
        let (m, d) = self.raw();
        // SAFETY: valid model and data; sizes from the model.
        let (mr, dr) = unsafe { (&*m, &*d) };
        let (nbody, nq, nv, nu) = (
            mr.nbody as usize,
            mr.nq as usize,
            mr.nv as usize,
            mr.nu as usize,
        );
        let (xpos, xquat, qpos, qvel, force) = unsafe {
            (
                arr(dr.xpos, 3 * nbody),
                arr(dr.xquat, 4 * nbody),
                arr(dr.qpos, nq),
                arr(dr.qvel, nv),
                arr(dr.actuator_force, nu),
            )
        };
        for (l, &b) in lay.link_body.iter().enumerate() {
            for k in 0..3 {
                out.link_pos[3 * l + k] = xpos[3 * b + k] as f32;
            }
            for k in 0..4 {
                out.link_quat[4 * l + k] = xquat[4 * b + k] as f32;
            }
            let mut v = [0.0f64; 6];
            // SAFETY: valid model/data with com positions and velocities computed.
            unsafe {
                c::mj_objectVelocity(m, d, c::mjtObj::mjOBJ_BODY as i32, b as i32, &mut v, 0)
            };
            for k in 0..3 {
                out.link_ang[3 * l + k] = v[k] as f32;
                out.link_lin[3 * l + k] = v[3 + k] as f32;
            }
        }
        for (i, (&qa, &va)) in lay.dof_qpos.iter().zip(&lay.dof_qvel).enumerate() {
            out.q[i] = qpos[qa] as f32;
            out.qd[i] = qvel[va] as f32;
            out.tau[i] = force[lay.dof_act[i]] as f32;
        }
        let b = lay.link_body[0];
        let r = quat_of(&xquat[4 * b..4 * b + 4]);
        let (lin, ang) = (
            DVec3::from_slice(
                &out.link_lin[0..3]
                    .iter()
                    .map(|&x| x as f64)
                    .collect::<Vec<_>>(),
            ),
            DVec3::from_slice(
                &out.link_ang[0..3]
                    .iter()
                    .map(|&x| x as f64)
                    .collect::<Vec<_>>(),
            ),
        );
        let rt = r.conjugate();
        let f3 = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32];
        out.root_pos = [out.link_pos[0], out.link_pos[1], out.link_pos[2]];
        out.root_quat = [r.w as f32, r.x as f32, r.y as f32, r.z as f32];
        out.root_lin_w = f3(lin);
        out.root_ang_w = f3(ang);
        out.root_lin_b = f3(rt * lin);
        out.root_ang_b = f3(rt * ang);
        out.gravity_b = f3(rt * DVec3::NEG_Z);
        // Contact forces of the last constraint solve, summed per link.
        out.contact_norm.fill(0.0);
        let ncon = dr.ncon.max(0) as usize;
        let contacts = unsafe { arr(dr.contact, ncon) };
        let geom_body = unsafe { arr(mr.geom_bodyid, mr.ngeom as usize) };
        for (i, con) in contacts.iter().enumerate() {
            if con.efc_address < 0 {
                continue;
            }
            let mut f = [0.0f64; 6];
            // SAFETY: `i < ncon`.
            unsafe { c::mj_contactForce(m, d, i as i32, &mut f) };
            let norm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() as f32;
            for g in [con.geom1, con.geom2] {
                if let Some(l) = usize::try_from(g)
                    .ok()
                    .and_then(|g| lay.body_link[geom_body[g] as usize])
                {
                    out.contact_norm[l] += norm;
                }
            }
        }
        let thr = lay.options.contact_threshold as f32;
        for (f, &l) in lay.options.feet.iter().enumerate() {
            out.foot_contact[f] = u8::from(out.contact_norm[l] > thr);
        }
    }
}
