"""Minari datasets read with h5py and json alone; the ``minari`` package stays optional.

A Minari dataset ``<namespace>/<name>-v<N>`` lives in ``$MINARI_DATASETS_PATH/<id>/`` (default
``~/.minari/datasets/<id>/``) and keeps both of its files in ``data/``: ``data/metadata.json``
and, for the default ``hdf5`` format, ``data/main_data.hdf5`` with one group ``episode_<id>``
per episode: ``observations`` has T+1 rows (the final observation included), ``actions``,
``rewards``, ``terminations`` and ``truncations`` T rows; Dict observations are one subgroup
per key. Episodes are laid end to end in D4RL's flat layout: next observation = the episode's
observations shifted by one, ``terminals`` = terminations, ``timeouts`` = truncations that are
not also terminations (and an episode end flagged neither way, which is a cut, not a terminal).
AntMaze's Dict observations become D4RL's 29 columns, x, y in D4RL's frame (`_antmaze_origin`).
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import h5py
import numpy as np

from spot import antmaze
from spot.data.d4rl import HDF5_ERRORS, OLD_LAYOUT, one_line
from spot.data.dataset import Rows
from spot.envs import env_of, family_of
from spot.errors import DatasetError

EPISODE_KEYS = ("actions", "rewards", "terminations", "truncations")
_VERSION = re.compile(r"-v(\d+)$")


def minari_root() -> Path:
    if os.environ.get("MINARI_DATASETS_PATH"):
        return Path(os.environ["MINARI_DATASETS_PATH"]).expanduser()
    return Path.home() / ".minari" / "datasets"


def minari_files(directory: Path) -> tuple[Path, Path] | None:
    """(metadata.json, main_data.hdf5) of a Minari dataset directory, or None.

    Accepts the dataset directory (files in ``data/``, Minari's layout), its ``data/``
    directory itself, and a dataset directory with ``metadata.json`` beside ``data/``.
    """
    directory = Path(directory)
    for metadata, main in (("data/metadata.json", "data/main_data.hdf5"),
                           ("metadata.json", "main_data.hdf5"),
                           ("metadata.json", "data/main_data.hdf5")):
        if (directory / metadata).is_file() and (directory / main).exists():
            return directory / metadata, directory / main
    for metadata in ("data/metadata.json", "metadata.json"):
        if (directory / metadata).is_file():
            return directory / metadata, (directory / metadata).parent / "main_data.hdf5"
    return None


def has_old_layout(directory: Path) -> bool:
    """Whether ``directory`` holds a ``main_data.hdf5`` but no ``metadata.json`` (Minari < 0.5
    kept the metadata in the HDF5 file's attributes)."""
    directory = Path(directory)
    return minari_files(directory) is None and any(
        (directory / main).is_file() for main in ("main_data.hdf5", "data/main_data.hdf5"))


def is_minari_dir(path: Path) -> bool:
    return path.is_dir() and minari_files(path) is not None


def find_minari_dir(dataset_id: str) -> Path:
    """``mujoco/hopper/medium-v0`` -> its directory under the Minari root.

    An id without ``-v<N>`` resolves, as in Minari, to the highest local version.
    """
    root = minari_root()
    directory = root / dataset_id
    if not _VERSION.search(dataset_id) and not is_minari_dir(directory):
        parent, name = directory.parent, directory.name
        versions = sorted(
            (int(match.group(1)), path) for path in (parent.glob(f"{name}-v*")
                                                     if parent.is_dir() else [])
            if (match := re.fullmatch(rf"{re.escape(name)}-v(\d+)", path.name))
            and is_minari_dir(path))
        if versions:
            return versions[-1][1]
    if has_old_layout(directory):
        raise DatasetError(f"minari:{dataset_id}: {OLD_LAYOUT}")
    if not is_minari_dir(directory):
        raise DatasetError(f"minari:{dataset_id}: no Minari dataset at {directory} (expected "
                           f"{directory / 'data' / 'metadata.json'}; set MINARI_DATASETS_PATH or "
                           "download it with minari first)")
    return directory


def _json_field(value):
    """Minari stores specs and spaces as JSON strings inside metadata.json."""
    if isinstance(value, str):
        try:
            return json.loads(value)
        except (ValueError, RecursionError):  # not JSON, nested too deep, too many digits
            return value
    return value


def _array(node, where: str, key: str) -> np.ndarray:
    if not isinstance(node, h5py.Dataset):
        raise DatasetError(f"{where}: key '{key}' is a group (a Dict or Tuple space), "
                           "expected an array")
    value = node[()]
    if isinstance(value, h5py.Empty):
        raise DatasetError(f"{where}: key '{key}' is an empty dataset, expected one row per step")
    if value.ndim == 0:
        raise DatasetError(f"{where}: key '{key}' is a scalar, expected one row per step")
    if value.dtype.kind not in "biuf":  # before the episodes are joined: not every dtype mixes
        raise DatasetError(f"{where}: key '{key}' has dtype {value.dtype}, expected a numeric "
                           "array")
    return value


def _observations(node, where: str, pointmaze: bool,
                  origin: np.ndarray | None = None) -> np.ndarray:
    """Flat observations, laid out as in D4RL for Dict ones: PointMaze's its ``observation``
    (maze2d's x, y, vx, vy; its goal keys repeat x, y), others (AntMaze's) [achieved_goal,
    observation] (the ant's x, y first, 29 columns), x, y less ``origin`` where given."""
    if isinstance(node, h5py.Dataset):
        return _array(node, where, "observations")
    if pointmaze and "observation" in node:
        return _array(node["observation"], where, "observations/observation")
    if "achieved_goal" in node and "observation" in node:
        parts = [_array(node[key], where, f"observations/{key}")
                 for key in ("achieved_goal", "observation")]
        if len(parts[0]) != len(parts[1]) or parts[0].ndim != 2 or parts[1].ndim != 2:
            raise DatasetError(f"{where}: 'observations/achieved_goal' {parts[0].shape} and "
                               f"'observations/observation' {parts[1].shape} do not line up")
        if origin is not None and parts[0].shape[1] == 2:
            parts[0] = parts[0] - origin
        return np.concatenate(parts, axis=1)
    raise DatasetError(f"{where}: dict observations with keys {sorted(node)} are not supported")


def _is_pointmaze(metadata: dict) -> bool:
    """Whether the dataset's env or id names PointMaze (its Dict observations' layout)."""
    names = f"{env_id_of(metadata)} {metadata.get('dataset_id')}".lower().replace("_", "")
    return "pointmaze" in names


def _antmaze_origin(metadata: dict) -> np.ndarray | None:
    """D4RL's AntMaze origin (the start cell's centre, as the evaluation's observations have
    it) in the world frame of gymnasium-robotics' mazes, which Minari's AntMaze x, y are in
    (`spot.antmaze.Maze.world_origin`). None where the metadata names no AntMaze maze; the
    maze is the evaluation's, picked as `spot.data.load_views` picks it."""
    name, env_id = f"minari:{metadata.get('dataset_id')}", env_id_of(metadata)
    env_id = env_id if isinstance(env_id, str) else None  # another is refused on load
    env = env_of(family_of(env_id) if env_id else family_of(name), name, env_id)
    maze = antmaze.MAZES.get((env or "").removeprefix("antmaze-"))
    return None if maze is None else maze.world_origin()


def _episode_order(name: str) -> int:
    match = re.fullmatch(r"episode_(\d+)", name)
    return int(match.group(1)) if match else -1


def _read_metadata(path: Path) -> dict:
    try:
        metadata = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as error:  # ValueError: not UTF-8 or JSON
        raise DatasetError(f"{path}: unreadable ({one_line(error)})") from None
    if not isinstance(metadata, dict):
        raise DatasetError(f"{path}: expected a JSON object, found {type(metadata).__name__}")
    return {key: _json_field(value) for key, value in metadata.items()}


def read_minari_metadata(directory: Path) -> dict:
    """A Minari dataset directory's ``metadata.json``, decoded, without its episodes."""
    files = minari_files(directory)
    if files is None:
        raise DatasetError(f"{directory}: not a Minari dataset (no data/metadata.json)")
    return _read_metadata(files[0])


def _read_episodes(data_path: Path, parts: dict[str, list[np.ndarray]],
                   pointmaze: bool, origin: np.ndarray | None = None) -> int:
    """Append every episode's arrays to ``parts``; the number of episodes read."""
    with h5py.File(data_path, "r") as handle:
        names = sorted((n for n in handle if _episode_order(n) >= 0), key=_episode_order)
        if not names:
            raise DatasetError(f"{data_path}: no episode_<id> groups, not a Minari data file")
        shapes: dict[str, tuple] = {}
        for name in names:
            episode = handle[name]
            where = f"{data_path}: {name}"
            if not isinstance(episode, h5py.Group):
                raise DatasetError(f"{where}: an array, expected an episode group")
            for key in ("observations", *EPISODE_KEYS):
                if key not in episode:
                    raise DatasetError(f"{where}: missing required key '{key}'")
            observations = _observations(episode["observations"], where, pointmaze, origin)
            arrays = {key: _array(episode[key], where, key) for key in EPISODE_KEYS}
            for key in ("rewards", "terminations", "truncations"):  # (T, 1) as (T,)
                if arrays[key].ndim == 2 and arrays[key].shape[1] == 1:
                    arrays[key] = arrays[key][:, 0]
            steps = len(arrays["actions"])
            if len(observations) != steps + 1:
                raise DatasetError(f"{where}: key 'observations' has {len(observations)} rows, "
                                   f"expected {steps + 1} (actions + 1)")
            for key, values in (("observations", observations), *arrays.items()):
                if key != "observations" and len(values) != steps:
                    raise DatasetError(f"{where}: key '{key}' has {len(values)} rows, "
                                       f"'actions' has {steps}")
                if shapes.setdefault(key, values.shape[1:]) != values.shape[1:]:
                    raise DatasetError(f"{where}: key '{key}' has rows of shape "
                                       f"{values.shape[1:]}, earlier episodes {shapes[key]}")
            for key in ("terminations", "truncations"):
                flags = arrays[key]
                if flags.dtype.kind not in "biuf" or flags.ndim != 1:
                    raise DatasetError(f"{where}: key '{key}' has dtype {flags.dtype} and shape "
                                       f"{flags.shape}, expected one 0/1 flag per step")
                bad = np.flatnonzero((flags != 0) & (flags != 1))
                if bad.size:
                    value = flags[bad[0]].item()
                    raise DatasetError(f"{where}: key '{key}' has value {value!r} at step "
                                       f"{bad[0]}, expected a 0/1 flag")
            if steps and not (arrays["terminations"][-1] or arrays["truncations"][-1]):
                # An episode cut without a flag: a truncation, so no view joins it to the next.
                arrays["truncations"] = arrays["truncations"].astype(bool)
                arrays["truncations"][-1] = True
            for key, values in arrays.items():
                parts[key].append(values)
            parts["observations"].append(observations[:-1])
            parts["next_observations"].append(observations[1:])
    return len(names)


def read_minari(directory: Path) -> tuple[Rows, dict]:
    """Rows and metadata (``metadata.json`` with its JSON-string fields decoded)."""
    directory = Path(directory)
    metadata = read_minari_metadata(directory)
    data_path = minari_files(directory)[1]
    data_format = metadata.get("data_format", "hdf5")
    if data_format != "hdf5":
        raise DatasetError(f"{directory}: Minari data_format {data_format!r} is not supported "
                           "(only hdf5)")
    if not data_path.is_file():
        raise DatasetError(f"{data_path}: missing, the Minari dataset has no data file")
    parts: dict[str, list[np.ndarray]] = {key: [] for key in
                                          ("observations", "next_observations", *EPISODE_KEYS)}
    try:
        episodes = _read_episodes(data_path, parts, _is_pointmaze(metadata),
                                  _antmaze_origin(metadata))
    except HDF5_ERRORS as error:
        raise DatasetError(f"{data_path}: damaged or unreadable HDF5 file "
                           f"({one_line(error)})") from None
    expected = metadata.get("total_episodes")
    if isinstance(expected, int) and episodes < expected:
        raise DatasetError(f"{data_path}: {episodes} episodes, but metadata.json says "
                           f"{expected} (an incomplete download?)")
    flat = {key: np.concatenate(values) for key, values in parts.items()}
    terminals = flat.pop("terminations").astype(bool)
    truncations = flat.pop("truncations").astype(bool)
    rows = {**flat, "terminals": terminals, "timeouts": truncations & ~terminals}
    return rows, metadata


def env_id_of(metadata: dict) -> str | None:
    spec = metadata.get("env_spec")
    return spec.get("id") if isinstance(spec, dict) else None


def max_episode_steps_of(metadata: dict) -> int | None:
    spec = metadata.get("env_spec")
    steps = spec.get("max_episode_steps") if isinstance(spec, dict) else None
    return steps if isinstance(steps, int) and steps > 0 else None


def action_bound_of(metadata: dict) -> float | None:
    """The symmetric bound of a Box action space, when the serialised space says so."""
    space = metadata.get("action_space")
    if not isinstance(space, dict) or space.get("type") != "Box":
        return None
    try:
        high = np.asarray(space.get("high", []), dtype=np.float64)
        low = np.asarray(space.get("low", []), dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return None
    if high.size and np.allclose(high, high.flat[0]) and np.allclose(low, -high):
        return float(high.flat[0])
    return None
