"""Reproduction specs -> a grid of runs -> an executor.

A spec (``reproductions/<name>.yaml``) declares methods, dataset rows, per-dataset
hyperparameters (for every method, or a method's own ``per_dataset``), the paper's numbers
and profiles (smoke / quick / paper) that set the data source, steps and seeds. `expand`
turns a spec and a profile into cells, one per (method, dataset, seed), each in a run
directory named by its resolved config (see `spot.runs`); `run_grid` trains the runs that
are not finished, resuming interrupted ones, and keeps going when one fails.

With ``members`` K > 1 (a profile key, or ``spot reproduce --members``) the seeds of a cell are
packed K at a time into one run on the member axis: one process trains K independent learners,
which is how a GPU trains a whole row of seeds in about the time of one. Member k of such a
run is seed ``seed + k``: the same learner statistically as the K = 1 run of that seed, not the
same numbers, so packed and unpacked runs live in different directories.
"""
from __future__ import annotations

import dataclasses
import os
import re
import string
import sys
import tempfile
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import yaml

from spot.errors import RunBusy, SpotError
from spot.paths import REPRODUCTIONS
from spot.runs import RunDir, run_hash

SPEC_KEYS = {"name": str, "title": str, "description": str, "methods": list, "datasets": list,
             "hyperparameters": dict, "paper": dict, "profiles": dict, "figure": str,
             "regression": dict}
# A method's ``paper`` is the column prefix of a wide paper file (``spot`` for ``spot_mean`` and
# ``spot_std``), or, for a long one (``dataset, score_mean, score_std`` and key columns), the
# values of its key columns: ``{method: BCQ, knob: phi, value: 0.05}``.
METHOD_KEYS = {"key": str, "algo": str, "label": str, "config": dict, "per_dataset": dict,
               "paper": (str, dict)}
PROFILE_KEYS = {"description": str, "data": str, "size": int, "steps": int, "seeds": list,
                "eval_every": int, "eval_episodes": int, "log_every": int, "agent": dict,
                "members": int, "families": dict}
# What a profile may set for one environment family's rows alone (AntMaze's evaluation).
FAMILY_KEYS = {"steps": int, "eval_every": int, "eval_episodes": int, "log_every": int,
               "agent": dict}
FAMILIES = ("halfcheetah", "hopper", "walker2d", "antmaze")
PAPER_KEYS = {"file": str, "suffix": str, "seeds": int}
REGRESSION_KEYS = {"tolerance": float, "expected_file": str}
PROFILES = ("smoke", "quick", "paper")
FIGURES = ("bars",)
PLACEHOLDERS = ("env", "level")  # what a profile's ``data`` may name


@dataclass
class Method:
    key: str
    algo: str
    label: str
    config: dict = field(default_factory=dict)
    per_dataset: dict = field(default_factory=dict)  # dataset row -> config for that row only
    paper: str | None = None


@dataclass
class Profile:
    name: str
    data: str
    steps: int
    seeds: list[int]
    description: str = ""
    size: int | None = None
    eval_every: int = 5000
    eval_episodes: int = 10
    log_every: int = 1000
    agent: dict = field(default_factory=dict)
    members: int = 1
    families: dict = field(default_factory=dict)  # family -> settings for its rows only

    def for_row(self, row: str) -> Profile:
        """This profile as it applies to one dataset row (``hopper-medium``)."""
        return self.for_family(_row_parts(row)[0])

    def for_family(self, family: str) -> Profile:
        """This profile for one environment family's rows: the family's settings, if it has
        any, over the profile's own (the agent settings merged key by key)."""
        settings = dict(self.families.get(family, {}))
        if not settings:
            return self
        agent = self.agent | settings.pop("agent", {})
        return dataclasses.replace(self, **settings, agent=agent, families={})

    @property
    def eval_interval(self) -> int:
        """Steps between evaluations as a run has them (at most its steps)."""
        return min(self.eval_every, self.steps)

    def trains_rows_on_their_own_data(self) -> bool:
        """Whether each row's runs train on that row's dataset: the data pattern names both
        {env} and {level}. Smoke's ``zoo/{env}-random`` does not (every row on random data),
        so its scores are not compared with the paper's."""
        names = {name for _, name, _, _ in string.Formatter().parse(self.data) if name}
        return {"env", "level"} <= names

    def schedule(self) -> str:
        """Steps and evaluation, for reports: '100,000 per run, evaluation every ...'."""
        def one(profile: Profile) -> str:
            return (f"{profile.steps:,} per run, evaluation every {profile.eval_interval:,} "
                    f"steps over {profile.eval_episodes} episodes")
        return "; ".join([one(self)] + [f"{family} rows: {one(self.for_family(family))}"
                                         for family in self.families])

    def late_span(self) -> str:
        """What a run's last 10 evaluations are, for reports: all of them in a run with 10 or
        fewer (then the score is not a late one)."""
        def one(profile: Profile) -> str:
            interval = profile.eval_interval
            evaluations = -(-profile.steps // interval)  # every interval, and at the end
            if evaluations == 1:
                return "its only evaluation (the whole run)"
            if evaluations <= 10:
                return f"all {evaluations} of its evaluations (the whole run)"
            span = profile.steps - (evaluations - 10) * interval  # from the 11th-last one
            return f"its last 10 evaluations (its last {span:,} steps)"
        return "; ".join([one(self)] + [f"on {family} rows {one(self.for_family(family))}"
                                        for family in self.families])


@dataclass
class Spec:
    name: str
    title: str
    methods: list[Method]
    datasets: list[str]
    profiles: dict[str, Profile]
    description: str = ""
    hyperparameters: dict = field(default_factory=dict)
    paper: dict = field(default_factory=dict)
    figure: str | None = None
    regression: dict = field(default_factory=dict)
    path: Path | None = None

    def profile(self, name: str) -> Profile:
        if name not in self.profiles:
            raise SpotError(f"spec {self.name} has no profile {name!r}; it has: "
                            f"{', '.join(self.profiles)}")
        return self.profiles[name]


@dataclass
class Cell:
    """One (method, dataset, seed) of the grid: member ``member`` of the run in ``run_dir``
    (member 0 of its own run unless seeds are packed), or a cell that cannot run (``skipped``
    says why)."""

    method: Method
    dataset: str
    seed: int
    source: str | None
    config: dict | None
    run_dir: Path | None
    skipped: str | None = None
    member: int = 0

    def result(self) -> dict | None:
        """This cell's entry in its run's ``result.json`` (None until the run has finished)."""
        result = RunDir(self.run_dir).result() if self.run_dir else None
        return result["members"][self.member] if result else None

    @property
    def status(self) -> str:
        if self.skipped:
            return "skipped"
        result = self.result()
        if result is not None:
            return "diverged" if result["diverged"] else "finished"
        run = RunDir(self.run_dir)
        if run.failure() is not None:
            return "failed"
        return "interrupted" if run.checkpoint_path.is_file() else "pending"

    @property
    def run_label(self) -> str:
        """The run's method, dataset and seeds, for progress lines."""
        return f"{self.method.key} {self.dataset} {_seeds_label(self.config['train'])}"


def _check(values: dict, allowed: dict, where: str) -> None:
    for key, value in values.items():
        if key not in allowed:
            raise SpotError(f"{where}: unknown key {key!r}; allowed: {', '.join(allowed)}")
        types = allowed[key] if isinstance(allowed[key], tuple) else (allowed[key],)
        if not isinstance(value, types) or isinstance(value, bool) and int in types:
            names = " or ".join(t.__name__ for t in types)
            raise SpotError(f"{where}: key '{key}' must be a {names}, got {value!r}")


def spec_path(name: str) -> Path:
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        return path
    candidate = REPRODUCTIONS / f"{name}.yaml"
    if not candidate.is_file():
        known = ", ".join(sorted(p.stem for p in REPRODUCTIONS.glob("*.yaml")))
        raise SpotError(f"unknown reproduction {name!r}; known: {known}")
    return candidate


def load_spec(name: str) -> Spec:
    """Read and validate a spec; one line naming the key at fault on a bad one."""
    path = spec_path(name)
    try:
        raw = yaml.safe_load(path.read_text())
    # ValueError: not UTF-8, or an int past Python's digit limit; RecursionError: too deep
    except (yaml.YAMLError, ValueError, RecursionError) as error:
        raise SpotError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise SpotError(f"{path}: a spec is a mapping of keys")
    _check(raw, SPEC_KEYS, str(path))
    for key in ("name", "title", "methods", "datasets", "profiles"):
        if key not in raw:
            raise SpotError(f"{path}: missing key '{key}'")
    _check_datasets(raw["datasets"], str(path))
    if not raw["methods"]:
        raise SpotError(f"{path}: methods is empty; a spec names at least one method")
    methods = []
    for i, method in enumerate(raw["methods"]):
        where = f"{path}: methods[{i}]"
        if not isinstance(method, dict):
            raise SpotError(f"{where} must be a mapping")
        _check(method, METHOD_KEYS, where)
        for key in ("key", "algo"):
            if key not in method:
                raise SpotError(f"{where}: missing key '{key}'")
        for dataset, values in method.get("per_dataset", {}).items():
            if dataset not in raw["datasets"]:
                raise SpotError(f"{where}: per_dataset names {dataset!r}, not a dataset of the "
                                "spec")
            if not isinstance(values, dict):
                raise SpotError(f"{where}: per_dataset.{dataset} must be a mapping")
        if any(m.key == method["key"] for m in methods):
            raise SpotError(f"{where}: method key {method['key']!r} is used twice")
        method = Method(**{"label": method["key"]} | method)
        if any(m.label == method.label for m in methods):  # a report's column per label
            raise SpotError(f"{where}: label {method.label!r} is used twice")
        methods.append(method)
    if raw.get("figure") is not None and raw["figure"] not in FIGURES:
        raise SpotError(f"{path}: unknown figure {raw['figure']!r}; allowed: "
                        f"{', '.join(FIGURES)}")
    profiles = {}
    for name_, profile in raw["profiles"].items():
        where = f"{path}: profiles.{name_}"
        if name_ not in PROFILES:
            raise SpotError(f"{path}: unknown profile {name_!r}; allowed: {', '.join(PROFILES)}")
        if not isinstance(profile, dict):
            raise SpotError(f"{where} must be a mapping, got {profile!r}")
        _check(profile, PROFILE_KEYS, where)
        for key in ("data", "steps", "seeds"):
            if key not in profile:
                raise SpotError(f"{where}: missing key '{key}'")
        _check_profile_values(profile, where)
        for family, values in profile.get("families", {}).items():
            if family not in FAMILIES:
                raise SpotError(f"{where}: unknown family {family!r} in families; allowed: "
                                f"{', '.join(FAMILIES)}")
            if not isinstance(values, dict):
                raise SpotError(f"{where}: families.{family} must be a mapping")
            _check(values, FAMILY_KEYS, f"{where}: families.{family}")
            _check_at_least_one(values, f"{where}: families.{family}")
        profiles[name_] = Profile(name=name_, **profile)
        profiles[name_].description = profiles[name_].description.strip()  # YAML's folded ">"
    _check(raw.get("paper", {}), PAPER_KEYS, f"{path}: paper")
    _check_paper(raw.get("paper", {}), methods, f"{path}: paper")
    _check(raw.get("regression", {}), REGRESSION_KEYS, f"{path}: regression")
    for dataset, values in raw.get("hyperparameters", {}).items():
        if dataset not in raw["datasets"]:
            raise SpotError(f"{path}: hyperparameters for {dataset!r}, not a dataset of the spec")
        if not isinstance(values, dict):
            raise SpotError(f"{path}: hyperparameters.{dataset} must be a mapping")
    spec = Spec(**{k: v for k, v in raw.items() if k not in ("methods", "profiles")},
                methods=methods, profiles=profiles, path=path)
    for profile in profiles.values():
        expand(spec, profile)  # resolving every config checks the methods' keys and values
    return spec


def _check_datasets(datasets: list, where: str) -> None:
    if not datasets:
        raise SpotError(f"{where}: datasets is empty; a spec names at least one dataset")
    for dataset in datasets:
        if not isinstance(dataset, str):
            raise SpotError(f"{where}: datasets names {dataset!r}, not a dataset row like "
                            "'hopper-medium'")
        try:
            _row_parts(dataset)
        except SpotError as error:
            raise SpotError(f"{where}: {error}") from None
    repeated = next((d for i, d in enumerate(datasets) if d in datasets[:i]), None)
    if repeated is not None:
        raise SpotError(f"{where}: datasets names {repeated!r} twice")


def _check_profile_values(profile: dict, where: str) -> None:
    """What the key types alone do not catch: seeds, step counts and the data pattern."""
    seeds = profile["seeds"]
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                            for s in seeds):
        raise SpotError(f"{where}: seeds must be a non-empty list of integers >= 0, got "
                        f"{seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise SpotError(f"{where}: seeds repeat a seed: {seeds!r}")
    _check_at_least_one(profile, where)
    try:
        names = [name for _, name, _, _ in string.Formatter().parse(profile["data"])
                 if name is not None]
    except ValueError as error:
        raise SpotError(f"{where}: data {profile['data']!r} is not a valid pattern "
                        f"({error})") from None
    unknown = [n for n in names if n not in PLACEHOLDERS]
    if unknown:
        raise SpotError(f"{where}: data {profile['data']!r} names {{{unknown[0]}}}; a data "
                        f"pattern may name {', '.join('{' + p + '}' for p in PLACEHOLDERS)}")
    try:  # what parsing lets through: {env!x}, {env:d}, {env:{x}}
        profile["data"].format(env="hopper", level="medium")
    except (ValueError, KeyError, IndexError) as error:
        raise SpotError(f"{where}: data {profile['data']!r} is not a valid pattern "
                        f"({type(error).__name__}: {error})") from None


def _check_at_least_one(values: dict, where: str) -> None:
    for key in ("steps", "size", "eval_every", "eval_episodes", "log_every"):
        if key in values and values[key] < 1:
            raise SpotError(f"{where}: key '{key}' must be at least 1, got {values[key]}")


def _check_paper(paper: dict, methods: list[Method], where: str) -> None:
    """The paper's file exists and has the values every method that names one points at."""
    if "file" not in paper:
        named = next((m for m in methods if m.paper), None)
        if named is not None:
            raise SpotError(f"{where}: method {named.key!r} names paper {named.paper!r}, but "
                            f"the spec has no paper file (paper: {{file: ...}})")
        return
    path = REPRODUCTIONS / paper["file"]
    if not path.is_file():
        raise SpotError(f"{where}: file {paper['file']!r} not found under {REPRODUCTIONS}")
    try:
        table = read_paper_table(path)
    except (ValueError, UnicodeDecodeError) as error:  # pandas' ParserError is a ValueError
        raise SpotError(f"{where}: {paper['file']} is not a readable CSV file "
                        f"({str(error).splitlines()[0]})") from None
    if "dataset" not in table.columns:
        raise SpotError(f"{where}: {paper['file']} has no 'dataset' column")
    for method in methods:
        if not method.paper:
            continue
        what = f"{where}: method {method.key!r} names paper {method.paper!r}, but {paper['file']}"
        if isinstance(method.paper, str):
            if f"{method.paper}_mean" not in table.columns:
                known = sorted(c.removesuffix("_mean") for c in table.columns
                               if c.endswith("_mean"))
                raise SpotError(f"{what} has no column {method.paper + '_mean'!r}; it has: "
                                f"{', '.join(known)}")
            continue
        missing = [c for c in [*method.paper, "score_mean"] if c not in table.columns]
        if missing:
            raise SpotError(f"{what} has no column {missing[0]!r}; it has: "
                            f"{', '.join(table.columns)}")
        chosen = table[paper_rows(table, method.paper)]
        if chosen.empty:
            raise SpotError(f"{what} has no row with those values")
        repeated = chosen["dataset"][chosen["dataset"].duplicated()]
        if len(repeated):
            raise SpotError(f"{what} has more than one row with those values for "
                            f"{repeated.iloc[0]}; name more of its columns")


def read_paper_table(path: Path):
    import pandas as pd

    return pd.read_csv(path, float_precision="round_trip")


def paper_rows(table, selection: dict):
    """Which rows of a long paper table a method's ``paper`` mapping selects."""
    import numpy as np
    import pandas as pd

    chosen = pd.Series(True, index=table.index)
    for column, value in selection.items():
        values = table[column]
        if isinstance(value, (int, float)) and not isinstance(value, bool) and (
                pd.api.types.is_numeric_dtype(values)):
            try:
                chosen &= np.isclose(values.astype(float), float(value))
            except OverflowError:  # an integer past float's range: no row has it
                chosen &= False
        else:
            chosen &= values.astype(str) == str(value)
    return chosen


_ROW = re.compile(rf"^({'|'.join(FAMILIES)})-(.+)$")


def _row_parts(row: str) -> tuple[str, str]:
    """(family, level) of a spec's dataset row: ('hopper', 'medium-replay')."""
    match = _ROW.match(row)
    if not match:
        raise SpotError(f"dataset row {row!r} is not <env>-<level> with env one of "
                        f"{', '.join(FAMILIES)}")
    return match.group(1), match.group(2)


def dataset_source(row: str, profile: Profile) -> tuple[str | None, str | None]:
    """(dataset id, None) for a spec row under a profile, or (None, why it cannot run)."""
    env, level = _row_parts(row)
    source = profile.data.format(env=env, level=level)
    if env == "antmaze" and (source.startswith("zoo/") or profile.data.startswith("zoo/")):
        return None, "not run: no AntMaze data"
    return source, None


def runs_root() -> Path:
    return Path(os.environ.get("SPOT_RUNS_DIR", "runs"))


def run_dir_for(config: dict) -> Path:
    train = config["train"]
    slug = re.sub(r"[^A-Za-z0-9.-]+", "_", train["dataset"].split("/")[-1]).strip("_")
    return runs_root() / f"{train['algo']}-{slug}-{_seeds_label(train)}-{run_hash(config)[:8]}"


def _seeds_label(train: dict) -> str:
    """``s0`` for a one-member run, ``s0-4`` for seeds 0 to 4 packed into one."""
    first, members = train["seed"], train["members"]
    return f"s{first}" if members == 1 else f"s{first}-{first + members - 1}"


def seed_groups(seeds: list[int], members: int, where: str = "profile") -> list[list[int]]:
    """The profile's seeds, ``members`` consecutive ones to a run (the last run may have
    fewer)."""
    if members < 1:
        raise SpotError(f"{where}: members must be at least 1, got {members}")
    groups = [seeds[i:i + members] for i in range(0, len(seeds), members)]
    for group in groups:
        if group != list(range(group[0], group[0] + len(group))):
            raise SpotError(f"{where}: seeds packed {members} to a run must be consecutive "
                            f"(member k of a run is its first seed + k), got {group}")
    return groups


def expand(spec: Spec, profile: Profile, members: int | None = None,
           device: str = "cpu") -> list[Cell]:
    """The grid's cells in order (datasets, then methods, then seeds). ``members`` overrides
    the profile's packing of seeds into runs; ``device`` is where they train, which does not
    change their run directories."""
    from spot.agents import algorithm
    from spot.train import TrainConfig, resolve_config

    groups = seed_groups(profile.seeds, profile.members if members is None else members,
                         f"{spec.name} profile {profile.name}")
    cells = []
    for dataset in spec.datasets:
        row = profile.for_row(dataset)  # the profile as it applies to this row
        source, skipped = dataset_source(dataset, row)
        for method in spec.methods:
            for group in groups:
                if skipped:
                    cells += [Cell(method, dataset, seed, None, None, None, skipped)
                              for seed in group]
                    continue
                train = TrainConfig(
                    algo=method.algo, dataset=source, dataset_size=row.size,
                    steps=row.steps, seed=group[0], members=len(group), device=device,
                    eval_every=row.eval_interval,
                    eval_episodes=row.eval_episodes,
                    log_every=min(row.log_every, row.eval_every, row.steps))
                # The row's own defaults (SPOT's lambda for hopper-medium), also when the
                # profile substitutes other data for it.
                config_cls = algorithm(method.algo).Config
                row_defaults = (config_cls.defaults_for(dataset)
                                if hasattr(config_cls, "defaults_for") else {})
                # Profile settings apply to the algorithms that have them (behaviour steps).
                names = {f.name for f in dataclasses.fields(config_cls)}
                profile_agent = {k: v for k, v in row.agent.items() if k in names}
                overrides = (row_defaults | profile_agent | method.config
                             | spec.hyperparameters.get(dataset, {})
                             | method.per_dataset.get(dataset, {}))
                config = resolve_config(train, overrides)
                run_dir = run_dir_for(config)
                why = _unavailable(source, run_dir, row)
                cells += [Cell(method, dataset, seed, source, config, run_dir, why, member=k)
                          for k, seed in enumerate(group)]
    return cells


def _unavailable(source: str, run_dir: Path, profile: Profile) -> str | None:
    """Why a zoo run cannot train on this machine (its data cannot be made here yet), unless it
    already trained: a finished or started run keeps its place in the grid and the report."""
    run = RunDir(run_dir)
    if not source.startswith("zoo/") or any(
            p.is_file() for p in (run.result_path, run.checkpoint_path, run.metrics_path)):
        return None
    from spot.data.zoo import zoo_unavailable

    why = zoo_unavailable(source, profile.size)
    return f"not run: {why}" if why else None


def select(cells: list[Cell], datasets: list[str] | None = None,
           methods: list[str] | None = None, seeds: list[int] | None = None) -> list[Cell]:
    """The cells of the chosen dataset rows, method keys and seeds (None: all), in the grid's
    order; a value the grid does not have is refused in one line."""
    chosen = []
    for name, wanted, known in (("dataset", datasets, [c.dataset for c in cells]),
                                ("method", methods, [c.method.key for c in cells]),
                                ("seed", seeds, [c.seed for c in cells])):
        unknown = [w for w in wanted or [] if w not in known]
        if unknown:
            raise SpotError(f"unknown {name} {unknown[0]!r} for this spec and profile; known: "
                            f"{', '.join(map(str, dict.fromkeys(known)))}")
    for cell in cells:
        if ((datasets is None or cell.dataset in datasets)
                and (methods is None or cell.method.key in methods)
                and (seeds is None or cell.seed in seeds)):
            chosen.append(cell)
    return chosen


def _train_cell(config: dict, run_dir: str, threads: int | None) -> dict:
    """Train one cell (in this process or a worker); a failure is written, not raised."""
    import torch

    from spot.train import Trainer

    if threads:
        torch.set_num_threads(threads)
    run = RunDir(run_dir)
    try:
        # Under the run's guard (which fit takes again), so that the failure record is
        # this attempt's: another engine's cannot land beside it.
        with run.training():
            if (result := run.result()) is not None:  # another engine finished it meanwhile
                return result | {"trained_here": False}
            # An earlier attempt's failure stays on record until this attempt starts.
            run.failed_path.unlink(missing_ok=True)
            try:
                return Trainer(config, run_dir, progress=False).fit()
            except Exception as error:  # noqa: BLE001 - one run's failure must not stop the grid
                reason = f"{type(error).__name__}: {error}".splitlines()[0]
                try:
                    run.record_failure(reason, traceback.format_exc())
                except OSError:  # a full disk: the grid stops, with the run's own error
                    raise error from None
                return {"status": "failed", "reason": reason}
    except RunBusy as error:  # another engine on this grid trains it: neither ours nor failed
        return {"status": "elsewhere", "reason": str(error)}


def restore_metrics(cells) -> None:
    """Check the ``metrics.csv`` of the cells' finished runs against the checksum their
    result records, and rebuild a damaged or missing one from the run's checkpoint
    (`spot.train.restore_metrics`)."""
    from spot.train import restore_metrics as restore

    for cell in cells:
        run = RunDir(cell.run_dir)
        if (result := run.result()) is not None:
            restore(run, result)


def _steps_logged(cell: Cell) -> int:
    """The last gradient step a cell's run has logged (0 before its first log line)."""
    metrics = RunDir(cell.run_dir).metrics_path
    if not metrics.is_file():
        return 0
    lines = metrics.read_bytes().splitlines()
    try:
        return int(lines[-1].split(b",")[0]) if len(lines) > 1 else 0
    except ValueError:
        return 0


def _eta(left: int, trained: int, elapsed_s: float) -> str:
    """Time for ``left`` steps at the rate of the ``trained`` ones, or '?' before any."""
    if trained <= 0 or elapsed_s <= 0:
        return "?"
    minutes = left / (trained / elapsed_s) / 60
    return f"{minutes:.0f} min" if minutes < 120 else f"{minutes / 60:.1f} h"


def _run_pool(pool, queue: list[Cell], jobs: int, threads: int, heartbeat_s: float,
              ready, start, show, finish) -> list[Cell]:
    """Train ``queue`` in ``pool``, at most ``jobs`` runs submitted at a time (so every
    submitted run is a running one), dropping those not ``ready`` when their turn comes. A
    worker process that dies (out of memory, killed) breaks the pool: the runs it was
    training are recorded as failed, the rest of the queue is returned for a new pool."""
    queue, running = list(queue), {}
    broken = False
    while (queue or running) and not broken:
        while queue and len(running) < jobs:
            if not ready(queue[0]):
                queue.pop(0)
                continue
            try:
                future = pool.submit(_train_cell, queue[0].config, str(queue[0].run_dir),
                                     threads)
            except BrokenProcessPool:  # a worker died since the last wait
                broken = True
                break
            running[future] = cell = queue.pop(0)
            start(cell)
        done, _ = wait(running, timeout=0 if broken else heartbeat_s,
                       return_when=FIRST_COMPLETED)
        if not done and not broken:
            show()  # a line now and then while long runs train
        for future in done:
            cell = running.pop(future)
            try:
                result = future.result()
            except BrokenProcessPool:
                broken = True
                result = _pool_broke(cell)
            finish(cell, result)
    for cell in running.values():  # a broken pool takes every run it was training down
        finish(cell, _pool_broke(cell))
    return queue


def _check_in(directory: str, workers: int) -> int:
    """A new worker's first task: leave its pid in ``directory`` and wait (a minute at most)
    until ``workers`` have, so that each of ``workers`` such tasks holds its own process."""
    Path(directory, str(os.getpid())).touch()
    deadline = time.monotonic() + 60
    while len(os.listdir(directory)) < workers and time.monotonic() < deadline:
        time.sleep(0.05)
    return os.getpid()


def _start_workers(pool, workers: int) -> set[int]:
    """Start the pool's worker processes before its first run. The pool watches for a dead
    worker among the processes it knew when it last woke up, and CPython's pool (3.11) wakes
    for a submission before it starts the process the submission needs: a worker started on
    demand could die unnoticed until another run ended, its slot idle meanwhile. Once every
    check-in has answered, the pool has woken with all its workers started (a pool of
    ``workers``: it starts no more). Returns their pids; BrokenProcessPool if one died."""
    with tempfile.TemporaryDirectory(prefix="spot-workers-") as directory:
        futures = [pool.submit(_check_in, directory, workers) for _ in range(workers)]
        return {future.result() for future in futures}


def _heartbeat(stop: threading.Event, every_s: float, show) -> None:
    """A progress line every ``every_s`` seconds until ``stop`` is set (a run in this process
    takes tens of minutes between its start and end lines)."""
    while not stop.wait(every_s):
        show()


def _pool_broke(cell: Cell) -> dict:
    reason = ("a worker process died (out of memory or killed) while this run trained; it "
              "resumes from its last checkpoint when the grid is run again")
    RunDir(cell.run_dir).record_failure(reason, "")
    return {"status": "failed", "reason": reason}


def run_grid(cells: list[Cell], executor: str = "local", jobs: int = 1,
             stream=None, threads: int | None = None,
             heartbeat_s: float = 600.0) -> dict[str, int]:
    """Train every runnable run of the cells that has no result yet (once for the cells that
    share it, packed seeds); report progress over the grid's runs (to ``stream``, standard
    error by default) when a run starts or ends, and every ``heartbeat_s`` seconds while
    runs train. The ETA extrapolates the gradient steps trained so far in this
    invocation (behaviour-model fits and evaluations included in the time, not in the
    steps). A run another process is training (a second engine on the same runs directory)
    is skipped and counted as ``elsewhere``: neither done nor failed, until it finishes. A
    run another process finished counts as done from the next progress line."""
    stream = stream or sys.stderr
    first_cells: dict[Path, Cell] = {}  # one cell per run: the first of its seeds
    for cell in cells:
        if not cell.skipped:
            first_cells.setdefault(cell.run_dir, cell)
    runs = list(first_cells.values())
    todo = [c for c in runs if c.status in ("pending", "interrupted", "failed")]
    restore_metrics(c for c in runs if c.status in ("finished", "diverged"))
    total = len(runs)
    counts = {"done": total - len(todo), "running": 0, "failed": 0}
    started = time.monotonic()
    begun: set[int] = set()  # id() of the cells whose runs this process started
    ended: set[int] = set()  # ... and those of them that ended
    failed: set[int] = set()  # ... that failed
    away: set[int] = set()  # ... found training or finished by another process
    busy: set[int] = set()  # ... found training in another process
    at_start = {id(c): _steps_logged(c) for c in todo}

    def finished_elsewhere() -> set[int]:
        """The runs another process finished that this one did not: those it has not begun
        and those it found training there."""
        return {id(c) for c in todo if (id(c) not in begun or id(c) in busy)
                and RunDir(c.run_dir).result() is not None}

    def tally(others: set[int]) -> dict[str, int]:
        """The counts, with the runs other processes finished (``others``) as done and
        those they still train as ``elsewhere``."""
        return counts | {"done": counts["done"] + len(others),
                         "elsewhere": len(busy - others)}

    def eta(elsewhere: set[int]) -> str:
        """The steps left over the rate of those this process trained: a run that another
        process trains or finished drops out of both, and one that failed leaves nothing
        to do here and counts the steps it logged."""
        left = trained = 0
        for c in todo:
            if id(c) in away or id(c) in elsewhere:
                continue
            steps = c.config["train"]["steps"]
            now = steps if id(c) in ended and id(c) not in failed else _steps_logged(c)
            left += 0 if id(c) in ended else steps - now
            trained += now - at_start[id(c)] if id(c) in begun else 0
        return _eta(left, trained, time.monotonic() - started)

    lock = threading.Lock()  # the local executor's heartbeat prints from another thread

    def show(last: Cell | None = None, outcome: str = ""):
        where = f" | {last.run_label}: {outcome}" if last else ""
        with lock:
            others = finished_elsewhere()
            now = tally(others)
            elsewhere = f", {now['elsewhere']} elsewhere" if now["elsewhere"] else ""
            print(f"[grid] {now['done']}/{total} done, {now['running']} running, "
                  f"{now['failed']} failed{elsewhere}, ETA {eta(others)}{where}",
                  file=stream, flush=True)

    def ready(cell: Cell) -> bool:
        """Whether the run is still to train when its turn comes: another process may have
        finished it since the grid was read (it then counts as done, not begun here)."""
        if RunDir(cell.run_dir).result() is not None:  # a damaged result.json: not finished
            show(cell, "finished by another process")
            return False
        return True

    def start(cell: Cell):
        begun.add(id(cell))
        counts["running"] += 1
        show(cell, "started")

    def finish(cell: Cell, result: dict):
        ended.add(id(cell))
        counts["running"] -= 1
        if result["status"] == "elsewhere" or not result.get("trained_here", True):
            away.add(id(cell))
        if result["status"] == "elsewhere":
            busy.add(id(cell))
            show(cell, "skipped, another process is training it")
        elif result["status"] == "failed":
            failed.add(id(cell))
            counts["failed"] += 1
            show(cell, f"failed ({result['reason']})")
        else:
            counts["done"] += 1
            score = result.get("normalized_score")
            show(cell, f"{result['status']}, score {score:.1f}" if score is not None
                 else result["status"])

    show()
    if executor == "local" or jobs <= 1:
        quiet = threading.Event()  # set when the grid is done: the heartbeat stops
        beat = threading.Thread(target=_heartbeat, args=(quiet, heartbeat_s, show), daemon=True)
        beat.start()
        try:
            for cell in filter(ready, todo):  # lazy: each run is checked at its turn
                start(cell)
                finish(cell, _train_cell(cell.config, str(cell.run_dir), threads))
        finally:
            quiet.set()
            beat.join()
    elif executor == "process":
        threads = threads or max(1, (os.cpu_count() or 1) // jobs)
        queue, tries = list(todo), 0
        while queue:  # one pool, or a new one after a worker process died
            workers = min(jobs, len(queue))
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                try:
                    _start_workers(pool, workers)
                except BrokenProcessPool as error:  # before any run: no run lost, try again
                    tries += 1
                    if tries == 3:
                        raise SpotError(f"the process executor's worker processes died as "
                                        f"they started, 3 times ({error}); try --executor "
                                        "local") from error
                    continue
                tries = 0
                queue = _run_pool(pool, queue, workers, threads, heartbeat_s, ready, start,
                                  show, finish)
    else:
        raise SpotError(f"unknown executor {executor!r}; choose local or process")
    return tally(finished_elsewhere())
