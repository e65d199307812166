"""Runs are files: a directory per run, every file written atomically (temp file + rename).

``config.json`` (the fully resolved config and its hash), ``metrics.csv``, ``checkpoint.pt``,
``result.json``. A run with ``result.json`` is finished and never recomputed; one with only a
checkpoint resumes from it.
"""
from __future__ import annotations

import datetime
import errno
import hashlib
import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import torch

from spot.errors import RunBusy, SpotError

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; parallel runs may then repeat shared work
    fcntl = None


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    temporary = _temporary(path)
    with open(temporary, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)


def atomic_torch_save(path: Path, state) -> None:
    temporary = _temporary(path)
    with open(temporary, "wb") as handle:
        torch.save(state, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)


@contextmanager
def exclusive_lock(path: Path, wait: bool = True) -> Iterator[bool]:
    """Hold an exclusive advisory lock on ``path`` (created if missing) for the block. Another
    process (or another handle in this one) that asks for it waits; the OS releases it when its
    holder dies, so a killed run never leaves it stuck. Guards work that several runs of one
    grid may need at once (a zoo dataset, a behaviour model): one does it, the others wait and
    then find it done. Not re-entrant: taking it again while holding it waits forever.
    ``wait=False`` does not wait: the block gets False when another holder has the lock (and
    True when it got it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if fcntl is None:  # no advisory locks on this platform
        yield True
        return
    with open(path, "a") as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        except OSError as error:  # a filesystem without locks (some network mounts)
            if error.errno not in (errno.ENOLCK, errno.EOPNOTSUPP):
                raise
            yield True  # unguarded, as on a platform without advisory locks
            return
        try:
            yield True
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def make_once(path: Path, make: Callable[[], None]) -> Path:
    """Call ``make`` to create the file ``path`` unless it exists, and return ``path``. Runs
    that need the same file at once (a zoo dataset, a behaviour model) make it once: the
    others wait on the lock and then find it there. ``make`` must write ``path`` atomically,
    so that a file that is there is complete."""
    if not path.is_file():
        with exclusive_lock(path.with_name(path.name + ".lock")):
            if not path.is_file():  # another process may have made it while this one waited
                make()
    return path


def config_hash(config: dict) -> str:
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


# Trainer settings that say where a run trains, not what it computes. A run's hash takes them
# at these values, so that a grid started on one machine can be reported, or resumed, on
# another (a resumed run is then not bit for bit what one device alone would have computed).
PLACEMENT = {"device": "cpu"}

# Settings added after runs were recorded, with their defaults: at the default a setting is
# left out of the hash, so that adding a knob does not rename the runs made before it.
# (gaussian_units and the stochastic variants' min(Q1, Q2), and the behaviour models' own
# initialisation, changed what those runs compute on 2026-12-13, before any was recorded.)
ADDED_LATER = {"train": {"precision": "fp32", "probe_size": 0},
               "agent": {"compile_mode": "default", "reward_shift": 0.0, "gaussian_units": "elbo"}}


def run_hash(config: dict) -> str:
    """The hash that names a run: its full config, placement settings and later-added settings
    at their defaults excepted."""
    config = dict(config)
    if "train" in config:
        config["train"] = config["train"] | {k: v for k, v in PLACEMENT.items()
                                             if k in config["train"]}
    for section, defaults in ADDED_LATER.items():
        if isinstance(config.get(section), dict):
            config[section] = {k: v for k, v in config[section].items()
                               if not (k in defaults and v == defaults[k])}
    return config_hash(config)


# The run directories this process is training: `RunDir.training` is re-entrant within a
# process (the zoo's behaviour run holds it around its Trainer) and exclusive across them.
_TRAINING: set[Path] = set()


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.config_path = self.path / "config.json"
        self.metrics_path = self.path / "metrics.csv"
        self.checkpoint_path = self.path / "checkpoint.pt"
        self.result_path = self.path / "result.json"
        self.failed_path = self.path / "failed.json"
        self.segments_path = self.path / "segments.json"

    def claim(self, config: dict) -> str:
        """Write ``config.json``, or check that the directory already holds this very run."""
        digest = run_hash(config)
        if self.config_path.is_file():
            existing = json.loads(self.config_path.read_text())
            if existing.get("hash") != digest:
                raise SpotError(f"{self.path} holds a run with a different config (hash "
                                f"{existing.get('hash')}, this one {digest}); use another --out")
            return digest
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.config_path,
                          json.dumps({"hash": digest, **config}, indent=2, sort_keys=True) + "\n")
        return digest

    @contextmanager
    def training(self) -> Iterator[None]:
        """Hold this run's training guard (``train.lock``) for the block: two processes never
        train one run at once, so engines started twice on one grid (two shells, or machines
        sharing the runs directory over a filesystem with working locks) split its runs
        instead of racing on them. A process that finds it held gets `RunBusy`; the OS frees
        it when its holder dies. Unguarded where there are no advisory locks."""
        key = self.path.resolve()
        if key in _TRAINING:
            yield
            return
        with exclusive_lock(self.path / "train.lock", wait=False) as held:
            if not held:
                raise RunBusy(f"{self.path} is being trained by another process; wait for "
                              "it to finish, or train into another --out")
            _TRAINING.add(key)
            try:
                yield
            finally:
                _TRAINING.discard(key)

    def remove_unstarted(self) -> None:
        """Remove what `claim` and `training` wrote for a run that never started, and the
        directory if nothing else is in it."""
        for path in (self.config_path, self.path / "train.lock"):
            path.unlink(missing_ok=True)
        with suppress(OSError):
            self.path.rmdir()

    def result(self) -> dict | None:
        if self.result_path.is_file():
            return json.loads(self.result_path.read_text())
        return None

    def write_result(self, result: dict) -> None:
        atomic_write_text(self.result_path, json.dumps(result, indent=2, sort_keys=True) + "\n")

    def failure(self) -> str | None:
        """Why the run failed, if the engine recorded a failure (``failed.json``)."""
        if self.failed_path.is_file():
            return json.loads(self.failed_path.read_text())["reason"]
        return None

    def segments(self) -> list[dict]:
        """Who trained the run, piece by piece: one entry per start or resume (its first step,
        the code's commit, the machine), oldest first."""
        if self.segments_path.is_file():
            return json.loads(self.segments_path.read_text())
        return []

    def record_segment(self, from_step: int, commit: str | None, machine: dict) -> None:
        """Add a start or resume at ``from_step``. A resume from the same step as the last
        entry replaces it: what that process trained past its last checkpoint was lost."""
        segments = [s for s in self.segments() if s["from_step"] < from_step]
        segments.append({"from_step": from_step, "commit": commit, **machine,
                         "started_at": datetime.datetime.now(datetime.UTC)
                         .isoformat(timespec="seconds")})
        atomic_write_text(self.segments_path, json.dumps(segments, indent=2) + "\n")

    def record_failure(self, reason: str, details: str) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.failed_path, json.dumps(
            {"reason": reason, "traceback": details}, indent=2) + "\n")
