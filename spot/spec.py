"""Reproduction specs: ``reproductions/<name>.yaml`` read and checked into a `Spec`.

A spec declares methods, dataset rows, per-dataset hyperparameters (for every method, or a
method's own ``per_dataset``), the paper's numbers and profiles (smoke / quick / paper) that set
the data source, steps and seeds. `load_spec` refuses a bad one in one line naming the key at
fault; `spot.sweep` turns a spec and a profile into the grid of runs.
"""
from __future__ import annotations

import dataclasses
import re
import string
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spot.errors import SpotError
from spot.paths import REPRODUCTIONS

SPEC_KEYS = {"name": str, "title": str, "description": str, "methods": list, "datasets": list,
             "hyperparameters": dict, "paper": dict, "profiles": dict, "figure": str,
             "regression": dict, "support": dict, "findings": dict}
# A method's ``paper`` is the column prefix of a wide paper file (``spot`` for ``spot_mean`` and
# ``spot_std``), or, for a long one (``dataset, score_mean, score_std`` and key columns), the
# values of its key columns: ``{method: BCQ, knob: phi, value: 0.05}``.
METHOD_KEYS = {"key": str, "algo": str, "label": str, "config": dict, "per_dataset": dict,
               "paper": (str, dict), "train": dict}
# The trainer settings a method may set for its runs alone (bf16 beside fp32).
METHOD_TRAIN_KEYS = {"precision": str}
PROFILE_KEYS = {"description": str, "data": str, "size": int, "steps": int, "seeds": list,
                "eval_every": int, "eval_episodes": int, "log_every": int, "agent": dict,
                "members": int, "families": dict, "datasets": list}
# What a profile may set for one environment family's rows alone (AntMaze's evaluation and
# data: the zoo has no random AntMaze; the methods its rows run, when fewer than the spec's).
FAMILY_KEYS = {"data": str, "size": int, "steps": int, "eval_every": int, "eval_episodes": int,
               "log_every": int, "agent": dict, "methods": list}
FAMILIES = ("halfcheetah", "hopper", "walker2d", "antmaze")
PAPER_KEYS = {"file": str, "suffix": str, "seeds": int}
REGRESSION_KEYS = {"tolerance": float, "expected_file": str}
PROFILES = ("smoke", "quick", "paper")
FIGURES = ("bars", "constraint")
# The measured constraint strength (spot.support): dataset states a run's policy acts on, and
# the importance samples of the evaluation density model's log-density.
SUPPORT_KEYS = {"states": int, "samples": int}
PLACEHOLDERS = ("env", "level")  # what a profile's ``data`` may name


@dataclass
class Method:
    key: str
    algo: str
    label: str
    config: dict = field(default_factory=dict)
    per_dataset: dict = field(default_factory=dict)  # dataset row -> config for that row only
    paper: str | None = None
    train: dict = field(default_factory=dict)  # trainer settings of its runs (METHOD_TRAIN_KEYS)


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
    datasets: list[str] | None = None  # the spec's rows this profile runs (None: all)
    # The method keys a family's rows run (set through ``families``; None: all the spec's).
    methods: list[str] | None = None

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
        return self._with_families(one, "{family} rows: {text}")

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
        return self._with_families(one, "on {family} rows {text}")

    def _with_families(self, describe: Callable[[Profile], str], each: str) -> str:
        """``describe`` of this profile, then ``each`` for every family whose rows it describes
        otherwise (a family changing only the data, say, adds nothing)."""
        own = describe(self)
        others = [each.format(family=family, text=text) for family in self.families
                  if (text := describe(self.for_family(family))) != own]
        return "; ".join([own] + others)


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
    support: dict = field(default_factory=dict)
    # profile -> what was checked about its runs and found (Markdown lines, in its report)
    findings: dict = field(default_factory=dict)
    path: Path | None = None

    def for_profile(self, profile: Profile) -> Spec:
        """The spec with the dataset rows ``profile`` runs (a quick profile may run fewer)."""
        if profile.datasets is None:
            return self
        return dataclasses.replace(self, datasets=[d for d in self.datasets
                                                   if d in profile.datasets])

    def profile(self, name: str) -> Profile:
        if name not in self.profiles:
            raise SpotError(f"spec {self.name} has no profile {name!r}; it has: "
                            f"{', '.join(self.profiles)}")
        return self.profiles[name]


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


def load_spec(name: str):
    """Read and validate a spec; one line naming the key at fault on a bad one. A spec with a
    ``kind`` is a measurement (`spot.measure.MeasurementSpec`), any other a grid of training
    runs (`Spec`)."""
    path = spec_path(name)
    try:
        raw = yaml.safe_load(path.read_text())
    # ValueError: not UTF-8, or an int past Python's digit limit; RecursionError: too deep
    except (yaml.YAMLError, ValueError, RecursionError) as error:
        raise SpotError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise SpotError(f"{path}: a spec is a mapping of keys")
    if "kind" in raw:
        from spot.measure import parse_measurement_spec

        return parse_measurement_spec(raw, path)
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
        _check(method.get("train", {}), METHOD_TRAIN_KEYS, f"{where}: train")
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
    for name_, profile, where in profile_entries(raw["profiles"], PROFILE_KEYS,
                                                 ("data", "steps", "seeds"), path):
        _check_profile_values(profile, where)
        chosen = profile.get("datasets")
        if chosen is not None and (not chosen or any(d not in raw["datasets"] for d in chosen)):
            odd = next((d for d in chosen if d not in raw["datasets"]), None)
            raise SpotError(f"{where}: datasets " + (f"names {odd!r}, not a dataset of the spec"
                                                     if odd else "is empty"))
        for family, values in profile.get("families", {}).items():
            if family not in FAMILIES:
                raise SpotError(f"{where}: unknown family {family!r} in families; allowed: "
                                f"{', '.join(FAMILIES)}")
            if not isinstance(values, dict):
                raise SpotError(f"{where}: families.{family} must be a mapping")
            _check(values, FAMILY_KEYS, f"{where}: families.{family}")
            _check_at_least_one(values, f"{where}: families.{family}")
            if "data" in values:
                _check_data_pattern(values["data"], f"{where}: families.{family}")
            if "methods" in values:
                _check_family_methods(values["methods"], methods, f"{where}: families.{family}")
        profiles[name_] = Profile(name=name_, **profile)
        profiles[name_].description = profiles[name_].description.strip()  # YAML's folded ">"
    _check(raw.get("paper", {}), PAPER_KEYS, f"{path}: paper")
    _check_paper(raw.get("paper", {}), methods, f"{path}: paper")
    _check(raw.get("regression", {}), REGRESSION_KEYS, f"{path}: regression")
    _check(raw.get("support", {}), SUPPORT_KEYS, f"{path}: support")
    _check_at_least_one_of(raw.get("support", {}), ("states", "samples"), f"{path}: support")
    for name_, lines in raw.get("findings", {}).items():
        if name_ not in profiles:
            raise SpotError(f"{path}: findings for {name_!r}, not a profile of the spec")
        if not isinstance(lines, list) or not all(isinstance(line, str) for line in lines):
            raise SpotError(f"{path}: findings.{name_} must be a list of strings")
    for dataset, values in raw.get("hyperparameters", {}).items():
        if dataset not in raw["datasets"]:
            raise SpotError(f"{path}: hyperparameters for {dataset!r}, not a dataset of the spec")
        if not isinstance(values, dict):
            raise SpotError(f"{path}: hyperparameters.{dataset} must be a mapping")
    spec = Spec(**{k: v for k, v in raw.items() if k not in ("methods", "profiles")},
                methods=methods, profiles=profiles, path=path)
    from spot.sweep import expand  # the grid is built from specs

    for profile in profiles.values():
        expand(spec, profile)  # resolving every config checks the methods' keys and values
    return spec


def profile_entries(profiles: dict, allowed: dict, required: tuple[str, ...], path: Path):
    """(name, settings, where) of each profile of a spec, its name one of PROFILES, its
    settings a mapping of ``allowed`` keys with every ``required`` one."""
    for name, values in profiles.items():
        where = f"{path}: profiles.{name}"
        if name not in PROFILES:
            raise SpotError(f"{path}: unknown profile {name!r}; allowed: {', '.join(PROFILES)}")
        if not isinstance(values, dict):
            raise SpotError(f"{where} must be a mapping, got {values!r}")
        _check(values, allowed, where)
        for key in required:
            if key not in values:
                raise SpotError(f"{where}: missing key '{key}'")
        yield name, values, where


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
    _check_data_pattern(profile["data"], where)


def _check_family_methods(keys: list, methods: list[Method], where: str) -> None:
    known = [m.key for m in methods]
    if not keys:
        raise SpotError(f"{where}: methods is empty")
    for key in keys:
        if key not in known:
            raise SpotError(f"{where}: methods names {key!r}, not a method key of the spec; "
                            f"known: {', '.join(known)}")
    if len(set(keys)) != len(keys):
        raise SpotError(f"{where}: methods names a method twice: {keys!r}")


def _check_data_pattern(data: str, where: str) -> None:
    try:
        names = [name for _, name, _, _ in string.Formatter().parse(data) if name is not None]
    except ValueError as error:
        raise SpotError(f"{where}: data {data!r} is not a valid pattern ({error})") from None
    unknown = [n for n in names if n not in PLACEHOLDERS]
    if unknown:
        raise SpotError(f"{where}: data {data!r} names {{{unknown[0]}}}; a data "
                        f"pattern may name {', '.join('{' + p + '}' for p in PLACEHOLDERS)}")
    try:  # what parsing lets through: {env!x}, {env:d}, {env:{x}}
        data.format(env="hopper", level="medium")
    except (ValueError, KeyError, IndexError) as error:
        raise SpotError(f"{where}: data {data!r} is not a valid pattern "
                        f"({type(error).__name__}: {error})") from None


def _check_at_least_one(values: dict, where: str) -> None:
    _check_at_least_one_of(values, ("steps", "size", "eval_every", "eval_episodes",
                                    "log_every"), where)


def _check_at_least_one_of(values: dict, keys: tuple[str, ...], where: str) -> None:
    for key in keys:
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
    from spot.data.zoo import zoo_ids

    env, level = _row_parts(row)
    source = profile.data.format(env=env, level=level)
    if env == "antmaze" and source.startswith("zoo/") and source not in zoo_ids():
        # a pattern such as smoke's zoo/{env}-random (families.antmaze.data names D4RL's six)
        return None, f"not run: the zoo has no {source}"
    return source, None
