# rsl_rl side of bench-train: times PPO.update() of rsl_rl's MLP actor-critic on synthetic
# rollouts of the same shape as the Rust side. Prints one JSON line.
import importlib, importlib.machinery, json, sys, time, types

import torch

# rsl_rl imports its logging back-ends at import time; the update does not use them, so absent
# optional packages (tensorboard, GitPython, onnx) are replaced by empty modules.
for name, attrs in (("torch.utils.tensorboard", ("SummaryWriter",)), ("git", ("Repo",)), ("onnx", ()), ("onnxscript", ())):
    try:
        importlib.import_module(name)
    except Exception:
        m = types.ModuleType(name)
        m.__spec__ = importlib.machinery.ModuleSpec(name, None)
        for a in attrs:
            setattr(m, a, type(a, (), {}))
        sys.modules[name] = m
from tensordict import TensorDict
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage

n, t, dp, dc, a, threads, repeats = (int(x) for x in sys.argv[1:8])
torch.set_num_threads(threads)
torch.manual_seed(0)


def obs():
    return TensorDict({"policy": torch.randn(n, dp), "critic": torch.randn(n, dc)}, batch_size=[n])


o = obs()
groups = {"actor": ["policy"], "critic": ["critic"]}
hidden = [512, 256, 128]
actor = MLPModel(o, groups, "actor", a, hidden_dims=hidden, activation="elu", obs_normalization=True,
                 distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
critic = MLPModel(o, groups, "critic", 1, hidden_dims=hidden, activation="elu", obs_normalization=True)
storage = RolloutStorage("rl", n, t, o, [a])
alg = PPO(actor, critic, storage)
alg.train_mode()
times = []
infer = []
for r in range(repeats + 1):
    for _ in range(t):
        t0 = time.perf_counter()
        with torch.inference_mode():
            alg.act(o)
        infer.append(time.perf_counter() - t0)
        o = obs()
        with torch.inference_mode():
            alg.process_env_step(o, torch.randn(n), torch.rand(n) < 1.0 / 24, {"time_outs": torch.zeros(n)})
    with torch.inference_mode():
        alg.compute_returns(o)
    t0 = time.perf_counter()
    alg.update()
    if r > 0:  # the first update is a warm-up
        times.append(time.perf_counter() - t0)
times.sort()
infer.sort()
print(json.dumps({"rsl_rl_update_s": times[len(times) // 2], "rsl_rl_inference_ms_per_step": 1e3 * infer[len(infer) // 2]}))
