"""Loaders: D4RL's qlearning_dataset semantics exactly, Minari, names, scores, bad files."""
from __future__ import annotations

import h5py
import numpy as np
import pytest
from conftest import episodes_to_rows, minari_episode, write_d4rl_file, write_minari_dir

from spot import data
from spot.cli import main
from spot.errors import DatasetError


def reference_qlearning_dataset(dataset, max_episode_steps=1000):
    """D4RL's qlearning_dataset(env, terminate_on_end=False) as D4RL writes it: a row loop."""
    n = dataset["rewards"].shape[0]
    out = {k: [] for k in ("observations", "actions", "next_observations", "rewards",
                           "terminals")}
    use_timeouts = "timeouts" in dataset
    episode_step = 0
    for i in range(n - 1):
        done = bool(dataset["terminals"][i])
        final = dataset["timeouts"][i] if use_timeouts else episode_step == max_episode_steps - 1
        if final:
            episode_step = 0
            continue
        if done or final:
            episode_step = 0
        out["observations"].append(dataset["observations"][i])
        out["next_observations"].append(dataset["observations"][i + 1])
        out["actions"].append(dataset["actions"][i])
        out["rewards"].append(dataset["rewards"][i])
        out["terminals"].append(done)
        episode_step += 1
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture
def d4rl_rows():
    return episodes_to_rows([30, 1000, 12, 1000, 7], ["terminal", "timeout", "terminal",
                                                      "timeout", "cut"])


def test_qlearning_view_matches_d4rl(tmp_path, d4rl_rows):
    path = write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows)
    dataset = data.load(str(path))
    expected = reference_qlearning_dataset(d4rl_rows)
    assert len(dataset) == len(d4rl_rows["rewards"]) - 1 - 2  # last row and two timeouts
    for key, value in expected.items():
        np.testing.assert_array_equal(getattr(dataset, key), value.astype(np.float32))
        assert getattr(dataset, key).dtype == np.float32
    assert dataset.timeouts.sum() == 0
    assert dataset.source == "d4rl" and dataset.name == "hopper-medium-v2"
    assert dataset.env_name == "Hopper-v5"


def test_qlearning_view_without_timeouts_uses_d4rl_step_counter(tmp_path):
    rows = episodes_to_rows([20, 2500], ["terminal", "cut"])
    path = write_d4rl_file(tmp_path / "hopper_random-v0.hdf5", rows, drop=("timeouts",))
    del rows["timeouts"]
    dataset = data.load(str(path))
    expected = reference_qlearning_dataset(rows)
    np.testing.assert_array_equal(dataset.observations, expected["observations"])
    np.testing.assert_array_equal(dataset.terminals, expected["terminals"].astype(np.float32))
    # D4RL restarts its counter at 1 after a terminal: the 1000-step cut lands one row early.
    assert len(dataset) == len(rows["rewards"]) - 1 - 2


def test_transitions_view_keeps_rows_and_truncations(tmp_path, d4rl_rows):
    path = write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows)
    dataset = data.load(str(path), view="transitions")
    assert len(dataset) == len(d4rl_rows["rewards"])
    np.testing.assert_array_equal(dataset.next_observations, d4rl_rows["next_observations"])
    np.testing.assert_array_equal(dataset.timeouts, d4rl_rows["timeouts"].astype(np.float32))
    np.testing.assert_array_equal(dataset.terminals, d4rl_rows["terminals"].astype(np.float32))


def test_episode_returns_count_complete_episodes_only(tmp_path, d4rl_rows):
    dataset = data.load(str(write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows)))
    rewards = d4rl_rows["rewards"].astype(np.float64)
    bounds = np.cumsum([0, 30, 1000, 12, 1000])
    expected = [rewards[a:b].sum() for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    np.testing.assert_allclose(dataset.episode_returns, expected)


def test_d4rl_name_is_looked_up_in_dataset_dir(tmp_path, monkeypatch, d4rl_rows):
    write_d4rl_file(tmp_path / "hopper_medium_replay-v2.hdf5", d4rl_rows)
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path))
    dataset = data.load("hopper-medium-replay-v2")
    assert dataset.path == str(tmp_path / "hopper_medium_replay-v2.hdf5")
    assert (dataset.ref_min_score, dataset.ref_max_score) == (-20.272305, 3234.3)


def test_missing_d4rl_file_and_unknown_name(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path))
    with pytest.raises(DatasetError, match="walker2d_medium-v2.hdf5 not found"):
        data.load("walker2d-medium-v2")
    with pytest.raises(DatasetError, match="unknown dataset 'no-such-thing'"):
        data.load("no-such-thing")


def test_minari_layout(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    episodes = [minari_episode(15, True, rng), minari_episode(1000, False, rng),
                minari_episode(9, True, rng)]
    directory = write_minari_dir(tmp_path / "mujoco" / "hopper" / "test-v0", episodes)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    by_id = data.load("minari:mujoco/hopper/test-v0", view="transitions")
    by_path = data.load(str(directory), view="transitions")
    np.testing.assert_array_equal(by_id.observations, by_path.observations)
    assert by_id.source == "minari" and by_id.env_name == "Hopper-v5"
    assert len(by_id) == 15 + 1000 + 9
    np.testing.assert_array_equal(by_id.observations[:15], episodes[0]["observations"][:-1])
    np.testing.assert_array_equal(by_id.next_observations[:15], episodes[0]["observations"][1:])
    assert by_id.terminals[14] == 1 and by_id.timeouts[14] == 0
    assert by_id.terminals[1014] == 0 and by_id.timeouts[1014] == 1
    np.testing.assert_allclose(by_id.episode_returns,
                               [e["rewards"].astype(np.float64).sum() for e in episodes])
    qlearning = data.load(str(directory))
    assert len(qlearning) == len(by_id) - 2  # the timeout row and the last row
    assert by_id.ref_max_score == 3234.3 and by_id.metadata["ref_source"] == "d4rl"


def test_normalized_score_uses_d4rl_references(tmp_path, d4rl_rows):
    dataset = data.load(str(write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows)))
    np.testing.assert_allclose(data.normalized_score(dataset, [-20.272305, 3234.3, 1607.0]),
                               [0.0, 100.0, 100 * (1607.0 + 20.272305) / (3234.3 + 20.272305)])


MALFORMED = {
    "missing key": (dict(drop=("rewards",)), "missing required key 'rewards'"),
    "nan": (dict(override={"observations": np.full((2049, 11), np.nan, np.float32)}),
            "key 'observations' has a non-finite value at row 0"),
    "wrong length": (dict(override={"actions": np.zeros((100, 3), np.float32)}),
                     "key 'actions' has 100 rows, 'observations' has 2049"),
    "wrong dtype": (dict(override={"rewards": np.array([b"x"] * 2049)}),
                    "key 'rewards' has dtype"),
    "outside action space": (dict(override={"actions": np.full((2049, 3), 1.5, np.float32)}),
                             "key 'actions' has value 1.5 at row 0, outside the action space"),
    "bad flag": (dict(override={"terminals": np.full(2049, 2.0, np.float32)}),
                 "key 'terminals' has value 2.0 at row 0"),
    "wrong obs dim": (dict(override={"observations": np.zeros((2049, 5), np.float32),
                                     "next_observations": np.zeros((2049, 5), np.float32)}),
                      "key 'observations' has 5 columns, the environment expects 11"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_files_are_rejected_with_one_line(tmp_path, d4rl_rows, capsys, case):
    kwargs, message = MALFORMED[case]
    path = write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows, **kwargs)
    with pytest.raises(DatasetError) as error:
        data.load(str(path))
    assert str(path) in str(error.value) and message in str(error.value)
    assert main(["datasets", "info", str(path)]) == 2
    stderr = capsys.readouterr().err
    assert stderr.count("\n") == 1 and message in stderr and "Traceback" not in stderr


def test_not_an_hdf5_file(tmp_path, capsys):
    path = tmp_path / "hopper_medium-v2.hdf5"
    path.write_text("this is not HDF5")
    assert main(["datasets", "info", str(path)]) == 2
    assert "not a readable HDF5 file" in capsys.readouterr().err


def test_float_flags_are_accepted(tmp_path, d4rl_rows):
    """AntMaze relabelling wrote terminals as float 0/1; they must load like bools."""
    rows = dict(d4rl_rows, terminals=d4rl_rows["terminals"].astype(np.float32)[:, None])
    dataset = data.load(str(write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", rows)))
    reference = data.load(str(write_d4rl_file(tmp_path / "hopper_expert-v2.hdf5", d4rl_rows)))
    np.testing.assert_array_equal(dataset.terminals, reference.terminals)


def test_zoo_random_is_d4rl_layout_and_reproducible(zoo_cache):
    from spot.data.zoo import generate, zoo_path

    dataset = data.load("zoo/hopper-random", size=3000, progress=False)
    path = zoo_path("zoo/hopper-random", 3000)
    assert path.parent.parent == zoo_cache
    with h5py.File(path) as handle:
        for key in ("observations", "next_observations", "actions", "rewards", "terminals",
                    "timeouts", "infos/qpos", "infos/qvel", "infos/action_log_probs"):
            assert len(handle[key]) == 3000, key
        assert handle["metadata/source"][()] == b"zoo"
        first = handle["observations"][()]
        terminals, timeouts = handle["terminals"][()], handle["timeouts"][()]
    assert not (terminals & timeouts).any()
    assert dataset.source == "zoo" and "D4RL" not in dataset.describe_source().split("(")[0]
    generate("zoo/hopper-random", 3000, progress=False)
    with h5py.File(path) as handle:
        np.testing.assert_array_equal(handle["observations"][()], first)


def test_zoo_unknown_id_and_missing_policy(tmp_path, monkeypatch):
    import spot.data.zoo as zoo

    monkeypatch.setattr(zoo, "ASSETS", tmp_path)
    monkeypatch.setattr(zoo, "MANIFEST", tmp_path / "manifest.json")
    with pytest.raises(DatasetError, match="unknown zoo dataset"):
        data.load("zoo/pendulum-random")
    with pytest.raises(DatasetError, match="no shipped medium policy for hopper"):
        data.load("zoo/hopper-medium", size=100)


def test_datasets_info_reports_returns(capsys):
    assert main(["datasets", "info", "zoo/hopper-random", "--size", "3000", "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["rows"] == 3000 and info["episodes"] > 10
    assert info["source"] == "zoo (gymnasium v5, D4RL recipe)"
    assert -5 < info["normalized_score"] < 10  # a random Hopper policy scores about 1
