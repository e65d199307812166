"""Executors: where a grid's runs train.

`spot.sweep.run_grid` decides which runs train and reports progress over the grid; an executor
trains them. Every executor has the same small interface:

- ``slots``: how many runs it trains at once. The grid submits no more, so that a submitted
  run is a running one (and a run another engine finishes meanwhile is never started here);
- ``submit(cell)``: start training a cell's run;
- ``wait()``: block until at least one submitted run has ended, and return ``(cell, result)``
  for each that has; a result is `train_cell`'s (finished, diverged, failed with its reason,
  or ``elsewhere``: another process holds the run);
- ``cancel()``: stop the runs still training (each resumes from its last checkpoint when the
  grid runs again);
- a context manager, whose exit releases what the executor holds (pools, a Ray instance).

``local`` trains in this process, ``process`` in a pool of worker processes on this machine,
``ray`` as Ray tasks on a Ray cluster, every run directory on a path all its nodes share.
Adding an executor is a class here and its line in `EXECUTORS`.
"""
from __future__ import annotations

import os
import signal
import sys
import tempfile
import time
import traceback
import uuid
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path

from spot.errors import RunBusy, SpotError, Stopped
from spot.runs import RunDir


def train_cell(config: dict, run_dir: str, threads: int | None) -> dict:
    """Train one run (in this process or a worker); a failure is written, not raised."""
    import torch

    from spot import zoo
    from spot.train import Trainer

    if threads:
        torch.set_num_threads(threads)
    run = RunDir(run_dir)
    try:
        # Under the run's guard (which fit takes again), so that the failure record is
        # this attempt's: another engine's cannot land beside it.
        with run.training():
            if (result := run.result()) is not None:  # another engine finished it meanwhile
                return result | {"trained_here": False}
            # An earlier attempt's failure stays on record until this attempt starts.
            run.failed_path.unlink(missing_ok=True)
            try:
                train = config["train"]
                zoo.ensure(train["dataset"], train["dataset_size"], progress=False)
                return Trainer(config, run_dir, progress=False).fit()
            except Exception as error:  # noqa: BLE001 - one run's failure must not stop the grid
                reason = f"{type(error).__name__}: {error}".splitlines()[0]
                try:
                    run.record_failure(reason, traceback.format_exc())
                except OSError:  # a full disk: the grid stops, with the run's own error
                    raise error from None
                return {"status": "failed", "reason": reason}
    except RunBusy as error:  # another engine on this grid trains it: neither ours nor failed
        return {"status": "elsewhere", "reason": str(error)}


def _lost(cell, reason: str, details: str = "") -> dict:
    """A run whose worker died under it: recorded as failed; it resumes from its last
    checkpoint when the grid is run again."""
    RunDir(cell.run_dir).record_failure(reason, details)
    return {"status": "failed", "reason": reason}


class LocalExecutor:
    """One run at a time, in this process."""

    slots = 1

    def __init__(self, threads: int | None = None):
        self.threads = threads
        self._queue = []

    def submit(self, cell) -> None:
        self._queue.append(cell)

    def wait(self) -> list[tuple]:
        cell = self._queue.pop(0)
        return [(cell, train_cell(cell.config, str(cell.run_dir), self.threads))]

    def cancel(self) -> None:
        self._queue.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.cancel()


WORKER_DIED = ("a worker process died (out of memory or killed) while this run trained; it "
               "resumes from its last checkpoint when the grid is run again")


class ProcessExecutor:
    """``jobs`` runs at a time in worker processes on this machine, ``threads`` torch threads
    each (the machine's cores split between them by default). A worker that dies (out of
    memory, killed) breaks its pool: the runs it was training are recorded as failed, and the
    next run starts a new pool."""

    def __init__(self, jobs: int, threads: int | None = None):
        self.slots = jobs
        self.threads = threads or max(1, (os.cpu_count() or 1) // jobs)
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict = {}  # future -> cell
        self._ended: list[tuple] = []  # the runs a broken pool took down, not yet reported

    def _open(self) -> None:
        for _ in range(3):
            pool = ProcessPoolExecutor(self.slots, mp_context=get_context("spawn"),
                                       initializer=_worker_started)
            try:
                _start_workers(pool, self.slots)
            except BrokenProcessPool as error:  # before any run: no run lost, try again
                pool.shutdown(wait=True, cancel_futures=True)
                last = error
                continue
            self._pool = pool
            return
        raise SpotError(f"the process executor's worker processes died as they started, 3 "
                        f"times ({last}); try --executor local")

    def _broke(self) -> None:
        """The pool broke: each run it was still training is recorded as failed."""
        self._ended += [(cell, _lost(cell, WORKER_DIED)) for cell in self._running.values()]
        self._running.clear()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None

    def submit(self, cell) -> None:
        if self._pool is None:
            self._open()
        arguments = (train_cell, cell.config, str(cell.run_dir), self.threads)
        try:
            future = self._pool.submit(_train_in_worker, *arguments)
        except BrokenProcessPool:  # a worker died since the last wait
            self._broke()
            self._open()
            future = self._pool.submit(_train_in_worker, *arguments)
        self._running[future] = cell

    def wait(self) -> list[tuple]:
        if not self._ended:
            done, _ = wait(self._running, return_when=FIRST_COMPLETED)
            broken = False
            for future in done:
                cell = self._running.pop(future)
                try:
                    self._ended.append((cell, future.result()))
                except BrokenProcessPool:
                    self._ended.append((cell, _lost(cell, WORKER_DIED)))
                    broken = True
            if broken:
                self._broke()
        ended, self._ended = self._ended, []
        return ended

    def cancel(self) -> None:
        if self._pool is None:
            return
        # The pool has no public way to stop a running task (3.14's terminate_workers).
        for process in list(getattr(self._pool, "_processes", {}).values()):
            process.terminate()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool, self._running = None, {}

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)


_training = False  # in a worker process: whether it is in a run's task now


def _worker_started() -> None:
    # Ctrl-C reaches the whole process group: the engine answers it by stopping its workers
    # with SIGTERM, the one signal a worker acts on.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_stopped)


def _worker_stopped(signum: int, frame) -> None:
    """SIGTERM in a worker (`cancel` stops them so): a run in training ends as under the CLI,
    checkpointed at its step (spot.train) and out of its task; an idle worker just exits.
    Either way the worker leaves its pool cleanly."""
    if _training:
        raise Stopped(signum)
    sys.exit(128 + signum)


def _train_in_worker(train, config: dict, run_dir: str, threads: int | None) -> dict:
    """``train`` (`train_cell`, as the engine names it) in a worker process."""
    global _training
    _training = True
    try:
        return train(config, run_dir, threads)
    finally:
        _training = False


def _check_in(directory: str, workers: int) -> int:
    """A new worker's first task: leave its pid in ``directory`` and wait (a minute at most)
    until ``workers`` have, so that each of ``workers`` such tasks holds its own process."""
    Path(directory, str(os.getpid())).touch()
    deadline = time.monotonic() + 60
    while len(os.listdir(directory)) < workers and time.monotonic() < deadline:
        time.sleep(0.05)
    return os.getpid()


def _start_workers(pool, workers: int) -> set[int]:
    """Start the pool's worker processes before its first run. The pool watches for a dead
    worker among the processes it knew when it last woke up, and CPython's pool (3.11) wakes
    for a submission before it starts the process the submission needs: a worker started on
    demand could die unnoticed until another run ended, its slot idle meanwhile. Once every
    check-in has answered, the pool has woken with all its workers started (a pool of
    ``workers``: it starts no more). Returns their pids; BrokenProcessPool if one died."""
    with tempfile.TemporaryDirectory(prefix="spot-workers-") as directory:
        futures = [pool.submit(_check_in, directory, workers) for _ in range(workers)]
        return {future.result() for future in futures}


# What a worker on another node needs to find the data the driver would (read where set).
DATA_ENVIRONMENT = ("SPOT_DATA_DIR", "D4RL_DATASET_DIR", "MINARI_DATASETS_PATH")


def _probe_runs_directory(path: str, token: str) -> str | None:
    """On a Ray node: None if the driver's probe file is there with its token and a file can
    be written and removed beside it; otherwise what is wrong."""
    probe = Path(path)
    try:
        if probe.read_text() != token:
            return "it holds another probe file there (not the same directory)"
    except OSError:
        return "it does not see the file the driver wrote there (not a shared filesystem)"
    mine = probe.with_name(f"{probe.name}.{os.getpid()}")
    try:
        mine.write_text(token)
        mine.unlink()
    except OSError as error:
        return f"it cannot write there ({error.strerror or error})"
    return None


def _train_where_shared(probe: str, token: str, config: dict, run_dir: str,
                        threads: int | None) -> dict:
    """A Ray task: `train_cell`, on a node that sees the driver's runs directory. A node that
    joined the cluster after the executor checked every node, and cannot, trains nothing."""
    why = _probe_runs_directory(probe, token)
    if why is not None:
        import socket

        return {"status": "failed", "node_refused": True,
                "reason": f"Ray node {socket.gethostname()} cannot use the runs directory: {why}; "
                          "its checkpoints would be lost, so it trained nothing"}
    return train_cell(config, run_dir, threads)


class RayExecutor:
    """Each run as a Ray task asking for ``cpus_per_run`` CPUs and ``gpus_per_run`` GPUs (a
    fraction lets runs share a device; a run of packed seeds is one task), ``threads`` torch
    threads each (its CPUs, by default). ``address`` is a running cluster's (``auto``, or the
    head's ``host:port``); without one, a local Ray instance starts on this machine's cores
    and stops with the executor.

    Run directories are written by the workers and read by this process, so they must be on a
    path every node shares: checked on every node before the first run, and refused in one
    line otherwise (its checkpoints would be lost); each run checks again on the node it lands
    on, so a node that joins later and cannot see the directory trains nothing. A run whose
    worker dies (killed, out of memory, its node lost) is retried by Ray ``retries`` times,
    resuming from its last checkpoint, and then recorded as failed."""

    def __init__(self, runs_root: Path, address: str | None = None, cpus_per_run: float = 1.0,
                 gpus_per_run: float = 0.0, retries: int = 2, threads: int | None = None):
        try:
            import ray
        except ImportError:
            raise SpotError("--executor ray needs Ray: pip install -e '.[ray]'") from None
        if cpus_per_run <= 0 or gpus_per_run < 0 or retries < 0:
            raise SpotError(f"--executor ray: --cpus-per-run must be > 0, --gpus-per-run and "
                            f"--retries >= 0 (got {cpus_per_run}, {gpus_per_run}, {retries})")
        self._ray, self.retries = ray, retries
        self.threads = threads or max(1, int(cpus_per_run))
        self._started = not ray.is_initialized()
        if self._started:
            environment = {name: os.environ[name] for name in DATA_ENVIRONMENT
                           if name in os.environ}
            try:
                # The workers' own output (each run's warnings) stays in Ray's logs: the grid
                # prints each run's end, and a failure's reason and traceback are on record.
                ray.init(address=address, num_cpus=None if address else os.cpu_count(),
                         include_dashboard=False, log_to_driver=False,
                         runtime_env={"env_vars": environment} if environment else None)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise SpotError(f"--executor ray: cannot reach a Ray cluster at {address} "
                                f"({str(error).splitlines()[0]})") from None
        try:
            self.slots = self._slots(cpus_per_run, gpus_per_run)
            self._check_runs_directory(runs_root)
        except BaseException:
            self.close()
            raise
        self._remote = ray.remote(_train_where_shared).options(
            num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=retries,
            retry_exceptions=False)
        self._running: dict = {}  # object ref -> cell

    def _slots(self, cpus: float, gpus: float) -> int:
        """Runs the cluster holds at once with these requests: no more are submitted, so a
        submitted run is a running one."""
        have = self._ray.cluster_resources()
        fits = [int(have.get("CPU", 0) // cpus)] + ([int(have.get("GPU", 0) // gpus)]
                                                    if gpus else [])
        if min(fits) < 1:
            raise SpotError(f"--executor ray: the cluster has {have.get('CPU', 0):g} CPUs and "
                            f"{have.get('GPU', 0):g} GPUs, too few for one run at "
                            f"--cpus-per-run {cpus:g} --gpus-per-run {gpus:g}")
        return min(fits)

    def _check_runs_directory(self, root: Path) -> None:
        """Refuse a runs directory that a node cannot see or write."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        root.mkdir(parents=True, exist_ok=True)
        # Kept while the executor runs: each run's task checks it again on its own node.
        probe, token = root.resolve() / f".ray-probe-{uuid.uuid4().hex}", uuid.uuid4().hex
        probe.write_text(token)
        self._probe, self._token = probe, token
        check = self._ray.remote(_probe_runs_directory)
        nodes = [node for node in self._ray.nodes() if node["Alive"]]
        answers = self._ray.get([check.options(
            num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(
                node["NodeID"], soft=False)).remote(str(probe), token) for node in nodes])
        for node, answer in zip(nodes, answers, strict=True):
            if answer:
                raise SpotError(
                    f"--executor ray: Ray node {node['NodeManagerAddress']} cannot use the runs "
                    f"directory {probe.parent}: {answer}; runs trained there would lose their "
                    "checkpoints. Put it on a filesystem every node mounts at the same path "
                    "(SPOT_RUNS_DIR)")

    def submit(self, cell) -> None:
        ref = self._remote.remote(str(self._probe), self._token, cell.config,
                                  str(Path(cell.run_dir).resolve()), self.threads)
        self._running[ref] = cell

    def wait(self) -> list[tuple]:
        ray = self._ray
        ray.wait(list(self._running), num_returns=1)
        done, _ = ray.wait(list(self._running), num_returns=len(self._running), timeout=0)
        ended = []
        for ref in done:
            cell = self._running.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayError as error:  # its worker died, retries used up
                tries = "once" if self.retries == 0 else f"{self.retries + 1} times"
                result = _lost(cell, f"its Ray worker died {tries} while it trained "
                               f"({type(error).__name__}); it resumes from its last checkpoint "
                               "when the grid is run again", str(error))
            if result.pop("node_refused", False):
                _lost(cell, result["reason"])
            ended.append((cell, result))
        return ended

    def cancel(self) -> None:
        for ref in self._running:
            self._ray.cancel(ref, force=True)
        self._running = {}

    def close(self) -> None:
        if getattr(self, "_probe", None) is not None:
            self._probe.unlink(missing_ok=True)
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


EXECUTORS = ("local", "process", "ray")


def open_executor(name: str, runs_root: Path, jobs: int = 1, threads: int | None = None,
                  **options):
    """The executor ``name`` (one of `EXECUTORS`); ``process`` with one job is ``local``."""
    given = [key for key, value in options.items() if value is not None]
    if name != "ray" and given:
        raise SpotError(f"--{given[0].replace('_', '-')} is an option of --executor ray")
    if name == "ray" and jobs > 1:
        raise SpotError("--jobs is an option of --executor process; Ray trains as many runs at "
                        "once as the cluster holds at --cpus-per-run and --gpus-per-run")
    if name == "local" or name == "process" and jobs <= 1:
        return LocalExecutor(threads)
    if name == "process":
        return ProcessExecutor(jobs, threads)
    if name == "ray":
        return RayExecutor(runs_root, threads=threads,
                           **{key: value for key, value in options.items() if value is not None})
    raise SpotError(f"unknown executor {name!r}; choose {', '.join(EXECUTORS)}")
