//! The reference dataset on disk: what the retargeting pipeline writes and the simulator's
//! reference data buffer reads (paper III-A.3 and IV-A).
//!
//! A dataset is a folder with one safetensors file per clip and a `manifest.json`. Each clip
//! holds per-frame arrays ([`KEYS`], all `f32`, frame-major) plus metadata (name, fps, names of
//! the DoFs, links and feet, cycle, provenance) in the safetensors header, so a clip file is
//! self-describing and readable from Python with `safetensors.numpy.load_file`.
//!
//! Conventions: world frame z up; quaternions `[w, x, y, z]`; `_w` is world frame, `_b` the
//! root (body) frame; `link_*` covers every link of the robot model in model order.

pub mod signals;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{CoreError, Result};

/// Version of the on-disk layout; bumped on any incompatible change.
pub const FORMAT_VERSION: u32 = 1;

/// File name of a dataset's manifest.
pub const MANIFEST_FILE: &str = "manifest.json";

/// The trailing shape of a key, in terms of the robot's sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Trailing {
    /// `[n, k]`
    Fixed(usize),
    /// `[n, dofs]`
    Dofs,
    /// `[n, links, k]`
    Links(usize),
    /// `[n, feet]`
    Feet,
    /// `[n, feet, k]`
    FeetBy(usize),
}

/// One per-frame array of a clip.
#[derive(Clone, Copy, Debug)]
pub struct KeySpec {
    pub name: &'static str,
    pub trailing: Trailing,
    pub meaning: &'static str,
}

/// Every array a clip holds. Differential quantities (`root_*_vel_b`) are stored so the
/// simulator can re-integrate the root from any start state.
pub const KEYS: &[KeySpec] = &[
    KeySpec {
        name: "root_pos_w",
        trailing: Trailing::Fixed(3),
        meaning: "root position, world frame (m)",
    },
    KeySpec {
        name: "root_quat_w",
        trailing: Trailing::Fixed(4),
        meaning: "root orientation [w, x, y, z], world frame",
    },
    KeySpec {
        name: "root_lin_vel_w",
        trailing: Trailing::Fixed(3),
        meaning: "root linear velocity, world frame (m/s)",
    },
    KeySpec {
        name: "root_ang_vel_w",
        trailing: Trailing::Fixed(3),
        meaning: "root angular velocity, world frame (rad/s)",
    },
    KeySpec {
        name: "root_lin_vel_b",
        trailing: Trailing::Fixed(3),
        meaning: "root linear velocity in the root frame (m/s)",
    },
    KeySpec {
        name: "root_ang_vel_b",
        trailing: Trailing::Fixed(3),
        meaning: "root angular velocity in the root frame (rad/s)",
    },
    KeySpec {
        name: "projected_gravity_b",
        trailing: Trailing::Fixed(3),
        meaning: "unit gravity direction in the root frame",
    },
    KeySpec {
        name: "root_height",
        trailing: Trailing::Fixed(1),
        meaning: "root height above the ground (m)",
    },
    KeySpec {
        name: "dof_pos",
        trailing: Trailing::Dofs,
        meaning: "joint positions (rad or m), in `dof_names` order",
    },
    KeySpec {
        name: "dof_vel",
        trailing: Trailing::Dofs,
        meaning: "joint velocities (rad/s or m/s)",
    },
    KeySpec {
        name: "link_pos_w",
        trailing: Trailing::Links(3),
        meaning: "link origin positions, world frame (m), in `link_names` order",
    },
    KeySpec {
        name: "link_quat_w",
        trailing: Trailing::Links(4),
        meaning: "link orientations [w, x, y, z], world frame",
    },
    KeySpec {
        name: "link_pos_b",
        trailing: Trailing::Links(3),
        meaning: "link positions relative to the root, in the root frame (m)",
    },
    KeySpec {
        name: "link_lin_vel_w",
        trailing: Trailing::Links(3),
        meaning: "link origin linear velocities, world frame (m/s)",
    },
    KeySpec {
        name: "feet_contact",
        trailing: Trailing::Feet,
        meaning: "1 when the foot is in contact (slow and low), else 0, in `feet` order",
    },
    KeySpec {
        name: "feet_phase",
        trailing: Trailing::FeetBy(2),
        meaning: "contact phase per foot as [sin, cos] (phase 0 at touch-down)",
    },
];

/// The spec of a key by name.
pub fn key_spec(name: &str) -> Option<&'static KeySpec> {
    KEYS.iter().find(|k| k.name == name)
}

/// One retargeted motion clip for one robot.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceClip {
    pub name: String,
    pub fps: f32,
    pub num_frames: usize,
    pub dof_names: Vec<String>,
    pub link_names: Vec<String>,
    /// Link names of the feet, in the order of `feet_*`.
    pub feet: Vec<String>,
    /// Longest cyclic subsequence `[i, j)`: frame `j` matches frame `i`.
    pub cycle: Option<[usize; 2]>,
    /// Name of the clip this one mirrors, if it is a mirrored copy.
    pub mirror_of: Option<String>,
    /// Free-form provenance (source file, pipeline version).
    pub source: String,
    /// Per-frame arrays by key, flattened frame-major.
    pub data: BTreeMap<String, Vec<f32>>,
}

impl ReferenceClip {
    pub fn num_dofs(&self) -> usize {
        self.dof_names.len()
    }

    pub fn num_links(&self) -> usize {
        self.link_names.len()
    }

    pub fn duration_s(&self) -> f32 {
        self.num_frames.saturating_sub(1) as f32 / self.fps
    }

    /// Number of `f32` per frame of `key`.
    pub fn width(&self, trailing: Trailing) -> usize {
        match trailing {
            Trailing::Fixed(k) => k,
            Trailing::Dofs => self.num_dofs(),
            Trailing::Links(k) => self.num_links() * k,
            Trailing::Feet => self.feet.len(),
            Trailing::FeetBy(k) => self.feet.len() * k,
        }
    }

    /// Full shape of `key` (e.g. `[n, links, 3]`).
    pub fn shape(&self, spec: &KeySpec) -> Vec<usize> {
        let n = self.num_frames;
        match spec.trailing {
            Trailing::Fixed(k) => vec![n, k],
            Trailing::Dofs => vec![n, self.num_dofs()],
            Trailing::Links(k) => vec![n, self.num_links(), k],
            Trailing::Feet => vec![n, self.feet.len()],
            Trailing::FeetBy(k) => vec![n, self.feet.len(), k],
        }
    }

    /// The array of `key`, or an error naming the clip.
    pub fn get(&self, key: &str) -> Result<&[f32]> {
        self.data
            .get(key)
            .map(Vec::as_slice)
            .ok_or_else(|| self.invalid(key, "missing"))
    }

    /// Frame `t` of `key`.
    pub fn frame(&self, key: &str, t: usize) -> Result<&[f32]> {
        let spec = key_spec(key).ok_or_else(|| self.invalid(key, "unknown key"))?;
        let w = self.width(spec.trailing);
        let a = self.get(key)?;
        a.get(t * w..(t + 1) * w)
            .ok_or_else(|| self.invalid(key, format!("no frame {t}")))
    }

    fn invalid(&self, key: &str, message: impl Into<String>) -> CoreError {
        CoreError::Invalid {
            context: format!("reference clip `{}`: key `{key}`", self.name),
            message: message.into(),
        }
    }

    /// Checks every key is present with its shape, values are finite, quaternions are unit and
    /// the cycle lies inside the clip.
    pub fn validate(&self) -> Result<()> {
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(self.invalid("fps", format!("must be > 0, got {}", self.fps)));
        }
        if self.num_frames < 2 {
            return Err(self.invalid(
                "num_frames",
                format!("need at least 2 frames, got {}", self.num_frames),
            ));
        }
        for spec in KEYS {
            let a = self.get(spec.name)?;
            let want = self.num_frames * self.width(spec.trailing);
            if a.len() != want {
                return Err(self.invalid(
                    spec.name,
                    format!(
                        "has {} values, shape {:?} needs {want}",
                        a.len(),
                        self.shape(spec)
                    ),
                ));
            }
            if let Some(i) = a.iter().position(|v| !v.is_finite()) {
                let w = self.width(spec.trailing).max(1);
                return Err(self.invalid(spec.name, format!("non-finite value at frame {}", i / w)));
            }
            if matches!(spec.trailing, Trailing::Fixed(4) | Trailing::Links(4)) {
                for (i, q) in a.chunks_exact(4).enumerate() {
                    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
                    if (n - 1.0).abs() > 1e-3 {
                        return Err(self.invalid(
                            spec.name,
                            format!("quaternion {i} has norm {n}, expected 1"),
                        ));
                    }
                }
            }
        }
        for extra in self.data.keys() {
            if key_spec(extra).is_none() {
                let hint = crate::config::closest(extra, KEYS.iter().map(|k| k.name))
                    .map(|c| format!(" (did you mean `{c}`?)"))
                    .unwrap_or_default();
                return Err(self.invalid(extra, format!("unknown key{hint}")));
            }
        }
        if let Some([i, j]) = self.cycle
            && !(i < j && j < self.num_frames)
        {
            return Err(self.invalid(
                "cycle",
                format!("[{i}, {j}] must satisfy i < j < {}", self.num_frames),
            ));
        }
        Ok(())
    }

    /// Serializes to safetensors bytes (arrays as f32 tensors, metadata in the header).
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        self.validate()?;
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = KEYS
            .iter()
            .map(|spec| {
                let a = &self.data[spec.name];
                let mut b = Vec::with_capacity(a.len() * 4);
                for v in a {
                    b.extend_from_slice(&v.to_le_bytes());
                }
                (spec.name.to_string(), self.shape(spec), b)
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(name, shape, b)| {
                safetensors::tensor::TensorView::new(
                    safetensors::Dtype::F32,
                    shape.clone(),
                    b.as_slice(),
                )
                .map(|v| (name.clone(), v))
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| self.invalid("*", format!("cannot serialize: {e}")))?;
        let mut meta = HashMap::new();
        meta.insert("format_version".into(), FORMAT_VERSION.to_string());
        meta.insert("name".into(), self.name.clone());
        meta.insert("fps".into(), self.fps.to_string());
        meta.insert("dof_names".into(), json(&self.dof_names));
        meta.insert("link_names".into(), json(&self.link_names));
        meta.insert("feet".into(), json(&self.feet));
        meta.insert("cycle".into(), json(&self.cycle));
        meta.insert("mirror_of".into(), json(&self.mirror_of));
        meta.insert("source".into(), self.source.clone());
        safetensors::serialize(views, Some(meta))
            .map_err(|e| self.invalid("*", format!("cannot serialize: {e}")))
    }

    /// Parses a clip from safetensors bytes; `path` names the file in errors.
    pub fn from_safetensors(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |field: &str, message: String| CoreError::Config {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| bad("header", format!("not a safetensors file: {e}")))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| bad("header", format!("not a safetensors file: {e}")))?;
        let meta = header
            .metadata()
            .clone()
            .ok_or_else(|| bad("__metadata__", "missing (not a GBC reference clip)".into()))?;
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(&format!("__metadata__.{k}"), "missing".into()))
        };
        let parse = |k: &str, s: String| -> Result<serde_json::Value> {
            serde_json::from_str(&s).map_err(|e| bad(&format!("__metadata__.{k}"), e.to_string()))
        };
        let version: u32 = field("format_version")?
            .parse()
            .map_err(|e| bad("__metadata__.format_version", format!("{e}")))?;
        if version != FORMAT_VERSION {
            return Err(bad(
                "__metadata__.format_version",
                format!("is {version}, this build reads {FORMAT_VERSION}"),
            ));
        }
        let names = |k: &str| -> Result<Vec<String>> {
            serde_json::from_value(parse(k, field(k)?)?)
                .map_err(|e| bad(&format!("__metadata__.{k}"), e.to_string()))
        };
        let fps: f32 = field("fps")?
            .parse()
            .map_err(|e| bad("__metadata__.fps", format!("{e}")))?;
        let cycle: Option<[usize; 2]> = serde_json::from_value(parse("cycle", field("cycle")?)?)
            .map_err(|e| bad("__metadata__.cycle", e.to_string()))?;
        let mirror_of: Option<String> =
            serde_json::from_value(parse("mirror_of", field("mirror_of")?)?)
                .map_err(|e| bad("__metadata__.mirror_of", e.to_string()))?;
        let mut data = BTreeMap::new();
        let mut num_frames = None;
        for (name, view) in st.tensors() {
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(bad(
                    &name,
                    format!("dtype {:?}, expected F32", view.dtype()),
                ));
            }
            let n = view.shape().first().copied().unwrap_or(0);
            if *num_frames.get_or_insert(n) != n {
                return Err(bad(&name, format!("has {n} frames, other keys differ")));
            }
            let v: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            data.insert(name, v);
        }
        let clip = ReferenceClip {
            name: field("name")?,
            fps,
            num_frames: num_frames.unwrap_or(0),
            dof_names: names("dof_names")?,
            link_names: names("link_names")?,
            feet: names("feet")?,
            cycle,
            mirror_of,
            source: field("source")?,
            data,
        };
        clip.validate().map_err(|e| bad("data", e.to_string()))?;
        // Shapes, not only lengths, must match (a transposed array has the right length).
        for spec in KEYS {
            let got = st
                .tensor(spec.name)
                .map(|v| v.shape().to_vec())
                .unwrap_or_default();
            if got != clip.shape(spec) {
                return Err(bad(
                    spec.name,
                    format!("shape {got:?}, expected {:?}", clip.shape(spec)),
                ));
            }
        }
        Ok(clip)
    }

    /// Writes the clip atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::atomic_write(path, &self.to_safetensors()?)
    }

    /// Reads and validates a clip file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
        Self::from_safetensors(&bytes, path)
    }
}

/// JSON text of plain data (names, options of integers): serializing these cannot fail.
fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// One clip's entry in the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClipEntry {
    pub name: String,
    /// File name relative to the dataset folder.
    pub file: String,
    pub num_frames: usize,
    pub duration_s: f32,
    pub cycle: Option<[usize; 2]>,
    pub mirror_of: Option<String>,
    /// Source motion file (or library clip name) and the SHA-256 of its bytes.
    pub source: String,
    pub source_sha256: Option<String>,
}

/// Shape and meaning of one key, for people and other tools reading the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyEntry {
    pub shape: Vec<String>,
    pub meaning: String,
}

/// `manifest.json` of a dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format_version: u32,
    pub robot: String,
    pub fps: f32,
    pub dof_names: Vec<String>,
    pub link_names: Vec<String>,
    pub feet: Vec<String>,
    pub keys: BTreeMap<String, KeyEntry>,
    pub clips: Vec<ClipEntry>,
    /// The pipeline configuration that produced the dataset (free-form JSON).
    #[serde(default)]
    pub pipeline: serde_json::Value,
    /// Version of the program that wrote the dataset.
    pub generator: String,
}

impl Manifest {
    /// An empty manifest for `robot` with the key table filled in.
    pub fn new(
        robot: &str,
        fps: f32,
        dof_names: Vec<String>,
        link_names: Vec<String>,
        feet: Vec<String>,
    ) -> Self {
        let keys = KEYS
            .iter()
            .map(|k| {
                let shape = match k.trailing {
                    Trailing::Fixed(n) => vec!["frames".into(), n.to_string()],
                    Trailing::Dofs => vec!["frames".into(), "dofs".into()],
                    Trailing::Links(n) => vec!["frames".into(), "links".into(), n.to_string()],
                    Trailing::Feet => vec!["frames".into(), "feet".into()],
                    Trailing::FeetBy(n) => vec!["frames".into(), "feet".into(), n.to_string()],
                };
                (
                    k.name.to_string(),
                    KeyEntry {
                        shape,
                        meaning: k.meaning.to_string(),
                    },
                )
            })
            .collect();
        Manifest {
            format_version: FORMAT_VERSION,
            robot: robot.to_string(),
            fps,
            dof_names,
            link_names,
            feet,
            keys,
            clips: Vec::new(),
            pipeline: serde_json::Value::Null,
            generator: format!("gbc {}", env!("CARGO_PKG_VERSION")),
        }
    }

    /// The manifest entry describing `clip` stored as `file`.
    pub fn entry(clip: &ReferenceClip, file: &str, source_sha256: Option<String>) -> ClipEntry {
        ClipEntry {
            name: clip.name.clone(),
            file: file.to_string(),
            num_frames: clip.num_frames,
            duration_s: clip.duration_s(),
            cycle: clip.cycle,
            mirror_of: clip.mirror_of.clone(),
            source: clip.source.clone(),
            source_sha256,
        }
    }

    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| CoreError::io(&path, e))?;
        let de = &mut serde_json::Deserializer::from_str(&text);
        let m: Manifest = serde_path_to_error::deserialize(de).map_err(|e| CoreError::Config {
            path: path.clone(),
            field: e.path().to_string(),
            message: e.inner().to_string(),
        })?;
        if m.format_version != FORMAT_VERSION {
            return Err(CoreError::Config {
                path,
                field: "format_version".into(),
                message: format!("is {}, this build reads {FORMAT_VERSION}", m.format_version),
            });
        }
        Ok(m)
    }

    /// Writes `manifest.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<()> {
        crate::io::atomic_write_json(&dir.join(MANIFEST_FILE), self)
    }
}

/// A whole dataset in memory.
#[derive(Clone, Debug)]
pub struct ReferenceDataset {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub clips: Vec<ReferenceClip>,
}

impl ReferenceDataset {
    /// Loads the manifest and every clip (in parallel), checking each clip against the
    /// manifest's robot layout.
    pub fn load(dir: &Path) -> Result<Self> {
        use rayon::prelude::*;
        let manifest = Manifest::load(dir)?;
        if manifest.clips.is_empty() {
            return Err(CoreError::Config {
                path: dir.join(MANIFEST_FILE),
                field: "clips".into(),
                message: "the dataset has no clips".into(),
            });
        }
        let clips = manifest
            .clips
            .par_iter()
            .map(|e| {
                let path = dir.join(&e.file);
                let clip = ReferenceClip::load(&path)?;
                let mismatch = |field: &str| CoreError::Config {
                    path: path.clone(),
                    field: field.to_string(),
                    message: format!("differs from {}", dir.join(MANIFEST_FILE).display()),
                };
                if clip.dof_names != manifest.dof_names {
                    return Err(mismatch("dof_names"));
                }
                if clip.link_names != manifest.link_names {
                    return Err(mismatch("link_names"));
                }
                if clip.feet != manifest.feet {
                    return Err(mismatch("feet"));
                }
                if (clip.fps - manifest.fps).abs() > 1e-3 {
                    return Err(mismatch("fps"));
                }
                Ok(clip)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ReferenceDataset {
            dir: dir.to_path_buf(),
            manifest,
            clips,
        })
    }
}
