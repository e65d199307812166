"""Datasets: every source (D4RL file, Minari dataset, the local zoo) becomes one `Dataset`.

    >>> from spot import data
    >>> dataset = data.load("zoo/hopper-random", size=20000)     # made by spot.zoo.ensure
    >>> dataset = data.load("hopper-medium-replay-v2")           # $D4RL_DATASET_DIR
    >>> dataset = data.load("minari:mujoco/hopper/medium-v0")    # $MINARI_DATASETS_PATH
    >>> data.normalized_score(dataset, [1500.0])
"""
from __future__ import annotations

import difflib
import math
import numbers
import os
import re
from pathlib import Path

from spot.data.d4rl import (
    D4RL_FILES,
    OLD_LAYOUT,
    d4rl_file_dataset_name,
    find_d4rl_file,
    max_episode_steps_of,
    name_from_file,
    read_d4rl_hdf5,
)
from spot.data.dataset import (
    VIEWS,
    Dataset,
    episode_returns,
    make_view,
    unflagged_ends,
    validate_rows,
    with_timeouts,
)
from spot.data.minari import (
    action_bound_of,
    env_id_of,
    find_minari_dir,
    has_old_layout,
    is_minari_dir,
    minari_files,
    minari_root,
    read_minari,
    read_minari_metadata,
)
from spot.data.minari import max_episode_steps_of as minari_max_episode_steps
from spot.data.scores import D4RL_REF_SCORES, normalized_score
from spot.data.zoo import content_checksum, zoo_file, zoo_ids
from spot.envs import ANTMAZE_ENVS, ENVS, env_of, family_of, recorded_model
from spot.errors import DatasetError

__all__ = ["Dataset", "data_checksum", "dataset_row", "load", "load_views", "normalized_score",
           "VIEWS"]


def _read(source: str, size: int | None):
    """(rows, metadata, name, path, source kind) for any dataset source string."""
    if source.startswith("zoo/"):
        path = zoo_file(source, size)
        rows, metadata = read_d4rl_hdf5(path)
        return rows, metadata, source, path, "zoo"
    if size is not None:
        raise DatasetError(f"{source}: --size applies to zoo datasets only")
    if source.startswith("minari:"):
        directory = find_minari_dir(source.removeprefix("minari:"))
        rows, metadata = read_minari(directory)
        return rows, metadata, source, directory, "minari"
    path = Path(source).expanduser()
    if is_minari_dir(path):
        rows, metadata = read_minari(path)
        return rows, metadata, _minari_name(metadata, path), path, "minari"
    if path.is_file():
        rows, metadata = read_d4rl_hdf5(path)
        kind = "zoo" if metadata.get("source") == "zoo" else "d4rl"
        name = metadata.get("dataset_id") or name_from_file(path)
        if not isinstance(name, str):
            raise DatasetError(f"{path}: its metadata names the dataset {name!r}, expected a "
                               "string id")
        return rows, metadata, name, path, kind
    if has_old_layout(path):
        raise DatasetError(f"{source}: {OLD_LAYOUT}")
    if path.is_dir():
        raise DatasetError(f"{source}: a directory but not a Minari dataset (no "
                           "data/metadata.json); pass a D4RL .hdf5 file or a Minari dataset's "
                           "directory")
    found = find_d4rl_file(source)
    if found is not None:
        rows, metadata = read_d4rl_hdf5(found)
        return rows, metadata, source, found, "d4rl"
    if _MINARI_ID.fullmatch(source):  # mujoco/hopper/medium-v0, D4RL/antmaze/umaze-v1
        directory = minari_root() / source
        if is_minari_dir(directory) or has_old_layout(directory):  # nothing else fits
            return _read(f"minari:{source}", size)  # find_minari_dir says what it is
        raise DatasetError(f"{source}: no such file or directory, and no Minari dataset "
                           f"minari:{source} under {minari_root()} (set MINARI_DATASETS_PATH "
                           "or download it with minari)")
    close = difflib.get_close_matches(source, [*D4RL_FILES, *zoo_ids()], n=1)
    if path.suffix in (".hdf5", ".h5") or "/" in source or os.sep in source:
        hint = ("" if path.suffix in (".hdf5", ".h5") else
                f" (as a Minari id: minari:{source})" if _VERSION_SUFFIX.search(source) else
                f" (did you mean {close[0]}?)" if close else
                " (a Minari id without -vN needs the minari: prefix)")
        raise DatasetError(f"{source}: no such file or directory{hint}")
    hint = f" (did you mean {close[0]}?)" if close else ""
    raise DatasetError(f"unknown dataset {source!r}{hint}: not a file, a Minari directory, a D4RL "
                       "name (hopper-medium-v2), a minari: id or a zoo/ id (zoo/hopper-random)")


def _minari_name(metadata: dict, directory: Path) -> str:
    return f"minari:{metadata.get('dataset_id', directory.name)}"


_VERSION_SUFFIX = re.compile(r"-v\d+$")
# A Minari dataset id: namespace/name/dataset-vN (two slashes or more, a version at the end)
_MINARI_ID = re.compile(r"[\w.-]+(/[\w.-]+)+/[\w.-]+-v\d+")


def dataset_row(source: str) -> str:
    """The ``<env>-<level>`` a source is a copy of, read from its name alone (no rows), for
    per-dataset defaults such as SPOT's lambda: ``hopper-medium`` for ``hopper-medium-v2``,
    ``zoo/hopper-medium`` and ``~/.d4rl/datasets/hopper_medium-v2.hdf5``; ``antmaze-umaze``
    for ``minari:D4RL/antmaze/umaze-v1`` and D4RL's
    ``Ant_maze_u-maze_noisy_multistart_False_multigoal_False_sparse.hdf5``. Minari's own
    datasets are no copy of a D4RL one (its ``mujoco/hopper/medium-v0`` is near D4RL's expert
    level): ``mujoco-hopper-medium``. A source that cannot be read gives its last path
    component (loading it says why)."""
    name = source
    path = Path(source).expanduser()
    if _MINARI_ID.fullmatch(source) and not path.exists():  # loads as minari:<id>
        name = f"minari:{source}"
    try:
        if is_minari_dir(path):
            name = _minari_name(read_minari_metadata(path), path)
        elif path.is_file():
            name = d4rl_file_dataset_name(path)
        elif path.suffix in (".hdf5", ".h5"):
            name = name_from_file(path)
    except (DatasetError, OSError):
        pass
    if name.startswith("minari:"):
        parts = _VERSION_SUFFIX.sub("", name.removeprefix("minari:")).split("/")
        return "-".join(parts[1:] if parts[0] == "D4RL" else parts)
    return _VERSION_SUFFIX.sub("", name.split("/")[-1])


def load(source: str, view: str = "qlearning", size: int | None = None) -> Dataset:
    """Load, validate and view a dataset.

    ``source`` is a D4RL HDF5 path or name, a Minari directory or ``minari:<id>`` (``<id>``
    alone where it ends in ``-vN``), or a zoo id
    ``zoo/<env>-<level>`` (once `spot.zoo.ensure` has made it; ``size`` picks a smaller
    variant).
    ``view`` is ``qlearning`` (D4RL's ``qlearning_dataset``) or ``transitions``.
    """
    return load_views(source, (view,), size)[view]


def load_views(source: str, views: tuple[str, ...] = VIEWS,
               size: int | None = None) -> dict[str, Dataset]:
    """`load` for several views of one dataset, read and validated once: {view: Dataset}."""
    for view in views:
        if view not in VIEWS:
            raise DatasetError(f"unknown dataset view {view!r}; choose one of: "
                               f"{', '.join(VIEWS)}")
    rows, metadata, name, path, kind = _read(source, size)
    env_id = metadata.get("env_id") or env_id_of(metadata)
    if env_id is not None and not isinstance(env_id, str):
        raise DatasetError(f"{path}: its metadata names the env {env_id!r}, expected a string id")
    family = family_of(env_id) if env_id else family_of(name)
    info = ENVS.get(family)
    env = env_of(family, name, env_id)
    shapes = info or ANTMAZE_ENVS.get(env)  # AntMaze: its maze's evaluation env
    action_bound = info.max_action if info else action_bound_of(metadata)
    rows = validate_rows(rows, str(path), obs_dim=shapes and shapes.obs_dim,
                         act_dim=shapes and shapes.act_dim, action_bound=action_bound)
    ref_min, ref_max = metadata.get("ref_min_score"), metadata.get("ref_max_score")
    if kind == "minari" and family == "antmaze":
        # Minari's AntMaze references (and returns) count steps near the goal, on an env that
        # goes on after it: not D4RL's 0/1 success, so neither scale applies.
        ref_min = ref_max = ref_source = None
    elif ref_min is None or ref_max is None:
        # D4RL's references for the file's family; for Minari only where its v5 body is the
        # one D4RL scored (Minari's Ant-v5 has other observations and a contact cost).
        comparable = kind != "minari" or family in ENVS
        ref_min, ref_max = (D4RL_REF_SCORES.get(family, (None, None)) if comparable
                            else (None, None))
        ref_source = "d4rl" if ref_min is not None else None
    else:
        _check_reference_scores(ref_min, ref_max, path)
        ref_source = "metadata"
    max_episode_steps = (info.max_episode_steps if info else None) \
        or minari_max_episode_steps(metadata) or max_episode_steps_of(name)
    # The qlearning view follows D4RL exactly (its own counter when a file has no timeouts);
    # the transitions view and the returns use the time-limit ends inferred from the file.
    # D4RL's AntMaze terminals mark the goal rows inside episodes; a Minari file's episodes
    # are groups of their own, so a terminal there is an episode's end
    ends_at_terminals = family != "antmaze" or kind == "minari"
    unflagged = unflagged_ends(rows)  # episode ends the file did not mark
    episode_rows = with_timeouts(rows, max_episode_steps, ends_at_terminals, cuts=unflagged)
    episode_rows = {**episode_rows, "timeouts": episode_rows["timeouts"] | unflagged}
    common = dict(  # the views share these (read-only) values
        name=name,
        env_name=info.gym_id if info else env_id,
        family=family,
        source=kind,
        path=str(path),
        ref_min_score=None if ref_min is None else float(ref_min),
        ref_max_score=None if ref_max is None else float(ref_max),
        episode_returns=episode_returns(episode_rows, ends_at_terminals),
        rows=len(rows["observations"]),
        metadata={**{k: v for k, v in metadata.items() if not isinstance(v, dict | list)},
                  "ref_source": ref_source, "timeouts_inferred": "timeouts" not in rows,
                  "unflagged_ends": int(unflagged.sum())},
        env_model=recorded_model(family, kind, env_id),
        env=env,
    )
    datasets = {}
    for view in views:
        transitions = make_view(rows if view == "qlearning" else episode_rows, view,
                                max_episode_steps)
        if not len(transitions["observations"]):
            raise DatasetError(f"{path}: no transitions in its {view} view (every row is a "
                               "timeout or the last row)")
        datasets[view] = Dataset(**transitions, view=view, **common)
    return datasets


def _check_reference_scores(ref_min, ref_max, path: Path) -> None:
    """A file's own reference returns: two finite numbers, apart (a score divides by their
    difference)."""
    for key, value in (("ref_min_score", ref_min), ("ref_max_score", ref_max)):
        try:
            finite = (isinstance(value, numbers.Real) and not isinstance(value, bool)
                      and math.isfinite(value))
        except OverflowError:  # an integer past float's range
            finite = False
        if not finite:
            raise DatasetError(f"{path}: metadata {key} is {value!r}, expected a finite number")
    if ref_min == ref_max:
        raise DatasetError(f"{path}: metadata ref_min_score and ref_max_score are both "
                           f"{ref_min!r}; no score can be normalised against them")


def data_checksum(dataset: Dataset) -> str | None:
    """SHA-256 over the arrays of the file ``dataset`` was read from (for a zoo file the
    manifest's ``checksum``); a run records it, so that a report can tell which file of a
    name its runs trained on. None when the file is gone."""
    path = Path(dataset.path)
    if dataset.source == "minari" and (files := minari_files(path)) is not None:
        path = files[1]
    return content_checksum(path) if path.is_file() else None
