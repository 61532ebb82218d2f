//! One world's rows of the batched arrays, shared by both backends: what a world reads for a
//! control step, what it resets to and its physical parameters, and the checks of a reset batch.

use gbc_core::components::{Components, PhysicalParams};
use gbc_core::physics::RobotStateBatch;
use gbc_core::snapshot::{SnapshotReader, SnapshotWriter};
use gbc_core::{CoreError, Result};
use rayon::prelude::*;

/// Inputs of one world for one control step (slices of the component arrays).
pub(crate) struct StepInputs<'a> {
    pub q_target: &'a [f32],
    pub qd_target: &'a [f32],
    pub tau_ff: &'a [f32],
    /// `[L, 3]` world-frame force at each link's CoM.
    pub force: &'a [f32],
    /// `[L, 3]` world-frame torque.
    pub torque: &'a [f32],
}

impl<'a> StepInputs<'a> {
    /// World `i`'s row of `c` (`d` DoFs, `l` links).
    pub fn of(c: &'a Components, i: usize, d: usize, l: usize) -> Self {
        StepInputs {
            q_target: &c.targets.pos[d * i..d * (i + 1)],
            qd_target: &c.targets.vel[d * i..d * (i + 1)],
            tau_ff: &c.targets.effort[d * i..d * (i + 1)],
            force: &c.external.force[3 * l * i..3 * l * (i + 1)],
            torque: &c.external.torque[3 * l * i..3 * l * (i + 1)],
        }
    }
}

/// One world's state to reset to (slices of a `RobotStateBatch` row).
pub(crate) struct ResetRow<'a> {
    pub root_pos: &'a [f32],
    pub root_quat: &'a [f32],
    pub root_lin_vel: &'a [f32],
    pub root_ang_vel: &'a [f32],
    pub q: &'a [f32],
    pub qd: &'a [f32],
}

impl<'a> ResetRow<'a> {
    /// Row `r` of `state` (`d` DoFs).
    pub fn of(state: &'a RobotStateBatch, r: usize, d: usize) -> Self {
        ResetRow {
            root_pos: &state.root_pos[3 * r..3 * r + 3],
            root_quat: &state.root_quat[4 * r..4 * r + 4],
            root_lin_vel: &state.root_lin_vel[3 * r..3 * r + 3],
            root_ang_vel: &state.root_ang_vel[3 * r..3 * r + 3],
            q: &state.joint_pos[d * r..d * (r + 1)],
            qd: &state.joint_vel[d * r..d * (r + 1)],
        }
    }
}

/// One world's physical parameters (slices of `PhysicalParams`).
pub(crate) struct ParamsRow<'a> {
    pub mass_scale: &'a [f32],
    pub payload: f32,
    pub com_offset: &'a [f32],
    pub friction_scale: f32,
    pub kp_scale: &'a [f32],
    pub kd_scale: &'a [f32],
}

impl<'a> ParamsRow<'a> {
    /// World `i`'s parameters (`d` DoFs, `l` links).
    pub fn of(p: &'a PhysicalParams, i: usize, d: usize, l: usize) -> Self {
        ParamsRow {
            mass_scale: &p.mass_scale[l * i..l * (i + 1)],
            payload: p.payload[i],
            com_offset: &p.com_offset[3 * i..3 * i + 3],
            friction_scale: p.friction_scale[i],
            kp_scale: &p.kp_scale[d * i..d * (i + 1)],
            kd_scale: &p.kd_scale[d * i..d * (i + 1)],
        }
    }
}

/// Checks a reset of worlds `ids` to the rows of `state` (`d` DoFs, `num_worlds` worlds) and
/// writes into `row_of` the row each world resets to (`usize::MAX`: not reset; a world named
/// twice takes its last row, as resetting twice in order would). `row_of` is the backend's
/// scratch, so a reset allocates nothing once it has grown.
fn plan_reset(
    ids: &[usize],
    state: &RobotStateBatch,
    d: usize,
    num_worlds: usize,
    row_of: &mut Vec<usize>,
) -> Result<()> {
    let k = ids.len();
    let sizes = [
        (state.root_pos.len(), 3 * k, "root_pos"),
        (state.root_quat.len(), 4 * k, "root_quat"),
        (state.root_lin_vel.len(), 3 * k, "root_lin_vel"),
        (state.root_ang_vel.len(), 3 * k, "root_ang_vel"),
        (state.joint_pos.len(), d * k, "joint_pos"),
        (state.joint_vel.len(), d * k, "joint_vel"),
    ];
    for (got, want, name) in sizes {
        if got != want {
            return Err(CoreError::Invalid {
                context: format!("physics reset: state.{name}"),
                message: format!("{got} values for {k} worlds, expected {want}"),
            });
        }
    }
    if let Some(&bad) = ids.iter().find(|&&i| i >= num_worlds) {
        return Err(CoreError::Invalid {
            context: "physics reset".into(),
            message: format!("world {bad} out of range ({num_worlds} worlds)"),
        });
    }
    row_of.clear();
    row_of.resize(num_worlds, usize::MAX);
    for (r, &i) in ids.iter().enumerate() {
        row_of[i] = r;
    }
    Ok(())
}

/// Resets worlds `ids` of `worlds` to the rows of `state` with their parameters of `params`
/// (`d` DoFs, `l` links), after [`plan_reset`]'s checks: `reset` runs for each world named, in
/// parallel like the steps (a batch of falls would otherwise be serial work between two
/// parallel steps). `row_of` is the backend's scratch.
#[allow(clippy::too_many_arguments)]
pub(crate) fn reset_each<W: Send>(
    worlds: &mut [W],
    ids: &[usize],
    state: &RobotStateBatch,
    params: &PhysicalParams,
    d: usize,
    l: usize,
    row_of: &mut Vec<usize>,
    reset: impl Fn(&mut W, &ResetRow, &ParamsRow) -> Result<()> + Sync,
) -> Result<()> {
    plan_reset(ids, state, d, worlds.len(), row_of)?;
    let row_of = &*row_of;
    worlds
        .par_iter_mut()
        .enumerate()
        .filter(|(i, _)| row_of[*i] != usize::MAX)
        .try_for_each(|(i, w)| {
            reset(
                w,
                &ResetRow::of(state, row_of[i], d),
                &ParamsRow::of(params, i, d, l),
            )
        })
}

/// Exact resume, both backends: every world's bytes one after the other (`worlds`) and their
/// lengths (`world_bytes`), each world encoded by `save` in parallel.
pub(crate) fn save_worlds<W: Sync>(
    w: &mut SnapshotWriter,
    worlds: &[W],
    save: impl Fn(&W) -> std::result::Result<Vec<u8>, String> + Sync,
) -> Result<()> {
    let blobs = worlds
        .par_iter()
        .map(&save)
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| CoreError::Invalid {
            context: "physics".into(),
            message: format!("saving a world: {e}"),
        })?;
    let lens: Vec<u64> = blobs.iter().map(|b| b.len() as u64).collect();
    w.u64s("world_bytes", &lens);
    w.bytes("worlds", &blobs.concat());
    Ok(())
}

/// Restores [`save_worlds`]: `load` decodes world `i` from its bytes, in parallel. An error
/// names the first world that refused; any of the others may be restored already.
pub(crate) fn load_worlds<W: Send>(
    r: &mut SnapshotReader,
    worlds: &mut [W],
    load: impl Fn(usize, &mut W, &[u8]) -> std::result::Result<(), String> + Sync,
) -> Result<()> {
    let lens = r.u64s("world_bytes", Some(worlds.len()))?;
    let all = r.bytes("worlds", None)?;
    let mut blobs = Vec::with_capacity(lens.len());
    let mut at = 0usize;
    for &n in &lens {
        let piece = usize::try_from(n)
            .ok()
            .and_then(|n| at.checked_add(n))
            .and_then(|end| all.get(at..end).map(|p| (end, p)));
        let Some((end, p)) = piece else {
            return Err(r.error(
                "world_bytes",
                format!("the lengths overrun the {} bytes of `worlds`", all.len()),
            ));
        };
        blobs.push(p);
        at = end;
    }
    if at != all.len() {
        return Err(r.error(
            "worlds",
            format!("{} bytes, `world_bytes` adds up to {at}", all.len()),
        ));
    }
    let res: Vec<std::result::Result<(), String>> = worlds
        .par_iter_mut()
        .zip(blobs)
        .enumerate()
        .map(|(i, (w, b))| load(i, w, b))
        .collect();
    match res.into_iter().enumerate().find(|(_, r)| r.is_err()) {
        Some((i, Err(e))) => Err(r.error("worlds", format!("world {i}: {e}"))),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reset_plan_maps_worlds_to_their_last_row_and_rejects_bad_batches() {
        let d = 2;
        let state = RobotStateBatch::repeat(3, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], &[0.0; 2]);
        let mut row_of = Vec::new();
        plan_reset(&[4, 1, 4], &state, d, 6, &mut row_of).unwrap();
        assert_eq!(
            row_of,
            [usize::MAX, 1, usize::MAX, usize::MAX, 2, usize::MAX]
        );

        let err = plan_reset(&[0, 6, 1], &state, d, 6, &mut row_of).unwrap_err();
        assert!(err.to_string().contains("world 6 out of range"), "{err}");
        let err = plan_reset(&[0, 1], &state, d, 6, &mut row_of).unwrap_err();
        assert!(err.to_string().contains("state.root_pos"), "{err}");
        let err = plan_reset(&[0, 1, 2], &state, 3, 6, &mut row_of).unwrap_err();
        assert!(err.to_string().contains("state.joint_pos"), "{err}");
    }
}
