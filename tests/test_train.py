"""The trainer end to end with TD3+BC: files, scores, determinism, kill -9 and resume."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
import torch

from spot import zoo
from spot.agents import Batch
from spot.cli import main
from spot.errors import SpotError
from spot.train import TrainConfig, Trainer, held_stop_signals, resolve_config

ARGS = ["--algo", "td3_bc", "--dataset", "zoo/hopper-random", "--size", "3000",
        "--eval-episodes", "2", "--quiet"]


def config(**train):
    """A TD3+BC run's config on small random Hopper data, made here first (the trainer
    reads datasets, `spot.zoo.ensure` makes them)."""
    values = dict(algo="td3_bc", dataset="zoo/hopper-random", dataset_size=3000, steps=400,
                  eval_every=200, eval_episodes=2, log_every=100) | train
    zoo.ensure(values["dataset"], values["dataset_size"], progress=False)
    return resolve_config(TrainConfig(**values))


def test_end_to_end_run_writes_every_file(tmp_path):
    result = Trainer(config(), tmp_path / "run", progress=False).fit()
    for name in ("config.json", "metrics.csv", "checkpoint.pt", "result.json"):
        assert (tmp_path / "run" / name).is_file(), name
    assert result["status"] == "finished" and result["steps"] == 400
    assert np.isfinite(result["normalized_score"])
    assert result["data_source"] == "zoo (gymnasium v5, D4RL recipe)"
    from spot.data.zoo import content_checksum, zoo_path

    assert result["data_checksum"] == content_checksum(zoo_path("zoo/hopper-random", 3000))
    assert result["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    lines = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("step,member,critic_loss,q_mean,actor_loss,bc_loss,eval_return")
    assert len(lines) == 1 + 4


def test_same_seed_same_metrics_bit_for_bit(tmp_path):
    Trainer(config(), tmp_path / "a", progress=False).fit()
    Trainer(config(), tmp_path / "b", progress=False).fit()
    Trainer(config(seed=1), tmp_path / "c", progress=False).fit()
    a, b, c = ((tmp_path / run / "metrics.csv").read_text() for run in "abc")
    assert a == b
    assert a != c


def test_finished_run_is_not_recomputed(tmp_path):
    first = Trainer(config(), tmp_path / "run", progress=False).fit()
    (tmp_path / "run" / "checkpoint.pt").unlink()
    assert Trainer(config(), tmp_path / "run", progress=False).fit() == first


def test_out_dir_of_another_config_is_refused(tmp_path):
    Trainer(config(steps=200), tmp_path / "run", progress=False).fit()
    with pytest.raises(SpotError, match="holds a run with a different config"):
        Trainer(config(steps=300), tmp_path / "run", progress=False).fit()


def test_a_run_another_process_trains_is_refused(tmp_path):
    from spot.errors import RunBusy

    fcntl = pytest.importorskip("fcntl")

    run = tmp_path / "run"
    run.mkdir()
    with open(run / "train.lock", "a") as other:
        fcntl.flock(other.fileno(), fcntl.LOCK_EX)
        with pytest.raises(RunBusy, match=f"{run} is being trained by another process"):
            Trainer(config(steps=200), run, progress=False).fit()
    assert not (run / "checkpoint.pt").exists()
    assert Trainer(config(steps=200), run, progress=False).fit()["status"] == "finished"
    # A finished run is read without the guard: nothing is written (a read-only checkout).
    (run / "train.lock").unlink()
    assert Trainer(config(steps=200), run, progress=False).fit()["status"] == "finished"
    assert not (run / "train.lock").exists()


def test_the_training_guard_is_reentrant_within_a_process(tmp_path):
    """The zoo's behaviour run holds it around its Trainer: the Trainer takes it again."""
    from spot.runs import RunDir

    run = tmp_path / "run"
    with RunDir(run).training():
        assert Trainer(config(steps=200), run, progress=False).fit()["status"] == "finished"


def _whole_then_one_past_its_first_checkpoint(tmp_path, name: str, stderr=None):
    """`spot train` run whole into ``whole``, then the same command into ``name``, returned
    (command, process, run directory) once that run has its first checkpoint (at step 300 of
    900) and trains on past it."""
    steps = ["--steps", "900", "--eval-every", "300", "--log-every", "150"]
    command = [sys.executable, "-m", "spot.cli", "train", *ARGS, *steps]
    subprocess.run([*command, "--out", str(tmp_path / "whole")], check=True,
                   capture_output=True)
    run = tmp_path / name
    process = subprocess.Popen([*command, "--out", str(run)], stdout=subprocess.DEVNULL,
                               stderr=stderr or subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 120
    while not (run / "checkpoint.pt").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # somewhere between two checkpoints
    return command, process, run


def test_kill_minus_nine_then_resume_gives_the_uninterrupted_result(tmp_path):
    command, process, killed = _whole_then_one_past_its_first_checkpoint(tmp_path, "killed")
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (killed / "result.json").exists(), "the run finished before it was killed"
    subprocess.run([*command, "--out", str(killed)], check=True, capture_output=True)
    whole = json.loads((tmp_path / "whole" / "result.json").read_text())
    resumed = json.loads((killed / "result.json").read_text())
    assert (killed / "metrics.csv").read_text() == (tmp_path / "whole" / "metrics.csv").read_text()
    assert resumed["members"] == whole["members"]


def _interrupt_at(monkeypatch, update: int):
    """Send this process SIGINT during its ``update``-th gradient step (counted from 1)."""
    from spot import train

    calls = []
    context = train.update_context

    def counting(*args):
        calls.append(None)
        if len(calls) == update:
            os.kill(os.getpid(), signal.SIGINT)
        return context(*args)

    monkeypatch.setattr(train, "update_context", counting)
    # Python's own handler, also where the test runner ignores SIGINT in its workers
    return signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.mark.parametrize(("step", "online"), [(130, False), (200, False), (150, False),
                                             (370, True)])
def test_a_signal_checkpoints_the_step_it_came_in_and_the_resumed_run_is_the_whole_run(
        tmp_path, monkeypatch, capsys, step, online):
    """Mid-way through a log window (130), on an evaluation (200), on a log row (150), and
    online mid-episode with its returns half-logged (370): the run stops after that step
    with a checkpoint of it, the signal then does what it would have (here a
    KeyboardInterrupt), and the resumed run ends as one never stopped."""
    settings = (dict(algo="sac", env="hopper", online=True, random_steps=300, log_every=50,
                     eval_every=200, eval_episodes=1, steps=400) if online
                else dict(log_every=50))
    overrides = {"hidden": [64, 64]} if online else {}
    run_config = (resolve_config(TrainConfig(**settings), overrides) if online
                  else config(**settings))
    Trainer(run_config, tmp_path / "whole", progress=False).fit()
    # online, the first 300 steps take random actions and no gradient step
    previous = _interrupt_at(monkeypatch, step - 300 if online else step)
    try:
        with pytest.raises(KeyboardInterrupt):
            Trainer(run_config, tmp_path / "stopped", progress=False).fit()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    finally:
        signal.signal(signal.SIGINT, previous)
    state = torch.load(tmp_path / "stopped" / "checkpoint.pt", weights_only=False)
    assert state["step"] == step
    assert f"SIGINT at step {step}: checkpointed there" in capsys.readouterr().err
    assert not (tmp_path / "stopped" / "result.json").exists()
    monkeypatch.undo()
    Trainer(run_config, tmp_path / "stopped", progress=False).fit()
    whole, stopped = ((tmp_path / run / "metrics.csv").read_text() for run in ("whole",
                                                                              "stopped"))
    assert stopped == whole


def test_a_signal_on_the_last_step_lets_the_run_write_its_result_first(tmp_path, monkeypatch,
                                                                      capsys):
    """The last step holds the final evaluation: a run stopped there has trained every step,
    so it is finished, not left to be resumed (or lost with its checkpoint)."""
    run_config = config()
    Trainer(run_config, tmp_path / "whole", progress=False).fit()
    previous = _interrupt_at(monkeypatch, run_config["train"]["steps"])
    try:
        with pytest.raises(KeyboardInterrupt):
            Trainer(run_config, tmp_path / "stopped", progress=False).fit()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert json.loads((tmp_path / "stopped" / "result.json").read_text())["status"] == "finished"
    assert "checkpointed there" not in capsys.readouterr().err
    whole, stopped = ((tmp_path / run / "metrics.csv").read_text() for run in ("whole",
                                                                              "stopped"))
    assert stopped == whole


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler (the test runner's workers ignore SIGINT), put back after."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_a_held_signal_is_said_and_a_second_one_acts_at_once(python_sigint, capsys):
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with held_stop_signals() as received:
            signal.raise_signal(signal.SIGINT)  # runs the handler before it returns
            reached.append("past the first")
            signal.raise_signal(signal.SIGINT)
            reached.append("past the second")
    assert reached == ["past the first"] and received == [signal.SIGINT]
    assert "SIGINT: stopping once the step in progress ends" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_error_in_the_held_block_is_not_hidden_by_the_held_signal(python_sigint):
    """A checkpoint that cannot be written (a full disk) must say so, not 'stopped'."""
    try:
        with held_stop_signals():
            signal.raise_signal(signal.SIGINT)
            raise OSError("disk full")
    except BaseException as error:  # a KeyboardInterrupt here would end the test session
        raised = error
    assert isinstance(raised, OSError) and str(raised) == "disk full"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_sigterm_checkpoints_then_ends_the_process_as_sigterm_does(tmp_path):
    """`kill` (a scheduler's time limit, the end of a session): the run checkpoints the step
    in progress and says so, the command exits with 143 (128 + SIGTERM), and the same command
    then resumes the run to the uninterrupted result."""
    command, process, stopped = _whole_then_one_past_its_first_checkpoint(
        tmp_path, "stopped", stderr=subprocess.PIPE)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert not (stopped / "result.json").exists(), "the run finished before the signal"
    assert process.returncode == 128 + signal.SIGTERM
    step = torch.load(stopped / "checkpoint.pt", weights_only=False)["step"]
    assert err.strip().splitlines()[-2:] == [
        f"spot: {stopped}: SIGTERM at step {step}: checkpointed there; the same command "
        "resumes the run", "spot: stopped by SIGTERM; rerun the same command to resume"]
    assert 300 < step < 900
    subprocess.run([*command, "--out", str(stopped)], check=True, capture_output=True)
    assert (stopped / "metrics.csv").read_text() == (tmp_path / "whole" / "metrics.csv").read_text()


def test_checkpoint_cadence_is_no_part_of_the_run(tmp_path, monkeypatch):
    from spot import train

    saved = []
    save = train.atomic_torch_save
    monkeypatch.setattr(train, "atomic_torch_save",
                        lambda path, state: saved.append(state["step"]) or save(path, state))
    Trainer(config(), tmp_path / "default", progress=False).fit()
    assert saved == [200, 400]  # at each evaluation
    saved.clear()
    Trainer(config(), tmp_path / "often", progress=False, checkpoint_every=100).fit()
    assert saved == [100, 200, 300, 400]
    metrics = [(tmp_path / run / "metrics.csv").read_text() for run in ("default", "often")]
    assert metrics[0] == metrics[1]
    with pytest.raises(SpotError, match="multiple of log_every"):
        Trainer(config(), tmp_path / "odd", progress=False, checkpoint_every=150)


def test_cli_train_prints_a_normalized_score(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["train", *ARGS, "--steps", "200", "--eval-every", "100", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["status"] == "finished" and np.isfinite(printed["normalized_score"])


def test_cli_rejects_unknown_hyperparameter(tmp_path, capsys):
    assert main(["train", *ARGS, "--steps", "10", "--set", "alpah=3", "--out",
                 str(tmp_path / "x")]) == 2
    assert "unknown key 'alpah'" in capsys.readouterr().err


def test_two_members_train_independently(tmp_path):
    result = Trainer(config(members=2), tmp_path / "run", progress=False).fit()
    assert [m["seed"] for m in result["members"]] == [0, 1]
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()[1:]
    member0 = [r.split(",")[2:] for r in rows if r.split(",")[1] == "0"]
    member1 = [r.split(",")[2:] for r in rows if r.split(",")[1] == "1"]
    assert member0 != member1


def test_a_diverged_member_stops_being_scored_while_the_others_train_on(tmp_path, monkeypatch):
    from baselines.td3_bc import TD3BC

    update = TD3BC.update

    def member_1_runs_away(self, batch, step):
        metrics = update(self, batch, step)
        if step >= 150:  # member 1's critic explodes from step 150 on; member 0 is healthy
            metrics["q_mean"] = metrics["q_mean"] + torch.tensor([0.0, 1e9])
        return metrics

    monkeypatch.setattr(TD3BC, "update", member_1_runs_away)
    saves = []
    monkeypatch.setattr("spot.train.atomic_torch_save", lambda path, state: saves.append(
        state["step"]))
    result = Trainer(config(members=2, steps=600), tmp_path / "run", progress=False).fit()
    healthy, diverged = result["members"]
    assert result["status"] == "diverged" and result["steps"] == 600
    assert (healthy["diverged"], diverged["diverged"], diverged["diverged_at"]) == (
        False, True, 200)
    assert result["normalized_score"] == healthy["final_score"]
    frame = pd.read_csv(tmp_path / "run" / "metrics.csv")
    scored = frame.dropna(subset=["eval_score"]).groupby("member")["step"].max()
    assert (scored[0], scored[1]) == (600, 200)  # its last evaluation: the one it diverged at
    assert diverged["final_score"] == frame.query("member == 1 and step == 200")[
        "eval_score"].item()
    assert saves == [200, 400, 600]  # checkpoints as usual, plus none per log line after it


def test_td3_bc_actor_loss_is_the_papers():
    """lambda = alpha / mean|Q1(s, pi(s))|; loss = -lambda mean Q1 + mean (pi(s) - a)^2."""
    from baselines.td3_bc import TD3BC, TD3BCConfig

    torch.manual_seed(0)
    agent = TD3BC(TD3BCConfig(hidden=(8, 8), policy_freq=1), obs_dim=3, act_dim=2,
                  max_action=1.0)
    # Freeze both networks so the loss can be recomputed from the same parameters.
    agent.critic_optimizer.step = lambda: None
    agent.actor_optimizer.step = lambda: None
    batch = Batch(torch.randn(1, 16, 3), torch.rand(1, 16, 2) * 2 - 1, torch.randn(1, 16),
                  torch.randn(1, 16, 3), torch.ones(1, 16))
    metrics = agent.update(batch, step=0)
    pi = agent.actor(batch.observations)
    q1 = agent.critic(batch.observations, pi)[0, 0]
    expected = -2.5 / q1.abs().mean() * q1.mean() + ((pi[0] - batch.actions[0]) ** 2).mean()
    torch.testing.assert_close(metrics["actor_loss"][0], expected.detach())
    assert set(metrics) == {"critic_loss", "q_mean", "actor_loss", "bc_loss"}


def test_td3_bc_updates_actor_only_every_second_step():
    from baselines.td3_bc import TD3BC, TD3BCConfig

    agent = TD3BC(TD3BCConfig(hidden=(8, 8)), obs_dim=3, act_dim=2, max_action=1.0)
    batch = Batch(torch.randn(1, 4, 3), torch.zeros(1, 4, 2), torch.zeros(1, 4),
                  torch.randn(1, 4, 3), torch.ones(1, 4))
    assert "actor_loss" not in agent.update(batch, step=0)
    assert "actor_loss" in agent.update(batch, step=1)


def spot_config(**agent):
    train = TrainConfig(algo="spot", dataset="zoo/hopper-random", dataset_size=3000, steps=200,
                        eval_every=100, eval_episodes=2, log_every=100)
    zoo.ensure(train.dataset, train.dataset_size, progress=False)
    return resolve_config(train, {"behavior_steps": 150, "behavior_hidden": [32, 32]} | agent)


def test_spot_behaviour_model_is_cached_and_does_not_change_results(tmp_path, zoo_cache):
    from spot.behavior import behavior_cache_dir

    before = set(behavior_cache_dir().glob("*.pt")) if behavior_cache_dir().exists() else set()
    Trainer(spot_config(), tmp_path / "first", progress=False).fit()
    trained = set(behavior_cache_dir().glob("*.pt")) - before
    assert len(trained) == 1
    # A variant of the same dataset and seed reuses the model; the result is the same run's.
    Trainer(spot_config(), tmp_path / "second", progress=False).fit()
    Trainer(spot_config(variant="no_qnorm"), tmp_path / "variant", progress=False).fit()
    assert set(behavior_cache_dir().glob("*.pt")) - before == trained
    first, second = ((tmp_path / r / "metrics.csv").read_text() for r in ("first", "second"))
    assert first == second


def test_a_resumed_spot_run_takes_its_behaviour_model_from_the_checkpoint(
        tmp_path, zoo_cache, monkeypatch):
    import spot.agent

    run = tmp_path / "run"
    Trainer(spot_config(), run, progress=False).fit()
    finished = (run / "metrics.csv").read_text()
    (run / "result.json").unlink()  # as if killed after the last checkpoint

    def refit(*args, **kwargs):
        raise AssertionError("the behaviour model was fitted again")

    monkeypatch.setattr(spot.agent, "fit_on_dataset", refit)
    Trainer(spot_config(), run, progress=False).fit()
    assert (run / "metrics.csv").read_text() == finished


def test_pretrain_only_then_finetune_from_a_finished_run(tmp_path, capsys):
    common = ["--algo", "spot", "--dataset", "zoo/hopper-random", "--size", "3000",
              "--eval-episodes", "2", "--quiet", "--set", "behavior_steps=150",
              "--set", "behavior_hidden=[32,32]"]
    assert main(["train", *common, "--pretrain-only", "--out", str(tmp_path / "p")]) == 0
    assert not (tmp_path / "p" / "result.json").exists()
    out = tmp_path / "offline"
    assert main(["train", *common, "--steps", "200", "--eval-every", "100", "--out",
                 str(out)]) == 0
    capsys.readouterr()
    assert main(["finetune", "--from", str(out), "--steps", "300", "--eval-every", "150",
                 "--eval-episodes", "2", "--out", str(tmp_path / "ft"), "--quiet"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["status"] == "finished" and printed["steps"] == 300
    config = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert config["agent"]["lam_decay_steps"] == 300 and config["train"]["online"]
    assert config["train"]["buffer_capacity"] == 2999 + 300
    assert main(["finetune", "--from", str(out), "--steps", "100", "--eval-every", "100",
                 "--eval-episodes", "2", "--lam-decay-steps", "400", "--set",
                 "exploration_noise=0.2", "--out", str(tmp_path / "ft2"), "--quiet"]) == 0
    agent = json.loads((tmp_path / "ft2" / "config.json").read_text())["agent"]
    assert agent["lam_decay_steps"] == 400 and agent["exploration_noise"] == 0.2


def test_online_run_resumes_mid_episode_bit_for_bit(tmp_path):
    """SAC online: kill -9 between checkpoints, rerun, same metrics as an unbroken run."""
    script = tmp_path / "online.py"
    script.write_text(
        "import sys\n"
        "from spot.train import Trainer, TrainConfig, resolve_config\n"
        "config = resolve_config(TrainConfig(algo='sac', env='hopper', online=True, steps=1200,"
        " random_steps=300, eval_every=400, eval_episodes=2, eval_stochastic=True,"
        " checkpoint_every=300, log_every=200), {'hidden': [64, 64]})\n"
        "Trainer(config, sys.argv[1], progress=False).fit()\n")
    subprocess.run([sys.executable, str(script), str(tmp_path / "whole")], check=True)
    killed = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, str(script), str(killed)])
    deadline = time.monotonic() + 120
    while not (killed / "checkpoint.pt").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (killed / "result.json").exists(), "the run finished before it was killed"
    subprocess.run([sys.executable, str(script), str(killed)], check=True)
    assert (killed / "metrics.csv").read_text() == (tmp_path / "whole" / "metrics.csv").read_text()
    # Each sitting is on record (step 0, then the checkpoint it resumed from), in the result too.
    segments = json.loads((killed / "segments.json").read_text())
    assert [s["from_step"] for s in segments][0] == 0 and len(segments) == 2
    assert segments[1]["from_step"] % 300 == 0 and segments[1]["from_step"] > 0
    assert {"commit", "threads", "torch", "started_at"} <= set(segments[1])
    assert json.loads((killed / "result.json").read_text())["segments"] == segments
    # The run's buffer is what its actions replay into, across the kill (the zoo ships a
    # behaviour run's medium-replay as its actions).
    from spot.zoo.locomotion import replay_actions

    buffer = torch.load(killed / "checkpoint.pt", weights_only=False)["buffer"]
    rows = {key: value[0].numpy() for key, value in buffer["data"].items()}
    replayed = replay_actions("hopper", rows["actions"], progress=False)
    assert rows["terminals"].sum() > 0
    for key, value in rows.items():
        expected = value > 0.5 if key in ("terminals", "timeouts") else value
        assert np.array_equal(replayed[key], expected), key


def test_settings_added_later_keep_the_names_of_earlier_runs():
    from spot.runs import config_hash, run_hash

    current = config()
    before = {"train": {k: v for k, v in current["train"].items()
                        if k not in ("precision", "probe_size")},
              "agent": {k: v for k, v in current["agent"].items() if k != "compile_mode"}}
    assert run_hash(current) == run_hash(before) == config_hash(before)
    assert run_hash(config(precision="bf16")) != run_hash(current)
    assert run_hash(config(probe_size=100)) != run_hash(current)
    assert run_hash(config(device="cuda")) == run_hash(current)
    with pytest.raises(SpotError, match="unknown precision 'fp16'"):
        config(precision="fp16")


def test_a_bf16_run_trains_and_logs_float32_metrics_close_to_fp32(tmp_path):
    fp32 = Trainer(config(steps=200, eval_every=100), tmp_path / "fp32", progress=False).fit()
    bf16 = Trainer(config(steps=200, eval_every=100, precision="bf16"), tmp_path / "bf16",
                   progress=False).fit()
    assert bf16["status"] == "finished"
    q = {name: pd.read_csv(tmp_path / name / "metrics.csv")["q_mean"].to_numpy()
         for name in ("fp32", "bf16")}
    assert np.isfinite(q["bf16"]).all() and not np.array_equal(q["bf16"], q["fp32"])
    np.testing.assert_allclose(q["bf16"], q["fp32"], rtol=0.1, atol=0.05)
    assert fp32["members"][0]["final_score"] is not None


def test_a_probed_run_trains_as_an_unprobed_one_and_a_paused_one_as_a_whole_one(tmp_path):
    """The probe only reads the networks (Q1 and the policy on fixed dataset pairs, at every
    evaluation); a run paused at ``stop_at`` and resumed ends as one never stopped."""
    whole = Trainer(config(), tmp_path / "whole", progress=False).fit()
    probed_config = config(probe_size=500)
    paused = Trainer(probed_config, tmp_path / "probed", progress=False, stop_at=200).fit()
    assert paused == {"status": "paused", "steps": 200}
    assert not (tmp_path / "probed" / "result.json").exists()
    probed = Trainer(probed_config, tmp_path / "probed", progress=False).fit()
    assert probed["members"] == whole["members"]
    metrics = pd.read_csv(tmp_path / "probed" / "metrics.csv")
    plain = pd.read_csv(tmp_path / "whole" / "metrics.csv")
    pd.testing.assert_frame_equal(metrics[plain.columns], plain)
    evaluated = metrics[metrics["eval_score"].notna()]
    assert len(evaluated) == 2 and evaluated["probe_q"].notna().all()
    assert (evaluated["probe_action_mse"] > 0).all()
    assert metrics.loc[metrics["eval_score"].isna(), "probe_q"].isna().all()
    with pytest.raises(SpotError, match="probe_size must be"):
        config(probe_size=-1)
    with pytest.raises(SpotError, match="stop_at must be a positive multiple of log_every"):
        Trainer(probed_config, tmp_path / "other", stop_at=150)


@pytest.mark.parametrize("algo, setting, message", [
    ("spot", "lam=-0.1", "spot config: lam must be at least 0"),
    ("td3_bc", "alpha=0", "td3_bc config: alpha must be positive"),
    ("td3_bc", "batch_size=0", "td3_bc config: batch_size must be at least 1"),
    ("spot", "actor_lr=-3e-4", "spot config: actor_lr must be positive"),
    ("spot", "discount=1.5", "spot config: discount must be in [0, 1]"),
    ("sac", "critic_lr=0", "sac config: critic_lr must be positive"),
])
def test_a_setting_out_of_range_is_refused_in_one_line_before_any_work(
        tmp_path, capsys, algo, setting, message):
    out = tmp_path / "run"
    assert main(["train", "--algo", algo, "--dataset", "zoo/hopper-random", "--steps", "10",
                 "--set", setting, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("dataset, message", [
    ("zoo/hopper-mediun", "unknown zoo dataset"), ("missing.hdf5", "missing.hdf5")])
def test_a_run_that_fails_before_training_leaves_no_run_directory(
        tmp_path, capsys, dataset, message):
    out = tmp_path / "run"
    assert main(["train", "--algo", "td3_bc", "--dataset", str(tmp_path / dataset)
                 if dataset.endswith(".hdf5") else dataset, "--steps", "10", "--out", str(out),
                 "--quiet"]) != 0
    assert message in capsys.readouterr().err
    assert not out.exists()
    kept = tmp_path / "kept"  # a directory of the user's own is left, with what it held
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    assert main(["train", "--algo", "td3_bc", "--dataset", "zoo/hopper-mediun", "--steps",
                 "10", "--out", str(kept), "--quiet"]) != 0
    assert sorted(p.name for p in kept.iterdir()) == ["notes.txt"]
