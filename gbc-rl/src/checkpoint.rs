//! Checkpoints: one safetensors file with the actor-critic (parameters and normalizer
//! statistics), the optimizer moments, the iteration, the learning rate and the trainer's
//! random-stream state, so a resumed run continues exactly where it stopped.
//!
//! Keys: `policy.<name>`, `optimizer.<name>`, `meta.iteration`, `meta.learning_rate`,
//! `meta.rng_state` (4 x u64 stored as i64), `meta.seed`, `meta.format_version`; optional
//! `meta.config` (the run's merged config, TOML text as u8),
//! `env.<name>` (f64: the environment's training state, curriculum levels and counters) and
//! `amp.<name>` (the AMP discriminator and its optimizer), `aux.<loss>.<name>` (the auxiliary
//! losses' state: DAgger's LoRA teacher and its optimizer, schedule counters).
//!
//! The episodes in flight go to a second file beside it, `episodes_<N>.safetensors` for
//! `model_<N>.safetensors` ([`episodes_path`], [`save_episodes`]): `episode.<key>` (the
//! environments mid-episode, `VecEnv::save_episodes`, plus the runner's episode trackers under
//! `episode.runner.*`; u64 arrays stored as i64 bit patterns, flags and bytes as u8),
//! `meta.iteration`, `meta.format_version`. Apart because they are large (~110 kB per rapier
//! world) and only the newest is needed to resume: the runner keeps the last one.
//! Written atomically: to a temporary file in the same directory, synced, then renamed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gbc_core::snapshot::{Array, Snapshot};
use tch::{Kind, Tensor};

use crate::{Result, RlError};

pub const FORMAT_VERSION: i64 = 1;

/// Everything read back from a checkpoint file.
#[derive(Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub policy: BTreeMap<String, Tensor>,
    pub optimizer: BTreeMap<String, Tensor>,
    pub iteration: usize,
    pub learning_rate: f64,
    pub rng_state: [u64; 4],
    pub seed: u64,
    /// `VecEnv::state_dict` at save time (empty in files written before it was kept).
    pub env: BTreeMap<String, Vec<f64>>,
    /// The AMP discriminator's tensors and optimizer state (empty without AMP).
    pub amp: BTreeMap<String, Tensor>,
    /// `<loss>.<name>` state of the auxiliary losses.
    pub aux: BTreeMap<String, Tensor>,
    /// The merged config of the run that wrote it (TOML), when the writer gave one.
    pub config: Option<String>,
}

/// What to write.
pub struct CheckpointData<'a> {
    pub policy: &'a [(String, Tensor)],
    pub optimizer: &'a [(String, Tensor)],
    pub iteration: usize,
    pub learning_rate: f64,
    pub rng_state: [u64; 4],
    pub seed: u64,
    pub env: &'a [(String, Vec<f64>)],
    pub amp: &'a [(String, Tensor)],
    pub aux: &'a [(String, Tensor)],
    pub config: Option<&'a str>,
}

/// Writes `path` atomically (temp file + fsync + rename).
pub fn save(path: impl AsRef<Path>, data: &CheckpointData<'_>) -> Result<()> {
    let path = path.as_ref();
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    for (n, t) in data.policy {
        tensors.push((format!("policy.{n}"), t.detach().contiguous()));
    }
    for (n, t) in data.optimizer {
        tensors.push((format!("optimizer.{n}"), t.detach().contiguous()));
    }
    for (n, v) in data.env {
        tensors.push((format!("env.{n}"), Tensor::from_slice(v)));
    }
    for (n, t) in data.amp {
        tensors.push((format!("amp.{n}"), t.detach().contiguous()));
    }
    for (n, t) in data.aux {
        tensors.push((format!("aux.{n}"), t.detach().contiguous()));
    }
    let rng: Vec<i64> = data.rng_state.iter().map(|&w| w as i64).collect();
    tensors.push((
        "meta.iteration".into(),
        Tensor::from_slice(&[data.iteration as i64]),
    ));
    tensors.push((
        "meta.learning_rate".into(),
        Tensor::from_slice(&[data.learning_rate]),
    ));
    tensors.push(("meta.rng_state".into(), Tensor::from_slice(&rng)));
    tensors.push(("meta.seed".into(), Tensor::from_slice(&[data.seed as i64])));
    if let Some(c) = data.config {
        tensors.push(("meta.config".into(), Tensor::from_slice(c.as_bytes())));
    }
    tensors.push((
        "meta.format_version".into(),
        Tensor::from_slice(&[FORMAT_VERSION]),
    ));

    write_atomic(path, &tensors)
}

/// `tensors` to `path` as safetensors: a temporary file in the same directory, synced, renamed.
fn write_atomic(path: &Path, tensors: &[(String, Tensor)]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| RlError::io(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let write = || -> Result<()> {
        Tensor::write_safetensors(tensors, &tmp)?;
        let f = std::fs::File::open(&tmp).map_err(|e| RlError::io(&tmp, e))?;
        f.sync_all().map_err(|e| RlError::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| RlError::io(path, e))
    };
    let r = write();
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// The episodes file beside the checkpoint `model`: `episodes_<N>.safetensors` for
/// `model_<N>.safetensors`, `episodes_<name>` for any other file name.
pub fn episodes_path(model: &Path) -> PathBuf {
    let name = model
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let rest = name.strip_prefix("model_").unwrap_or(&name);
    model.with_file_name(format!("episodes_{rest}"))
}

/// Writes the episodes in flight at `iteration` to `path` (atomically).
pub fn save_episodes(path: impl AsRef<Path>, iteration: usize, snap: &Snapshot) -> Result<()> {
    let mut tensors: Vec<(String, Tensor)> = snap
        .iter()
        .map(|(k, a)| {
            let t = match a {
                Array::F32(v) => Tensor::from_slice(v),
                Array::F64(v) => Tensor::from_slice(v),
                Array::U64(v) => {
                    Tensor::from_slice(&v.iter().map(|&x| x as i64).collect::<Vec<_>>())
                }
                Array::U8(v) => Tensor::from_slice(v),
            };
            (format!("episode.{k}"), t)
        })
        .collect();
    tensors.push((
        "meta.iteration".into(),
        Tensor::from_slice(&[iteration as i64]),
    ));
    tensors.push((
        "meta.format_version".into(),
        Tensor::from_slice(&[FORMAT_VERSION]),
    ));
    write_atomic(path.as_ref(), &tensors)
}

/// Reads [`save_episodes`]: the iteration and the snapshot.
pub fn load_episodes(path: impl AsRef<Path>) -> Result<(usize, Snapshot)> {
    let path = path.as_ref();
    let bad = |field: &str, message: String| RlError::Checkpoint {
        path: path.to_path_buf(),
        field: field.into(),
        message,
    };
    let all = Tensor::read_safetensors(path).map_err(|e| bad("file", e.to_string()))?;
    let mut snap = Snapshot::new();
    let (mut iteration, mut version) = (None, None);
    for (k, t) in all {
        let t = t.view([-1]);
        let wrong = |e: tch::TchError| bad(&k, e.to_string());
        if k == "meta.iteration" && t.numel() == 1 {
            iteration = Some(t.int64_value(&[0]));
        } else if k == "meta.format_version" && t.numel() == 1 {
            version = Some(t.int64_value(&[0]));
        } else if let Some(n) = k.strip_prefix("episode.") {
            let a = match t.kind() {
                Kind::Float => Array::F32(Vec::try_from(&t).map_err(wrong)?),
                Kind::Double => Array::F64(Vec::try_from(&t).map_err(wrong)?),
                Kind::Int64 => Array::U64(
                    Vec::<i64>::try_from(&t)
                        .map_err(wrong)?
                        .into_iter()
                        .map(|x| x as u64)
                        .collect(),
                ),
                Kind::Uint8 => Array::U8(Vec::try_from(&t).map_err(wrong)?),
                other => return Err(bad(&k, format!("{other:?} values"))),
            };
            snap.insert(n, a);
        } else {
            return Err(bad(&k, "unknown key".into()));
        }
    }
    match version {
        Some(FORMAT_VERSION) => {}
        v => {
            return Err(bad(
                "meta.format_version",
                format!("{v:?}, this build reads {FORMAT_VERSION}"),
            ));
        }
    }
    let iteration = iteration
        .filter(|&i| i >= 0)
        .ok_or_else(|| bad("meta.iteration", "missing or negative".into()))?;
    Ok((iteration as usize, snap))
}

/// Reads a checkpoint written by [`save`].
pub fn load(path: impl AsRef<Path>) -> Result<Checkpoint> {
    let path = path.as_ref();
    if !path.is_file() {
        return Err(RlError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such checkpoint"),
        ));
    }
    let bad = |field: &str, message: String| RlError::Checkpoint {
        path: path.to_path_buf(),
        field: field.into(),
        message,
    };
    let all = Tensor::read_safetensors(path).map_err(|e| bad("file", e.to_string()))?;
    let mut policy = BTreeMap::new();
    let mut optimizer = BTreeMap::new();
    let mut meta = BTreeMap::new();
    let mut env = BTreeMap::new();
    let mut amp = BTreeMap::new();
    let mut aux = BTreeMap::new();
    for (k, t) in all {
        if let Some(n) = k.strip_prefix("policy.") {
            policy.insert(n.to_string(), t);
        } else if let Some(n) = k.strip_prefix("optimizer.") {
            optimizer.insert(n.to_string(), t);
        } else if let Some(n) = k.strip_prefix("meta.") {
            meta.insert(n.to_string(), t);
        } else if let Some(n) = k.strip_prefix("env.") {
            let v = Vec::<f64>::try_from(t.to_kind(Kind::Double).view([-1]))
                .map_err(|e| bad(&k, e.to_string()))?;
            env.insert(n.to_string(), v);
        } else if let Some(n) = k.strip_prefix("amp.") {
            amp.insert(n.to_string(), t);
        } else if let Some(n) = k.strip_prefix("aux.") {
            aux.insert(n.to_string(), t);
        } else {
            return Err(bad(&k, "unknown key".into()));
        }
    }
    let get = |name: &str, numel: usize| -> Result<Tensor> {
        let t = meta
            .get(name)
            .ok_or_else(|| bad(&format!("meta.{name}"), "missing".into()))?;
        if t.numel() != numel {
            return Err(bad(
                &format!("meta.{name}"),
                format!("{} elements, expected {numel}", t.numel()),
            ));
        }
        Ok(t.shallow_clone())
    };
    let version = get("format_version", 1)?.int64_value(&[0]);
    if version != FORMAT_VERSION {
        return Err(bad(
            "meta.format_version",
            format!("{version}, this build reads {FORMAT_VERSION}"),
        ));
    }
    let iteration = get("iteration", 1)?.int64_value(&[0]);
    if iteration < 0 {
        return Err(bad("meta.iteration", format!("negative ({iteration})")));
    }
    let learning_rate = get("learning_rate", 1)?
        .to_kind(Kind::Double)
        .double_value(&[0]);
    if !(learning_rate > 0.0 && learning_rate.is_finite()) {
        return Err(bad(
            "meta.learning_rate",
            format!("{learning_rate} is not a positive number"),
        ));
    }
    let rng = Vec::<i64>::try_from(get("rng_state", 4)?.to_kind(Kind::Int64))
        .map_err(|e: tch::TchError| bad("meta.rng_state", e.to_string()))?;
    let rng_state = [rng[0] as u64, rng[1] as u64, rng[2] as u64, rng[3] as u64];
    let seed = get("seed", 1)?.int64_value(&[0]) as u64;
    let config = match meta.get("config") {
        None => None,
        Some(t) => {
            let b = Vec::<u8>::try_from(t.to_kind(Kind::Uint8).view([-1]))
                .map_err(|e| bad("meta.config", e.to_string()))?;
            Some(String::from_utf8(b).map_err(|e| bad("meta.config", e.to_string()))?)
        }
    };
    Ok(Checkpoint {
        path: path.to_path_buf(),
        policy,
        optimizer,
        iteration: iteration as usize,
        learning_rate,
        rng_state,
        seed,
        env,
        amp,
        aux,
        config,
    })
}
