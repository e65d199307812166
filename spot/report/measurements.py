"""Reports of measurement specs (`spot.measure`): the measurement files and the paper's CSV in,
Markdown, PNG and PDF out; nothing is measured here.

Figure 3 (``inference``): each method's full-trajectory time, mean and std over the
trajectories, with the policy's own share of it. Table 9 (``train_time``): gradient-step rates,
the minutes of 1M steps, behaviour-model pre-training apart, each as a ratio to SPOT's beside
the paper's TITAN V minutes and ratios; bf16 beside fp32 where it was measured.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from spot.errors import SpotError
from spot.measure import (
    REFERENCE,
    MeasurementSpec,
    machine_of,
    measurement_dir,
    measurement_path,
    paper_table,
    read_measurement,
)
from spot.report import TEMPLATES, save_figure
from spot.runs import atomic_write_text

BEHAVIOR_NOTES = {"joint": "its VAE trains inside each step", None: "none"}


def report_dir(spec: MeasurementSpec, profile: str, device: str,
               out_root: Path = Path("reports")) -> Path:
    return out_root / spec.name / (profile if device == "cpu" else
                                   f"{profile}-{device.replace(':', '')}")


def collect(spec: MeasurementSpec, profile_name: str, device: str) -> dict:
    """(method key, precision) -> its measurement record, for those measured."""
    profile = spec.profile(profile_name)
    precisions = ["fp32"] if spec.kind == "inference" else profile.precisions
    found = {}
    for precision in precisions:
        for method in spec.methods:
            record = read_measurement(measurement_path(spec, method, profile, precision,
                                                       device))
            if record is not None:
                found[method.key, precision] = record
    return found


def _mean_std(values: list[float], scale: float = 1.0, digits: int = 3) -> str:
    values = np.asarray(values) * scale
    return f"{values.mean():.{digits}f} ± {values.std():.{digits}f}"


def _ratio(value: float | None, reference: float | None) -> str:
    return f"{value / reference:.2f}" if value and reference else "—"


def inference_table(spec: MeasurementSpec, found: dict) -> pd.DataFrame:
    reference = found.get((REFERENCE, "fp32"))
    reference_s = np.mean(reference["trajectory_s"]) if reference else None
    rows = {}
    for method in spec.methods:
        record = found.get((method.key, "fp32"))
        if record is None:
            rows[method.label] = {"trajectory (s)": "not measured"}
            continue
        total, policy = np.asarray(record["trajectory_s"]), np.asarray(record["policy_s"])
        steps = np.asarray(record["trajectory_steps"])
        rows[method.label] = {
            "trajectory (s)": _mean_std(total),
            "policy alone (s)": _mean_std(policy),
            "per action (ms)": f"{(policy / steps).mean() * 1e3:.3f}",
            "simulator and loop (s)": _mean_std(total - policy),
            "policy share": f"{(policy / total).mean():.0%}",
            f"trajectory × {REFERENCE.upper()}": _ratio(total.mean(), reference_s),
        }
    table = pd.DataFrame.from_dict(rows, orient="index").fillna("")
    table.index.name = "method"
    return table


def inference_figure(spec: MeasurementSpec, found: dict, path: Path) -> str | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measured = [(m.label, found[m.key, "fp32"]) for m in spec.methods
                if (m.key, "fp32") in found]
    if not measured:
        return None
    labels = [label for label, _ in measured]
    totals = [np.asarray(r["trajectory_s"]) for _, r in measured]
    policies = [np.asarray(r["policy_s"]) for _, r in measured]
    figure, axis = plt.subplots(figsize=(7, 0.5 * len(labels) + 1.5))
    y = np.arange(len(labels))
    axis.barh(y, [t.mean() for t in totals], xerr=[t.std() for t in totals], color="#9ecae1",
              label="whole trajectory (simulator included)", capsize=3)
    axis.barh(y, [p.mean() for p in policies], height=0.4, color="#08519c",
              label="policy alone")
    axis.set_yticks(y, labels)
    axis.invert_yaxis()
    axis.set_xlabel(f"seconds per {measured[0][1]['trajectory_steps'][0]}-step {spec.env} "
                    "trajectory (mean ± std)")
    axis.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    save_figure(figure, path)
    plt.close(figure)
    return path.name


def _paper_minutes(spec: MeasurementSpec) -> dict:
    if "file" not in spec.paper:
        return {}
    table = paper_table(spec)
    return dict(zip(table["method"], zip(table["train_time_1m_steps_minutes"],
                                         table["hardware"], strict=True), strict=True))


def train_time_table(spec: MeasurementSpec, found: dict) -> pd.DataFrame:
    paper = _paper_minutes(spec)
    by_key = {m.key: m for m in spec.methods}
    reference = found.get((REFERENCE, "fp32"))
    reference_paper = paper.get(by_key[REFERENCE].paper, (None,))[0] if (
        REFERENCE in by_key) else None
    rows = {}
    for method in spec.methods:
        record = found.get((method.key, "fp32"))
        row = {}
        if record is None:
            row["steps/s"] = "not measured"
        else:
            row |= {"steps/s": f"{record['it_per_s']:.1f}",
                    "1M steps (min)": f"{record['minutes_1m']:,.0f}",
                    f"× {REFERENCE.upper()}": _ratio(record["minutes_1m"],
                                                     reference and reference["minutes_1m"]),
                    "behaviour pre-training (min)": (
                        f"{record['behavior_minutes']:,.0f} ({record['behavior_fit_steps']:,} "
                        f"steps at {record['behavior_it_per_s']:.0f}/s)"
                        if "behavior_minutes" in record else
                        BEHAVIOR_NOTES[record.get("behavior")])}
        minutes = paper.get(method.paper, (None,))[0]
        row |= {"paper (min)": f"{minutes:,.0f}" if minutes else "—",
                f"paper × {REFERENCE.upper()}": _ratio(minutes, reference_paper)}
        bf16 = found.get((method.key, "bf16"))
        if any(precision == "bf16" for _, precision in found):
            row |= {"bf16 steps/s": f"{bf16['it_per_s']:.1f}" if bf16 else "not measured",
                    "bf16 speed-up": _ratio(bf16 and bf16["it_per_s"],
                                            record and record["it_per_s"])}
        rows[method.label] = row
    table = pd.DataFrame.from_dict(rows, orient="index").fillna("")
    table.index.name = "method"
    return table


def train_time_figure(spec: MeasurementSpec, found: dict, path: Path) -> str | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reference = found.get((REFERENCE, "fp32"))
    if reference is None:
        return None
    paper = _paper_minutes(spec)
    by_key = {m.key: m for m in spec.methods}
    reference_paper = paper.get(by_key[REFERENCE].paper, (None,))[0]
    labels, ours, theirs = [], [], []
    for method in spec.methods:
        record = found.get((method.key, "fp32"))
        if record is None:
            continue
        labels.append(method.label)
        ours.append(record["minutes_1m"] / reference["minutes_1m"])
        minutes = paper.get(method.paper, (None,))[0]
        theirs.append(minutes / reference_paper if minutes and reference_paper else np.nan)
    figure, axis = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(labels))
    axis.bar(x - 0.2, ours, 0.4, label="reproduction (this machine)", color="#3182bd")
    hardware = _joined(h for _, h in paper.values())
    axis.bar(x + 0.2, theirs, 0.4, label=f"paper ({hardware})", color="#bdbdbd")
    axis.axhline(1.0, color="black", linewidth=0.8)
    axis.set_xticks(x, labels)
    axis.set_ylabel(f"time of 1M steps / {REFERENCE.upper()}'s")
    axis.legend(fontsize=8)
    figure.tight_layout()
    save_figure(figure, path)
    plt.close(figure)
    return path.name


def _joined(values) -> str:
    values = sorted({str(v) for v in values if v is not None})
    return "; ".join(values) if values else "—"


def provenance(spec: MeasurementSpec, profile_name: str, device: str,
               found: dict) -> list[tuple[str, str]]:
    profile = spec.profile(profile_name)
    records = list(found.values())
    if spec.kind == "inference":
        protocol = (f"{profile.trajectories} trajectories per method after {profile.warmup} "
                    "warm-up actions, one at a time")
    else:
        protocol = (f"{profile.steps:,} gradient steps per method (after {profile.warmup} "
                    f"warm-up steps) on synthetic data of {spec.env}'s shapes, 1M rows; "
                    f"{profile.behavior_steps:,} steps of each behaviour-model fit")
    loads = [r["load_before"] for r in records]
    machines = {machine_of(r) for r in records}
    mixed = ([("**warning**", f"**these measurements come from {len(machines)} machines or "
                              "setups (CPU, GPU, threads or torch differ): ratios across them "
                              f"mean little; `spot reproduce {spec.name}` on one machine "
                              "measures them all again there**")]
             if len(machines) > 1 else [])
    return mixed + [
        ("profile", f"{profile.name}: {profile.description}"),
        ("measured", protocol),
        ("environment", spec.env),
        ("device", f"{device}" + (f" ({_joined(r['cuda'] for r in records)})"
                                  if device.startswith("cuda") else "")),
        ("threads", _joined(r["threads"] for r in records)
         + f" (of {_joined(r['cores'] for r in records)} cores)"),
        ("machine", _joined(f"{r['processor']} ({r['cpu_capability']})" for r in records)),
        *([("bf16 hardware", _joined(r.get("bf16_hardware") or "none" for r in records))]
          if spec.kind == "train_time" else []),
        ("torch", _joined(r["torch"] for r in records)),
        ("commit", _joined(r["commit"] for r in records)),
        ("measured at", f"{min(r['measured_at'] for r in records)} to "
                        f"{max(r['measured_at'] for r in records)}" if records else "not yet"),
        ("load before", _load_line(loads, records)),
    ]


def _load_line(loads: list[float], records: list[dict]) -> str:
    """The load average the measurements began under, and a warning where other work ran: the
    measurement itself keeps up to its thread count busy (the 1-minute average trails, so the
    previous method's timing is in the next one's reading), and more than half a core above
    that is someone else's."""
    if not loads:
        return "—"
    line = f"1-minute load average {min(loads):.2f} to {max(loads):.2f} when each began"
    if any(r["load_before"] > r["threads"] + 0.5 for r in records):
        line += (" (**other work ran on the machine meanwhile: these times are not a quiet "
                 "machine's**)")
    return line


NOTES = {
    "inference": (
        "Each trajectory is timed whole: the policy's action (numpy state in, numpy action "
        "out, batch 1, as an environment loop calls it) and the simulator's step. The policy "
        "alone is the sum of the policy's calls within the same trajectories, on their own "
        "states. Mean ± std over the trajectories (population std). The weights are a fresh "
        "agent's: they do not change the time of an action. (HalfCheetah's episodes never end "
        "early; in an environment whose episodes can, trajectories differ in length and the "
        "per-action column is the one to compare.)"),
    "train_time": (
        "Steps/s: gradient steps of the trainer's own step function (a minibatch drawn on the "
        "device and the agent's update), one learner, evaluation not counted; 1M steps: "
        "extrapolated from that rate. A method that fits a behaviour model before its gradient "
        "steps (SPOT, PLAS, EMaQ) has that pre-training timed and extrapolated to its paper "
        "schedule apart, as a separate column: the ratios compare gradient steps only (whether "
        "the paper's minutes include the pre-training is not stated in what the suite draws "
        "on). BCQ's and BEAR's VAEs train inside their steps. The paper's minutes are on a "
        "TITAN V GPU: compare ratios, not minutes."),
}


def build_measurement_report(spec: MeasurementSpec, profile_name: str, device: str = "cpu",
                             out_root: Path = Path("reports")) -> Path:
    from spot.report.pdf import write_blocks_pdf

    found = collect(spec, profile_name, device)
    if not found:  # rather than overwrite a report with an empty one
        raise SpotError(f"no measurements of {spec.name}'s {profile_name} profile on {device} "
                        f"in {measurement_dir(spec, profile_name, device)}; `spot reproduce "
                        f"{spec.name} --profile {profile_name}` measures them")
    out = report_dir(spec, profile_name, device, out_root)
    out.mkdir(parents=True, exist_ok=True)
    if spec.kind == "inference":
        table = inference_table(spec, found)
        figure = inference_figure(spec, found, out / "figure.png")
        caption = (f"{spec.title}: mean time of a trajectory (light, ± std) and of the policy "
                   f"alone within it (dark), profile {profile_name}, {device}")
    else:
        table = train_time_table(spec, found)
        figure = train_time_figure(spec, found, out / "figure.png")
        caption = (f"{spec.title}: time of 1M gradient steps as a ratio to SPOT's, this "
                   f"machine ({device}) beside the paper's TITAN V, profile {profile_name}")
    if figure is None:
        (out / "figure.png").unlink(missing_ok=True)
    missing = [m.label for m in spec.methods if (m.key, "fp32") not in found]
    command = f"spot report {spec.name} --profile {profile_name}" + (
        f" --device {device}" if device != "cpu" else "")
    settings = [f"{m.label}: {', '.join(f'{k} = {v}' for k, v in m.config.items())}"
                for m in spec.methods if m.config]
    context = {"title": spec.title, "description": spec.description.strip(),
               "provenance": provenance(spec, profile_name, device, found),
               "note": NOTES[spec.kind], "figure": figure,
               # the cells are formatted already: tabulate would turn "0.70" back into 0.7
               "table": table.to_markdown(disable_numparse=True),
               "caption": caption, "missing": missing, "settings": settings,
               "command": command, "paper_file": spec.paper.get("file")}
    atomic_write_text(out / "report.md",
                      TEMPLATES.get_template("measurement.md.j2").render(**context))
    blocks = [NOTES[spec.kind], table]
    if figure:
        blocks.append((out / figure, caption))
    if settings:
        blocks += ["Settings that differ from each method's defaults: " + "; ".join(settings)]
    if missing:
        blocks += ["Not measured yet: " + ", ".join(missing)]
    blocks += [f"Built by `{command}` from the measurement files"
               + (f" and `reproductions/{context['paper_file']}`." if context["paper_file"]
                  else ".")]
    write_blocks_pdf(out / "report.pdf", spec.title, context["description"],
                     context["provenance"], blocks)
    return out
