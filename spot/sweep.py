"""A spec's grid of runs, and the engine that trains it.

`expand` turns a spec (`spot.spec`) and a profile into cells, one per (method, dataset, seed),
each in a run directory named by its resolved config (see `spot.runs`); `run_grid` trains the
runs that are not finished, resuming interrupted ones, on an executor (`spot.executors`:
in this process, a process pool, or Ray), keeps going when one fails, and reports progress
over the whole grid.

With ``members`` K > 1 (a profile key, or ``spot reproduce --members``) the seeds of a cell are
packed K at a time into one run on the member axis: one process trains K independent learners,
which is how a GPU trains a whole row of seeds in about the time of one. Member k of such a
run is seed ``seed + k``: the same learner statistically as the K = 1 run of that seed, not the
same numbers, so packed and unpacked runs live in different directories.
"""
from __future__ import annotations

import dataclasses
import os
import re
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from spot.errors import SpotError
from spot.executors import open_executor
from spot.runs import RunDir, run_hash
from spot.spec import Method, Profile, Spec, dataset_source


@dataclass
class Cell:
    """One (method, dataset, seed) of the grid: member ``member`` of the run in ``run_dir``
    (member 0 of its own run unless seeds are packed), or a cell that cannot run (``skipped``
    says why)."""

    method: Method
    dataset: str
    seed: int
    source: str | None
    config: dict | None
    run_dir: Path | None
    skipped: str | None = None
    member: int = 0

    def result(self) -> dict | None:
        """This cell's entry in its run's ``result.json`` (None until the run has finished)."""
        result = RunDir(self.run_dir).result() if self.run_dir else None
        return result["members"][self.member] if result else None

    @property
    def status(self) -> str:
        if self.skipped:
            return "skipped"
        result = self.result()
        if result is not None:
            return "diverged" if result["diverged"] else "finished"
        run = RunDir(self.run_dir)
        if run.failure() is not None:
            return "failed"
        return "interrupted" if run.checkpoint_path.is_file() else "pending"

    @property
    def run_label(self) -> str:
        """The run's method, dataset and seeds, for progress lines."""
        return f"{self.method.key} {self.dataset} {_seeds_label(self.config['train'])}"


def runs_root() -> Path:
    return Path(os.environ.get("SPOT_RUNS_DIR", "runs"))


def run_dir_for(config: dict) -> Path:
    train = config["train"]
    slug = re.sub(r"[^A-Za-z0-9.-]+", "_", train["dataset"].split("/")[-1]).strip("_")
    return runs_root() / f"{train['algo']}-{slug}-{_seeds_label(train)}-{run_hash(config)[:8]}"


def _seeds_label(train: dict) -> str:
    """``s0`` for a one-member run, ``s0-4`` for seeds 0 to 4 packed into one."""
    first, members = train["seed"], train["members"]
    return f"s{first}" if members == 1 else f"s{first}-{first + members - 1}"


def seed_groups(seeds: list[int], members: int, where: str = "profile") -> list[list[int]]:
    """The profile's seeds, ``members`` consecutive ones to a run (the last run may have
    fewer)."""
    if members < 1:
        raise SpotError(f"{where}: members must be at least 1, got {members}")
    groups = [seeds[i:i + members] for i in range(0, len(seeds), members)]
    for group in groups:
        if group != list(range(group[0], group[0] + len(group))):
            raise SpotError(f"{where}: seeds packed {members} to a run must be consecutive "
                            f"(member k of a run is its first seed + k), got {group}")
    return groups


def expand(spec: Spec, profile: Profile, members: int | None = None,
           device: str = "cpu") -> list[Cell]:
    """The grid's cells in order (datasets, then methods, then seeds). ``members`` overrides
    the profile's packing of seeds into runs; ``device`` is where they train, which does not
    change their run directories."""
    from spot.agents import algorithm
    from spot.config import TrainConfig, resolve_config

    groups = seed_groups(profile.seeds, profile.members if members is None else members,
                         f"{spec.name} profile {profile.name}")
    cells = []
    for dataset in spec.for_profile(profile).datasets:
        row = profile.for_row(dataset)  # the profile as it applies to this row
        source, skipped = dataset_source(dataset, row)
        for method in spec.methods:
            left_out = skipped
            if left_out is None and row.methods is not None and method.key not in row.methods:
                left_out = f"not in the {profile.name} profile"  # its description says why
            for group in groups:
                if left_out:
                    cells += [Cell(method, dataset, seed, None, None, None, left_out)
                              for seed in group]
                    continue
                train = TrainConfig(
                    algo=method.algo, dataset=source, dataset_size=row.size,
                    steps=row.steps, seed=group[0], members=len(group), device=device,
                    eval_every=row.eval_interval,
                    eval_episodes=row.eval_episodes,
                    log_every=min(row.log_every, row.eval_every, row.steps), **method.train)
                # The row's own defaults (SPOT's lambda for hopper-medium), also when the
                # profile substitutes other data for it.
                config_cls = algorithm(method.algo).Config
                row_defaults = (config_cls.defaults_for(dataset)
                                if hasattr(config_cls, "defaults_for") else {})
                # Profile settings apply to the algorithms that have them (behaviour steps).
                names = {f.name for f in dataclasses.fields(config_cls)}
                profile_agent = {k: v for k, v in row.agent.items() if k in names}
                overrides = (row_defaults | profile_agent | method.config
                             | spec.hyperparameters.get(dataset, {})
                             | method.per_dataset.get(dataset, {}))
                config = resolve_config(train, overrides)
                run_dir = run_dir_for(config)
                why = _unavailable(source, run_dir, row)
                cells += [Cell(method, dataset, seed, source, config, run_dir, why, member=k)
                          for k, seed in enumerate(group)]
    return cells


def _unavailable(source: str, run_dir: Path, profile: Profile) -> str | None:
    """Why a zoo run cannot train on this machine (its data cannot be made here yet), unless it
    already trained: a finished or started run keeps its place in the grid and the report."""
    run = RunDir(run_dir)
    if not source.startswith("zoo/") or any(
            p.is_file() for p in (run.result_path, run.checkpoint_path, run.metrics_path)):
        return None
    from spot.zoo import unavailable

    why = unavailable(source, profile.size)
    return f"not run: {why}" if why else None


def select(cells: list[Cell], datasets: list[str] | None = None,
           methods: list[str] | None = None, seeds: list[int] | None = None) -> list[Cell]:
    """The cells of the chosen dataset rows, method keys and seeds (None: all), in the grid's
    order; a value the grid does not have is refused in one line."""
    chosen = []
    for name, wanted, known in (("dataset", datasets, [c.dataset for c in cells]),
                                ("method", methods, [c.method.key for c in cells]),
                                ("seed", seeds, [c.seed for c in cells])):
        unknown = [w for w in wanted or [] if w not in known]
        if unknown:
            raise SpotError(f"unknown {name} {unknown[0]!r} for this spec and profile; known: "
                            f"{', '.join(map(str, dict.fromkeys(known)))}")
    for cell in cells:
        if ((datasets is None or cell.dataset in datasets)
                and (methods is None or cell.method.key in methods)
                and (seeds is None or cell.seed in seeds)):
            chosen.append(cell)
    return chosen


def restore_metrics(cells) -> None:
    """Check the ``metrics.csv`` of the cells' finished runs against the checksum their
    result records, and rebuild a damaged or missing one from the run's checkpoint
    (`spot.train.restore_metrics`)."""
    from spot.train import restore_metrics as restore

    for cell in cells:
        run = RunDir(cell.run_dir)
        if (result := run.result()) is not None:
            restore(run, result)


def _steps_logged(cell: Cell) -> int:
    """The last gradient step a cell's run has logged (0 before its first log line)."""
    metrics = RunDir(cell.run_dir).metrics_path
    if not metrics.is_file():
        return 0
    lines = metrics.read_bytes().splitlines()
    try:
        return int(lines[-1].split(b",")[0]) if len(lines) > 1 else 0
    except ValueError:
        return 0


def _eta(left: int, trained: int, elapsed_s: float) -> str:
    """Time for ``left`` steps at the rate of the ``trained`` ones, or '?' before any."""
    if trained <= 0 or elapsed_s <= 0:
        return "?"
    minutes = left / (trained / elapsed_s) / 60
    return f"{minutes:.0f} min" if minutes < 120 else f"{minutes / 60:.1f} h"


def _heartbeat(stop: threading.Event, every_s: float, show) -> None:
    """A progress line every ``every_s`` seconds until ``stop`` is set (a run in this process
    takes tens of minutes between its start and end lines)."""
    while not stop.wait(every_s):
        show()


def run_grid(cells: list[Cell], executor: str = "local", jobs: int = 1,
             stream=None, threads: int | None = None, heartbeat_s: float = 600.0,
             options: dict | None = None, on_trained=None) -> dict[str, int]:
    """Train every runnable run of the cells that has no result yet (once for the cells that
    share it, packed seeds) on the executor ``executor`` (`spot.executors`; ``options`` are
    its own, such as Ray's address); report progress over the grid's runs (to ``stream``,
    standard error by default) when a run starts or ends, and every ``heartbeat_s`` seconds
    while runs train. The ETA extrapolates the gradient steps trained so far in this
    invocation (behaviour-model fits and evaluations included in the time, not in the
    steps). A run another process is training (a second engine on the same runs directory)
    is skipped and counted as ``elsewhere``: neither done nor failed, until it finishes. A
    run another process finished counts as done from the next progress line.
    ``on_trained(cell)`` is called in this process as each run this process trained ends,
    finished or diverged, before the next progress line: what a spec derives from a run's
    checkpoint is derived then, not only if the whole grid ends here."""
    stream = stream or sys.stderr
    first_cells: dict[Path, Cell] = {}  # one cell per run: the first of its seeds
    for cell in cells:
        if not cell.skipped:
            first_cells.setdefault(cell.run_dir, cell)
    runs = list(first_cells.values())
    todo = [c for c in runs if c.status in ("pending", "interrupted", "failed")]
    restore_metrics(c for c in runs if c.status in ("finished", "diverged"))
    total = len(runs)
    counts = {"done": total - len(todo), "running": 0, "failed": 0}
    started = time.monotonic()
    begun: set[int] = set()  # id() of the cells whose runs this process started
    ended: set[int] = set()  # ... and those of them that ended
    failed: set[int] = set()  # ... that failed
    away: set[int] = set()  # ... found training or finished by another process
    busy: set[int] = set()  # ... found training in another process
    at_start = {id(c): _steps_logged(c) for c in todo}

    def finished_elsewhere() -> set[int]:
        """The runs another process finished that this one did not: those it has not begun
        and those it found training there."""
        return {id(c) for c in todo if (id(c) not in begun or id(c) in busy)
                and RunDir(c.run_dir).result() is not None}

    def tally(others: set[int]) -> dict[str, int]:
        """The counts, with the runs other processes finished (``others``) as done and
        those they still train as ``elsewhere``."""
        return counts | {"done": counts["done"] + len(others),
                         "elsewhere": len(busy - others)}

    def eta(elsewhere: set[int]) -> str:
        """The steps left over the rate of those this process trained: a run that another
        process trains or finished drops out of both, and one that failed leaves nothing
        to do here and counts the steps it logged."""
        left = trained = 0
        for c in todo:
            if id(c) in away or id(c) in elsewhere:
                continue
            steps = c.config["train"]["steps"]
            now = steps if id(c) in ended and id(c) not in failed else _steps_logged(c)
            left += 0 if id(c) in ended else steps - now
            trained += now - at_start[id(c)] if id(c) in begun else 0
        return _eta(left, trained, time.monotonic() - started)

    lock = threading.Lock()  # the local executor's heartbeat prints from another thread

    def show(last: Cell | None = None, outcome: str = ""):
        where = f" | {last.run_label}: {outcome}" if last else ""
        with lock:
            others = finished_elsewhere()
            now = tally(others)
            elsewhere = f", {now['elsewhere']} elsewhere" if now["elsewhere"] else ""
            print(f"[grid] {now['done']}/{total} done, {now['running']} running, "
                  f"{now['failed']} failed{elsewhere}, ETA {eta(others)}{where}",
                  file=stream, flush=True)

    def ready(cell: Cell) -> bool:
        """Whether the run is still to train when its turn comes: another process may have
        finished it since the grid was read (it then counts as done, not begun here)."""
        if RunDir(cell.run_dir).result() is not None:  # a damaged result.json: not finished
            show(cell, "finished by another process")
            return False
        return True

    def start(cell: Cell):
        begun.add(id(cell))
        counts["running"] += 1
        show(cell, "started")

    def finish(cell: Cell, result: dict):
        ended.add(id(cell))
        counts["running"] -= 1
        if result["status"] == "elsewhere" or not result.get("trained_here", True):
            away.add(id(cell))
        if result["status"] == "elsewhere":
            busy.add(id(cell))
            show(cell, "skipped, another process is training it")
        elif result["status"] == "failed":
            failed.add(id(cell))
            counts["failed"] += 1
            show(cell, f"failed ({result['reason']})")
        else:
            counts["done"] += 1
            if on_trained is not None and id(cell) not in away:
                on_trained(cell)
            score = result.get("normalized_score")
            show(cell, f"{result['status']}, score {score:.1f}" if score is not None
                 else result["status"])

    show()
    quiet = threading.Event()  # set when the grid is done: the heartbeat stops
    beat = threading.Thread(target=_heartbeat, args=(quiet, heartbeat_s, show), daemon=True)
    try:
        with open_executor(executor, runs_root(), min(jobs, max(len(todo), 1)), threads,
                           **(options or {})) as engine:
            beat.start()
            queue = list(todo)
            try:
                while queue or counts["running"]:
                    while queue and counts["running"] < engine.slots:
                        cell = queue.pop(0)
                        if ready(cell):  # each run is checked at its turn
                            engine.submit(cell)
                            start(cell)  # counts it running
                    if counts["running"]:
                        for cell, result in engine.wait():
                            finish(cell, result)
            except BaseException:  # interrupted: the runs still training stop here
                engine.cancel()
                raise
    finally:
        quiet.set()
        if beat.is_alive():
            beat.join()
    return tally(finished_elsewhere())
