"""The suite's SPOT, TD3+BC and behaviour-VAE updates against the same updates written the way
the authors' code writes them (thuml/SPOT `SPOT.py`, `vae.py`; TD3+BC's `TD3_BC.py`): one
``nn.Linear`` stack per network, deep-copied targets, a Python loop for the soft update, plain
Adam. Started from the same weights and fed the same minibatches and noise, both must end at the
same parameters after many steps: this checks the member-axis networks, the fused optimiser and
target update, and every term of the losses at once.

Dropout is off here (its masks are drawn differently; `test_speed` checks its rate and
expectation); policy noise and the VAE's latent noise are on, drawn from the same seed in the
same order.
"""
from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from baselines.td3_bc import TD3BC, TD3BCConfig
from spot.agent import SPOT, SPOTConfig
from spot.agents import Batch
from spot.behavior import VAE, BehaviorConfig
from spot.nets import MemberLinear

OBS, ACT, HIDDEN, ROWS, BATCH = 11, 3, 32, 400, 64
STEPS = 40


def as_linear_stack(module: nn.Module, final: nn.Module | None = None,
                    member: int = 0, stride: int = 1) -> nn.Sequential:
    """Member ``member`` of a MemberMLP as an ordinary Linear/ReLU stack (weights copied)."""
    linears = [m for m in module.modules() if isinstance(m, MemberLinear)]
    layers: list[nn.Module] = []
    for i, m in enumerate(linears):
        linear = nn.Linear(m.weight.shape[1], m.weight.shape[2])
        with torch.no_grad():
            linear.weight.copy_(m.weight[member * stride].T)
            linear.bias.copy_(m.bias[member * stride, 0])
        layers.append(linear)
        if i < len(linears) - 1:
            layers.append(nn.ReLU())
    if final is not None:
        layers.append(final)
    return nn.Sequential(*layers)


def assert_same_weights(member_module: nn.Module, stack: nn.Sequential, member: int = 0,
                        stride: int = 1):
    linears = [m for m in member_module.modules() if isinstance(m, MemberLinear)]
    theirs = [m for m in stack if isinstance(m, nn.Linear)]
    assert len(linears) == len(theirs)
    for ours, ref in zip(linears, theirs, strict=True):
        torch.testing.assert_close(ours.weight[member * stride].T, ref.weight.detach(),
                                   rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(ours.bias[member * stride, 0], ref.bias.detach(),
                                   rtol=1e-4, atol=1e-5)


def dataset():
    g = torch.Generator().manual_seed(3)
    return {"s": torch.randn(ROWS, OBS, generator=g),
            "a": torch.rand(ROWS, ACT, generator=g) * 2 - 1,
            "r": torch.randn(ROWS, generator=g),
            "s2": torch.randn(ROWS, OBS, generator=g),
            "nd": (torch.rand(ROWS, generator=g) > 0.05).float()}


def batches():
    data, g = dataset(), torch.Generator().manual_seed(4)
    for _ in range(STEPS):
        idx = torch.randint(ROWS, (BATCH,), generator=g)
        yield {k: v[idx] for k, v in data.items()}


def as_batch(b) -> Batch:
    return Batch(b["s"][None], b["a"][None], b["r"][None], b["s2"][None], b["nd"][None])


class ReferenceVAE(nn.Module):
    """thuml/SPOT `vae.py`, the parts the penalty uses."""

    def __init__(self, ours: VAE):
        super().__init__()
        self.e = as_linear_stack(ours.encoder)
        self.mean = as_linear_stack(ours.mean_head)
        self.log_std = as_linear_stack(ours.log_std_head)
        self.d = as_linear_stack(ours.decoder, nn.Tanh())

    def encode(self, s, a):
        h = F.relu(self.e(torch.cat([s, a], 1)))
        return self.mean(h), self.log_std(h).clamp(-4, 15)

    def loss(self, s, a, noise, beta=0.5):
        """`train_vae.py`: MSE + 0.5 * KL (means), one sample; returns the per-sample penalty
        (`vae.py`'s elbo_loss with num_samples = 1) when reduce=False."""
        mean, log_std = self.encode(s, a)
        std = log_std.exp()
        z = mean + std * noise
        u = self.d(torch.cat([s, z], 1))
        recon = ((u - a) ** 2).mean(1)
        kl = -0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean(1)
        return recon + beta * kl


def reference_td3_step(m, b, it, actor_loss_fn, policy_noise=0.2, noise_clip=0.5):
    """One TD3 iteration as thuml/SPOT's and TD3+BC's `train()` write it."""
    with torch.no_grad():
        noise = (torch.randn_like(b["a"]) * policy_noise).clamp(-noise_clip, noise_clip)
        a2 = (m["actor_t"](b["s2"]) + noise).clamp(-1, 1)
        q_t = torch.min(m["c1_t"](torch.cat([b["s2"], a2], 1)),
                        m["c2_t"](torch.cat([b["s2"], a2], 1))).squeeze(1)
        y = b["r"] + b["nd"] * 0.99 * q_t
    sa = torch.cat([b["s"], b["a"]], 1)
    loss = (F.mse_loss(m["c1"](sa).squeeze(1), y) + F.mse_loss(m["c2"](sa).squeeze(1), y))
    m["opt_c"].zero_grad()
    loss.backward()
    m["opt_c"].step()
    if it % 2 == 1:  # the authors' total_it counts from 1: the actor updates on even totals
        pi = m["actor"](b["s"])
        q = m["c1"](torch.cat([b["s"], pi], 1)).squeeze(1)
        actor_loss = actor_loss_fn(b, pi, q)
        m["opt_a"].zero_grad()
        actor_loss.backward()
        m["opt_a"].step()
        for name in ("c1", "c2", "actor"):
            for tp, p in zip(m[name + "_t"].parameters(), m[name].parameters(), strict=True):
                tp.data.copy_(0.005 * p.data + 0.995 * tp.data)


def reference_from(agent) -> dict:
    m = {"actor": as_linear_stack(agent.actor, nn.Tanh()),
         "c1": as_linear_stack(agent.critic, member=0),
         "c2": as_linear_stack(agent.critic, member=1)}
    for name in ("actor", "c1", "c2"):
        m[name + "_t"] = copy.deepcopy(m[name])
    m["opt_a"] = torch.optim.Adam(m["actor"].parameters(), lr=3e-4)
    m["opt_c"] = torch.optim.Adam(list(m["c1"].parameters()) + list(m["c2"].parameters()),
                                  lr=3e-4)
    return m


def assert_agent_matches(agent, m):
    assert_same_weights(agent.actor, m["actor"])
    assert_same_weights(agent.critic, m["c1"], member=0)
    assert_same_weights(agent.critic, m["c2"], member=1)
    assert_same_weights(agent.actor_target, m["actor_t"])
    assert_same_weights(agent.critic_target, m["c1_t"], member=0)
    assert_same_weights(agent.critic_target, m["c2_t"], member=1)


@pytest.mark.parametrize("variant", ["spot", "no_qnorm"])
def test_spot_update_matches_the_authors_formulation(variant):
    torch.manual_seed(0)
    config = SPOTConfig(variant=variant, lam=0.3, hidden=(HIDDEN, HIDDEN), actor_dropout=0.0,
                        behavior_hidden=(HIDDEN, HIDDEN))
    agent = SPOT(config, OBS, ACT, max_action=1.0)
    agent.behavior.eval()
    m = reference_from(agent)
    vae = ReferenceVAE(agent.behavior).requires_grad_(False)
    initial = m["actor"][0].weight.detach().clone()

    def spot_actor_loss(b, pi, q):
        # The noise of the penalty's latent sample, drawn where SPOT.py draws it.
        penalty = vae.loss(b["s"], pi, torch.randn(BATCH, 2 * ACT)).mean()
        q_term = -q.mean() / q.abs().mean().detach() if variant == "spot" else -q.mean()
        return q_term + config.lam * penalty

    for it, b in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(b), it)
        torch.manual_seed(100 + it)
        reference_td3_step(m, b, it, spot_actor_loss)
    assert_agent_matches(agent, m)
    # The test has teeth: the weights did move, well beyond the tolerance.
    assert (m["actor"][0].weight - initial).abs().max() > 1e-3


def test_td3_bc_update_matches_the_authors_formulation():
    torch.manual_seed(0)
    agent = TD3BC(TD3BCConfig(hidden=(HIDDEN, HIDDEN)), OBS, ACT, max_action=1.0)
    m = reference_from(agent)

    def td3_bc_actor_loss(b, pi, q):
        lmbda = 2.5 / q.abs().mean().detach()
        return -lmbda * q.mean() + F.mse_loss(pi, b["a"])

    for it, b in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(b), it)
        torch.manual_seed(100 + it)
        reference_td3_step(m, b, it, td3_bc_actor_loss)
    assert_agent_matches(agent, m)


def test_vae_training_step_matches_the_authors_formulation():
    torch.manual_seed(0)
    ours = VAE(1, OBS, ACT, 1.0, BehaviorConfig(hidden=(HIDDEN, HIDDEN)))
    ref = ReferenceVAE(ours)
    ours_opt = torch.optim.Adam(ours.parameters(), lr=1e-3)
    ref_opt = torch.optim.Adam(ref.parameters(), lr=1e-3)
    for it, b in enumerate(batches()):
        g = torch.Generator().manual_seed(it)
        loss = ours.loss(b["s"][None], b["a"][None], g).sum()
        ours_opt.zero_grad()
        loss.backward()
        ours_opt.step()
        noise = torch.randn(BATCH, 2 * ACT, generator=torch.Generator().manual_seed(it))
        ref_loss = ref.loss(b["s"], b["a"], noise).mean()
        torch.testing.assert_close(loss, ref_loss, rtol=1e-4, atol=1e-6)
        ref_opt.zero_grad()
        ref_loss.backward()
        ref_opt.step()
    assert_same_weights(ours.encoder, ref.e)
    assert_same_weights(ours.decoder, ref.d)
    assert_same_weights(ours.mean_head, ref.mean)
    assert_same_weights(ours.log_std_head, ref.log_std)
