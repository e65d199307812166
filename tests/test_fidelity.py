"""`spot check-fidelity`: the conventional TD3+BC it compares against, its tests and report."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_reference_equivalence import assert_same_weights, linear_stack

from baselines.td3_bc import TD3BC, TD3BCConfig
from spot import conventional, fidelity
from spot.agents import Batch
from spot.cli import main

OBS, ACT, ROWS, BATCH, STEPS = 11, 3, 500, 64, 30


def copy_into(linears: list[torch.nn.Linear], module: torch.nn.Module, index: int) -> None:
    """Slice ``index`` of a member-axis MLP's weights into ordinary Linear layers."""
    theirs = linear_stack(module, index)[::2]  # the Linear layers, without the ReLUs
    for linear, ref in zip(linears, theirs, strict=True):
        linear.load_state_dict(ref.state_dict())


def assert_same(linears: list[torch.nn.Linear], module: torch.nn.Module, index: int) -> None:
    assert_same_weights(module, index, torch.nn.Sequential(*linears))


def test_the_conventional_update_is_the_suites_update():
    """The yardstick computes what the suite computes: started from the same weights and fed
    the same minibatches and target noise, both end at the same parameters."""
    torch.manual_seed(0)
    suite = TD3BC(TD3BCConfig(), OBS, ACT, max_action=1.0)
    other = conventional.TD3BC(OBS, ACT, 1.0, conventional.ConventionalConfig(dataset="x"))
    actor = [other.actor.l1, other.actor.l2, other.actor.l3]
    q1 = [other.critic.l1, other.critic.l2, other.critic.l3]
    q2 = [other.critic.l4, other.critic.l5, other.critic.l6]
    copy_into(actor, suite.actor, 0)
    copy_into(q1, suite.critic, 0)
    copy_into(q2, suite.critic, 1)
    other.actor_target.load_state_dict(other.actor.state_dict())
    other.critic_target.load_state_dict(other.critic.state_dict())
    rng = np.random.default_rng(1)
    view = {"observations": rng.normal(size=(ROWS, OBS)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (ROWS, ACT)).astype(np.float32),
            "rewards": rng.normal(size=ROWS).astype(np.float32),
            "next_observations": rng.normal(size=(ROWS, OBS)).astype(np.float32),
            "terminals": (rng.random(ROWS) < 0.05).astype(np.float32)}
    buffer = conventional.ReplayBuffer(view)
    buffer.normalize_states()
    initial = other.actor.l1.weight.detach().clone()
    for step in range(STEPS):
        np.random.seed(step)
        batch = buffer.sample(BATCH)
        state, action, next_state, reward, not_done = batch
        torch.manual_seed(100 + step)
        suite.update(Batch(state[None], action[None], reward[None, :, 0], next_state[None],
                           not_done[None, :, 0]), step)
        torch.manual_seed(100 + step)  # the same target noise
        other.train(batch)
    assert_same(actor, suite.actor, 0)
    assert_same(q1, suite.critic, 0)
    assert_same(q2, suite.critic, 1)
    assert_same([other.critic_target.l4, other.critic_target.l5, other.critic_target.l6],
                suite.critic_target, 1)
    assert (other.actor.l1.weight - initial).abs().max() > 1e-3  # it moved


def test_exact_tests_against_hand_counts():
    # Fully separated samples of 5: 2 of the C(10, 5) = 252 splits are as extreme.
    assert fidelity.permutation_p(np.arange(5.0), np.arange(5.0) + 10) == pytest.approx(2 / 252)
    assert fidelity.permutation_p(np.array([1.0, 2.0]), np.array([2.0, 1.0])) == 1.0
    assert fidelity.fisher_p(0, 5, 5, 5) == pytest.approx(2 / 252)
    assert fidelity.fisher_p(2, 4, 2, 4) == pytest.approx(1.0)
    # 1 of 4 against 2 of 2 (3 of 6 in all): the first side holds k = 1, 2 or 3 of them with
    # P(1) = 4 * 1 / 20, P(2) = 6 * 2 / 20, P(3) = 4 * 1 / 20; P(1) and P(3) count: p = 0.4.
    assert fidelity.fisher_p(1, 4, 2, 2) == pytest.approx(0.4)


def test_a_collapse_is_three_low_evaluations_after_the_run_reached_the_data():
    scores = [2.0, 50.0, 60.0, 20.0, 55.0, 10.0, 12.0, 9.0, 40.0]
    evals = fidelity.pd.DataFrame({"step": [5 * (i + 1) for i in range(len(scores))],
                                   "eval_score": scores})
    # 2.0 at step 5 is the warm-up, 20.0 at step 20 a dip; from step 30 it stays down.
    assert fidelity.collapse_step(evals, behavior=60.0) == 30
    assert fidelity.collapse_step(evals.iloc[:5], behavior=60.0) is None
    assert fidelity.collapse_step(evals.iloc[:7], behavior=60.0) == 30  # all that is left


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / "data"))
    return ["--dataset", "zoo/hopper-random", "--size", "2000", "--seeds", "0,1",
            "--steps", "200", "--eval-every", "100", "--eval-episodes", "2",
            "--probe-size", "300", "--quiet", "--out", str(tmp_path / "report")]


@pytest.mark.slow
def test_check_fidelity_pauses_resumes_and_reports(tiny, tmp_path):
    assert main(["check-fidelity", *tiny, "--stop-at", "100"]) == 0
    paused = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert paused["horizon"] == 100 and paused["stats"]["n"] == [2, 2]
    assert main(["check-fidelity", *tiny]) == 0
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["horizon"] == 200 and summary["stats"]["compared"]
    runs = {(r["side"], r["seed"]): r for r in summary["runs"]}
    assert set(runs) == {(side, seed) for side in fidelity.SIDES for seed in (0, 1)}
    assert all(r["complete"] and r["steps"] == 200 for r in runs.values())
    assert all(np.isfinite(r["final_probe_q"]) for r in runs.values())
    check = fidelity.FidelityCheck(dataset="zoo/hopper-random", seeds=(0, 1), steps=200,
                                   eval_every=100, eval_episodes=2, probe_size=300,
                                   dataset_size=2000)
    for side in fidelity.SIDES:  # each run went on from its checkpoint at 100
        segments = fidelity.RunDir(check.run_dir(side, 0)).segments()
        assert [s["from_step"] for s in segments] == [0, 100]
    # The sides probe the same pairs: at the start, Q1 and the distance are those of
    # networks that learned little, but the columns exist on both sides at every evaluation.
    report = (tmp_path / "report" / "report.md").read_text()
    assert "conventional" in report and "too few seeds" in report
    assert (tmp_path / "report" / "curves.png").stat().st_size > 0
    # A run the suite's trainer stopped as diverged before the horizon counts as complete
    # (collapsed, its last evaluations its scores) and is named; it is not left out.
    run = fidelity.RunDir(check.run_dir("suite", 1))
    result = run.result()
    result["members"][0] |= {"diverged": True, "diverged_at": 100}
    del result["metrics_sha256"]  # its metrics are cut at step 100 below
    run.write_result(result)
    rows = run.metrics_path.read_text().splitlines()
    run.metrics_path.write_text("\n".join(r for r in rows if not r.startswith("200,")) + "\n")
    assert main(["check-fidelity", *tiny, "--report-only"]) == 0
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    stopped = next(r for r in summary["runs"] if (r["side"], r["seed"]) == ("suite", 1))
    assert stopped["complete"] and stopped["steps"] == 100
    assert summary["stats"]["n"] == [2, 2]
    report = (tmp_path / "report" / "report.md").read_text()
    assert "Stopped as diverged: suite seed 1 at step 100" in report
    assert "(stopped: diverged)" in report


def test_a_bad_stop_or_horizon_is_one_line(tiny, capsys):
    assert main(["check-fidelity", *tiny, "--stop-at", "150"]) == 2
    assert "multiple of eval_every" in capsys.readouterr().err
    assert main(["check-fidelity", *tiny, "--horizon", "300", "--report-only"]) == 2
    assert "--horizon must be in" in capsys.readouterr().err
