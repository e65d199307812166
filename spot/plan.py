"""``spot reproduce NAME --plan``: a grid's size and cost before it trains.

The runs of the grid (finished, interrupted, failed, to train) and the cost of what is left:
each group of runs (a method on one environment) at its gradient-step rate, and each behaviour
model a run fits first at the fit's step rate, both measured here and now with the benchmark
of `spot bench train-step` (a short timing on synthetic data of the environment's shapes, one
thread per run as the process executor runs them, on the device the grid names). Evaluation
episodes are not counted. Core-hours are one core per run; a GPU's are device-hours.
"""
from __future__ import annotations

import dataclasses
import os
import sys
from collections import Counter

from spot.runs import RunDir
from spot.sweep import Cell, _steps_logged

BENCH_SECONDS, BENCH_WARMUP, BENCH_ROWS = 1.5, 5, 100_000


@dataclasses.dataclass
class Group:
    """The runs of one method on one environment, trained at one rate."""

    method: str
    env: str
    runs: int = 0
    steps_left: int = 0
    fits: set = dataclasses.field(default_factory=set)  # behaviour models still to fit
    config: dict | None = None
    rate: float | None = None  # gradient steps/s, once measured
    fit_rate: float | None = None  # behaviour-fit steps/s (of its last model), once measured
    seconds: float | None = None  # the time of what is left, once measured

    def price(self, device: str, rates: dict) -> None:
        """Measure the rates (once per kind of learner in ``rates``) and time what is left:
        the gradient steps and each behaviour model still to fit."""
        self.rate = _step_rate(self, device, rates)
        self.seconds = self.steps_left / self.rate
        for _, behavior, _, _, members in self.fits:
            self.fit_rate = _fit_rate(self.env, behavior, members, device, rates)
            self.seconds += behavior[2] / self.fit_rate  # BehaviorConfig.steps


def _env(cell: Cell) -> str:
    """The env whose shapes price a cell's steps: its family's, or its AntMaze maze's."""
    from spot.envs import env_of

    family = cell.dataset.split("-")[0]
    return env_of(family, cell.dataset) or family


def _prefit(config: dict):
    """The behaviour model a run fits before its gradient steps (`BehaviorConfig`), or None."""
    from spot.agents import algorithm
    from spot.config import config_from_dict

    agent_cls = algorithm(config["train"]["algo"])
    agent = config_from_dict(agent_cls.Config, config["agent"], "agent config")
    return agent.behavior if getattr(agent, "prefits_behavior", False) else None


def _step_rate(group: Group, device: str, rates: dict) -> float:
    """Gradient steps per second of a group's learner, measured once per (method, env,
    members)."""
    from spot import bench

    train = group.config["train"]
    key = ("step", group.method, group.env, train["members"])
    if key not in rates:
        step = bench.make_step(train["algo"], group.env, train["members"], device,
                               dataset_size=BENCH_ROWS, overrides=group.config["agent"])
        rates[key] = bench.time_steps(step, 10, BENCH_WARMUP, min_seconds=BENCH_SECONDS)
    return rates[key]


def _fit_rate(env: str, behavior: tuple, members: int, device: str, rates: dict) -> float:
    """Steps per second of a behaviour model's fit, measured once per model and env."""
    from spot import bench
    from spot.behavior import BehaviorConfig

    key = ("fit", env, behavior, members)
    if key not in rates:
        config = dataclasses.asdict(BehaviorConfig(*behavior))
        step = bench.make_step("vae", env, members, device, dataset_size=BENCH_ROWS,
                               overrides=config)
        rates[key] = bench.time_steps(step, 10, BENCH_WARMUP, min_seconds=BENCH_SECONDS)
    return rates[key]


def tally(cells: list[Cell]) -> tuple[dict, Counter, Counter, dict[tuple, Group]]:
    """The grid's runs (one cell each), their statuses, the cells that cannot run (by why),
    and the runs left to train grouped by method and environment."""
    runs: dict = {}
    skipped = Counter()
    for cell in cells:
        if cell.skipped:
            skipped[cell.skipped] += 1
        else:
            runs.setdefault(cell.run_dir, cell)
    status = Counter(cell.status for cell in runs.values())
    groups: dict[tuple, Group] = {}
    fitted: set = set()  # a behaviour model is fitted once for every run that asks for it
    for cell in runs.values():
        if cell.status in ("finished", "diverged"):
            continue
        env = _env(cell)
        group = groups.setdefault((cell.method.key, env),
                                  Group(cell.method.key, env, config=cell.config))
        group.runs += 1
        group.steps_left += cell.config["train"]["steps"] - _steps_logged(cell)
        behavior = _prefit(cell.config)
        train = cell.config["train"]
        # As `spot.behavior.fit_on_dataset` caches it: the data, the model, the seeds.
        fit = (train["dataset"], dataclasses.astuple(behavior) if behavior else None,
               cell.config["agent"].get("normalize_states"), train["seed"], train["members"])
        if (behavior is not None and fit not in fitted
                and not RunDir(cell.run_dir).checkpoint_path.is_file()):
            fitted.add(fit)
            group.fits.add(fit)
    return runs, status, skipped, groups


def plan(cells: list[Cell], name: str, profile: str, device: str = "cpu") -> str:
    """The plan of a grid as text (the ``--plan`` output)."""
    import torch

    from spot.envs import ANTMAZE_ENVS, ENVS
    from spot.machine import cpu_label, machine

    torch.set_num_threads(1)
    runs, status, skipped, groups = tally(cells)
    members = {cell.config["train"]["members"] for cell in runs.values()}
    packed = f"{max(members)} seeds a run" if members and max(members) > 1 else "one seed a run"
    # Unfinished runs a process here trains now, as the report shows them (before their first
    # checkpoint too)
    training = Counter(cell.status for cell in runs.values()
                       if cell.status in ("interrupted", "pending")
                       and RunDir(cell.run_dir).training_now())
    now = f", {training.total()} training now" if training else ""
    lines = [f"{name}, profile {profile}: {len(runs)} runs ({packed}); "
             f"{status['finished'] + status['diverged']} finished, "
             f"{status['interrupted'] - training['interrupted']} interrupted{now}, "
             f"{status['failed']} failed, {status['pending'] - training['pending']} not started"]
    lines += [f"  {count} cells {why}" for why, count in skipped.items()]
    here = machine()
    hardware = (here["cuda"] or "no GPU") if device.startswith("cuda") else (
        f"{cpu_label(here) or 'this CPU'}, one thread a run")
    if not groups:
        return "\n".join(lines + ["", "nothing to train"])
    unit = "GPU-hours" if device.startswith("cuda") else "core-hours"
    width = max([len("method")] + [len(g.method) for g in groups.values()])
    header = ["runs", "steps left", "steps/s", "fits", "fit steps/s", unit]
    lines += ["", f"to train, with rates measured now on {device} ({hardware}; "
                  f"{BENCH_SECONDS:g} s each on synthetic data of the environment's shapes):",
              f"  {'method':<{width}} {'env':<12} " + " ".join(f"{h:>11}" for h in header)]
    total, unknown, rates = 0.0, [], {}
    print(f"measuring the train-step rates of {len(groups)} method and environment pairs, "
          f"about {BENCH_SECONDS:g} s each ...", file=sys.stderr, flush=True)
    for group in groups.values():
        if group.env not in ENVS and group.env not in ANTMAZE_ENVS:
            unknown.append(f"{group.method} on {group.env} ({group.runs} runs): no "
                           f"{group.env} environment here yet")
            continue
        group.price(device, rates)
        total += group.seconds / 3600
        values = [f"{group.runs}", f"{group.steps_left:,}", f"{group.rate:.1f}",
                  f"{len(group.fits)}" if group.fits else "-",
                  f"{group.fit_rate:.1f}" if group.fits else "-",
                  f"{group.seconds / 3600:.1f}"]
        lines.append(f"  {group.method:<{width}} {group.env:<12} "
                     + " ".join(f"{v:>11}" for v in values))
    totals = [f"{sum(g.runs for g in groups.values())}",
              f"{sum(g.steps_left for g in groups.values()):,}", "",
              f"{sum(len(g.fits) for g in groups.values())}", "",
              f"{total:.1f}"]
    lines.append(f"  {'total':<{width}} {'':<12} " + " ".join(f"{v:>11}" for v in totals))
    lines += [f"  not estimated: {line}" for line in unknown]
    cores = os.cpu_count() or 1
    if not device.startswith("cuda") and total:
        lines.append(f"  on this machine's {cores} cores (--executor process --jobs {cores}): "
                     f"about {total / cores:,.0f} hours")
    lines += ["", "Evaluation episodes are not counted, nor behaviour models already fitted on "
                  "this machine. A run of packed seeds (--members) trains them all at its rate.",
              f"`spot reproduce {name} --profile {profile}` trains them (--executor process "
              "--jobs N here, --executor ray on a cluster)."]
    return "\n".join(lines)
