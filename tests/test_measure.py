"""Measurement specs (Figure 3's inference time, Table 9's train time): spec checks, files
written as each method is measured, kept or measured again, and the reports built from them."""
from __future__ import annotations

import json

import pytest

from spot import measure
from spot.cli import main
from spot.errors import SpotError

TINY = {"hidden": [32, 32], "behavior_hidden": [32, 32]}
TRAIN_TIME = f"""
name: tinytime
kind: train_time
title: "Tiny train time"
env: hopper
methods:
  - {{key: td3_bc, algo: td3_bc, label: TD3+BC, paper: TD3+BC, config: {{hidden: [32, 32]}}}}
  - {{key: spot, algo: spot, label: SPOT, paper: SPOT, config: {json.dumps(TINY)}}}
paper:
  file: paper/table9_train_time.csv
profiles:
  smoke: {{steps: 5, warmup: 1, behavior_steps: 3, precisions: [fp32, bf16]}}
"""
INFERENCE = f"""
name: tinyact
kind: inference
title: "Tiny inference"
env: hopper
methods:
  - {{key: bcq, algo: bcq, label: "BCQ (N = 10)", config: {{hidden: [32, 32], eval_samples: 10,
      behavior_hidden: [32, 32]}}}}
  - {{key: spot, algo: spot, label: SPOT, config: {json.dumps(TINY)}}}
profiles:
  smoke: {{trajectories: 2, warmup: 1}}
"""


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _spec(workdir, text: str, name: str) -> str:
    path = workdir / f"{name}.yaml"
    path.write_text(text)
    return str(path)


def test_train_time_measures_each_method_keeps_its_files_and_reports_ratios(workdir,
                                                                            monkeypatch,
                                                                            capsys):
    monkeypatch.setattr(measure, "bf16_hardware", lambda device: "AVX512-BF16")
    path = _spec(workdir, TRAIN_TIME, "tinytime")
    assert main(["reproduce", path, "--profile", "smoke"]) == 0
    files = sorted((workdir / "runs" / "measurements" / "tinytime-smoke" / "cpu").glob("*.json"))
    assert [f.name.split("-")[:2] for f in files] == [
        ["spot", "bf16"], ["spot", "fp32"], ["td3_bc", "bf16"], ["td3_bc", "fp32"]]
    spot = json.loads(next(f for f in files if f.name.startswith("spot-fp32")).read_text())
    assert spot["behavior"] == "prefit" and spot["behavior_fit_steps"] == 100_000
    assert spot["minutes_1m"] == pytest.approx(1e6 / spot["it_per_s"] / 60)
    td3_bc = json.loads(next(f for f in files if f.name.startswith("td3_bc-fp32")).read_text())
    assert td3_bc["behavior"] is None and "behavior_minutes" not in td3_bc
    report = (workdir / "reports" / "tinytime" / "smoke" / "report.md").read_text()
    ratio = td3_bc["minutes_1m"] / spot["minutes_1m"]
    row = next(line for line in report.splitlines() if line.startswith("| TD3+BC"))
    assert f"{ratio:.2f}" in row and "118" in row and f"{118 / 205:.2f}" in row
    assert "bf16 speed-up" in report and "AVX512-BF16" in report
    assert (workdir / "reports" / "tinytime" / "smoke" / "report.pdf").stat().st_size > 1000

    # rerun: what this machine measured with these settings is kept ...
    capsys.readouterr()
    stamps = {f: f.stat().st_mtime_ns for f in files}
    assert main(["reproduce", path, "--profile", "smoke"]) == 0
    assert "measuring" not in capsys.readouterr().err
    assert {f: f.stat().st_mtime_ns for f in files} == stamps
    # ... a file from another machine is measured again, so one report is one machine's
    record = json.loads(files[1].read_text())
    files[1].write_text(json.dumps(record | {"processor": "another CPU"}))
    assert main(["reproduce", path, "--profile", "smoke", "--methods", "spot"]) == 0
    assert "measuring SPOT (fp32)" in capsys.readouterr().err
    assert json.loads(files[1].read_text())["processor"] == record["processor"]
    assert "**warning**" not in (workdir / "reports/tinytime/smoke/report.md").read_text()
    # a report of files from two machines (copied in, or a measurement cut short) says so
    files[3].write_text(json.dumps(json.loads(files[3].read_text()) | {"torch": "2.0.0"}))
    assert main(["report", path, "--profile", "smoke"]) == 0
    assert "come from 2 machines or setups" in (
        workdir / "reports/tinytime/smoke/report.md").read_text()


def test_a_report_with_nothing_measured_is_refused_not_written_empty(workdir, capsys):
    path = _spec(workdir, TRAIN_TIME, "tinytime")
    assert main(["report", path, "--profile", "smoke"]) == 2
    assert "no measurements of tinytime's smoke profile on cpu" in capsys.readouterr().err
    assert not (workdir / "reports").exists()
    assert main(["check-regression", "figure3"]) == 2
    assert "figure3 is a measurement spec (inference)" in capsys.readouterr().err


def test_a_killed_measurement_keeps_the_methods_measured_before_it(workdir, monkeypatch):
    from spot.spec import load_spec

    monkeypatch.setattr(measure, "bf16_hardware", lambda device: None)
    spec = load_spec(_spec(workdir, TRAIN_TIME, "tinytime"))
    timed = measure._time_training

    def dies_on_spot(spec_, method, *args):
        if method.key == "spot":
            raise KeyboardInterrupt
        return timed(spec_, method, *args)

    monkeypatch.setattr(measure, "_time_training", dies_on_spot)
    lines = []
    with pytest.raises(KeyboardInterrupt):
        measure.measure(spec, "smoke", show=lines.append)
    assert lines[0] == "tinytime: bf16 not measured: cpu has no bfloat16 hardware"
    kept = list((workdir / "runs" / "measurements").rglob("*.json"))
    assert [f.name.split("-")[0] for f in kept] == ["td3_bc"]


def test_inference_times_whole_trajectories_and_the_policy_within_them(workdir):
    path = _spec(workdir, INFERENCE, "tinyact")
    assert main(["reproduce", path, "--profile", "smoke"]) == 0
    records = [json.loads(f.read_text()) for f in
               (workdir / "runs" / "measurements").rglob("*.json")]
    assert sorted(r["method"] for r in records) == ["bcq", "spot"]
    for record in records:
        assert len(record["trajectory_s"]) == len(record["policy_s"]) == 2
        assert all(0 < p < t for p, t in zip(record["policy_s"], record["trajectory_s"],
                                              strict=True))
        assert all(1 <= n <= 1000 for n in record["trajectory_steps"])
    report = (workdir / "reports" / "tinyact" / "smoke" / "report.md").read_text()
    assert "| BCQ (N = 10)" in report and "eval_samples = 10" in report
    assert (workdir / "reports" / "tinyact" / "smoke" / "figure.png").is_file()
    # a report rebuilt from the files alone, as from a fresh clone's committed measurements
    (workdir / "reports" / "tinyact" / "smoke" / "report.md").unlink()
    assert main(["report", path, "--profile", "smoke"]) == 0
    assert "| BCQ (N = 10)" in (workdir / "reports" / "tinyact" / "smoke" / "report.md").read_text()


@pytest.mark.parametrize("change, message", [
    (("kind: inference", "kind: wallclock"), "unknown kind 'wallclock'; allowed: inference"),
    (("env: hopper", "env: ant"), "env: "),
    (("eval_samples: 10", "eval_samples: 0"), "eval_samples"),
    (("eval_samples: 10", "eval_sample: 10"), "eval_sample"),
    (("trajectories: 2", "trajectories: 0"), "key 'trajectories' must be at least 1"),
    (("trajectories: 2", "steps: 2"), "unknown key 'steps'"),
    (("title:", "titel:"), "unknown key 'titel'"),
    (("{key: spot, algo: spot", "{key: ours, algo: spot"), "no method keyed 'spot'"),
])
def test_a_bad_measurement_spec_is_refused_in_one_line(workdir, capsys, change, message):
    path = _spec(workdir, INFERENCE.replace(*change), "tinyact")
    assert main(["reproduce", path, "--profile", "smoke"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (workdir / "runs").exists()


def test_train_time_spec_checks_precisions_and_paper_names(workdir):
    from spot.spec import load_spec

    with pytest.raises(SpotError, match="precisions must name some of fp32, bf16"):
        load_spec(_spec(workdir, TRAIN_TIME.replace("[fp32, bf16]", "[fp16]"), "a"))
    with pytest.raises(SpotError, match="names paper 'SPOTS', not a method of"):
        load_spec(_spec(workdir, TRAIN_TIME.replace("paper: SPOT,", "paper: SPOTS,"), "b"))
    with pytest.raises(SpotError, match="missing key 'behavior_steps'"):
        load_spec(_spec(workdir, TRAIN_TIME.replace(", behavior_steps: 3", ""), "c"))


@pytest.mark.parametrize("option", [["--plan"], ["--seeds", "0"], ["--jobs", "2"],
                                    ["--executor", "process"], ["--members", "2"]])
def test_grid_options_are_refused_for_a_measurement(workdir, capsys, option):
    path = _spec(workdir, INFERENCE, "tinyact")
    assert main(["reproduce", path, "--profile", "smoke", *option]) == 2
    assert "is for grids of training runs; tinyact is a measurement (inference" in (
        capsys.readouterr().err)


def test_the_shipped_measurement_specs_load():
    from spot.spec import load_spec

    for name in ("figure3", "table9"):
        spec = load_spec(name)
        assert set(spec.profiles) == {"smoke", "quick", "paper"}
        assert any(m.key == "spot" for m in spec.methods)  # the ratios' reference
