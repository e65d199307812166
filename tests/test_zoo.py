"""The zoo recipe on a miniature SAC run: selection, every level, manifest, verify."""
from __future__ import annotations

import csv
import functools
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

import spot.data.zoo as files
import spot.zoo.locomotion as zoo
from spot import data
from spot.errors import RunBusy
from spot.sac import TanhGaussianActor
from spot.zoo import ensure
from spot.zoo.manifest import verify


def load(dataset_id: str, size: int, **options) -> data.Dataset:
    """Make a zoo dataset (`spot.zoo.ensure`) and read it (`spot.data.load`)."""
    ensure(dataset_id, size, progress=False)
    return data.load(dataset_id, size=size, **options)


@functools.cache
def random_run_rows() -> dict[str, np.ndarray]:
    """A behaviour run's buffer as its environment feed fills it, here with random actions."""
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30_000, 3)).astype(np.float32)
    return zoo.replay_actions("hopper", actions, progress=False)


@pytest.fixture
def behavior_run(tmp_path, monkeypatch):
    """A fake finished Hopper SAC run: snapshots, stochastic evaluations and a replay buffer."""
    monkeypatch.setenv("SPOT_ZOO_ASSETS", str(tmp_path / "assets"))
    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / "cache"))
    run = zoo.behavior_run_dir("hopper")
    (run / "snapshots").mkdir(parents=True)
    returns = {10_000: 300.0, 20_000: 1300.0, 30_000: 1500.0, 40_000: 2900.0, 50_000: 2500.0}
    with open(run / "metrics.csv", "w") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "member", "eval_return", "eval_stochastic_return",
                         "eval_stochastic_score"])
        for step, value in returns.items():
            torch.manual_seed(step)
            actor = TanhGaussianActor(1, 11, 3, 1.0)
            torch.save(actor.state_dict(), run / "snapshots" / f"step_{step:08d}.pt")
            writer.writerow([step, 0, value + 100, value, value / 32.5])
    rows = random_run_rows()
    n = len(rows["actions"])
    buffer = {"size": n, "pointer": n, "data": {
        key: torch.as_tensor(value, dtype=torch.float32)[None] for key, value in rows.items()}}
    torch.save({"buffer": buffer, "step": n, "elapsed_s": 300.0}, run / "checkpoint.pt")
    (run / "result.json").write_text("{}")
    # Re-evaluation over more episodes (rollouts of these random actors would score ~0):
    # 50k, second by its 5-episode score, is the better policy.
    reevaluated = {40_000: 2900.0, 50_000: 3100.0, 30_000: 1500.0, 20_000: 1300.0,
                   10_000: 300.0}
    monkeypatch.setattr(zoo, "snapshot_return", lambda family, path, episodes: reevaluated[
        int(path.stem.split("_")[1])])
    return run


def test_select_ships_the_first_in_band_and_the_best_reevaluated_snapshot(behavior_run):
    entry = zoo.select_policies("hopper")
    assert entry["policies"]["medium"]["step"] == 20_000
    assert entry["policies"]["expert"]["step"] == 50_000  # not 40k, the best 5-episode score
    assert entry["policies"]["expert"]["stochastic_return_reevaluated"] == 3100.0
    assert entry["expert_selection"]["verdict"] == "shipped"
    assert entry["medium_replay"]["rows"] == 20_000
    assert entry["medium_replay"]["estimated_hours"] == pytest.approx(20_000 / 100 / 3600, abs=0.01)
    assert zoo.policy_path("hopper", "medium").is_file()


def test_an_expert_below_the_expert_level_is_not_shipped(behavior_run, monkeypatch):
    monkeypatch.setattr(zoo, "snapshot_return", lambda family, path, episodes: 2500.0)
    entry = zoo.select_policies("hopper")  # 2500 is D4RL-normalised 77
    assert "expert" not in entry["policies"] and not zoo.policy_path("hopper", "expert").exists()
    assert "train-behavior hopper --steps" in entry["expert_selection"]["verdict"]


def test_a_medium_policy_shipped_from_another_run_is_kept(behavior_run):
    zoo.select_policies("hopper")
    shipped = zoo.policy_path("hopper", "medium").read_bytes()
    zoo.generate("zoo/hopper-medium-replay", progress=False)
    zoo.record("zoo/hopper-medium-replay")
    # Another run: its snapshot at the medium step differs, and it reaches the band at 30k.
    torch.manual_seed(99)
    torch.save(TanhGaussianActor(1, 11, 3, 1.0).state_dict(),
               behavior_run / "snapshots" / "step_00020000.pt")
    metrics = (behavior_run / "metrics.csv").read_text().replace(",1300.0,", ",900.0,")
    (behavior_run / "metrics.csv").write_text(metrics)
    entry = zoo.select_policies("hopper")
    assert zoo.policy_path("hopper", "medium").read_bytes() == shipped
    assert entry["policies"]["medium"]["step"] == 20_000
    assert "differs from the run that made it" in entry["policies"]["medium"]["this_run"]
    assert entry["medium_replay"]["rows"] == 30_000  # this run's own first in-band snapshot
    # the old run's medium-replay is gone from the cache and the manifest
    assert not zoo.zoo_path("zoo/hopper-medium-replay").exists()
    assert "zoo/hopper-medium-replay" not in zoo.read_manifest()["datasets"]


def test_another_runs_medium_replay_is_dropped_even_at_the_same_step(behavior_run):
    (behavior_run / "segments.json").write_text('[{"from_step": 0, "commit": "a"}]')
    zoo.select_policies("hopper")
    zoo.generate("zoo/hopper-medium-replay", progress=False)
    zoo.record("zoo/hopper-medium-replay")
    assert zoo.select_policies("hopper")["medium_replay"]["rows"] == 20_000  # same run: kept
    assert "zoo/hopper-medium-replay" in zoo.read_manifest()["datasets"]
    # A rerun with other code: in the band at 20k as well, but another snapshot there.
    (behavior_run / "segments.json").write_text('[{"from_step": 0, "commit": "b"}]')
    torch.manual_seed(99)
    torch.save(TanhGaussianActor(1, 11, 3, 1.0).state_dict(),
               behavior_run / "snapshots" / "step_00020000.pt")
    entry = zoo.select_policies("hopper")
    assert entry["earlier_runs"][0]["segments"] == [{"from_step": 0, "commit": "a"}]
    assert entry["behavior_run"]["segments"] == [{"from_step": 0, "commit": "b"}]
    assert "differs from the run that made it" in entry["policies"]["medium"]["this_run"]
    assert entry["medium_replay"]["rows"] == 20_000
    assert entry["medium_replay"]["snapshot_sha256"] == zoo.file_sha(
        behavior_run / "snapshots" / "step_00020000.pt")
    assert not zoo.zoo_path("zoo/hopper-medium-replay").exists()
    assert "zoo/hopper-medium-replay" not in zoo.read_manifest()["datasets"]
    assert "actions" not in entry["medium_replay"]  # its actions were the other run's
    assert not zoo.action_log_path("hopper").exists()


def test_medium_replay_ships_as_actions_that_replay_into_the_file(behavior_run):
    """Recorded, medium-replay needs no SAC run: its shipped actions, replayed through the
    run's environment feed, give the same file (bit for bit) where the run is absent."""
    import shutil

    zoo.select_policies("hopper")
    path = zoo.generate("zoo/hopper-medium-replay", progress=False)  # from the run's buffer
    zoo.record("zoo/hopper-medium-replay")
    recorded = zoo.read_manifest()["datasets"]["zoo/hopper-medium-replay"]["checksum"]
    actions = zoo.read_manifest()["envs"]["hopper"]["medium_replay"]["actions"]
    assert actions["rows"] == 20_000 and zoo.action_log_path("hopper").is_file()
    assert zoo.select_policies("hopper")["medium_replay"]["actions"] == actions  # same run: kept
    shutil.rmtree(behavior_run)  # a fresh machine: no SAC run, no cached file
    path.unlink()
    assert zoo.unavailable("zoo/hopper-medium-replay") is None
    zoo.generate("zoo/hopper-medium-replay", progress=False)
    assert files.content_checksum(path) == recorded and verify() == []
    tail = zoo.generate("zoo/hopper-medium-replay", size=1500, progress=False)
    with h5py.File(tail) as small, h5py.File(path) as full:
        assert np.array_equal(small["observations"][()], full["observations"][-1500:])
    # A file its actions do not replay into is not shipped; a changed log is caught.
    with h5py.File(path, "r+") as handle:
        handle["next_observations"][5, 0] += 1.0
    with pytest.raises(zoo.DatasetError, match="does not give its next_observations"):
        zoo.record("zoo/hopper-medium-replay")
    with open(zoo.action_log_path("hopper"), "ab") as handle:
        handle.write(b"\0")
    assert any(p.startswith("hopper medium-replay actions:") for p in verify())
    with pytest.raises(zoo.DatasetError, match="another sha256"):
        zoo.generate("zoo/hopper-medium-replay", size=100, progress=False)


def test_a_shipped_expert_is_kept(behavior_run, monkeypatch):
    zoo.select_policies("hopper")
    monkeypatch.setattr(zoo, "snapshot_return", lambda *args: pytest.fail("re-evaluated"))
    entry = zoo.select_policies("hopper")
    assert entry["policies"]["expert"]["step"] == 50_000 and "kept" in entry["policies"]["expert"]


def test_a_saved_buffer_loads_into_a_larger_one_and_appends_after_its_rows():
    """An extended run: the finished run's buffer was full (its ring position back at 0)."""
    from spot.online import ReplayBuffer

    small = ReplayBuffer(1, 4, 2, 1, torch.device("cpu"))
    for i in range(4):
        small.add(observations=torch.full((1, 2), float(i)), actions=torch.zeros(1, 1),
                  rewards=torch.zeros(1), next_observations=torch.zeros(1, 2),
                  terminals=torch.zeros(1), timeouts=torch.zeros(1))
    assert small.pointer == 0
    large = ReplayBuffer(1, 6, 2, 1, torch.device("cpu"))
    large.load_state_dict(small.state_dict())
    large.add(observations=torch.full((1, 2), 9.0), actions=torch.zeros(1, 1),
              rewards=torch.zeros(1), next_observations=torch.zeros(1, 2),
              terminals=torch.zeros(1), timeouts=torch.zeros(1))
    assert large.data["observations"][0, :, 0].tolist() == [0, 1, 2, 3, 9, 0]
    assert large.size == 5


def test_a_behaviour_run_is_extended_not_restarted(behavior_run, monkeypatch):
    import fcntl
    import json

    from spot import train
    from spot.runs import RunDir, run_hash

    old = zoo.behavior_run_config("hopper", 60_000)
    del old["train"]["precision"]  # recorded before the setting existed (its hash is the same)
    (behavior_run / "config.json").write_text(json.dumps({"hash": run_hash(old), **old}))
    state = torch.load(behavior_run / "checkpoint.pt", weights_only=False)
    torch.save(state | {"hash": run_hash(old)}, behavior_run / "checkpoint.pt")
    trained = []
    monkeypatch.setattr(train, "Trainer", lambda config, path, progress, **_: type(
        "T", (), {"fit": lambda self: trained.append(config) or {}})())
    zoo.train_behavior("hopper", progress=False)  # no --steps: the recorded budget
    assert trained[-1]["train"]["steps"] == 60_000 and RunDir(behavior_run).result() == {}
    zoo.train_behavior("hopper", steps=90_000, progress=False)
    new = json.loads((behavior_run / "config.json").read_text())
    assert new["train"]["steps"] == new["train"]["buffer_capacity"] == 90_000
    assert torch.load(behavior_run / "checkpoint.pt", weights_only=False)["hash"] == new["hash"]
    assert not (behavior_run / "result.json").exists()
    assert json.loads(json.dumps(trained[-1])) == {k: v for k, v in new.items() if k != "hash"}
    with pytest.raises(zoo.DatasetError, match="extended, not shortened"):
        zoo.train_behavior("hopper", steps=70_000, progress=False)
    with open(behavior_run / "train.lock", "a") as other:  # another process training it
        fcntl.flock(other.fileno(), fcntl.LOCK_EX)
        with pytest.raises(RunBusy, match="being trained by another process"):
            zoo.train_behavior("hopper", progress=False)


def test_expert_waits_for_the_finished_run(behavior_run):
    (behavior_run / "result.json").unlink()
    entry = zoo.select_policies("hopper")
    assert set(entry["policies"]) == {"medium"}
    entry = zoo.select_policies("hopper", expert_now=True)  # reached the expert level early
    assert entry["policies"]["expert"]["step"] == 50_000


def test_every_level_generates_in_d4rl_layout(behavior_run):
    zoo.select_policies("hopper")
    for level in ("medium", "expert", "medium-expert", "medium-replay"):
        dataset = load(f"zoo/hopper-{level}", size=1500)
        assert dataset.source == "zoo", level
    with h5py.File(zoo.zoo_path("zoo/hopper-medium", 1500)) as handle:
        assert handle["metadata/behavior_step"][()] == 20_000
        log_probs = handle["infos/action_log_probs"][()]
        assert len(handle["observations"]) == 1500 and np.isfinite(log_probs).all()
    with h5py.File(zoo.zoo_path("zoo/hopper-medium-expert", 1500)) as handle:
        cut = handle["metadata/medium_rows"][()]
        rows = len(handle["observations"])
        assert len(handle["infos/qpos"]) == rows  # D4RL's stitch keeps the infos
        assert handle["metadata/expert_behavior_step"][()] == 50_000
        assert (handle["metadata/medium_seed"][()], handle["metadata/expert_seed"][()]) == (1, 2)
    with h5py.File(zoo.zoo_path("zoo/hopper-medium-replay", 1500)) as handle:
        assert handle["metadata/seed"][()] == zoo.BEHAVIOR_SEED  # the SAC run's own
    assert 0 < cut <= 1500 and rows == min(3000, cut + 1500)
    replay = load("zoo/hopper-medium-replay", size=1500, view="transitions")
    expected = random_run_rows()["terminals"][18_500:20_000]  # the buffer's rows before 20k
    assert len(replay) == 1500 and replay.terminals.sum() == expected.sum() > 0


def test_collection_is_bit_for_bit_reproducible_and_verified(behavior_run):
    zoo.select_policies("hopper")
    path = zoo.generate("zoo/hopper-expert", size=800, progress=False)
    first = files.content_checksum(path)
    zoo.generate("zoo/hopper-expert", size=800, progress=False)
    assert files.content_checksum(path) == first


def test_the_collecting_policy_is_the_snapshots_network(behavior_run):
    zoo.select_policies("hopper")
    policy = zoo.SnapshotPolicy(zoo.policy_path("hopper", "medium"), "hopper")
    observations = np.random.default_rng(0).normal(size=(50, 11))
    with torch.no_grad():
        mean, log_std = policy.actor(torch.as_tensor(observations[None]))
    mean, log_std = mean[0].numpy(), log_std[0].numpy()
    actions, log_probs = zip(*(policy(obs, np.random.default_rng(i))
                               for i, obs in enumerate(observations)), strict=True)
    noise = np.stack([np.random.default_rng(i).standard_normal(3) for i in range(50)])
    u = mean + np.exp(log_std) * noise
    np.testing.assert_allclose(np.stack(actions), np.tanh(u), rtol=1e-6, atol=1e-7)
    expected = (np.sum(-0.5 * noise**2 - log_std - 0.5 * np.log(2 * np.pi), axis=1)
                - np.sum(2 * (np.log(2) - u - np.logaddexp(0, -2 * u)), axis=1))
    np.testing.assert_allclose(log_probs, expected, rtol=1e-9)
    outputs = np.stack([policy.network(obs) for obs in observations])
    np.testing.assert_allclose(outputs, np.concatenate([mean, log_std], axis=1), rtol=1e-9,
                               atol=1e-12)


# Another CPU kind, as far as one machine can play it: MKL's branch for any x86 CPU, torch's
# kernels without AVX2 or AVX-512, numpy's without any of the extensions it dispatches to.
OTHER_KERNELS = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "default",
                 "NPY_DISABLE_CPU_FEATURES": " ".join(np._core._multiarray_umath.__cpu_dispatch__)}
COLLECT = """
import hashlib, sys
import numpy as np
import gymnasium as gym
import spot.zoo.collect as zoo
policy = zoo.SnapshotPolicy(sys.argv[1], "hopper")
outputs = [policy.network(obs) for obs in np.random.default_rng(0).normal(size=(200, 11))]
rows = zoo.rollout(gym.make("Hopper-v5"), policy, 300, seed=1, progress=False)
digest = hashlib.sha256(np.stack(outputs).tobytes())
for key in sorted(rows):
    digest.update(rows[key].tobytes())
print(digest.hexdigest())
"""


def test_collection_does_not_depend_on_the_cpus_kernels(behavior_run):
    """The policy's float64 outputs, to the last bit, and so the rollout's rows, are the same
    whichever kernels torch, MKL and numpy pick for this CPU (the torch network's are not:
    MKL's compatible branch moves them by about 1e-12 here)."""
    zoo.select_policies("hopper")
    command = [sys.executable, "-c", COLLECT, str(zoo.policy_path("hopper", "medium"))]
    digests = {subprocess.run(command, env=os.environ | kernels, check=True, text=True,
                              capture_output=True).stdout
               for kernels in ({}, OTHER_KERNELS)}
    assert len(digests) == 1


def test_verify_catches_a_changed_file(behavior_run, monkeypatch, capsys):
    from spot.cli import main

    assert main(["datasets", "verify"]) == 1  # nothing cached: nothing verified is no pass
    assert "no manifest dataset is in the cache" in capsys.readouterr().err
    monkeypatch.setattr(files, "FULL_SIZE", 700)
    zoo.select_policies("hopper")
    zoo.generate("zoo/hopper-random", progress=False)
    zoo.record("zoo/hopper-random")
    assert verify() == []
    assert main(["datasets", "verify"]) == 0
    with h5py.File(zoo.zoo_path("zoo/hopper-random"), "r+") as handle:
        reward = handle["rewards"][0]
        handle["rewards"][0] = reward + 1.0
    problems = verify()
    assert any("checksum" in p for p in problems) and any("return_mean" in p for p in problems)
    with h5py.File(zoo.zoo_path("zoo/hopper-random"), "r+") as handle:
        handle["rewards"][0] = reward  # back, and a last-digit change no statistic sees
        handle["infos/qpos"][0, 0] = np.nextafter(handle["infos/qpos"][0, 0], np.inf)
    [problem] = verify()
    assert "statistics agree to 1e-5" in problem and "rounded differently" in problem
    assert zoo.read_manifest()["datasets"]["zoo/hopper-random"]["made_on"]["cpu_capability"]
    with open(zoo.policy_path("hopper", "medium"), "ab") as handle:  # a shipped policy too
        handle.write(b"\0")
    assert any(p.startswith("hopper medium policy:") for p in verify())


def test_generating_on_first_use_leaves_the_callers_random_state_alone(behavior_run):
    """A run must start the same whether its dataset was cached or generated on first use."""
    zoo.select_policies("hopper")
    torch.manual_seed(3)
    expected = torch.rand(4)
    torch.manual_seed(3)
    zoo.generate("zoo/hopper-medium", size=300, progress=False)
    assert torch.equal(torch.rand(4), expected)



def test_the_card_checks_each_level_against_its_target(behavior_run, monkeypatch):
    import shutil

    from spot.paths import REPRODUCTIONS
    from spot.zoo.card import card_markdown

    files.assets_dir().mkdir(parents=True, exist_ok=True)
    shutil.copy(REPRODUCTIONS / "zoo" / "d4rl_v2_reference.csv", files.assets_dir())
    monkeypatch.setattr(files, "FULL_SIZE", 700)
    zoo.select_policies("hopper")
    for level in ("medium", "medium-replay"):
        zoo.generate(f"zoo/hopper-{level}", progress=False)
        zoo.record(f"zoo/hopper-{level}")
    rows = {line.split("|")[1].strip(): line for line in card_markdown().splitlines()
            if line.startswith("| zoo/")}
    # The fixture's snapshots are untrained actors: far below the medium band.
    assert "outside band (return 1,200–1,800)" in rows["zoo/hopper-medium"]
    replay = zoo.read_manifest()["datasets"]["zoo/hopper-medium-replay"]["normalized_score"]
    assert f"{replay - 15:+.1f} against D4RL's ≈15" in rows["zoo/hopper-medium-replay"]
    assert "hopper at step 20,000" in card_markdown()  # where its buffer became medium-replay


def test_a_variant_collects_with_the_policys_std_scaled(behavior_run):
    zoo.select_policies("hopper")
    recipe = load("zoo/hopper-medium", size=1500)
    wider = load("zoo/hopper-medium-std2", size=1500)
    assert wider.name == "zoo/hopper-medium-std2" and wider.source == "zoo"
    assert zoo.zoo_path("zoo/hopper-medium-std2", 1500).name == "hopper-medium-std2-1500.hdf5"
    with h5py.File(zoo.zoo_path("zoo/hopper-medium-std2", 1500)) as handle:
        assert handle["metadata/std_scale"][()] == 2.0
        assert "std multiplied by 2" in handle["metadata/recipe"][()].decode()
    # The same first state (same seeds), another action; a wider Gaussian saturates the tanh
    # more often.
    np.testing.assert_array_equal(recipe.observations[0], wider.observations[0])
    assert not np.array_equal(recipe.actions[0], wider.actions[0])
    assert (np.abs(wider.actions) > 0.99).mean() > (np.abs(recipe.actions) > 0.99).mean()
    with pytest.raises(zoo.DatasetError, match="unknown zoo dataset"):
        zoo.zoo_path("zoo/hopper-random-std2")


def test_a_variant_from_another_sac_run_takes_that_runs_first_medium_snapshot(behavior_run):
    import shutil

    zoo.select_policies("hopper")  # the recipe's medium: the run's 20k snapshot
    other = zoo.behavior_run_dir("hopper", seed=1)
    assert other.name == "hopper-s1"
    shutil.copytree(behavior_run, other)
    with open(other / "metrics.csv", "w") as handle:  # run 1 reaches the band at 40k
        writer = csv.writer(handle)
        writer.writerow(["step", "member", "eval_return", "eval_stochastic_return"])
        for step, value in {10_000: 200.0, 20_000: 900.0, 30_000: 1100.0, 40_000: 1400.0,
                            50_000: 2500.0}.items():
            writer.writerow([step, 0, value, value])
    assert zoo.unavailable("zoo/hopper-medium-sac1", 1500) is None
    recipe = load("zoo/hopper-medium", size=1500)
    variant = load("zoo/hopper-medium-sac1", size=1500)
    assert zoo.zoo_path("zoo/hopper-medium-sac1", 1500).name == "hopper-medium-sac1-1500.hdf5"
    with h5py.File(zoo.zoo_path("zoo/hopper-medium-sac1", 1500)) as handle:
        assert handle["metadata/sac_seed"][()] == 1
        assert handle["metadata/behavior_step"][()] == 40_000
        assert "SAC run 1" in handle["metadata/recipe"][()].decode()
    np.testing.assert_array_equal(recipe.observations[0], variant.observations[0])  # same seeds
    assert not np.array_equal(recipe.actions, variant.actions)  # another policy
    assert "zoo/hopper-medium-sac1" not in zoo.read_manifest().get("datasets", {})
    # what cannot be made says why, in one line
    assert "--seed 2" in zoo.unavailable("zoo/hopper-medium-sac2")
    for bad, message in (("zoo/hopper-expert-sac1", "medium variant only"),
                         ("zoo/hopper-medium-sac0", "the recipe's own SAC run")):
        with pytest.raises(zoo.DatasetError, match=message):
            zoo.zoo_path(bad)


@pytest.mark.parametrize("variant", ["zoo/hopper-medium-std1.5", "zoo/hopper-medium-sac1"])
def test_record_refuses_a_variant(variant, capsys):
    from spot.cli import main

    assert main(["datasets", "generate", variant, "--record", "--quiet"]) == 2
    assert "a variant is not the zoo's recipe" in capsys.readouterr().err



def imported_modules(path) -> set[str]:
    """Every module an import statement of ``path`` names, at the top or inside a function."""
    import ast

    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
    return names


def test_imports_run_down_only_data_below_the_trainer_below_generation():
    """`spot.data` reads datasets and imports nothing above it; the trainer reads them and
    never imports the generation package, which imports the trainer to train its SAC runs.
    Imports inside functions count: they hid the cycle this layering removed."""
    from pathlib import Path

    import spot

    root = Path(spot.__file__).parent
    above_data = ("spot.zoo", "spot.train", "spot.sac", "spot.online", "spot.evaluate",
                  "spot.runs", "spot.agent", "spot.behavior")

    def upward(path, above):
        return sorted(m for m in imported_modules(path)
                      if any(m == a or m.startswith(f"{a}.") for a in above))

    for path in sorted((root / "data").glob("*.py")):
        assert upward(path, above_data) == [], path.name
    assert upward(root / "train.py", ("spot.zoo",)) == []
    assert "spot.train" in upward(root / "zoo" / "locomotion.py", ("spot.train",))
