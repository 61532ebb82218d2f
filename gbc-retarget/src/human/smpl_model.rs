//! Reader for a user-supplied SMPL+H model `.npz` (not shipped: licence-restricted) and the
//! SMPL shape-to-joint computation `J = J_regressor · (v_template + shapedirs · β)`.
//!
//! Expected keys: `v_template` `[V, 3]`, `shapedirs` `[V, 3, B]`, `J_regressor` `[J, V]` (dense;
//! the official pickles store a `scipy.sparse` matrix, which cannot be read from Rust — convert
//! it with `np.asarray(J_regressor.todense())`), `kintree_table` `[2, J]`.

use std::path::{Path, PathBuf};

use glam::DVec3;

use super::skeleton::{HumanSkeleton, NUM_JOINTS, SMPLH_PARENTS};
use crate::error::{Result, RetargetError};
use crate::motion::npz::Npz;

/// The shape part of an SMPL+H model.
#[derive(Debug, Clone)]
pub struct SmplModel {
    pub path: PathBuf,
    /// `[V][3]`.
    pub v_template: Vec<[f64; 3]>,
    /// `[V * 3 * B]` row-major.
    pub shapedirs: Vec<f64>,
    pub num_betas: usize,
    /// `[J * V]` row-major.
    pub j_regressor: Vec<f64>,
    pub num_joints: usize,
    /// Parent per joint (`-1` root), from `kintree_table[0]`.
    pub parents: Vec<i64>,
}

impl SmplModel {
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let mut npz = Npz::open(path)?;
        let shape_err = |field: &str, expected: &str, got: &[u64]| RetargetError::Shape {
            path: path.to_path_buf(),
            field: field.to_string(),
            expected: expected.to_string(),
            got: got.to_vec(),
        };
        let vt = npz.require("v_template")?;
        if vt.shape.len() != 2 || vt.shape[1] != 3 || vt.shape[0] == 0 {
            return Err(shape_err("v_template", "[V, 3]", &vt.shape));
        }
        let v = vt.shape[0] as usize;
        let sd = npz.require("shapedirs")?;
        if sd.shape.len() != 3 || sd.shape[0] as usize != v || sd.shape[1] != 3 {
            return Err(shape_err("shapedirs", &format!("[{v}, 3, B]"), &sd.shape));
        }
        let num_betas = sd.shape[2] as usize;
        let jr = npz.require("J_regressor")?;
        if jr.shape.len() != 2 || jr.shape[1] as usize != v {
            return Err(shape_err(
                "J_regressor",
                &format!("[J, {v}] (dense)"),
                &jr.shape,
            ));
        }
        let num_joints = jr.shape[0] as usize;
        let kt = npz.require("kintree_table")?;
        if kt.shape.len() != 2 || kt.shape[0] != 2 || kt.shape[1] as usize != num_joints {
            return Err(shape_err(
                "kintree_table",
                &format!("[2, {num_joints}]"),
                &kt.shape,
            ));
        }
        // SMPL stores the root's parent as 2^32-1 (uint32 -1); normalise to -1.
        let parents: Vec<i64> = kt.data[..num_joints]
            .iter()
            .map(|&p| {
                if p < 0.0 || p >= num_joints as f64 {
                    -1
                } else {
                    p as i64
                }
            })
            .collect();
        for (key, a) in [
            ("v_template", &vt.data),
            ("shapedirs", &sd.data),
            ("J_regressor", &jr.data),
        ] {
            if let Some(i) = a.iter().position(|x| !x.is_finite()) {
                return Err(RetargetError::Invalid {
                    path: path.to_path_buf(),
                    field: key.to_string(),
                    msg: format!("element {i} is not finite"),
                });
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            v_template: vt
                .data
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            shapedirs: sd.data,
            num_betas,
            j_regressor: jr.data,
            num_joints,
            parents,
        })
    }

    /// Rest joint positions in the SMPL frame for shape `betas` (missing trailing betas are
    /// zero, extra ones are an error): `J = J_regressor (v_template + shapedirs β)`.
    pub fn joints(&self, betas: &[f64]) -> Result<Vec<DVec3>> {
        if betas.len() > self.num_betas {
            return Err(RetargetError::Invalid {
                path: self.path.clone(),
                field: "betas".into(),
                msg: format!(
                    "{} betas given, the model has {}",
                    betas.len(),
                    self.num_betas
                ),
            });
        }
        let b = self.num_betas;
        let verts: Vec<DVec3> = self
            .v_template
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let mut p = [t[0], t[1], t[2]];
                for (c, pc) in p.iter_mut().enumerate() {
                    let base = (i * 3 + c) * b;
                    *pc += betas
                        .iter()
                        .enumerate()
                        .map(|(k, beta)| self.shapedirs[base + k] * beta)
                        .sum::<f64>();
                }
                DVec3::from_array(p)
            })
            .collect();
        let v = verts.len();
        Ok((0..self.num_joints)
            .map(|j| {
                let row = &self.j_regressor[j * v..(j + 1) * v];
                row.iter()
                    .zip(verts.iter())
                    .map(|(w, p)| *p * *w)
                    .sum::<DVec3>()
            })
            .collect())
    }

    /// The rest skeleton for `betas`; requires the SMPL+H tree (52 joints, SMPL+H parents).
    pub fn skeleton(&self, betas: &[f64]) -> Result<HumanSkeleton> {
        let parents_ok = self.num_joints == NUM_JOINTS
            && self
                .parents
                .iter()
                .zip(SMPLH_PARENTS.iter())
                .all(|(a, b)| *a == *b as i64);
        if !parents_ok {
            return Err(RetargetError::Invalid {
                path: self.path.clone(),
                field: "kintree_table".into(),
                msg: format!(
                    "not the SMPL+H tree ({} joints); only SMPL+H (52 joints) models are supported",
                    self.num_joints
                ),
            });
        }
        let j = self.joints(betas)?;
        let mut pos = [DVec3::ZERO; NUM_JOINTS];
        pos.copy_from_slice(&j);
        Ok(HumanSkeleton::from_rest_positions(&pos))
    }
}
