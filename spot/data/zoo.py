"""The local zoo's files as a reader sees them: ids, where each file is cached, the manifest.

Ids are ``zoo/<env>-<level>`` (``zoo/hopper-random``), cached as D4RL-layout HDF5 files under
``$SPOT_DATA_DIR`` (default ``~/.cache/spot/datasets``). Making them is `spot.zoo`'s work (the
generation package, above the trainer); this module only finds and reads what it made, so
that `spot.data` never imports upward. ``zoo_file`` names a file that is not generated yet
and the command that makes it.
"""
from __future__ import annotations

import difflib
import hashlib
import json
import os
import re
from pathlib import Path

import h5py
import numpy as np

from spot.data.d4rl import HDF5_ERRORS, one_line
from spot.envs import ENVS
from spot.errors import DatasetError
from spot.paths import REPRODUCTIONS

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")
# D4RL's six AntMaze datasets (zoo/antmaze-umaze, ...), the AntMaze recipe's
ANTMAZE_LEVELS = ("umaze", "umaze-diverse", "medium-play", "medium-diverse", "large-play",
                  "large-diverse")
FULL_SIZE = 1_000_000
RECIPE_VERSION = 1

# The seed of the recipe's own SAC behaviour run (another seed's run is a ``-sac<S>`` variant).
BEHAVIOR_SEED = 0
_ZOO_ID = re.compile(r"^zoo/([a-z0-9]+)-([a-z-]+)$")


def assets_dir() -> Path:
    """The shipped behaviour policies, medium-replay actions and the manifest: in the
    repository beside the paper specs, or ``$SPOT_ZOO_ASSETS``."""
    return Path(os.environ.get("SPOT_ZOO_ASSETS") or REPRODUCTIONS / "zoo")


def manifest_path() -> Path:
    return assets_dir() / "manifest.json"


def zoo_dir() -> Path:
    if os.environ.get("SPOT_DATA_DIR"):
        return Path(os.environ["SPOT_DATA_DIR"])
    return Path.home() / ".cache" / "spot" / "datasets"


def levels_of(family: str) -> tuple[str, ...]:
    """The zoo's levels of an env family (AntMaze's are its datasets); none for others."""
    return ANTMAZE_LEVELS if family == "antmaze" else LEVELS if family in ENVS else ()


def zoo_ids() -> list[str]:
    return [f"zoo/{env}-{level}" for env in (*ENVS, "antmaze") for level in levels_of(env)]


def parse_zoo_id(dataset_id: str) -> tuple[str, str]:
    """(family, level) of a zoo id: ('hopper', 'medium-replay'), ('antmaze', 'umaze-diverse')."""
    match = _ZOO_ID.match(dataset_id)
    if not match or match.group(2) not in levels_of(match.group(1)):
        close = difflib.get_close_matches(dataset_id, zoo_ids(), n=1)
        hint = f"did you mean {close[0]}? " if close else ""
        raise DatasetError(f"unknown zoo dataset {dataset_id!r}; {hint}zoo ids are: "
                           f"{', '.join(zoo_ids())}")
    return match.group(1), match.group(2)


# A variant of the recipe's medium or expert file, never recorded in the manifest and made on
# first use like the recipe's files: the fidelity issue's tests of what in a file makes it
# what it is. ``-std<K>``: collected with the policy's std scaled by K
# (zoo/walker2d-medium-std1.5), the behaviour's spread. ``-sac<S>`` (medium only): collected
# from the first in-band snapshot of another SAC run of the recipe, seeded S
# (zoo/walker2d-medium-sac1, trained by `spot datasets train-behavior walker2d --seed 1`): the
# snapshot the file comes from.
_VARIANT_ID = re.compile(r"^(zoo/[a-z0-9]+-(?:medium|expert))(?:-sac(\d+))?"
                         r"(?:-std(\d+(?:\.\d+)?))?$")


def parse_variant(dataset_id: str) -> tuple[str, float, int | None]:
    match = _VARIANT_ID.match(dataset_id)
    if match is None or match.group(2) is None and match.group(3) is None:
        return dataset_id, 1.0, None
    scale = 1.0 if match.group(3) is None else float(match.group(3))
    if scale <= 0:
        raise DatasetError(f"{dataset_id}: a std scale must be positive")
    seed = None if match.group(2) is None else int(match.group(2))
    if seed is not None and not match.group(1).endswith("-medium"):
        raise DatasetError(f"{dataset_id}: another SAC run's snapshot (-sac<seed>) is a medium "
                           "variant only")
    if seed == BEHAVIOR_SEED:
        raise DatasetError(f"{dataset_id}: seed {BEHAVIOR_SEED} is the recipe's own SAC run; "
                           f"that file is {match.group(1)}")
    return match.group(1), scale, seed


def split_variant(dataset_id: str) -> tuple[str, float]:
    """(the recipe's id, the std scale): ('zoo/walker2d-medium', 1.5) for
    'zoo/walker2d-medium-std1.5', (dataset_id, 1.0) for a recipe id."""
    recipe_id, scale, _ = parse_variant(dataset_id)
    return recipe_id, scale


def variant_sac_seed(dataset_id: str) -> int | None:
    """The seed of the SAC run whose snapshot a ``-sac<seed>`` variant comes from."""
    return parse_variant(dataset_id)[2]


def is_variant(dataset_id: str) -> bool:
    return parse_variant(dataset_id)[0] != dataset_id


def zoo_path(dataset_id: str, size: int | None = None) -> Path:
    recipe_id, std_scale, sac_seed = parse_variant(dataset_id)
    family, level = parse_zoo_id(recipe_id)
    suffix = ("" if sac_seed is None else f"-sac{sac_seed}") + (
        "" if std_scale == 1.0 else f"-std{std_scale:g}") + (
        "" if size in (None, FULL_SIZE) else f"-{size}")
    return zoo_dir() / "zoo" / f"{family}-{level}{suffix}.hdf5"


def zoo_file(dataset_id: str, size: int | None = None) -> Path:
    """The cached file of a zoo dataset; a `DatasetError` naming the command that makes it
    when it is not generated on this machine yet."""
    path = zoo_path(dataset_id, size)
    if not path.is_file():
        option = "" if size in (None, FULL_SIZE) else f" --size {size}"
        raise DatasetError(f"{dataset_id}{'' if not option else f' ({size:,} rows)'} is not "
                           f"generated on this machine ({path}); make it with: spot datasets "
                           f"generate {dataset_id}{option} (spot train and spot reproduce "
                           f"make it on first use)")
    return path


def content_checksum(path: Path) -> str:
    """SHA-256 over every array of an HDF5 file (names, dtypes, shapes, bytes), sorted by
    name: equal for equal data, whatever HDF5's own bookkeeping writes. A damaged array, also
    one no view reads (``infos/qpos``), is a `DatasetError` naming it."""
    digest = hashlib.sha256()
    name = None
    try:
        with h5py.File(path, "r") as handle:
            names = []
            handle.visititems(lambda key, node: names.append(key)
                              if isinstance(node, h5py.Dataset) else None)
            for name in sorted(names):
                value = np.asarray(handle[name][()])
                digest.update(f"{name}:{value.dtype.str}:{value.shape}".encode())
                digest.update(value.tobytes() if value.dtype.kind != "O"
                              else repr(value).encode())
    except HDF5_ERRORS as error:
        where = f"key '{name}' cannot be read" if name else "damaged HDF5 file"
        raise DatasetError(f"{path}: {where} ({one_line(error)})") from None
    return digest.hexdigest()


def read_manifest() -> dict:
    if manifest_path().is_file():
        return json.loads(manifest_path().read_text())
    return {"recipe_version": RECIPE_VERSION, "envs": {}, "datasets": {}}


def policy_path(family: str, level: str) -> Path:
    return assets_dir() / "policies" / f"{family}-{level}.pt"


# medium-replay ships as the SAC run's actions: replayed through the run's own environment
# feed, they rebuild its buffer on any machine, while the run itself repeats only where
# torch's kernels sum its gradient steps in the same order (AVX2 CPUs agreed, AVX-512 not).
def action_log_path(family: str) -> Path:
    return assets_dir() / "replays" / f"{family}-medium-replay-actions.npy.gz"
