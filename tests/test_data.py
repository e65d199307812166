"""Loaders: D4RL's qlearning_dataset semantics exactly, Minari, names, scores, bad files."""
from __future__ import annotations

import json
from pathlib import Path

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


def test_an_unflagged_episode_end_ends_the_episode_but_not_in_qlearning(tmp_path, capsys):
    """A replay file's episode end with no flag (next observation is not the next row's)."""
    rows = episodes_to_rows([20, 30, 40], ["timeout", "timeout", "timeout"])
    rows["timeouts"][19] = False  # the first end, unmarked; its next observation is still its own
    path = write_d4rl_file(tmp_path / "hopper-medium-replay-v2.hdf5", rows)
    dataset = data.load(str(path), view="transitions")
    assert dataset.metadata["unflagged_ends"] == 1 and dataset.timeouts[19] == 1
    np.testing.assert_allclose(dataset.episode_returns,
                               [rows["rewards"][a:b].sum() for a, b in ((0, 20), (20, 50),
                                                                         (50, 90))], rtol=1e-5)
    qlearning = data.load(str(path))  # D4RL's qlearning_dataset joins them, and so does this view
    assert len(qlearning) == 90 - 2 and qlearning.metadata["unflagged_ends"] == 1
    np.testing.assert_array_equal(qlearning.next_observations[19], rows["observations"][20])
    assert main(["datasets", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["unflagged_ends"] == 1 and info["episodes"] == 3
    # Training on the qlearning view says so, and what keeps the episodes apart.
    assert main(["train", "--algo", "td3_bc", "--dataset", str(path), "--steps", "10",
                 "--eval-every", "10", "--eval-episodes", "1", "--quiet", "--out",
                 str(tmp_path / "run")]) == 0
    assert "1 row ends an episode without a terminal or timeout" in capsys.readouterr().err


def test_several_views_of_a_file_read_it_once(tmp_path, monkeypatch):
    rows = episodes_to_rows([20, 30], ["timeout", "terminal"])
    path = write_d4rl_file(tmp_path / "hopper-medium-v2.hdf5", rows)
    reads, read = [], data.read_d4rl_hdf5
    monkeypatch.setattr(data, "read_d4rl_hdf5", lambda p: reads.append(p) or read(p))
    views = data.load_views(str(path))
    assert len(reads) == 1 and set(views) == set(data.VIEWS)
    for view, dataset in views.items():
        alone = data.load(str(path), view=view)
        assert dataset.view == view and len(dataset) == len(alone)
        np.testing.assert_array_equal(dataset.next_observations, alone.next_observations)
        np.testing.assert_array_equal(dataset.timeouts, alone.timeouts)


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
    # A file saved under the id itself, as mirrors and CORL name them, is found too.
    write_d4rl_file(tmp_path / "hopper-medium-v2.hdf5", d4rl_rows)
    assert data.load("hopper-medium-v2").path == str(tmp_path / "hopper-medium-v2.hdf5")


def test_missing_d4rl_file_and_unknown_name(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    with pytest.raises(DatasetError,
                       match=r"walker2d_medium-v2.hdf5 \(or walker2d-medium-v2.hdf5\) not found"):
        data.load("walker2d-medium-v2")
    with pytest.raises(DatasetError, match="unknown dataset 'no-such-thing'"):
        data.load("no-such-thing")
    with pytest.raises(DatasetError, match=r"did you mean hopper-medium-v2\?"):
        data.load("hopper-medum-v2")
    # A Minari id without its prefix that is not here is told where it was looked for, not
    # offered the nearest D4RL name
    for minari_id in ("mujoco/hopper/medium-v0", "D4RL/antmaze/umaze-v1"):
        with pytest.raises(DatasetError, match=rf"no Minari dataset minari:{minari_id} under "):
            data.load(minari_id)
    # one with a single namespace is no path either: it is offered as a minari: id
    with pytest.raises(DatasetError, match=r"no such file or directory \(as a Minari id: "
                                           r"minari:door/expert-v2\)"):
        data.load("door/expert-v2")


def test_minari_layout(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    episodes = [minari_episode(15, True, rng), minari_episode(1000, False, rng),
                minari_episode(9, True, rng)]
    directory = write_minari_dir(tmp_path / "mujoco" / "hopper" / "test-v0", episodes)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    by_id = data.load("minari:mujoco/hopper/test-v0", view="transitions")
    by_path = data.load(str(directory), view="transitions")
    without_prefix = data.load("mujoco/hopper/test-v0", view="transitions")
    assert without_prefix.name == by_id.name == "minari:mujoco/hopper/test-v0"
    np.testing.assert_array_equal(without_prefix.actions, by_id.actions)
    # and gets the same per-dataset defaults as with it
    assert data.dataset_row("mujoco/hopper/test-v0") == "mujoco-hopper-test"
    assert data.dataset_row("D4RL/antmaze/umaze-v1") == "antmaze-umaze"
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
    assert "scored with D4RL's reference returns" in by_id.describe_source()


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
    "no transitions": (dict(override={"timeouts": np.ones(2049, bool)}),
                       "no transitions in its qlearning view"),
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


def test_a_damaged_array_no_view_reads_stops_a_run_before_it_trains(tmp_path, d4rl_rows,
                                                                    capsys):
    """The run's checksum reads every array (infos/qpos too): a damaged one is a one-line
    error at the start of ``spot train``, not a traceback after its last step."""
    path = write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows, drop=("infos/qpos",))
    n = len(d4rl_rows["rewards"])
    with h5py.File(path, "a") as handle:
        handle.create_dataset("infos/qpos", data=np.random.default_rng(0).normal(size=(n, 6)),
                              compression="gzip", chunks=(512, 6))
        chunk = handle["infos/qpos"].id.get_chunk_info(1)
    raw = bytearray(path.read_bytes())
    raw[chunk.byte_offset + 10: chunk.byte_offset + 40] = bytes(30)
    path.write_bytes(bytes(raw))
    dataset = data.load(str(path))  # the views never read infos/qpos
    with pytest.raises(DatasetError, match="key 'infos/qpos' cannot be read"):
        data.data_checksum(dataset)
    out = tmp_path / "run"
    assert main(["train", "--algo", "td3_bc", "--dataset", str(path), "--steps", "10",
                 "--quiet", "--out", str(out)]) == 2
    stderr = capsys.readouterr().err
    error_lines = [line for line in stderr.splitlines() if line.startswith("spot: error:")]
    assert len(error_lines) == 1 and "key 'infos/qpos' cannot be read" in error_lines[0]
    assert "Traceback" not in stderr
    assert not (out / "checkpoint.pt").exists() and not (out / "metrics.csv").exists()


def test_a_run_does_not_resume_on_a_file_changed_since_it_started(tmp_path, d4rl_rows,
                                                                  capsys):
    """The config names the file, the checkpoint its checksum: a file replaced between two
    sittings stops the resume with one line instead of training the rest on other data."""
    path = write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows)
    out = tmp_path / "run"
    train = ["train", "--algo", "td3_bc", "--dataset", str(path), "--steps", "20",
             "--eval-every", "10", "--log-every", "10", "--eval-episodes", "1", "--quiet",
             "--out", str(out)]
    assert main(train) == 0
    (out / "result.json").unlink()  # as if killed after the last checkpoint
    assert main(train) == 0  # the same file resumes
    (out / "result.json").unlink()
    rows = dict(d4rl_rows, rewards=d4rl_rows["rewards"] + 1)
    write_d4rl_file(path, rows)
    capsys.readouterr()
    assert main(train) == 2
    stderr = capsys.readouterr().err
    assert f"{path}: not the file {out} started on (checksum " in stderr
    assert "Traceback" not in stderr and not (out / "result.json").exists()


def test_float_flags_are_accepted(tmp_path, d4rl_rows):
    """AntMaze relabelling wrote terminals as float 0/1; they must load like bools."""
    rows = dict(d4rl_rows, terminals=d4rl_rows["terminals"].astype(np.float32)[:, None])
    dataset = data.load(str(write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", rows)))
    reference = data.load(str(write_d4rl_file(tmp_path / "hopper_expert-v2.hdf5", d4rl_rows)))
    np.testing.assert_array_equal(dataset.terminals, reference.terminals)


def test_zoo_random_is_d4rl_layout_and_reproducible(zoo_cache):
    from spot.data.zoo import zoo_path
    from spot.zoo import ensure, generate

    with pytest.raises(DatasetError, match=r"zoo/hopper-random \(2,999 rows\) is not generated "
                       r"on this machine .* spot datasets generate zoo/hopper-random --size 2999"):
        data.load("zoo/hopper-random", size=2999)  # spot.data reads; spot.zoo makes
    ensure("zoo/hopper-random", 3000, progress=False)
    dataset = data.load("zoo/hopper-random", size=3000)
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
    from spot import zoo

    monkeypatch.setenv("SPOT_ZOO_ASSETS", str(tmp_path))
    with pytest.raises(DatasetError, match="unknown zoo dataset"):
        data.load("zoo/pendulum-random")
    with pytest.raises(DatasetError, match="unknown zoo dataset"):
        zoo.ensure("zoo/pendulum-random")
    with pytest.raises(DatasetError, match="no shipped medium policy for hopper"):
        zoo.ensure("zoo/hopper-medium", size=100)


def test_datasets_info_reports_returns(capsys):
    assert main(["datasets", "info", "zoo/hopper-random", "--size", "3000", "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["rows"] == 3000 and info["episodes"] > 10
    assert info["source"] == "zoo (gymnasium v5, D4RL recipe)"
    assert -5 < info["normalized_score"] < 10  # a random Hopper policy scores about 1


# --- Real file layouts: D4RL file names, dtypes and keys; Minari's data/ directory -------------

def write_real_minari(directory, episodes, env_id="Hopper-v5", act_dim=3, dataset_id=None,
                      **extra_metadata):
    """A dataset as Minari writes it: data/metadata.json beside data/main_data.hdf5, spaces and
    env spec as JSON strings, an infos group per episode, Dict observations as subgroups.
    Minari's ``dataset_id`` is namespaced (``D4RL/antmaze/umaze-v1``); the directory's name by
    default."""
    (directory / "data").mkdir(parents=True)
    with h5py.File(directory / "data" / "main_data.hdf5", "w") as handle:
        for i, episode in enumerate(episodes):
            group = handle.create_group(f"episode_{i}")
            steps = len(episode["rewards"])
            group.attrs.update({"id": i, "total_steps": steps, "seed": 123 + i})
            for key, value in episode.items():
                if isinstance(value, dict):
                    for sub, array in value.items():
                        group.create_dataset(f"{key}/{sub}", data=array)
                else:
                    group.create_dataset(key, data=value)
            group.create_dataset("infos/success", data=np.zeros(steps, bool))
    metadata = {
        "dataset_id": dataset_id or str(directory.name), "total_episodes": len(episodes),
        "total_steps": sum(len(e["rewards"]) for e in episodes), "data_format": "hdf5",
        "env_spec": json.dumps({"id": env_id, "max_episode_steps": 1000}),
        "action_space": json.dumps({"type": "Box", "dtype": "float32", "shape": [act_dim],
                                    "low": [-1.0] * act_dim, "high": [1.0] * act_dim}),
        "minari_version": ">=0.5", **extra_metadata,
    }
    (directory / "data" / "metadata.json").write_text(json.dumps(metadata))
    return directory


def test_minari_real_layout_by_id_path_and_latest_version(tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    episodes = [minari_episode(15, True, rng), minari_episode(1000, False, rng)]
    root = tmp_path / "minari"
    v0 = write_real_minari(root / "mujoco" / "hopper" / "medium-v0", episodes)
    write_real_minari(root / "mujoco" / "hopper" / "medium-v1", episodes[:1],
                      ref_min_score=-5.0, ref_max_score=3500.0)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    by_id = data.load("minari:mujoco/hopper/medium-v0", view="transitions")
    assert by_id.source == "minari" and len(by_id) == 1015 and by_id.env_name == "Hopper-v5"
    assert by_id.timeouts[-1] == 1 and by_id.terminals[14] == 1
    for path in (v0, v0 / "data"):
        np.testing.assert_array_equal(data.load(str(path), view="transitions").observations,
                                      by_id.observations)
    latest = data.load("minari:mujoco/hopper/medium")
    assert latest.path == str(root / "mujoco" / "hopper" / "medium-v1")
    assert (latest.ref_min_score, latest.ref_max_score) == (-5.0, 3500.0)
    assert latest.metadata["ref_source"] == "metadata"


def test_minari_antmaze_dict_observations(tmp_path):
    rng = np.random.default_rng(3)
    episodes = []
    for length in (700, 700):
        base = minari_episode(length, False, rng)
        base["observations"] = {
            "achieved_goal": rng.normal(size=(length + 1, 2)).astype(np.float64),
            "observation": rng.normal(size=(length + 1, 27)).astype(np.float64),
            "desired_goal": rng.normal(size=(length + 1, 2)).astype(np.float64),
        }
        base["actions"] = rng.uniform(-1, 1, size=(length, 8)).astype(np.float32)
        episodes.append(base)
    directory = write_real_minari(tmp_path / "D4RL" / "antmaze" / "umaze-v1", episodes,
                                  env_id="AntMaze_UMaze-v4", act_dim=8)
    dataset = data.load(str(directory), view="transitions")
    assert dataset.family == "antmaze" and dataset.obs_dim == 29
    assert dataset.env == "antmaze-umaze"  # evaluated on the UMaze (spot.antmaze)
    assert dataset.observations.dtype == np.float32
    first = episodes[0]["observations"]
    # x, y in D4RL's frame: UMaze's start cell (1, 1) is at (-4, 4) in gymnasium-robotics'
    np.testing.assert_allclose(dataset.observations[0, :2], first["achieved_goal"][0] - [-4, 4],
                               rtol=1e-6)
    np.testing.assert_allclose(dataset.next_observations[699, 2:], first["observation"][700],
                               rtol=1e-6)
    # Minari AntMaze returns are not D4RL success rates: no D4RL references without metadata,
    # and not Minari's own with them (they count the steps near the goal).
    assert dataset.ref_min_score is None and dataset.metadata["ref_source"] is None
    with_refs = write_real_minari(tmp_path / "D4RL" / "antmaze" / "umaze-v2", episodes,
                                  env_id="AntMaze_UMaze-v4", act_dim=8, ref_min_score=0.0,
                                  ref_max_score=450.0)
    assert data.load(str(with_refs)).ref_max_score is None


@pytest.mark.parametrize("maze, dataset_id, env_id, start_xy", [
    ("umaze", "D4RL/antmaze/umaze-v1", "AntMaze_UMaze-v4", (-4.0, 4.0)),
    ("medium", "D4RL/antmaze/medium-play-v1", "AntMaze_Medium-v4", (-10.0, 10.0)),
    ("large", "D4RL/antmaze/large-diverse-v1", "AntMaze_Large_Diverse_GR-v4", (-18.0, 12.0))])
def test_minari_antmaze_positions_are_in_d4rls_frame(tmp_path, maze, dataset_id, env_id,
                                                     start_xy):
    """Minari's AntMaze x, y are gymnasium-robotics' world frame, whose origin is the map's
    centre; D4RL's files and the evaluation env (`spot.antmaze`) put it at the start cell's
    centre: an ant at the start cell (1, 1), world (-4, 4) on UMaze, is at (0, 0)."""
    rng = np.random.default_rng(7)
    episode = minari_episode(20, False, rng)
    achieved = np.array(start_xy) + rng.uniform(-1, 1, size=(21, 2))
    episode["observations"] = {"achieved_goal": achieved,
                               "desired_goal": np.tile([0.0, 0.0], (21, 1)),
                               "observation": rng.normal(size=(21, 27))}
    episode["actions"] = rng.uniform(-1, 1, size=(20, 8)).astype(np.float32)
    directory = write_real_minari(tmp_path / dataset_id, [episode], env_id=env_id, act_dim=8,
                                  dataset_id=dataset_id)
    dataset = data.load(str(directory), view="transitions")
    assert dataset.env == f"antmaze-{maze}"
    np.testing.assert_allclose(dataset.observations[:, :2], achieved[:-1] - start_xy,
                               atol=1e-5)
    np.testing.assert_allclose(dataset.next_observations[-1, :2], achieved[-1] - start_xy,
                               atol=1e-5)
    np.testing.assert_allclose(dataset.observations[:, 2:], episode["observations"]
                               ["observation"][:-1], rtol=1e-6)


def test_minari_antmaze_observations_that_do_not_fit_the_maze_env_are_one_line(tmp_path,
                                                                               capsys):
    """gymnasium-robotics' AntMaze v5 observes 78 contact forces by default (105 columns in
    ``observation``); the evaluation env, as D4RL's, has 29: refused on load, not at the first
    evaluation."""
    rng = np.random.default_rng(8)
    episode = minari_episode(10, False, rng)
    episode["observations"] = {"achieved_goal": rng.normal(size=(11, 2)),
                               "desired_goal": rng.normal(size=(11, 2)),
                               "observation": rng.normal(size=(11, 105))}
    episode["actions"] = rng.uniform(-1, 1, size=(10, 8)).astype(np.float32)
    directory = write_real_minari(tmp_path / "D4RL" / "antmaze" / "umaze-v5", [episode],
                                  env_id="AntMaze_UMaze-v5", act_dim=8)
    message = "key 'observations' has 107 columns, the environment expects 29"
    with pytest.raises(DatasetError, match=message):
        data.load(str(directory))
    assert main(["datasets", "info", str(directory)]) == 2
    stderr = capsys.readouterr().err
    assert stderr.count("\n") == 1 and message in stderr


def test_minari_pointmaze_observations_are_maze2d_layout_and_column_rewards_load(tmp_path):
    """PointMaze's Dict observations become its ``observation`` (D4RL maze2d's x, y, vx, vy),
    not the goal keys that repeat x, y; an episode with (T, 1) rewards beside (T,) ones loads."""
    rng = np.random.default_rng(6)
    episodes = []
    for length in (20, 30):
        episode = minari_episode(length, False, rng)
        episode["observations"] = {key: rng.normal(size=(length + 1, dim)) for key, dim in
                                   (("achieved_goal", 2), ("observation", 4),
                                    ("desired_goal", 2))}
        episode["actions"] = rng.uniform(-1, 1, size=(length, 2)).astype(np.float32)
        episodes.append(episode)
    episodes[1]["rewards"] = episodes[1]["rewards"][:, None]
    directory = write_real_minari(tmp_path / "D4RL" / "pointmaze" / "umaze-v2", episodes,
                                  env_id="PointMaze_UMaze-v3", act_dim=2)
    dataset = data.load(str(directory), view="transitions")
    assert dataset.obs_dim == 4 and len(dataset) == 50
    np.testing.assert_allclose(dataset.observations[20], episodes[1]["observations"]
                               ["observation"][0], rtol=1e-6)
    np.testing.assert_allclose(dataset.episode_returns,
                               [e["rewards"].astype(np.float64).sum() for e in episodes],
                               rtol=1e-6)


def test_minari_antmaze_episodes_that_terminate_at_the_goal_are_episodes(tmp_path):
    """In a Minari file every episode is its own group: one that terminates at the goal ends
    there (D4RL's AntMaze files, whose terminals flag goal rows inside episodes, end only at
    timeouts)."""
    rng = np.random.default_rng(5)
    episodes = []
    for length, terminated in ((30, True), (40, True), (50, False)):
        episode = minari_episode(length, terminated, rng)
        episode["observations"] = {
            key: rng.normal(size=(length + 1, dim)) for key, dim in
            (("achieved_goal", 2), ("observation", 27), ("desired_goal", 2))}
        episode["actions"] = rng.uniform(-1, 1, size=(length, 8)).astype(np.float32)
        episode["rewards"] = terminated * np.eye(1, length, length - 1)[0]
        episodes.append(episode)
    directory = write_real_minari(tmp_path / "D4RL" / "antmaze" / "umaze-v2", episodes,
                                  env_id="AntMaze_UMaze-v4", act_dim=8)
    dataset = data.load(str(directory))
    np.testing.assert_array_equal(dataset.episode_returns, [1.0, 1.0, 0.0])


def test_minari_unflagged_episode_end_is_a_truncation(tmp_path):
    rng = np.random.default_rng(4)
    cut = minari_episode(20, False, rng)
    cut["truncations"][:] = False
    directory = write_real_minari(tmp_path / "cut-v0", [cut, minari_episode(10, True, rng)])
    transitions = data.load(str(directory), view="transitions")
    assert transitions.timeouts[19] == 1 and transitions.terminals[19] == 0
    qlearning = data.load(str(directory))
    assert len(qlearning) == 30 - 2  # the cut row is not joined to the next episode


MINARI_MALFORMED = {
    "observations length": (lambda e: e.update(observations=e["observations"][:-1]),
                            "key 'observations' has 15 rows, expected 16"),
    "rewards length": (lambda e: e.update(rewards=e["rewards"][:3]),
                       "key 'rewards' has 3 rows, 'actions' has 15"),
    "missing actions": (lambda e: e.pop("actions"), "missing required key 'actions'"),
    "flag not 0/1": (lambda e: e.update(truncations=np.where(np.arange(15) == 4, 0.5, 0.0)),
                     "key 'truncations' has value 0.5 at step 4, expected a 0/1 flag"),
}


@pytest.mark.parametrize("case", list(MINARI_MALFORMED))
def test_malformed_minari_is_rejected_with_one_line(tmp_path, capsys, case):
    change, message = MINARI_MALFORMED[case]
    rng = np.random.default_rng(5)
    episodes = [minari_episode(10, True, rng), minari_episode(15, True, rng)]
    change(episodes[1])
    directory = write_real_minari(tmp_path / "bad-v0", episodes)
    with pytest.raises(DatasetError, match="episode_1") as error:
        data.load(str(directory))
    assert message in str(error.value)
    assert main(["datasets", "info", str(directory)]) == 2
    stderr = capsys.readouterr().err
    assert stderr.count("\n") == 1 and message in stderr


MINARI_BAD_METADATA = {
    "ref score a string": ({"ref_min_score": "n/a", "ref_max_score": 3000.0},
                           "metadata ref_min_score is 'n/a', expected a finite number"),
    "ref score a list": ({"ref_min_score": 0.0, "ref_max_score": [3000.0]},
                         "metadata ref_max_score is [3000.0], expected a finite number"),
    "equal ref scores": ({"ref_min_score": 5.0, "ref_max_score": 5.0},
                         "ref_min_score and ref_max_score are both 5.0"),
    "env id a number": ({"env_spec": json.dumps({"id": 7, "max_episode_steps": 1000})},
                        "its metadata names the env 7, expected a string id"),
}


@pytest.mark.parametrize("case", list(MINARI_BAD_METADATA))
def test_malformed_minari_metadata_is_rejected_with_one_line(tmp_path, capsys, case):
    metadata, message = MINARI_BAD_METADATA[case]
    rng = np.random.default_rng(5)
    directory = write_real_minari(tmp_path / "bad-v0", [minari_episode(10, True, rng)],
                                  **metadata)
    assert main(["datasets", "info", str(directory)]) == 2
    stderr = capsys.readouterr().err
    assert stderr.count("\n") == 1 and message in stderr


def test_a_file_the_machine_refuses_is_one_line(tmp_path, monkeypatch, capsys):
    def refuse(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "is_dir", refuse)
    assert main(["datasets", "info", str(tmp_path / "shared" / "hopper-medium-v2.hdf5")]) == 2
    stderr = capsys.readouterr().err
    assert stderr == f"spot: error: {tmp_path / 'shared' / 'hopper-medium-v2.hdf5'}: " \
                     "Permission denied\n"


def test_minari_missing_or_incomplete_data(tmp_path, monkeypatch, capsys):
    rng = np.random.default_rng(6)
    directory = write_real_minari(tmp_path / "mujoco" / "hopper" / "x-v0",
                                  [minari_episode(10, True, rng)], total_episodes=3)
    with pytest.raises(DatasetError, match="1 episodes, but metadata.json says 3"):
        data.load(str(directory))
    (directory / "data" / "main_data.hdf5").unlink()
    with pytest.raises(DatasetError, match="main_data.hdf5: missing"):
        data.load(str(directory))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(DatasetError, match="no Minari dataset at .*medium-v0"):
        data.load("minari:mujoco/hopper/medium-v0")
    (tmp_path / "plain").mkdir()
    assert main(["datasets", "info", str(tmp_path / "plain")]) == 2
    assert "not a Minari dataset" in capsys.readouterr().err
    with pytest.raises(DatasetError, match="a Minari main_data.hdf5, not a D4RL file"):
        write_real_minari(tmp_path / "again-v0", [minari_episode(5, True, rng)])
        data.load(str(tmp_path / "again-v0" / "data" / "main_data.hdf5"))
    with pytest.raises(DatasetError, match="no such file or directory"):
        data.load(str(tmp_path / "missing.hdf5"))
    # Minari < 0.5 kept no metadata.json: one message for its directory, its file and its id
    old = write_real_minari(tmp_path / "mujoco" / "hopper" / "old-v0",
                            [minari_episode(5, True, rng)])
    (old / "data" / "metadata.json").unlink()
    for source in (old, old / "data" / "main_data.hdf5", "minari:mujoco/hopper/old-v0",
                   "mujoco/hopper/old-v0"):
        with pytest.raises(DatasetError, match=r"the layout before Minari 0.5.*minari>=0.5"):
            data.load(str(source))


V2_FILES = {
    "hopper-medium-replay-v2": "hopper_medium_replay-v2.hdf5",
    "halfcheetah-expert-v2": "halfcheetah_expert-v2.hdf5",
    "walker2d-medium-expert-v2": "walker2d_medium_expert-v2.hdf5",
    "hopper-full-replay-v2": "hopper_full_replay-v2.hdf5",
    "walker2d-medium-replay-v0": "walker_mixed.hdf5",
    "antmaze-umaze-v2": "Ant_maze_u-maze_noisy_multistart_False_multigoal_False_sparse_fixed.hdf5",
    "antmaze-umaze-diverse-v2":
        "Ant_maze_u-maze_noisy_multistart_True_multigoal_True_sparse_fixed.hdf5",
    "antmaze-medium-play-v2":
        "Ant_maze_big-maze_noisy_multistart_True_multigoal_False_sparse_fixed.hdf5",
    "antmaze-medium-diverse-v2":
        "Ant_maze_big-maze_noisy_multistart_True_multigoal_True_sparse_fixed.hdf5",
    "antmaze-large-play-v2":
        "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_False_sparse_fixed.hdf5",
    "antmaze-large-diverse-v2":
        "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_True_sparse_fixed.hdf5",
}


def test_d4rl_file_names_for_every_v2_id():
    from pathlib import Path

    from spot.data.d4rl import d4rl_file_name, name_from_file

    for env in ("halfcheetah", "hopper", "walker2d", "ant"):
        for level in ("random", "medium", "expert", "medium-replay", "full-replay",
                      "medium-expert"):
            name = f"{env}-{level}-v2"
            assert d4rl_file_name(name) == f"{env}_{level.replace('-', '_')}-v2.hdf5"
            assert name_from_file(Path(d4rl_file_name(name))) == name
    for name, file_name in V2_FILES.items():
        assert d4rl_file_name(name) == file_name
        assert name_from_file(Path("/x") / file_name) == name
    assert d4rl_file_name("hopper-medum-v2") is None


@pytest.mark.parametrize("family,refs", [("halfcheetah", (-280.178953, 12135.0)),
                                         ("hopper", (-20.272305, 3234.3)),
                                         ("walker2d", (1.629008, 4592.3)),
                                         ("ant", (-325.6, 3879.7)), ("antmaze", (0.0, 1.0))])
def test_d4rl_reference_scores(family, refs):
    from spot.data.scores import D4RL_REF_SCORES

    assert D4RL_REF_SCORES[family] == refs


def test_antmaze_style_file_float64_float_terminals_no_next_obs(tmp_path, monkeypatch):
    """AntMaze v2: 29-dim float64-or-float32 obs, float 0/1 terminals inside episodes,
    infos/goal, no next_observations; found in $D4RL_DATASET_DIR by its id."""
    rows = episodes_to_rows([1001, 1001, 300], ["timeout", "timeout", "cut"], obs_dim=29,
                            act_dim=8)
    del rows["next_observations"]
    rows["observations"] = rows["observations"].astype(np.float64)
    rows["rewards"] = np.zeros(len(rows["rewards"]), np.float32)
    rows["rewards"][[50, 51, 1500]] = 1.0
    rows["terminals"] = rows["rewards"].copy()  # relabelled: float 0/1, episodes go on
    rows["infos/goal"] = np.zeros((len(rows["rewards"]), 2))
    file_name = V2_FILES["antmaze-umaze-v2"]
    write_d4rl_file(tmp_path / file_name, rows)
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path))
    dataset = data.load("antmaze-umaze-v2")
    expected = reference_qlearning_dataset(rows)
    for key, value in expected.items():
        np.testing.assert_array_equal(getattr(dataset, key), value.astype(np.float32))
    assert dataset.observations.dtype == np.float32 and dataset.family == "antmaze"
    assert dataset.env == "antmaze-umaze"
    # D4RL's own file name says its maze too
    big = tmp_path / V2_FILES["antmaze-medium-play-v2"]
    write_d4rl_file(big, rows)
    assert data.load(str(big)).env == "antmaze-medium"
    assert (dataset.ref_min_score, dataset.ref_max_score) == (0.0, 1.0)
    transitions = data.load(str(tmp_path / file_name), view="transitions")
    assert transitions.name == "antmaze-umaze-v2"
    assert len(transitions) == len(rows["rewards"]) - 2 - 1  # two timeouts, the last row
    np.testing.assert_array_equal(transitions.next_observations[0], rows["observations"][1]
                                  .astype(np.float32))
    # Goal rows are flagged terminal inside episodes that run to the time limit: two complete
    # episodes (the third is cut) with 2 and 1 goal rows, each a success.
    np.testing.assert_array_equal(dataset.episode_returns, [2.0, 1.0])
    np.testing.assert_array_equal(dataset.behavior_scores(), [100.0, 100.0])


def test_per_dataset_defaults_follow_the_data_not_the_spelling_of_its_source(tmp_path):
    """SPOT's released lambda and AntMaze settings for a D4RL file given by path, by name or
    any version, a zoo file by path (its recorded id), and a Minari copy of a D4RL dataset;
    none for Minari's own datasets."""
    from spot.agent import SPOTConfig

    rows = episodes_to_rows([1000], ["timeout"], obs_dim=17, act_dim=6)
    renamed = write_d4rl_file(tmp_path / "copy.hdf5", rows,
                              override={"metadata/dataset_id": b"zoo/walker2d-medium-expert"})
    for source in (str(tmp_path / "walker2d_medium_expert-v2.hdf5"), "walker2d-medium-expert-v2",
                   "walker2d-medium-expert-v1", "zoo/walker2d-medium-expert", str(renamed)):
        assert data.dataset_row(source) == "walker2d-medium-expert"
        assert SPOTConfig.defaults_for(source) == {"lam": 0.5}
    antmaze = SPOTConfig.defaults_for("antmaze-umaze-v2")
    assert antmaze["lam"] == 0.25 and antmaze["reward_shift"] == -1.0
    rng = np.random.default_rng(4)
    minari_dir = write_real_minari(tmp_path / "D4RL" / "antmaze" / "umaze-v1",
                                   [minari_episode(10, False, rng)], env_id="AntMaze_UMaze-v4",
                                   act_dim=8, dataset_id="D4RL/antmaze/umaze-v1")
    for source in (str(tmp_path / V2_FILES["antmaze-umaze-v2"]), "minari:D4RL/antmaze/umaze-v1",
                   str(minari_dir)):
        assert SPOTConfig.defaults_for(source) == antmaze
    assert data.dataset_row("minari:mujoco/hopper/medium-v0") == "mujoco-hopper-medium"
    assert SPOTConfig.defaults_for("minari:mujoco/hopper/medium-v0") == {}
    # An AntMaze file D4RL's list does not name still gets AntMaze's settings, not Ant's.
    ultra = "Ant_maze_ultra_noisy_multistart_True_multigoal_True_sparse.hdf5"
    assert SPOTConfig.defaults_for(ultra) == {k: v for k, v in antmaze.items() if k != "lam"}


def test_inferred_time_limits_ignore_antmaze_goal_terminals():
    from spot.data.dataset import infer_timeouts

    terminals = np.zeros(12, bool)
    terminals[[3, 4]] = True  # goal rows inside the first episode
    np.testing.assert_array_equal(np.flatnonzero(infer_timeouts(terminals, 5, False)), [4, 9])
    # Locomotion: a terminal ends the episode and the count starts again after it.
    np.testing.assert_array_equal(np.flatnonzero(infer_timeouts(terminals, 5)), [9])


def test_inferred_time_limits_count_from_unflagged_episode_ends():
    """A file with next_observations but no timeouts: an episode cut without a flag (its next
    observation is not the following row's) ends it, and the time-limit count restarts there."""
    from spot.data.dataset import episode_returns, unflagged_ends, with_timeouts

    rng = np.random.default_rng(0)
    lengths = (4, 10, 3)  # cut unflagged, ends at the time limit 10, ends at a terminal
    states = [rng.normal(size=(n + 1, 2)).astype(np.float32) for n in lengths]
    terminals = np.zeros(sum(lengths), bool)
    terminals[-1] = True
    rows = {"observations": np.concatenate([s[:-1] for s in states]),
            "next_observations": np.concatenate([s[1:] for s in states]),
            "terminals": terminals, "rewards": np.ones(sum(lengths), np.float32)}
    cuts = unflagged_ends(rows)  # both ends show: each next observation jumps
    np.testing.assert_array_equal(np.flatnonzero(cuts), [3, 13])
    inferred = with_timeouts(rows, 10, cuts=cuts)
    np.testing.assert_array_equal(np.flatnonzero(inferred["timeouts"]), [3, 13])
    np.testing.assert_array_equal(episode_returns(inferred), [4, 10, 3])
    # AntMaze counting (terminals inside episodes) restarts at a cut too
    goal_rows = with_timeouts(rows, 10, ends_at_terminals=False, cuts=cuts)
    np.testing.assert_array_equal(np.flatnonzero(goal_rows["timeouts"]), [3, 13])


def test_a_file_without_timeouts_counts_its_unflagged_ends(tmp_path):
    rows = episodes_to_rows([30, 1000, 12], ["cut", "timeout", "terminal"])
    path = write_d4rl_file(tmp_path / "hopper_medium-v0.hdf5", rows, drop=("timeouts",))
    dataset = data.load(str(path), view="transitions")
    # both episode ends that are not terminals show in next_observations
    assert dataset.metadata["timeouts_inferred"] and dataset.metadata["unflagged_ends"] == 2
    np.testing.assert_array_equal(np.flatnonzero(dataset.timeouts), [29, 1029])
    assert len(dataset.episode_returns) == 3


def test_family_of_reads_d4rl_file_names_and_minari_ids():
    from spot.envs import family_of

    assert family_of("Ant_maze_ultra_noisy_multistart_True_multigoal_True_sparse") == "antmaze"
    assert family_of("ant-medium-v2") == "ant"
    assert family_of("minari:D4RL/antmaze/umaze-v1") == "antmaze"
    assert family_of("minari:mujoco/walker2d/expert-v0") == "walker2d"
    assert family_of("data/ant/mine") is None  # a path's folders say nothing
    # A word of the file's name, not only its start; not inside a word
    assert family_of("d4rl-hopper-medium-v2") == "hopper"
    assert family_of("my_walker2d_medium_replay") == "walker2d"
    assert family_of("grasshopper-medium") is None


def test_d4rl_walker2d_data_is_evaluated_on_the_v2_model_it_was_recorded_on(tmp_path,
                                                                            monkeypatch):
    """D4RL's walker2d files come from gym's v2 model (right foot friction 0.9); zoo and
    Minari data, and a D4RL-layout file whose metadata names a v5 env, from Walker2d-v5's own
    (both feet 1.9). `spot train` evaluates on the model its data was recorded on."""
    import mujoco

    from spot import evaluate
    from spot.envs import make_env, recorded_model

    def feet(env):
        model = env.unwrapped.model
        return [float(model.geom_friction[mujoco.mj_name2id(
            model, mujoco.mjtObj.mjOBJ_GEOM, name)][0]) for name in ("foot_geom",
                                                                     "foot_left_geom")]

    assert recorded_model("walker2d", "d4rl") == "walker2d.xml"
    assert recorded_model("walker2d", "d4rl", "Walker2d-v2") == "walker2d.xml"
    for args in (("walker2d", "d4rl", "Walker2d-v5"), ("walker2d", "zoo"),
                 ("walker2d", "minari"), ("hopper", "d4rl")):
        assert recorded_model(*args) is None, args
    assert feet(make_env("walker2d", "walker2d.xml")) == pytest.approx([0.9, 1.9])
    assert feet(make_env("walker2d")) == pytest.approx([1.9, 1.9])

    rows = episodes_to_rows([60, 40], ["terminal", "timeout"], obs_dim=17, act_dim=6)
    path = write_d4rl_file(tmp_path / "walker2d_medium-v2.hdf5", rows)
    assert data.load(str(path)).env_model == "walker2d.xml"
    made = []
    monkeypatch.setattr(evaluate, "make_env", lambda family, model=None: made.append(
        model) or make_env(family, model))
    out = tmp_path / "run"
    assert main(["train", "--algo", "td3_bc", "--dataset", str(path), "--steps", "2",
                 "--eval-every", "2", "--eval-episodes", "1", "--quiet", "--out",
                 str(out)]) == 0
    assert made == ["walker2d.xml"]
    result = json.loads((out / "result.json").read_text())
    assert (result["env"], result["env_model"]) == ("Walker2d-v5", "walker2d.xml")


def test_a_file_whose_name_names_no_environment_is_refused_by_spot_train(tmp_path, d4rl_rows,
                                                                         capsys):
    path = write_d4rl_file(tmp_path / "expert_run_3.hdf5", d4rl_rows)
    assert data.load(str(path)).family is None  # it loads, for datasets info
    assert main(["train", "--algo", "td3_bc", "--dataset", str(path), "--steps", "10",
                 "--quiet", "--out", str(tmp_path / "run")]) == 2
    stderr = capsys.readouterr().err
    errors = [line for line in stderr.splitlines() if line.startswith("spot: error:")]
    assert len(errors) == 1 and "Traceback" not in stderr
    assert "neither its name nor its metadata names" in errors[0]
    assert "hopper-medium-v2.hdf5" in errors[0]


def test_minari_antmaze_and_ant_get_no_d4rl_style_references(tmp_path):
    rng = np.random.default_rng(5)
    episodes = [minari_episode(20, False, rng) for _ in range(2)]
    for episode in episodes:
        episode["observations"] = rng.normal(size=(21, 105))
        episode["actions"] = rng.uniform(-1, 1, size=(20, 8)).astype(np.float32)
    ant = data.load(str(write_real_minari(tmp_path / "mujoco" / "ant" / "medium-v0", episodes,
                                          env_id="Ant-v5", act_dim=8)))
    assert ant.family == "ant" and ant.ref_min_score is None


def test_file_without_timeouts_keeps_episodes_apart_outside_qlearning(tmp_path):
    """Old v0 files have no timeouts: qlearning keeps D4RL's counter, the other uses infer."""
    rows = episodes_to_rows([1000, 1000, 1000, 500], ["timeout"] * 3 + ["cut"], obs_dim=17,
                            act_dim=6)
    del rows["next_observations"]
    timeouts = rows.pop("timeouts")
    path = write_d4rl_file(tmp_path / "halfcheetah_medium.hdf5", rows)
    dataset = data.load(str(path), view="transitions")
    assert dataset.name == "halfcheetah-medium-v0" and dataset.metadata["timeouts_inferred"]
    np.testing.assert_array_equal(dataset.timeouts, timeouts[np.append(~timeouts[:-1], False)])
    assert len(dataset) == 3500 - 3 - 1
    rewards = rows["rewards"].astype(np.float64)
    np.testing.assert_allclose(dataset.episode_returns,
                               [rewards[i:i + 1000].sum() for i in (0, 1000, 2000)])
    qlearning = data.load(str(path))
    expected = reference_qlearning_dataset(rows)
    np.testing.assert_array_equal(qlearning.observations, expected["observations"])


def test_float64_fields_and_bool_terminals_load_as_float32(tmp_path, d4rl_rows):
    rows = {key: value.astype(np.float64) if value.dtype.kind == "f" else value
            for key, value in d4rl_rows.items()}
    rows["rewards"] = rows["rewards"][:, None]
    dataset = data.load(str(write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", rows)))
    reference = data.load(str(write_d4rl_file(tmp_path / "hopper_expert-v2.hdf5", d4rl_rows)))
    for key in ("observations", "actions", "rewards", "next_observations", "terminals"):
        assert getattr(dataset, key).dtype == np.float32
        np.testing.assert_array_equal(getattr(dataset, key), getattr(reference, key))


def test_missing_actions_names_the_file(tmp_path, d4rl_rows, capsys):
    path = write_d4rl_file(tmp_path / "hopper_medium-v2.hdf5", d4rl_rows, drop=("actions",))
    assert main(["datasets", "info", str(path)]) == 2
    stderr = capsys.readouterr().err
    assert stderr == f"spot: error: {path}: missing required key 'actions'\n"


def test_damaged_hdf5_never_escapes_as_a_traceback(tmp_path, capsys):
    """Garbled object headers make h5py raise RuntimeError, KeyError or OSError."""
    rows = episodes_to_rows([30, 100, 12], ["terminal", "timeout", "cut"])
    good = write_d4rl_file(tmp_path / "good.hdf5", rows).read_bytes()
    rng = np.random.default_rng(0)
    rejected = 0
    for start in range(0, 6000, 37):
        damaged = bytearray(good)
        damaged[start:start + 24] = rng.integers(0, 256, 24, dtype=np.uint8).tobytes()
        path = tmp_path / "hopper_medium-v2.hdf5"
        path.write_bytes(bytes(damaged))
        try:
            data.load(str(path))
        except DatasetError as error:
            assert str(path) in str(error) and "\n" not in str(error)
            rejected += 1
    assert rejected > 10
    path.write_bytes(good[: len(good) // 2])
    assert main(["datasets", "info", str(path)]) == 2
    assert "not a readable HDF5 file (" in capsys.readouterr().err
