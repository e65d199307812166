"""BCQ, EMaQ and PLAS: the math that makes each of them itself, on hand-made critics and
networks, and each update step for step against the authors' formulation written the
conventional way (sfujim/BCQ's `BCQ.py`, Wenxuan-Zhou/PLAS's `algos.py`, EMaQ's operator): one
``nn.Linear`` stack per network and learner, deep-copied targets, a Python-loop soft update,
plain Adam. Started from the same weights and fed the same minibatches and noise, both must
end at the same parameters; with two members, each reference learner is one member."""
from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from baselines.bcq import BCQ, BCQConfig
from baselines.common import argmax_q1, max_over_samples, repeat_states, soft_clipped
from baselines.emaq import EMaQ, EMaQConfig
from baselines.plas import PLAS, PLASConfig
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
    ReferenceVAE,
    as_batch,
    assert_same_weights,
    batches,
    linear_stack,
)

SMALL = {"hidden": (HIDDEN, HIDDEN), "behavior_hidden": (HIDDEN, HIDDEN)}
LATENT = 2 * ACT


class LinearCritics(nn.Module):
    """Hand-made twin critic: Q_i(s, a) = sum_d w_i[d] a_d, with Q1 as ``q1``; (K, 2, B)."""

    def __init__(self, w1, w2):
        super().__init__()
        self.w = torch.tensor([w1, w2], dtype=torch.float32)

    def forward(self, obs, action):
        return torch.einsum("kbd,nd->knb", action, self.w)

    def q1(self, obs, action):
        return self(obs, action)[:, 0]


# ---- the pieces -------------------------------------------------------------------------------

def test_soft_clipped_double_q_weighs_the_min_by_lambda():
    q = torch.tensor([[[1.0, 4.0], [3.0, 2.0]]])  # (K=1, critics 2, B=2)
    torch.testing.assert_close(soft_clipped(q, 0.75), torch.tensor([[1.5, 2.5]]))
    torch.testing.assert_close(soft_clipped(q, 1.0), torch.tensor([[1.0, 2.0]]))


def test_the_backup_takes_the_max_over_samples_after_the_soft_clip_per_sample():
    critic = LinearCritics([1.0, 0.0], [0.0, 1.0])  # Q1 = a_0, Q2 = a_1
    # one state, three sampled actions: soft clips 0.75 min + 0.25 max = 1.0, 1.25, 0.5
    actions = torch.tensor([[[1.0, 1.0], [2.0, 1.0], [0.0, 2.0]]])
    states = torch.zeros(1, 3, 4)
    value = max_over_samples(critic, states, actions, 0.75, n=3)
    torch.testing.assert_close(value, torch.tensor([[1.25]]))
    # not the soft clip of the per-critic maxima (0.75 x 2 + 0.25 x 2 = 2)
    assert value.item() != 2.0


def test_the_action_is_the_candidate_with_the_largest_q1():
    critic = LinearCritics([1.0, -1.0], [-5.0, 5.0])  # Q2 would pick another candidate
    actions = torch.tensor([[[0.1, 0.0], [0.5, -0.5], [0.9, 0.8],  # state 0: Q1 .1, 1, .1
                             [-1.0, 0.0], [0.0, 0.0], [0.2, 0.9]]])  # state 1: -1, 0, -.7
    states = torch.zeros(1, 6, 4)
    chosen = argmax_q1(critic, states, actions, n=3)
    torch.testing.assert_close(chosen, torch.tensor([[[0.5, -0.5], [0.0, 0.0]]]))


def test_repeat_states_lays_out_samples_as_the_vae_does():
    obs = torch.arange(6.0).view(1, 3, 2)
    assert repeat_states(obs, 2)[0, :, 0].tolist() == [0, 0, 2, 2, 4, 4]


def test_bcq_perturbation_is_bounded_by_phi_times_max_action():
    agent = BCQ(BCQConfig(phi=0.1, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.mul_(50)  # saturate the tanh
    obs = torch.randn(MEMBERS, 200, OBS)
    actions = (torch.rand(MEMBERS, 200, ACT) * 2 - 1) * MAX_ACTION * 0.8
    delta = agent.actor(obs, actions) - actions
    assert delta.abs().max() <= 0.1 * MAX_ACTION + 1e-6
    assert delta.abs().max() > 0.1 * MAX_ACTION * 0.99  # the bound is reached, not smaller
    edge = torch.full((MEMBERS, 200, ACT), MAX_ACTION)
    assert agent.actor(obs, edge).abs().max() <= MAX_ACTION  # clipped to the bounds
    still = BCQ(BCQConfig(phi=0.0, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    assert torch.equal(still.actor(obs, actions), actions)


def test_prior_samples_are_clipped_and_the_policy_latent_is_not():
    agent = BCQ(BCQConfig(**SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    seen = []
    decode = agent.vae.decode
    agent.vae.decode = lambda obs, z: seen.append(z) or decode(obs, z)
    agent.vae.sample(torch.randn(MEMBERS, 500, OBS), 4, 0.5)
    assert seen[0].abs().max() == 0.5 and (seen[0].abs() == 0.5).float().mean() > 0.1

    plas = PLAS(PLASConfig(max_latent_action=2.0, **SMALL), OBS, ACT, MAX_ACTION,
                members=MEMBERS)
    with torch.no_grad():
        for p in plas.actor.latent.parameters():
            p.mul_(50)
    seen.clear()
    decode = plas.vae.decode
    plas.vae.decode = lambda obs, z: seen.append(z) or decode(obs, z)
    plas.act(torch.randn(MEMBERS, 500, OBS))
    z = seen[0]
    assert z.shape[-1] == LATENT
    assert z.abs().max() <= 2.0 and z.abs().max() > 1.9  # bounded by max_latent_action only


def test_plas_actor_gradient_never_reaches_the_vae():
    for phi in (0.0, 0.05):
        agent = PLAS(PLASConfig(phi=phi, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
        before = copy.deepcopy(agent.vae.state_dict())
        latent_before = agent.actor.latent.net.net[0].weight.detach().clone()
        for it, per_member in enumerate(batches()):
            agent.update(as_batch(per_member), it)
            if it == 5:
                break
        for name, value in agent.vae.state_dict().items():
            assert torch.equal(value, before[name]), name
        assert all(p.grad is None for p in agent.vae.parameters())
        # ... and does reach the latent policy through the decoder
        assert not torch.equal(agent.actor.latent.net.net[0].weight, latent_before)


@pytest.mark.parametrize("algo, key, value, message", [
    ("bcq", "phi", -0.1, "phi must be at least 0"),
    ("bcq", "target_samples", 0, "target_samples must be at least 1"),
    ("bcq", "eval_samples", 0, "eval_samples must be at least 1"),
    ("emaq", "samples", 0, "samples must be at least 1"),
    ("plas", "max_latent_action", 0.0, "max_latent_action must be positive"),
    ("plas", "phi", -1.0, "phi must be at least 0"),
    ("bcq", "lmbda", 1.5, "lmbda must be in"),
    ("emaq", "critic_lr", -1e-3, "critic_lr must be positive"),
    ("plas", "batch_size", 0, "batch_size must be at least 1"),
])
def test_a_knob_out_of_range_is_refused_in_one_line(algo, key, value, message):
    cls = {"bcq": BCQConfig, "emaq": EMaQConfig, "plas": PLASConfig}[algo]
    assert_refused_in_one_line(cls, key, value, message)


def test_the_cli_refuses_a_bad_knob_before_any_training(tmp_path, capsys):
    assert_cli_refuses(tmp_path, capsys, "bcq", "phi=-1", "phi must be at least 0")
    assert_cli_refuses(tmp_path, capsys, "emaq", "sample=3", "unknown key 'sample'")


# ---- EMaQ with N = 10 is BCQ with Phi = 0 -----------------------------------------------------

def test_emaq_with_n_samples_is_bcq_with_phi_zero_on_a_frozen_vae():
    torch.manual_seed(0)
    emaq = EMaQ(EMaQConfig(samples=10, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    bcq = BCQ(BCQConfig(phi=0.0, joint_vae=False, eval_samples=10, **SMALL), OBS, ACT,
              MAX_ACTION, members=MEMBERS)
    bcq.critic.load_state_dict(emaq.critic.state_dict())
    bcq.critic_target.load_state_dict(emaq.critic_target.state_dict())
    bcq.vae.load_state_dict(emaq.vae.state_dict())
    bcq.act_generator.set_state(emaq.act_generator.get_state())
    initial = copy.deepcopy(emaq.critic.state_dict())
    for it, per_member in enumerate(batches()):
        batch = as_batch(per_member)
        for agent in (emaq, bcq):
            torch.manual_seed(100 + it)  # the backup's samples are each update's first draws
            agent.update(batch, it)
    for name, value in emaq.critic.state_dict().items():
        torch.testing.assert_close(bcq.critic.state_dict()[name], value)
        assert (value - initial[name]).abs().max() > 1e-3  # the critics did learn
    obs = torch.randn(MEMBERS, 7, OBS)
    torch.testing.assert_close(bcq.act(obs), emaq.act(obs))


# ---- each update against the authors' formulation ---------------------------------------------

def reference_critics(agent, k, lr=1e-3):
    m = {"c1": linear_stack(agent.critic, 2 * k), "c2": linear_stack(agent.critic, 2 * k + 1)}
    m["c1_t"], m["c2_t"] = copy.deepcopy(m["c1"]), copy.deepcopy(m["c2"])
    m["opt_c"] = torch.optim.Adam([*m["c1"].parameters(), *m["c2"].parameters()], lr=lr)
    return m


def soft_clipped_target(m, s2, a2, lmbda=0.75):
    s2a2 = torch.cat([s2, a2], 1)
    q1, q2 = m["c1_t"](s2a2), m["c2_t"](s2a2)
    return lmbda * torch.min(q1, q2) + (1.0 - lmbda) * torch.max(q1, q2)


def critic_step(m, b, target_q):
    y = b["r"].unsqueeze(1) + b["nd"].unsqueeze(1) * 0.99 * target_q
    sa = torch.cat([b["s"], b["a"]], 1)
    loss = F.mse_loss(m["c1"](sa), y) + F.mse_loss(m["c2"](sa), y)
    m["opt_c"].zero_grad()
    loss.backward()
    m["opt_c"].step()


def polyak(target, source, tau=0.005):
    for tp, p in zip(target.parameters(), source.parameters(), strict=True):
        tp.data.copy_(tau * p.data + (1 - tau) * tp.data)


def assert_critics_match(agent, learners):
    for k, m in enumerate(learners):
        for i, name in enumerate(("c1", "c2")):
            assert_same_weights(agent.critic, 2 * k + i, m[name])
            assert_same_weights(agent.critic_target, 2 * k + i, m[name + "_t"])


def test_bcq_update_matches_the_authors_formulation():
    torch.manual_seed(0)
    phi, n = 0.2, 10
    agent = BCQ(BCQConfig(phi=phi, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    learners = []
    for k in range(MEMBERS):
        m = reference_critics(agent, k)
        m["vae"] = ReferenceVAE(agent.vae, k)
        m["xi"] = linear_stack(agent.actor.net, k, nn.Tanh())
        m["xi_t"] = copy.deepcopy(m["xi"])
        m["opt_vae"] = torch.optim.Adam(m["vae"].parameters())  # lr 1e-3, Adam's default
        m["opt_a"] = torch.optim.Adam(m["xi"].parameters(), lr=1e-3)
        learners.append(m)

    def perturb(net, s, a):  # BCQ's Actor.forward
        return (phi * MAX_ACTION * net(torch.cat([s, a], 1)) + a).clamp(-MAX_ACTION, MAX_ACTION)

    def decode(vae, s, z):
        return MAX_ACTION * vae.d(torch.cat([s, z], 1))

    for it, per_member in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(per_member), it)
        torch.manual_seed(100 + it)  # the suite's draws, in its order, all members at once
        vae_noise = torch.randn(MEMBERS, BATCH, LATENT)
        target_z = torch.randn(MEMBERS, BATCH * n, LATENT).clamp(-0.5, 0.5)
        actor_z = torch.randn(MEMBERS, BATCH, LATENT).clamp(-0.5, 0.5)
        for k, m in enumerate(learners):
            b = per_member[k]
            vae_loss = m["vae"].neg_elbo(b["s"], b["a"], vae_noise[k]).mean()
            m["opt_vae"].zero_grad()
            vae_loss.backward()
            m["opt_vae"].step()
            with torch.no_grad():
                s2 = torch.repeat_interleave(b["s2"], n, 0)
                a2 = perturb(m["xi_t"], s2, decode(m["vae"], s2, target_z[k]))
                target_q = soft_clipped_target(m, s2, a2).reshape(BATCH, -1).max(1)[0]
            critic_step(m, b, target_q.reshape(-1, 1))
            sampled = decode(m["vae"], b["s"], actor_z[k])
            actor_loss = -m["c1"](torch.cat([b["s"], perturb(m["xi"], b["s"], sampled)],
                                            1)).mean()
            m["opt_a"].zero_grad()
            actor_loss.backward()
            m["opt_a"].step()
            polyak(m["c1_t"], m["c1"])
            polyak(m["c2_t"], m["c2"])
            polyak(m["xi_t"], m["xi"])
    assert_critics_match(agent, learners)
    for k, m in enumerate(learners):
        assert_same_weights(agent.actor.net, k, m["xi"])
        assert_same_weights(agent.actor_target.net, k, m["xi_t"])
        for ours, theirs in ((agent.vae.encoder, m["vae"].e), (agent.vae.mean_head,
                             m["vae"].mean), (agent.vae.log_std_head, m["vae"].log_std),
                             (agent.vae.decoder, m["vae"].d)):
            assert_same_weights(ours, k, theirs)
    assert (learners[0]["xi"][0].weight - agent.actor_target.net.net[0].weight[0].T
            ).abs().max() > 1e-4  # the perturbation did learn (its target lags)


def test_emaq_update_matches_the_operator():
    torch.manual_seed(0)
    n = 5
    agent = EMaQ(EMaQConfig(samples=n, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    learners = []
    for k in range(MEMBERS):
        m = reference_critics(agent, k)
        m["vae"] = ReferenceVAE(agent.vae, k).requires_grad_(False)
        learners.append(m)
    initial = learners[0]["c1"][0].weight.detach().clone()
    for it, per_member in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(per_member), it)
        torch.manual_seed(100 + it)
        z = torch.randn(MEMBERS, BATCH * n, LATENT).clamp(-0.5, 0.5)
        for k, m in enumerate(learners):
            b = per_member[k]
            with torch.no_grad():
                s2 = torch.repeat_interleave(b["s2"], n, 0)
                a2 = MAX_ACTION * m["vae"].d(torch.cat([s2, z[k]], 1))
                target_q = soft_clipped_target(m, s2, a2).reshape(BATCH, -1).max(1)[0]
            critic_step(m, b, target_q.reshape(-1, 1))
            polyak(m["c1_t"], m["c1"])
            polyak(m["c2_t"], m["c2"])
    assert_critics_match(agent, learners)
    assert (learners[0]["c1"][0].weight - initial).abs().max() > 1e-3


@pytest.mark.parametrize("phi", [0.0, 0.05])
def test_plas_update_matches_the_authors_formulation(phi):
    torch.manual_seed(0)
    agent = PLAS(PLASConfig(phi=phi, **SMALL), OBS, ACT, MAX_ACTION, members=MEMBERS)
    learners = []
    for k in range(MEMBERS):
        m = reference_critics(agent, k)
        m["vae"] = ReferenceVAE(agent.vae, k).requires_grad_(False)
        m["pi"] = linear_stack(agent.actor.latent.net, k, nn.Tanh())
        parameters = list(m["pi"].parameters())
        if phi:
            m["pert"] = linear_stack(agent.actor.perturbation.net, k, nn.Tanh())
            parameters += list(m["pert"].parameters())
        m["opt_a"] = torch.optim.Adam(parameters, lr=1e-4)  # main.py's actor_lr
        m["pi_t"] = copy.deepcopy(m["pi"])
        m["pert_t"] = copy.deepcopy(m.get("pert"))
        learners.append(m)

    def act(m, s, suffix=""):  # Actor / ActorPerturbation.forward with vae.decode
        z = 2.0 * m["pi" + suffix](s)
        mid = MAX_ACTION * m["vae"].d(torch.cat([s, z], 1))
        if not phi:
            return mid
        delta = phi * m["pert" + suffix](torch.cat([s, mid], 1))
        return (delta + mid).clamp(-MAX_ACTION, MAX_ACTION)

    initial = learners[0]["pi"][0].weight.detach().clone()
    for it, per_member in enumerate(batches()):
        agent.update(as_batch(per_member), it)
        for k, m in enumerate(learners):
            b = per_member[k]
            with torch.no_grad():
                target_q = soft_clipped_target(m, b["s2"], act(m, b["s2"], "_t"))
            critic_step(m, b, target_q)
            actor_loss = -m["c1"](torch.cat([b["s"], act(m, b["s"])], 1)).mean()
            m["opt_a"].zero_grad()
            actor_loss.backward()
            m["opt_a"].step()
            polyak(m["c1_t"], m["c1"])
            polyak(m["c2_t"], m["c2"])
            polyak(m["pi_t"], m["pi"])
            if phi:
                polyak(m["pert_t"], m["pert"])
    assert_critics_match(agent, learners)
    for k, m in enumerate(learners):
        assert_same_weights(agent.actor.latent.net, k, m["pi"])
        assert_same_weights(agent.actor_target.latent.net, k, m["pi_t"])
        if phi:
            assert_same_weights(agent.actor.perturbation.net, k, m["pert"])
    assert (learners[0]["pi"][0].weight - initial).abs().max() > 1e-4


# ---- through the one trainer --------------------------------------------------------------------

@pytest.mark.parametrize("algo, settings", [
    ("bcq", {}), ("bcq", {"joint_vae": False}), ("emaq", {}), ("plas", {"phi": 0.05})])
def test_a_paused_run_resumes_to_the_uninterrupted_result(tmp_path, algo, settings):
    """The checkpoint holds every piece of state (the VAE, fitted or joint, its optimiser, the
    generator the sampled actions come from): paused and resumed by a new trainer, a run ends
    as one trained straight through."""
    agent = {"hidden": [32, 32], "behavior_hidden": [32, 32], "behavior_steps": 200} | settings
    if algo == "bcq":
        agent["eval_samples"] = 20
    header = resumed_metrics_header(tmp_path, algo, agent, steps=400, stop_at=200)
    assert "eval_score" in header


def test_the_baselines_spec_gives_each_method_its_own_behaviour_schedule():
    from spot.spec import load_spec
    from spot.sweep import expand

    spec = load_spec("baselines")
    for profile in ("smoke", "quick", "paper"):
        cells = expand(spec, spec.profile(profile))
        assert len(cells) == 8 * 2 * len(spec.profile(profile).seeds)

    def settings(profile, key):
        return {c.method.key: c.config["agent"].get(key)
                for c in expand(spec, spec.profile(profile))}

    assert settings("quick", "behavior_steps") == {
        "td3_bc": None, "spot": 20000, "bcq": 20000, "emaq": 20000, "plas": 20000, "bear": None,
        "cql": None, "bc": None}
    assert settings("paper", "behavior_steps") == {
        "td3_bc": None, "spot": 100_000, "bcq": 100_000, "emaq": 100_000, "plas": 500_000,
        "bear": None, "cql": None, "bc": None}
    # the warm-ups: the authors' 40k in the paper profile, 10k in the quick one
    for profile, steps in (("quick", 10_000), ("paper", 40_000)):
        assert settings(profile, "warmup_steps")["bear"] == steps
        assert settings(profile, "bc_steps")["cql"] == steps
    assert settings("smoke", "num_random")["cql"] == 2
