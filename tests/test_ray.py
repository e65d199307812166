"""The Ray executor: a smoke grid on a local Ray instance of 2 CPUs, one worker killed in the
middle of a run, against what the process executor computes for the same runs.

Ray is an optional extra; CI installs it (``.ci/run``) and so does ``tox -e ray``.
"""
from __future__ import annotations

import io
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from spot.errors import SpotError
from spot.executors import _probe_runs_directory, _train_where_shared
from spot.spec import load_spec
from spot.sweep import expand, run_grid

GRID = """
name: raygrid
title: "Ray grid"
methods:
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
datasets: [hopper-random]
profiles:
  smoke:
    data: "zoo/{env}-random"
    size: 2000
    steps: 600
    seeds: [0, 1, 2]
    eval_every: 200
    eval_episodes: 1
"""


def _holder(lock: Path) -> int | None:
    """The process that has ``lock`` open (the worker training its run), from /proc."""
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{pid}/fd/{fd}") == str(lock):
                    return int(pid)
            except OSError:
                continue
    return None


def _kill_mid_run(runs: Path, killed: list, stop: threading.Event, times: int) -> None:
    """Kill the worker of the first run that has a checkpoint and no result yet, and again
    (``times`` in all) each time a worker of that run has written a newer checkpoint."""
    target, last = None, None
    while not stop.is_set() and len(killed) < times:
        for checkpoint in [target / "checkpoint.pt"] if target else runs.glob("*/checkpoint.pt"):
            run = checkpoint.parent
            try:
                written = checkpoint.stat().st_mtime_ns
            except FileNotFoundError:
                continue
            if (run / "result.json").exists() or written == last:
                continue
            pid = _holder((run / "train.lock").resolve())
            if pid is not None and pid != os.getpid():
                os.kill(pid, signal.SIGKILL)
                killed.append(run.name)
                target, last = run, written
                break
        time.sleep(0.02)


def _outcome(runs: Path) -> dict:
    """Each run's members' scores and its metrics' checksum."""
    outcome = {}
    for path in sorted(runs.glob("*/result.json")):
        result = json.loads(path.read_text())
        outcome[path.parent.name] = (result["metrics_sha256"], [
            (m["final_score"], m["last10_score"]) for m in result["members"]])
    return outcome


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="finds the worker in /proc")
def test_a_grid_survives_a_killed_ray_worker_and_equals_the_process_executor(
        tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "raygrid.yaml").write_text(GRID)
    spec = load_spec(str(tmp_path / "raygrid.yaml"))

    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "process"))
    counts = run_grid(expand(spec, spec.profile("smoke")), executor="process", jobs=2,
                      threads=1, stream=io.StringIO())
    assert counts["done"] == 3
    expected = _outcome(tmp_path / "process")

    runs = tmp_path / "ray"
    monkeypatch.setenv("SPOT_RUNS_DIR", str(runs))
    cells = expand(spec, spec.profile("smoke"))
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")  # a test reports nothing anywhere
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        # One run's worker killed twice: Ray retries it once from its checkpoint, then, its
        # retries used up, the run is recorded as failed and the grid goes on.
        killed, stop = [], threading.Event()
        killer = threading.Thread(target=_kill_mid_run, args=(runs, killed, stop, 2))
        killer.start()
        stream = io.StringIO()
        try:
            counts = run_grid(cells, executor="ray", stream=stream, heartbeat_s=600,
                              options={"cpus_per_run": 1, "retries": 1})
        finally:
            stop.set()
            killer.join()
        assert len(killed) == 2 and killed[0] == killed[1], killed
        assert counts == {"done": 2, "running": 0, "failed": 1, "elsewhere": 0}, (
            stream.getvalue())
        assert "its Ray worker died 2 times while it trained" in stream.getvalue()
        finished = {p: p.stat().st_mtime_ns for p in runs.glob("*/result.json")}
        assert len(finished) == 2
        # Run again: the failed run resumes from its last checkpoint; nothing finished is
        # trained again.
        counts = run_grid(cells, executor="ray", stream=io.StringIO())
        assert counts == {"done": 3, "running": 0, "failed": 0, "elsewhere": 0}
        assert {p: p.stat().st_mtime_ns for p in finished} == finished
        for run in runs.iterdir():
            starts = [s["from_step"] for s in json.loads((run / "segments.json").read_text())]
            if run.name == killed[0]:  # started, resumed by Ray, resumed by the second grid
                assert len(starts) == 3 and starts[0] == 0 and starts[1] < starts[2], starts
            else:
                assert starts == [0], (run.name, starts)
        # Same runs, same names, same numbers as the process executor's.
        assert _outcome(runs) == expected
        assert not list(runs.glob(".ray-probe-*"))  # each grid removed its probe file
    finally:
        ray.shutdown()


def test_the_runs_directory_probe_names_what_a_node_cannot_do(tmp_path):
    probe = tmp_path / ".ray-probe"
    assert "does not see the file" in _probe_runs_directory(str(probe), "token")
    probe.write_text("another")
    assert "another probe file" in _probe_runs_directory(str(probe), "token")
    probe.write_text("token")
    assert _probe_runs_directory(str(probe), "token") is None
    assert [p.name for p in tmp_path.iterdir()] == [".ray-probe"]  # its own file removed


@pytest.mark.parametrize("options, message", [
    ({"address": "auto"}, "--address is an option of --executor ray"),
    ({"cpus_per_run": 2.0}, "--cpus-per-run is an option of --executor ray"),
])
def test_ray_options_without_the_ray_executor_are_refused(tmp_path, options, message):
    from spot.executors import open_executor

    with pytest.raises(SpotError, match=message):
        open_executor("process", tmp_path, 2, **options)


def test_a_run_on_a_node_that_cannot_see_the_runs_directory_trains_nothing(tmp_path):
    result = _train_where_shared(str(tmp_path / ".ray-probe"), "token", {}, str(tmp_path / "run"),
                                 1)
    assert result["status"] == "failed" and result["node_refused"]
    assert "does not see the file the driver wrote there" in result["reason"]
    assert not (tmp_path / "run").exists()
