"""Fixtures that write datasets in the exact D4RL and Minari layouts, and a tiny zoo cache."""
from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import settings

# The property tests (test_properties.py) draw the same examples on every run, so a CI failure
# repeats on any machine; `pytest --hypothesis-profile explore` draws new ones.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("repeatable")

# Under pytest-xdist (`-n N`) the workers share the cores: each worker's torch, and the spot
# commands its tests start, get their share of the threads instead of all of them.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    _THREADS = str(max(1, (os.cpu_count() or 1) // _WORKERS))
    os.environ["OMP_NUM_THREADS"] = _THREADS
    import torch

    torch.set_num_threads(int(_THREADS))

HOPPER_OBS, HOPPER_ACT = 11, 3


def episodes_to_rows(lengths, ends, seed=0, obs_dim=HOPPER_OBS, act_dim=HOPPER_ACT):
    """Synthetic rows with episodes of ``lengths``, each ending in 'terminal', 'timeout' or
    'cut' (the file's last, unflagged episode)."""
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    rows = {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "next_observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": np.zeros(n, dtype=bool),
    }
    end = 0
    for length, kind in zip(lengths, ends, strict=True):
        # inside an episode the next observation is the following row's
        rows["next_observations"][end:end + length - 1] = rows["observations"][end + 1:end + length]
        end += length
        if kind == "terminal":
            rows["terminals"][end - 1] = True
        elif kind == "timeout":
            rows["timeouts"][end - 1] = True
    return rows


def write_d4rl_file(path: Path, rows: dict, drop=(), override=None) -> Path:
    """A file laid out like D4RL's Gym-MuJoCo v2 files (infos/*, metadata/*)."""
    n = len(rows["observations"])
    arrays = dict(rows)
    arrays["infos/qpos"] = np.zeros((n, 6), dtype=np.float32)
    arrays["infos/qvel"] = np.zeros((n, 6), dtype=np.float32)
    arrays["infos/action_log_probs"] = np.zeros(n, dtype=np.float32)
    arrays |= override or {}
    with h5py.File(path, "w") as handle:
        for key, value in arrays.items():
            if key not in drop:
                handle.create_dataset(key, data=value)
        handle.create_dataset("metadata/algorithm", data=b"SAC")
        handle.create_dataset("metadata/iteration", data=np.int32(7))
        handle.create_dataset("metadata/policy/fc0/weight", data=np.zeros((256, HOPPER_OBS)))
    return path


def write_minari_dir(directory: Path, episodes, env_id="Hopper-v5") -> Path:
    """A Minari HDF5 dataset: each episode a dict with observations (T+1 rows), actions,
    rewards, terminations, truncations."""
    (directory / "data").mkdir(parents=True)
    with h5py.File(directory / "data" / "main_data.hdf5", "w") as handle:
        for i, episode in enumerate(episodes):
            group = handle.create_group(f"episode_{i}")
            group.attrs["id"] = i
            group.attrs["total_steps"] = len(episode["actions"])
            for key, value in episode.items():
                group.create_dataset(key, data=value)
    metadata = {
        "dataset_id": "mujoco/hopper/test-v0", "total_episodes": len(episodes),
        "total_steps": sum(len(e["actions"]) for e in episodes), "data_format": "hdf5",
        "env_spec": json.dumps({"id": env_id, "max_episode_steps": 1000}),
        "action_space": json.dumps({"type": "Box", "dtype": "float32", "shape": [3],
                                    "low": [-1.0] * 3, "high": [1.0] * 3}),
    }
    (directory / "data" / "metadata.json").write_text(json.dumps(metadata))
    return directory


def minari_episode(length, terminated, rng):
    return {
        "observations": rng.normal(size=(length + 1, HOPPER_OBS)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(length, HOPPER_ACT)).astype(np.float32),
        "rewards": rng.normal(size=length).astype(np.float32),
        "terminations": np.eye(1, length, length - 1, dtype=bool)[0] if terminated
        else np.zeros(length, dtype=bool),
        "truncations": np.zeros(length, dtype=bool) if terminated
        else np.eye(1, length, length - 1, dtype=bool)[0],
    }


@pytest.fixture(scope="session", autouse=True)
def zoo_cache(tmp_path_factory):
    """Every test writes zoo datasets into a private cache, never the user's."""
    directory = tmp_path_factory.mktemp("spot-data")
    patch = pytest.MonkeyPatch()
    patch.setenv("SPOT_DATA_DIR", str(directory))
    yield directory
    patch.undo()
