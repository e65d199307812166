"""Runs are files: a directory per run, every file written atomically (temp file + rename).

``config.json`` (the fully resolved config and its hash), ``metrics.csv``, ``checkpoint.pt``,
``result.json``. A run with ``result.json`` is finished and never recomputed; one with only a
checkpoint resumes from it. A file that is not what spot wrote there (cut short, overwritten,
damaged on disk) is never trusted: it is named in a warning, and the run treats it as missing.
"""
from __future__ import annotations

import datetime
import errno
import hashlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import BinaryIO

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


@contextmanager
def _replacing(path: Path) -> Iterator[BinaryIO]:
    """A new file to write ``path`` into: it replaces ``path`` when the block ends, and is
    removed if the block fails (a full disk), so that ``path`` is its old self or the whole new
    file, never part of one. An error of the machine's names ``path``: the one a full disk
    raises on a write names no file."""
    temporary = _temporary(path)
    try:
        with open(temporary, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException as error:
        with suppress(OSError):
            temporary.unlink()
        if isinstance(error, OSError) and error.errno is not None and (
                error.filename in (None, str(temporary))):
            raise OSError(error.errno, error.strerror, str(path)) from error
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with _replacing(path) as handle:
        handle.write(data)


class _KeepsWriteErrors:
    """A file whose writes keep the OSError they raise: torch.save turns one into a
    RuntimeError that names neither the file nor the cause (a full disk)."""

    def __init__(self, handle: BinaryIO):
        self.handle, self.error = handle, None

    def write(self, data) -> int:
        try:
            return self.handle.write(data)
        except OSError as error:
            self.error = error
            raise

    def flush(self) -> None:
        self.handle.flush()


def atomic_torch_save(path: Path, state) -> None:
    with _replacing(path) as handle:
        writer = _KeepsWriteErrors(handle)
        try:
            torch.save(state, writer)
        except RuntimeError:
            if writer.error is None:
                raise
            raise writer.error from None


# The damaged files this process has warned of (path, mtime, size): one line each.
_WARNED: set[tuple[str, int, int]] = set()


def warn_damaged(path: Path, why: str, then: str) -> None:
    """One line on standard error naming a run's file that is not what spot wrote there, why,
    and what happens ``then``: once per version of the file."""
    try:
        stat = path.stat()
        key = (str(path), stat.st_mtime_ns, stat.st_size)
    except OSError:
        key = (str(path), 0, 0)
    if key not in _WARNED:
        _WARNED.add(key)
        print(f"spot: warning: {path}: {why}; {then}", file=sys.stderr, flush=True)


def read_json(path: Path, valid: Callable[[object], bool], then: str):
    """The JSON value in ``path``; None if there is no such file, or, with a warning that
    names it (`warn_damaged`), if it is not JSON (cut short, damaged) or not ``valid``."""
    try:
        value = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    # ValueError: not JSON or not UTF-8; RecursionError: nested past the parser's depth
    except (ValueError, RecursionError) as error:
        why = f"damaged, not JSON ({type(error).__name__}: {str(error).splitlines()[0]})"
    else:
        if valid(value):
            return value
        why = "damaged, not what spot writes there"
    warn_damaged(path, why, then)
    return None


RESULT_CHECKSUM = "result_sha256"  # result.json's checksum of the rest of itself


def _result_checksum(result: dict) -> str:
    canonical = json.dumps({k: v for k, v in result.items() if k != RESULT_CHECKSUM},
                           sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def _a_result(value) -> bool:
    """Whether a result.json's JSON is a result: an object, whose checksum (absent from those
    written before results had one) matches the rest of it."""
    return isinstance(value, dict) and (RESULT_CHECKSUM not in value
                                        or value[RESULT_CHECKSUM] == _result_checksum(value))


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


def lock_held(path: Path) -> bool | None:
    """Whether some process holds an advisory lock on ``path`` now, read from Linux's
    ``/proc/locks`` without taking the lock (taking it, even for an instant, would turn away a
    run starting then). None where that cannot be read: another platform, or locks held on
    another machine of a shared filesystem, which no machine's table lists."""
    try:
        info = path.stat()
    except FileNotFoundError:
        return False
    try:
        table = Path("/proc/locks").read_text()
    except OSError:
        return None
    key = f"{os.major(info.st_dev):02x}:{os.minor(info.st_dev):02x}:{info.st_ino}"
    return any(key in line.split() for line in table.splitlines())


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
            existing = read_json(self.config_path, lambda value: isinstance(value, dict),
                                 "not trusted")
            if existing is None:
                raise SpotError(f"{self.config_path}: damaged, so the run it names is not "
                                f"known; delete {self.path} to train it again")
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
            # What a writer killed mid-write left (`_temporary`'s files): never read, and no
            # one else writes here while the guard is held.
            for stale in self.path.glob(".*.tmp"):
                stale.unlink(missing_ok=True)
            try:
                yield
            finally:
                _TRAINING.discard(key)

    def training_now(self) -> bool:
        """Whether a process on this machine is training this run now (holds its guard)."""
        return bool(lock_held(self.path / "train.lock"))

    def remove_unstarted(self) -> None:
        """Remove what `claim` and `training` wrote for a run that never started, and the
        directory if nothing else is in it."""
        for path in (self.config_path, self.path / "train.lock"):
            path.unlink(missing_ok=True)
        with suppress(OSError):
            self.path.rmdir()

    def result(self) -> dict | None:
        """The finished run's result; None before it has one, and for a ``result.json`` that
        is not a whole result (cut short, damaged), named in a warning: not trusted, the run
        counts as unfinished and is trained again (from its checkpoint, if a sound one)."""
        result = read_json(self.result_path, _a_result,
                           "not trusted: the run counts as unfinished until it is trained again")
        if result is not None:
            result.pop(RESULT_CHECKSUM, None)
        return result

    def write_result(self, result: dict) -> None:
        """Write ``result.json``, with a checksum of its contents: damage that leaves it JSON
        (a changed digit) is found too."""
        result = result | {RESULT_CHECKSUM: _result_checksum(result)}
        atomic_write_text(self.result_path, json.dumps(result, indent=2, sort_keys=True) + "\n")

    def failure(self) -> str | None:
        """Why the run failed, if the engine recorded a failure (``failed.json``)."""
        if not self.failed_path.is_file():
            return None
        record = read_json(self.failed_path, lambda value: isinstance(value, dict) and
                           isinstance(value.get("reason"), str), "the run counts as failed")
        return record["reason"] if record else f"unknown: its {self.failed_path.name} is damaged"

    def segments(self) -> list[dict]:
        """Who trained the run, piece by piece: one entry per start or resume (its first step,
        the code's commit, the machine), oldest first."""
        segments = read_json(self.segments_path, lambda value: isinstance(value, list) and all(
            isinstance(s, dict) and isinstance(s.get("from_step"), int) for s in value),
            "the run's record of who trained it so far is lost")
        return segments or []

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
