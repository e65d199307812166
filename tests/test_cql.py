"""CQL (baselines/cql.py): its conservative penalty against a direct computation and the
direction it moves the critic, its update against one written the way the authors' rlkit code
writes it, its settings, and its run through the one trainer."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from torch.distributions import Normal
from torch.distributions.transforms import TanhTransform

from baselines.cql import CQL, CQLConfig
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
    as_batch,
    assert_same_weights,
    batches,
    linear_stack,
)

SMALL = {"hidden": (HIDDEN, HIDDEN), "num_random": 4}


def test_the_penalty_is_the_log_sum_exp_over_corrected_samples_minus_the_data_q():
    """Written out one member, critic and state at a time (CQL(H)), and with the data action
    among the uncorrected samples (CQL(rho)), at a temperature other than 1."""
    torch.manual_seed(0)
    members, critics, states, samples = 2, 2, 3, 5
    q_data = torch.randn(members, critics, states)
    q_sampled = torch.randn(members, critics, states, samples) * 3
    log_mu = torch.randn(members, states, samples)
    for importance_sampled in (True, False):
        agent = CQL(CQLConfig(temperature=0.5, min_q_weight=2.0,
                              importance_sampled=importance_sampled, **SMALL), OBS, ACT,
                    MAX_ACTION, members=members)
        ours = agent.conservative_penalty(q_data, q_sampled, log_mu)
        for k in range(members):
            for i in range(critics):
                terms = []
                for b in range(states):
                    if importance_sampled:
                        logits = [q_sampled[k, i, b, j] - log_mu[k, b, j] for j in range(samples)]
                    else:
                        logits = [q_sampled[k, i, b, j] for j in range(samples)] + [q_data[k, i, b]]
                    soft = 0.5 * math.log(sum(math.exp(x / 0.5) for x in logits))
                    terms.append(soft - q_data[k, i, b])
                expected = 2.0 * sum(terms) / states
                assert ours[k, i].item() == pytest.approx(float(expected), rel=1e-5)


def test_the_penalty_pushes_q_down_on_sampled_actions_and_up_on_the_data_action():
    """Descending the penalty lowers every sampled action's Q (by its softmax weight) and
    raises the data action's by as much in all; on a tiny critic, the data's Q rises above
    the sampled actions' Q."""
    torch.manual_seed(1)
    agent = CQL(CQLConfig(rlkit_init=False, min_q_weight=2.0, **SMALL), OBS, ACT, MAX_ACTION,
                members=1)
    states, samples = 64, 6
    q_data = torch.randn(1, 2, states, requires_grad=True)
    q_sampled = torch.randn(1, 2, states, samples, requires_grad=True)
    log_mu = torch.full((1, states, samples), agent.uniform_log_density)
    agent.conservative_penalty(q_data, q_sampled, log_mu).sum().backward()
    assert torch.all(q_data.grad < 0) and torch.all(q_sampled.grad > 0)
    torch.testing.assert_close(q_sampled.grad.sum(-1), -q_data.grad)
    torch.testing.assert_close(q_data.grad, torch.full_like(q_data, -2.0 / states))

    obs = torch.randn(1, states, OBS)
    data = (torch.rand(1, states, ACT) * 2 - 1) * MAX_ACTION
    sampled = (torch.rand(1, states, samples, ACT) * 2 - 1) * MAX_ACTION

    def gap():
        every = torch.cat([data.unsqueeze(2), sampled], dim=2)
        x = obs.unsqueeze(2).expand(1, states, samples + 1, OBS)
        q = agent.critic(x.flatten(1, 2), every.flatten(1, 2)).view(1, 2, states, -1)
        return q, (q[..., 0] - q[..., 1:].mean(-1)).mean()

    before = gap()[1].item()
    optimizer = torch.optim.Adam(agent.critic.parameters(), lr=1e-2)
    for _ in range(30):
        q = gap()[0]
        optimizer.zero_grad()
        agent.conservative_penalty(q[..., 0], q[..., 1:], log_mu).sum().backward()
        optimizer.step()
    assert gap()[1].item() > before + 0.5


# ---- the update, against the authors' formulation -----------------------------------------------

def tanh_gaussian(pi, s):
    """rlkit's TanhGaussianPolicy head: mean and log-std, the log-std clamped to [-5, 2]."""
    mean, log_std = pi(s).chunk(2, dim=-1)
    return mean, log_std.clamp(-5.0, 2.0)


def log_prob(u, mean, log_std):
    """log pi of a = MAX_ACTION tanh(u), with torch.distributions' tanh Jacobian."""
    tanh = TanhTransform()
    return (Normal(mean, log_std.exp()).log_prob(u).sum(-1)
            - tanh.log_abs_det_jacobian(u, tanh(u)).sum(-1) - ACT * math.log(MAX_ACTION))


def atanh(x):  # rlkit's policies.atanh
    return 0.5 * torch.log((1 + x).clamp(min=1e-6) / (1 - x).clamp(min=1e-6))


def q_at(critic, s, a):  # rlkit's _get_tensor_values: s repeated once per action, in a row
    repeat = a.shape[0] // s.shape[0]
    s = s.unsqueeze(1).repeat(1, repeat, 1).view(-1, s.shape[1])
    return critic(torch.cat([s, a], 1)).view(-1, repeat)


@pytest.mark.parametrize("lagrange", [None, 1.0])
def test_the_update_matches_the_authors_formulation(lagrange):
    """Per member: one nn.Linear stack per network, plain Adam per network (the critics and the
    policy, the temperature, the Lagrange multiplier), the steps in cql.py's order and the
    policy's loss through the critics before their step; fed the suite's minibatches and
    noise, through the warm-up and past it, both end at the same weights."""
    torch.manual_seed(0)
    n, bc_steps = 4, 15
    agent = CQL(CQLConfig(bc_steps=bc_steps, lagrange_threshold=lagrange, **SMALL), OBS, ACT,
                MAX_ACTION, members=MEMBERS)
    learners = []
    for k in range(MEMBERS):
        m = {"pi": linear_stack(agent.actor.net, k),
             "c1": linear_stack(agent.critic.net, 2 * k),
             "c2": linear_stack(agent.critic.net, 2 * k + 1),
             "log_alpha": torch.zeros(1, requires_grad=True),
             "log_alpha_prime": torch.zeros(1, requires_grad=True)}
        m["c1_t"], m["c2_t"] = copy.deepcopy(m["c1"]), copy.deepcopy(m["c2"])
        m["opt_pi"] = torch.optim.Adam(m["pi"].parameters(), lr=1e-4)
        m["opt_c1"] = torch.optim.Adam(m["c1"].parameters(), lr=3e-4)
        m["opt_c2"] = torch.optim.Adam(m["c2"].parameters(), lr=3e-4)
        m["opt_alpha"] = torch.optim.Adam([m["log_alpha"]], lr=1e-4)
        m["opt_alpha_prime"] = torch.optim.Adam([m["log_alpha_prime"]], lr=3e-4)
        learners.append(m)
    log_uniform = math.log((1 / (2 * MAX_ACTION)) ** ACT)

    for it, per_member in enumerate(batches()):
        torch.manual_seed(100 + it)
        agent.update(as_batch(per_member), it)
        torch.manual_seed(100 + it)  # the suite's draws, in its order, all members at once
        pi_noise = torch.randn(MEMBERS, BATCH, ACT)
        next_noise = torch.randn(MEMBERS, BATCH, n + 1, ACT)
        current_noise = torch.randn(MEMBERS, BATCH, n, ACT)
        uniform = torch.empty(MEMBERS, BATCH, n, ACT).uniform_(-MAX_ACTION, MAX_ACTION)
        for k, m in enumerate(learners):
            b = per_member[k]
            s, a, s2 = b["s"], b["a"], b["s2"]
            mean, log_std = tanh_gaussian(m["pi"], s)
            u = mean + log_std.exp() * pi_noise[k]
            new_actions, log_pi = MAX_ACTION * torch.tanh(u), log_prob(u, mean, log_std)
            alpha_loss = -(m["log_alpha"] * (log_pi + -ACT).detach()).mean()
            m["opt_alpha"].zero_grad()
            alpha_loss.backward()
            m["opt_alpha"].step()
            alpha = m["log_alpha"].exp().detach()
            if it < bc_steps:
                m_mean, m_log_std = tanh_gaussian(m["pi"], s)
                policy_log_prob = log_prob(atanh(a / MAX_ACTION), m_mean.clamp(-9, 9),
                                           m_log_std)
                policy_loss = (alpha * log_pi - policy_log_prob).mean()
            else:
                q_new = torch.min(m["c1"](torch.cat([s, new_actions], 1)),
                                  m["c2"](torch.cat([s, new_actions], 1)))[:, 0]
                policy_loss = (alpha * log_pi - q_new).mean()

            q1_pred = m["c1"](torch.cat([s, a], 1))[:, 0]
            q2_pred = m["c2"](torch.cat([s, a], 1))[:, 0]
            with torch.no_grad():
                mean2, log_std2 = tanh_gaussian(m["pi"], s2)
                u2 = mean2.unsqueeze(1) + log_std2.exp().unsqueeze(1) * next_noise[k]
                next_log_pis = log_prob(u2, mean2.unsqueeze(1), log_std2.unsqueeze(1))
                next_all = MAX_ACTION * torch.tanh(u2)
                target = torch.min(m["c1_t"](torch.cat([s2, next_all[:, 0]], 1)),
                                   m["c2_t"](torch.cat([s2, next_all[:, 0]], 1)))[:, 0]
                q_target = b["r"] + b["nd"] * 0.99 * target
                uc = mean.unsqueeze(1) + log_std.exp().unsqueeze(1) * current_noise[k]
                curr_log_pis = log_prob(uc, mean.unsqueeze(1), log_std.unsqueeze(1))
                curr_actions = (MAX_ACTION * torch.tanh(uc)).reshape(-1, ACT)
                next_actions = next_all[:, 1:].reshape(-1, ACT)
                random_actions = uniform[k].reshape(-1, ACT)
            penalties = []
            for critic, pred in (("c1", q1_pred), ("c2", q2_pred)):
                q_rand = q_at(m[critic], s, random_actions)
                q_next = q_at(m[critic], s, next_actions)
                q_curr = q_at(m[critic], s, curr_actions)
                cat_q = torch.cat([q_rand - log_uniform, q_next - next_log_pis[:, 1:],
                                   q_curr - curr_log_pis], 1)
                penalties.append(5.0 * (torch.logsumexp(cat_q, dim=1).mean() - pred.mean()))
            if lagrange is not None:
                alpha_prime = m["log_alpha_prime"].exp().clamp(0.0, 1e6)
                penalties = [alpha_prime * (p - lagrange) for p in penalties]
                m["opt_alpha_prime"].zero_grad()
                (-(penalties[0] + penalties[1]) * 0.5).backward(retain_graph=True)
                m["opt_alpha_prime"].step()
            qf1_loss = (q1_pred - q_target).pow(2).mean() + penalties[0]
            qf2_loss = (q2_pred - q_target).pow(2).mean() + penalties[1]
            m["opt_pi"].zero_grad()
            policy_loss.backward(inputs=list(m["pi"].parameters()))
            m["opt_c1"].zero_grad()
            qf1_loss.backward(inputs=list(m["c1"].parameters()), retain_graph=True)
            m["opt_c2"].zero_grad()
            qf2_loss.backward(inputs=list(m["c2"].parameters()))
            m["opt_c1"].step()
            m["opt_c2"].step()
            m["opt_pi"].step()
            with torch.no_grad():
                for net in ("c1", "c2"):
                    for p, p_t in zip(m[net].parameters(), m[net + "_t"].parameters(),
                                      strict=True):
                        p_t.mul_(1 - 5e-3).add_(5e-3 * p)
    for k, m in enumerate(learners):
        assert_same_weights(agent.actor.net, k, m["pi"])
        for i, name in enumerate(("c1", "c2")):
            assert_same_weights(agent.critic, 2 * k + i, m[name])
            assert_same_weights(agent.critic_target, 2 * k + i, m[name + "_t"])
        torch.testing.assert_close(agent.log_alpha[k:k + 1].detach(), m["log_alpha"].detach())
        if lagrange is not None:
            torch.testing.assert_close(agent.log_alpha_prime[k:k + 1].detach(),
                                       m["log_alpha_prime"].detach())
    moved = learners[0]["c1"][0].weight - agent.critic_target.net.net[0].weight[0].T
    assert moved.abs().max() > 1e-4  # the critic did learn (its target lags)


def test_rlkit_initialisation_of_the_policy_and_critics():
    agent = CQL(CQLConfig(), OBS, ACT, MAX_ACTION, members=MEMBERS)
    first, last = agent.critic.net.net[0], agent.critic.net.net[-1]
    assert torch.all(first.bias == 0.1)
    assert first.weight.abs().max() <= 1 / math.sqrt(256)  # rlkit's "fan-in": the out width
    assert last.weight.abs().max() <= 3e-3 and last.bias.abs().max() <= 3e-3
    assert agent.actor.net.net[-1].weight.abs().max() <= 1e-3
    for ours, target in zip(agent.critic.parameters(), agent.critic_target.parameters(),
                            strict=True):
        assert torch.equal(ours, target)
    plain = CQL(CQLConfig(rlkit_init=False), OBS, ACT, MAX_ACTION, members=1)
    assert not torch.all(plain.critic.net.net[0].bias == 0.1)


def test_antmaze_gets_the_authors_lagrange_and_reward_map():
    assert CQLConfig.defaults_for("antmaze-umaze-v2") == {
        "lagrange_threshold": 5.0, "reward_shift": -0.5, "reward_scale": 4.0}
    assert CQLConfig.defaults_for("hopper-medium-v2") == {}


@pytest.mark.parametrize("key, value, message", [
    ("min_q_weight", -1.0, "min_q_weight must be at least 0"),
    ("num_random", 0, "num_random must be at least 1"),
    ("temperature", 0.0, "temperature must be positive"),
    ("actor_lr", 0.0, "actor_lr must be positive"),
    ("batch_size", 0, "batch_size must be at least 1"),
    ("alpha", 2.5, "unknown key 'alpha'"),
])
def test_a_bad_knob_is_refused_in_one_line(key, value, message):
    assert_refused_in_one_line(CQLConfig, key, value, message)


def test_a_paused_run_resumes_to_the_uninterrupted_result(tmp_path):
    """Every piece of state is in the checkpoint (the temperature, the Lagrange multiplier and
    their optimisers): paused and resumed, a run ends as one trained straight through."""
    agent = {"hidden": [32, 32], "num_random": 3, "bc_steps": 150, "lagrange_threshold": 1.0}
    header = resumed_metrics_header(tmp_path, "cql", agent, steps=300, stop_at=200)
    assert "cql_penalty" in header and "alpha_prime" in header and "eval_score" in header


def test_the_cli_refuses_a_bad_knob_before_any_training(tmp_path, capsys):
    assert_cli_refuses(tmp_path, capsys, "cql", "min_q_weight=-1",
                       "min_q_weight must be at least 0")

