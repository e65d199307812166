"""Property-based tests: whatever a dataset file, a Minari directory or a spec holds, the suite
either reads it or refuses it with its own error, in one line that names the input, and the
command exits non-zero; never a traceback.

Each property starts from a valid input (the conftest layouts, a tiny spec) and lets hypothesis
break it: keys dropped or turned into groups, other dtypes and shapes, rows that do not line up,
non-finite values, odd metadata, garbage bytes, unknown or mistyped spec keys, text that is no
YAML. Inputs that once escaped as raw exceptions are pinned as ``@example``s.
"""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from conftest import episodes_to_rows, minari_episode, write_minari_dir
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from spot import data
from spot.agents import ALGORITHMS, algorithm
from spot.cli import main
from spot.data.d4rl import ROW_KEYS
from spot.data.dataset import FLAG_KEYS, REQUIRED_KEYS
from spot.errors import DatasetError, SpotError
from spot.paths import REPRODUCTIONS
from spot.spec import PROFILE_KEYS, PROFILES, SPEC_KEYS, load_spec

# Few examples, no deadline (two busy cores), no example database left in the tree.
SETTINGS = dict(deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(max_examples=30, **SETTINGS)
SOME = settings(max_examples=60, **SETTINGS)
# A warning would print above the one-line error (numpy's overflow in a float32 cast did).
pytestmark = pytest.mark.filterwarnings("error")

ONE_DIM_KEYS = ("rewards", *FLAG_KEYS)
FILE_NAMES = ("hopper_medium-v2.hdf5", "Ant_maze_u-maze_noisy_multistart_False_multigoal_False_"
              "sparse.hdf5", "data.h5")


def assert_one_line(error: BaseException, *names: str) -> None:
    """The suite's own error, one non-empty line, naming each of ``names``."""
    assert isinstance(error, SpotError), f"{type(error).__name__}: {error}"
    message = str(error)
    assert message.strip() and len(message.splitlines()) == 1, repr(message)
    assert "Traceback" not in message
    for name in names:
        assert name in message, (name, message)


def loads_or_refuses(source: Path, must_fail: bool = False) -> DatasetError | None:
    """Load ``source``; a refusal must be one line naming it. The refusal, or None."""
    try:
        data.load_views(str(source))
    except DatasetError as error:
        assert_one_line(error, str(source))
        return error
    assert not must_fail, f"{source} loaded"
    return None


# -- D4RL-layout HDF5 files --------------------------------------------------------------------

GROUP, SOFT_LINK, EXTERNAL_LINK, EMPTY = "group", "soft_link", "external_link", "empty"
DROP = "drop"
NON_NUMERIC = ("bytes", "vlen_str", "complex", "compound")
NUMERIC = ("bool", "int8", "uint64", "float16", ">f8")
ODD_VALUES = (math.nan, math.inf, -math.inf, 2.0, -1.0, 0.5, 1e300, 1e39, -0.0)


def base_rows(lengths: list[int]) -> dict[str, np.ndarray]:
    return episodes_to_rows(lengths, ["terminal"] * (len(lengths) - 1) + ["timeout"])


def with_dtype(value: np.ndarray, kind: str) -> np.ndarray:
    if kind == "bytes":
        return np.full(value.shape, b"x")
    if kind == "vlen_str":
        return np.full(value.shape, "x", dtype=h5py.string_dtype())
    if kind == "complex":
        return value.astype(np.complex64)
    if kind == "compound":
        return np.zeros(value.shape, dtype=[("x", "<f4"), ("y", "<i4")])
    if kind == "bool":
        return value != 0
    if kind == "uint64":
        return np.abs(value).astype(np.uint64)
    return value.astype(kind)


# A change to one array: (what, argument).
mutations = st.one_of(
    st.sampled_from([(DROP, None), (GROUP, None), (SOFT_LINK, None), (EXTERNAL_LINK, None),
                     (EMPTY, None)]),
    st.tuples(st.just("dtype"), st.sampled_from(NON_NUMERIC + NUMERIC)),
    st.tuples(st.just("shape"), st.lists(st.integers(0, 4), max_size=3).map(tuple)),
    st.tuples(st.just("rows"), st.integers(0, 40)),
    st.tuples(st.just("value"), st.tuples(st.floats(0, 1), st.sampled_from(ODD_VALUES))),
    st.tuples(st.just("scalar"), st.sampled_from(ODD_VALUES)),
)


def mutate(value: np.ndarray, mutation) -> object:
    """The array ``value`` changed by ``mutation`` (a sentinel string for a non-array)."""
    what, argument = mutation
    if what in (DROP, GROUP, SOFT_LINK, EXTERNAL_LINK, EMPTY):
        return what
    if what == "dtype":
        return with_dtype(value, argument)
    if what == "shape":
        return np.zeros(argument, dtype=np.float32)
    if what == "rows":
        return np.resize(value, (argument, *value.shape[1:]))
    if what == "value":
        value = value.astype(np.float64)
        value.flat[int(argument[0] * (value.size - 1))] = argument[1]
        return value
    return np.float64(argument)  # "scalar": a 0-d dataset


# Scalar metadata: what a file's metadata/<key> may hold (the loader reads only the scalars).
metadata_values = st.one_of(
    st.integers(-2**63, 2**63 - 1), st.floats(), st.booleans(),
    st.text(st.characters(exclude_characters="\x00"), max_size=8), st.binary(max_size=8),
    st.sampled_from(["group", "array", "compound", "empty"]))
metadata_keys = st.sampled_from(["dataset_id", "env_id", "ref_min_score", "ref_max_score",
                                 "source", "algorithm"])


def write_node(handle: h5py.Group, key: str, value) -> None:
    """``value``, an array or one of the sentinels `mutate` returns, as ``handle[key]``."""
    if isinstance(value, np.ndarray | np.generic):
        handle.create_dataset(key, data=value)
    elif value == GROUP:
        handle.create_group(key).create_dataset("inner", data=np.zeros(3))
    elif value == SOFT_LINK:
        handle[key] = h5py.SoftLink("/nowhere/at/all")
    elif value == EXTERNAL_LINK:
        handle[key] = h5py.ExternalLink("no-such-file.hdf5", "/observations")
    elif value == EMPTY:
        handle.create_dataset(key, data=h5py.Empty("f4"))


def write_metadata(handle: h5py.File, key: str, value) -> None:
    key = f"metadata/{key}"
    if value == "group":
        handle.create_group(key)
    elif value == "array":
        handle.create_dataset(key, data=np.arange(3.0))
    elif value == "compound":
        handle.create_dataset(key, data=np.zeros((), dtype=[("x", "<f4"), ("y", "<i4")]))
    elif value == "empty":
        handle.create_dataset(key, data=h5py.Empty("f4"))
    elif isinstance(value, bytes):
        handle.create_dataset(key, data=np.bytes_(value))
    else:
        handle.create_dataset(key, data=value)


def write_file(path: Path, rows: dict, changes: dict | None = None, metadata: dict | None = None,
               extra: tuple = ()) -> Path:
    """A D4RL-layout file of ``rows``, with ``changes`` {key: mutation} applied."""
    with h5py.File(path, "w") as handle:
        for key, value in rows.items():
            if changes and key in changes:
                value = mutate(value, changes[key])
            write_node(handle, key, value)
        for key, value in (metadata or {}).items():
            write_metadata(handle, key, value)
        for key in extra:  # a Minari episode group, a stray top-level array
            if key.startswith("episode_"):
                handle.create_group(key).create_dataset("actions", data=np.zeros((2, 3)))
            else:
                handle.create_dataset(key, data=np.zeros(4))
    return path


lengths = st.lists(st.integers(1, 8), min_size=1, max_size=3).filter(lambda ls: sum(ls) >= 2)


def d4rl_refusal(path: Path, must_fail: bool = True) -> DatasetError | None:
    error = loads_or_refuses(path, must_fail)
    if must_fail:
        assert str(path) in str(error)
    return error


@FEW
@given(lengths=lengths, name=st.sampled_from(FILE_NAMES),
       dropped=st.sets(st.sampled_from(REQUIRED_KEYS), min_size=1))
def test_a_file_missing_a_required_key_is_refused(lengths, name, dropped):
    with tempfile.TemporaryDirectory() as tmp:
        rows = {k: v for k, v in base_rows(lengths).items() if k not in dropped}
        error = d4rl_refusal(write_file(Path(tmp) / name, rows))
        assert "missing required key" in str(error)


@FEW
@given(lengths=lengths, name=st.sampled_from(FILE_NAMES), key=st.sampled_from(ROW_KEYS),
       what=st.sampled_from([*NON_NUMERIC, GROUP, EMPTY]))
def test_a_non_numeric_array_or_a_group_is_refused(lengths, name, key, what):
    with tempfile.TemporaryDirectory() as tmp:
        mutation = ("dtype", what) if what in NON_NUMERIC else (what, None)
        error = d4rl_refusal(write_file(Path(tmp) / name, base_rows(lengths), {key: mutation}))
        assert f"'{key}'" in str(error)


@FEW
@given(lengths=lengths, name=st.sampled_from(FILE_NAMES), key=st.sampled_from(ROW_KEYS),
       data_=st.data())
def test_arrays_of_the_wrong_shape_or_row_count_are_refused(lengths, name, key, data_):
    rows = base_rows(lengths)
    n, expected = len(rows["observations"]), 1 if key in ONE_DIM_KEYS else 2
    shape = data_.draw(st.lists(st.integers(0, 4), max_size=4).map(tuple).filter(
        lambda s: (len(s) - (len(s) == 2 and s[1] == 1 and expected == 1)) != expected
        or s[0] != n), label="shape")
    with tempfile.TemporaryDirectory() as tmp:
        d4rl_refusal(write_file(Path(tmp) / name, rows, {key: ("shape", shape)}))


@FEW
@given(lengths=lengths, name=st.sampled_from(FILE_NAMES), key=st.sampled_from(ROW_KEYS),
       at=st.floats(0, 1), data_=st.data())
def test_non_finite_values_and_flags_not_0_1_are_refused(lengths, name, key, at, data_):
    # 1e300 and 1e39 overflow float32: non-finite once read
    odd = [v for v in ODD_VALUES if abs(v) > 1e38 or key in FLAG_KEYS and v not in (0, 1)]
    value = data_.draw(st.sampled_from(odd), label="value")
    with tempfile.TemporaryDirectory() as tmp:
        error = d4rl_refusal(write_file(Path(tmp) / name, base_rows(lengths),
                                        {key: ("value", (at, value))}))
        assert f"'{key}'" in str(error)


@SOME
@given(lengths=lengths, name=st.sampled_from(FILE_NAMES),
       changes=st.dictionaries(st.sampled_from(ROW_KEYS), mutations, max_size=3),
       metadata=st.dictionaries(metadata_keys, metadata_values, max_size=3),
       extra=st.sets(st.sampled_from(["episode_0", "episode_7", "infos"]), max_size=2))
@example(lengths=[3, 4], name="hopper_medium-v2.hdf5", changes={}, metadata={"dataset_id": 5},
         extra=set())  # once an AttributeError (the name was not a string)
@example(lengths=[3, 4], name="data.h5", changes={"observations": (DROP, None)}, metadata={},
         extra={"episode_0"})  # a Minari data file passed as a D4RL file
def test_any_d4rl_layout_loads_or_is_refused_in_one_line(lengths, name, changes, metadata,
                                                         extra):
    with tempfile.TemporaryDirectory() as tmp:
        path = write_file(Path(tmp) / name, base_rows(lengths), changes, metadata, tuple(extra))
        loads_or_refuses(path)


def valid_file_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        return write_file(Path(tmp) / "good.hdf5", base_rows([5, 6]),
                          metadata={"algorithm": b"SAC"}).read_bytes()


GOOD_BYTES = valid_file_bytes()
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


@SOME
@given(content=st.one_of(
    st.binary(max_size=256),
    st.binary(max_size=512).map(lambda b: HDF5_SIGNATURE + b),
    st.integers(0, len(GOOD_BYTES) - 1).map(lambda n: GOOD_BYTES[:n]),
    st.tuples(st.integers(0, len(GOOD_BYTES) - 1), st.binary(min_size=1, max_size=64)).map(
        lambda t: GOOD_BYTES[:t[0]] + t[1] + GOOD_BYTES[t[0] + len(t[1]):])))
@example(content=b"")
def test_garbage_truncated_or_damaged_bytes_load_or_are_refused(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hopper_medium-v2.hdf5"
        path.write_bytes(content)
        damaged_copy = len(content) >= 1024 and content[:8] == HDF5_SIGNATURE
        loads_or_refuses(path, must_fail=not damaged_copy)


# -- Minari directories ------------------------------------------------------------------------

EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")


def minari_episodes(lengths: list[int]) -> list[dict]:
    rng = np.random.default_rng(len(lengths))
    return [minari_episode(length, i % 2 == 0, rng) for i, length in enumerate(lengths)]


def write_minari(directory: Path, episodes: list[dict], changes: dict | None = None,
                 dict_observations: dict | None = None, extra: tuple = ()) -> Path:
    """A Minari dataset of ``episodes``; ``changes`` {(episode, key): mutation}."""
    write_minari_dir(directory, [{"actions": e["actions"]} for e in episodes])
    with h5py.File(directory / "data" / "main_data.hdf5", "a") as handle:
        for i, episode in enumerate(episodes):
            group = handle[f"episode_{i}"]
            for key in EPISODE_KEYS:
                if key in group:
                    del group[key]
                value = episode[key]
                if changes and (i, key) in changes:
                    value = mutate(value, changes[i, key])
                if key == "observations" and dict_observations is not None and i == 0:
                    sub = group.create_group("observations")
                    for name, shape in dict_observations.items():
                        sub.create_dataset(name, data=np.zeros(shape, dtype=np.float32))
                    continue
                write_node(group, key, value)
        for key in extra:
            if key == "episode_as_array":
                handle.create_dataset(f"episode_{len(episodes)}", data=np.zeros(3))
            else:
                handle.create_group(key)
    return directory


@FEW
@given(lengths=st.lists(st.integers(1, 6), min_size=1, max_size=3), data_=st.data(),
       key=st.sampled_from(EPISODE_KEYS), what=st.sampled_from([*NON_NUMERIC, DROP, GROUP, EMPTY]))
@example(lengths=[3, 4], data_=None, key="actions", what=EMPTY)  # once an AttributeError
@example(lengths=[3, 4], data_=None, key="rewards", what="compound")  # once a DTypePromotionError
def test_a_minari_episode_with_a_missing_non_numeric_or_empty_array_is_refused(lengths, data_,
                                                                               key, what):
    episode = data_.draw(st.integers(0, len(lengths) - 1), label="episode") if data_ else 0
    mutation = ("dtype", what) if what in NON_NUMERIC else (what, None)
    with tempfile.TemporaryDirectory() as tmp:
        directory = write_minari(Path(tmp) / "bad-v0", minari_episodes(lengths),
                                 {(episode, key): mutation})
        error = loads_or_refuses(directory, must_fail=True)
        assert f"episode_{episode}: " in str(error) and key in str(error)


@SOME
@given(lengths=st.lists(st.integers(1, 6), min_size=1, max_size=3),
       changes=st.dictionaries(st.tuples(st.integers(0, 2), st.sampled_from(EPISODE_KEYS)),
                               mutations, max_size=3),
       dict_observations=st.none() | st.dictionaries(
           st.sampled_from(["observation", "achieved_goal", "desired_goal", "other"]),
           st.lists(st.integers(0, 8), min_size=0, max_size=3).map(tuple), max_size=3),
       extra=st.sets(st.sampled_from(["episode_as_array", "episode_x", "not_an_episode"]),
                     max_size=2))
def test_any_minari_episode_layout_loads_or_is_refused_in_one_line(lengths, changes,
                                                                   dict_observations, extra):
    with tempfile.TemporaryDirectory() as tmp:
        directory = write_minari(Path(tmp) / "bad-v0", minari_episodes(lengths), changes,
                                 dict_observations, tuple(extra))
        must_fail = any(what in (DROP, GROUP, EMPTY) and key != "observations"
                        for (i, key), (what, _) in changes.items() if i < len(lengths))
        loads_or_refuses(directory, must_fail)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=3)
    | st.dictionaries(st.text(max_size=6), children, max_size=3), max_leaves=8)
METADATA_FIELDS = ("dataset_id", "total_episodes", "data_format", "env_spec", "action_space",
                   "ref_min_score", "ref_max_score")
# What a metadata.json field may be: any JSON value, or one as a JSON string (Minari's specs).
field_values = json_values | json_values.map(json.dumps) | st.builds(
    lambda high, low: json.dumps({"type": "Box", "high": high, "low": low}), json_values,
    json_values) | st.builds(
    lambda env_id, steps: json.dumps({"id": env_id, "max_episode_steps": steps}),
    st.sampled_from(["Hopper-v5", "Foo-v0", "PointMaze_UMaze-v3"]) | json_values, json_values)


@SOME
@given(fields=st.dictionaries(st.sampled_from(METADATA_FIELDS), field_values, max_size=3),
       replace=st.none() | json_values.map(json.dumps) | st.text(max_size=30)
       | st.binary(max_size=30))
@example(fields={}, replace="[" * 100_000 + "]" * 100_000)  # once a RecursionError
@example(fields={}, replace='{"total_episodes": 1' + "0" * 5000 + "}")  # once a ValueError
@example(fields={"env_spec": '{"id": 1' + "0" * 5000 + "}"}, replace=None)  # once a ValueError
@example(fields={"env_spec": json.dumps({"id": "Foo-v0"}), "action_space": json.dumps(
    {"type": "Box", "high": [10**400], "low": [0]})}, replace=None)  # once an OverflowError
def test_any_minari_metadata_loads_or_is_refused_in_one_line(fields, replace):
    with tempfile.TemporaryDirectory() as tmp:
        directory = write_minari(Path(tmp) / "bad-v0", minari_episodes([4, 5]))
        path = directory / "data" / "metadata.json"
        if replace is None:
            path.write_text(json.dumps(json.loads(path.read_text()) | fields), encoding="utf-8")
        elif isinstance(replace, bytes):
            path.write_bytes(replace)
        else:
            path.write_text(replace, encoding="utf-8")
        loads_or_refuses(directory)


@FEW
@given(remove=st.sets(st.sampled_from(["data/metadata.json", "data/main_data.hdf5"]),
                      min_size=1),
       replace_with=st.sampled_from(["nothing", "directory", "garbage"]))
def test_a_minari_directory_missing_its_files_is_refused_in_one_line(remove, replace_with):
    with tempfile.TemporaryDirectory() as tmp:
        directory = write_minari(Path(tmp) / "bad-v0", minari_episodes([4]))
        for name in sorted(remove):
            (directory / name).unlink()
            if replace_with == "directory":
                (directory / name).mkdir()
            elif replace_with == "garbage":
                (directory / name).write_bytes(b"\xff\x00garbage")
        loads_or_refuses(directory, must_fail=True)


# -- specs -------------------------------------------------------------------------------------

BASE_SPEC = {
    "name": "tiny", "title": "Tiny grid", "description": "one method on random Hopper data",
    "methods": [{"key": "td3_bc", "algo": "td3_bc", "label": "TD3+BC",
                 "config": {"alpha": 2.5}}],
    "datasets": ["hopper-random", "antmaze-umaze"],
    "hyperparameters": {"hopper-random": {"policy_freq": 2}},
    "figure": "bars",
    "profiles": {"smoke": {"description": "tiny", "data": "zoo/{env}-random", "size": 2000,
                           "steps": 200, "seeds": [0, 1], "eval_every": 100,
                           "eval_episodes": 2, "families": {"hopper": {"steps": 100}}}},
}
REQUIRED_SPEC_KEYS = ("name", "title", "methods", "datasets", "profiles")

yaml_scalars = (st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10)
                | st.dates())
yaml_values = st.recursive(yaml_scalars, lambda children: st.lists(children, max_size=3)
                           | st.dictionaries(st.text(max_size=6), children, max_size=3),
                           max_leaves=6)


def mistyped(expected) -> st.SearchStrategy:
    types = expected if isinstance(expected, tuple) else (expected,)
    return yaml_values.filter(lambda v: not isinstance(v, types)
                              or isinstance(v, bool) and int in types)


def spec_refusal(spec, must_fail: bool = True, names: tuple[str, ...] = ()) -> None:
    """Load ``spec`` (a document, YAML text or bytes) from a file; a refusal is one line."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "spec.yaml"
        if isinstance(spec, bytes):
            path.write_bytes(spec)
        elif isinstance(spec, str):
            path.write_text(spec, encoding="utf-8")
        else:
            path.write_text(yaml.safe_dump(spec, allow_unicode=True), encoding="utf-8")
        try:
            load_spec(str(path))
        except SpotError as error:
            assert_one_line(error, *names)
            return
        assert not must_fail, f"loaded: {path.read_text(errors='replace')[:500]}"


def copy_spec() -> dict:
    return json.loads(json.dumps(BASE_SPEC))


def test_the_base_spec_loads():
    spec_refusal(copy_spec(), must_fail=False)


@FEW
@given(key=st.text(min_size=1, max_size=12).filter(lambda k: k not in SPEC_KEYS),
       value=yaml_values)
@example(key="a\nb", value=1)  # a key with a line break, once a two-line message
def test_an_unknown_top_level_key_is_refused(key, value):
    spec_refusal(copy_spec() | {key: value}, names=("spec.yaml", "unknown key"))


@SOME
@given(data_=st.data(), key=st.sampled_from(sorted(SPEC_KEYS)))
def test_a_mistyped_top_level_key_is_refused(data_, key):
    value = data_.draw(mistyped(SPEC_KEYS[key]), label="value")
    spec_refusal(copy_spec() | {key: value}, names=("spec.yaml", f"'{key}'"))


@FEW
@given(missing=st.sets(st.sampled_from(REQUIRED_SPEC_KEYS), min_size=1))
def test_a_spec_missing_a_required_key_is_refused(missing):
    spec = {k: v for k, v in copy_spec().items() if k not in missing}
    spec_refusal(spec, names=("spec.yaml", "missing key"))


profile_breakage = st.one_of(
    st.tuples(st.just("name"), st.text(max_size=10).filter(lambda n: n not in PROFILES)),
    st.tuples(st.just("not_a_mapping"), yaml_values.filter(lambda v: not isinstance(v, dict))),
    st.tuples(st.just("unknown_key"), st.text(min_size=1, max_size=10).filter(
        lambda k: k not in PROFILE_KEYS)),
    st.tuples(st.just("missing"), st.sampled_from(["data", "steps", "seeds"])),
    st.tuples(st.just("mistyped"), st.sampled_from(sorted(PROFILE_KEYS))),
    st.tuples(st.just("seeds"), st.lists(yaml_scalars, max_size=3).filter(
        lambda s: not s or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                                   for x in s) or len(set(s)) != len(s))),
    st.tuples(st.just("at_least_one"), st.sampled_from(["steps", "size", "eval_every",
                                                        "eval_episodes", "log_every"])),
)


@SOME
@given(breakage=profile_breakage, data_=st.data())
@example(breakage=("data", "zoo/{env!z}-random"), data_=None)  # once a ValueError
@example(breakage=("data", "zoo/{env:d}-random"), data_=None)  # once a ValueError
@example(breakage=("data", "zoo/{env:{level}}"), data_=None)  # once a ValueError
@example(breakage=("data", "zoo/{env:{x}}"), data_=None)  # once a KeyError
def test_a_bad_profile_is_refused(breakage, data_):
    spec = copy_spec()
    profile = spec["profiles"]["smoke"]
    what, argument = breakage
    if what == "name":
        spec["profiles"][argument] = spec["profiles"].pop("smoke")
    elif what == "not_a_mapping":
        spec["profiles"]["smoke"] = argument
    elif what == "unknown_key":
        profile[argument] = 1
    elif what == "missing":
        del profile[argument]
    elif what == "mistyped":
        profile[argument] = data_.draw(mistyped(PROFILE_KEYS[argument]), label="value")
    elif what == "seeds":
        profile["seeds"] = argument
    elif what == "at_least_one":
        profile[argument] = data_.draw(st.integers(max_value=0), label="value")
    elif what == "data":
        profile["data"] = argument
    spec_refusal(spec, names=("spec.yaml",))


data_patterns = st.lists(st.sampled_from(
    ["{", "}", "env", "level", "!", "r", "z", ":", "d", ">5", "[0]", ".x", "zoo/", "-", "/",
     "{env}", "{level}", "hopper"]), max_size=8).map("".join)


@SOME
@given(pattern=data_patterns)
def test_any_data_pattern_loads_or_is_refused_in_one_line(pattern):
    spec = copy_spec()
    spec["profiles"]["smoke"]["data"] = pattern
    spec_refusal(spec, must_fail=False)


TD3_BC_KEYS = {f.name for f in dataclasses.fields(algorithm("td3_bc").Config)}
method_breakage = st.one_of(
    st.tuples(st.just("not_a_mapping"), yaml_values.filter(lambda v: not isinstance(v, dict))),
    st.tuples(st.just("algo"), st.text(max_size=12).filter(lambda a: a not in ALGORITHMS)),
    st.tuples(st.just("missing"), st.sampled_from(["key", "algo"])),
    st.tuples(st.just("unknown_config_key"), st.text(min_size=1, max_size=10).filter(
        lambda k: k not in TD3_BC_KEYS)),
    st.tuples(st.just("config_value"), st.sampled_from(["alpha", "discount", "hidden",
                                                        "batch_size", "normalize_states"])),
    st.tuples(st.just("per_dataset"), st.text(max_size=12).filter(
        lambda d: d not in BASE_SPEC["datasets"])),
    st.tuples(st.just("twice"), st.just(None)),
)


@SOME
@given(breakage=method_breakage, data_=st.data())
@example(breakage=("config_big", 10**400), data_=None)  # once an OverflowError
def test_a_bad_method_is_refused(breakage, data_):
    spec = copy_spec()
    method = spec["methods"][0]
    what, argument = breakage
    if what == "not_a_mapping":
        spec["methods"][0] = argument
    elif what == "algo":
        method["algo"] = argument
    elif what == "missing":
        del method[argument]
    elif what == "unknown_config_key":
        method["config"][argument] = 1
    elif what == "config_value":
        hint = {"alpha": float, "discount": float, "hidden": (list, tuple),
                "batch_size": int, "normalize_states": bool}[argument]
        value = data_.draw(mistyped(hint).filter(
            lambda v: not (hint is float and isinstance(v, int) and not isinstance(v, bool))),
            label="value")
        if argument in ("alpha", "discount"):
            value = data_.draw(st.sampled_from([value, math.nan, -1.0, 10**400]), label="v")
        method["config"][argument] = value
    elif what == "config_big":
        method["config"]["tau"] = argument
    elif what == "per_dataset":
        method["per_dataset"] = {argument: {"alpha": 1.0}}
    elif what == "twice":
        spec["methods"].append(dict(method))
    spec_refusal(spec, names=("spec.yaml",) if what in ("not_a_mapping", "missing",
                                                        "per_dataset", "twice") else ())


def paths_of(value, prefix=()):
    """Every path into a spec document (keys and list indices), the root excepted."""
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list):
        items = enumerate(value)
    else:
        return
    for key, child in items:
        yield (*prefix, key)
        yield from paths_of(child, (*prefix, key))


SPEC_PATHS = list(paths_of(BASE_SPEC))


@SOME
@given(edits=st.lists(st.tuples(st.sampled_from(SPEC_PATHS), st.booleans(), yaml_values),
                      min_size=1, max_size=3))
def test_any_edited_spec_loads_or_is_refused_in_one_line(edits):
    """Values replaced, or keys added, anywhere in the spec."""
    spec = copy_spec()
    for path, add_key, value in edits:
        parent = spec
        try:
            for key in path[:-1]:
                parent = parent[key]
            if add_key and isinstance(parent, dict):
                parent[f"{path[-1]}_extra"] = value
            else:
                parent[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit replaced the path's parent
    spec_refusal(spec, must_fail=False)


PAPER_FILES = sorted(f"paper/{p.name}" for p in (REPRODUCTIONS / "paper").iterdir())
method_papers = st.none() | st.text(max_size=12) | st.sampled_from(
    ["spot", "gaussian", "score", "dataset"]) | st.dictionaries(
    st.sampled_from(["method", "knob", "value", "dataset", "nope"]) | st.text(max_size=5),
    yaml_scalars | st.sampled_from(["BCQ", "phi", 0.05, 10**400]), max_size=3)


@SOME
@given(file=st.sampled_from([*PAPER_FILES, "paper", "nope.csv", "table7.yaml", "../pyproject.toml",
                             "/dev/null", ""]) | st.text(max_size=10),
       paper=method_papers, suffix=st.none() | st.text(max_size=4))
@example(file="paper/table8_constraint_strength.csv", paper={"method": "BCQ", "value": 10**400},
         suffix=None)  # once an OverflowError
def test_any_paper_reference_loads_or_is_refused_in_one_line(file, paper, suffix):
    spec = copy_spec()
    spec["paper"] = {"file": file} | ({} if suffix is None else {"suffix": suffix})
    if paper is not None:
        spec["methods"][0]["paper"] = paper
    spec_refusal(spec, must_fail=False)


@FEW
@given(document=yaml_values.filter(lambda v: not isinstance(v, dict)))
def test_a_document_that_is_not_a_mapping_is_refused(document):
    spec_refusal(document, names=("spec.yaml",))


@SOME
@given(text=st.text(max_size=80) | st.binary(max_size=80))
@example(text=b"name: \xff\xfe\n")  # not UTF-8: once a UnicodeDecodeError
@example(text="a: " + "9" * 5000)  # past Python's int digits limit: once a ValueError
@example(text="[" * 5000 + "]" * 5000)  # nested too deep: once a RecursionError
@example(text="a: [1, 2\nb: {")
@example(text="a: !!python/object:os.system x")
def test_any_text_is_refused_in_one_line(text):
    spec_refusal(text, names=("spec.yaml",))


# -- the command line: exit code and stderr ----------------------------------------------------

def bad_inputs(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """A few fixed bad inputs: {case: (spot arguments, what stderr says)}."""
    rows = base_rows([5, 6])
    garbage = tmp / "garbage.hdf5"
    garbage.write_bytes(HDF5_SIGNATURE + bytes(range(256)))
    minari = write_minari(tmp / "minari-v0", minari_episodes([4, 5]),
                          {(1, "rewards"): ("dtype", "bytes")})
    bad_yaml, unknown_key = tmp / "bad.yaml", tmp / "unknown.yaml"
    bad_yaml.write_bytes(b"name: [\xff")
    unknown_key.write_text(yaml.safe_dump(copy_spec() | {"titel": "x"}))
    return {
        "missing key": (["datasets", "info", str(write_file(
            tmp / "a.hdf5", {k: v for k, v in rows.items() if k != "actions"}))],
            "missing required key 'actions'"),
        "string dtype": (["datasets", "info", str(write_file(
            tmp / "b.hdf5", rows, {"rewards": ("dtype", "bytes")}))], "key 'rewards' has dtype"),
        "group": (["datasets", "info", str(write_file(
            tmp / "c.hdf5", rows, {"observations": (GROUP, None)}))], "is a group"),
        "garbage": (["datasets", "info", str(garbage)], "not a readable HDF5 file"),
        "past float32": (["datasets", "info", str(write_file(  # once a RuntimeWarning too
            tmp / "d.hdf5", rows, {"observations": ("value", (0.5, 1e300))}))],
            "key 'observations' has a non-finite value"),
        "minari": (["datasets", "info", str(minari)], "key 'rewards' has dtype"),
        "spec not UTF-8": (["report", str(bad_yaml)], "not valid YAML"),
        "spec unknown key": (["report", str(unknown_key)], "unknown key 'titel'"),
    }


def test_bad_inputs_exit_non_zero_with_one_line_on_stderr(tmp_path, capsys):
    for case, (argv, message) in bad_inputs(tmp_path).items():
        assert main(argv) == 2, case
        stderr = capsys.readouterr().err
        assert stderr.startswith("spot: error: ") and stderr.count("\n") == 1, (case, stderr)
        assert message in stderr and "Traceback" not in stderr, (case, stderr)


@pytest.mark.parametrize("case", ["garbage", "past float32"])
def test_the_spot_command_exits_non_zero_with_one_line(tmp_path, case):
    """The same through the interpreter: nothing else (HDF5's diagnostics, a warning) on
    stderr."""
    argv, message = bad_inputs(tmp_path)[case]
    done = subprocess.run([sys.executable, "-m", "spot.cli", *argv], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith("spot: error: ") and done.stderr.count("\n") == 1
    assert message in done.stderr
