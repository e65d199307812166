"""BC (baselines/bc.py): its loss, its update against one written the conventional way, and
its run through the one trainer."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from baselines.bc import BC, BCConfig
from tests.agent_checks import (
    assert_refused_in_one_line,
    resumed_metrics_header,
)
from tests.test_reference_equivalence import (
    ACT,
    HIDDEN,
    MAX_ACTION,
    MEMBERS,
    OBS,
    as_batch,
    assert_same_weights,
    batches,
    linear_stack,
)


def test_the_loss_is_the_mean_squared_action_error_per_member():
    agent = BC(BCConfig(hidden=(HIDDEN, HIDDEN)), OBS, ACT, max_action=MAX_ACTION,
               members=MEMBERS)
    per_member = next(batches())
    with torch.no_grad():
        expected = [F.mse_loss(MAX_ACTION * torch.tanh(linear_stack(agent.actor, k)(b["s"])),
                               b["a"]) for k, b in enumerate(per_member)]
    loss = agent.update(as_batch(per_member), 0)["bc_loss"]
    torch.testing.assert_close(loss, torch.stack(expected))


def test_the_update_matches_a_conventional_bc_step_for_step():
    """One nn.Linear stack and plain Adam per learner (CORL's any_percent_bc, TD3+BC's
    actor), fed member k's minibatches: both end at the same weights."""
    agent = BC(BCConfig(hidden=(HIDDEN, HIDDEN)), OBS, ACT, max_action=MAX_ACTION,
               members=MEMBERS)
    learners = []
    for k in range(MEMBERS):
        actor = linear_stack(agent.actor, k, torch.nn.Tanh())
        learners.append((actor, torch.optim.Adam(actor.parameters(), lr=3e-4)))
    initial = learners[0][0][0].weight.detach().clone()
    for it, per_member in enumerate(batches()):
        agent.update(as_batch(per_member), it)
        for (actor, optimizer), b in zip(learners, per_member, strict=True):
            loss = F.mse_loss(MAX_ACTION * actor(b["s"]), b["a"])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    for k, (actor, _) in enumerate(learners):
        assert_same_weights(agent.actor, k, actor)
    assert (learners[0][0][0].weight - initial).abs().max() > 1e-3


@pytest.mark.parametrize("key, value, message", [
    ("actor_lr", 0.0, "actor_lr must be positive"),
    ("batch_size", 0, "batch_size must be at least 1"),
    ("alpha", 2.5, "unknown key 'alpha'"),
])
def test_a_bad_knob_is_refused_in_one_line(key, value, message):
    assert_refused_in_one_line(BCConfig, key, value, message)


def test_a_paused_run_resumes_to_the_uninterrupted_result(tmp_path):
    header = resumed_metrics_header(tmp_path, "bc", {"hidden": [32, 32]}, steps=400,
                                    stop_at=200)
    assert "bc_loss" in header and "eval_score" in header
