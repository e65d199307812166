"""Statistics across a report's rows, computed with rliable (Agarwal et al., "Deep RL at the Edge
of the Statistical Precipice", NeurIPS 2021): the interquartile mean and the mean of the
normalised scores with stratified-bootstrap 95% confidence intervals, the probability that one
method beats another on a row, and performance profiles (the fraction of runs scoring above
each threshold).

rliable draws its resamples from numpy's global generator (its bootstraps override arch's
resampling, so the ``random_state`` they accept is not used for them), so every estimate here
runs under a fixed global seed, restored afterwards: a report rebuilt from the same runs has the
same intervals to the last digit.

The statistics need every method's runs on the same rows with the same number of seeds (a
matrix of runs x rows per method). A row where some method has a run that diverged, failed or
has not finished is left out of them and named, never filled in.
"""
from __future__ import annotations

import contextlib
import itertools
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

SEED = 0
REPS = 2000
CONFIDENCE = 0.95


@contextlib.contextmanager
def _fixed_global_seed(seed: int = SEED):
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` (P(X > Y) per row, ties a half, the
    mean over rows), vectorised: rliable's calls scipy's Mann-Whitney test once per row, which
    inside a bootstrap of thousands of resamples takes minutes; a test shows the two agree."""
    wins = (x[:, None, :] > y[None, :, :]) + 0.5 * (x[:, None, :] == y[None, :, :])
    return float(wins.mean(axis=(0, 1)).mean())


def score_profile(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """rliable's ``library.score_distributions`` (the fraction of all runs scoring above each
    threshold), vectorised; a test shows the two agree."""
    return (scores[..., None] > taus).mean(axis=tuple(range(scores.ndim)))


def interval_estimates(scores: dict, function, reps: int = REPS) -> tuple[dict, dict]:
    """rliable's ``library.get_interval_estimates`` (the point and its 95% stratified-bootstrap
    interval per entry), with the global seed fixed. With one run per row every resample of
    the stratified bootstrap is the data itself, so the interval is the point: it is given as
    such without the thousands of resamples (a test shows the two agree)."""
    from rliable import library

    matrices = [m for entry in scores.values()
                for m in (entry if isinstance(entry, tuple) else (entry,))]
    if all(m.shape[0] == 1 for m in matrices):
        points = {key: np.atleast_1d(np.asarray(function(*entry) if isinstance(entry, tuple)
                                                else function(entry), dtype=float))
                  for key, entry in scores.items()}
        return points, {key: np.stack([point, point]) for key, point in points.items()}
    with _fixed_global_seed():
        return library.get_interval_estimates(scores, function, reps=reps,
                                              confidence_interval_size=CONFIDENCE)


def improvements(pairs: dict[str, tuple[np.ndarray, np.ndarray]],
                 reps: int = REPS) -> dict[str, tuple[float, float, float]]:
    """For each pair (X, Y) of (runs x rows) score matrices: P(a run of X beats a run of Y on
    a row), with its 95% interval from rliable's stratified bootstrap."""
    points, intervals = interval_estimates(pairs, probability_of_improvement, reps)
    return {key: (float(np.ravel(points[key])[0]), *map(float, np.ravel(intervals[key])))
            for key in pairs}


def pair_improvement(x: np.ndarray, y: np.ndarray, reps: int = REPS) -> tuple[float, float, float]:
    """`improvements` of one pair."""
    return improvements({"pair": (x, y)}, reps)["pair"]


@dataclass
class Aggregates:
    """What the report shows across its rows."""

    methods: list[str]  # labels, in the spec's order
    rows: list[str]  # the datasets the statistics cover
    seeds: int  # runs per row and method
    left_out: list[str] = field(default_factory=list)  # rows not covered, and why
    estimates: pd.DataFrame | None = None  # method, statistic, point, low, high
    improvement: pd.DataFrame | None = None  # x, y, point, low, high
    taus: np.ndarray | None = None
    profiles: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=dict)  # label -> (fraction above tau, low, high)

    @property
    def empty(self) -> bool:
        return not self.rows


def score_matrices(frame: pd.DataFrame, methods: list[tuple[str, str]],
                   datasets: list[str]) -> tuple[dict[str, np.ndarray], list[str], list[str]]:
    """Per method label, its finished runs' scores as a (seeds x rows) matrix over the rows
    where every method has all its runs finished; the rows covered; the rows left out, with
    the reason. ``methods`` is (key, label) in the report's order."""
    finished = frame[(frame["status"] == "finished") & frame["score"].notna()]
    rows, left_out = [], []
    for dataset in datasets:
        short: dict[str, list[str]] = {}  # what is missing -> the labels it is missing for
        for key, label in methods:
            cells = frame[(frame["dataset"] == dataset) & (frame["method"] == key)]
            done = int(((finished["dataset"] == dataset) & (finished["method"] == key)).sum())
            if len(cells) == 0:
                short.setdefault("no runs", []).append(label)
            elif done < len(cells):
                unscored = ~((cells["status"] == "finished") & cells["score"].notna())
                states = cells[unscored].apply(
                    lambda c: c["reason"] if c["status"] == "skipped"
                    and isinstance(c["reason"], str) else c["status"], axis=1)
                missing = ", ".join(f"{n} {state}" for state, n
                                    in states.value_counts(sort=False).items())
                short.setdefault(missing, []).append(label)
        if short:
            # methods missing the same are named together ("every method" when all are)
            left_out.append(f"{dataset} (" + "; ".join(
                f"{'every method' if len(labels) == len(methods) else ', '.join(labels)}: "
                f"{missing}" for missing, labels in short.items()) + ")")
        else:
            rows.append(dataset)
    # Rows trained with different seed counts (a profile's per-row seeds) share the smallest.
    seeds = min((len(frame[(frame["dataset"] == d) & (frame["method"] == k)])
                 for d in rows for k, _ in methods), default=0)
    matrices = {}
    for key, label in methods:
        columns = []
        for dataset in rows:
            scores = finished[(finished["dataset"] == dataset) & (finished["method"] == key)]
            columns.append(scores.sort_values("seed")["score"].to_numpy(float)[:seeds])
        matrices[label] = np.stack(columns, axis=1) if columns else np.zeros((0, 0))
    return matrices, rows, left_out


def aggregate(frame: pd.DataFrame, methods: list[tuple[str, str]], datasets: list[str],
              reps: int = REPS) -> Aggregates:
    """The report's statistics across rows (empty when no row has every run finished)."""
    from rliable import metrics

    matrices, rows, left_out = score_matrices(frame, methods, datasets)
    labels = [label for _, label in methods]
    result = Aggregates(labels, rows, matrices[labels[0]].shape[0] if rows else 0, left_out)
    if not rows:
        return result
    statistics = {"IQM": metrics.aggregate_iqm, "mean": metrics.aggregate_mean}
    records = []
    for name, function in statistics.items():
        points, intervals = interval_estimates(
            matrices, lambda scores, f=function: np.array([f(scores)]), reps)
        records += [{"method": label, "statistic": name, "point": float(points[label][0]),
                     "low": float(intervals[label][0, 0]),
                     "high": float(intervals[label][1, 0])} for label in labels]
    result.estimates = pd.DataFrame(records)
    if len(labels) > 1:
        # P(X > Y) + P(Y > X) = 1 (ties count a half): each pair is estimated once.
        pairs = {f"{x}\t{y}": (matrices[x], matrices[y])
                 for x, y in itertools.combinations(labels, 2)}
        records = []
        for key, (point, low, high) in improvements(pairs, reps).items():
            x, y = key.split("\t")
            records += [{"x": x, "y": y, "point": point, "low": low, "high": high},
                        {"x": y, "y": x, "point": 1 - point, "low": 1 - high, "high": 1 - low}]
        result.improvement = pd.DataFrame(records)
    every = np.concatenate([m.ravel() for m in matrices.values()])
    top = max(10.0, float(np.ceil(every.max() / 10.0) * 10.0))
    result.taus = np.linspace(min(0.0, float(np.floor(every.min()))), top, 101)
    profiles, intervals = interval_estimates(
        matrices, lambda scores: score_profile(scores, result.taus), reps)
    result.profiles = {label: (profiles[label], intervals[label][0], intervals[label][1])
                       for label in labels}
    return result


def estimates_table(result: Aggregates) -> pd.DataFrame:
    """Methods as rows; IQM and mean, each with its 95% interval."""
    table = pd.DataFrame(index=result.methods)
    for name, rows in result.estimates.groupby("statistic", sort=False):
        table[f"{name} [95% CI]"] = [f"{r.point:.1f} [{r.low:.1f}, {r.high:.1f}]"
                                     for r in rows.set_index("method").loc[
                                         result.methods].itertuples()]
    table.index.name = "method"
    return table


def improvement_table(result: Aggregates) -> pd.DataFrame:
    """P(row method's run beats column method's run on a row), with its 95% interval."""
    table = pd.DataFrame("—", index=result.methods, columns=result.methods)
    for r in result.improvement.itertuples():
        table.loc[r.x, r.y] = f"{r.point:.2f} [{r.low:.2f}, {r.high:.2f}]"
    table.index.name = "P(row > column)"
    return table


def conclusion(result: Aggregates) -> str:
    """One sentence: what this many seeds and rows allow the report to conclude."""
    runs = f"{result.seeds} seed{'' if result.seeds == 1 else 's'} on each of " \
           f"{len(result.rows)} row{'' if len(result.rows) == 1 else 's'}"
    if result.seeds == 1:
        return (f"With {runs}, the bootstrap has no run-to-run spread to resample (each "
                f"interval is its point), so this report cannot say whether any two methods "
                f"differ.")
    if result.improvement is None:
        return (f"With {runs} and one method, the intervals bound its aggregate score; "
                f"there is nothing to compare it with here.")
    separated = result.improvement[(result.improvement["low"] > 0.5)]
    found = ("; ".join(f"{r.x} over {r.y}" for r in separated.itertuples())
             if len(separated) else "none")
    if result.seeds < 5:
        return (f"With {runs} (fewer than 5), the bootstrap intervals understate "
                f"the uncertainty (resampling {result.seeds} runs cannot show what another "
                f"would do), so no difference between methods is established here; the pairs "
                f"whose probability-of-improvement interval excludes 0.5 are the ones worth "
                f"more seeds: {found}.")
    return (f"With {runs}, a pair of methods differs at about the 95% level where its "
            f"probability-of-improvement interval excludes 0.5: {found}.")


def figure(result: Aggregates, path) -> str:
    """IQM and mean with their intervals, and the performance profiles, in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure_, axes = plt.subplots(1, 3, figsize=(12.0, 0.9 + 0.35 * max(3, len(result.methods))),
                                 dpi=110, layout="constrained",
                                 gridspec_kw={"width_ratios": [1, 1, 1.4]})
    positions = np.arange(len(result.methods))[::-1]
    for axis, (name, rows) in zip(axes[:2], result.estimates.groupby("statistic", sort=False),
                                  strict=True):
        rows = rows.set_index("method").loc[result.methods]
        for i, (y, r) in enumerate(zip(positions, rows.itertuples(), strict=True)):
            axis.plot([r.low, r.high], [y, y], color=f"C{i}", lw=6, alpha=0.6,
                      solid_capstyle="butt")
            axis.plot([r.point], [y], marker="|", color="black", ms=12)
        axis.set_yticks(positions, result.methods if name == "IQM" else [""] * len(positions),
                        fontsize=7)
        axis.set_title(f"{name} (95% CI)", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(axis="x", alpha=0.3)
    profile_axis = axes[2]
    for i, label in enumerate(result.methods):
        values, low, high = result.profiles[label]
        profile_axis.plot(result.taus, values, color=f"C{i}", lw=1.2, label=label)
        profile_axis.fill_between(result.taus, low, high, color=f"C{i}", alpha=0.2)
    profile_axis.set_title("performance profile", fontsize=8)
    profile_axis.set_xlabel("normalised score τ", fontsize=7)
    profile_axis.set_ylabel("fraction of runs > τ", fontsize=7)
    profile_axis.tick_params(labelsize=7)
    profile_axis.grid(alpha=0.3)
    profile_axis.legend(fontsize=6, frameon=False)
    figure_.supxlabel("normalised score", fontsize=8)
    from spot.report import save_figure

    save_figure(figure_, path)
    plt.close(figure_)
    return path.name
