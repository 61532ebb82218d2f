# PyTorch peer of bench-train's MMTransformer figure: a plain PyTorch actor-critic of the same
# shape as the Rust MMTransformer (per-term linear token embeddings, [cls] obs [sep] ref, learned
# position and type embeddings, RMSNorm, nn.TransformerEncoder with norm_first, GELU, FFN 4 x
# d_model, no dropout, action head on [cls], MLP / transformer / shared critic) and the same PPO
# update (5 epochs x 4 mini-batches by default, clipped surrogate and value loss, entropy bonus,
# adaptive KL learning rate, per-network gradient clipping, Adam). Prints one JSON line.
import json, sys, time

import torch
from torch import nn

(n, t, dp, dc, a, threads, repeats, d, layers, heads, obs_tokens, dr, ref_tokens) = (int(x) for x in sys.argv[1:14])
ref_fraction = float(sys.argv[14])
critic_kind = sys.argv[15]
torch.set_num_threads(threads)
torch.manual_seed(0)


def even_terms(width, k):
    k = max(1, min(k, width))
    return [width // k + (1 if i < width % k else 0) for i in range(k)]


class Tower(nn.Module):
    def __init__(self, obs_terms, ref_terms):
        super().__init__()
        self.obs_terms, self.ref_terms = obs_terms, ref_terms
        self.obs_embed = nn.ModuleList(nn.Linear(w, d) for w in obs_terms)
        self.ref_embed = nn.ModuleList(nn.Linear(w, d) for w in ref_terms)
        self.cls = nn.Parameter(torch.randn(d) * 0.02)
        self.sep = nn.Parameter(torch.randn(d) * 0.02)
        self.pos = nn.Parameter(torch.randn(2 + len(obs_terms) + len(ref_terms), d) * 0.02)
        self.types = nn.Parameter(torch.randn(3, d) * 0.02)
        self.norm = nn.RMSNorm(d, eps=1e-6)
        layer = nn.TransformerEncoderLayer(d, heads, 4 * d, dropout=0.0, activation="gelu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(d), enable_nested_tensor=False)

    def forward(self, x, r, m):
        b = x.shape[0]
        o = torch.stack([e(c) for e, c in zip(self.obs_embed, torch.split(x, self.obs_terms, 1))], 1) + self.types[1]
        rt = torch.stack([e(c) for e, c in zip(self.ref_embed, torch.split(r, self.ref_terms, 1))], 1) + self.types[2]
        cls = (self.cls + self.types[0]).expand(b, 1, d)
        sep = (self.sep + self.types[0]).expand(b, 1, d)
        seq = self.norm(torch.cat([cls, o, sep, rt], 1) + self.pos)
        pad = None
        if not bool(m.all()):
            keep = torch.cat([torch.ones(b, 1 + len(self.obs_terms), dtype=torch.bool), m[:, None].expand(b, 1 + len(self.ref_terms))], 1)
            pad = ~keep
        return self.encoder(seq, src_key_padding_mask=pad)[:, 0]


def mlp(i, o):
    dims = [i, 512, 256, 128]
    mods = []
    for x, y in zip(dims[:-1], dims[1:]):
        mods += [nn.Linear(x, y), nn.ELU()]
    return nn.Sequential(*mods, nn.Linear(dims[-1], o))


obs_terms, ref_terms = even_terms(dp, obs_tokens), even_terms(dr, ref_tokens)
actor = Tower(obs_terms, ref_terms)
head = nn.Linear(d, a)
std = nn.Parameter(torch.ones(a))
if critic_kind == "mlp":
    critic = mlp(dc + dr + 1, 1)
elif critic_kind == "transformer":
    critic = nn.ModuleDict({"tower": Tower(even_terms(dc, obs_tokens), ref_terms), "head": nn.Linear(d, 1)})
else:
    critic = nn.Linear(d, 1)
actor_params = list(actor.parameters()) + list(head.parameters()) + [std]
critic_params = list(critic.parameters())
opt = torch.optim.Adam(actor_params + critic_params, lr=1e-3)


def forward(po, co, r, m):
    cls = actor(po, r, m)
    mean = head(cls)
    if critic_kind == "mlp":
        v = critic(torch.cat([co, r * m[:, None].float(), m[:, None].float()], 1))
    elif critic_kind == "transformer":
        v = critic["head"](critic["tower"](co, r, m))
    else:
        v = critic(cls)
    return mean, std.clamp_min(1e-6).expand_as(mean), v.squeeze(-1)


def batch(k):
    m = torch.rand(k) < ref_fraction
    return torch.randn(k, dp), torch.randn(k, dc), torch.randn(k, dr) * m[:, None].float(), m


lr, epochs, mbs, clip = 1e-3, 5, 4, 0.2
times, infer = [], []
for rep in range(repeats + 1):
    po, co, r, m = batch(n * t)
    with torch.inference_mode():
        for s in range(t):
            t0 = time.perf_counter()
            sl = slice(s * n, (s + 1) * n)
            mu, sd, v = forward(po[sl], co[sl], r[sl], m[sl])
            torch.normal(mu, sd)
            infer.append(time.perf_counter() - t0)
        old_mu, old_sd, old_v = forward(po, co, r, m)
    actions = torch.normal(old_mu, old_sd)
    old_lp = torch.distributions.Normal(old_mu, old_sd).log_prob(actions).sum(-1)
    returns = old_v + torch.randn(n * t)
    adv = torch.randn(n * t)
    t0 = time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(n * t)
        for idx in perm.chunk(mbs):
            mu, sd, v = forward(po[idx], co[idx], r[idx], m[idx])
            dist = torch.distributions.Normal(mu, sd)
            lp = dist.log_prob(actions[idx]).sum(-1)
            ent = dist.entropy().sum(-1).mean()
            with torch.no_grad():
                kl = (torch.log(sd / old_sd[idx] + 1e-5) + (old_sd[idx] ** 2 + (old_mu[idx] - mu) ** 2) / (2 * sd ** 2) - 0.5).sum(-1).mean()
                if kl > 0.02:
                    lr = max(1e-5, lr / 1.5)
                elif 0 < kl < 0.005:
                    lr = min(1e-2, lr * 1.5)
                for g in opt.param_groups:
                    g["lr"] = lr
            ratio = torch.exp(lp - old_lp[idx])
            surr = torch.max(-adv[idx] * ratio, -adv[idx] * ratio.clamp(1 - clip, 1 + clip)).mean()
            vc = old_v[idx] + (v - old_v[idx]).clamp(-clip, clip)
            vl = torch.max((v - returns[idx]) ** 2, (vc - returns[idx]) ** 2).mean()
            loss = surr + vl - 0.01 * ent
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(actor_params, 1.0)
            nn.utils.clip_grad_norm_(critic_params, 1.0)
            opt.step()
    if rep > 0:  # the first update is a warm-up
        times.append(time.perf_counter() - t0)
times.sort()
infer.sort()
print(json.dumps({"pytorch_update_s": times[len(times) // 2], "pytorch_inference_ms_per_step": 1e3 * infer[len(infer) // 2]}))
