//! AMASS `.npz` reader (SMPL+H "G" release layout) and writer.
//!
//! Keys: `poses` `[N, 156]` (52 joints × axis-angle; `[N, 66]` = body only, hands zero),
//! `trans` `[N, 3]`, `betas` `[B]` (optional), `mocap_framerate` or `mocap_frame_rate` (scalar),
//! `gender` (numpy `<U…` string, optional), `dmpls` (optional, ignored: soft-tissue only).
//!
//! AMASS is z-up; `poses[:, :3]` is the pelvis' global orientation relative to the SMPL body
//! frame, which is exactly [`MotionClip`]'s convention, so rotations are copied unchanged.
//! SMPL rotates the body about the pelvis joint `J₀(β)` and then adds `trans`, so the pelvis
//! sits at `trans + J₀(β)`; pass `J₀` (from [`crate::human::SmplModel::joints`]) as
//! [`AmassOptions::pelvis_rest`] when you have the model, otherwise `trans` is used as the pelvis
//! position (J₀ is a few centimetres for the SMPL templates). The heading is kept; use
//! [`MotionClip::face_forward_x`] to start facing +x.

use std::path::Path;

use glam::DVec3;

use super::clip::MotionClip;
use super::npz::Npz;
use crate::error::{Result, RetargetError};
use crate::human::skeleton::{NUM_BODY_JOINTS, NUM_JOINTS};

/// Options of [`read_amass_with`].
#[derive(Debug, Clone, Default)]
pub struct AmassOptions {
    /// SMPL rest pelvis joint `J₀(β)` in the SMPL frame, added to `trans`.
    pub pelvis_rest: DVec3,
}

/// Reads an AMASS `.npz` with default options.
pub fn read_amass(path: impl AsRef<Path>) -> Result<MotionClip> {
    read_amass_with(path, &AmassOptions::default())
}

pub fn read_amass_with(path: impl AsRef<Path>, opts: &AmassOptions) -> Result<MotionClip> {
    let path = path.as_ref();
    let mut npz = Npz::open(path)?;
    let shape_err = |field: &str, expected: String, got: &[u64]| RetargetError::Shape {
        path: path.to_path_buf(),
        field: field.to_string(),
        expected,
        got: got.to_vec(),
    };
    let poses = npz.require("poses")?;
    if poses.shape.len() != 2 {
        return Err(shape_err(
            "poses",
            "[N, 156] or [N, 66]".into(),
            &poses.shape,
        ));
    }
    let (n, width) = (poses.shape[0] as usize, poses.shape[1] as usize);
    let has_hands = match width {
        w if w == NUM_JOINTS * 3 => true,
        w if w == NUM_BODY_JOINTS * 3 => false,
        _ => {
            return Err(shape_err(
                "poses",
                "[N, 156] (SMPL+H) or [N, 66] (body only); SMPL-X (165) is not supported".into(),
                &poses.shape,
            ));
        }
    };
    if n == 0 {
        return Err(RetargetError::NoFrames {
            path: path.to_path_buf(),
            field: "poses".into(),
        });
    }
    let trans = npz.require("trans")?;
    if trans.shape != [n as u64, 3] {
        return Err(shape_err("trans", format!("[{n}, 3]"), &trans.shape));
    }
    let (fps_key, fps) = match npz.array("mocap_framerate")? {
        Some(a) => ("mocap_framerate", a),
        None => match npz.array("mocap_frame_rate")? {
            Some(a) => ("mocap_frame_rate", a),
            None => {
                return Err(RetargetError::MissingKey {
                    path: path.to_path_buf(),
                    key: "mocap_framerate (or mocap_frame_rate)".into(),
                });
            }
        },
    };
    if fps.data.len() != 1 {
        return Err(shape_err(fps_key, "a scalar".into(), &fps.shape));
    }
    let fps_value = fps.data[0];
    if !(fps_value.is_finite() && fps_value > 0.0) {
        return Err(RetargetError::BadFps {
            path: path.to_path_buf(),
            field: fps_key.into(),
            value: fps_value,
        });
    }
    let betas = match npz.array("betas")? {
        Some(b) if b.shape.len() <= 2 => Some(b.data),
        Some(b) => return Err(shape_err("betas", "[B]".into(), &b.shape)),
        None => None,
    };
    if let Some(b) = &betas
        && b.iter().any(|x| !x.is_finite())
    {
        return Err(RetargetError::NonFinite {
            path: path.to_path_buf(),
            field: "betas".into(),
            frame: 0,
        });
    }
    let gender = npz.string("gender")?;

    let mut rotations = Vec::with_capacity(n);
    for f in 0..n {
        let row = &poses.data[f * width..(f + 1) * width];
        if row.iter().any(|x| !x.is_finite()) {
            return Err(RetargetError::NonFinite {
                path: path.to_path_buf(),
                field: "poses".into(),
                frame: f,
            });
        }
        let mut r = [DVec3::ZERO; NUM_JOINTS];
        for (j, c) in row.chunks_exact(3).enumerate() {
            r[j] = DVec3::new(c[0], c[1], c[2]);
        }
        rotations.push(r);
    }
    let mut root_translation = Vec::with_capacity(n);
    for (f, c) in trans.data.chunks_exact(3).enumerate() {
        let t = DVec3::new(c[0], c[1], c[2]);
        if !t.is_finite() {
            return Err(RetargetError::NonFinite {
                path: path.to_path_buf(),
                field: "trans".into(),
                frame: f,
            });
        }
        root_translation.push(t + opts.pelvis_rest);
    }
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let clip = MotionClip {
        name,
        source: Some(path.to_path_buf()),
        fps: fps_value,
        root_translation,
        rotations,
        has_hands,
        betas,
        gender,
    };
    clip.validate()?;
    Ok(clip)
}

/// Writes a clip in the AMASS layout (`poses` `[N, 156]` f64, `trans`, `betas`,
/// `mocap_framerate`, `gender` as `<U`), atomically (temp file + rename).
pub fn write_amass(clip: &MotionClip, path: impl AsRef<Path>) -> Result<()> {
    use npyz::WriterBuilder;
    let path = path.as_ref();
    clip.validate()?;
    let io = |e: std::io::Error| RetargetError::io(path, e);
    let tmp = path.with_extension("npz.tmp");
    {
        let mut w = npyz::npz::NpzWriter::create(&tmp).map_err(io)?;
        let opts = npyz::zip::write::FileOptions::default;
        let n = clip.num_frames() as u64;
        let poses: Vec<f64> = clip
            .rotations
            .iter()
            .flat_map(|r| r.iter().flat_map(|v| v.to_array()))
            .collect();
        let mut a = w
            .array::<f64>("poses", opts())
            .map_err(io)?
            .default_dtype()
            .shape(&[n, (NUM_JOINTS * 3) as u64])
            .begin_nd()
            .map_err(io)?;
        a.extend(poses).map_err(io)?;
        a.finish().map_err(io)?;
        let trans: Vec<f64> = clip
            .root_translation
            .iter()
            .flat_map(|v| v.to_array())
            .collect();
        let mut a = w
            .array::<f64>("trans", opts())
            .map_err(io)?
            .default_dtype()
            .shape(&[n, 3])
            .begin_nd()
            .map_err(io)?;
        a.extend(trans).map_err(io)?;
        a.finish().map_err(io)?;
        let betas = clip.betas.clone().unwrap_or_else(|| vec![0.0; 16]);
        let mut a = w
            .array::<f64>("betas", opts())
            .map_err(io)?
            .default_dtype()
            .shape(&[betas.len() as u64])
            .begin_nd()
            .map_err(io)?;
        a.extend(betas).map_err(io)?;
        a.finish().map_err(io)?;
        let mut a = w
            .array::<f64>("mocap_framerate", opts())
            .map_err(io)?
            .default_dtype()
            .shape(&[])
            .begin_nd()
            .map_err(io)?;
        a.push(&clip.fps).map_err(io)?;
        a.finish().map_err(io)?;
        let gender = clip.gender.clone().unwrap_or_else(|| "neutral".into());
        let len = gender.chars().count().max(1);
        let dtype = npyz::DType::parse(&format!("'<U{len}'")).map_err(io)?;
        let mut a = w
            .array::<str>("gender", opts())
            .map_err(io)?
            .dtype(dtype)
            .shape(&[])
            .begin_nd()
            .map_err(io)?;
        a.push(gender.as_str()).map_err(io)?;
        a.finish().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)?;
    Ok(())
}
