"""D4RL's flat HDF5 layout: reading with h5py alone (not the ``d4rl`` package), and writing.

A D4RL file holds one length-N dataset per key, slash-joined for groups (``infos/qpos``,
``metadata/algorithm``). Only the keys training needs are read into memory; scalar
``metadata/*`` entries are kept as metadata. Every other key (``infos/*``, antmaze's
``infos/goal``, the behaviour policy's weights) is left on disk.
"""
from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from spot.data.dataset import Rows
from spot.errors import DatasetError

ROW_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations")
# What h5py raises on a damaged file: OSError for unreadable blocks, RuntimeError and KeyError
# for corrupt object headers and heaps, ValueError/TypeError for unreadable types.
HDF5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)


OLD_LAYOUT = ("a Minari dataset in the layout before Minari 0.5 (main_data.hdf5 without "
              "metadata.json), which is not read; download it again with minari>=0.5")


def one_line(error: BaseException) -> str:
    """An exception's text on one line, for a `DatasetError` message."""
    return " ".join(str(error).split()) or type(error).__name__


def metadata_scalar(value):
    """An HDF5 metadata scalar as Python: bytes decoded, numpy scalars unwrapped."""
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_d4rl_hdf5(path: str | Path) -> tuple[Rows, dict]:
    """Rows and scalar metadata of a D4RL-layout HDF5 file."""
    path = str(path)
    try:
        handle = h5py.File(path, "r")
    except HDF5_ERRORS as error:
        raise DatasetError(f"{path}: not a readable HDF5 file ({one_line(error)})") from None
    rows: Rows = {}
    metadata: dict = {}
    key = None
    try:
        with handle:
            if "observations" not in handle and any(name.startswith("episode_")
                                                    for name in handle):
                parent = Path(path).parent  # data/, or the dataset's directory
                if not any((d / "metadata.json").is_file() for d in (parent, parent.parent)):
                    raise DatasetError(f"{path}: {OLD_LAYOUT}")
                raise DatasetError(f"{path}: a Minari main_data.hdf5, not a D4RL file; pass "
                                   "the Minari dataset's directory instead")
            for key in ROW_KEYS:
                if key in handle:
                    node = handle[key]
                    if not isinstance(node, h5py.Dataset):
                        raise DatasetError(f"{path}: key '{key}' is a group, expected an array")
                    rows[key] = node[()]
            key = None
            if "metadata" in handle and isinstance(handle["metadata"], h5py.Group):
                def collect(name, node):
                    if isinstance(node, h5py.Dataset) and node.shape == ():
                        metadata[name] = metadata_scalar(node[()])
                handle["metadata"].visititems(collect)
    except HDF5_ERRORS as error:
        where = f"key '{key}' cannot be read" if key else "damaged HDF5 file"
        raise DatasetError(f"{path}: {where} ({one_line(error)})") from None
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


# D4RL caches a download as the basename of its URL (d4rl/infos.py, d4rl/locomotion).
LOCOMOTION_ENVS = ("halfcheetah", "hopper", "walker2d", "ant")
LOCOMOTION_LEVELS = ("random", "medium", "expert", "medium-replay", "full-replay",
                     "medium-expert")
_V0_MEDIUM_REPLAY = {"halfcheetah": "halfcheetah_mixed", "hopper": "hopper_mixed",
                     "walker2d": "walker_mixed", "ant": "ant_mixed"}
ANTMAZE_FILES = {
    "umaze": "Ant_maze_u-maze_noisy_multistart_False_multigoal_False_sparse",
    "umaze-diverse": "Ant_maze_u-maze_noisy_multistart_True_multigoal_True_sparse",
    "medium-play": "Ant_maze_big-maze_noisy_multistart_True_multigoal_False_sparse",
    "medium-diverse": "Ant_maze_big-maze_noisy_multistart_True_multigoal_True_sparse",
    "large-play": "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_False_sparse",
    "large-diverse": "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_True_sparse",
}
# The deprecated antmaze v1 files used other maze names.
_ANTMAZE_V1_MAZES = {"u-maze": "umaze", "big-maze": "medium", "hardest-maze": "large"}


def _d4rl_files() -> dict[str, str]:
    files = {}
    for env in LOCOMOTION_ENVS:
        for level in LOCOMOTION_LEVELS:
            stem = f"{env}_{level.replace('-', '_')}"
            for version in (1, 2):
                files[f"{env}-{level}-v{version}"] = f"{stem}-v{version}.hdf5"
            if level == "medium-replay":
                files[f"{env}-{level}-v0"] = f"{_V0_MEDIUM_REPLAY[env]}.hdf5"
            elif level != "full-replay":
                files[f"{env}-{level}-v0"] = f"{stem}.hdf5"
    files["ant-random-expert-v0"] = "ant_random_expert.hdf5"
    for level, stem in ANTMAZE_FILES.items():
        files[f"antmaze-{level}-v0"] = f"{stem}.hdf5"
        files[f"antmaze-{level}-v2"] = f"{stem}_fixed.hdf5"
        v1_stem = stem
        for old, new in _ANTMAZE_V1_MAZES.items():
            v1_stem = v1_stem.replace(f"_{old}_", f"_{new}_")
        files[f"antmaze-{level}-v1"] = f"{v1_stem}.hdf5"
    return files


D4RL_FILES = _d4rl_files()
_NAMES_BY_FILE = {file_name: name for name, file_name in D4RL_FILES.items()}


def d4rl_file_name(name: str) -> str | None:
    """The file name D4RL caches dataset ``name`` under (the basename of its download URL)."""
    return D4RL_FILES.get(name)


def max_episode_steps_of(name: str) -> int:
    """D4RL's time limit for ``name``, used only by files without ``timeouts``."""
    return 700 if name.startswith("antmaze-umaze") else 1000


def d4rl_dirs() -> list[Path]:
    """Where D4RL keeps downloaded files: ``$D4RL_DATASET_DIR``, then ``~/.d4rl/datasets``."""
    dirs = []
    if os.environ.get("D4RL_DATASET_DIR"):
        dirs.append(Path(os.environ["D4RL_DATASET_DIR"]).expanduser())
    default = Path.home() / ".d4rl" / "datasets"
    return dirs + ([default] if default not in dirs else [])


def find_d4rl_file(name: str) -> Path | None:
    """The local file of D4RL dataset ``name``; None if the name is not a D4RL name."""
    file_name = d4rl_file_name(name)
    if file_name is None:
        return None
    for directory in d4rl_dirs():
        # D4RL's own file name, or the id itself as mirrors and CORL save them.
        for candidate in (file_name, f"{name}.hdf5"):
            if (directory / candidate).is_file():
                return directory / candidate
    looked = ", ".join(str(d) for d in d4rl_dirs())
    raise DatasetError(f"{name}: D4RL file {file_name} (or {name}.hdf5) not found (looked in "
                       f"{looked}; set D4RL_DATASET_DIR or pass the file's path)")


def d4rl_file_dataset_name(path: Path) -> str:
    """The name `spot.data.load` gives a D4RL-layout file, read without its rows: its
    ``metadata/dataset_id`` (the zoo writes one, ``zoo/hopper-medium`` also in a size variant's
    file), else its file name's (`name_from_file`)."""
    try:
        with h5py.File(path, "r") as handle:
            node = handle.get("metadata/dataset_id")
            if isinstance(node, h5py.Dataset) and node.shape == ():
                return str(metadata_scalar(node[()]))
    except HDF5_ERRORS:
        pass  # loading the file says what is wrong with it
    return name_from_file(path)


def name_from_file(path: Path) -> str:
    """``hopper_medium_replay-v2.hdf5`` -> ``hopper-medium-replay-v2``; other names kept."""
    if path.name in _NAMES_BY_FILE:
        return _NAMES_BY_FILE[path.name]
    stem = path.name.removesuffix(".hdf5").removesuffix(".h5")
    return stem.replace("_", "-")
