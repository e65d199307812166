"""The zoo's manifest, shared by its recipes: each file's statistics and checksum as recorded,
the machine that made it, and `verify`, which checks the shipped assets and every cached file
against it."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import gymnasium as gym
import h5py
import mujoco
import numpy as np
import torch

from spot.data.d4rl import ROW_KEYS
from spot.data.dataset import episode_returns
from spot.data.scores import D4RL_REF_SCORES, normalize
from spot.data.zoo import (
    assets_dir,
    content_checksum,
    manifest_path,
    parse_zoo_id,
    read_manifest,
    zoo_path,
)
from spot.runs import atomic_write_text


def write_manifest(manifest: dict) -> None:
    manifest_path().parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(manifest_path(), json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def dataset_stats(arrays: dict[str, np.ndarray], family: str) -> dict:
    """Rows, episodes, flags and the complete episodes' returns. On AntMaze an episode ends at
    its time limit alone (terminals mark goal rows inside it), its return counts its goal rows,
    and the normalised score is D4RL's evaluation's: 100 x the share of episodes that reached
    the evaluation goal."""
    antmaze = family == "antmaze"
    returns = episode_returns(arrays, ends_at_terminals=not antmaze)
    ref_min, ref_max = D4RL_REF_SCORES[family]
    stats = {"rows": int(len(arrays["rewards"])), "episodes": int(returns.size),
             "terminals": int(np.sum(arrays["terminals"])),
             "timeouts": int(np.sum(arrays["timeouts"]))}
    if returns.size:
        score = 100.0 * np.mean(returns > 0) if antmaze else normalize(returns.mean(), ref_min,
                                                                        ref_max)
        stats |= {"return_mean": float(returns.mean()), "return_std": float(returns.std()),
                  "return_min": float(returns.min()), "return_max": float(returns.max()),
                  "normalized_score": float(score)}
    return stats


def record_file(dataset_id: str, extra: dict | None = None,
                assets: dict | None = None) -> dict:
    """Record a cached full-size file in the manifest: its statistics, checksum, the machine
    that made it, ``extra`` values, and the checksum it replaces; ``assets`` ({env: {key:
    {field: value}}}) are shipped assets to note under the env's entry."""
    entry = file_stats(dataset_id) | (extra or {}) | {"made_on": made_on()}
    manifest = read_manifest()
    for family, keys in (assets or {}).items():
        for key, fields in keys.items():
            manifest["envs"][family].setdefault(key, {}).update(fields)
    previous = manifest["datasets"].get(dataset_id, {})
    if previous.get("checksum") not in (None, entry["checksum"]):
        entry["replaces"] = {key: previous[key] for key in ("checksum", "made_on")
                             if key in previous}
    manifest["datasets"][dataset_id] = entry
    manifest["versions"] = {"gymnasium": gym.__version__, "mujoco": mujoco.__version__,
                            "numpy": np.__version__, "torch": torch.__version__}
    write_manifest(manifest)
    return entry


def file_stats(dataset_id: str) -> dict:
    """A cached zoo file's manifest statistics and checksum, read from the file (what
    `record` writes and `verify` checks)."""
    family, _ = parse_zoo_id(dataset_id)
    path = zoo_path(dataset_id)
    with h5py.File(path, "r") as handle:
        arrays = {key: handle[key][()] for key in ROW_KEYS if key in handle}
    return dataset_stats(arrays, family) | {"checksum": content_checksum(path)}


def made_on() -> dict:
    """Where a file was made: the code and the CPU (a rollout's floats round by the CPU's
    vector instructions, so another CPU kind can make another file of the same recipe)."""
    from spot.machine import LOADED_COMMIT, machine

    here = machine()
    return {"commit": LOADED_COMMIT} | {key: here[key] for key in ("processor", "cpu_capability")}


def verify(progress: bool = True) -> list[str]:
    """Check the shipped behaviour policies' and medium-replay actions' checksums, and
    recompute checksum and statistics of every cached full-size file in the manifest;
    returns one line per problem (empty when all agree)."""
    problems = []
    manifest = read_manifest()
    for family, entry in sorted(manifest["envs"].items()):
        shipped = {f"{level} policy": policy
                   for level, policy in sorted(entry.get("policies", {}).items())}
        if "actions" in entry.get("medium_replay", {}):
            shipped["medium-replay actions"] = entry["medium_replay"]["actions"]
        for what, asset in shipped.items():
            path = assets_dir() / asset["file"]
            sha = file_sha(path) if path.is_file() else None
            if sha is None:
                problems.append(f"{family} {what}: {path} is missing")
            elif sha != asset["sha256"]:
                problems.append(f"{family} {what}: {path} has sha256 {sha[:12]}…, "
                                f"manifest says {asset['sha256'][:12]}…")
    for dataset_id, expected in sorted(manifest["datasets"].items()):
        path = zoo_path(dataset_id)
        if not path.is_file():
            continue
        actual = file_stats(dataset_id)
        _, level = parse_zoo_id(dataset_id)
        differ = [key for key, value in expected.items() if key in actual and not (
            actual[key] == value or isinstance(value, float) and np.isclose(value, actual[key]))]
        if differ == ["checksum"]:
            from spot.machine import cpu_label

            recorded, here = expected.get("made_on", {}), made_on()
            recorded_on = cpu_label(recorded) or "a machine the manifest does not name"
            where = f"recorded on {recorded_on}, checked on {cpu_label(here)}"
            if recorded.get("commit") not in (None, here["commit"]):
                where += f" at {here['commit']} (recorded at {recorded['commit']})"
            problems.append(
                f"{dataset_id}: checksum is {actual['checksum'][:12]}…, manifest says "
                f"{expected['checksum'][:12]}…, while its statistics agree to 1e-5: the same "
                f"recipe, its floats rounded differently ({where})" + (
                    "" if level == "medium-replay" else
                    f"; a file collected before 2026-12-16, when the policy's sums took one "
                    f"fixed order, can differ so: spot datasets generate {dataset_id} "
                    f"remakes it"))
            continue
        problems += [f"{dataset_id}: {key} is {actual[key]}, manifest says {expected[key]}"
                     for key in differ]
    return problems
