"""BCQ, EMaQ, PLAS, BEAR, CQL and BC training steps written the conventional way, the yardstick
of ``spot bench compare --reference benchmarks/conventional_step.py --algos bcq emaq plas bear
cql bc``.

The authors' structure (sfujim/BCQ's `BCQ.py`, Wenxuan-Zhou/PLAS's `algos.py`; EMaQ as BCQ
without the perturbation; rlkit's `bear.py` and `cql.py` of the D4RL code; TD3+BC's actor for
BC): one ``nn.Linear`` per layer and a twin critic as two towers, plain Adam, the minibatch
drawn with ``np.random.randint`` from numpy arrays and copied to tensors, the state repeated
once per sampled action, a Python loop for the soft update. rlkit's policy and critic calls
are theirs: one network call per set of sampled actions, one per critic. (Its policy backward,
which the authors' code runs after the critics' steps, runs before them here: modern torch
refuses their order.)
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
        return self.max_action * torch.tanh(self.decode_raw(state, z))

    def decode_raw(self, state, z=None):
        """The decoder's output before its tanh (BEAR's MMD compares actions there)."""
        if z is None:
            z = torch.randn((state.shape[0], self.latent_dim), device=state.device).clamp(-0.5, 0.5)
        return self.d3(F.relu(self.d2(F.relu(self.d1(torch.cat([state, z], 1))))))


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


class TanhGaussian(nn.Module):
    """rlkit's TanhGaussianPolicy: a ReLU trunk, mean and log-std heads, log-std in [-5, 2]."""

    def __init__(self, s: int, a: int, hidden=(256, 256)):
        super().__init__()
        self.trunk = mlp(s, hidden[-1], hidden[:-1])
        self.mean, self.log_std = nn.Linear(hidden[-1], a), nn.Linear(hidden[-1], a)

    def forward(self, state):
        h = F.relu(self.trunk(state))
        mean, log_std = self.mean(h), self.log_std(h).clamp(-5, 2)
        std = log_std.exp()
        pre_tanh = mean + std * torch.randn_like(std)
        action = torch.tanh(pre_tanh)
        log_prob = (torch.distributions.Normal(mean, std).log_prob(pre_tanh)
                    - torch.log(1 - action * action + 1e-6)).sum(1, keepdim=True)
        return action, log_prob, pre_tanh


def towers(s: int, a: int, hidden) -> dict:
    m = {"qf1": mlp(s + a, 1, hidden), "qf2": mlp(s + a, 1, hidden)}
    m["qf1_t"], m["qf2_t"] = copy.deepcopy(m["qf1"]), copy.deepcopy(m["qf2"])
    m["opt_q1"] = torch.optim.Adam(m["qf1"].parameters(), lr=3e-4)
    m["opt_q2"] = torch.optim.Adam(m["qf2"].parameters(), lr=3e-4)
    return m


def build_rlkit(algo: str, s: int, a: int, device: str) -> dict:
    hidden = (256, 256, 256) if algo == "cql" else (256, 256)
    m = towers(s, a, hidden) | {"pi": TanhGaussian(s, a, hidden)}
    m["opt_pi"] = torch.optim.Adam(m["pi"].parameters(), lr=1e-4)
    m["log_alpha"] = torch.zeros(1, requires_grad=True)
    m["opt_alpha"] = torch.optim.Adam([m["log_alpha"]], lr=1e-4 if algo == "cql" else 1e-3)
    if algo == "bear":
        m["vae"] = VAE(s, a)
        m["opt_vae"] = torch.optim.Adam(m["vae"].parameters(), lr=3e-4)
    return {k: v.to(device) if isinstance(v, nn.Module) else v for k, v in m.items()}


def build(algo: str, s: int, a: int, device: str) -> dict:
    if algo in ("bear", "cql"):
        return build_rlkit(algo, s, a, device)
    if algo == "bc":
        actor = mlp(s, a, (256, 256), tanh=True).to(device)
        return {"actor": actor, "opt_a": torch.optim.Adam(actor.parameters(), lr=3e-4)}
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


def q_of(net, state, action):
    """rlkit's _get_tensor_values: the state repeated once per action, in a row."""
    repeat = action.shape[0] // state.shape[0]
    state = state.unsqueeze(1).repeat(1, repeat, 1).view(-1, state.shape[1])
    return net(torch.cat([state, action], 1)).view(-1, repeat, 1)


def repeat_rows(x, n: int):
    return x.unsqueeze(1).repeat(1, n, 1).view(x.shape[0] * n, x.shape[1])


def mmd_laplacian(x, y, sigma: float = 20.0):
    def k(p, q):
        return (-(p.unsqueeze(2) - q.unsqueeze(1)).abs().sum(-1) / (2 * sigma)).exp().mean((1, 2))
    return (k(x, x) + k(y, y) - 2 * k(x, y) + 1e-6).sqrt()


def vae_step(m: dict, state, action) -> None:
    """One step of the jointly trained VAE (BCQ's, BEAR's): MSE + 0.5 KL."""
    recon, mean, std = m["vae"](state, action)
    kl = -0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean()
    vae_loss = F.mse_loss(recon, action) + 0.5 * kl
    m["opt_vae"].zero_grad()
    vae_loss.backward()
    m["opt_vae"].step()


def bear_step(m: dict, state, action, next_state, reward, not_done, it: int, n: int = 4):
    vae_step(m, state, action)
    with torch.no_grad():
        repeated = repeat_rows(next_state, 10)
        next_action = m["pi"](repeated)[0]
        sa = torch.cat([repeated, next_action], 1)
        target = soft_clip(m["qf1_t"](sa), m["qf2_t"](sa)).view(state.shape[0], -1).max(1)[0]
        target = reward + not_done * 0.99 * target.view(-1, 1)
    for net in ("qf1", "qf2"):
        loss = (m[net](torch.cat([state, action], 1)) - target).pow(2).mean()
        m["opt_" + net.replace("qf", "q")].zero_grad()
        loss.backward()
        m["opt_" + net.replace("qf", "q")].step()
    with torch.no_grad():  # the VAE's n decoded samples, before their tanh
        raw_vae = m["vae"].decode_raw(repeat_rows(state, n)).view(state.shape[0], n, -1)
    actor_actions, _, raw_actor = m["pi"](repeat_rows(state, n))
    mmd = mmd_laplacian(raw_vae, raw_actor.view(state.shape[0], n, -1))
    first = actor_actions.view(state.shape[0], n, -1)[:, 0]
    sa = torch.cat([state, first], 1)
    q = torch.min(m["qf1"](sa), m["qf2"](sa))[:, 0]
    alpha = m["log_alpha"].exp()
    policy_loss = (-q * (it >= 40_000) + alpha * (mmd - 0.05)).mean()
    m["opt_pi"].zero_grad()
    policy_loss.backward(retain_graph=True, inputs=list(m["pi"].parameters()))
    m["opt_pi"].step()
    m["opt_alpha"].zero_grad()
    (-policy_loss).backward(inputs=[m["log_alpha"]])
    m["opt_alpha"].step()
    m["log_alpha"].data.clamp_(-5.0, 10.0)
    soft_update(m["qf1_t"], m["qf1"])
    soft_update(m["qf2_t"], m["qf2"])


def cql_step(m: dict, state, action, next_state, reward, not_done, it: int, n: int = 10):
    new_actions, log_pi, _ = m["pi"](state)
    alpha_loss = -(m["log_alpha"] * (log_pi - action.shape[1]).detach()).mean()
    m["opt_alpha"].zero_grad()
    alpha_loss.backward()
    m["opt_alpha"].step()
    alpha = m["log_alpha"].exp()
    sa = torch.cat([state, new_actions], 1)
    policy_loss = (alpha * log_pi - torch.min(m["qf1"](sa), m["qf2"](sa))).mean()
    q1_pred = m["qf1"](torch.cat([state, action], 1))
    q2_pred = m["qf2"](torch.cat([state, action], 1))
    next_actions, _, _ = m["pi"](next_state)
    m["pi"](state)  # the authors' new_curr_actions, drawn and unused on this path
    with torch.no_grad():
        sa2 = torch.cat([next_state, next_actions], 1)
        target = reward + not_done * 0.99 * torch.min(m["qf1_t"](sa2), m["qf2_t"](sa2))
    random_actions = torch.empty(state.shape[0] * n, action.shape[1]).uniform_(-1, 1)
    curr_actions, curr_log_pi, _ = m["pi"](repeat_rows(state, n))
    next_sampled, next_log_pi, _ = m["pi"](repeat_rows(next_state, n))
    losses = []
    for net, pred in (("qf1", q1_pred), ("qf2", q2_pred)):
        cat_q = torch.cat([
            q_of(m[net], state, random_actions) - np.log(0.5 ** action.shape[1]),
            q_of(m[net], state, next_sampled) - next_log_pi.view(-1, n, 1).detach(),
            q_of(m[net], state, curr_actions) - curr_log_pi.view(-1, n, 1).detach()], 1)
        penalty = 5.0 * (torch.logsumexp(cat_q, dim=1).mean() - pred.mean())
        losses.append(F.mse_loss(pred, target) + penalty)
    m["opt_q1"].zero_grad()
    losses[0].backward(retain_graph=True, inputs=list(m["qf1"].parameters()))
    m["opt_q2"].zero_grad()
    losses[1].backward(retain_graph=True, inputs=list(m["qf2"].parameters()))
    m["opt_pi"].zero_grad()
    policy_loss.backward(inputs=list(m["pi"].parameters()))
    m["opt_q1"].step()
    m["opt_q2"].step()
    m["opt_pi"].step()
    soft_update(m["qf1_t"], m["qf1"])
    soft_update(m["qf2_t"], m["qf2"])


BATCH = {"bcq": 100, "emaq": 100, "plas": 100, "bear": 256, "cql": 256, "bc": 256}


def step(algo: str, m: dict, data: dict, batch: int, device: str, n: int = 10,
         it: int = 50_000) -> None:
    state, action, next_state, reward, not_done = sample(data, batch, device)
    if algo == "bc":
        loss = F.mse_loss(m["actor"](state), action)
        m["opt_a"].zero_grad()
        loss.backward()
        m["opt_a"].step()
        return
    if algo in ("bear", "cql"):
        (bear_step if algo == "bear" else cql_step)(m, state, action, next_state, reward,
                                                   not_done, it)
        return
    if algo == "bcq":
        vae_step(m, state, action)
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
    parser.add_argument("--algo", choices=sorted(BATCH), default="bcq")
    parser.add_argument("--env", choices=sorted(SHAPES), default="halfcheetah")
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--batch", type=int, default=None,
                        help="default: the authors' (BCQ, EMaQ, PLAS 100; BEAR, CQL, BC 256)")
    parser.add_argument("--dataset-size", type=int, default=1_000_000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="0 keeps torch's default")
    parser.add_argument("--json", action="store_true", help="print only the JSON line")
    args = parser.parse_args()
    args.batch = args.batch or BATCH[args.algo]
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
