"""Faults: kill -9 at seeded points of a grid (inside a run's writes, a checkpoint's, a
report's), damaged checkpoint.pt, result.json and metrics.csv, a full disk, two engines on one
grid at once. Each ends with the results of an uninterrupted grid, no finished run recomputed,
and no damaged file trusted.

The engine runs in forked children of this process (no second import of torch), which a real
SIGKILL ends; a hook on ``os.replace`` in the child kills it inside the atomic write of a
chosen file, half of the new file written and not yet renamed into place."""
from __future__ import annotations

import errno
import io
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from spot.cli import main
from spot.runs import RunDir
from spot.spec import load_spec
from spot.sweep import expand, run_grid

pytestmark = pytest.mark.skipif(sys.platform != "linux",
                                reason="forks the engine and reads /proc/self/fd")

SPEC = """
name: faults
title: "Fault grid"
description: one method on random Hopper data, two seeds
methods:
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
datasets: [hopper-random]
figure: bars
profiles:
  smoke:
    description: tiny
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0, 1]
    eval_every: 100
    eval_episodes: 2
"""
SEED = 32  # issue 32: the seeded choice of kill points
# What an uninterrupted grid and a faulted one must agree on (not times, machines, sittings).
STABLE = ("status", "algo", "dataset", "seed", "steps", "members", "normalized_score",
          "behavior_score", "data_checksum", "metrics_sha256")


def outcome(runs: Path) -> dict[str, tuple[dict, bytes]]:
    """Each run's stable result and its metrics.csv, by run directory name."""
    found = {}
    for path in sorted(p for p in runs.iterdir() if p.is_dir()):
        result = RunDir(path).result()
        assert result is not None, f"{path.name} did not finish"
        found[path.name] = ({k: result.get(k) for k in STABLE},
                            (path / "metrics.csv").read_bytes())
    return found


def finished(runs: Path) -> dict[Path, tuple[int, int]]:
    """The result.json files there are, with their inode and mtime: an atomic rewrite (a run
    recomputed) changes both."""
    return {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in runs.glob("*/result.json")}


def assert_untouched(before: dict[Path, tuple[int, int]]) -> None:
    for path, stamp in before.items():
        assert (path.stat().st_ino, path.stat().st_mtime_ns) == stamp, f"{path} was recomputed"


def assert_sound(runs: Path) -> None:
    """Every file in the run directories is whole: results and checkpoints read back, no
    temporary file under a real name."""
    from spot.train import read_checkpoint

    for run in (p for p in runs.iterdir() if p.is_dir()):
        files = RunDir(run)
        if files.result_path.exists():
            assert files.result() is not None, files.result_path
        if files.checkpoint_path.exists():
            assert read_checkpoint(files.checkpoint_path, "cpu", "") is not None
        for path in (files.config_path, files.segments_path):
            json.loads(path.read_text())


class Recorder:
    """Records the target of each atomic write (``os.replace``) in this process."""

    def __init__(self, monkeypatch):
        self.names: list[str] = []
        real = os.replace

        def replace(src, dst, *args, **kwargs):
            real(src, dst, *args, **kwargs)
            self.names.append(Path(dst).name)

        monkeypatch.setattr(os, "replace", replace)


def _hook(kill: tuple[str, int] | None, log: Path | None) -> None:
    """In the child: log each atomic write's target; at the ``n``-th write of file ``name``,
    cut the new file to half and die by SIGKILL before it is renamed into place."""
    real, seen = os.replace, [0]

    def replace(src, dst, *args, **kwargs):
        if kill and isinstance(dst, (str, os.PathLike)) and Path(dst).name == kill[0]:
            seen[0] += 1
            if seen[0] == kill[1]:
                os.truncate(src, os.path.getsize(src) // 2)
                os.kill(os.getpid(), signal.SIGKILL)
        real(src, dst, *args, **kwargs)
        if log is not None:
            with open(log, "a") as handle:  # O_APPEND: two engines' lines never mix
                handle.write(f"{os.getpid()} {dst}\n")

    os.replace = replace


def start(work, output: Path, kill: tuple[str, int] | None = None,
          log: Path | None = None) -> int:
    """Fork a child that runs ``work()`` (its exit code) with `_hook`, its output in
    ``output``; returns its pid."""
    pid = os.fork()
    if pid:
        return pid
    code = 99
    try:
        import torch

        torch.set_num_threads(1)  # as the uninterrupted grid; and no OpenMP pool after fork
        with open(output, "w") as stream:
            sys.stdout = sys.stderr = stream
            try:
                _hook(kill, log)
                code = work() or 0
            except BaseException:  # noqa: BLE001 - the child reports, the parent asserts
                import traceback

                traceback.print_exc()
            stream.flush()
    finally:
        os._exit(code)


def finish(pid: int, timeout_s: float = 300) -> int:
    """The child's exit code, or minus the signal that ended it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        time.sleep(0.05)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    raise AssertionError(f"child {pid} ran past {timeout_s} s")


def in_child(work, output: Path, kill: tuple[str, int] | None = None,
             log: Path | None = None) -> int:
    return finish(start(work, output, kill, log))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The grid trained once without a fault (one thread, as every faulted grid here), the
    order of its atomic writes, and its report as built without a fault."""
    import torch

    root = tmp_path_factory.mktemp("uninterrupted")
    spec_path = root / "faults.yaml"
    spec_path.write_text(SPEC)
    threads = torch.get_num_threads()
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SPOT_RUNS_DIR", str(root / "runs"))
        spec = load_spec(str(spec_path))
        grid_writes = Recorder(patch)
        counts = run_grid(expand(spec, spec.profile("smoke")), threads=1, stream=io.StringIO())
        assert counts["done"] == 2 and counts["failed"] == 0
        writes = list(grid_writes.names)
        grid_writes.names.clear()
        from spot.report import build_report

        report = build_report(spec, "smoke", out_root=root / "reports")
        report_writes = list(grid_writes.names)
    torch.set_num_threads(threads)
    return {"runs": root / "runs", "outcome": outcome(root / "runs"), "writes": writes,
            "report": report, "report_writes": report_writes}


@pytest.fixture
def grid(tmp_path, monkeypatch):
    """An empty runs directory for the spec (the working directory is tmp_path)."""
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "faults.yaml"
    path.write_text(SPEC)
    spec = load_spec(str(path))
    return {"path": path, "spec": spec, "runs": tmp_path / "runs",
            "cells": lambda: expand(spec, spec.profile("smoke"))}


def engine(grid) -> int:
    """The engine on the grid, as `spot reproduce` runs it (without its report)."""
    counts = run_grid(grid["cells"](), stream=sys.stderr)
    return 1 if counts["failed"] else 0


def kill_points(writes: list[str]) -> list[tuple[str, int]]:
    """Seeded points of a grid to die at, as (file, n): inside the n-th write of a checkpoint
    (n drawn from all an uninterrupted grid writes), of metrics.csv (from the second run's),
    of result.json (the second run's): the last two find the first run finished."""
    rng = random.Random(SEED)
    metrics, results = writes.count("metrics.csv"), writes.count("result.json")
    return [("checkpoint.pt", rng.randint(1, writes.count("checkpoint.pt"))),
            ("metrics.csv", rng.randint(metrics // 2 + 1, metrics)), ("result.json", results)]


def test_the_uninterrupted_grid_writes_what_the_kill_points_assume(uninterrupted):
    writes = uninterrupted["writes"]
    assert writes.count("checkpoint.pt") == 4 and writes.count("result.json") == 2
    assert {"figure.png", "curves.png", "report.md", "report.pdf"} <= set(
        uninterrupted["report_writes"])


@pytest.mark.slow
@pytest.mark.parametrize("point", range(3), ids=["checkpoint", "metrics", "result"])
def test_kill_minus_nine_inside_a_write_loses_nothing_and_recomputes_nothing(
        uninterrupted, grid, tmp_path, point):
    kill = kill_points(uninterrupted["writes"])[point]
    assert in_child(lambda: engine(grid), tmp_path / "killed.log", kill) == -signal.SIGKILL
    assert_sound(grid["runs"])  # the half-written file never took the real one's place
    assert list(grid["runs"].glob("*/.*.tmp"))  # the half-written file is still there
    done = finished(grid["runs"])
    assert len(done) == (0 if kill[0] == "checkpoint.pt" and kill[1] <= 2 else 1)
    log = tmp_path / "writes.log"
    assert in_child(lambda: engine(grid), tmp_path / "rerun.log", log=log) == 0
    assert "damaged" not in (tmp_path / "rerun.log").read_text()
    assert not list(grid["runs"].glob("*/.*.tmp"))  # and the run that trained again removed it
    assert_untouched(done)
    rewritten = {Path(line.split()[1]) for line in log.read_text().splitlines()}
    assert not rewritten & set(done)
    assert outcome(grid["runs"]) == uninterrupted["outcome"]


@pytest.mark.slow
def test_kill_minus_nine_inside_report_building_never_leaves_a_partial_report(
        uninterrupted, grid, tmp_path):
    shutil.copytree(uninterrupted["runs"], grid["runs"])
    reference = uninterrupted["report"]
    expected = {p.name: p.read_bytes() for p in reference.iterdir()}
    out = tmp_path / "reports" / "faults" / "smoke"
    report = ["report", str(grid["path"]), "--profile", "smoke"]
    names = [n for n in dict.fromkeys(uninterrupted["report_writes"])]
    random.Random(SEED).shuffle(names)
    for name in names:
        assert in_child(lambda: main(report), tmp_path / "killed.log",
                        (name, 1)) == -signal.SIGKILL, name
        # Each file there is a whole one, as the uninterrupted build wrote it; the one being
        # written when the build died is not there under its own name.
        for path in out.iterdir():
            if not path.name.startswith("."):
                assert path.read_bytes() == expected[path.name], (name, path.name)
    assert in_child(lambda: main(report), tmp_path / "rebuilt.log") == 0
    assert {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")} == (
        expected)


def _cut(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _flip(path: Path) -> None:
    """One byte changed in the middle of the checkpoint's largest record, a tensor, which
    torch.load would load as another number (not in the padding between records, which no
    CRC covers and nothing reads)."""
    with zipfile.ZipFile(path) as archive:
        record = max(archive.infolist(), key=lambda info: info.file_size)
    data = bytearray(path.read_bytes())
    header = record.header_offset  # its local header: name and extra-field lengths at 26
    name_length, extra_length = struct.unpack_from("<HH", data, header + 26)
    data[header + 30 + name_length + extra_length + record.file_size // 2] ^= 0x10
    path.write_bytes(bytes(data))


def _other_digit(path: Path) -> None:
    """result.json still JSON, one digit of a score changed."""
    result = json.loads(path.read_text())
    result["members"][0]["final_score"] += 1.0
    path.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")


DAMAGES = {
    # file, damage, and whether the run was unfinished (its result.json gone) first
    "checkpoint-cut": ("checkpoint.pt", _cut, True),
    "checkpoint-flipped-byte": ("checkpoint.pt", _flip, True),
    "result-cut": ("result.json", _cut, False),
    "result-other-digit": ("result.json", _other_digit, False),
    "metrics-cut": ("metrics.csv", _cut, False),
    "metrics-garbage": ("metrics.csv", lambda p: p.write_bytes(b"\x00\xff" * 64), False),
    "metrics-missing": ("metrics.csv", lambda p: p.unlink(), False),
    "metrics-cut-unfinished": ("metrics.csv", _cut, True),
    "segments-cut": ("segments.json", _cut, True),
    "failure-record-garbage": ("failed.json", lambda p: p.write_bytes(b"\x00\xff"), True),
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_run_file_is_named_and_recomputed_never_trusted(
        uninterrupted, grid, capsys, damage):
    from spot.report import collect

    name, harm, unfinish = DAMAGES[damage]
    shutil.copytree(uninterrupted["runs"], grid["runs"])
    victim, other = sorted(p for p in grid["runs"].iterdir() if p.is_dir())
    if unfinish:
        (victim / "result.json").unlink()  # as if killed after its last checkpoint
    harm(victim / name)
    capsys.readouterr()
    frame = collect(grid["spec"], "smoke")  # the report's view: never the damaged result
    statuses = dict(zip(frame["run_dir"].map(lambda p: Path(p).name), frame["status"],
                        strict=True))
    assert statuses[other.name] == "finished"
    assert (statuses[victim.name] == "finished") == (not unfinish and name != "result.json")
    untouched = finished(grid["runs"])  # a damaged metrics.csv is rebuilt, not retrained
    if name == "result.json":
        del untouched[victim / "result.json"]
    counts = run_grid(grid["cells"](), threads=1, stream=io.StringIO())
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    warnings = [line for line in capsys.readouterr().err.splitlines()
                if line.startswith("spot: warning:")]
    if damage != "metrics-cut-unfinished":  # a resume rewrites it from the checkpoint anyway
        assert any(str(victim / name) in line for line in warnings), warnings
    assert_untouched(untouched)
    assert outcome(grid["runs"]) == uninterrupted["outcome"]


def test_a_damaged_config_fails_its_run_in_one_line_that_names_it(uninterrupted, grid):
    shutil.copytree(uninterrupted["runs"], grid["runs"])
    victim = sorted(grid["runs"].iterdir())[0]
    (victim / "result.json").unlink()
    _cut(victim / "config.json")
    counts = run_grid(grid["cells"](), threads=1, stream=io.StringIO())
    assert counts == {"done": 1, "running": 0, "failed": 1, "elsewhere": 0}
    assert RunDir(victim).failure() == (
        f"SpotError: {victim / 'config.json'}: damaged, so the run it names is not known; "
        f"delete {victim} to train it again")


def test_a_damaged_finished_runs_metrics_are_rebuilt_by_spot_report(uninterrupted, grid,
                                                                    capsys):
    shutil.copytree(uninterrupted["runs"], grid["runs"])
    victim = sorted(grid["runs"].iterdir())[0]
    (victim / "metrics.csv").write_bytes(b"\x00\xff" * 64)  # pandas cannot read it
    done = finished(grid["runs"])
    assert main(["report", str(grid["path"]), "--profile", "smoke"]) == 0
    err = capsys.readouterr().err
    assert f"spot: warning: {victim / 'metrics.csv'}: damaged" in err and "rebuilt" in err
    assert_untouched(done)
    assert outcome(grid["runs"]) == uninterrupted["outcome"]


def _full_disk(monkeypatch, at: int, stays_full: bool) -> list[str]:
    """A disk that fills at the ``at``-th checkpoint write: the fsync of the new file fails
    with ENOSPC (naming no file, as the kernel's does), and, if it ``stays_full``, every
    write after it. Returns the files refused."""
    real, refused, seen = os.fsync, [], [0]

    def fsync(fd):
        name = os.path.basename(os.readlink(f"/proc/self/fd/{fd}"))
        checkpoint = name.startswith(".checkpoint.pt.")
        seen[0] += checkpoint
        if seen[0] == at and checkpoint or stays_full and seen[0] >= at:
            refused.append(name)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return refused


def test_a_disk_that_fills_fails_the_run_leaves_no_partial_file_and_a_rerun_completes(
        uninterrupted, grid, monkeypatch):
    at = random.Random(SEED).randint(1, 4)
    with monkeypatch.context() as patch:
        refused = _full_disk(patch, at, stays_full=False)
        counts = run_grid(grid["cells"](), threads=1, stream=io.StringIO())
    assert len(refused) == 1 and counts["failed"] == 1 and counts["done"] == 1
    failed = [c for c in grid["cells"]() if c.status == "failed"]
    reason = RunDir(failed[0].run_dir).failure()
    assert reason == (f"OSError: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}: "
                      f"'{failed[0].run_dir / 'checkpoint.pt'}'")
    assert not list(grid["runs"].glob("*/.*.tmp"))  # the refused file was removed
    assert_sound(grid["runs"])
    done = finished(grid["runs"])
    counts = run_grid(grid["cells"](), threads=1, stream=io.StringIO())  # the disk freed
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    assert_untouched(done)
    assert outcome(grid["runs"]) == uninterrupted["outcome"]


def test_a_disk_that_stays_full_stops_the_engine_with_one_line(uninterrupted, grid,
                                                               monkeypatch, capsys):
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    reproduce = ["reproduce", str(grid["path"]), "--profile", "smoke"]
    try:
        with monkeypatch.context() as patch:
            _full_disk(patch, 1, stays_full=True)
            assert main(reproduce) == 2
        lines = capsys.readouterr().err.splitlines()
        run = next(p for p in grid["runs"].iterdir() if p.is_dir())
        assert lines[-1] == (f"spot: error: {run / 'checkpoint.pt'}: "
                             f"{os.strerror(errno.ENOSPC)}")
        assert not list(grid["runs"].glob("*/.*.tmp"))
        counts = run_grid(grid["cells"](), stream=io.StringIO())  # the disk freed
    finally:
        torch.set_num_threads(threads)
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    assert outcome(grid["runs"]) == uninterrupted["outcome"]


@pytest.fixture
def small_disk(tmp_path):
    """A 16 MB tmpfs, where this machine lets the tests mount one (root on Linux)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mount)],
                          capture_output=True)
    if made.returncode:
        pytest.skip("cannot mount a tmpfs here")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_real_full_disk_fails_the_runs_and_a_rerun_on_a_freed_disk_completes(
        uninterrupted, grid, small_disk, monkeypatch):
    monkeypatch.setenv("SPOT_RUNS_DIR", str(small_disk / "runs"))
    stat = os.statvfs(small_disk)
    filler = small_disk / "filler"
    with open(filler, "wb") as handle:  # all but 256 KB: too little for a checkpoint
        handle.write(b"\0" * (stat.f_bavail * stat.f_frsize - 256 * 1024))
    cells = grid["cells"]()
    counts = run_grid(cells, threads=1, stream=io.StringIO())
    assert counts["failed"] == 2
    for cell in cells:  # the kernel's error, not torch's "unexpected pos" for it
        assert RunDir(cell.run_dir).failure() == (
            f"OSError: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}: "
            f"'{cell.run_dir / 'checkpoint.pt'}'")
    assert not list((small_disk / "runs").glob("*/.*.tmp"))
    filler.unlink()
    counts = run_grid(grid["cells"](), threads=1, stream=io.StringIO())
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    assert outcome(small_disk / "runs") == uninterrupted["outcome"]


@pytest.mark.slow
def test_two_engines_on_one_grid_train_each_run_once(uninterrupted, grid, tmp_path):
    log = tmp_path / "writes.log"
    pids = [start(lambda: engine(grid), tmp_path / f"engine{i}.log", log=log)
            for i in range(2)]
    assert [finish(pid) for pid in pids] == [0, 0], [
        (tmp_path / f"engine{i}.log").read_text()[-2000:] for i in range(2)]
    writes = [Path(line.split()[1]) for line in log.read_text().splitlines()]
    for run in (p for p in grid["runs"].iterdir() if p.is_dir()):
        # One sitting per run (segments.json is written as a run starts or resumes), one
        # result: no run was trained twice, by one engine or both.
        assert writes.count(run / "segments.json") == 1, run
        assert writes.count(run / "result.json") == 1, run
    assert outcome(grid["runs"]) == uninterrupted["outcome"]
