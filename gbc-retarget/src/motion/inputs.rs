//! Where motion comes from: the `input=` forms every stage takes (a BVH or AMASS `.npz` file, a
//! folder searched recursively, `library`, `library:NAME,...` or one library clip name),
//! resolved to named sources with content hashes, and read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::{MotionClip, library};
use crate::error::{Result, RetargetError};

/// Where a clip comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    File(PathBuf),
    Library(String),
}

/// One input clip, named and hashed before it is read.
#[derive(Clone, Debug)]
pub struct Job {
    pub name: String,
    pub source: Source,
    /// SHA-256 of the file (of the library clip's name and this crate's version for a library
    /// clip): what caches and resumed runs key on.
    pub sha256: String,
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A dataset-safe clip name: letters, digits, `_`, `-`; everything else `_`.
pub fn sanitize(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "clip".into() } else { s }
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| RetargetError::io(dir, e))?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()
        .map_err(|e| RetargetError::io(dir, e))?;
    entries.sort();
    for p in entries {
        if p.is_dir() {
            walk(&p, out)?;
        } else if matches!(p.extension().and_then(|e| e.to_str()), Some("bvh" | "npz")) {
            out.push(p);
        }
    }
    Ok(())
}

/// The jobs of an `input=` argument, with unique names and source hashes.
pub fn resolve_inputs(input: &str) -> Result<Vec<Job>> {
    let lib = |names: Vec<String>| -> Result<Vec<Job>> {
        let known = library::clip_names();
        names
            .into_iter()
            .map(|n| {
                if !known.contains(&n.as_str()) {
                    return Err(RetargetError::UnknownClip {
                        name: n,
                        available: known.join(", "),
                    });
                }
                let sha = Sha256::digest(
                    format!("library:{n}:gbc-retarget {}", env!("CARGO_PKG_VERSION")).as_bytes(),
                );
                Ok(Job {
                    name: sanitize(&n),
                    source: Source::Library(n),
                    sha256: hex(&sha),
                })
            })
            .collect()
    };
    if input == "library" {
        return lib(library::clip_names()
            .iter()
            .map(|s| s.to_string())
            .collect());
    }
    if let Some(list) = input.strip_prefix("library:") {
        return lib(list.split(',').map(|s| s.trim().to_string()).collect());
    }
    let path = Path::new(input);
    let files = if path.is_dir() {
        let mut f = vec![];
        walk(path, &mut f)?;
        if f.is_empty() {
            return Err(RetargetError::Invalid {
                path: path.into(),
                field: "input".into(),
                msg: "no .bvh / .npz motion found in this folder".into(),
            });
        }
        f
    } else if path.is_file() {
        vec![path.to_path_buf()]
    } else if library::clip_names().contains(&input) {
        return lib(vec![input.to_string()]);
    } else {
        return Err(RetargetError::Invalid {
            path: path.into(),
            field: "input".into(),
            msg: format!(
                "not a file, a folder, `library`, `library:NAME,...` or a library clip ({})",
                library::clip_names().join(", ")
            ),
        });
    };
    let mut jobs = vec![];
    let mut seen = BTreeMap::<String, usize>::new();
    for f in files {
        let bytes = std::fs::read(&f).map_err(|e| RetargetError::io(&f, e))?;
        // Folder inputs keep their sub-path in the name (AMASS: subject/clip).
        let rel = if path.is_dir() {
            f.strip_prefix(path).unwrap_or(&f).with_extension("")
        } else {
            PathBuf::from(f.file_stem().unwrap_or_default())
        };
        let base = sanitize(&rel.to_string_lossy().replace(['/', '\\'], "__"));
        let k = seen.entry(base.clone()).or_insert(0);
        *k += 1;
        let name = if *k == 1 { base } else { format!("{base}_{k}") };
        jobs.push(Job {
            name,
            source: Source::File(f),
            sha256: hex(&Sha256::digest(&bytes)),
        });
    }
    Ok(jobs)
}

/// Reads a job's motion.
pub fn load_motion(source: &Source) -> Result<MotionClip> {
    match source {
        Source::Library(n) => library::generate(n),
        Source::File(f) => match f.extension().and_then(|e| e.to_str()) {
            Some("bvh") => Ok(super::bvh::read_bvh(f, &Default::default())?.clip),
            _ => super::amass::read_amass(f),
        },
    }
}

/// The clips of several inputs, in order (a training set's motion sets), except the jobs
/// `skip` names.
///
/// A file found in a folder that cannot be read is left out with a warning that names it and
/// the field at fault, and the rest goes on: AMASS folders carry `shape.npz` files without
/// `poses`, and one bad take should not stop a training run. A file named directly is the
/// user's choice, so its error is returned; so is an input that leaves no clip at all.
pub fn read_motion_sets(specs: &[String], skip: impl Fn(&Job) -> bool) -> Result<Vec<MotionClip>> {
    let mut clips = vec![];
    for spec in specs {
        let in_folder = Path::new(spec).is_dir();
        let (mut read, mut left_out) = (0usize, 0usize);
        for job in resolve_inputs(spec)?.iter().filter(|j| !skip(j)) {
            match load_motion(&job.source) {
                Ok(c) => {
                    clips.push(c);
                    read += 1;
                }
                Err(e) if in_folder => {
                    tracing::warn!("{spec}: left out of the training motions: {e}");
                    left_out += 1;
                }
                Err(e) => return Err(e),
            }
        }
        if in_folder && read == 0 && left_out > 0 {
            return Err(RetargetError::Invalid {
                path: spec.into(),
                field: "input".into(),
                msg: format!(
                    "none of its {left_out} motion files could be read (see the warnings)"
                ),
            });
        }
    }
    Ok(clips)
}

/// SHA-256 of every source of `specs`, in order: the identity of a set of motion sets.
pub fn motion_sets_sha256(specs: &[String]) -> Result<Vec<String>> {
    let mut out = vec![];
    for spec in specs {
        out.extend(resolve_inputs(spec)?.into_iter().map(|j| j.sha256));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_reads_what_it_can_and_a_named_file_must_read() {
        let dir = std::env::temp_dir().join(format!("gbc-inputs-{}", std::process::id()));
        let sub = dir.join("subject");
        std::fs::create_dir_all(&sub).unwrap();
        // An AMASS-like folder: one readable take and a `shape.npz`-like file without poses.
        let good = library::generate("idle").unwrap();
        crate::motion::amass::write_amass(&good, sub.join("take.npz")).unwrap();
        std::fs::write(sub.join("shape.npz"), b"not a zip").unwrap();

        let specs = vec![dir.to_string_lossy().into_owned()];
        let clips = read_motion_sets(&specs, |_| false).unwrap();
        assert_eq!(clips.len(), 1);
        assert_eq!(clips[0].num_frames(), good.num_frames());
        assert_eq!(motion_sets_sha256(&specs).unwrap().len(), 2);

        let bad = vec![sub.join("shape.npz").to_string_lossy().into_owned()];
        let e = read_motion_sets(&bad, |_| false).unwrap_err().to_string();
        assert!(e.contains("shape.npz"), "{e}");

        std::fs::remove_file(sub.join("take.npz")).unwrap();
        let e = read_motion_sets(&specs, |_| false).unwrap_err().to_string();
        assert!(e.contains("none of its 1 motion files"), "{e}");

        let lib = read_motion_sets(&["library:walk,squat".into()], |j| j.name == "walk").unwrap();
        assert_eq!(lib.len(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
