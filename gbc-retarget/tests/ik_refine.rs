//! The refinement of the IK network's answer (`ik::refine`): its analytic Jacobian, that its
//! steps lower `L_dist` while the proximal term holds the answer near the start, and that bad
//! settings are refused.
mod common;

use gbc_core::robot::model::Pose;
use gbc_retarget::ik::IkLosses;
use gbc_retarget::ik::refine::{RefineConfig, Refiner, refine};
use tch::{Device, Kind, Tensor};

#[test]
fn pair_jacobian_matches_finite_differences_and_the_tch_fk() {
    for name in ["h1_2", "g1"] {
        let robot = common::robot(name);
        let losses = IkLosses::new(&robot, Device::Cpu).unwrap();
        let r = Refiner::new(&robot, &losses.map, RefineConfig::default()).unwrap();
        let dof = robot.model.num_dofs();
        let mut poses = vec![Pose::IDENTITY; robot.model.links.len()];
        let q: Vec<f64> = (0..dof).map(|i| 0.6 * ((i as f64 * 1.7).sin())).collect();
        let (x, j) = r.pairs_and_jacobian(&q, &mut poses).unwrap();
        // The pair positions are those of the losses' (tch) FK.
        let qt = Tensor::from_slice(&q)
            .to_kind(Kind::Float)
            .view([1, dof as i64]);
        let x_ref = common::flat(&losses.robot_pairs(&robot, &qt).unwrap());
        for (k, p) in x.iter().enumerate() {
            for c in 0..3 {
                let d = (p.to_array()[c] - x_ref[3 * k + c]).abs();
                assert!(d < 1e-5, "{name} pair {k}: {d} m from the tch FK");
            }
        }
        let eps = 1e-6;
        for i in 0..dof {
            let (mut a, mut b) = (q.clone(), q.clone());
            a[i] += eps;
            b[i] -= eps;
            let (xa, _) = r.pairs_and_jacobian(&a, &mut poses).unwrap();
            let (xb, _) = r.pairs_and_jacobian(&b, &mut poses).unwrap();
            for k in 0..x.len() {
                let fd = (xa[k] - xb[k]) / (2.0 * eps);
                for c in 0..3 {
                    let err = (fd.to_array()[c] - j[(3 * k + c, i)]).abs();
                    assert!(err < 1e-6, "{name} DoF {i} pair {k}: Jacobian off by {err}");
                }
            }
        }
    }
}

/// From answers 0.1 rad off a reachable pose, three steps recover most of the pair distance;
/// a proximal weight far above the FK's curvature keeps the answer where it was.
#[test]
fn refinement_lowers_the_distance_and_the_proximal_term_holds_it() {
    let robot = common::robot("h1_2");
    let losses = IkLosses::new(&robot, Device::Cpu).unwrap();
    tch::manual_seed(5);
    let dof = robot.model.num_dofs() as i64;
    // Inside the limits, so that the exact answer is reachable.
    let q_star = losses
        .clamp_to_limits(&((Tensor::rand([64, dof], (Kind::Float, Device::Cpu)) - 0.5) * 0.8));
    let target = losses.robot_pairs(&robot, &q_star).unwrap();
    let q_net = &q_star + Tensor::randn([64, dof], (Kind::Float, Device::Cpu)) * 0.1;
    let dist = |q: &Tensor| {
        losses
            .dist(&robot, q, &target)
            .unwrap()
            .double_value(&[])
            .sqrt()
    };
    let before = dist(&losses.clamp_to_limits(&q_net));
    let cfg = RefineConfig {
        iterations: 3,
        proximal: 1e-6,
        damping: 1e-4,
    };
    let q = refine(&robot, &losses.map, &q_net, &target, &cfg).unwrap();
    let after = dist(&q);
    assert!(
        after.is_finite() && after < 0.05 * before,
        "distance {before} -> {after}"
    );
    // Inside the limits.
    assert!(losses.out_of_limits_fraction(&q) == 0.0);
    let held = refine(
        &robot,
        &losses.map,
        &q_net,
        &target,
        &RefineConfig {
            proximal: 1e3,
            ..cfg.clone()
        },
    )
    .unwrap();
    let moved = f64::try_from((held - losses.clamp_to_limits(&q_net)).abs().max()).unwrap();
    assert!(
        moved < 1e-3,
        "a proximal weight of 1e3 still moved the answer {moved} rad"
    );
    // No steps: the answer as it is.
    let none = RefineConfig {
        iterations: 0,
        ..cfg.clone()
    };
    let same = refine(&robot, &losses.map, &q_net, &target, &none).unwrap();
    assert!(same.equal(&q_net));
    // Each frame on its own: a frame refined alone gets the same bits as in the batch.
    let one = refine(
        &robot,
        &losses.map,
        &q_net.narrow(0, 7, 1),
        &target.narrow(0, 7, 1),
        &cfg,
    );
    assert!(one.unwrap().equal(&q.narrow(0, 7, 1)));
}

#[test]
fn bad_settings_and_inputs_are_refused_by_name() {
    let robot = common::robot("h1_2");
    let losses = IkLosses::new(&robot, Device::Cpu).unwrap();
    for (cfg, field) in [
        (
            RefineConfig {
                proximal: -1.0,
                ..Default::default()
            },
            "proximal",
        ),
        (
            RefineConfig {
                damping: f64::NAN,
                ..Default::default()
            },
            "damping",
        ),
        (
            RefineConfig {
                iterations: 1,
                proximal: 0.0,
                damping: 0.0,
            },
            "damping",
        ),
    ] {
        let e = Refiner::new(&robot, &losses.map, cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains(field), "{e}");
    }
    let r = Refiner::new(&robot, &losses.map, RefineConfig::default()).unwrap();
    let dof = robot.model.num_dofs() as i64;
    let q = Tensor::zeros([2, dof], (Kind::Float, Device::Cpu));
    let e = r.refine(&q, &Tensor::zeros([2, 3, 3], (Kind::Float, Device::Cpu)));
    assert!(e.unwrap_err().to_string().contains("shapes"));
    let p = losses.robot_pairs(&robot, &q).unwrap();
    let _ = p.narrow(0, 1, 1).fill_(f64::NAN);
    let e = r.refine(&q, &p).unwrap_err().to_string();
    assert!(e.contains("answer"), "{e}");
}

/// The step solved block by block over the pairs' chains is the step of the dense normal
/// equations `(J^T W J + (mu + lambda) I) dq = -(J^T W r + mu (q - q_net))`, and the blocks are
/// the robot's independent limbs.
#[test]
fn block_solve_is_the_dense_gauss_newton_step() {
    use nalgebra::{DMatrix, DVector};
    for (name, blocks) in [("h1_2", [5, 5, 13]), ("g1", [6, 6, 17])] {
        let robot = common::robot(name);
        let losses = IkLosses::new(&robot, Device::Cpu).unwrap();
        let cfg = RefineConfig {
            iterations: 1,
            proximal: 1e-3,
            damping: 1e-4,
        };
        let r = Refiner::new(&robot, &losses.map, cfg.clone()).unwrap();
        let sizes = r.block_sizes();
        let coupled: Vec<usize> = sizes.iter().copied().filter(|&s| s > 1).collect();
        assert_eq!(coupled, blocks, "{name}: blocks {sizes:?}");
        assert_eq!(sizes.iter().sum::<usize>(), robot.model.num_dofs());
        let dof = robot.model.num_dofs();
        let mut poses = vec![Pose::IDENTITY; robot.model.links.len()];
        // Answers well inside the limits (the step is clamped after it), targets of another
        // configuration.
        let (lo, hi): (Vec<f64>, Vec<f64>) = robot
            .model
            .dofs
            .iter()
            .map(|&j| {
                (
                    robot.model.joints[j].limits.lower,
                    robot.model.joints[j].limits.upper,
                )
            })
            .unzip();
        let mid = |i: usize, s: f64| lo[i] + (hi[i] - lo[i]) * (0.5 + 0.3 * s);
        let q: Vec<f64> = (0..dof).map(|i| mid(i, (i as f64 * 1.3).sin())).collect();
        let q_t: Vec<f64> = (0..dof)
            .map(|i| mid(i, (i as f64 * 0.7 + 1.0).cos()))
            .collect();
        let (target, _) = r.pairs_and_jacobian(&q_t, &mut poses).unwrap();
        let (x, j) = r.pairs_and_jacobian(&q, &mut poses).unwrap();
        let sum: f64 = losses.map.weight.iter().sum();
        let p = x.len();
        let w = DMatrix::from_fn(3 * p, 3 * p, |a, b| {
            if a == b {
                losses.map.weight[a / 3] / sum
            } else {
                0.0
            }
        });
        let res = DVector::from_fn(3 * p, |a, _| (x[a / 3] - target[a / 3]).to_array()[a % 3]);
        let h =
            j.transpose() * &w * &j + DMatrix::identity(dof, dof) * (cfg.proximal + cfg.damping);
        let g = j.transpose() * &w * res;
        let dq = h.cholesky().unwrap().solve(&g);
        let want: Vec<f64> = (0..dof)
            .map(|i| (q[i] - dq[i]).clamp(lo[i], hi[i]))
            .collect();

        let f = |v: &[f64]| {
            Tensor::from_slice(v)
                .to_kind(Kind::Float)
                .view([1, dof as i64])
        };
        let tg: Vec<f64> = target.iter().flat_map(|t| t.to_array()).collect();
        let got = r
            .refine(
                &f(&q),
                &Tensor::from_slice(&tg)
                    .to_kind(Kind::Float)
                    .view([1, p as i64, 3]),
            )
            .unwrap();
        let got = common::flat(&got);
        let moved: f64 = dq.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(
            moved > 1e-2,
            "{name}: the step should move the answer ({moved} rad)"
        );
        for i in 0..dof {
            // The f32 interface rounds the answer and targets: 1e-4 rad of a step of 1e-2+.
            let d = (got[i] - want[i]).abs();
            assert!(
                d < 1e-4,
                "{name} DoF {i}: {} against the dense {}",
                got[i],
                want[i]
            );
        }
    }
}

/// A DoF that no mapping pair lies below (H1-2's ankle rolls and wrist yaws) keeps the
/// network's answer: the refinement, and the teacher labels `train.relabel_by = "refine"`
/// makes with it, move only what the pair positions ask for.
#[test]
fn dofs_no_pair_depends_on_keep_the_answer() {
    let robot = common::robot("h1_2");
    let losses = IkLosses::new(&robot, Device::Cpu).unwrap();
    let cfg = RefineConfig {
        iterations: 3,
        proximal: 1e-4,
        damping: 1e-4,
    };
    tch::manual_seed(9);
    let dof = robot.model.num_dofs() as i64;
    let q_net = losses
        .clamp_to_limits(&((Tensor::rand([16, dof], (Kind::Float, Device::Cpu)) - 0.5) * 0.6));
    let target = losses.robot_pairs(&robot, &(&q_net * 0.5)).unwrap();
    let q = refine(&robot, &losses.map, &q_net, &target, &cfg).unwrap();
    let free: Vec<usize> = robot
        .model
        .dofs
        .iter()
        .enumerate()
        .filter(|(_, j)| {
            let n = &robot.model.joints[**j].name;
            n.contains("ankle_roll") || n.contains("wrist_yaw")
        })
        .map(|(i, _)| i)
        .collect();
    assert_eq!(free.len(), 4);
    let moved = (&q - &q_net).abs();
    for &i in &free {
        let m = moved.select(1, i as i64).max().double_value(&[]);
        assert!(m < 1e-6, "DoF {i} moved {m} rad");
    }
    // The others do move towards the targets.
    assert!(moved.max().double_value(&[]) > 1e-2);
}
