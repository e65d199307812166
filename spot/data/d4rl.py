"""D4RL's flat HDF5 layout: reading with h5py alone (not the ``d4rl`` package), and writing.

A D4RL file holds one length-N dataset per key, slash-joined for groups (``infos/qpos``,
``metadata/algorithm``). Only the keys training needs are read into memory; scalar
``metadata/*`` entries are kept as metadata.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import h5py
import numpy as np

from spot.data.dataset import Rows
from spot.errors import DatasetError

ROW_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations")


def _scalar(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_d4rl_hdf5(path: str | Path) -> tuple[Rows, dict]:
    """Rows and scalar metadata of a D4RL-layout HDF5 file."""
    path = str(path)
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"{path}: not a readable HDF5 file ({error})") from None
    rows: Rows = {}
    metadata: dict = {}
    with handle:
        for key in ROW_KEYS:
            if key in handle:
                node = handle[key]
                if not isinstance(node, h5py.Dataset):
                    raise DatasetError(f"{path}: key '{key}' is a group, expected an array")
                try:
                    rows[key] = node[()]
                except (OSError, TypeError, ValueError) as error:
                    raise DatasetError(f"{path}: key '{key}' cannot be read ({error})") from None
        if "metadata" in handle and isinstance(handle["metadata"], h5py.Group):
            def collect(name, node):
                if isinstance(node, h5py.Dataset) and node.shape == ():
                    metadata[name] = _scalar(node[()])
            handle["metadata"].visititems(collect)
    return rows, metadata


def write_d4rl_hdf5(path: str | Path, arrays: dict[str, np.ndarray], metadata: dict) -> None:
    """Write ``arrays`` (slash-joined keys) and ``metadata/<key>`` scalars, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with h5py.File(temporary, "w") as handle:
        for key, value in arrays.items():
            handle.create_dataset(key, data=value, compression="gzip", compression_opts=4)
        for key, value in metadata.items():
            handle.create_dataset(f"metadata/{key}",
                                  data=str(value) if isinstance(value, str) else value)
    os.replace(temporary, path)


ANTMAZE_FILES = {
    "umaze": "Ant_maze_u-maze_noisy_multistart_False_multigoal_False_sparse",
    "umaze-diverse": "Ant_maze_u-maze_noisy_multistart_True_multigoal_True_sparse",
    "medium-play": "Ant_maze_big-maze_noisy_multistart_True_multigoal_False_sparse",
    "medium-diverse": "Ant_maze_big-maze_noisy_multistart_True_multigoal_True_sparse",
    "large-play": "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_False_sparse",
    "large-diverse": "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_True_sparse",
}
_LOCOMOTION = re.compile(r"^(halfcheetah|hopper|walker2d|ant)-([a-z-]+)-v([12])$")
_ANTMAZE = re.compile(r"^antmaze-([a-z-]+)-v([02])$")


def d4rl_file_name(name: str) -> str | None:
    """The file name D4RL caches dataset ``name`` under (the basename of its download URL)."""
    if match := _LOCOMOTION.match(name):
        env, level, version = match.groups()
        return f"{env}_{level.replace('-', '_')}-v{version}.hdf5"
    if (match := _ANTMAZE.match(name)) and match.group(1) in ANTMAZE_FILES:
        stem = ANTMAZE_FILES[match.group(1)]
        return f"{stem}_fixed.hdf5" if match.group(2) == "2" else f"{stem}.hdf5"
    return None


def d4rl_dirs() -> list[Path]:
    """Where D4RL keeps downloaded files: ``$D4RL_DATASET_DIR``, then ``~/.d4rl/datasets``."""
    dirs = [Path(os.environ["D4RL_DATASET_DIR"])] if os.environ.get("D4RL_DATASET_DIR") else []
    return dirs + [Path.home() / ".d4rl" / "datasets"]


def find_d4rl_file(name: str) -> Path | None:
    """The local file of D4RL dataset ``name``; None if the name is not a D4RL name."""
    file_name = d4rl_file_name(name)
    if file_name is None:
        return None
    for directory in d4rl_dirs():
        if (directory / file_name).is_file():
            return directory / file_name
    looked = ", ".join(str(d) for d in d4rl_dirs())
    raise DatasetError(f"{name}: D4RL file {file_name} not found (looked in {looked}; "
                       "set D4RL_DATASET_DIR or pass the file's path)")


def name_from_file(path: Path) -> str:
    """``hopper_medium_replay-v2.hdf5`` -> ``hopper-medium-replay-v2``; other names kept."""
    stem = path.name.removesuffix(".hdf5").removesuffix(".h5")
    for level, antmaze_stem in ANTMAZE_FILES.items():
        if stem in (antmaze_stem, f"{antmaze_stem}_fixed"):
            return f"antmaze-{level}-v{2 if stem.endswith('_fixed') else 0}"
    return stem.replace("_", "-")
