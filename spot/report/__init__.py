"""Reports are pure: run directories + the paper's numbers -> Markdown, PNG and PDF.

`build_report` never trains: it reads each cell's ``result.json`` (or ``failed.json``), puts the
reproduction beside the paper value (with the difference, where the profile trains each row on
its own dataset), and states the profile, seeds, steps, data source, machine, commit and dates
the runs themselves recorded.
"""
from __future__ import annotations

import functools
import io
from pathlib import Path

import jinja2
import numpy as np
import pandas as pd

from spot.paths import REPRODUCTIONS
from spot.runs import RunDir, atomic_write_bytes, atomic_write_text
from spot.spec import Spec, paper_rows, read_paper_table
from spot.sweep import expand

TEMPLATES = jinja2.Environment(
    loader=jinja2.FileSystemLoader(Path(__file__).parent / "templates"),
    keep_trailing_newline=True, autoescape=False)


def _distinct_runs(frame: pd.DataFrame) -> pd.DataFrame:
    """The cells with each trained seed once: two methods of a spec can name the same run (a
    method's ``per_dataset`` config that leaves a row at another method's settings)."""
    if "run_dir" not in frame:
        return frame
    trained = frame["run_dir"].notna()
    return pd.concat([frame[~trained],
                      frame[trained].drop_duplicates(["run_dir", "member"])])


def collect(spec: Spec, profile_name: str, members: int | None = None) -> pd.DataFrame:
    """One row per cell: method, dataset, seed, status, score, and what the run recorded.
    ``members`` is the packing of seeds into runs the grid was trained with, if not the
    profile's."""
    from spot.data.zoo import read_manifest

    zoo_stats = read_manifest().get("datasets", {})
    support = None
    if spec.support:
        from spot.support import read_support, settings_for

        support = settings_for(spec.support, spec.profile(profile_name))
    rows = []
    for cell in expand(spec, spec.profile(profile_name), members):
        zoo_entry = _zoo_entry(cell.config, zoo_stats)
        row = {"method": cell.method.key, "dataset": cell.dataset, "seed": cell.seed,
               "member": cell.member, "status": cell.status, "score": np.nan,
               "reason": cell.skipped,
               "behavior_score": zoo_entry.get("normalized_score"),
               "zoo_checksum": zoo_entry.get("checksum"),
               "zoo_behavior": zoo_entry.get("normalized_score"),
               "behavior_steps": (cell.config or {}).get("agent", {}).get("behavior_steps")}
        if cell.run_dir is not None and not cell.skipped:
            row["run_dir"] = str(cell.run_dir)
            run = RunDir(cell.run_dir)
            result = run.result()
            if result is not None:
                member = result["members"][cell.member]
                healthy = not member["diverged"] and member["final_score"] is not None
                row |= {"score": member["final_score"] if healthy else np.nan,
                        "data_source": result["data_source"], "env": _env(result),
                        "data_checksum": result.get("data_checksum"),
                        "behavior_score": result.get("behavior_score",
                                                     row["behavior_score"]),
                        "last10": member["last10_score"] if member.get("last10_score")
                        is not None else np.nan,
                        "commit": _commits(result), "finished_at": result.get("finished_at"),
                        "processor": _machines(result)}
                if member["diverged"]:
                    row["reason"] = f"diverged at step {member['diverged_at']:,}"
                elif support is not None and (
                        measured := read_support(cell.run_dir, support)) is not None:
                    row |= {"log_density": measured["members"][cell.member]["log_density"],
                            "data_log_density": measured["data_log_density"]}
            elif (reason := run.failure()) is not None:
                row["reason"] = reason
            elif run.training_now():  # not interrupted: a process here trains it now
                row["status"] = "training"
                row["reason"] = _progress(cell.run_dir, cell.config, cell.member, "training now")
            else:
                row["reason"] = _progress(cell.run_dir, cell.config, cell.member)
        rows.append(row)
    return pd.DataFrame(rows)


def _commits(result: dict) -> str | None:
    """The code a run was trained with: each sitting's commit (a run resumed across sittings
    may span several), else the commit that finished it."""
    commits = [s["commit"] for s in result.get("segments", []) if s.get("commit")]
    commits = list(dict.fromkeys(commits + [result.get("commit")]))
    return " + ".join(c for c in commits if c) or None


def _env(result: dict) -> str:
    """The environment a run was evaluated on, with the model file if not the env's own."""
    env = result.get("env") or "not recorded"
    model = result.get("env_model")
    return f"{env} ({model}: D4RL's v2 model)" if model else env


def _machines(result: dict) -> str:
    """The machines a run trained on: each sitting's (a run resumed on another machine has
    several), then the one that finished it."""
    lines = [_machine_line(s) for s in result.get("segments", [])]
    lines = list(dict.fromkeys(lines + [_machine_line(result.get("machine", {}))]))
    return " + ".join(line for line in lines if line)


def _zoo_entry(config: dict | None, zoo_stats: dict) -> dict:
    """The manifest's entry of a run's dataset, if it is a full-size zoo dataset: its
    behaviour level shows in rows whose runs have not finished yet (a finished run's result
    records its data's own), its checksum tells a run on another file."""
    from spot.data.zoo import FULL_SIZE

    train = (config or {}).get("train", {})
    if "dataset" not in train or train.get("dataset_size") not in (None, FULL_SIZE):
        return {}
    return zoo_stats.get(train["dataset"], {})


def _other_data(frame: pd.DataFrame) -> list[str]:
    """Finished runs that trained on another file than the zoo manifest's of their dataset
    (one regenerated since, by another run of its recipe), or, for other data, rows whose
    runs trained on different files of the same name. A run from before runs recorded their
    data's checksum is checked by its data's behaviour level, which the same file gives to
    the last digit."""
    if "data_source" not in frame:
        return []
    if "data_checksum" not in frame:
        frame = frame.assign(data_checksum=None)
    lines = []
    for dataset, rows in frame.groupby("dataset", sort=False):
        recorded = rows.dropna(subset=["data_checksum"])
        expected = rows["zoo_checksum"].dropna()
        if len(expected):
            lines += [f"{r.method} on {dataset}, seed {r.seed}: trained on another file of "
                      f"this name (checksum {r.data_checksum[:12]}, the zoo manifest's is "
                      f"{expected.iloc[0][:12]}); delete {r.run_dir} and rerun to train on "
                      f"the current file" for r in recorded.itertuples()
                      if r.data_checksum != expected.iloc[0]]
            legacy = rows[rows["data_checksum"].isna() & rows["data_source"].notna()
                          & rows["behavior_score"].notna() & rows["zoo_behavior"].notna()]
            lines += [f"{r.method} on {dataset}, seed {r.seed}: trained on another file of "
                      f"this name (its data's behaviour level {r.behavior_score:.2f}, the "
                      f"zoo manifest's file's {r.zoo_behavior:.2f}); delete {r.run_dir} and "
                      f"rerun to train on the current file" for r in legacy.itertuples()
                      if not np.isclose(r.behavior_score, r.zoo_behavior, rtol=1e-9)]
        elif recorded["data_checksum"].nunique() > 1:
            lines.append(f"{dataset}: its runs trained on "
                         f"{recorded['data_checksum'].nunique()} different files of this name "
                         f"(checksums " + ", ".join(
                             c[:12] for c in recorded["data_checksum"].unique()) + ")")
    return lines


def evaluation_scores(run_dir: Path, member: int | None = None) -> pd.Series | None:
    """A run's evaluation scores by gradient step, from its metrics.csv: one member's, or the
    mean over its members; None when it has no evaluation yet."""
    metrics_path = RunDir(run_dir).metrics_path
    if not metrics_path.is_file():
        return None
    stat = metrics_path.stat()
    evaluations = _evaluations(str(metrics_path), stat.st_mtime_ns, stat.st_size)
    if member is not None:
        evaluations = evaluations[evaluations["member"] == member]
    if evaluations.empty:
        return None
    return evaluations.groupby("step")["eval_score"].mean()


@functools.lru_cache(maxsize=256)
def _evaluations(path: str, mtime_ns: int, size: int) -> pd.DataFrame:
    """The evaluation rows of one metrics.csv (read once per version of the file: the
    report's progress notes and its curves both need them)."""
    frame = pd.read_csv(path, float_precision="round_trip")
    if "eval_score" not in frame:
        return pd.DataFrame(columns=["step", "member", "eval_score"])
    return frame.dropna(subset=["eval_score"])[["step", "member", "eval_score"]]


def _progress(run_dir: Path, config: dict, member: int = 0,
              state: str = "unfinished") -> str | None:
    """An unfinished run's last evaluation (never counted as a score), after ``state``."""
    last = evaluation_scores(run_dir, member)
    if last is None:
        return None if state == "unfinished" else state
    return (f"{state}: step {int(last.index[-1]):,} of {config['train']['steps']:,}, "
            f"last evaluation {last.iloc[-1]:.1f}")


def _machine_line(machine: dict) -> str:
    from spot.machine import cpu_label

    threads = machine.get("threads")
    parts = [machine.get("platform"), cpu_label(machine),
             f"{threads} thread{'' if threads == 1 else 's'}",
             f"torch {machine.get('torch')}", machine.get("cuda")]
    return ", ".join(str(p) for p in parts if p and p != "None threads")


def paper_scores(spec: Spec) -> pd.DataFrame:
    """The paper's mean and std per (dataset row, method key); empty without a paper file."""
    if not spec.paper.get("file"):
        return pd.DataFrame(columns=["dataset", "method", "paper_mean", "paper_std"])
    table = read_paper_table(REPRODUCTIONS / spec.paper["file"])
    suffix = spec.paper.get("suffix", "")
    rows = []
    for method in spec.methods:
        if isinstance(method.paper, str):  # wide: <paper>_mean and <paper>_std columns
            lines, mean, std = table, f"{method.paper}_mean", f"{method.paper}_std"
        elif method.paper:  # long: the rows whose key columns hold the method's values
            lines, mean, std = table[paper_rows(table, method.paper)], "score_mean", "score_std"
        else:
            continue
        for _, line in lines.iterrows():
            rows.append({"dataset": line["dataset"].removesuffix(suffix), "method": method.key,
                         "paper_mean": line[mean], "paper_std": line.get(std, np.nan)})
    return pd.DataFrame(rows, columns=["dataset", "method", "paper_mean", "paper_std"])


def summarize(spec: Spec, frame: pd.DataFrame, compare: bool = True) -> pd.DataFrame:
    """Mean, std and seed count per (dataset, method), merged with the paper's numbers, and
    the difference from them where ``compare`` (the runs trained on each row's own data)."""
    finished = frame[frame["status"].isin(["finished", "diverged"])]
    stats = (finished.groupby(["dataset", "method"])["score"]
             .agg(mean="mean", std=lambda s: s.std(ddof=0), n="count").reset_index())
    cells = frame[["dataset", "method"]].drop_duplicates()
    merged = cells.merge(stats, how="left", on=["dataset", "method"])
    merged = merged.merge(paper_scores(spec), how="left", on=["dataset", "method"])
    merged["difference"] = merged["mean"] - merged["paper_mean"] if compare else np.nan
    return merged


def _cell_text(row: pd.Series, frame: pd.DataFrame) -> str:
    subset = frame[(frame["dataset"] == row["dataset"]) & (frame["method"] == row["method"])]
    if pd.isna(row["mean"]):
        reasons = sorted({r for r in subset["reason"].dropna()})
        status = sorted(set(subset["status"]))
        text = "; ".join(reasons) if reasons else ", ".join(status)
    else:
        text = (f"{row['mean']:.1f} ± {row['std']:.1f}" if row["n"] > 1
                else f"{row['mean']:.1f}" + (" (1 seed)" if len(subset) == 1 else ""))
        if row["n"] < len(subset):
            diverged = int((subset["status"] == "diverged").sum())
            text += (f" ({int(row['n'])}/{len(subset)} seeds"
                     + (f"; {diverged} diverged" if diverged else "") + ")")
    if not pd.isna(row.get("paper_mean")):
        paper = f"paper {row['paper_mean']:.1f}"
        if not pd.isna(row["difference"]):
            paper += f", Δ {row['difference']:+.1f}"
        text += f"<br>{paper}"
    return text


def late_table(spec: Spec, frame: pd.DataFrame) -> pd.DataFrame:
    """Each finished run scored by the mean of its last 10 evaluations, mean ± std over seeds:
    the same runs as the score table, less at the mercy of one evaluation."""
    labels = {m.key: m.label for m in spec.methods}
    table = pd.DataFrame(index=spec.datasets, columns=[labels[m.key] for m in spec.methods])
    finished = frame[frame["status"].isin(["finished", "diverged"])]
    if "last10" in finished:
        for (dataset, method), runs in finished.groupby(["dataset", "method"]):
            # As in the score table, a diverged run is not scored (its last evaluations
            # before the divergence are not its result); it is counted.
            values = runs.loc[runs["status"] == "finished", "last10"].dropna()
            diverged = int((runs["status"] == "diverged").sum())
            if len(values):
                spread = f" ± {values.std(ddof=0):.1f}" if len(values) > 1 else ""
                table.loc[dataset, labels[method]] = (
                    f"{values.mean():.1f}{spread} ({len(values)} "
                    f"seed{'' if len(values) == 1 else 's'}"
                    f"{f', {diverged} diverged' if diverged else ''})")
            elif diverged:
                table.loc[dataset, labels[method]] = (
                    f"diverged ({diverged} seed{'' if diverged == 1 else 's'})")
    table.index.name = "dataset"
    return table.dropna(how="all").fillna("—")


def score_table(spec: Spec, frame: pd.DataFrame, summary: pd.DataFrame,
                compare: bool = True) -> pd.DataFrame:
    """Datasets as rows, methods as columns, plus the data's own behaviour score; a total per
    method, beside the paper's on the same rows where ``compare``."""
    labels = {m.key: m.label for m in spec.methods}
    table = pd.DataFrame(index=spec.datasets, columns=[labels[m.key] for m in spec.methods])
    for _, row in summary.iterrows():
        table.loc[row["dataset"], labels[row["method"]]] = _cell_text(row, frame)
    behavior = frame.groupby("dataset")["behavior_score"].first() if (
        "behavior_score" in frame) else pd.Series(dtype=float)
    table.insert(0, "data (behaviour)", [f"{behavior.get(d):.1f}" if pd.notna(
        behavior.get(d, np.nan)) else "—" for d in spec.datasets])
    totals = {}
    for method in spec.methods:
        rows = summary[summary["method"] == method.key]
        done = rows.dropna(subset=["mean"])
        if len(done):
            paper = done["paper_mean"].sum(min_count=1)
            totals[labels[method.key]] = (f"{done['mean'].sum():.1f} over {len(done)} "
                                          f"row{'' if len(done) == 1 else 's'}"
                                          + (f"<br>paper {paper:.1f} on the same rows"
                                             if pd.notna(paper) and compare else ""))
    if totals and len(spec.datasets) > 1:
        table.loc["total"] = {"data (behaviour)": ""} | totals
    table.index.name = "dataset"
    return table.fillna("—")


def save_figure(figure, path: Path) -> None:
    """The figure as a PNG at ``path``, written atomically: a build killed meanwhile leaves the
    previous file or none, never part of one."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", metadata={"Software": None})
    atomic_write_bytes(path, buffer.getvalue())


def bar_figure(spec: Spec, summary: pd.DataFrame, path: Path) -> str:
    """Grouped bars per dataset: reproduction mean ± std, the paper's mean as a black tick."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def rows_with(column: str) -> list[str]:
        return [d for d in spec.datasets
                if summary.loc[summary["dataset"] == d, column].notna().any()]

    # The rows the reproduction has scores for (the paper's alone before any has one).
    datasets = rows_with("mean") or rows_with("paper_mean")
    width = 0.8 / len(spec.methods)
    figure, axis = plt.subplots(figsize=(max(6.0, 1.3 * len(datasets)), 3.8), dpi=120,
                                layout="constrained")
    paper_label = "paper" if summary["paper_mean"].notna().any() else None
    x = np.arange(len(datasets))
    missing_label = "no score (diverged, failed, not run or not run yet)"
    for i, method in enumerate(spec.methods):
        rows = summary[summary["method"] == method.key].set_index("dataset").reindex(datasets)
        offset = x - 0.4 + width * (i + 0.5)
        scored = rows["mean"].notna().to_numpy()
        axis.bar(offset[scored], rows["mean"][scored], width, yerr=rows["std"][scored].fillna(0),
                 label=method.label, capsize=2, color=f"C{i}")
        if (~scored).any():  # a missing bar is marked, never drawn as a score of 0
            axis.scatter(offset[~scored], np.zeros((~scored).sum()), marker="x", s=18,
                         color=f"C{i}", zorder=3, label=missing_label)
            missing_label = None
        axis.scatter(offset, rows["paper_mean"], marker="_", color="black", s=120, zorder=3,
                     label=paper_label)
        paper_label = None
    axis.set_xticks(x, [d.replace("-", "\n", 1) for d in datasets], fontsize=7)
    axis.set_ylabel("normalised score")
    handles, labels = axis.get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside upper center", ncol=min(len(labels), 4),
                  fontsize=7, frameon=False)
    axis.grid(axis="y", alpha=0.3)
    save_figure(figure, path)
    plt.close(figure)
    return path.name


def curve_figure(spec: Spec, frame: pd.DataFrame, path: Path) -> str | None:
    """Evaluation score against gradient step, one panel per dataset: each method's mean over
    its seeds (unfinished runs included, as far as they got) with the band between its seeds,
    and the data's behaviour level dashed. Colours match the bar figure's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = []
    for row in frame.itertuples():
        run_dir = getattr(row, "run_dir", None)  # NaN for cells that have none
        score = (evaluation_scores(Path(run_dir), row.member) if isinstance(run_dir, str)
                 else None)
        if score is None:
            continue
        curves.append(pd.DataFrame({"dataset": row.dataset, "method": row.method,
                                    "seed": row.seed, "step": score.index, "score": score}))
    if not curves:
        return None
    data = pd.concat(curves, ignore_index=True)
    datasets = [d for d in spec.datasets if d in set(data["dataset"])]
    columns = min(3, len(datasets))
    rows = -(-len(datasets) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 1.0 + 2.6 * rows),
                                dpi=110, squeeze=False, layout="constrained")
    for axis, dataset in zip(axes.flat, datasets, strict=False):
        for i, method in enumerate(spec.methods):
            runs = data[(data["dataset"] == dataset) & (data["method"] == method.key)]
            if runs.empty:
                continue
            stats = runs.groupby("step")["score"].agg(["mean", "min", "max"])
            axis.plot(stats.index, stats["mean"], color=f"C{i}", lw=1.2, label=method.label)
            axis.fill_between(stats.index, stats["min"], stats["max"], color=f"C{i}", alpha=0.2)
        behavior = (frame.loc[frame["dataset"] == dataset, "behavior_score"].dropna()
                    if "behavior_score" in frame else pd.Series(dtype=float))
        if len(behavior):
            axis.axhline(float(behavior.iloc[0]), color="grey", ls="--", lw=1,
                         label="data (behaviour)")
        axis.set_title(dataset, fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    for axis in axes.flat[len(datasets):]:
        axis.axis("off")
    handles = {}
    for axis in axes.flat:
        for handle, label in zip(*axis.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    figure.legend(handles.values(), handles.keys(), loc="outside upper center",
                  ncol=min(len(handles), 6), fontsize=7, frameon=False)
    figure.supxlabel("gradient step", fontsize=8)
    figure.supylabel("normalised score", fontsize=8)
    save_figure(figure, path)
    plt.close(figure)
    return path.name


def _behavior_steps(frame: pd.DataFrame) -> str | None:
    """The behaviour models' training steps, for the report's header (None: no method has
    one)."""
    steps = sorted({int(v) for v in frame.get("behavior_steps", pd.Series()).dropna()})
    return f"{', '.join(f'{s:,}' for s in steps)} per model" if steps else None


def _joined(values) -> str:
    values = sorted({str(v) for v in values if isinstance(v, str) and v})
    return "; ".join(values) if values else "none finished yet"


def build_report(spec: Spec, profile_name: str, out_root: Path = Path("reports"),
                 members: int | None = None) -> Path:
    """Write ``report.md``, the figure PNG and ``report.pdf`` for a spec and profile (its seeds
    packed ``members`` to a run, if not as the profile says)."""
    profile = spec.profile(profile_name)
    spec = spec.for_profile(profile)  # the rows this profile runs
    members = profile.members if members is None else members
    frame = collect(spec, profile_name, members)
    # A profile whose data pattern has no {level} (smoke: random data for every row) trains
    # no row on its own dataset: the paper's value is shown, a difference would mean nothing.
    own_data = profile.trains_rows_on_their_own_data()
    compared = bool(spec.paper.get("file"))  # paper values (a spec may give its seeds only)
    summary = summarize(spec, frame, compare=own_data)
    out = out_root / spec.name / profile_name
    out.mkdir(parents=True, exist_ok=True)
    table = score_table(spec, frame, summary, compare=own_data)
    late = late_table(spec, frame)
    from spot.report.constraint import knob_figure

    figure = (bar_figure(spec, summary, out / "figure.png") if spec.figure == "bars" else
              knob_figure(spec, summary, frame, out / "figure.png")
              if spec.figure == "constraint" else None)
    support = _support_context(spec, profile, frame, out)
    curves = curve_figure(spec, frame, out / "curves.png")
    across = _across_rows(spec, frame, out)
    distinct = _distinct_runs(frame)
    skipped = distinct["status"] == "skipped"
    counts = [f"{n} {status}"
              for status, n in sorted(distinct.loc[~skipped, "status"].value_counts().items())]
    counts += [f"{n} {reason}"  # a cell that cannot run says why, not just "skipped"
               for reason, n in sorted(distinct.loc[skipped, "reason"].value_counts().items())]
    problems = [f"{r.method} on {r.dataset}, seed {r.seed}: {r.status}"
                + (f" ({r.reason})" if isinstance(r.reason, str) else "")
                for r in frame.itertuples() if r.status not in ("finished", "skipped")]
    finished = frame.get("finished_at", pd.Series(dtype=str)).dropna()
    context = {
        "name": spec.name, "title": spec.title, "description": spec.description.strip(),
        "profile": profile,
        "seeds": f"{', '.join(map(str, profile.seeds))} ({len(profile.seeds)}"
                 + (f"; the paper used {spec.paper['seeds']}" if "seeds" in spec.paper
                    else "")
                 + (f"; trained {members} to a run on the member axis" if members > 1
                    else "") + ")",
        "cell_note": "Each cell: the reproduction's D4RL-normalised score at the last "
                     "evaluation, mean ± std over seeds (the population std, ddof 0: for two "
                     "seeds, half their gap). A run whose mean Q estimate passed "
                     "its divergence threshold is stopped there and marked diverged, not "
                     "scored: a cell's mean is over the seeds that did not diverge and says "
                     "how many did"
                     + (("; below it the paper's value and the difference (reproduction − "
                         "paper)." if own_data else
                         f"; below it the paper's value, for reference only: this profile "
                         f"trains every row on `{profile.data}` data, not the row's own "
                         f"dataset, so no difference is given.") if compared else "."),
        "behavior_steps": _behavior_steps(frame),
        "data_sources": _joined(frame.get("data_source", [])) + f" (`{profile.data}`"
        + (f", {profile.size:,} rows" if profile.size else "") + ")",
        "environments": _joined(frame.get("env", [])),
        "counts": "; ".join(counts),
        "machines": _joined(frame.get("processor", [])),
        "commits": _joined(frame.get("commit", [])),
        "finished": f"{finished.min()} to {finished.max()}" if len(finished) else "none yet",
        "data_note": ("Zoo data is generated locally on gymnasium v5 with D4RL's recipe: it is "
                      "not D4RL" + (", so differences from the paper mix the method and the "
                                    "data." if compared and own_data else ".")
                      if profile.data.startswith("zoo/") else ""),
        "table": table.to_markdown(), "figure": figure,
        "late_table": late.to_markdown() if len(late) else "",
        "late_note": f"The same finished runs, each scored by the mean of "
                     f"{profile.late_span()}, mean ± std over seeds: less at the mercy of one "
                     f"evaluation than the table above.",
        "figure_caption": (f"{spec.title}: reproduction (bars, ± std over seeds)"
                           + (" and paper (black ticks)" if compared else "")
                           if spec.figure == "bars" else
                           f"{spec.title}: each method's score (mean over seeds) against its "
                           "own knob, a line per dataset; the paper's values dashed, a knob "
                           "value whose runs diverged or failed a cross at 0")
                          + f", profile {profile.name}",
        "curves": curves,
        "curves_caption": "Evaluation score during training: mean over seeds (line), the "
                          "range of the seeds (band), the data's behaviour level (dashed)",
        **across, **support,
        "problems": problems, "other_data": _other_data(frame),
        "findings": [" ".join(line.split()) for line in spec.findings.get(profile.name, [])],
        "paper_file": spec.paper.get("file"),
        "command": f"spot report {spec.name} --profile {profile.name}"
                   + (f" --members {members}" if members != profile.members else ""),
    }
    markdown = TEMPLATES.get_template("report.md.j2").render(**context)
    atomic_write_text(out / "report.md", markdown)
    if not across["stats"]:
        (out / "aggregates.png").unlink(missing_ok=True)
    from spot.report.pdf import write_pdf

    figures = [(out / name, context[caption]) for name, caption in
               ((figure, "figure_caption"), (support.get("support_figure"), "support_caption"),
                (curves, "curves_caption")) if name]
    write_pdf(out / "report.pdf", context, table, figures, late)
    return out


def _support_context(spec: Spec, profile, frame: pd.DataFrame, out: Path) -> dict:
    """The measured constraint strength's table and figure (a spec with ``support``), as
    template context; an earlier build's figure removed once there is none."""
    from spot.report.constraint import SUPPORT_NOTE, support_figure, support_table
    from spot.support import settings_for

    path = out / "support.png"
    if not spec.support:
        path.unlink(missing_ok=True)
        return {}
    settings = settings_for(spec.support, profile)
    figure = support_figure(spec, frame, path)
    if figure is None:
        path.unlink(missing_ok=True)
    table = support_table(spec, frame)
    return {"support_note": SUPPORT_NOTE.format(states=settings.states,
                                                samples=settings.samples,
                                                steps=settings.behavior.steps),
            "support_table": table.to_markdown(), "support_frame": table,
            "support_figure": figure,
            "support_caption": "Score against the measured constraint strength: each method's "
                               "knob values joined in order (mean over seeds), the data's "
                               "own actions dashed; to the right is closer to the data"}


def _across_rows(spec: Spec, frame: pd.DataFrame, out: Path) -> dict:
    """The report's statistics across rows (spot.report.stats), as template context; the
    figure of the aggregates written beside the report (removed when there is none)."""
    from importlib.metadata import version

    from spot.report import stats

    result = stats.aggregate(frame, [(m.key, m.label) for m in spec.methods], spec.datasets)
    path = out / "aggregates.png"  # an earlier build's is removed once report.md no longer shows it
    if result.empty:
        return {"stats": None, "stats_left_out": result.left_out}
    seeds = f"{result.seeds} seed{'' if result.seeds == 1 else 's'}"
    return {
        "stats": True,
        "stats_note": f"Over the {len(result.rows)} row{'' if len(result.rows) == 1 else 's'} "
                      f"where every method's runs all finished ({seeds} each): the "
                      f"interquartile mean (IQM, the mean of the middle half of all runs' "
                      f"scores) and the mean of the rows' means, each with a 95% "
                      f"stratified-bootstrap confidence interval (runs resampled within each "
                      f"row, {stats.REPS:,} resamples, seed {stats.SEED}), computed with "
                      f"rliable {version('rliable')}. Rows left out (listed below) are those "
                      f"where some run diverged, failed or did not finish: leaving them out "
                      f"flatters the methods that diverge there.",
        "stats_table": stats.estimates_table(result).to_markdown(),
        "improvement_note": "Probability of improvement: the chance that a run of the row's "
                            "method scores higher than a run of the column's on the same row "
                            "(Mann-Whitney, ties a half), averaged over rows, with its 95% "
                            "interval.",
        "improvement_table": (stats.improvement_table(result).to_markdown()
                              if result.improvement is not None else ""),
        "stats_figure": stats.figure(result, path),
        "stats_caption": "IQM and mean with their 95% intervals (bars; the point in black), "
                         "and the performance profiles: the fraction of all runs scoring "
                         "above each threshold, with 95% bands",
        "stats_conclusion": stats.conclusion(result),
        "stats_left_out": result.left_out,
        "stats_tables": result, "out": out,
    }
