//! DAgger-MMPPO stage 2 inside PPO, with the MLP policy the imitation tasks use by default:
//! the MLP's LoRA teacher moves only its adapters; the auxiliary imitation loss pulls the PPO
//! actor to the teacher; and the TorchScript export of the actor reproduces the Rust forward
//! pass (MLP and MMTransformer, rows with and without a reference), in libtorch and in Python's
//! `torch.jit.load` (the torch wheel that provisions libtorch, `tests/torchscript_in_python.py`).

use std::collections::BTreeMap;

use gbc_core::vec_env::{
    ObsGroupSpec, ObservationSpec, Observations, POLICY_GROUP, ReferenceObservation, VecEnv,
};
use gbc_rl::algorithms::{AuxiliaryLoss, PpoConfig};
use gbc_rl::envs::toy::{PointMassConfig, PointMassTracking};
use gbc_rl::export::{ExportSpec, export_torchscript, load_torchscript, run_module};
use gbc_rl::modules::dagger::{DaggerConfig, DaggerImitation, LoraTeacher, imitation_loss};
use gbc_rl::modules::distribution::Gaussian;
use gbc_rl::modules::{
    ActorCritic, MlpActorCritic, MlpActorCriticConfig, MmTransformerActorCritic,
    MmTransformerConfig, TokenizerConfig,
};
use gbc_rl::rng::TrainerRng;
use gbc_rl::runners::{OnPolicyRunner, RunnerConfig};
use tch::{Kind, Tensor};

fn mlp(spec: &ObservationSpec, seed: u64) -> MlpActorCritic {
    MlpActorCritic::new(
        spec,
        2,
        MlpActorCriticConfig {
            actor_hidden_dims: vec![32, 32],
            critic_hidden_dims: vec![32, 32],
            use_reference: spec.reference_dim.is_some(),
            ..Default::default()
        },
        seed,
    )
    .unwrap()
}

fn sq_dist(a: &Tensor, b: &Tensor) -> f64 {
    (a - b)
        .square()
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float)
        .double_value(&[])
}

fn tracking_env(seed: u64) -> PointMassTracking {
    PointMassTracking::new(PointMassConfig {
        num_envs: 64,
        seed,
        ..Default::default()
    })
}

/// PPO on `tracking_env(3)` from `mlp(&spec, 4)`, `steps` steps per env and iteration, no
/// progress bar, saving only where `log_dir` asks for it.
fn tracking_runner(
    spec: &ObservationSpec,
    steps: usize,
    log_dir: Option<std::path::PathBuf>,
) -> OnPolicyRunner<PointMassTracking, MlpActorCritic> {
    let cfg = RunnerConfig {
        progress: false,
        save_interval: 0,
        num_steps_per_env: steps,
        log_dir,
        ..Default::default()
    };
    OnPolicyRunner::new(tracking_env(3), mlp(spec, 4), PpoConfig::default(), cfg).unwrap()
}

#[test]
fn the_mlp_teacher_learns_through_its_adapters_only() {
    let mut env = tracking_env(1);
    let spec = env.observation_spec();
    let obs = env.reset().unwrap();
    let config = DaggerConfig {
        teacher_learning_rate: 3e-3,
        ..Default::default()
    };
    let mut teacher = LoraTeacher::new(Box::new(mlp(&spec, 2)), config, 0).unwrap();
    // Only adapters train: 3 linears, A and B each.
    assert_eq!(teacher.net.actor_parameters().len(), 6);
    assert!(teacher.net.critic_parameters().is_empty());
    let before: BTreeMap<String, Tensor> = teacher
        .net
        .state_dict()
        .into_iter()
        .map(|(n, t)| (n, t.copy()))
        .collect();
    // A fresh adapter (B = 0) leaves the prior unchanged.
    let prior = mlp(&spec, 2);
    let a0 = teacher.actions(&obs).unwrap();
    assert!(a0.allclose(
        &tch::no_grad(|| prior.act_inference(&obs).unwrap()),
        1e-6,
        1e-6,
        false
    ));

    let target = tch::no_grad(|| mlp(&spec, 9).act_inference(&obs).unwrap());
    let d0 = sq_dist(&a0, &target);
    for _ in 0..60 {
        teacher.update(&obs, &target, 0.0).unwrap();
    }
    let d1 = sq_dist(&teacher.actions(&obs).unwrap(), &target);
    assert!(d1 < 0.5 * d0, "teacher-target distance {d0} -> {d1}");
    let mut moved = 0;
    for (n, t) in teacher.net.state_dict() {
        let b = before.get(&n).unwrap_or_else(|| panic!("new tensor {n}"));
        if n.starts_with("actor_lora.") {
            moved += usize::from(!t.equal(b));
        } else {
            assert!(t.equal(b), "frozen {n} changed");
        }
    }
    assert!(moved >= 3, "only {moved} adapter tensors moved");
}

/// PPO with the stage-2 auxiliary loss (teacher frozen, rho = 1) ends far closer to the teacher
/// than the same PPO run without it, from the same start.
#[test]
fn the_imitation_loss_pulls_the_ppo_actor_to_the_teacher() {
    let spec = tracking_env(3).observation_spec();
    let probe = tracking_env(5).reset().unwrap();
    let teacher_net = mlp(&spec, 11);
    let target = tch::no_grad(|| teacher_net.act_inference(&probe).unwrap());
    let run = |with_dagger: bool| -> f64 {
        let mut r = tracking_runner(&spec, 16, None);
        if with_dagger {
            let dagger = DaggerConfig {
                imitation_weight: 1.0,
                rho_start: 1.0,
                rho_end: 1.0,
                ..Default::default()
            };
            let t = LoraTeacher::new(Box::new(mlp(&spec, 11)), dagger, 0).unwrap();
            r.add_auxiliary_loss(Box::new(DaggerImitation::new(t)));
        }
        let stats = r.learn(8).unwrap();
        if with_dagger {
            let names: Vec<&str> = stats[0]
                .update
                .auxiliary
                .iter()
                .map(|(n, _)| n.as_str())
                .collect();
            assert!(names.contains(&"dagger/imitation_nll"), "{names:?}");
            assert!(names.contains(&"dagger/rho"), "{names:?}");
        }
        tch::no_grad(|| sq_dist(&r.policy.act_inference(&probe).unwrap(), &target))
    };
    let plain = run(false);
    let dagger = run(true);
    assert!(
        dagger < 0.3 * plain,
        "distance to the teacher: {dagger} with DAgger vs {plain} without"
    );
}

/// The imitation term as it was computed before it was skipped at zero weight: the teacher's
/// negative log-likelihood times 0, added to the actor's loss.
struct ZeroWeighted(LoraTeacher);
impl AuxiliaryLoss for ZeroWeighted {
    fn name(&self) -> &str {
        "zero"
    }
    fn loss(
        &mut self,
        _: &dyn ActorCritic,
        obs: &Observations,
        actor: &Gaussian,
    ) -> gbc_rl::Result<Option<Tensor>> {
        let target = self.0.actions(obs)?;
        let held = Gaussian {
            mean: actor.mean.shallow_clone(),
            std: actor.std.detach(),
        };
        Ok(Some(imitation_loss(&held, &target) * 0.0))
    }
}

/// Once `w_im` is zero and the teacher frozen (`rho = 1`), the term is skipped, which gives the
/// same bits as computing it at weight zero (and as plain PPO), and its figures read NaN.
#[test]
fn a_frozen_teacher_at_zero_weight_is_skipped_without_changing_the_run() {
    let spec = tracking_env(3).observation_spec();
    let probe = tracking_env(5).reset().unwrap();
    let dagger = DaggerConfig {
        imitation_weight: 0.0,
        rho_start: 1.0,
        rho_end: 1.0,
        ..Default::default()
    };
    let run = |aux: Option<Box<dyn AuxiliaryLoss>>| {
        let mut r = tracking_runner(&spec, 8, None);
        if let Some(a) = aux {
            r.add_auxiliary_loss(a);
        }
        let stats = r.learn(3).unwrap();
        let figures = stats[2].update.auxiliary.clone();
        (
            tch::no_grad(|| r.policy.act_inference(&probe).unwrap()),
            figures,
        )
    };
    let teacher = || LoraTeacher::new(Box::new(mlp(&spec, 11)), dagger.clone(), 0).unwrap();
    let (plain, _) = run(None);
    let (computed, _) = run(Some(Box::new(ZeroWeighted(teacher()))));
    let (skipped, figures) = run(Some(Box::new(DaggerImitation::new(teacher()))));
    assert!(
        computed.equal(&plain),
        "a zero-weighted term changed the run"
    );
    assert!(skipped.equal(&computed), "skipping changed the run");
    for name in ["dagger/imitation_nll", "dagger/teacher_actor_rms"] {
        let v = figures.iter().find(|(n, _)| n == name).map(|(_, v)| *v);
        assert!(v.is_some_and(f64::is_nan), "{name}: {v:?}");
    }
}

fn check_round_trip(policy: &dyn ActorCritic, spec: &ObservationSpec, dir: &std::path::Path) {
    let espec = ExportSpec::new(spec, &policy.actor_groups(), 2).unwrap();
    let path = dir.join("policy.pt");
    let json = export_torchscript(policy, &espec, &path).unwrap();
    assert!(json.is_file());
    let module = load_torchscript(&path).unwrap();
    // A batch the trace never saw: other values, another size, garbage in masked rows.
    let mut rng = TrainerRng::seed_from_u64(17);
    let b = 9;
    let x = rng.normal_tensor(&[b, spec.group_dim(POLICY_GROUP).unwrap() as i64]);
    let mut inputs = vec![x.shallow_clone()];
    let mut reference = None;
    if let Some(r) = spec.reference_dim {
        let mask = Tensor::from_slice(&[true, false, true, true, false, false, true, false, true]);
        let ref_obs = rng.normal_tensor(&[b, r as i64]);
        // Masked rows may hold anything.
        let _ = ref_obs.get(1).fill_(1e9);
        inputs.push(ref_obs.shallow_clone());
        inputs.push(mask.shallow_clone());
        reference = Some(ReferenceObservation { obs: ref_obs, mask });
    }
    let obs = Observations::new(vec![(POLICY_GROUP.into(), x)], reference);
    let want = tch::no_grad(|| policy.act_inference(&obs).unwrap());
    let got = run_module(&module, &inputs).unwrap();
    assert_eq!(got.size(), [b, 2]);
    let err = (&got - &want).abs().max().double_value(&[]);
    assert!(
        err < 1e-5,
        "TorchScript vs Rust forward: max abs error {err}"
    );
    python_round_trip(&path, &inputs, &want, dir);
}

fn tensor_json(t: &Tensor) -> serde_json::Value {
    let (dtype, data): (&str, serde_json::Value) = if t.kind() == Kind::Bool {
        ("bool", Vec::<bool>::try_from(t.view([-1])).unwrap().into())
    } else {
        let v = Vec::<f32>::try_from(t.to_kind(Kind::Float).view([-1])).unwrap();
        // Masked rows hold 1e9 on purpose: JSON keeps f32 values exactly.
        ("float32", v.into())
    };
    serde_json::json!({ "shape": t.size(), "dtype": dtype, "data": data })
}

/// The exported file in Python's torch (the provisioned wheel's `torch` package): the same
/// inputs give the Rust actions.
fn python_round_trip(
    policy: &std::path::Path,
    inputs: &[Tensor],
    want: &Tensor,
    dir: &std::path::Path,
) {
    let ws = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let torch_dir = std::env::var_os("LIBTORCH")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| ws.join(".libtorch/torch"));
    let site = torch_dir.parent().unwrap().to_path_buf();
    assert!(
        site.join("torch/__init__.py").is_file(),
        "{}: no torch Python package (run `cargo gbc setup`)",
        site.display()
    );
    let io = serde_json::json!({
        "inputs": inputs.iter().map(tensor_json).collect::<Vec<_>>(),
        "output_shape": want.size(),
        "output": Vec::<f32>::try_from(want.view([-1])).unwrap(),
    });
    let io_path = dir.join("io.json");
    std::fs::write(&io_path, io.to_string()).unwrap();
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/torchscript_in_python.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(policy)
        .arg(&io_path)
        .env("PYTHONPATH", &site)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "torch.jit.load in Python: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("max_abs_error"), "{stdout}");
}

#[test]
fn torchscript_export_matches_the_rust_forward_pass() {
    let dir = tempfile::tempdir().unwrap();
    // MLP with the reference stream and running normalization folded in.
    let mut env = tracking_env(7);
    let spec = env.observation_spec();
    let mut m = mlp(&spec, 3);
    let obs = env.reset().unwrap();
    m.update_normalization(&obs);
    m.update_normalization(&obs);
    m.set_training(false);
    check_round_trip(&m, &spec, dir.path());

    // MMTransformer with the key-padding mask.
    let spec = ObservationSpec {
        groups: vec![ObsGroupSpec {
            name: POLICY_GROUP.into(),
            dim: 4,
        }],
        reference_dim: Some(4),
    };
    let c = MmTransformerConfig {
        d_model: 16,
        num_heads: 2,
        num_layers: 2,
        observation: TokenizerConfig::per_term(vec![2, 2]),
        reference: TokenizerConfig::per_term(vec![2, 2]),
        critic_hidden_dims: vec![16],
        ..Default::default()
    };
    let mut t = MmTransformerActorCritic::new(&spec, 2, c, 5).unwrap();
    t.set_training(false);
    let sub = dir.path().join("mmt");
    std::fs::create_dir_all(&sub).unwrap();
    check_round_trip(&t, &spec, &sub);
}

/// A checkpoint carries the DAgger term (the teacher's trained adapters, their optimizer, the
/// `rho` schedule's position): a fresh runner with a fresh teacher resumes with the same teacher.
#[test]
fn the_teacher_and_its_schedule_resume_from_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let spec = tracking_env(3).observation_spec();
    let dagger = DaggerConfig {
        rho_anneal_iterations: 10,
        teacher_learning_rate: 3e-3,
        ..Default::default()
    };
    let runner = |dir: Option<std::path::PathBuf>| {
        let mut r = tracking_runner(&spec, 8, dir);
        let t = LoraTeacher::new(Box::new(mlp(&spec, 4)), dagger.clone(), 0).unwrap();
        r.add_auxiliary_loss(Box::new(DaggerImitation::new(t)));
        r
    };
    let mut a = runner(Some(dir.path().to_path_buf()));
    let rho_a = a.learn(3).unwrap()[2]
        .update
        .auxiliary
        .iter()
        .find(|(n, _)| n == "dagger/rho")
        .unwrap()
        .1;
    let ck = dir.path().join("model_3.safetensors");
    let saved = gbc_rl::checkpoint::load(&ck).unwrap();
    assert!(
        saved
            .aux
            .keys()
            .any(|k| k.starts_with("dagger.teacher.adapter.")),
        "{:?}",
        saved.aux.keys()
    );
    let mut b = runner(None);
    b.load(&ck).unwrap();
    // The resumed teacher is the saved one, tensor for tensor ...
    let again = dir.path().join("resumed.safetensors");
    b.save(&again).unwrap();
    let resumed = gbc_rl::checkpoint::load(&again).unwrap();
    assert_eq!(resumed.aux.len(), saved.aux.len());
    for (k, t) in &saved.aux {
        assert!(t.equal(&resumed.aux[k]), "{k} differs after resume");
    }
    // ... and the rho schedule goes on from where it stopped.
    let next = |r: &mut OnPolicyRunner<PointMassTracking, MlpActorCritic>| {
        r.learn(1).unwrap()[0]
            .update
            .auxiliary
            .iter()
            .find(|(n, _)| n == "dagger/rho")
            .unwrap()
            .1
    };
    let (ra, rb) = (next(&mut a), next(&mut b));
    assert!(
        ra > rho_a && (ra - rb).abs() < 1e-12,
        "rho {rho_a} -> {ra} vs resumed {rb}"
    );
}

/// `imitation_final_weight` anneals `w_im` linearly over `imitation_anneal_iterations` (logged
/// as `dagger/imitation_weight`), then holds it; a negative weight is refused by name.
#[test]
fn the_imitation_weight_anneals_to_its_final_value() {
    let spec = tracking_env(3).observation_spec();
    let dagger = DaggerConfig {
        imitation_weight: 1.0,
        imitation_final_weight: Some(0.0),
        imitation_anneal_iterations: 2,
        ..Default::default()
    };
    assert_eq!(
        (0..4)
            .map(|i| dagger.imitation_weight_at(i))
            .collect::<Vec<_>>(),
        [1.0, 0.5, 0.0, 0.0]
    );
    let mut r = tracking_runner(&spec, 8, None);
    let t = LoraTeacher::new(Box::new(mlp(&spec, 4)), dagger.clone(), 0).unwrap();
    r.add_auxiliary_loss(Box::new(DaggerImitation::new(t)));
    let logged: Vec<f64> = r
        .learn(4)
        .unwrap()
        .iter()
        .map(|s| {
            s.update
                .auxiliary
                .iter()
                .find(|(n, _)| n == "dagger/imitation_weight")
                .unwrap()
                .1
        })
        .collect();
    assert_eq!(logged, [1.0, 0.5, 0.0, 0.0]);
    let bad = DaggerConfig {
        imitation_final_weight: Some(-1.0),
        ..Default::default()
    };
    let err = LoraTeacher::new(Box::new(mlp(&spec, 4)), bad, 0)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("imitation_final_weight"), "{err}");
}
