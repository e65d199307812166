"""BCQ, EMaQ and PLAS training steps written the conventional way, the yardstick of
``spot bench compare --reference benchmarks/conventional_step.py --algos bcq emaq plas``.

The authors' structure (sfujim/BCQ's `BCQ.py`, Wenxuan-Zhou/PLAS's `algos.py`; EMaQ as BCQ
without the perturbation): one ``nn.Linear`` per layer and a twin critic as two towers, plain
Adam, the minibatch drawn with ``np.random.randint`` from numpy arrays and copied to tensors,
``torch.repeat_interleave`` for the sampled next actions, a Python loop for the soft update.
Written for this suite (no code of theirs); it trains nothing worth keeping, it only times the
step on the shapes of an environment. Prints one JSON line, as ../shared/bench's
reference_step.py does, so that `spot bench compare` reads either.
"""
from __future__ import annotations

import argparse
import copy
import json
import time

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

SHAPES = {"halfcheetah": (17, 6), "hopper": (11, 3), "walker2d": (17, 6), "antmaze": (29, 8)}


def mlp(inputs: int, outputs: int, hidden=(400, 300), tanh: bool = False) -> nn.Sequential:
    layers, width = [], inputs
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, outputs))
    if tanh:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class Critic(nn.Module):
    def __init__(self, s: int, a: int):
        super().__init__()
        self.q1_net, self.q2_net = mlp(s + a, 1), mlp(s + a, 1)

    def forward(self, state, action):
        sa = torch.cat([state, action], 1)
        return self.q1_net(sa), self.q2_net(sa)

    def q1(self, state, action):
        return self.q1_net(torch.cat([state, action], 1))


class VAE(nn.Module):
    def __init__(self, s: int, a: int, max_action: float = 1.0):
        super().__init__()
        self.latent_dim = 2 * a
        self.e1, self.e2 = nn.Linear(s + a, 750), nn.Linear(750, 750)
        self.mean, self.log_std = nn.Linear(750, self.latent_dim), nn.Linear(750, self.latent_dim)
        self.d1, self.d2, self.d3 = (nn.Linear(s + self.latent_dim, 750), nn.Linear(750, 750),
                                     nn.Linear(750, a))
        self.max_action = max_action

    def forward(self, state, action):
        z = F.relu(self.e2(F.relu(self.e1(torch.cat([state, action], 1)))))
        mean, log_std = self.mean(z), self.log_std(z).clamp(-4, 15)
        std = torch.exp(log_std)
        return self.decode(state, mean + std * torch.randn_like(std)), mean, std

    def decode(self, state, z=None):
        if z is None:
            z = torch.randn((state.shape[0], self.latent_dim), device=state.device).clamp(-0.5, 0.5)
        a = F.relu(self.d2(F.relu(self.d1(torch.cat([state, z], 1)))))
        return self.max_action * torch.tanh(self.d3(a))


class Perturbation(nn.Module):
    def __init__(self, s: int, a: int, phi: float = 0.05, max_action: float = 1.0):
        super().__init__()
        self.net, self.phi, self.max_action = mlp(s + a, a, tanh=True), phi, max_action

    def forward(self, state, action):
        delta = self.phi * self.max_action * self.net(torch.cat([state, action], 1))
        return (delta + action).clamp(-self.max_action, self.max_action)


def soft_update(target, source, tau=0.005):
    for tp, p in zip(target.parameters(), source.parameters(), strict=True):
        tp.data.copy_(tau * p.data + (1 - tau) * tp.data)


def soft_clip(q1, q2, lmbda=0.75):
    return lmbda * torch.min(q1, q2) + (1.0 - lmbda) * torch.max(q1, q2)


def build(algo: str, s: int, a: int, device: str) -> dict:
    m = {"critic": Critic(s, a).to(device), "vae": VAE(s, a).to(device)}
    m["critic_t"] = copy.deepcopy(m["critic"])
    m["opt_c"] = torch.optim.Adam(m["critic"].parameters(), lr=1e-3)
    if algo == "bcq":
        m["opt_vae"] = torch.optim.Adam(m["vae"].parameters())
        m["actor"] = Perturbation(s, a).to(device)
    elif algo == "plas":
        m["actor"] = mlp(s, 2 * a, tanh=True).to(device)
    if "actor" in m:
        m["actor_t"] = copy.deepcopy(m["actor"])
        m["opt_a"] = torch.optim.Adam(m["actor"].parameters(), lr=1e-4 if algo == "plas" else 1e-3)
    return m


def make_data(rows: int, s: int, a: int) -> dict:
    rng = np.random.default_rng(0)
    return {"s": rng.standard_normal((rows, s), dtype=np.float32),
            "a": rng.uniform(-1, 1, (rows, a)).astype(np.float32),
            "s2": rng.standard_normal((rows, s), dtype=np.float32),
            "r": rng.standard_normal((rows, 1), dtype=np.float32),
            "nd": np.ones((rows, 1), np.float32)}


def sample(data: dict, batch: int, device: str):
    ind = np.random.randint(0, len(data["s"]), size=batch)
    return [torch.FloatTensor(data[k][ind]).to(device) for k in ("s", "a", "s2", "r", "nd")]


def step(algo: str, m: dict, data: dict, batch: int, device: str, n: int = 10) -> None:
    state, action, next_state, reward, not_done = sample(data, batch, device)
    if algo == "bcq":
        recon, mean, std = m["vae"](state, action)
        kl = -0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean()
        vae_loss = F.mse_loss(recon, action) + 0.5 * kl
        m["opt_vae"].zero_grad()
        vae_loss.backward()
        m["opt_vae"].step()
    with torch.no_grad():
        if algo == "plas":
            next_action = m["vae"].decode(next_state, 2.0 * m["actor_t"](next_state))
            target = soft_clip(*m["critic_t"](next_state, next_action))
        else:
            repeated = torch.repeat_interleave(next_state, n, 0)
            next_action = m["vae"].decode(repeated)
            if algo == "bcq":
                next_action = m["actor_t"](repeated, next_action)
            target = soft_clip(*m["critic_t"](repeated, next_action))
            target = target.reshape(batch, -1).max(1)[0].reshape(-1, 1)
        target = reward + not_done * 0.99 * target
    q1, q2 = m["critic"](state, action)
    critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
    m["opt_c"].zero_grad()
    critic_loss.backward()
    m["opt_c"].step()
    if algo in ("bcq", "plas"):
        if algo == "bcq":
            chosen = m["actor"](state, m["vae"].decode(state))
        else:
            chosen = m["vae"].decode(state, 2.0 * m["actor"](state))
        actor_loss = -m["critic"].q1(state, chosen).mean()
        m["opt_a"].zero_grad()
        actor_loss.backward()
        m["opt_a"].step()
        soft_update(m["actor_t"], m["actor"])
    soft_update(m["critic_t"], m["critic"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["bcq", "emaq", "plas"], default="bcq")
    parser.add_argument("--env", choices=sorted(SHAPES), default="halfcheetah")
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--dataset-size", type=int, default=1_000_000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="0 keeps torch's default")
    parser.add_argument("--json", action="store_true", help="print only the JSON line")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    np.random.seed(0)
    s, a = SHAPES[args.env]
    data = make_data(args.dataset_size, s, a)
    m = build(args.algo, s, a, args.device)
    for _ in range(args.warmup):
        step(args.algo, m, data, args.batch, args.device)
    if args.device.startswith("cuda"):
        torch.cuda.synchronize()
    started = time.perf_counter()
    for _ in range(args.steps):
        step(args.algo, m, data, args.batch, args.device)
    if args.device.startswith("cuda"):
        torch.cuda.synchronize()
    rate = args.steps / (time.perf_counter() - started)
    print(json.dumps({"algo": args.algo, "env": args.env, "device": args.device,
                      "threads": torch.get_num_threads(), "batch": args.batch,
                      "steps": args.steps, "it_per_s": round(rate, 2)}))


if __name__ == "__main__":
    main()
