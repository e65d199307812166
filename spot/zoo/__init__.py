"""The dataset zoo's generation: D4RL-style datasets made here, where none can be downloaded.

This package sits above the trainer (its recipes train SAC behaviour runs through it) and
below the commands; `spot.data` reads what it makes (`spot.data.zoo`) and never imports it.
Every caller that trains or reads a zoo dataset makes it first with `ensure`:

    >>> from spot import data, zoo
    >>> zoo.ensure("zoo/hopper-random", size=20000)   # generated once, then cached
    >>> dataset = data.load("zoo/hopper-random", size=20000)

Recipes: `spot.zoo.locomotion` (HalfCheetah, Hopper, Walker2d: random, medium, medium-replay,
expert, medium-expert) and `spot.zoo.antmaze` (D4RL's six AntMaze datasets). Shared:
`spot.zoo.collect` (policies that act bit for bit alike on every machine, D4RL's rollout),
`spot.zoo.manifest` (what was recorded and `verify`) and `spot.zoo.card` (the dataset card).
"""
from __future__ import annotations

from pathlib import Path

from spot.data.zoo import parse_zoo_id, split_variant, zoo_path
from spot.runs import make_once
from spot.zoo import antmaze, locomotion


def _recipe(dataset_id: str):
    """The recipe module that makes zoo dataset ``dataset_id``."""
    family, _ = parse_zoo_id(split_variant(dataset_id)[0])
    return antmaze if family == "antmaze" else locomotion


def is_zoo(source: str | None) -> bool:
    return source is not None and source.startswith("zoo/")


def generate(dataset_id: str, size: int | None = None, progress: bool = True) -> Path:
    """Generate zoo dataset ``dataset_id`` (``size`` rows; 1M by default) into the cache."""
    return _recipe(dataset_id).generate(dataset_id, size, progress)


def ensure(source: str | None, size: int | None = None, progress: bool = True) -> Path | None:
    """Make zoo dataset ``source`` if it is not cached yet (one process generates it, the
    others wait for it); its file. Any other source (None: a run without data) is left to
    `spot.data.load`: None."""
    if not is_zoo(source):
        return None
    return make_once(zoo_path(source, size), lambda: generate(source, size, progress))


def record(dataset_id: str, progress: bool = False) -> dict:
    """Add a generated full-size dataset's statistics and checksum to the manifest (a
    locomotion medium-replay file's actions are shipped too)."""
    return _recipe(dataset_id).record(dataset_id, progress)


def unavailable(dataset_id: str, size: int | None = None) -> str | None:
    """Why zoo dataset ``dataset_id`` cannot be made here, or None when it is cached or can
    be generated."""
    return _recipe(dataset_id).unavailable(dataset_id, size)
