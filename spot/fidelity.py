"""`spot check-fidelity`: the suite's TD3+BC against the conventional implementation.

Both sides train on the same dataset file and its ``qlearning`` view, seed for seed, with the
same evaluation protocol (10 episodes every 5k steps) and the same probe pairs; the report
says whether they differ, with exact permutation tests over the seeds:

- the mean score of the last 10 evaluations (difference of the sides' means);
- the collapse step: the first evaluation, after the run has reached 80% of the data's own
  normalised score, from which it scores below half of it three evaluations in a row (runs
  that never collapse count as collapsing one evaluation after their last step); and the
  number of collapsed runs (Fisher's exact test).

Each run is a run directory under ``runs/`` (the suite's through its trainer, the other
through `spot.conventional`); finished runs are read, interrupted ones resume. The report is a
function of the run directories alone.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from spot import conventional, zoo
from spot.errors import SpotError
from spot.report import save_figure
from spot.runs import RunDir, atomic_write_text, run_hash
from spot.sweep import run_dir_for, runs_root
from spot.train import TrainConfig, Trainer, resolve_config

SIDES = ("suite", "conventional")
COLLAPSE_REACHED, COLLAPSE_BELOW = 0.8, 0.5  # fractions of the data's own normalised score
COLLAPSE_EVALUATIONS = 3  # evaluations in a row below it


@dataclass
class FidelityCheck:
    dataset: str = "zoo/walker2d-medium"
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    steps: int = 200_000
    eval_every: int = 5000
    eval_episodes: int = 10
    probe_size: int = 10_000
    dataset_size: int | None = None

    def __post_init__(self):
        if not self.seeds:
            raise SpotError("a fidelity check needs at least one seed")
        for name in ("steps", "eval_every", "eval_episodes", "probe_size"):
            if getattr(self, name) < 1:
                raise SpotError(f"{name} must be at least 1, got {getattr(self, name)}")

    def suite_config(self, seed: int) -> dict:
        train = TrainConfig(algo="td3_bc", dataset=self.dataset, dataset_size=self.dataset_size,
                            steps=self.steps, seed=seed, eval_every=self.eval_every,
                            eval_episodes=self.eval_episodes,
                            log_every=min(1000, self.eval_every), probe_size=self.probe_size)
        return resolve_config(train)

    def conventional_config(self, seed: int) -> conventional.ConventionalConfig:
        return conventional.ConventionalConfig(
            dataset=self.dataset, seed=seed, steps=self.steps, eval_every=self.eval_every,
            eval_episodes=self.eval_episodes, log_every=min(1000, self.eval_every),
            probe_size=self.probe_size, dataset_size=self.dataset_size)

    def run_dir(self, side: str, seed: int) -> Path:
        if side == "suite":
            return run_dir_for(self.suite_config(seed))
        c = self.conventional_config(seed)
        slug = self.dataset.split("/")[-1]
        digest = run_hash(conventional.run_config(c))[:8]
        return runs_root() / f"conventional_td3_bc-{slug}-s{seed}-{digest}"


def train_side(check: FidelityCheck, side: str, progress: bool = True,
               stop_at: int | None = None) -> None:
    """Train (or resume, or skip when finished) every seed of one side, one after another;
    with ``stop_at``, each only to that step (checkpointed: a later call goes on from it)."""
    if stop_at is not None and (stop_at < 1 or stop_at % check.eval_every):
        raise SpotError(f"--stop-at must be a positive multiple of eval_every "
                        f"({check.eval_every}), got {stop_at}")
    zoo.ensure(check.dataset, check.dataset_size, progress=progress)
    for seed in check.seeds:
        path = check.run_dir(side, seed)
        print(f"spot: {side} seed {seed}: {path}", flush=True)
        if side == "suite":
            Trainer(check.suite_config(seed), path, progress=progress, stop_at=stop_at).fit()
        else:
            conventional.train(check.conventional_config(seed), path, progress=progress,
                               stop_at=stop_at)


# -- the comparison ------------------------------------------------------------------------

def evaluations(path: Path) -> pd.DataFrame | None:
    metrics = RunDir(path).metrics_path
    if not metrics.is_file():
        return None
    frame = pd.read_csv(metrics, float_precision="round_trip")
    return frame[frame["eval_score"].notna()].reset_index(drop=True)


def collapse_step(evals: pd.DataFrame, behavior: float) -> int | None:
    """The first evaluation step from which a run that had reached ``COLLAPSE_REACHED`` x the
    data's score scores below ``COLLAPSE_BELOW`` x it ``COLLAPSE_EVALUATIONS`` times in a row
    (or at every evaluation left, where fewer remain): a one-evaluation dip is not a
    collapse. None when it never does."""
    scores = evals["eval_score"].to_numpy(float)
    reached = np.maximum.accumulate(scores >= COLLAPSE_REACHED * behavior)
    below = scores < COLLAPSE_BELOW * behavior
    for i in np.flatnonzero(reached & below):
        if below[i:i + COLLAPSE_EVALUATIONS].all():
            return int(evals["step"].iloc[i])
    return None


def permutation_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided exact permutation test of the difference of means (all splits)."""
    pooled = np.concatenate([a, b])
    observed = abs(a.mean() - b.mean())
    hits = total = 0
    for chosen in itertools.combinations(range(len(pooled)), len(a)):
        mask = np.zeros(len(pooled), dtype=bool)
        mask[list(chosen)] = True
        hits += abs(pooled[mask].mean() - pooled[~mask].mean()) >= observed - 1e-12
        total += 1
    return hits / total


def fisher_p(x1: int, n1: int, x2: int, n2: int) -> float:
    """Two-sided Fisher exact test of x1/n1 against x2/n2 (the tables at most as likely)."""
    total, column = n1 + n2, x1 + x2

    def probability(k: int) -> float:
        return math.comb(n1, k) * math.comb(n2, column - k) / math.comb(total, column)

    observed = probability(x1)
    return min(1.0, sum(probability(k) for k in range(max(0, column - n2), min(n1, column) + 1)
                        if probability(k) <= observed * (1 + 1e-9)))


def collect(check: FidelityCheck, behavior: float, horizon: int) -> pd.DataFrame:
    """One row per (side, seed): what its run directory holds up to step ``horizon``;
    ``complete`` when it reached it, or was stopped as diverged before it (the suite's
    trainer stops a run whose mean Q passes its divergence threshold; such a run has
    collapsed, and its last evaluations are its scores)."""
    rows = []
    for side, seed in itertools.product(SIDES, check.seeds):
        path = check.run_dir(side, seed)
        evals = evaluations(path)
        row = {"side": side, "seed": seed, "run": path.name, "complete": False, "steps": 0,
               "diverged_at": _diverged_at(path)}
        if evals is not None:
            evals = evals[evals["step"] <= horizon]
        if evals is not None and len(evals):
            stopped = row["diverged_at"] is not None and row["diverged_at"] <= horizon
            row["complete"] = bool(evals["step"].iloc[-1] >= horizon or stopped)
            last10 = evals["eval_score"].iloc[-10:]
            row |= {"steps": int(evals["step"].iloc[-1]), "last10_score": last10.mean(),
                    "final_score": evals["eval_score"].iloc[-1],
                    "best_score": evals["eval_score"].max(),
                    "collapse_step": collapse_step(evals, behavior)}
            for key in ("probe_q", "probe_action_mse"):
                if key in evals:
                    row[f"final_{key}"] = evals[key].iloc[-1]
                    row[f"max_{key}"] = evals[key].max()
        rows.append(row)
    return pd.DataFrame(rows)


def _diverged_at(path: Path) -> int | None:
    """The step a finished run was stopped at as diverged, if it was (``result.json``)."""
    result = RunDir(path).result()
    if not result or "members" not in result or not result["members"][0].get("diverged"):
        return None
    return int(result["members"][0]["diverged_at"])


def compare(frame: pd.DataFrame, steps: int, eval_every: int) -> dict:
    """The tests between the sides, over their runs that reached the horizon (``steps``)."""
    done = frame[frame["complete"]]
    suite, other = (done[done["side"] == side] for side in SIDES)
    if len(suite) < 2 or len(other) < 2:
        return {"compared": False}
    censored = steps + eval_every

    def collapse(part):
        return part["collapse_step"].astype(float).fillna(censored).to_numpy()

    collapsed = [int(part["collapse_step"].notna().sum()) for part in (suite, other)]
    return {
        "compared": True, "n": [len(suite), len(other)],
        "last10_mean": [suite["last10_score"].mean(), other["last10_score"].mean()],
        "last10_std": [suite["last10_score"].std(ddof=1), other["last10_score"].std(ddof=1)],
        "last10_p": permutation_p(suite["last10_score"].to_numpy(float),
                                  other["last10_score"].to_numpy(float)),
        "collapsed": collapsed,
        "collapse_p": permutation_p(collapse(suite), collapse(other)),
        "collapsed_p": fisher_p(collapsed[0], len(suite), collapsed[1], len(other)),
    }


def side_summary(frame: pd.DataFrame) -> dict:
    """Per side, over its runs that reached the horizon: how many, how many collapsed, and
    the mean of their last-10 scores (a one-sided check, a data test, has these alone)."""
    summary = {}
    for side in SIDES:
        part = frame[(frame["side"] == side) & frame["complete"]]
        if len(part):
            summary[side] = {"runs": len(part),
                             "collapsed": int(part["collapse_step"].notna().sum()),
                             "last10_mean": float(part["last10_score"].mean())}
    return summary


def check_to_dict(check: FidelityCheck) -> dict:
    return dataclasses.asdict(check) | {"seeds": list(check.seeds)}


def write_json(path: Path, value: dict) -> None:
    atomic_write_text(path, json.dumps(value, indent=2, sort_keys=True, default=float) + "\n")


# -- the report ----------------------------------------------------------------------------

def _curves(check: FidelityCheck, horizon: int) -> pd.DataFrame:
    parts = []
    for side, seed in itertools.product(SIDES, check.seeds):
        evals = evaluations(check.run_dir(side, seed))
        if evals is not None and len(evals):
            parts.append(evals[evals["step"] <= horizon].assign(side=side, seed=seed))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def curve_figure(curves: pd.DataFrame, behavior: float, path: Path) -> None:
    """Score, probe Q and the policy's distance to the data actions against the step: each
    seed a thin line, each side's mean a thick one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("eval_score", "normalised score"), ("probe_q", "Q1 on the probe pairs"),
              ("probe_action_mse", "policy's squared distance\nto the probe actions")]
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.4), dpi=110, layout="constrained")
    for axis, (key, label) in zip(axes, panels, strict=True):
        for i, side in enumerate(SIDES):
            part = curves[curves["side"] == side] if len(curves) else curves
            if not len(part) or key not in part:
                continue
            for _, run in part.groupby("seed"):
                axis.plot(run["step"], run[key], color=f"C{i}", lw=0.6, alpha=0.45)
            mean = part.groupby("step")[key].mean()
            axis.plot(mean.index, mean.values, color=f"C{i}", lw=1.8, label=side)
        if key == "eval_score":
            axis.axhline(behavior, color="grey", ls="--", lw=1, label="data (behaviour)")
        axis.set_ylabel(label, fontsize=8)
        axis.set_xlabel("gradient step", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=7, frameon=False)
    save_figure(figure, path)  # atomic: a build killed meanwhile leaves the old file or none
    plt.close(figure)


def _fmt(value, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:,.{digits}f}" if isinstance(value, float) else f"{value:,}"


def verdict(stats: dict) -> str:
    if not stats["compared"]:
        return ("Not compared yet: each side needs at least two runs that reached the "
                "horizon.")
    lowest = min(stats["last10_p"], stats["collapse_p"], stats["collapsed_p"])
    n = stats["n"]
    floor = 2 / math.comb(n[0] + n[1], n[0])
    if floor >= 0.05:
        return (f"With {n[0]} and {n[1]} seeds no split of the runs reaches p < 0.05 (the "
                f"most extreme gives {floor:.3f}): too few seeds to tell the sides apart; "
                "the table shows what they did.")
    same = lowest >= 0.05
    return (f"With {n[0]} and {n[1]} seeds the exact tests can reach p = {floor:.3f} at the "
            f"most extreme split; the lowest p here is {lowest:.3f}, so the two sides are "
            + ("statistically indistinguishable at the 5% level on the last-10 score, the "
               "collapse step and the number of collapsed runs (a difference smaller than "
               "the spread between seeds would go unseen)"
               + ("; a p under 0.2 is a trend that more seeds would confirm or dismiss."
                  if lowest < 0.2 else ".") if same else
               "**different at the 5% level**: see the table for which measure."))


def _bootstrap_rows(check: FidelityCheck, frame: pd.DataFrame) -> list[str]:
    """The last-10 score's IQM per side and the probability of improvement, with rliable's
    bootstrap intervals (spot.report.stats), as rows of the result table."""
    from spot.report import stats as across

    done = frame[frame["complete"]]
    cells = pd.DataFrame({"dataset": check.dataset, "method": done["side"],
                          "seed": done["seed"], "status": "finished",
                          "score": done["last10_score"], "reason": None})
    # The sides may have different numbers of complete runs: each is its own matrix.
    result = {side: across.aggregate(cells[cells["method"] == side], [(side, side)],
                                     [check.dataset]) for side in SIDES}
    if any(r.empty for r in result.values()):
        return []
    iqm = [r.estimates.set_index("statistic").loc["IQM"] for r in result.values()]
    suite, other = (across.score_matrices(cells, [(side, side)], [check.dataset])[0][side]
                    for side in SIDES)
    point, low, high = across.pair_improvement(suite, other)
    return [f"| IQM of the last-10 scores [95% stratified-bootstrap CI] | {iqm[0].point:.1f} "
            f"[{iqm[0].low:.1f}, {iqm[0].high:.1f}] | {iqm[1].point:.1f} [{iqm[1].low:.1f}, "
            f"{iqm[1].high:.1f}] | (rliable, {across.REPS:,} resamples, seed {across.SEED}) |",
            f"| probability that a suite run's last-10 score beats a conventional run's "
            f"[95% CI] | {point:.2f} [{low:.2f}, {high:.2f}] | | 0.5: no "
            f"difference |"]


def build_report(check: FidelityCheck, out: Path, horizon: int | None = None) -> Path:
    """``report.md``, ``curves.png`` and ``summary.json`` from the run directories alone."""
    from spot import data, zoo
    from spot.machine import cpu_label

    horizon = horizon or check.steps
    zoo.ensure(check.dataset, check.dataset_size, progress=False)
    dataset = data.load(check.dataset, size=check.dataset_size)
    behavior = float(dataset.behavior_scores().mean())
    returns = dataset.episode_returns
    falls = int(dataset.terminals.sum())  # the qlearning view keeps every terminal row
    data_stats = {"episodes": len(returns), "falls": falls, "rows": dataset.rows,
                  "return_mean": returns.mean(),
                  "return_std": returns.std(), "behavior_score": behavior}
    frame = collect(check, behavior, horizon)
    stats = compare(frame, horizon, check.eval_every)
    out.mkdir(parents=True, exist_ok=True)
    curves = _curves(check, horizon)
    curve_figure(curves, behavior, out / "curves.png")
    trained = frame[frame["steps"] > 0]
    untrained = [f"{r.side} seed {r.seed}" for r in frame.itertuples() if r.steps == 0]
    table = trained.assign(
        steps=[_fmt(r.steps) + ("" if pd.isna(r.diverged_at) or r.diverged_at > horizon
                                else " (stopped: diverged)") for r in trained.itertuples()],
        collapse_step=trained.get("collapse_step", pd.Series(dtype=object)).map(
            lambda v: "never" if v is None or pd.isna(v) else f"{int(v):,}"))
    columns = {"side": "side", "seed": "seed", "steps": "steps", "last10_score": "last 10",
               "final_score": "final", "best_score": "best", "collapse_step": "collapsed at",
               "max_probe_q": "max probe Q", "final_probe_q": "final probe Q",
               "final_probe_action_mse": "final action MSE"}
    digits = {"last10_score": 1, "final_score": 1, "best_score": 1, "max_probe_q": 1,
              "final_probe_q": 1, "final_probe_action_mse": 4}
    for key, places in digits.items():
        if key in table:
            table[key] = table[key].map(lambda v, places=places: _fmt(v, places))
    table = table[[c for c in columns if c in table]].rename(columns=columns)
    stopped = [f"{r.side} seed {r.seed} at step {int(r.diverged_at):,}"
               for r in frame.itertuples() if pd.notna(r.diverged_at) and r.diverged_at <= horizon]
    machines, commits = set(), set()
    for side, seed in itertools.product(SIDES, check.seeds):
        run = RunDir(check.run_dir(side, seed))
        for segment in run.segments():
            machines.add(cpu_label(segment) or "unrecorded")
            commits.add(segment.get("commit") or "unrecorded")
    lines = [
        f"# Fidelity check: the suite's TD3+BC against a conventional implementation on "
        f"`{check.dataset}`",
        "",
        "Produced by `spot check-fidelity` (spot/fidelity.py) from the run directories under "
        "`runs/` alone. The suite's side trains through the suite's trainer "
        "(member-axis networks, batched critics, fused Adam, minibatches drawn on the device, "
        "batched evaluation); the conventional side is `spot/conventional.py`, the authors' "
        "structure (sfujim/TD3_BC) written anew: one `nn.Linear` stack per network, plain "
        "Adam, a float64 numpy buffer with the authors' state normalisation, numpy minibatch "
        "indices, the authors' sequential evaluation. Both: TD3+BC's defaults (alpha 2.5, "
        "batch 256, lr 3e-4), D4RL's `qlearning_dataset` view of the same file, "
        f"{check.eval_episodes} evaluation episodes every {check.eval_every:,} steps, Q1 and "
        f"the policy's squared distance to the data actions on the same {check.probe_size:,} "
        "fixed dataset pairs (the probe).",
        "",
        f"- Data: `{check.dataset}` ({dataset.describe_source()}), checksum "
        f"`{data.data_checksum(dataset)[:16]}…`, behaviour score {behavior:.1f}; "
        f"{len(returns):,} complete episodes, {falls:,} ending in a fall (terminal), return "
        f"{returns.mean():,.0f} ± {returns.std():,.0f}"
        + (" (locally generated on gymnasium v5 with D4RL's recipe: not D4RL)"
           if dataset.source == "zoo" else ""),
        f"- Seeds: {', '.join(map(str, check.seeds))} on each side; runs of "
        f"{check.steps:,} steps, compared at step {horizon:,}",
        f"- Collapse: the first evaluation, after a run has reached {COLLAPSE_REACHED:.0%} of "
        f"the data's score ({COLLAPSE_REACHED * behavior:.1f}), from which it scores below "
        f"{COLLAPSE_BELOW:.0%} of it ({COLLAPSE_BELOW * behavior:.1f}) "
        f"{COLLAPSE_EVALUATIONS} evaluations in a row (or at every evaluation left before "
        "the horizon)",
        *([f"- Stopped as diverged: {', '.join(stopped)}. The suite's trainer stops a run "
           f"whose mean Q1 on the batch's data pairs passes its divergence threshold (1e6 for "
           f"TD3+BC); such a run counts as complete, collapsed at its collapse step, its last "
           f"evaluations its scores. The conventional code has no such stop and trains on."]
          if stopped else []),
        f"- Machines: {'; '.join(sorted(machines))}; commits: {', '.join(sorted(commits))}",
        "",
        "## Result",
        "",
        verdict(stats),
        "",
    ]
    if stats["compared"]:
        n, mean, std = stats["n"], stats["last10_mean"], stats["last10_std"]
        lines += [
            "| measure | suite | conventional | exact test, p |",
            "|---|---|---|---|",
            f"| mean of the last 10 scores, mean ± std over seeds | {mean[0]:.1f} ± "
            f"{std[0]:.1f} (n = {n[0]}) | {mean[1]:.1f} ± {std[1]:.1f} (n = {n[1]}) | "
            f"{stats['last10_p']:.3f} (permutation, difference of means) |",
            f"| runs collapsed by step {horizon:,} | {stats['collapsed'][0]} of {n[0]} | "
            f"{stats['collapsed'][1]} of {n[1]} | {stats['collapsed_p']:.3f} (Fisher) |",
            f"| collapse step (never: {horizon + check.eval_every:,}) | | | "
            f"{stats['collapse_p']:.3f} (permutation) |",
            *_bootstrap_rows(check, frame),
            "",
        ]
    lines += ["## Runs", "", table.to_markdown(index=False), ""]
    if untrained:
        lines += [f"Not trained (yet): {', '.join(untrained)}.", ""]
    lines += ["![curves](curves.png)", ""]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines))
    write_json(out / "summary.json", {"check": check_to_dict(check), "horizon": horizon,
                                      "data": data_stats, "stats": stats,
                                      "sides": side_summary(frame),
                                      "runs": frame.to_dict(orient="records")})
    return report
