"""Minari datasets read with h5py and json alone; the ``minari`` package stays optional.

A Minari dataset directory holds ``metadata.json`` and ``data/main_data.hdf5`` with one group
``episode_<id>`` per episode: ``observations`` has T+1 rows (the final observation included),
``actions``, ``rewards``, ``terminations`` and ``truncations`` T rows. Episodes are laid end to
end in D4RL's flat layout: next observation = the episode's observations shifted by one,
``terminals`` = terminations, ``timeouts`` = truncations that are not also terminations.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import h5py
import numpy as np

from spot.data.dataset import Rows
from spot.errors import DatasetError

EPISODE_KEYS = ("actions", "rewards", "terminations", "truncations")


def minari_root() -> Path:
    if os.environ.get("MINARI_DATASETS_PATH"):
        return Path(os.environ["MINARI_DATASETS_PATH"])
    return Path.home() / ".minari" / "datasets"


def find_minari_dir(dataset_id: str) -> Path:
    """``mujoco/hopper/medium-v0`` -> its directory under the Minari root."""
    directory = minari_root() / dataset_id
    if not (directory / "metadata.json").is_file():
        raise DatasetError(f"minari:{dataset_id}: no Minari dataset at {directory} "
                           "(set MINARI_DATASETS_PATH or download it with minari first)")
    return directory


def is_minari_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.json").is_file()


def _json_field(value):
    """Minari stores specs and spaces as JSON strings inside metadata.json."""
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    return value


def _observations(group: h5py.Group | h5py.Dataset, where: str) -> np.ndarray:
    """Flat observations; AntMaze Dict observations become [achieved_goal, observation]."""
    if isinstance(group, h5py.Dataset):
        return group[()]
    if "achieved_goal" in group and "observation" in group:
        return np.concatenate([group["achieved_goal"][()], group["observation"][()]], axis=1)
    raise DatasetError(f"{where}: dict observations with keys {sorted(group)} are not supported")


def _episode_order(name: str) -> int:
    match = re.fullmatch(r"episode_(\d+)", name)
    return int(match.group(1)) if match else -1


def read_minari(directory: Path) -> tuple[Rows, dict]:
    """Rows and metadata (``metadata.json`` with its JSON-string fields decoded)."""
    directory = Path(directory)
    try:
        metadata = json.loads((directory / "metadata.json").read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise DatasetError(f"{directory / 'metadata.json'}: unreadable ({error})") from None
    metadata = {key: _json_field(value) for key, value in metadata.items()}
    data_format = metadata.get("data_format", "hdf5")
    if data_format != "hdf5":
        raise DatasetError(f"{directory}: Minari data_format {data_format!r} is not supported "
                           "(only hdf5)")
    data_path = directory / "data" / "main_data.hdf5"
    try:
        handle = h5py.File(data_path, "r")
    except OSError as error:
        raise DatasetError(f"{data_path}: not a readable HDF5 file ({error})") from None
    parts: dict[str, list[np.ndarray]] = {key: [] for key in
                                          ("observations", "next_observations", *EPISODE_KEYS)}
    with handle:
        names = sorted((n for n in handle if _episode_order(n) >= 0), key=_episode_order)
        if not names:
            raise DatasetError(f"{data_path}: no episode_<id> groups")
        for name in names:
            episode = handle[name]
            where = f"{data_path}: {name}"
            for key in ("observations", *EPISODE_KEYS):
                if key not in episode:
                    raise DatasetError(f"{where}: missing required key '{key}'")
            observations = _observations(episode["observations"], where)
            steps = len(episode["actions"])
            if len(observations) != steps + 1:
                raise DatasetError(f"{where}: key 'observations' has {len(observations)} rows, "
                                   f"expected {steps + 1} (actions + 1)")
            for key in EPISODE_KEYS:
                values = episode[key][()]
                if len(values) != steps:
                    raise DatasetError(f"{where}: key '{key}' has {len(values)} rows, "
                                       f"'actions' has {steps}")
                parts[key].append(values)
            parts["observations"].append(observations[:-1])
            parts["next_observations"].append(observations[1:])
    flat = {key: np.concatenate(values) for key, values in parts.items()}
    for key in ("terminations", "truncations"):
        if flat[key].dtype.kind not in "biuf":
            raise DatasetError(f"{data_path}: key '{key}' has dtype {flat[key].dtype}, "
                               "expected a numeric array")
    terminals = flat.pop("terminations").astype(bool)
    truncations = flat.pop("truncations").astype(bool)
    rows = {**flat, "terminals": terminals, "timeouts": truncations & ~terminals}
    return rows, metadata


def env_id_of(metadata: dict) -> str | None:
    spec = metadata.get("env_spec")
    return spec.get("id") if isinstance(spec, dict) else None


def action_bound_of(metadata: dict) -> float | None:
    """The symmetric bound of a Box action space, when the serialised space says so."""
    space = metadata.get("action_space")
    if not isinstance(space, dict) or space.get("type") != "Box":
        return None
    high = np.asarray(space.get("high", []), dtype=np.float64)
    low = np.asarray(space.get("low", []), dtype=np.float64)
    if high.size and np.allclose(high, high.flat[0]) and np.allclose(low, -high):
        return float(high.flat[0])
    return None
