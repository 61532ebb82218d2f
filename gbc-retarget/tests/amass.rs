//! AMASS `.npz` reading: synthetic files written with npyz in the AMASS layout.

use std::path::Path;

use approx::assert_abs_diff_eq;
use gbc_retarget::RetargetError;
use gbc_retarget::human::frames::{axis_angle_to_quat, heading};
use gbc_retarget::motion::amass::{AmassOptions, read_amass, read_amass_with, write_amass};
use glam::DVec3;
use npyz::WriterBuilder;

struct Amass<'a> {
    n: usize,
    width: usize,
    poses: Option<Vec<f64>>,
    trans: Option<Vec<f64>>,
    fps_key: &'a str,
    fps: Option<f64>,
    gender: Option<&'a str>,
    dmpls: bool,
}

impl Default for Amass<'_> {
    fn default() -> Self {
        Self {
            n: 4,
            width: 156,
            poses: None,
            trans: None,
            fps_key: "mocap_framerate",
            fps: Some(120.0),
            gender: Some("female"),
            dmpls: true,
        }
    }
}

fn poses_value(f: usize, k: usize) -> f64 {
    0.001 * (f * 7 + k) as f64 - 0.05
}

fn write(path: &Path, a: &Amass) {
    let opts = npyz::zip::write::FileOptions::default;
    let mut w = npyz::npz::NpzWriter::create(path).unwrap();
    let poses = a.poses.clone().unwrap_or_else(|| {
        (0..a.n * a.width)
            .map(|i| poses_value(i / a.width, i % a.width))
            .collect()
    });
    let mut arr = w
        .array::<f64>("poses", opts())
        .unwrap()
        .default_dtype()
        .shape(&[a.n as u64, a.width as u64])
        .begin_nd()
        .unwrap();
    arr.extend(poses).unwrap();
    arr.finish().unwrap();
    let trans = a
        .trans
        .clone()
        .unwrap_or_else(|| (0..a.n * 3).map(|i| i as f64 * 0.01).collect());
    let mut arr = w
        .array::<f64>("trans", opts())
        .unwrap()
        .default_dtype()
        .shape(&[a.n as u64, 3])
        .begin_nd()
        .unwrap();
    arr.extend(trans).unwrap();
    arr.finish().unwrap();
    // AMASS stores betas as float64[16], the frame rate as a 0-d float64 array.
    let mut arr = w
        .array::<f64>("betas", opts())
        .unwrap()
        .default_dtype()
        .shape(&[16])
        .begin_nd()
        .unwrap();
    arr.extend((0..16).map(|i| i as f64 * 0.1)).unwrap();
    arr.finish().unwrap();
    if let Some(fps) = a.fps {
        let mut arr = w
            .array::<f64>(a.fps_key, opts())
            .unwrap()
            .default_dtype()
            .shape(&[])
            .begin_nd()
            .unwrap();
        arr.push(&fps).unwrap();
        arr.finish().unwrap();
    }
    if let Some(g) = a.gender {
        // numpy writes np.array('female') as a 0-d '<U6' array.
        let dtype = npyz::DType::parse(&format!("'<U{}'", g.chars().count())).unwrap();
        let mut arr = w
            .array::<str>("gender", opts())
            .unwrap()
            .dtype(dtype)
            .shape(&[])
            .begin_nd()
            .unwrap();
        arr.push(g).unwrap();
        arr.finish().unwrap();
    }
    if a.dmpls {
        let mut arr = w
            .array::<f32>("dmpls", opts())
            .unwrap()
            .default_dtype()
            .shape(&[a.n as u64, 8])
            .begin_nd()
            .unwrap();
        arr.extend(vec![0.0f32; a.n * 8]).unwrap();
        arr.finish().unwrap();
    }
}

#[test]
fn reads_smplh_layout() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("walk_poses.npz");
    write(&path, &Amass::default());
    let clip = read_amass(&path).unwrap();
    assert_eq!(clip.num_frames(), 4);
    assert_eq!(clip.fps, 120.0);
    assert_eq!(clip.name, "walk_poses");
    assert_eq!(clip.gender.as_deref(), Some("female"));
    assert!(clip.has_hands);
    assert_eq!(clip.betas.as_ref().unwrap().len(), 16);
    assert_abs_diff_eq!(clip.betas.as_ref().unwrap()[3], 0.3, epsilon = 1e-12);
    for f in 0..4 {
        for j in 0..52 {
            let v = clip.rotations[f][j];
            assert_eq!(
                v,
                DVec3::new(
                    poses_value(f, 3 * j),
                    poses_value(f, 3 * j + 1),
                    poses_value(f, 3 * j + 2)
                )
            );
        }
        let t = |c: usize| (3 * f + c) as f64 * 0.01;
        assert_eq!(clip.root_translation[f], DVec3::new(t(0), t(1), t(2)));
    }
    // pelvis_rest (J0 of the SMPL model) is added to trans.
    let j0 = DVec3::new(0.001, -0.2, 0.03);
    let clip2 = read_amass_with(&path, &AmassOptions { pelvis_rest: j0 }).unwrap();
    assert_eq!(clip2.root_translation[2], clip.root_translation[2] + j0);
}

#[test]
fn body_only_and_alternative_keys() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("body.npz");
    write(
        &path,
        &Amass {
            width: 66,
            fps_key: "mocap_frame_rate",
            fps: Some(30.0),
            gender: None,
            dmpls: false,
            ..Default::default()
        },
    );
    let clip = read_amass(&path).unwrap();
    assert!(!clip.has_hands);
    assert_eq!(clip.fps, 30.0);
    assert_eq!(clip.gender, None);
    assert_eq!(
        clip.rotations[1][21],
        DVec3::new(poses_value(1, 63), poses_value(1, 64), poses_value(1, 65))
    );
    assert_eq!(clip.rotations[1][22], DVec3::ZERO);
}

#[test]
fn write_read_roundtrip_and_face_forward() {
    let dir = tempfile::tempdir().unwrap();
    let mut clip = gbc_retarget::motion::library::generate("walk_turn_left").unwrap();
    clip.gender = Some("male".into());
    let path = dir.path().join("roundtrip.npz");
    write_amass(&clip, &path).unwrap();
    let back = read_amass(&path).unwrap();
    assert_eq!(back.rotations, clip.rotations);
    assert_eq!(back.root_translation, clip.root_translation);
    assert_eq!(back.gender.as_deref(), Some("male"));
    // Heading of the last frame (turned ~4 rad); face_forward_x on a truncated copy starting
    // there makes its heading zero and keeps the first position.
    let mut tail = back.clone();
    let k = tail.num_frames() - 10;
    tail.rotations.drain(..k);
    tail.root_translation.drain(..k);
    let p0 = tail.root_translation[0];
    assert!(heading(axis_angle_to_quat(tail.rotations[0][0])).abs() > 0.5);
    tail.face_forward_x();
    assert_abs_diff_eq!(
        heading(axis_angle_to_quat(tail.rotations[0][0])),
        0.0,
        epsilon = 1e-9
    );
    assert_abs_diff_eq!(
        (tail.root_translation[0] - p0).length(),
        0.0,
        epsilon = 1e-12
    );
}

fn err_of(name: &str, a: Amass) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    write(&path, &a);
    let e = read_amass(&path).unwrap_err();
    let s = e.to_string();
    assert!(s.contains(name), "error does not name the file: {s}");
    s
}

#[test]
fn bad_inputs_name_file_and_key() {
    let s = err_of(
        "wide.npz",
        Amass {
            width: 100,
            ..Default::default()
        },
    );
    assert!(s.contains("poses") && s.contains("100"), "{s}");
    let mut poses: Vec<f64> = vec![0.0; 4 * 156];
    poses[2 * 156 + 5] = f64::NAN;
    let s = err_of(
        "nan.npz",
        Amass {
            poses: Some(poses),
            ..Default::default()
        },
    );
    assert!(s.contains("poses") && s.contains("frame 2"), "{s}");
    let mut trans = vec![0.0; 12];
    trans[10] = f64::INFINITY;
    let s = err_of(
        "inf.npz",
        Amass {
            trans: Some(trans),
            ..Default::default()
        },
    );
    assert!(s.contains("trans") && s.contains("frame 3"), "{s}");
    let s = err_of(
        "empty.npz",
        Amass {
            n: 0,
            ..Default::default()
        },
    );
    assert!(s.contains("poses") && s.contains("zero frames"), "{s}");
    let s = err_of(
        "fps0.npz",
        Amass {
            fps: Some(0.0),
            ..Default::default()
        },
    );
    assert!(
        s.contains("mocap_framerate") && s.contains("frame rate"),
        "{s}"
    );
    let s = err_of(
        "nofps.npz",
        Amass {
            fps: None,
            ..Default::default()
        },
    );
    assert!(
        s.contains("mocap_framerate") && s.contains("missing"),
        "{s}"
    );
}

#[test]
fn missing_key_and_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notrans.npz");
    {
        let opts = npyz::zip::write::FileOptions::default;
        let mut w = npyz::npz::NpzWriter::create(&path).unwrap();
        let mut arr = w
            .array::<f64>("poses", opts())
            .unwrap()
            .default_dtype()
            .shape(&[1, 156])
            .begin_nd()
            .unwrap();
        arr.extend(vec![0.0; 156]).unwrap();
        arr.finish().unwrap();
    }
    let e = read_amass(&path).unwrap_err();
    assert!(
        matches!(&e, RetargetError::MissingKey { key, .. } if key == "trans"),
        "{e}"
    );
    assert!(e.to_string().contains("notrans.npz"));
    let e = read_amass(dir.path().join("absent.npz")).unwrap_err();
    assert!(matches!(e, RetargetError::Io { .. }) && e.to_string().contains("absent.npz"));
}

#[test]
fn fortran_order_f32_poses_and_byte_string_gender() {
    // Some exporters write float32, Fortran-ordered arrays and `|S` byte strings.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fortran.npz");
    let (n, width) = (3usize, 66usize);
    {
        let opts = npyz::zip::write::FileOptions::default;
        let mut w = npyz::npz::NpzWriter::create(&path).unwrap();
        // Fortran order: column-major, element (f, k) at k * n + f.
        let mut col_major = vec![0.0f32; n * width];
        for f in 0..n {
            for k in 0..width {
                col_major[k * n + f] = poses_value(f, k) as f32;
            }
        }
        let mut arr = w
            .array::<f32>("poses", opts())
            .unwrap()
            .default_dtype()
            .shape(&[n as u64, width as u64])
            .order(npyz::Order::Fortran)
            .begin_nd()
            .unwrap();
        arr.extend(col_major).unwrap();
        arr.finish().unwrap();
        let mut arr = w
            .array::<f32>("trans", opts())
            .unwrap()
            .default_dtype()
            .shape(&[n as u64, 3])
            .begin_nd()
            .unwrap();
        arr.extend(vec![0.5f32; n * 3]).unwrap();
        arr.finish().unwrap();
        let mut arr = w
            .array::<i64>("mocap_framerate", opts())
            .unwrap()
            .default_dtype()
            .shape(&[])
            .begin_nd()
            .unwrap();
        arr.push(&60).unwrap();
        arr.finish().unwrap();
        let mut arr = w
            .array::<str>("gender", opts())
            .unwrap()
            .dtype(npyz::DType::parse("'|S4'").unwrap())
            .shape(&[])
            .begin_nd()
            .unwrap();
        arr.push("male").unwrap();
        arr.finish().unwrap();
    }
    let clip = read_amass(&path).unwrap();
    assert_eq!(clip.fps, 60.0);
    assert_eq!(clip.gender.as_deref(), Some("male"));
    assert_eq!(clip.betas, None);
    for f in 0..n {
        for j in 0..22 {
            for c in 0..3 {
                let want = poses_value(f, 3 * j + c) as f32 as f64;
                assert_eq!(clip.rotations[f][j][c], want);
            }
        }
    }
}
