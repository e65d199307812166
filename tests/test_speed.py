"""The fast core: members are independent learners that behave like K = 1 runs, the cheaper
dropout keeps dropout's statistics, the actor's Q1-only path equals the full critic's first
head, and the compiled path computes the same losses as the eager one."""
from __future__ import annotations

import json
import os
from functools import partial

import numpy as np
import pytest
import torch

from spot.agents import algorithm
from spot.bench import synthetic_tensors
from spot.nets import Critics, Dropout
from spot.train import Trainer

OBS, ACT = 11, 3
DEVICE = torch.device(os.environ.get("SPOT_TEST_DEVICE", "cpu"))  # benchmarks/gpu_check.sh: cuda
DATA = synthetic_tensors(4000, OBS, ACT, 1.0, DEVICE, seed=123)


def learner(algo, members, seed, **overrides):
    torch.manual_seed(seed)
    cls = algorithm(algo)
    small = {"hidden": (32, 32)} | ({"behavior_hidden": (16, 16)} if algo == "spot" else {})
    agent = cls(cls.Config(**small | overrides), OBS, ACT, 1.0, members, DEVICE)
    return agent, partial(Trainer._sample, DATA, members, 64)


def train(agent, sample, steps):
    from spot.train import update_context

    history = []
    for step in range(steps):
        with update_context(DEVICE, "fp32", agent.config):  # as the trainer runs an update
            metrics = agent.update(sample(), step)
        history.append({key: value.clone() for key, value in metrics.items()})
    return history


def final_critic_loss(history, last=50):
    """Per member: the critic loss averaged over the last ``last`` steps."""
    return torch.stack([h["critic_loss"] for h in history[-last:]]).mean(0).cpu().numpy()


@pytest.mark.parametrize("algo", ["td3_bc", "spot", "sac"])
def test_members_match_single_runs_statistically(algo):
    """Member k of an 8-member run is distributed like a K = 1 run with another seed: the mean
    critic loss after 150 steps agrees within 4 standard errors, and so does its spread."""
    agent, sample = learner(algo, 8, seed=0)
    members = final_critic_loss(train(agent, sample, 150))
    singles = np.concatenate([final_critic_loss(train(*learner(algo, 1, seed=100 + s), 150))
                              for s in range(8)])
    standard_error = np.sqrt(members.var(ddof=1) / 8 + singles.var(ddof=1) / 8)
    assert abs(members.mean() - singles.mean()) < 4 * standard_error
    assert 0.2 < members.std() / singles.std() < 5


def test_members_do_not_share_randomness():
    """Members started from identical weights drift apart: each draws its own minibatches,
    target noise and dropout masks."""
    agent, sample = learner("spot", 3, seed=0)
    with torch.no_grad():
        for module in (agent.actor, agent.critic, agent.actor_target, agent.critic_target):
            for parameter in module.parameters():
                parameter.copy_(parameter[:1].expand_as(parameter))
    observations = torch.randn(1, 64, OBS).expand(3, 64, OBS)
    masked = agent.actor(observations)  # train mode: dropout on
    assert not torch.equal(masked[0], masked[1]) and not torch.equal(masked[1], masked[2])
    train(agent, sample, 10)
    weights = agent.critic.net.net[0].weight.view(3, 2, *agent.critic.net.net[0].weight.shape[1:])
    assert not torch.equal(weights[0], weights[1]) and not torch.equal(weights[1], weights[2])


def test_a_members_loss_reaches_only_its_own_parameters():
    critic = Critics(3, OBS, ACT, 2, (16, 16))
    q = critic(torch.randn(3, 8, OBS), torch.randn(3, 8, ACT))
    q[1].sum().backward()
    for parameter in critic.parameters():
        grad = parameter.grad.view(3, 2, *parameter.shape[1:])
        assert grad[1].abs().sum() > 0
        assert grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0


def test_q1_is_the_first_critic_of_every_member():
    critic = Critics(4, OBS, ACT, 2, (16, 16))
    obs, act = torch.randn(4, 8, OBS), torch.randn(4, 8, ACT)
    torch.testing.assert_close(critic.q1(obs, act), critic(obs, act)[:, 0])


def test_dropout_keeps_rate_and_expectation():
    torch.manual_seed(0)
    layer = Dropout(0.1)
    x = torch.ones(4, 500, 500)
    y = layer(x)
    assert abs((y == 0).float().mean().item() - 0.1) < 2e-3
    assert abs(y.mean().item() - 1.0) < 3e-3
    assert not torch.equal(layer(x) == 0, layer(x) == 0)
    assert torch.equal(layer.eval()(x), x)
    assert torch.equal(Dropout(0.0)(x), x)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["default"] + (["reduce-overhead"] if DEVICE.type == "cuda"
                                                else []))  # CUDA graphs: on a GPU only
def test_compiled_and_eager_losses_agree(mode):
    eager, sample_eager = learner("td3_bc", 2, seed=0)
    compiled, sample_compiled = learner("td3_bc", 2, seed=0, compile=True, compile_mode=mode)
    torch.manual_seed(7)
    first = train(eager, sample_eager, 6)
    torch.manual_seed(7)
    second = train(compiled, sample_compiled, 6)
    for a, b in zip(first, second, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("algo", ["td3_bc", "spot", "vae"])
def test_bench_train_step_prints_one_json_object(algo, capsys):
    from spot.cli import main

    assert main(["bench", "train-step", "--algo", algo, "--env", "hopper", "--members", "2",
                 "--steps", "3", "--warmup", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["algo"] == algo and result["members"] == 2 and result["it_per_s"] > 0


def test_bench_inference_times_actions_and_a_trajectory(capsys):
    from spot.cli import main

    assert main(["bench", "inference", "--algo", "td3_bc", "--env", "hopper", "--calls", "20",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["us_per_action"] > 0 and 1 <= result["trajectory_steps"] <= 1000


def test_bench_rejects_unknown_precision():
    from spot.bench import make_step
    from spot.errors import SpotError

    with pytest.raises(SpotError, match="precision"):
        make_step("td3_bc", precision="fp8")


def test_bf16_updates_run_under_autocast_and_stay_close_to_fp32():
    from spot.train import update_context

    def losses(precision, steps=20):
        agent, sample = learner("td3_bc", 1, seed=0)  # same init, same minibatches
        history = []
        for step in range(steps):
            with update_context(DEVICE, precision, agent.config):
                history.append(float(agent.update(sample(), step)["critic_loss"][0]))
        return np.array(history)

    fp32, bf16 = losses("fp32"), losses("bf16")
    assert not np.array_equal(fp32, bf16)  # autocast took effect
    np.testing.assert_allclose(bf16, fp32, rtol=0.1)


def test_compile_mode_reaches_torch_compile(monkeypatch):
    modes = []

    def fake_compile(fn, **kwargs):
        modes.append(kwargs.get("mode"))
        return fn

    monkeypatch.setattr(torch, "compile", fake_compile)
    learner("spot", 1, seed=0, compile=True, compile_mode="reduce-overhead")
    assert len(modes) >= 5 and set(modes) == {"reduce-overhead"}
    from spot.config import config_from_dict
    from spot.errors import SpotError

    with pytest.raises(SpotError, match="unknown compile_mode 'fast'"):
        config_from_dict(algorithm("td3_bc").Config, {"compile_mode": "fast"}, "td3_bc config")
