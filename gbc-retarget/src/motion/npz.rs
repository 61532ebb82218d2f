//! Small typed access to `.npz` archives (npyz), shared by the AMASS and SMPL model readers:
//! numeric arrays of any float/int dtype as f64 in C order, and numpy unicode/byte strings.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use npyz::npz::NpzArchive;
use npyz::{DType, Order, TypeChar};

use crate::error::{Result, RetargetError};

pub(crate) struct Npz {
    pub path: PathBuf,
    archive: NpzArchive<BufReader<File>>,
}

/// A numeric array read as f64 in C (row-major) order.
pub(crate) struct Array {
    pub data: Vec<f64>,
    pub shape: Vec<u64>,
}

impl Npz {
    pub fn open(path: &Path) -> Result<Self> {
        let archive = NpzArchive::open(path).map_err(|e| RetargetError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            archive,
        })
    }

    /// Numeric array `key`, `Ok(None)` if absent.
    pub fn array(&mut self, key: &str) -> Result<Option<Array>> {
        let path = self.path.clone();
        let file = match self.archive.by_name(key) {
            Ok(Some(f)) => f,
            Ok(None) => return Ok(None),
            Err(e) => {
                return Err(RetargetError::BadArray {
                    path,
                    key: key.to_string(),
                    msg: e.to_string(),
                });
            }
        };
        let shape = file.shape().to_vec();
        let order = file.order();
        let DType::Plain(ts) = file.dtype() else {
            return Err(RetargetError::BadArray {
                path,
                key: key.into(),
                msg: "structured dtype, expected a numeric array".into(),
            });
        };
        let bad = |msg: String| RetargetError::BadArray {
            path: path.clone(),
            key: key.to_string(),
            msg,
        };
        let data: Vec<f64> = match (ts.type_char(), ts.size_field()) {
            (TypeChar::Float, 8) => file.into_vec::<f64>().map_err(|e| bad(e.to_string()))?,
            (TypeChar::Float, 4) => file
                .into_vec::<f32>()
                .map_err(|e| bad(e.to_string()))?
                .into_iter()
                .map(f64::from)
                .collect(),
            (TypeChar::Int, 8) => file
                .into_vec::<i64>()
                .map_err(|e| bad(e.to_string()))?
                .into_iter()
                .map(|v| v as f64)
                .collect(),
            (TypeChar::Int, 4) => file
                .into_vec::<i32>()
                .map_err(|e| bad(e.to_string()))?
                .into_iter()
                .map(f64::from)
                .collect(),
            (TypeChar::Uint, 8) => file
                .into_vec::<u64>()
                .map_err(|e| bad(e.to_string()))?
                .into_iter()
                .map(|v| v as f64)
                .collect(),
            (TypeChar::Uint, 4) => file
                .into_vec::<u32>()
                .map_err(|e| bad(e.to_string()))?
                .into_iter()
                .map(f64::from)
                .collect(),
            (TypeChar::Object, _) => {
                return Err(bad(
                    "is a pickled Python object array (e.g. a scipy.sparse matrix); npz readers \
                     cannot unpickle it: save it dense with numpy (np.asarray(x.todense()))"
                        .into(),
                ));
            }
            (c, s) => {
                return Err(bad(format!(
                    "unsupported dtype {c:?}{s}, expected float or int"
                )));
            }
        };
        let data = if order == Order::Fortran && shape.len() > 1 {
            fortran_to_c(&data, &shape)
        } else {
            data
        };
        Ok(Some(Array { data, shape }))
    }

    pub fn require(&mut self, key: &str) -> Result<Array> {
        self.array(key)?.ok_or_else(|| RetargetError::MissingKey {
            path: self.path.clone(),
            key: key.to_string(),
        })
    }

    /// A string array (numpy `<U…` or `|S…`, any shape; the first element), `Ok(None)` if
    /// absent.
    pub fn string(&mut self, key: &str) -> Result<Option<String>> {
        let path = self.path.clone();
        let file = match self.archive.by_name(key) {
            Ok(Some(f)) => f,
            Ok(None) => return Ok(None),
            Err(e) => {
                return Err(RetargetError::BadArray {
                    path,
                    key: key.to_string(),
                    msg: e.to_string(),
                });
            }
        };
        if file.uses_pickled_array() {
            return Err(RetargetError::BadArray {
                path,
                key: key.into(),
                msg: "is a pickled object array; save it as a numpy string (np.str_)".into(),
            });
        }
        let v = file
            .into_vec::<String>()
            .map_err(|e| RetargetError::BadArray {
                path: path.clone(),
                key: key.into(),
                msg: format!("expected a numpy string (<U or |S): {e}"),
            })?;
        Ok(v.into_iter().next())
    }
}

fn fortran_to_c(data: &[f64], shape: &[u64]) -> Vec<f64> {
    let shape: Vec<usize> = shape.iter().map(|&s| s as usize).collect();
    let n = data.len();
    let mut out = vec![0.0; n];
    let mut idx = vec![0usize; shape.len()];
    for (c, o) in out.iter_mut().enumerate() {
        // Decompose the C index, recompose as Fortran.
        let mut rem = c;
        for d in (0..shape.len()).rev() {
            idx[d] = rem % shape[d];
            rem /= shape[d];
        }
        let mut f = 0;
        for d in (0..shape.len()).rev() {
            f = f * shape[d] + idx[d];
        }
        *o = data[f];
    }
    out
}
