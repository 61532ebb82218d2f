//! SMPL+H tree, parametric skeleton, SMPL model reader and FK (CPU vs tch, gradients).
// Index loops mirror the formulas being checked.
#![allow(clippy::needless_range_loop)]

use std::io::Write;

use approx::assert_abs_diff_eq;
use gbc_retarget::RetargetError;
use gbc_retarget::human::SmplModel;
use gbc_retarget::human::fk::{forward_kinematics, forward_kinematics_f32};
use gbc_retarget::human::fk_tch;
use gbc_retarget::human::frames::{SMPL_TO_WORLD, axis_angle_to_quat, quat_to_axis_angle};
use gbc_retarget::human::skeleton::{
    HumanSkeleton, NUM_JOINTS, NUM_SEGMENT_KINDS, NUM_SEGMENTS, SMPLH_JOINT_NAMES, SYMMETRIC_INDEX,
    Segment, SkeletonParams, joint, parent,
};
use glam::{DQuat, DVec3};
use npyz::WriterBuilder;
use tch::{Kind, Tensor};

/// Deterministic pseudo-random numbers in [-1, 1) (no RNG dependency needed).
fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

#[test]
fn tree_is_smplh() {
    assert_eq!(SMPLH_JOINT_NAMES.len(), 52);
    assert_eq!(SMPLH_JOINT_NAMES[20], "L_Wrist");
    assert_eq!(SMPLH_JOINT_NAMES[22], "L_Index1");
    assert_eq!(SMPLH_JOINT_NAMES[36], "L_Thumb3");
    assert_eq!(SMPLH_JOINT_NAMES[37], "R_Index1");
    assert_eq!(SMPLH_JOINT_NAMES[51], "R_Thumb3");
    // Topological order, every finger chain hangs off its own wrist.
    for j in 1..NUM_JOINTS {
        let p = parent(j).unwrap();
        assert!(p < j);
    }
    for j in 22..37 {
        let mut a = j;
        while a > 21 {
            a = parent(a).unwrap();
        }
        assert_eq!(a, joint::L_WRIST, "{}", SMPLH_JOINT_NAMES[j]);
    }
    for j in 37..52 {
        let mut a = j;
        while a > 21 {
            a = parent(a).unwrap();
        }
        assert_eq!(a, joint::R_WRIST);
    }
}

#[test]
fn parametric_skeleton_matches_winter_proportions() {
    let h = 1.80;
    let skel = SkeletonParams::with_height(h).skeleton();
    let p = skel.rest_positions();
    let stand = skel.standing_pelvis_height();
    let floor = |j: usize| p[j].y + stand;
    // Winter (2009) Fig. 4.1 heights above the floor, as fractions of H.
    assert_abs_diff_eq!(floor(joint::L_HIP) / h, 0.529, epsilon = 0.005);
    assert_abs_diff_eq!(floor(joint::L_KNEE) / h, 0.285, epsilon = 0.002);
    assert_abs_diff_eq!(floor(joint::L_ANKLE) / h, 0.039, epsilon = 0.002);
    assert_abs_diff_eq!(floor(joint::L_SHOULDER) / h, 0.818, epsilon = 0.005);
    assert_abs_diff_eq!(
        (p[joint::L_SHOULDER].x - p[joint::R_SHOULDER].x) / h,
        0.259,
        epsilon = 0.005
    );
    assert_abs_diff_eq!(
        (p[joint::L_ELBOW] - p[joint::L_SHOULDER]).length() / h,
        0.186,
        epsilon = 1e-9
    );
    assert_abs_diff_eq!(
        (p[joint::L_WRIST] - p[joint::L_ELBOW]).length() / h,
        0.146,
        epsilon = 1e-9
    );
    // Left/right mirror images; T-pose arms along +x (left) and -x (right).
    for j in 0..NUM_JOINTS {
        let name = SMPLH_JOINT_NAMES[j];
        if let Some(rest) = name.strip_prefix("L_") {
            let r = SMPLH_JOINT_NAMES
                .iter()
                .position(|n| *n == format!("R_{rest}"))
                .unwrap();
            assert_abs_diff_eq!(p[j].x, -p[r].x, epsilon = 1e-12);
            assert_abs_diff_eq!(p[j].y, p[r].y, epsilon = 1e-12);
        }
    }
    assert!(p[joint::L_WRIST].x > 0.5 && p[joint::R_WRIST].x < -0.5);
    // Feet point forward (+z), head above neck above pelvis.
    assert!(p[joint::L_FOOT].z > p[joint::L_ANKLE].z + 0.1);
    assert!(p[joint::HEAD].y > p[joint::NECK].y && p[joint::NECK].y > 0.4);
}

#[test]
fn parameter_vector_and_scales() {
    let mut kinds = [1.0; NUM_SEGMENT_KINDS];
    kinds[1] = 1.1; // thigh
    let params = SkeletonParams::from_symmetric(1.6, &kinds);
    let v = params.to_vector();
    assert_eq!(v.len(), 1 + NUM_SEGMENTS);
    assert_eq!(SkeletonParams::from_vector(&v).unwrap(), params);
    assert!(SkeletonParams::from_vector(&v[1..]).is_none());
    let skel = params.skeleton();
    let base = SkeletonParams::with_height(1.6).skeleton();
    assert_abs_diff_eq!(
        skel.offsets[joint::L_KNEE].length(),
        1.1 * base.offsets[joint::L_KNEE].length(),
        epsilon = 1e-12
    );
    assert_abs_diff_eq!(
        skel.offsets[joint::R_KNEE].length(),
        1.1 * base.offsets[joint::R_KNEE].length(),
        epsilon = 1e-12
    );
    assert_eq!(skel.offsets[joint::L_ANKLE], base.offsets[joint::L_ANKLE]);
    // Symmetric index: every sided pair shares a kind.
    let segs = Segment::all();
    assert_eq!(segs.len(), NUM_SEGMENTS);
    for (i, s) in segs.iter().enumerate() {
        assert_eq!(
            gbc_retarget::human::skeleton::SegmentKind::ALL[SYMMETRIC_INDEX[i]],
            s.kind
        );
        assert_eq!(s.index(), i);
    }
}

#[test]
fn cpu_fk_known_answers() {
    let skel = HumanSkeleton::default();
    let rest = skel.rest_positions();
    let root = DVec3::new(0.3, -0.2, 0.9);
    // Identity rotations: rest positions shifted by the root.
    let pose = forward_kinematics(&skel, &[DVec3::ZERO; NUM_JOINTS], root);
    for j in 0..NUM_JOINTS {
        assert_abs_diff_eq!(
            (pose.positions[j] - (rest[j] + root)).length(),
            0.0,
            epsilon = 1e-12
        );
    }
    // Left elbow bent 90° about +y (parent frame): the forearm turns from +x to -z.
    let mut aa = [DVec3::ZERO; NUM_JOINTS];
    aa[joint::L_ELBOW] = DVec3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0);
    let pose = forward_kinematics(&skel, &aa, DVec3::ZERO);
    let forearm = skel.offsets[joint::L_WRIST].length();
    let expected = rest[joint::L_ELBOW] + DVec3::new(0.0, 0.0, -forearm);
    assert_abs_diff_eq!(
        (pose.positions[joint::L_WRIST] - expected).length(),
        0.0,
        epsilon = 1e-12
    );
    // Root rotation SMPL_TO_WORLD: body up (y) becomes world z, body forward (z) world x.
    aa = [DVec3::ZERO; NUM_JOINTS];
    aa[0] = quat_to_axis_angle(SMPL_TO_WORLD);
    let pose = forward_kinematics(&skel, &aa, DVec3::ZERO);
    assert_abs_diff_eq!(
        pose.positions[joint::NECK].z,
        rest[joint::NECK].y,
        epsilon = 1e-12
    );
    assert_abs_diff_eq!(
        pose.positions[joint::L_FOOT].x,
        rest[joint::L_FOOT].z,
        epsilon = 1e-12
    );
    assert_abs_diff_eq!(
        pose.positions[joint::L_HIP].y,
        rest[joint::L_HIP].x,
        epsilon = 1e-12
    );
}

#[test]
fn axis_angle_roundtrip() {
    let mut seed = 7;
    for _ in 0..200 {
        let v = DVec3::new(lcg(&mut seed), lcg(&mut seed), lcg(&mut seed)) * 3.0;
        let q = axis_angle_to_quat(v);
        let back = axis_angle_to_quat(quat_to_axis_angle(q));
        assert!(q.dot(back).abs() > 1.0 - 1e-12);
    }
    assert_eq!(quat_to_axis_angle(DQuat::IDENTITY), DVec3::ZERO);
}

fn random_pose(seed: &mut u64, frames: usize, scale: f64) -> (Vec<f64>, Vec<f64>) {
    let aa: Vec<f64> = (0..frames * NUM_JOINTS * 3)
        .map(|_| lcg(seed) * scale)
        .collect();
    let root: Vec<f64> = (0..frames * 3).map(|_| lcg(seed)).collect();
    (aa, root)
}

#[test]
fn tch_fk_matches_cpu() {
    let skel = SkeletonParams::with_height(1.75).skeleton();
    let mut seed = 42;
    let frames = 5;
    let (mut aa, root) = random_pose(&mut seed, frames, 1.2);
    // One frame at exactly zero rotation (the Rodrigues small-angle branch).
    for v in &mut aa[..NUM_JOINTS * 3] {
        *v = 0.0;
    }
    let t_aa = Tensor::from_slice(&aa).view([frames as i64, NUM_JOINTS as i64, 3]);
    let t_root = Tensor::from_slice(&root).view([frames as i64, 3]);
    let offsets = fk_tch::skeleton_offsets(&skel, Kind::Double, tch::Device::Cpu);
    let pos = fk_tch::forward_kinematics(&t_aa, &t_root, &offsets);
    assert_eq!(pos.size(), vec![frames as i64, NUM_JOINTS as i64, 3]);
    let pos: Vec<f64> = Vec::try_from(pos.flatten(0, -1)).unwrap();
    let mut max_err = 0.0f64;
    for f in 0..frames {
        let mut a = [DVec3::ZERO; NUM_JOINTS];
        for (j, v) in a.iter_mut().enumerate() {
            let k = (f * NUM_JOINTS + j) * 3;
            *v = DVec3::new(aa[k], aa[k + 1], aa[k + 2]);
        }
        let r = DVec3::new(root[3 * f], root[3 * f + 1], root[3 * f + 2]);
        let cpu = forward_kinematics(&skel, &a, r);
        for j in 0..NUM_JOINTS {
            let k = (f * NUM_JOINTS + j) * 3;
            let t = DVec3::new(pos[k], pos[k + 1], pos[k + 2]);
            max_err = max_err.max((t - cpu.positions[j]).length());
        }
    }
    assert!(max_err < 1e-10, "max |tch - cpu| = {max_err}");
    // f32 flat path agrees to f32 precision.
    let aa32: Vec<f32> = aa.iter().map(|&v| v as f32).collect();
    let root32: Vec<f32> = root.iter().map(|&v| v as f32).collect();
    let p32 = forward_kinematics_f32(&skel, &aa32, &root32).unwrap();
    let t32 = fk_tch::forward_kinematics(
        &t_aa.to_kind(Kind::Float),
        &t_root.to_kind(Kind::Float),
        &offsets.to_kind(Kind::Float),
    );
    let t32: Vec<f32> = Vec::try_from(t32.flatten(0, -1)).unwrap();
    let err32 = p32
        .iter()
        .zip(t32.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err32 < 1e-4, "f32 err {err32}");
    assert!(forward_kinematics_f32(&skel, &aa32[1..], &root32).is_none());
}

#[test]
fn rodrigues_is_safe_at_zero() {
    let aa = Tensor::zeros([2, 3], (Kind::Double, tch::Device::Cpu)).set_requires_grad(true);
    let r = fk_tch::rodrigues(&aa);
    let eye = Tensor::eye(3, (Kind::Double, tch::Device::Cpu));
    let diff: f64 = (&r - eye).abs().max().double_value(&[]);
    assert_eq!(diff, 0.0);
    // d(R v)/d(aa) at zero is -[v]x: for v = e_x, d(R e_x)_y / d aa_z = +1.
    let v = Tensor::from_slice(&[1.0f64, 0.0, 0.0]).view([1, 3, 1]);
    let y = r.matmul(&v).select(1, 1).sum(Kind::Double);
    y.backward();
    let g: Vec<f64> = Vec::try_from(aa.grad().flatten(0, -1)).unwrap();
    assert!(g.iter().all(|x| x.is_finite()));
    assert_abs_diff_eq!(g[2], 1.0, epsilon = 1e-12);
    assert_abs_diff_eq!(g[0], 0.0, epsilon = 1e-12);
}

/// Central finite differences of a scalar loss vs autograd.
fn check_grad(name: &str, x0: &[f64], loss: &dyn Fn(&Tensor) -> Tensor) {
    let x = Tensor::from_slice(x0).set_requires_grad(true);
    let l = loss(&x);
    l.backward();
    let g: Vec<f64> = Vec::try_from(x.grad()).unwrap();
    let h = 1e-6;
    let mut worst = 0.0f64;
    for i in 0..x0.len() {
        let mut xp = x0.to_vec();
        xp[i] += h;
        let mut xm = x0.to_vec();
        xm[i] -= h;
        let fp = loss(&Tensor::from_slice(&xp)).double_value(&[]);
        let fm = loss(&Tensor::from_slice(&xm)).double_value(&[]);
        let fd = (fp - fm) / (2.0 * h);
        worst = worst.max((fd - g[i]).abs() / (1.0 + fd.abs()));
    }
    assert!(
        worst < 1e-6,
        "{name}: worst relative gradient error {worst}"
    );
}

#[test]
fn tch_gradients_match_finite_differences() {
    let mut seed = 3;
    let (mut aa, root) = random_pose(&mut seed, 2, 0.8);
    // Include a joint at exactly zero and one tiny rotation.
    aa[3..6].copy_from_slice(&[0.0, 0.0, 0.0]);
    aa[6..9].copy_from_slice(&[1e-5, -2e-5, 0.5e-5]);
    let w: Vec<f64> = (0..2 * NUM_JOINTS * 3).map(|_| lcg(&mut seed)).collect();
    let weights = Tensor::from_slice(&w).view([2, NUM_JOINTS as i64, 3]);
    let params = SkeletonParams::with_height(1.7);
    let t_root = Tensor::from_slice(&root).view([2, 3]);
    let t_aa = Tensor::from_slice(&aa).view([2, NUM_JOINTS as i64, 3]);
    let height = Tensor::from(1.7f64);
    let scales0: Vec<f64> = (0..NUM_SEGMENTS).map(|i| 1.0 + 0.01 * i as f64).collect();
    let scales = Tensor::from_slice(&scales0);
    // Offsets from the parametric model agree with the CPU skeleton.
    let off_t = fk_tch::parametric_offsets(
        &height,
        &Tensor::ones([NUM_SEGMENTS as i64], (Kind::Double, tch::Device::Cpu)),
    );
    let off_cpu = fk_tch::skeleton_offsets(&params.skeleton(), Kind::Double, tch::Device::Cpu);
    assert!((off_t - off_cpu).abs().max().double_value(&[]) < 1e-12);

    check_grad("axis-angle", &aa, &|x| {
        let off = fk_tch::parametric_offsets(&height, &scales);
        (fk_tch::forward_kinematics(&x.view([2, NUM_JOINTS as i64, 3]), &t_root, &off) * &weights)
            .sum(Kind::Double)
    });
    check_grad("root", &root, &|x| {
        let off = fk_tch::parametric_offsets(&height, &scales);
        (fk_tch::forward_kinematics(&t_aa, &x.view([2, 3]), &off) * &weights).sum(Kind::Double)
    });
    check_grad("scales", &scales0, &|x| {
        let off = fk_tch::parametric_offsets(&height, x);
        (fk_tch::forward_kinematics(&t_aa, &t_root, &off) * &weights).sum(Kind::Double)
    });
    check_grad("height", &[1.7], &|x| {
        let off = fk_tch::parametric_offsets(&x.squeeze(), &scales);
        (fk_tch::forward_kinematics(&t_aa, &t_root, &off) * &weights).sum(Kind::Double)
    });
    // Symmetric scales through index_select.
    let idx: Vec<i64> = SYMMETRIC_INDEX.iter().map(|&i| i as i64).collect();
    let idx = Tensor::from_slice(&idx);
    check_grad("symmetric scales", &[1.0; NUM_SEGMENT_KINDS], &|x| {
        let off = fk_tch::parametric_offsets(&height, &x.index_select(0, &idx));
        (fk_tch::forward_kinematics(&t_aa, &t_root, &off) * &weights).sum(Kind::Double)
    });
}

// ------------------------------------------------------------ SMPL+H model file

const V: usize = 4;
const B: usize = 2;

fn write_model(path: &std::path::Path, kintree: &[i64], j_count: usize) {
    let mut w = npyz::npz::NpzWriter::create(path).unwrap();
    let opts = npyz::zip::write::FileOptions::default;
    let vt: Vec<f64> = (0..V * 3).map(|i| i as f64 * 0.1).collect();
    let sd: Vec<f32> = (0..V * 3 * B).map(|i| (i as f32) * 0.01 - 0.05).collect();
    // J_regressor row j: 0.5 on vertex j % V and 0.5 on vertex (j + 1) % V.
    let mut jr = vec![0.0f64; j_count * V];
    for j in 0..j_count {
        jr[j * V + j % V] += 0.5;
        jr[j * V + (j + 1) % V] += 0.5;
    }
    let mut a = w
        .array::<f64>("v_template", opts())
        .unwrap()
        .default_dtype()
        .shape(&[V as u64, 3])
        .begin_nd()
        .unwrap();
    a.extend(vt).unwrap();
    a.finish().unwrap();
    let mut a = w
        .array::<f32>("shapedirs", opts())
        .unwrap()
        .default_dtype()
        .shape(&[V as u64, 3, B as u64])
        .begin_nd()
        .unwrap();
    a.extend(sd).unwrap();
    a.finish().unwrap();
    let mut a = w
        .array::<f64>("J_regressor", opts())
        .unwrap()
        .default_dtype()
        .shape(&[j_count as u64, V as u64])
        .begin_nd()
        .unwrap();
    a.extend(jr).unwrap();
    a.finish().unwrap();
    let mut a = w
        .array::<i64>("kintree_table", opts())
        .unwrap()
        .default_dtype()
        .shape(&[2, kintree.len() as u64 / 2])
        .begin_nd()
        .unwrap();
    a.extend(kintree.iter().copied()).unwrap();
    a.finish().unwrap();
}

#[test]
fn smpl_model_joints_from_betas() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.npz");
    let mut kt: Vec<i64> = gbc_retarget::human::SMPLH_PARENTS
        .iter()
        .map(|&p| p as i64)
        .collect();
    kt[0] = 4294967295; // SMPL's uint32 "-1"
    kt.extend(0..NUM_JOINTS as i64);
    write_model(&path, &kt, NUM_JOINTS);
    let model = SmplModel::load(&path).unwrap();
    assert_eq!((model.num_betas, model.num_joints), (B, NUM_JOINTS));
    assert_eq!(model.parents[0], -1);
    let betas = [2.0, -1.0];
    let j = model.joints(&betas).unwrap();
    // Hand computation: vertex v coordinate c = 0.1 (3v + c) + Σ_k (0.01 ((3v + c) B + k) − 0.05) β_k.
    let vert = |v: usize, c: usize| {
        let base = 3 * v + c;
        0.1 * base as f64
            + (0..B)
                .map(|k| (0.01 * ((base * B + k) as f64) - 0.05) * betas[k])
                .sum::<f64>()
    };
    for jj in [0usize, 1, 5, 51] {
        for c in 0..3 {
            let want = 0.5 * vert(jj % V, c) + 0.5 * vert((jj + 1) % V, c);
            assert_abs_diff_eq!(j[jj][c], want, epsilon = 1e-6);
        }
    }
    // Zero betas = template joints; joint 0 = mean of vertices 0 and 1 of the template.
    let j0 = model.joints(&[]).unwrap();
    assert_abs_diff_eq!(j0[0].x, 0.5 * (0.0 + 0.3), epsilon = 1e-12);
    let skel = model.skeleton(&betas).unwrap();
    assert_abs_diff_eq!(
        (skel.offsets[1] - (j[1] - j[0])).length(),
        0.0,
        epsilon = 1e-12
    );
    assert!(matches!(
        model.joints(&[0.0; 3]),
        Err(RetargetError::Invalid { .. })
    ));
}

#[test]
fn smpl_model_errors_name_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    // Wrong tree (SMPL, 24 joints): readable, but no SMPL+H skeleton.
    let path = dir.path().join("smpl24.npz");
    let mut kt: Vec<i64> = (0..24)
        .map(|j| {
            if j == 0 {
                -1
            } else {
                gbc_retarget::human::SMPLH_PARENTS[j.min(21)] as i64
            }
        })
        .collect();
    kt.extend(0..24);
    write_model(&path, &kt, 24);
    let model = SmplModel::load(&path).unwrap();
    let e = model.skeleton(&[]).unwrap_err().to_string();
    assert!(
        e.contains("smpl24.npz") && e.contains("kintree_table"),
        "{e}"
    );

    // A J_regressor stored as a pickled (scipy.sparse) object array.
    let path = dir.path().join("sparse.npz");
    {
        let file = std::fs::File::create(&path).unwrap();
        let mut zip = npyz::zip::ZipWriter::new(file);
        let opts = npyz::zip::write::FileOptions::default();
        let mut header = String::from("{'descr': '|O', 'fortran_order': False, 'shape': (), }");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(b"\x80\x02cscipy.sparse.csc\ncsc_matrix\nq\x00.");
        zip.start_file("J_regressor.npy", opts).unwrap();
        zip.write_all(&bytes).unwrap();
        zip.finish().unwrap();
    }
    // v_template is missing first.
    let e = SmplModel::load(&path).unwrap_err();
    assert!(
        matches!(&e, RetargetError::MissingKey { key, .. } if key == "v_template"),
        "{e}"
    );
    // With the other keys present, the sparse regressor is reported as such.
    let path2 = dir.path().join("sparse2.npz");
    {
        let mut w = npyz::npz::NpzWriter::create(&path2).unwrap();
        let opts = npyz::zip::write::FileOptions::default;
        let mut a = w
            .array::<f64>("v_template", opts())
            .unwrap()
            .default_dtype()
            .shape(&[V as u64, 3])
            .begin_nd()
            .unwrap();
        a.extend(vec![0.0; V * 3]).unwrap();
        a.finish().unwrap();
        let mut a = w
            .array::<f64>("shapedirs", opts())
            .unwrap()
            .default_dtype()
            .shape(&[V as u64, 3, 1])
            .begin_nd()
            .unwrap();
        a.extend(vec![0.0; V * 3]).unwrap();
        a.finish().unwrap();
        let header_bytes = {
            let mut header = String::from("{'descr': '|O', 'fortran_order': False, 'shape': (), }");
            while (10 + header.len() + 1) % 64 != 0 {
                header.push(' ');
            }
            header.push('\n');
            let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
            bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
            bytes.extend_from_slice(header.as_bytes());
            bytes.extend_from_slice(b"\x80\x02.");
            bytes
        };
        let zw = w.zip_writer();
        zw.start_file("J_regressor.npy", npyz::zip::write::FileOptions::default())
            .unwrap();
        zw.write_all(&header_bytes).unwrap();
    }
    let e = SmplModel::load(&path2).unwrap_err().to_string();
    assert!(
        e.contains("sparse2.npz") && e.contains("J_regressor") && e.contains("scipy.sparse"),
        "{e}"
    );
}
