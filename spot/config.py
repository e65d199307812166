"""Typed config dataclasses that round-trip through JSON, with one-line errors for bad keys."""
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
