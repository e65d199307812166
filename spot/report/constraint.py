"""The constraint-strength comparison (Table 8, Figures 1b and 9): each method against its own
knob, and every method on one axis, the measured constraint strength of `spot.support`.

A spec's methods are grouped by algorithm (BCQ's three Phi values are one group); a group's
knob is the one config key its methods set, and its values are the x axis of the group's
panel. Runs that diverged or failed are drawn as crosses on the panel's floor and named in the
tables, never left out silently.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from spot.spec import Spec

SUPPORT_NOTE = (
    "Measured constraint strength: the mean log-density (nats) of each run's policy actions on "
    "{states:,} dataset states (every state of a smaller file) under one evaluation density "
    "model per dataset (the suite's VAE fitted on the dataset's raw states and actions with "
    "its own seed, {steps:,} steps, "
    "the same model for every method; importance-weighted estimate with {samples} samples), "
    "mean ± std over seeds; the data column is the dataset's own actions on the same states. "
    "Higher is closer to the data. Diverged runs are not measured; \"not measured\": a "
    "finished run without a support.json of these settings (`spot reproduce` measures it where "
    "the run's checkpoint is).")


def knob_groups(spec: Spec) -> list[tuple[str, str | None, list]]:
    """(name, knob, [(method, knob value)]) per algorithm, in the spec's order; the name is
    the first word of its first method's label ("BCQ" of "BCQ Phi 0.02")."""
    groups: dict[str, list] = {}
    for method in spec.methods:
        groups.setdefault(method.algo, []).append(method)
    out = []
    for methods in groups.values():
        keys = {tuple(sorted(m.config)) for m in methods}
        knob = next(iter(keys))[0] if len(keys) == 1 and len(next(iter(keys))) == 1 else None
        out.append((methods[0].label.split()[0], knob, [(m, m.config[knob] if knob else i)
                                 for i, m in enumerate(methods)]))
    return out


def _seed_stats(values: pd.Series) -> str:
    """Mean ± std over the seeds measured, and how many of the cell's seeds that is when some
    were not (diverged, or not measured)."""
    measured = values.dropna()
    if measured.empty:
        return ""
    text = (f"{measured.mean():.2f} ± {measured.std(ddof=0):.2f}" if len(measured) > 1
            else f"{measured.mean():.2f}")
    return text + (f" ({len(measured)}/{len(values)} seeds)" if len(measured) < len(values)
                   else "")


def support_table(spec: Spec, frame: pd.DataFrame) -> pd.DataFrame:
    """Datasets x methods: the policies' measured log-density, the data's beside them."""
    labels = {m.key: m.label for m in spec.methods}
    table = pd.DataFrame(index=spec.datasets, columns=["data", *labels.values()], dtype=object)
    for dataset in spec.datasets:
        rows = frame[frame["dataset"] == dataset]
        data = rows.get("data_log_density", pd.Series(dtype=float)).dropna()
        table.loc[dataset, "data"] = f"{data.iloc[0]:.2f}" if len(data) else "—"
        for key, label in labels.items():
            cell = rows[rows["method"] == key]
            text = _seed_stats(cell.get("log_density", pd.Series(np.nan, index=cell.index)))
            if not text:
                statuses = sorted(set(cell["status"]))
                text = "not measured" if statuses == ["finished"] else ", ".join(statuses)
            table.loc[dataset, label] = text
    table.index.name = "dataset"
    return table


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _finish(plt, figure, axes, path: Path, columns: int) -> str:
    """The score axis, the first panel's legend below every panel, the PNG written."""
    from spot.report import save_figure

    axes[0][0].set_ylabel("normalised score")
    handles, names = axes[0][0].get_legend_handles_labels()
    figure.legend(handles, names, loc="outside lower center",
                  ncol=min(columns, len(names)), fontsize=7)
    save_figure(figure, path)
    plt.close(figure)
    return path.name


def knob_figure(spec: Spec, summary: pd.DataFrame, frame: pd.DataFrame, path: Path) -> str:
    """One panel per algorithm: the score against its knob, a line per dataset; the paper's
    values dashed; a knob value with no score (diverged, failed) a cross on the floor."""
    plt = _plt()
    groups = knob_groups(spec)
    figure, axes = plt.subplots(1, len(groups), figsize=(max(6.0, 3.2 * len(groups)), 3.2),
                                dpi=120, layout="constrained", squeeze=False)
    colours = dict(zip(spec.datasets, plt.cm.tab10.colors, strict=False))
    for axis, (algo, knob, members) in zip(axes[0], groups, strict=True):
        x = [value for _, value in members]
        for dataset in spec.datasets:
            rows = summary[summary["dataset"] == dataset].set_index("method")
            means = [rows["mean"].get(m.key, np.nan) for m, _ in members]
            axis.plot(x, means, "o-", color=colours[dataset], label=dataset, markersize=4)
            papers = [rows["paper_mean"].get(m.key, np.nan) for m, _ in members]
            if not np.all(np.isnan(papers)):
                axis.plot(x, papers, "s--", color=colours[dataset], alpha=0.5, markersize=3)
            lost = [v for (m, v), mean in zip(members, means, strict=True) if np.isnan(mean)
                    and (frame[(frame["method"] == m.key) & (frame["dataset"] == dataset)]
                         ["status"].isin(["diverged", "failed"]).any())]
            axis.plot(lost, [0] * len(lost), "x", color=colours[dataset], markersize=7)
        axis.set_title(algo if knob is None else f"{algo}: {knob}", fontsize=9)
        axis.set_xlabel(knob or "variant", fontsize=8)
        if knob is None:
            axis.set_xticks(x, [m.label for m, _ in members], fontsize=7, rotation=30)
    return _finish(plt, figure, axes, path, columns=6)


def support_figure(spec: Spec, frame: pd.DataFrame, path: Path) -> str | None:
    """One panel per dataset: the score against the measured log-density, a marker per
    algorithm, its knob values joined in order; the data's level a dashed line."""
    if "log_density" not in frame or frame["log_density"].notna().sum() == 0:
        return None
    plt = _plt()
    datasets = [d for d in spec.datasets
                if frame.loc[frame["dataset"] == d, "log_density"].notna().any()]
    figure, axes = plt.subplots(1, len(datasets), figsize=(max(6.0, 3.4 * len(datasets)), 3.4),
                                dpi=120, layout="constrained", squeeze=False)
    markers = "os^Dv<>P*"
    for axis, dataset in zip(axes[0], datasets, strict=True):
        rows = frame[(frame["dataset"] == dataset) & frame["log_density"].notna()
                     & frame["score"].notna()]
        for i, (algo, _, members) in enumerate(knob_groups(spec)):
            points = []
            for method, _ in members:
                cell = rows[rows["method"] == method.key]
                if len(cell):
                    points.append((cell["log_density"].mean(), cell["score"].mean()))
            if points:
                xs, ys = zip(*points, strict=True)
                axis.plot(xs, ys, marker=markers[i % len(markers)], label=algo, linewidth=0.8)
        data = frame.loc[frame["dataset"] == dataset, "data_log_density"].dropna()
        if len(data):
            axis.axvline(data.iloc[0], color="grey", linestyle="--", linewidth=0.8,
                         label="the data's actions")
        axis.set_title(dataset, fontsize=9)
        axis.set_xlabel("log-density of the policy's actions (nats)", fontsize=8)
    return _finish(plt, figure, axes, path, columns=4)
