//! IK losses, network and checkpoint: hand-computed values, finite-difference gradients,
//! mirror identities and a short training run.
mod common;

use common::{flat, quick_cal, robot, short_training};
use gbc_retarget::calibration::{MappingIndex, pad_body_pose};
use gbc_retarget::human::fk_tch::{forward_kinematics, parametric_offsets};
use gbc_retarget::human::skeleton::{NUM_SEGMENTS, joint_index};
use gbc_retarget::ik::dataset::{clip_poses, pose_set};
use gbc_retarget::ik::network::num_parameters;
use gbc_retarget::ik::train::{
    IkConfig, IkModel, PREDICT_CHUNK, build_datasets, error_stats, train, training_clips,
};
use gbc_retarget::ik::{IkLosses, SingleDofForm, TrainConfig};
use tch::{Device, Kind, Tensor};

#[test]
fn limit_loss_hand_computed_value_and_gradient() {
    let r = robot("h1_2");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    let j = &r.model.joints[r.model.dofs[0]];
    let mut q: Vec<f32> = r
        .model
        .dofs
        .iter()
        .map(|&d| {
            let lim = r.model.joints[d].limits;
            (0.5 * (lim.lower + lim.upper)) as f32
        })
        .collect();
    q[0] = (j.limits.upper + 0.1) as f32;
    let q = Tensor::from_slice(&q).view([1, -1]).set_requires_grad(true);
    let loss = l.limit(&q);
    assert!((loss.double_value(&[]) - 0.01).abs() < 1e-5);
    loss.backward();
    let g = flat(&q.grad());
    assert!((g[0] - 0.2).abs() < 1e-4, "{}", g[0]);
    assert!(g[1..].iter().all(|v| v.abs() < 1e-9));
}

#[test]
fn dist_loss_known_offset_and_finite_differences() {
    let r = robot("g1");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    let q0: Vec<f32> = r.resolved.q0.iter().map(|&v| v as f32).collect();
    let q = Tensor::from_slice(&q0).view([1, -1]);
    let target = l.robot_pairs(&r, &q).unwrap();
    // Every target 0.1 m off along x: weighted mean squared distance is exactly 0.01 m^2.
    let shift = Tensor::from_slice(&[0.1f32, 0.0, 0.0]).view([1, 1, 3]);
    let t2 = &target + shift;
    let v = l.dist(&r, &q, &t2).unwrap().double_value(&[]);
    assert!((v - 0.01).abs() < 1e-6, "{v}");
    // Autograd vs central differences at a perturbed pose.
    let qv = (&q + 0.2).set_requires_grad(true);
    let loss = l.dist(&r, &qv, &target).unwrap();
    loss.backward();
    let g = flat(&qv.grad());
    let eps = 1e-2;
    let nd = r.model.num_dofs();
    let mut checked = 0;
    for d in 0..nd {
        let mut e = vec![0f32; nd];
        e[d] = eps as f32;
        let e = Tensor::from_slice(&e).view([1, -1]);
        let f = |s: f64| {
            l.dist(&r, &(qv.detach() + &e * s), &target)
                .unwrap()
                .double_value(&[])
        };
        let fd = (f(1.0) - f(-1.0)) / (2.0 * eps);
        assert!(
            (fd - g[d]).abs() < 2e-3 + 0.03 * fd.abs(),
            "dof {d}: fd {fd} vs {}",
            g[d]
        );
        if g[d].abs() > 1e-3 {
            checked += 1;
        }
    }
    assert!(checked > 5, "too few DoFs with a gradient: {checked}");
}

#[test]
fn single_dof_loss_hand_computed() {
    let r = robot("h1_2");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    // Knees and elbows both sides.
    assert_eq!(l.single.len(), 4, "{:?}", l.single);
    let nd = r.model.num_dofs();
    let mut q = vec![0f32; nd];
    let mut pose = vec![0f32; 22 * 3];
    let (d0, h0) = l.single[0];
    q[d0] = -0.5; // |q| = 0.5
    pose[h0 * 3] = 0.18; // |theta| = 0.3
    pose[h0 * 3 + 1] = 0.24;
    let q = Tensor::from_slice(&q).view([1, -1]).set_requires_grad(true);
    let pose = Tensor::from_slice(&pose).view([1, 22, 3]);
    let v = l.single_dof(&q, &pose, SingleDofForm::Paper);
    assert!((v.double_value(&[]) - 0.04).abs() < 1e-6);
    v.backward();
    // d/dq (|q| - 0.3)^2 = 2 (0.5 - 0.3) sign(q) = -0.4.
    assert!((flat(&q.grad())[d0] + 0.4).abs() < 1e-5);

    // Where the robot's limbs are straight, from the URDF: H1-2's knees at 0, flexing to
    // positive angles; its elbows at +pi/2 (at 0 the forearm points forward), flexing to
    // negative ones (the range is -0.95..3.18); the links' small offsets tilt it by ~0.07.
    let names = r.model.dof_names();
    for (&(d, _), &(straight, sign)) in l.single.iter().zip(&l.single_straight) {
        let (want, want_sign) = if names[d].contains("knee") {
            (0.0, 1.0)
        } else {
            (std::f64::consts::FRAC_PI_2, -1.0)
        };
        assert!((straight - want).abs() < 0.1, "{}: {straight}", names[d]);
        assert_eq!(sign, want_sign, "{}", names[d]);
    }

    // The limb form: a twist about the limb itself does not bend it, a rotation about an axis
    // across the limb bends it by its angle; the robot angle counts from the straight limb.
    let (straight, sign) = l.single_straight[0];
    let children: Vec<usize> = (0..22)
        .filter(|&c| gbc_retarget::human::skeleton::parent(c) == Some(h0))
        .collect();
    let rest = gbc_retarget::human::skeleton::HumanSkeleton::default().offsets;
    let bone = children
        .iter()
        .map(|&c| rest[c])
        .sum::<glam::DVec3>()
        .normalize();
    let across = bone.any_orthonormal_vector();
    for (axis, bend) in [(bone, 0.0), (across, 0.3)] {
        let mut p = vec![0f32; 22 * 3];
        for k in 0..3 {
            p[h0 * 3 + k] = (axis[k] * 0.3) as f32;
        }
        let pose = Tensor::from_slice(&p).view([1, 22, 3]);
        // The other hinges straight, as their human joints are.
        let mut qv = vec![0f32; nd];
        for (&(d, _), &(z, _)) in l.single.iter().zip(&l.single_straight) {
            qv[d] = z as f32;
        }
        qv[d0] = (straight + sign * 0.5) as f32;
        let q = Tensor::from_slice(&qv)
            .view([1, -1])
            .set_requires_grad(true);
        let v = l.single_dof(&q, &pose, SingleDofForm::Limb);
        let want = (0.5 - bend) * (0.5 - bend);
        assert!((v.double_value(&[]) - want).abs() < 1e-5, "{axis}: {v}");
        v.backward();
        let g = flat(&q.grad())[d0] as f64;
        assert!((g - sign * 2.0 * (0.5 - bend)).abs() < 1e-4, "{g}");
    }
}

#[test]
fn mirrored_human_pose_gives_reflected_joint_positions() {
    let r = robot("g1");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    tch::manual_seed(3);
    let (clips, _) = training_clips(&TrainConfig::default()).unwrap();
    let base = clip_poses(&clips[0], 7)
        .narrow(0, 0, 4)
        .to_kind(Kind::Double);
    // Clip frames plus large random rotations on every non-root joint.
    let body = base.narrow(1, 1, 21);
    let pose = Tensor::cat(&[base.narrow(1, 0, 1), &body + body.randn_like() * 0.3], 1);
    let mirrored = l
        .mirror_pose(&pose.to_kind(Kind::Float))
        .to_kind(Kind::Double);
    let off = parametric_offsets(
        &Tensor::from_slice(&[1.7]),
        &Tensor::ones([NUM_SEGMENTS as i64], (Kind::Double, Device::Cpu)),
    );
    let root = Tensor::zeros([4, 3], (Kind::Double, Device::Cpu));
    let p = forward_kinematics(&pad_body_pose(&pose), &root, &off).narrow(1, 0, 22);
    let pm = forward_kinematics(&pad_body_pose(&mirrored), &root, &off).narrow(1, 0, 22);
    // Reflect the world y (left) axis and swap sides.
    let idx = Tensor::from_slice(&gbc_retarget::ik::losses::human_mirror_index());
    let expect = p.index_select(1, &idx) * Tensor::from_slice(&[1.0, -1.0, 1.0]).view([1, 1, 3]);
    let err = (pm - expect).abs().max().double_value(&[]);
    assert!(err < 1e-6, "{err}"); // the mirror runs in f32
    // Mirroring twice is the identity on both sides.
    let q = Tensor::randn([3, r.model.num_dofs() as i64], (Kind::Float, Device::Cpu));
    assert!(
        (l.mirror_q(&l.mirror_q(&q)) - &q)
            .abs()
            .max()
            .double_value(&[])
            < 1e-7
    );
    let lh = joint_index("L_Hip").unwrap();
    let rh = joint_index("R_Hip").unwrap();
    let a = flat(&pose.get(0).get(lh as i64));
    let b = flat(&mirrored.get(0).get(rh as i64));
    assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] + b[1]).abs() < 1e-6 && (a[2] + b[2]).abs() < 1e-6);
}

#[test]
fn disturb_and_sym_gradients_reach_the_network() {
    let r = robot("h1_2");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    tch::manual_seed(0);
    let model = IkModel::new(&r, quick_cal(&r), IkConfig::default());
    assert!(
        num_parameters(&model.vs) < 100_000,
        "{}",
        num_parameters(&model.vs)
    );
    let pose = Tensor::randn([8, 22, 3], (Kind::Float, Device::Cpu)) * 0.3;
    for name in ["disturb", "sym"] {
        for v in model.vs.trainable_variables() {
            let _ = v.grad().f_zero_();
        }
        let q = model.net.forward_t(&pose, true);
        let loss = if name == "disturb" {
            l.disturb(&model.net, &pose, &q, 0.05, 0.0)
        } else {
            l.sym(&model.net, &pose, &q)
        };
        assert!(
            loss.double_value(&[]).is_finite() && loss.double_value(&[]) > 0.0,
            "{name}"
        );
        loss.backward();
        let g: f64 = model
            .vs
            .trainable_variables()
            .iter()
            .map(|v| {
                if v.grad().defined() {
                    v.grad().abs().sum(Kind::Double).double_value(&[])
                } else {
                    0.0
                }
            })
            .sum();
        assert!(g > 0.0 && g.is_finite(), "{name}: {g}");
    }
}

#[test]
fn short_training_lowers_validation_error_and_checkpoint_round_trips() {
    tch::set_num_threads(1);
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    let cfg = short_training(60, 10, 500, 20);
    let (clips, test_clips) = training_clips(&cfg.train).unwrap();
    let (tr, va) = build_datasets(&clips, &cal, &map, &cfg.train).unwrap();
    let (model, rep) = train(&r, cal.clone(), cfg, &tr, &va).unwrap();
    eprintln!("{rep:?}");
    assert!(rep.final_val.mean < 0.6 * rep.initial_val.mean, "{rep:?}");
    // The learning curve: losses every 25 steps and the last one, validation at 0 and the end.
    let steps: Vec<usize> = rep.curve.train.iter().map(|p| p.0).collect();
    assert_eq!(steps, [1, 26, 51, 60]);
    assert_eq!(rep.curve.val.len(), 2);
    assert_eq!(
        rep.curve.val[0],
        (0, rep.initial_val.mean, rep.initial_val.median)
    );
    assert_eq!(
        rep.curve.val[1],
        (60, rep.final_val.mean, rep.final_val.median)
    );

    let dir = tempfile::tempdir().unwrap();
    let png = gbc_retarget::ik::curve::curve_path(&dir.path().join("ik.safetensors"));
    gbc_retarget::ik::curve::plot_learning_curve(&png, &rep.curve, "h1_2").unwrap();
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG", "{}", png.display());
    let path = dir.path().join("ik.safetensors");
    model.save(&path).unwrap();
    let back = IkModel::load(&path, &r).unwrap();
    let pose = clip_poses(&test_clips[0], 25);
    let d = (model.predict(&pose) - back.predict(&pose))
        .abs()
        .max()
        .double_value(&[]);
    assert!(d < 1e-7, "{d}");
    // JSON keeps f64 to within an ulp or so.
    assert_eq!(back.calibration.hash, cal.hash);
    assert!((back.calibration.alpha - cal.alpha).abs() < 1e-12);
    let err = IkModel::load(&path, &robot("g1")).unwrap_err().to_string();
    assert!(err.contains("h1_2") && err.contains("g1"), "{err}");

    // Held-out CMU BVH clip: evaluation runs and gives finite errors.
    let bvh = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/mocap/cmu/131_01.bvh"
    );
    let clip = gbc_retarget::motion::bvh::read_bvh(bvh, &Default::default())
        .unwrap()
        .clip;
    let losses = IkLosses::new(&r, Device::Cpu).unwrap();
    let set = pose_set(clip_poses(&clip, 10), &back.calibration, &map);
    let s = error_stats(&back, &r, &losses, &set).unwrap();
    assert!(
        s.mean.is_finite() && s.max >= s.median && s.median > 0.0,
        "{s:?}"
    );
}

#[test]
fn optimisation_ik_recovers_targets_the_robot_can_reach() {
    use gbc_retarget::ik::dataset::PoseSet;
    use gbc_retarget::ik::optimize::{OptimizeConfig, optimize};
    use gbc_retarget::ik::train::end_effector_errors_of;
    let r = robot("h1_2");
    let l = IkLosses::new(&r, Device::Cpu).unwrap();
    tch::manual_seed(3);
    // Reachable targets: the robot's own mapped links at random poses inside the limits (a
    // band around the default pose, so that the solve from the default pose is well posed).
    let n = 16;
    let q0: Vec<f32> = r.resolved.q0.iter().map(|&v| v as f32).collect();
    let (lo, hi): (Vec<f32>, Vec<f32>) = r
        .model
        .dofs
        .iter()
        .map(|&d| {
            let lim = r.model.joints[d].limits;
            (lim.lower as f32, lim.upper as f32)
        })
        .unzip();
    let q_true = (Tensor::from_slice(&q0).view([1, -1])
        + Tensor::randn([n, q0.len() as i64], (Kind::Float, Device::Cpu)) * 0.25)
        .clamp_tensor(
            Some(&Tensor::from_slice(&lo)),
            Some(&Tensor::from_slice(&hi)),
        );
    let target = l.robot_pairs(&r, &q_true).unwrap();
    let set = PoseSet {
        pose: Tensor::zeros([n, 22, 3], (Kind::Float, Device::Cpu)),
        target,
    };
    let before = end_effector_errors_of(
        &r,
        &l,
        &Tensor::from_slice(&q0).view([1, -1]).repeat([n, 1]),
        &set.target,
    )
    .unwrap()
    .mean(Kind::Double)
    .double_value(&[]);
    let q = optimize(
        &r,
        &l,
        &Default::default(),
        &set,
        None,
        &OptimizeConfig::default(),
    )
    .unwrap();
    let e = end_effector_errors_of(&r, &l, &q, &set.target).unwrap();
    let (mean, max) = (
        e.mean(Kind::Double).double_value(&[]),
        e.max().double_value(&[]),
    );
    assert!(
        before > 0.03,
        "the random poses should be far from the default: {before}"
    );
    assert!(
        mean < 0.003 && max < 0.02,
        "mean {mean} m, max {max} m (from {before} m)"
    );
    assert!(q.isfinite().all().int64_value(&[]) == 1);
}

#[test]
fn predict_in_chunks_equals_one_pass() {
    let r = robot("h1_2");
    let model = IkModel::new(&r, quick_cal(&r), IkConfig::default());
    tch::manual_seed(3);
    let n = PREDICT_CHUNK * 2 + 37;
    let pose = Tensor::randn([n, 22, 3], (Kind::Float, Device::Cpu)) * 0.3;
    let chunked = model.predict_tch(&pose);
    let one_pass = tch::no_grad(|| model.net.forward(&pose));
    assert_eq!(chunked.size(), vec![n, r.model.num_dofs() as i64]);
    let diff = (&chunked - &one_pass).abs().max().double_value(&[]);
    assert!(diff < 1e-5, "chunked vs one pass: {diff}");
}

/// The CPU inference path against the tch forward, for each architecture option: the same
/// function up to float rounding; and a pose's answer does not depend on its batch.
#[test]
fn cpu_inference_matches_the_tch_forward() {
    use gbc_retarget::ik::network::{Embedding, NetworkConfig, Patches, Pooling, Tokens};
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let nets = [
        NetworkConfig::default(),
        NetworkConfig {
            spectral_norm: true,
            ..NetworkConfig::default()
        },
        NetworkConfig {
            d_model: 64,
            heads: 8,
            layers: 3,
            ffn_ratio: 4,
            embedding: Embedding::Shared,
            pooling: Pooling::Mean,
            spectral_norm: false,
            tokens: Tokens::RotationPosition,
            patches: Patches::Joint,
        },
        NetworkConfig {
            patches: Patches::Joint,
            ..NetworkConfig::default()
        },
        NetworkConfig {
            patches: Patches::Limb,
            tokens: Tokens::RotationPosition,
            embedding: Embedding::Shared,
            pooling: Pooling::Mean,
            ..NetworkConfig::default()
        },
    ];
    for (i, net) in nets.into_iter().enumerate() {
        tch::manual_seed(10 + i as i64);
        let cfg = IkConfig {
            network: net.clone(),
            ..IkConfig::default()
        };
        let model = IkModel::new(&r, cal.clone(), cfg);
        // Trained weights are not this small: spread them so every term matters.
        tch::no_grad(|| {
            for (_, mut v) in model.vs.variables() {
                let _ = v.g_add_(&(v.randn_like() * 0.2));
            }
        });
        let n = 3 * gbc_retarget::ik::inference::CHUNK as i64 + 5;
        let pose = Tensor::randn([n, 22, 3], (Kind::Float, Device::Cpu)) * 0.8;
        let fast = model.predict(&pose);
        let reference = model.predict_tch(&pose);
        // A pose alone (the one-pose path) and in a small batch: the bits of the batch.
        for (at, len) in [(2, 1), (n - 3, 3)] {
            let part = model.predict(&pose.narrow(0, at, len));
            assert!(
                part.equal(&fast.narrow(0, at, len)),
                "{net:?}: {len} at {at}"
            );
        }
        let scale = reference.abs().max().double_value(&[]);
        let diff = (&fast - &reference).abs().max().double_value(&[]);
        assert!(
            diff < 1e-5 * scale.max(1.0),
            "{net:?}: max |fast - tch| {diff:e} (outputs up to {scale})"
        );
    }
}

/// The joint positions the tokens carry are the calibrated skeleton's: at the mapped joints
/// they are the `L_dist` targets.
#[test]
fn position_tokens_are_the_calibrated_targets() {
    use gbc_retarget::ik::dataset::targets;
    use gbc_retarget::ik::network::{NetworkConfig, Tokens, body_positions};
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    tch::manual_seed(4);
    let pose = Tensor::randn([9, 22, 3], (Kind::Float, Device::Cpu)) * 0.6;
    let root = gbc_retarget::calibration::canonical_root();
    pose.select(1, 0)
        .copy_(&Tensor::from_slice(&root).to_kind(Kind::Float).unsqueeze(0));
    let off = (cal.offsets_tensor() * cal.alpha).to_kind(Kind::Float);
    let pos = body_positions(&pose, &off.narrow(0, 0, 22));
    let idx: Vec<i64> = map.human.iter().map(|&h| h as i64).collect();
    assert!(idx.iter().all(|&h| h < 22), "{idx:?}");
    let want = targets(&pose, &cal, &map);
    let got = pos.index_select(1, &Tensor::from_slice(&idx));
    let d = (&got - &want).abs().max().double_value(&[]);
    assert!(d < 1e-5, "positions vs targets: {d}");
    // The targets (per pose on the CPU) are the batched f64 FK of the calibration, to f32
    // rounding.
    let fk = gbc_retarget::calibration::human_pair_positions(
        &pose.to_kind(Kind::Double),
        &cal.offsets_tensor(),
        &map,
    ) * cal.alpha;
    let d = (fk.to_kind(Kind::Float) - &want)
        .abs()
        .max()
        .double_value(&[]);
    assert!(d < 1e-6, "targets vs the tch FK: {d}");

    // A config that leaves the tokens out gets the default.
    let mut json = serde_json::to_value(NetworkConfig::default()).unwrap();
    assert_eq!(json["tokens"], "position");
    json.as_object_mut().unwrap().remove("tokens");
    let cfg: NetworkConfig = serde_json::from_value(json).unwrap();
    assert_eq!(cfg.tokens, Tokens::Position);
}

/// Same poses, same bits, whatever the thread count, the batch a pose is in and its place
/// there (the inference path gives each pose a vector lane of its own).
#[test]
fn cpu_inference_is_deterministic_across_threads_and_batches() {
    let r = robot("h1_2");
    let model = IkModel::new(&r, quick_cal(&r), IkConfig::default());
    let ik = model.inference();
    tch::manual_seed(5);
    let n = 7 * gbc_retarget::ik::inference::CHUNK + 3;
    let pose = Tensor::randn([n as i64, 22, 3], (Kind::Float, Device::Cpu)) * 0.5;
    let p = Vec::<f32>::try_from(pose.view([-1])).expect("f32 poses");
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool")
            .install(|| ik.forward(&p))
    };
    let one = run(1);
    assert_eq!(one, run(2), "1 vs 2 threads");
    assert_eq!(one, run(3), "1 vs 3 threads");
    let dof = ik.num_dofs();
    for k in [0, 17, n - 1] {
        let single = ik.forward(&p[k * 66..(k + 1) * 66]);
        assert_eq!(single[..], one[k * dof..(k + 1) * dof], "pose {k} alone");
    }
}

/// A checkpoint saved before `network.tokens` existed (its config has no such key) loads as
/// the paper's rotation-vector tokens it was trained with, and predicts what it did; one from
/// before `network.patches` as a token per joint.
#[test]
fn checkpoint_without_tokens_loads_as_rotation_tokens() {
    use gbc_retarget::ik::network::{Patches, Tokens};
    let r = robot("h1_2");
    // Before `tokens`: no key (rotation vectors), or commit 1477130's `input_positions`.
    for (tokens, old_key) in [
        (Tokens::Rotation, None),
        (Tokens::Rotation, Some(false)),
        (Tokens::RotationPosition, Some(true)),
    ] {
        let mut cfg = IkConfig::default();
        cfg.network.tokens = tokens;
        cfg.network.patches = Patches::Joint;
        let model = IkModel::new(&r, quick_cal(&r), cfg);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.safetensors");
        model.save(&path).unwrap();
        // Rewrite the config in the safetensors header (8-byte length, then JSON).
        let bytes = std::fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let meta = &mut header["__metadata__"]["config"];
        let mut config: serde_json::Value = serde_json::from_str(meta.as_str().unwrap()).unwrap();
        assert!(config["network"]["tokens"].is_string());
        let net = config["network"].as_object_mut().unwrap();
        net.remove("tokens");
        assert_eq!(net.remove("patches"), Some("joint".into()));
        if let Some(b) = old_key {
            net.insert("input_positions".into(), b.into());
        }
        *meta = config.to_string().into();
        let h = serde_json::to_vec(&header).unwrap();
        let mut out = (h.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&h);
        out.extend_from_slice(&bytes[8 + n..]);
        std::fs::write(&path, out).unwrap();

        let back = IkModel::load(&path, &r).unwrap();
        assert_eq!(back.config.network.tokens, tokens, "{old_key:?}");
        assert_eq!(back.config.network.patches, Patches::Joint);
        tch::manual_seed(8);
        let pose = Tensor::randn([5, 22, 3], (Kind::Float, Device::Cpu)) * 0.4;
        let d = (model.predict(&pose) - back.predict(&pose))
            .abs()
            .max()
            .double_value(&[]);
        assert!(d < 1e-7, "{old_key:?}: {d}");
    }
}

/// The jitter figure of `retarget eval`: a parabola's second derivative, per clip, with no
/// difference taken across the boundary between two clips.
#[test]
fn accel_rms_is_the_second_derivative_within_each_clip() {
    use gbc_retarget::ik::train::accel_rms;
    let clip = |n: i64, fps: f64, a: f64, offset: f64| {
        let t = Tensor::arange(n, (Kind::Double, Device::Cpu)) / fps;
        (t.square() * (0.5 * a) + offset)
            .view([n, 1, 1])
            .repeat([1, 2, 3])
    };
    // 3 rad/s^2 at 30 fps, then -4 rad/s^2 at 120 fps far away (a jump between the clips).
    let x = Tensor::cat(&[clip(10, 30.0, 3.0, 0.0), clip(20, 120.0, -4.0, 50.0)], 0);
    let got = accel_rms(&x, &[(10, 30.0), (20, 120.0)]).unwrap();
    let want = ((8.0 * 9.0 + 18.0 * 16.0) / 26.0f64).sqrt();
    assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    assert_eq!(accel_rms(&x.narrow(0, 0, 2), &[(2, 30.0)]), None);
}

/// `train.random_trunk_scale` scales the trunk joints' perturbations only.
#[test]
fn random_trunk_scale_touches_the_trunk_only() {
    use gbc_retarget::ik::dataset::{TRUNK_JOINTS, random_poses};
    let base = Tensor::zeros([1, 22, 3], (Kind::Float, Device::Cpu));
    let spread = |trunk: f64| {
        tch::manual_seed(3);
        let p = random_poses(&base, 4000, 1.0, trunk, true, false);
        let std = p.std_dim(0, true, false).mean_dim(-1, false, Kind::Double);
        Vec::<f64>::try_from(std).unwrap()
    };
    let (one, three) = (spread(1.0), spread(3.0));
    for j in 0..22 {
        let ratio = if one[j] > 0.0 { three[j] / one[j] } else { 1.0 };
        let want = if TRUNK_JOINTS.contains(&j) { 3.0 } else { 1.0 };
        assert!((ratio - want).abs() < 1e-4, "joint {j}: {ratio} vs {want}");
    }
}

/// `train.random_pelvis_tilt` turns the pelvis frame alone: both hips and spine1 get one
/// common extra rotation about the pelvis's x and z axes, every other joint is untouched.
#[test]
fn pelvis_tilt_turns_the_pelvis_children_together() {
    use gbc_retarget::human::frames::{axis_angle_to_quat, quat_to_axis_angle};
    use gbc_retarget::ik::dataset::with_pelvis_tilt;
    tch::manual_seed(8);
    let n = 3000;
    let pose = Tensor::randn([n, 22, 3], (Kind::Float, Device::Cpu)) * 0.4;
    let tilted = with_pelvis_tilt(&pose, 0.2);
    let (a, b) = (flat(&pose), flat(&tilted));
    let v = |s: &[f64], i: usize, j: usize| {
        let k = (i * 22 + j) * 3;
        glam::DVec3::new(s[k], s[k + 1], s[k + 2])
    };
    let mut sq = glam::DVec3::ZERO;
    for i in 0..n as usize {
        for j in (0..22).filter(|j| ![1, 2, 3].contains(j)) {
            assert_eq!(v(&a, i, j), v(&b, i, j), "pose {i} joint {j}");
        }
        let turn = |j| axis_angle_to_quat(v(&b, i, j)) * axis_angle_to_quat(v(&a, i, j)).inverse();
        let t = turn(1);
        for j in [2, 3] {
            assert!(
                t.dot(turn(j)).abs() > 1.0 - 1e-5,
                "pose {i}: joint {j} turned otherwise"
            );
        }
        let t = quat_to_axis_angle(t);
        assert!(t.y.abs() < 1e-4, "pose {i}: tilt {t} has a yaw part");
        sq += t * t;
    }
    let std = (sq / n as f64).map(f64::sqrt);
    assert!(
        (std.x - 0.2).abs() < 0.015 && (std.z - 0.2).abs() < 0.015,
        "{std}"
    );
}

/// `train.random_trunk_lean` turns spine1 alone, about the pelvis's x and z axes, at the given
/// spread; the legs and every other joint's local rotation are untouched.
#[test]
fn trunk_lean_turns_spine1_alone() {
    use gbc_retarget::human::frames::{axis_angle_to_quat, quat_to_axis_angle};
    use gbc_retarget::ik::dataset::with_trunk_lean;
    tch::manual_seed(9);
    let n = 3000;
    let pose = Tensor::randn([n, 22, 3], (Kind::Float, Device::Cpu)) * 0.4;
    let leaned = with_trunk_lean(&pose, 0.3);
    let (a, b) = (flat(&pose), flat(&leaned));
    let v = |s: &[f64], i: usize, j: usize| {
        let k = (i * 22 + j) * 3;
        glam::DVec3::new(s[k], s[k + 1], s[k + 2])
    };
    let mut sq = glam::DVec3::ZERO;
    for i in 0..n as usize {
        for j in (0..22).filter(|&j| j != 3) {
            assert_eq!(v(&a, i, j), v(&b, i, j), "pose {i} joint {j}");
        }
        let t = axis_angle_to_quat(v(&b, i, 3)) * axis_angle_to_quat(v(&a, i, 3)).inverse();
        let t = quat_to_axis_angle(t);
        assert!(t.y.abs() < 1e-4, "pose {i}: lean {t} has a yaw part");
        sq += t * t;
    }
    let std = (sq / n as f64).map(f64::sqrt);
    assert!(
        (std.x - 0.3).abs() < 0.02 && (std.z - 0.3).abs() < 0.02,
        "{std}"
    );
}

/// Relabels by Gauss-Newton steps from the network's answer (`train.relabel_by = "refine"`)
/// train as the optimisation's do: a short run lowers the validation error.
#[test]
fn refine_relabels_train() {
    tch::set_num_threads(1);
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    let mut cfg = short_training(60, 10, 300, 30);
    cfg.train.teacher_relabels = 5;
    cfg.train.relabel_by = gbc_retarget::ik::train::Relabel::Refine;
    let (clips, _) = training_clips(&cfg.train).unwrap();
    let (tr, va) = build_datasets(&clips, &cal, &map, &cfg.train).unwrap();
    let (_, rep) = train(&r, cal, cfg, &tr, &va).unwrap();
    assert!(rep.final_val.mean < 0.6 * rep.initial_val.mean, "{rep:?}");
}

/// `train.max_clip_frames` keeps that many clip frames, evenly spaced, and 0 is refused by
/// name; the labelling estimate grows with the poses and the passes.
#[test]
fn clip_frames_are_capped_and_the_labelling_estimated() {
    use gbc_retarget::ik::train::labelling_estimate_s;
    let r = robot("h1_2");
    let cal = quick_cal(&r);
    let map = MappingIndex::new(&r).unwrap();
    let mut cfg = IkConfig::default().train;
    cfg.random_poses = 10;
    cfg.clip_stride = 20;
    let (clips, _) = training_clips(&cfg).unwrap();
    let (tr, va) = build_datasets(&clips, &cal, &map, &cfg).unwrap();
    let all = tr.len() + va.len();
    assert!(
        all > 60 + 10,
        "{all} poses: the library at stride 20 has more than 60 frames"
    );
    cfg.max_clip_frames = Some(60);
    let (tr, va) = build_datasets(&clips, &cal, &map, &cfg).unwrap();
    assert_eq!(tr.len() + va.len(), 60 + 10);
    // A cap above the frames there are keeps them all.
    cfg.max_clip_frames = Some(1_000_000);
    let (tr, va) = build_datasets(&clips, &cal, &map, &cfg).unwrap();
    assert_eq!(tr.len() + va.len(), all);
    cfg.max_clip_frames = Some(0);
    let e = build_datasets(&clips, &cal, &map, &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("train.max_clip_frames"), "{e}");

    let d = IkConfig::default().train;
    let one = labelling_estimate_s(10_000, &d, 1);
    assert!((labelling_estimate_s(20_000, &d, 1) - 2.0 * one).abs() < 1e-9);
    assert!(labelling_estimate_s(10_000, &d, 2) < one);
    let fewer = TrainConfig {
        teacher_relabels: 0,
        ..d.clone()
    };
    assert!((labelling_estimate_s(10_000, &fewer, 1) - one / 3.0).abs() < 1e-9);
}
