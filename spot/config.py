"""Typed config dataclasses that round-trip through JSON, with one-line errors for bad keys;
`TrainConfig`, how a run trains, and `resolve_config`, a run's full config (which run
directories are named by), without the trainer."""
from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any

from spot.errors import SpotError

# Names the command line offers before torch is imported; spot.train and spot.nets give them
# their meaning.
PRECISIONS = ("fp32", "bf16")
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune")


# Range checks for configs' __post_init__: a ValueError, which `config_from_dict` turns into
# one line naming the config and the setting.

def check_positive(**values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ValueError(f"{name} must be positive, got {value!r}")


def check_at_least(minimum: float, **values: float) -> None:
    for name, value in values.items():
        if not value >= minimum:
            raise ValueError(f"{name} must be at least {minimum}, got {value!r}")


def check_unit(**values: float) -> None:
    """Values in [0, 1]."""
    for name, value in values.items():
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value!r}")



def config_from_dict(cls, values: dict[str, Any], where: str = "config"):
    """Build dataclass ``cls`` from ``values``, rejecting unknown keys and wrong types."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise SpotError(f"{where}: unknown key {key!r}; known keys: {', '.join(fields)}")
        kwargs[key] = _coerce(value, hints[key], f"{where}: key '{key}'")
    try:
        return cls(**kwargs)
    except ValueError as error:
        raise SpotError(f"{where}: {error}") from None


def _coerce(value, hint, where: str):
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        hint = next(option for option in options if option is not type(None))
        origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise SpotError(f"{where} must be a list, got {value!r}")
        item = typing.get_args(hint)[0]
        return tuple(_coerce(v, item, where) for v in value)
    if hint is float and isinstance(value, int | float) and not isinstance(value, bool):
        try:
            return float(value)
        except OverflowError:  # an integer past float's range
            raise SpotError(f"{where} must be float, got an integer of {len(str(abs(value)))} "
                            "digits, past float's range") from None
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint in (bool, str) and isinstance(value, hint):
        return value
    if hint in (int, float, bool, str):
        raise SpotError(f"{where} must be {hint.__name__}, got {value!r}")
    return value


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` from the command line; the value is read as JSON where it parses."""
    if "=" not in text:
        raise SpotError(f"--set {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), json.loads(raw)
    except json.JSONDecodeError:
        return key.strip(), raw


@dataclasses.dataclass
class TrainConfig:
    """How a run trains. Offline runs learn from ``dataset``; online runs (``online=True``)
    step one ``env`` per member into a replay buffer, after ``random_steps`` uniform-random
    actions, and count ``steps`` in environment steps (one update per step)."""

    algo: str
    dataset: str | None = None
    env: str | None = None
    dataset_size: int | None = None
    view: str = "qlearning"
    steps: int = 1_000_000
    seed: int = 0
    members: int = 1
    eval_every: int = 5000
    eval_episodes: int = 10
    eval_stochastic: bool = False
    log_every: int = 1000
    checkpoint_every: int | None = None
    snapshot_every: int | None = None
    device: str = "cpu"
    divergence_threshold: float = 1e6
    online: bool = False
    random_steps: int = 0
    buffer_capacity: int | None = None
    init_from: str | None = None  # fine-tuning: the offline run whose final state starts this one
    # "bf16": the updates under bfloat16 autocast (opt-in; evaluation, the behaviour model's
    # fit and SPOT's density penalty stay float32). Its speed is Table 9's bf16 column, its
    # effect on SPOT's score the precision spec's report.
    precision: str = "fp32"
    # Offline runs: at every evaluation, Q1 on ``probe_size`` fixed dataset pairs and the
    # policy's squared distance to their actions (`probe_indices`); 0 records neither.
    probe_size: int = 0

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise SpotError(f"unknown precision {self.precision!r}; known: "
                            f"{', '.join(PRECISIONS)}")
        for name in ("steps", "members", "eval_every", "eval_episodes", "log_every"):
            if getattr(self, name) < 1:
                raise SpotError(f"{name} must be at least 1, got {getattr(self, name)}")
        if (self.dataset is None) == (self.env is None):
            raise SpotError("a run needs exactly one of a dataset or (online) an env")
        if self.env is not None and not self.online:
            raise SpotError("a run without a dataset must be online")
        if self.probe_size < 0 or (self.probe_size and self.online):
            raise SpotError(f"probe_size must be 0, or positive for an offline run; got "
                            f"{self.probe_size}")

    @property
    def member_seeds(self) -> list[int]:
        return [self.seed + k for k in range(self.members)]


def resolve_config(train: TrainConfig, agent_overrides: dict | None = None) -> dict:
    """The full config of a run: trainer settings and the algorithm's config, with the paper's
    defaults, then the dataset's own defaults (SPOT's per-dataset lambda), then overrides."""
    from spot.agents import algorithm  # the registry imports every algorithm (and torch)

    agent_cls = algorithm(train.algo)
    values = {}
    if train.dataset and hasattr(agent_cls.Config, "defaults_for"):
        values = agent_cls.Config.defaults_for(train.dataset)
    values |= agent_overrides or {}
    agent_config = config_from_dict(agent_cls.Config, values, f"{train.algo} config")
    return {"train": dataclasses.asdict(train), "agent": dataclasses.asdict(agent_config)}
