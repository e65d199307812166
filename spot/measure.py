"""Measurement specs: the paper's timing comparisons as data, measured here and reported.

A spec with a ``kind`` is a measurement, not a grid of training runs:

- ``inference`` (Figure 3): the wall time of full trajectories in the simulator with each
  method's deterministic action, and within it the time of the policy alone;
- ``train_time`` (Table 9): each method's gradient-step rate through the trainer's own step
  (`spot.bench.make_step`), the time of 1M steps extrapolated from it, and the behaviour-model
  pre-training a method does first, timed and extrapolated separately; at fp32 and, where the
  hardware has bfloat16 units, at bf16.

`measure` writes one JSON file per method (and precision) as soon as it is measured, under the
runs directory, so a killed measurement loses only the method it was timing; a file measured on
this machine with the same settings is kept, one from another machine is measured again, so
that one report's numbers come from one machine. `build_measurement_report` reads those files
and the paper's CSV only.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from spot.errors import SpotError
from spot.paths import REPRODUCTIONS

KINDS = ("inference", "train_time")
SPEC_KEYS = {"name": str, "title": str, "description": str, "kind": str, "env": str,
             "methods": list, "paper": dict, "profiles": dict}
METHOD_KEYS = {"key": str, "algo": str, "label": str, "config": dict, "paper": str}
PROFILE_KEYS = {
    "inference": {"description": str, "trajectories": int, "warmup": int, "threads": int},
    "train_time": {"description": str, "steps": int, "warmup": int, "behavior_steps": int,
                   "threads": int, "precisions": list},
}
REQUIRED = {"inference": ("trajectories",), "train_time": ("steps", "behavior_steps")}
# Table 9's CSV: one row per method, the minutes of 1M steps and the hardware they ran on.
PAPER_COLUMNS = ("method", "train_time_1m_steps_minutes", "hardware")
MEASURED_PRECISIONS = ("fp32", "bf16")
ONE_MILLION = 1_000_000
REFERENCE = "spot"  # reports give each time as a ratio to SPOT's, as the paper compares


@dataclass
class MeasuredMethod:
    key: str
    algo: str
    label: str
    config: dict = field(default_factory=dict)
    paper: str | None = None  # the method's name in the paper's CSV


@dataclass
class MeasurementProfile:
    name: str
    description: str = ""
    trajectories: int = 100  # inference
    steps: int = 3000  # train_time: gradient steps timed per method
    behavior_steps: int = 500  # train_time: behaviour-model fit steps timed
    warmup: int = 20
    threads: int | None = None  # None: torch's default (every core)
    precisions: list[str] = field(default_factory=lambda: list(MEASURED_PRECISIONS))

    def settings(self, kind: str) -> dict:
        """What a measurement of this profile depends on (part of its file's identity)."""
        keys = (("trajectories", "warmup") if kind == "inference"
                else ("steps", "behavior_steps", "warmup"))
        return {key: getattr(self, key) for key in keys} | {"threads": self.threads}


@dataclass
class MeasurementSpec:
    name: str
    title: str
    kind: str
    env: str
    methods: list[MeasuredMethod]
    profiles: dict[str, MeasurementProfile]
    description: str = ""
    paper: dict = field(default_factory=dict)
    path: Path | None = None

    def profile(self, name: str) -> MeasurementProfile:
        if name not in self.profiles:
            raise SpotError(f"spec {self.name} has no profile {name!r}; it has: "
                            f"{', '.join(self.profiles)}")
        return self.profiles[name]


def parse_measurement_spec(raw: dict, path: Path) -> MeasurementSpec:
    """A measurement spec from its YAML mapping; one line naming the key at fault."""
    from spot.agents import algorithm
    from spot.config import config_from_dict
    from spot.envs import env_info
    from spot.spec import _check, profile_entries

    _check(raw, SPEC_KEYS, str(path))
    for key in ("name", "title", "kind", "env", "methods", "profiles"):
        if key not in raw:
            raise SpotError(f"{path}: missing key '{key}'")
    kind = raw["kind"]
    if kind not in KINDS:
        raise SpotError(f"{path}: unknown kind {kind!r}; allowed: {', '.join(KINDS)}")
    try:
        env_info(raw["env"])
    except SpotError as error:
        raise SpotError(f"{path}: env: {error}") from None
    if not raw["methods"]:
        raise SpotError(f"{path}: methods is empty; a spec names at least one method")
    if not any(isinstance(m, dict) and m.get("key") == REFERENCE for m in raw["methods"]):
        raise SpotError(f"{path}: methods has no method keyed {REFERENCE!r}: a measurement "
                        "is reported as ratios to SPOT's")
    methods: list[MeasuredMethod] = []
    for i, entry in enumerate(raw["methods"]):
        where = f"{path}: methods[{i}]"
        if not isinstance(entry, dict):
            raise SpotError(f"{where} must be a mapping")
        _check(entry, METHOD_KEYS, where)
        for key in ("key", "algo"):
            if key not in entry:
                raise SpotError(f"{where}: missing key '{key}'")
        method = MeasuredMethod(**{"label": entry["key"]} | entry)
        if any(m.key == method.key for m in methods):
            raise SpotError(f"{where}: method key {method.key!r} is used twice")
        try:  # an unknown algorithm, knob or value: refused before anything is measured
            config_from_dict(algorithm(method.algo).Config, method.config,
                             f"{where} ({method.algo} config)")
        except SpotError as error:
            raise SpotError(f"{where}: {error}") from None
        methods.append(method)
    profiles = {}
    for name, values, where in profile_entries(raw["profiles"], PROFILE_KEYS[kind],
                                               REQUIRED[kind], path):
        for key in ("trajectories", "steps", "behavior_steps", "threads"):
            if key in values and values[key] < 1:
                raise SpotError(f"{where}: key '{key}' must be at least 1, got {values[key]}")
        if "warmup" in values and values["warmup"] < 0:
            raise SpotError(f"{where}: key 'warmup' must be at least 0, got {values['warmup']}")
        unknown = [p for p in values.get("precisions", []) if p not in MEASURED_PRECISIONS]
        if unknown or values.get("precisions") == []:
            raise SpotError(f"{where}: precisions must name some of "
                            f"{', '.join(MEASURED_PRECISIONS)}, got {values['precisions']!r}")
        profiles[name] = MeasurementProfile(name=name, **values)
        profiles[name].description = profiles[name].description.strip()
    spec = MeasurementSpec(**{k: v for k, v in raw.items() if k not in ("methods", "profiles")},
                           methods=methods, profiles=profiles, path=path)
    _check_paper(spec, path)
    return spec


def _check_paper(spec: MeasurementSpec, path: Path) -> None:
    from spot.spec import _check

    _check(spec.paper, {"file": str}, f"{path}: paper")
    named = [m for m in spec.methods if m.paper]
    if "file" not in spec.paper:
        if named:
            raise SpotError(f"{path}: paper: method {named[0].key!r} names paper "
                            f"{named[0].paper!r}, but the spec has no paper file")
        return
    table = paper_table(spec)
    missing = [c for c in PAPER_COLUMNS if c not in table.columns]
    if missing:
        raise SpotError(f"{path}: paper: {spec.paper['file']} has no column {missing[0]!r}")
    for method in named:
        if method.paper not in set(table["method"]):
            raise SpotError(f"{path}: paper: method {method.key!r} names paper "
                            f"{method.paper!r}, not a method of {spec.paper['file']}")


def paper_table(spec: MeasurementSpec) -> pd.DataFrame:
    file = REPRODUCTIONS / spec.paper["file"]
    if not file.is_file():
        raise SpotError(f"{spec.path}: paper: file {spec.paper['file']!r} not found under "
                        f"{REPRODUCTIONS}")
    try:
        return pd.read_csv(file)
    except (ValueError, UnicodeDecodeError) as error:
        raise SpotError(f"{spec.path}: paper: {spec.paper['file']} is not a readable CSV "
                        f"file ({str(error).splitlines()[0]})") from None


# -- where measurements live ----------------------------------------------------------------

def measurement_dir(spec: MeasurementSpec, profile: str, device: str) -> Path:
    from spot.sweep import runs_root

    return runs_root() / "measurements" / f"{spec.name}-{profile}" / device.replace(":", "")


def _identity(spec: MeasurementSpec, method: MeasuredMethod, profile: MeasurementProfile,
              precision: str, device: str) -> dict:
    return {"kind": spec.kind, "env": spec.env, "algo": method.algo, "config": method.config,
            "precision": precision, "device": device} | profile.settings(spec.kind)


def measurement_path(spec: MeasurementSpec, method: MeasuredMethod,
                     profile: MeasurementProfile, precision: str, device: str) -> Path:
    identity = _identity(spec, method, profile, precision, device)
    digest = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:8]
    return (measurement_dir(spec, profile.name, device)
            / f"{method.key}-{precision}-{digest}.json")


def read_measurement(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as error:
        raise SpotError(f"{path}: not a readable measurement ({error}); delete it to measure "
                        "again") from None


# -- measuring ------------------------------------------------------------------------------

def bf16_hardware(device: str) -> str | None:
    """What computes bfloat16 natively on ``device`` (a CPU's AMX or AVX512-BF16 units, a GPU
    that supports it), or None where bf16 would be emulated and a rate would mean little."""
    import torch

    if device.startswith("cuda"):
        native = torch.cuda.is_bf16_supported(including_emulation=False)
        return torch.cuda.get_device_name(device) if native else None
    try:
        flags = next((line.split(":", 1)[1].split() for line in
                      Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), [])
    except OSError:
        return None
    found = [name for flag, name in (("amx_bf16", "AMX-BF16"), ("avx512_bf16", "AVX512-BF16"))
             if flag in flags]
    return ", ".join(found) or None


def _context(device: str) -> dict:
    from spot.machine import timing_context

    return timing_context(device) | {
        "cores": os.cpu_count(), "load_before": round(os.getloadavg()[0], 2),
        "measured_at": datetime.now(UTC).isoformat(timespec="seconds")}


MACHINE_KEYS = ("processor", "cpu_capability", "cuda", "threads", "torch")


def machine_of(record: dict) -> tuple:
    """What makes two measurements comparable: the same CPU, GPU, threads and torch."""
    return tuple(record.get(k) for k in MACHINE_KEYS)


def _same_machine(recorded: dict, now: dict) -> bool:
    return machine_of(recorded) == machine_of(now)


def _time_inference(spec: MeasurementSpec, method: MeasuredMethod,
                    profile: MeasurementProfile, device: str) -> dict:
    """Full trajectories in the simulator, each timed whole and the policy's calls in it
    summed (the policy alone, on the trajectory's own states)."""
    import torch

    from spot.bench import acting_policy
    from spot.envs import env_info, make_env

    select_action = acting_policy(method.algo, spec.env, torch.device(device), method.config)
    steps = env_info(spec.env).max_episode_steps
    simulator = make_env(spec.env)
    totals, policy, lengths = [], [], []
    try:
        observation, _ = simulator.reset(seed=0)
        for _ in range(profile.warmup):
            select_action(observation)
        for trajectory in range(profile.trajectories):
            observation, _ = simulator.reset(seed=trajectory)
            in_policy, started = 0.0, time.perf_counter()
            for length in range(1, steps + 1):  # noqa: B007
                before = time.perf_counter()
                action = select_action(observation)
                in_policy += time.perf_counter() - before
                observation, _, terminated, truncated, _ = simulator.step(action)
                if terminated or truncated:
                    break
            totals.append(time.perf_counter() - started)
            policy.append(in_policy)
            lengths.append(length)
    finally:
        simulator.close()
    return {"trajectory_s": totals, "policy_s": policy, "trajectory_steps": lengths}


def _time_training(spec: MeasurementSpec, method: MeasuredMethod,
                   profile: MeasurementProfile, precision: str, device: str) -> dict:
    """The gradient-step rate over ``steps`` steps, and the behaviour model's fit rate over
    ``behavior_steps`` steps for a method that fits one before its gradient steps."""
    from spot import bench
    from spot.agents import algorithm
    from spot.config import config_from_dict

    setup = bench.make_step(method.algo, spec.env, 1, device, precision,
                            overrides=method.config)
    rate = bench.time_steps(setup, profile.steps, profile.warmup)
    result = {"steps": profile.steps, "it_per_s": rate, "batch": setup.batch,
              "minutes_1m": ONE_MILLION / rate / 60}
    config = config_from_dict(algorithm(method.algo).Config, method.config, "config")
    # a behaviour model fitted first (timed apart), one trained inside each step, or none
    result["behavior"] = ("prefit" if getattr(config, "prefits_behavior", False) else
                          "joint" if hasattr(config, "behavior_hidden") else None)
    if result["behavior"] == "prefit":
        behavior = config.behavior
        fit = bench.make_step("vae", spec.env, 1, device, precision,
                              overrides=dataclasses.asdict(behavior))
        fit_rate = bench.time_steps(fit, profile.behavior_steps, profile.warmup)
        result |= {"behavior_fit_steps": behavior.steps, "behavior_it_per_s": fit_rate,
                   "behavior_minutes": behavior.steps / fit_rate / 60}
    return result


def measure(spec: MeasurementSpec, profile_name: str, device: str = "cpu",
            show=print) -> list[Path]:
    """Measure every method of the spec not measured yet on this machine (each file written
    when its method is done); returns the files of the profile, measured now or before."""
    import torch

    from spot.runs import atomic_write_text

    profile = spec.profile(profile_name)
    if profile.threads:
        torch.set_num_threads(profile.threads)
    now = _context(device)
    precisions = ["fp32"] if spec.kind == "inference" else profile.precisions
    hardware = bf16_hardware(device)
    if "bf16" in precisions and hardware is None:
        show(f"{spec.name}: bf16 not measured: {device} has no bfloat16 hardware")
        precisions = [p for p in precisions if p != "bf16"]
    paths = []
    for precision in precisions:
        for method in spec.methods:
            path = measurement_path(spec, method, profile, precision, device)
            paths.append(path)
            recorded = read_measurement(path)
            if recorded is not None and _same_machine(recorded, now):
                continue
            show(f"{spec.name}: measuring {method.label} ({precision}) ...")
            context = _context(device)
            if spec.kind == "inference":
                values = _time_inference(spec, method, profile, device)
                summary = (f"{np.mean(values['trajectory_s']):.3f} s a trajectory, "
                           f"policy {np.mean(values['policy_s']):.3f} s")
            else:
                values = _time_training(spec, method, profile, precision, device)
                summary = f"{values['it_per_s']:.1f} steps/s"
            show(f"{spec.name}: {method.label} ({precision}): {summary}")
            record = {"spec": spec.name, "profile": profile.name, "method": method.key,
                      "identity": _identity(spec, method, profile, precision, device),
                      "bf16_hardware": hardware} | context | values
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    return paths
