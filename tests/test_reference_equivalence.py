"""The suite's SPOT, TD3+BC and behaviour-VAE updates against the same updates written the way
the authors' code writes them (thuml/SPOT `SPOT.py`, `vae.py`, `train_vae.py`; TD3+BC's
`TD3_BC.py`): one ``nn.Linear`` stack per network and per learner, deep-copied targets, a
Python loop for the soft update, plain Adam, ``max_action`` factors written out. Started from
the same weights and fed the same minibatches and noise, both must end at the same parameters
after many steps. With two members, each reference learner is one member of the suite's: this
checks the member-axis networks (and that every reduction stays inside its member), the fused
optimiser and target update, and every term of the losses at once.

Dropout is off here (its masks are drawn differently; `test_speed` checks its rate and
expectation); target policy noise and the VAE's latent noise are on: the suite draws them for
all members in one call, the reference takes member k's slice of the same draw.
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

OBS, ACT, HIDDEN, ROWS, BATCH, MEMBERS = 11, 3, 32, 400, 64, 2
MAX_ACTION = 2.0
STEPS = 40


def linear_stack(module: nn.Module, index: int, final: nn.Module | None = None
                 ) -> nn.Sequential:
    """Slice ``index`` of a member-axis MLP's weights as an ordinary Linear/ReLU stack."""
    linears = [m for m in module.modules() if isinstance(m, MemberLinear)]
    layers: list[nn.Module] = []
    for i, m in enumerate(linears):
        linear = nn.Linear(m.weight.shape[1], m.weight.shape[2])
        with torch.no_grad():
            linear.weight.copy_(m.weight[index].T)
            linear.bias.copy_(m.bias[index, 0])
        layers.append(linear)
        if i < len(linears) - 1:
            layers.append(nn.ReLU())
    if final is not None:
        layers.append(final)
    return nn.Sequential(*layers)


def assert_same_weights(module: nn.Module, index: int, stack: nn.Sequential):
    linears = [m for m in module.modules() if isinstance(m, MemberLinear)]
    theirs = [m for m in stack if isinstance(m, nn.Linear)]
    assert len(linears) == len(theirs)
    for ours, ref in zip(linears, theirs, strict=True):
        torch.testing.assert_close(ours.weight[index].T, ref.weight.detach(), rtol=1e-4,
                                   atol=1e-5)
        torch.testing.assert_close(ours.bias[index, 0], ref.bias.detach(), rtol=1e-4,
                                   atol=1e-5)


def batches():
    """Per step, one minibatch per member (each member samples its own)."""
    g = torch.Generator().manual_seed(3)
    data = {"s": torch.randn(ROWS, OBS, generator=g),
            "a": (torch.rand(ROWS, ACT, generator=g) * 2 - 1) * MAX_ACTION,
            "r": torch.randn(ROWS, generator=g),
            "s2": torch.randn(ROWS, OBS, generator=g),
            "nd": (torch.rand(ROWS, generator=g) > 0.05).float()}
    for _ in range(STEPS):
        idx = torch.randint(ROWS, (MEMBERS, BATCH), generator=g)
        yield [{k: v[idx[member]] for k, v in data.items()} for member in range(MEMBERS)]


def as_batch(per_member) -> Batch:
    stack = {k: torch.stack([b[k] for b in per_member]) for k in per_member[0]}
    return Batch(stack["s"], stack["a"], stack["r"], stack["s2"], stack["nd"])


class ReferenceVAE(nn.Module):
    """thuml/SPOT `vae.py` (the parts training and the penalty use), one learner's slice."""

    def __init__(self, ours: VAE, member: int):
        super().__init__()
        self.e = linear_stack(ours.encoder, member)
        self.mean = linear_stack(ours.mean_head, member)
        self.log_std = linear_stack(ours.log_std_head, member)
        self.d = linear_stack(ours.decoder, member, nn.Tanh())

    def encode(self, s, a):
        h = F.relu(self.e(torch.cat([s, a], 1)))
        return self.mean(h), self.log_std(h).clamp(-4, 15)

    def neg_elbo(self, s, a, noise, beta=0.5):
        """Per sample: MSE + 0.5 * KL, both means over dimensions, one latent sample (the
        training loss averaged over the batch, and `elbo_loss` with num_samples = 1)."""
        mean, log_std = self.encode(s, a)
        std = log_std.exp()
        z = mean + std * noise
        u = MAX_ACTION * self.d(torch.cat([s, z], 1))
        recon = ((u - a) ** 2).mean(1)
        kl = -0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean(1)
        return recon + beta * kl


def reference_learners(agent) -> list[dict]:
    """Each member of ``agent`` as the authors' modules: actor, two critics, their targets."""
    learners = []
    for k in range(MEMBERS):
        m = {"actor": linear_stack(agent.actor, k, nn.Tanh()),
             "c1": linear_stack(agent.critic, 2 * k), "c2": linear_stack(agent.critic, 2 * k + 1)}
        for name in ("actor", "c1", "c2"):
            m[name + "_t"] = copy.deepcopy(m[name])
        m["opt_a"] = torch.optim.Adam(m["actor"].parameters(), lr=3e-4)
        m["opt_c"] = torch.optim.Adam([*m["c1"].parameters(), *m["c2"].parameters()], lr=3e-4)
        learners.append(m)
    return learners


def reference_td3_step(m, b, it, target_noise, actor_loss_fn):
    """One TD3 iteration as thuml/SPOT's and TD3+BC's `train()` write it."""
    with torch.no_grad():
        noise = (target_noise * 0.2 * MAX_ACTION).clamp(-0.5 * MAX_ACTION, 0.5 * MAX_ACTION)
        a2 = (MAX_ACTION * m["actor_t"](b["s2"]) + noise).clamp(-MAX_ACTION, MAX_ACTION)
        s2a2 = torch.cat([b["s2"], a2], 1)
        y = b["r"] + b["nd"] * 0.99 * torch.min(m["c1_t"](s2a2), m["c2_t"](s2a2)).squeeze(1)
    sa = torch.cat([b["s"], b["a"]], 1)
    loss = F.mse_loss(m["c1"](sa).squeeze(1), y) + F.mse_loss(m["c2"](sa).squeeze(1), y)
    m["opt_c"].zero_grad()
    loss.backward()
    m["opt_c"].step()
    if it % 2 == 1:  # the authors' total_it counts from 1: the actor updates on even totals
        pi = MAX_ACTION * m["actor"](b["s"])
        q = m["c1"](torch.cat([b["s"], pi], 1)).squeeze(1)
        actor_loss = actor_loss_fn(b, pi, q)
        m["opt_a"].zero_grad()
        actor_loss.backward()
        m["opt_a"].step()
        for name in ("c1", "c2", "actor"):
            for tp, p in zip(m[name + "_t"].parameters(), m[name].parameters(), strict=True):
                tp.data.copy_(0.005 * p.data + 0.995 * tp.data)


def run_both(agent, make_actor_loss, draws_latent: bool):
    """STEPS updates of ``agent`` and of its reference learners on the same batches and noise;
    returns the references. ``make_actor_loss(k, latent_noise)`` builds member k's loss."""
    learners = reference_learners(agent)
    initial = learners[0]["actor"][0].weight.detach().clone()
    for it, per_member in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(per_member), it)
        torch.manual_seed(100 + it)  # the same draws, in the suite's order
        target_noise = torch.randn(MEMBERS, BATCH, ACT)
        latent_noise = torch.randn(MEMBERS, BATCH, 2 * ACT) if draws_latent else None
        for k, m in enumerate(learners):
            reference_td3_step(m, per_member[k], it, target_noise[k],
                               make_actor_loss(k, latent_noise))
    for k, m in enumerate(learners):
        assert_same_weights(agent.actor, k, m["actor"])
        assert_same_weights(agent.actor_target, k, m["actor_t"])
        for i, name in enumerate(("c1", "c2")):
            assert_same_weights(agent.critic, 2 * k + i, m[name])
            assert_same_weights(agent.critic_target, 2 * k + i, m[name + "_t"])
    # The comparison has teeth: the weights moved well beyond the tolerance.
    assert (learners[0]["actor"][0].weight - initial).abs().max() > 1e-3
    return learners


@pytest.mark.parametrize("variant", ["spot", "no_qnorm"])
def test_spot_update_matches_the_authors_formulation(variant):
    torch.manual_seed(0)
    config = SPOTConfig(variant=variant, lam=0.3, hidden=(HIDDEN, HIDDEN), actor_dropout=0.0,
                        behavior_hidden=(HIDDEN, HIDDEN))
    agent = SPOT(config, OBS, ACT, max_action=MAX_ACTION, members=MEMBERS)
    vaes = [ReferenceVAE(agent.behavior, k).requires_grad_(False) for k in range(MEMBERS)]

    def make_actor_loss(k, latent_noise):
        def spot_actor_loss(b, pi, q):
            penalty = vaes[k].neg_elbo(b["s"], pi, latent_noise[k]).mean()
            q_term = -q.mean() / q.abs().mean().detach() if variant == "spot" else -q.mean()
            return q_term + config.lam * penalty
        return spot_actor_loss

    run_both(agent, make_actor_loss, draws_latent=True)


def test_td3_bc_update_matches_the_authors_formulation():
    torch.manual_seed(0)
    agent = TD3BC(TD3BCConfig(hidden=(HIDDEN, HIDDEN)), OBS, ACT, max_action=MAX_ACTION,
                  members=MEMBERS)

    def make_actor_loss(k, latent_noise):
        def td3_bc_actor_loss(b, pi, q):
            lmbda = 2.5 / q.abs().mean().detach()
            return -lmbda * q.mean() + F.mse_loss(pi, b["a"])
        return td3_bc_actor_loss

    run_both(agent, make_actor_loss, draws_latent=False)


def test_vae_training_step_matches_the_authors_formulation():
    torch.manual_seed(0)
    ours = VAE(MEMBERS, OBS, ACT, MAX_ACTION, BehaviorConfig(hidden=(HIDDEN, HIDDEN)))
    refs = [ReferenceVAE(ours, k) for k in range(MEMBERS)]
    ours_opt = torch.optim.Adam(ours.parameters(), lr=1e-3, fused=True)  # as fit_behavior's
    ref_opts = [torch.optim.Adam(ref.parameters(), lr=1e-3) for ref in refs]
    for it, per_member in enumerate(batches()):
        batch = as_batch(per_member)
        loss = ours.loss(batch.observations, batch.actions,
                         torch.Generator().manual_seed(it))
        ours_opt.zero_grad()
        loss.sum().backward()
        ours_opt.step()
        noise = torch.randn(MEMBERS, BATCH, 2 * ACT, generator=torch.Generator().manual_seed(it))
        for k, (ref, opt) in enumerate(zip(refs, ref_opts, strict=True)):
            ref_loss = ref.neg_elbo(per_member[k]["s"], per_member[k]["a"], noise[k]).mean()
            torch.testing.assert_close(loss[k], ref_loss, rtol=1e-4, atol=1e-6)
            opt.zero_grad()
            ref_loss.backward()
            opt.step()
    for k, ref in enumerate(refs):
        assert_same_weights(ours.encoder, k, ref.e)
        assert_same_weights(ours.decoder, k, ref.d)
        assert_same_weights(ours.mean_head, k, ref.mean)
        assert_same_weights(ours.log_std_head, k, ref.log_std)
