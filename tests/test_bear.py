"""BEAR (baselines/bear.py): its MMD, dual update, warm-up and action on hand-made inputs; its
update step for step against the authors' formulation written the conventional way
(d4rl_evaluations' rlkit `bear.py`: one ``nn.Linear`` stack per network and learner, one Adam
per critic, deep-copied targets, a Python-loop soft update), fed the same minibatches and
noise; its settings' checks; and its run through the one trainer."""
from __future__ import annotations

import copy
import math

import pytest
import torch

from baselines.bear import BEAR, BEARConfig, mmd
from spot.train import TrainConfig, resolve_config
from tests.agent_checks import (
    assert_cli_refuses,
    assert_refused_in_one_line,
    resumed_metrics_header,
)
from tests.test_reference_equivalence import (
    ACT,
    BATCH,
    HIDDEN,
    MAX_ACTION,
    MEMBERS,
    OBS,
    STEPS,
    ReferenceVAE,
    as_batch,
    assert_same_weights,
    batches,
    linear_stack,
)

SMALL = {"hidden": (HIDDEN, HIDDEN), "behavior_hidden": (HIDDEN, HIDDEN)}
LATENT = 2 * ACT


def small_agent(**settings) -> BEAR:
    return BEAR(BEARConfig(**(SMALL | settings)), OBS, ACT, MAX_ACTION, members=MEMBERS)


# ---- the MMD ----------------------------------------------------------------------------------

def hand_mmd(xs, ys, kernel, sigma):
    """The estimate with explicit loops over all pairs (i, j), the diagonal included."""
    def k(a, b):
        if kernel == "laplacian":
            distance = sum(abs(ai - bi) for ai, bi in zip(a, b, strict=True))
        else:
            distance = sum((ai - bi) ** 2 for ai, bi in zip(a, b, strict=True))
        return math.exp(-distance / (2 * sigma))

    def mean_k(p, q):
        return sum(k(a, b) for a in p for b in q) / (len(p) * len(q))

    return math.sqrt(mean_k(xs, xs) + mean_k(ys, ys) - 2 * mean_k(xs, ys) + 1e-6)


@pytest.mark.parametrize("kernel", ["laplacian", "gaussian"])
def test_the_mmd_is_the_estimate_over_all_pairs(kernel):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 4, ACT, generator=g, dtype=torch.float64)  # (K, B, n, d)
    y = 0.5 * torch.randn(2, 3, 4, ACT, generator=g, dtype=torch.float64) + 0.3
    ours = mmd(x, y, kernel, sigma=1.5)
    assert ours.shape == (2, 3)
    for k in range(2):
        for b in range(3):
            expected = hand_mmd(x[k, b].tolist(), y[k, b].tolist(), kernel, 1.5)
            assert ours[k, b].item() == pytest.approx(expected, rel=1e-12)


def test_the_mmd_keeps_the_diagonal_the_offset_and_an_unsquared_sigma():
    x = torch.zeros(1, 1, 1, 2, dtype=torch.float64)
    y = torch.tensor([[[[1.0, 2.0]]]], dtype=torch.float64)
    # one sample each: k(x, x) = k(y, y) = 1 are the diagonal terms
    laplacian = math.sqrt(2 - 2 * math.exp(-3 / 4) + 1e-6)  # sum |.| = 3, 2 sigma = 4
    gaussian = math.sqrt(2 - 2 * math.exp(-5 / 4) + 1e-6)  # sum (.)^2 = 5, 2 sigma = 4
    assert mmd(x, y, "laplacian", 2.0).item() == pytest.approx(laplacian, rel=1e-12)
    assert mmd(x, y, "gaussian", 2.0).item() == pytest.approx(gaussian, rel=1e-12)
    # identical sets: every mean is the same, what is left is the 1e-6 inside the root
    same = torch.randn(1, 2, 4, 3, dtype=torch.float64)
    torch.testing.assert_close(mmd(same, same.clone(), "laplacian", 20.0),
                               torch.full((1, 2), 1e-3, dtype=torch.float64))


# ---- the multiplier, the warm-up, the action --------------------------------------------------

def test_alpha_rises_while_the_mmd_exceeds_eps_falls_below_it_and_is_clamped():
    batch = as_batch(next(batches()))
    up = small_agent(eps=0.0)  # the MMD is at least sqrt(1e-6) > 0
    metrics = up.update(batch, 0)
    assert (metrics["mmd"] > 0).all() and (up.log_alpha > 0).all()
    torch.testing.assert_close(metrics["alpha"], torch.ones(MEMBERS))  # the alpha it used
    down = small_agent(eps=10.0)  # the MMD is at most sqrt(2 + 1e-6)
    down.update(batch, 0)
    assert (down.log_alpha < 0).all()

    with torch.no_grad():
        up.log_alpha.fill_(10.0)
        down.log_alpha.fill_(-5.0)
    up.update(batch, 1)
    down.update(batch, 1)
    assert (up.log_alpha == 10.0).all() and (down.log_alpha == -5.0).all()


def test_before_the_warm_up_the_policy_ignores_the_critics():
    batch = as_batch(next(batches()))
    torch.manual_seed(0)
    ours = small_agent(warmup_steps=5)
    torch.manual_seed(0)
    other = small_agent(warmup_steps=5)
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():  # other critics altogether, drawn outside the global stream
        for p in (*other.critic.parameters(), *other.critic_target.parameters()):
            p.normal_(generator=g)

    def actor_after(agent, step):
        torch.manual_seed(7)
        agent.update(batch, step)
        return [p.detach().clone() for p in agent.actor.parameters()]

    for a, b in zip(actor_after(ours, 4), actor_after(other, 4), strict=True):
        assert torch.equal(a, b)  # step 4 < 5: the MMD term alone
    changed = [not torch.equal(a, b) for a, b in zip(actor_after(ours, 5),
                                                     actor_after(other, 5), strict=True)]
    assert all(changed)  # from step 5 on the critics' -Q term moves the policy


class LinearQ:
    """Q1(s, a) = w . a and Q2 = -Q1, whose argmax would be Q1's argmin."""

    def __init__(self, w):
        self.w = torch.tensor(w)

    def __call__(self, obs, action):
        q1 = action @ self.w
        return torch.stack([q1, -q1], dim=1)

    def q1(self, obs, action):
        return action @ self.w


def test_the_action_is_the_sample_with_the_largest_q1_and_leaves_the_global_rng_alone():
    n, states = 7, 5
    agent = small_agent(eval_samples=n)
    agent.critic = LinearQ([1.0, -0.5, 0.25])
    obs = torch.randn(MEMBERS, states, OBS)
    g = torch.Generator().manual_seed(0)
    g.set_state(agent.act_generator.get_state())
    with torch.no_grad():
        mean, log_std = agent.actor(obs.repeat_interleave(n, dim=1))
        noise = torch.randn(MEMBERS, states * n, ACT, generator=g)
        candidates = (MAX_ACTION * torch.tanh(mean + log_std.exp() * noise)).view(
            MEMBERS, states, n, ACT)
    expected = torch.empty(MEMBERS, states, ACT)
    chosen = []
    for k in range(MEMBERS):
        for b in range(states):
            values = [sum(w * a for w, a in zip([1.0, -0.5, 0.25], candidates[k, b, j].tolist(),
                                                strict=True)) for j in range(n)]
            best = max(range(n), key=values.__getitem__)
            chosen.append(best)
            expected[k, b] = candidates[k, b, best]
    before = torch.get_rng_state()
    action = agent.act(obs)
    assert torch.equal(torch.get_rng_state(), before)
    torch.testing.assert_close(action, expected)
    assert len(set(chosen)) > 1  # not always one position among the samples
    assert not torch.equal(agent.act(obs), action)  # the agent's generator moved on


def test_explore_is_one_sample_of_the_policy():
    agent = small_agent()
    obs = torch.randn(MEMBERS, 4, OBS)
    torch.manual_seed(3)
    action = agent.explore(obs)
    torch.manual_seed(3)
    mean, log_std = agent.actor(obs)
    expected = MAX_ACTION * torch.tanh(mean + log_std.exp() * torch.randn(mean.shape))
    torch.testing.assert_close(action, expected.detach())


def test_the_networks_start_from_rlkits_initialisation():
    agent = small_agent()
    first = agent.critic.net.net[0]
    bound = 1 / math.sqrt(HIDDEN)  # fan = the layer's output width (rlkit's fanin_init)
    assert first.weight.abs().max() <= bound and first.weight.abs().max() > 0.9 * bound
    assert (first.bias == 0.1).all() and (agent.actor.net.net[2].bias == 0.1).all()
    assert agent.critic.net.net[-1].weight.abs().max() <= 3e-3
    assert agent.actor.net.net[-1].weight.abs().max() <= 1e-3
    assert agent.actor.net.net[-1].bias.abs().max() <= 1e-3
    plain = small_agent(rlkit_init=False)
    assert not (plain.critic.net.net[0].bias == 0.1).any()
    assert plain.actor.net.net[-1].weight.abs().max() > 1e-2


# ---- the update against the authors' formulation ----------------------------------------------

@pytest.mark.parametrize("kernel, critic_lr", [
    ("laplacian", 3e-4), ("gaussian", 3e-4),
    ("laplacian", 1e-2),  # a fast critic: the -Q term must see the critics after their step
])
def test_the_update_matches_the_authors_formulation(kernel, critic_lr):
    torch.manual_seed(0)
    n, n_target, eps, sigma, warmup = 4, 10, 0.05, 20.0, STEPS // 2
    agent = small_agent(kernel=kernel, mmd_sigma=sigma, warmup_steps=warmup,
                        critic_lr=critic_lr)
    learners = []
    for k in range(MEMBERS):
        m = {"pi": linear_stack(agent.actor.net, k), "vae": ReferenceVAE(agent.vae, k),
             "c1": linear_stack(agent.critic, 2 * k), "c2": linear_stack(agent.critic, 2 * k + 1),
             "log_alpha": torch.zeros(1, requires_grad=True)}
        m["c1_t"], m["c2_t"] = copy.deepcopy(m["c1"]), copy.deepcopy(m["c2"])
        m["opt_pi"] = torch.optim.Adam(m["pi"].parameters(), lr=1e-4)
        m["opt_c1"] = torch.optim.Adam(m["c1"].parameters(), lr=critic_lr)
        m["opt_c2"] = torch.optim.Adam(m["c2"].parameters(), lr=critic_lr)
        m["opt_vae"] = torch.optim.Adam(m["vae"].parameters(), lr=3e-4)
        m["opt_alpha"] = torch.optim.Adam([m["log_alpha"]], lr=1e-3)
        learners.append(m)
    initial = learners[0]["pi"][0].weight.detach().clone()

    def policy(m, s, noise):  # TanhGaussianPolicy.forward, reparameterised
        out = m["pi"](s)
        mean, log_std = out[:, :ACT], out[:, ACT:].clamp(-5, 2)
        raw = mean + log_std.exp() * noise
        return MAX_ACTION * torch.tanh(raw), raw

    def mmd_loss(x, y):  # BEARTrainer.mmd_loss_laplacian / _gaussian, (B, N, d)
        def mean_k(p, q):
            diff = p.unsqueeze(2) - q.unsqueeze(1)
            power = diff.abs() if kernel == "laplacian" else diff.pow(2)
            return torch.mean((-power.sum(-1) / (2.0 * sigma)).exp(), dim=(1, 2))
        return (mean_k(x, x) + mean_k(y, y) - 2.0 * mean_k(x, y) + 1e-6).sqrt()

    for it, per_member in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(per_member), it)
        torch.manual_seed(100 + it)  # the suite's draws, in its order, all members at once
        vae_noise = torch.randn(MEMBERS, BATCH, LATENT)
        target_noise = torch.randn(MEMBERS, BATCH * n_target, ACT)
        prior = torch.randn(MEMBERS, BATCH * n, LATENT).clamp(-0.5, 0.5)
        policy_noise = torch.randn(MEMBERS, BATCH * n, ACT)
        for k, m in enumerate(learners):
            b = per_member[k]
            s, a = b["s"], b["a"]
            vae_loss = m["vae"].neg_elbo(s, a, vae_noise[k]).mean()
            m["opt_vae"].zero_grad()
            vae_loss.backward()
            m["opt_vae"].step()

            with torch.no_grad():
                s2 = b["s2"].unsqueeze(1).repeat(1, n_target, 1).view(-1, OBS)
                a2 = policy(m, s2, target_noise[k])[0]
                q1_t, q2_t = m["c1_t"](torch.cat([s2, a2], 1)), m["c2_t"](torch.cat([s2, a2], 1))
                target_q = 0.75 * torch.min(q1_t, q2_t) + 0.25 * torch.max(q1_t, q2_t)
                target_q = target_q.view(BATCH, -1).max(1)[0].view(-1, 1)
                y = b["r"].unsqueeze(1) + b["nd"].unsqueeze(1) * 0.99 * target_q
            qf1_loss = (m["c1"](torch.cat([s, a], 1)) - y).pow(2).mean()
            qf2_loss = (m["c2"](torch.cat([s, a], 1)) - y).pow(2).mean()

            # decode_multiple: the states repeated, one latent per (state, sample), pre-tanh
            s_rep = s.unsqueeze(1).repeat(1, n, 1)
            raw_behavior = m["vae"].d[:-1](torch.cat([s_rep, prior[k].view(BATCH, n, -1)], 2))
            actor_samples, raw_actor = policy(m, s_rep.view(-1, OBS), policy_noise[k])
            actor_samples = actor_samples.view(BATCH, n, ACT)
            divergence = mmd_loss(raw_behavior, raw_actor.view(BATCH, n, ACT))

            for name, loss in (("c1", qf1_loss), ("c2", qf2_loss)):
                m["opt_" + name].zero_grad()
                loss.backward()
                m["opt_" + name].step()

            # the -Q term with the critics after their step (pitfall 4's fix)
            sa = torch.cat([s, actor_samples[:, 0, :]], 1)
            q = torch.min(m["c1"](sa), m["c2"](sa))[:, 0]
            constraint = m["log_alpha"].exp() * (divergence - eps)
            policy_loss = (-q + constraint).mean() if it >= warmup else constraint.mean()
            m["opt_pi"].zero_grad()
            policy_loss.backward()
            m["opt_pi"].step()

            # (-policy_loss).backward() reaches log alpha through the constraint alone
            dual = (m["log_alpha"].exp() * (divergence.detach() - eps)).mean()
            m["opt_alpha"].zero_grad()
            (-dual).backward()
            m["opt_alpha"].step()
            m["log_alpha"].data.clamp_(min=-5.0, max=10.0)

            for name in ("c1", "c2"):
                for tp, p in zip(m[name + "_t"].parameters(), m[name].parameters(),
                                 strict=True):
                    tp.data.copy_(tp.data * (1.0 - 5e-3) + p.data * 5e-3)

    for k, m in enumerate(learners):
        assert_same_weights(agent.actor.net, k, m["pi"])
        for i, name in enumerate(("c1", "c2")):
            assert_same_weights(agent.critic, 2 * k + i, m[name])
            assert_same_weights(agent.critic_target, 2 * k + i, m[name + "_t"])
        for ours, theirs in ((agent.vae.encoder, m["vae"].e), (agent.vae.mean_head,
                             m["vae"].mean), (agent.vae.log_std_head, m["vae"].log_std),
                             (agent.vae.decoder, m["vae"].d)):
            assert_same_weights(ours, k, theirs)
        torch.testing.assert_close(agent.log_alpha[k:k + 1], m["log_alpha"].detach(),
                                   rtol=1e-4, atol=1e-6)
    # the comparison has teeth: the policy and the multiplier moved well past the tolerance
    assert (learners[0]["pi"][0].weight - initial).abs().max() > 1e-4
    assert learners[0]["log_alpha"].abs().item() > 1e-2


# ---- settings ----------------------------------------------------------------------------------

@pytest.mark.parametrize("key, value, message", [
    ("eps", -0.1, "eps must be at least 0"),
    ("mmd_sigma", 0.0, "mmd_sigma must be positive"),
    ("kernel", "cosine", "unknown kernel 'cosine'; known: laplacian, gaussian"),
    ("mmd_samples", 0, "mmd_samples must be at least 1"),
    ("target_samples", 0, "target_samples must be at least 1"),
    ("eval_samples", 0, "eval_samples must be at least 1"),
    ("actor_lr", 0.0, "actor_lr must be positive"),
    ("alpha_lr", -1e-3, "alpha_lr must be positive"),
    ("behavior_lr", 0.0, "behavior_lr must be positive"),
    ("warmup_steps", -1, "warmup_steps must be at least 0"),
    ("batch_size", 0, "batch_size must be at least 1"),
    ("discount", 1.5, "discount must be in"),
    ("tau", 2.0, "tau must be in"),
    ("lmbda", -0.1, "lmbda must be in"),
    ("target_mmd", 0.05, "unknown key 'target_mmd'"),
])
def test_a_bad_knob_is_refused_in_one_line(key, value, message):
    assert_refused_in_one_line(BEARConfig, key, value, message)


def test_the_cli_refuses_a_bad_knob_before_any_training(tmp_path, capsys):
    for setting, message in (("eps=-1", "eps must be at least 0"),
                             ("kernel=cosine", "unknown kernel 'cosine'")):
        assert_cli_refuses(tmp_path, capsys, "bear", setting, message)


@pytest.mark.parametrize("dataset, kernel, sigma", [
    ("zoo/hopper-random", "laplacian", 20.0), ("walker2d-medium-v2", "laplacian", 20.0),
    ("halfcheetah-medium-expert-v2", "gaussian", 20.0), ("antmaze-umaze-v0", "gaussian", 50.0)])
def test_each_dataset_gets_the_authors_kernel(dataset, kernel, sigma):
    agent = resolve_config(TrainConfig(algo="bear", dataset=dataset))["agent"]
    assert (agent["kernel"], agent["mmd_sigma"], agent["eps"]) == (kernel, sigma, 0.05)
    overridden = resolve_config(TrainConfig(algo="bear", dataset=dataset), {"mmd_sigma": 5})
    assert overridden["agent"]["mmd_sigma"] == 5.0


# ---- through the one trainer -------------------------------------------------------------------

def test_a_paused_run_resumes_to_the_uninterrupted_result(tmp_path):
    """The checkpoint holds every piece of state (VAE, multiplier, their optimisers, the
    acting generator); the warm-up ends after the pause, so the resumed run must count steps
    as the whole one does."""
    agent = {"hidden": [32, 32], "behavior_hidden": [32, 32], "eval_samples": 20,
             "warmup_steps": 150, "batch_size": 64}
    header = resumed_metrics_header(tmp_path, "bear", agent, steps=200, stop_at=100)
    assert all(key in header for key in ("mmd", "alpha", "vae_loss", "eval_score"))

