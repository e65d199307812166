"""The measured constraint strength (spot/support.py) and the constraint-strength report
(Table 8 and Figure 9): a profile's own rows, support.json per finished run, the tables and
figures built from them."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from spot.cli import main
from spot.errors import SpotError
from spot.spec import load_spec

GRID = """
name: knobs
title: "Knob grid"
methods:
  - {key: td3_bc_1, algo: td3_bc, label: "TD3+BC alpha 1", config: {alpha: 1.0}}
  - {key: td3_bc_4, algo: td3_bc, label: "TD3+BC alpha 4", config: {alpha: 4.0}}
  - {key: spot_01, algo: spot, label: "SPOT lambda 0.1", config: {lam: 0.1}}
datasets: [hopper-medium, walker2d-medium]
figure: constraint
support: {states: 300, samples: 4}
profiles:
  smoke:
    datasets: [hopper-medium]
    data: "zoo/{env}-random"
    size: 600
    steps: 40
    seeds: [0]
    eval_every: 20
    eval_episodes: 1
    agent: {behavior_steps: 30, behavior_hidden: [32, 32], hidden: [32, 32], batch_size: 32}
"""


@pytest.fixture
def grid(tmp_path, monkeypatch):
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "knobs.yaml"
    path.write_text(GRID)
    return path


def test_support_is_measured_per_run_and_reported_beside_the_scores(grid, capsys):
    from spot.sweep import expand

    assert main(["reproduce", str(grid), "--profile", "smoke"]) == 0
    assert capsys.readouterr().err.count("support: measuring") == 3
    spec = load_spec(str(grid))
    cells = expand(spec, spec.profile("smoke"))
    assert {c.dataset for c in cells} == {"hopper-medium"}  # the profile's rows only
    records = [json.loads((c.run_dir / "support.json").read_text()) for c in cells]
    # one evaluation model for every run on the dataset: the data's level is the same number
    assert len({r["data_log_density"] for r in records}) == 1
    assert all(np.isfinite(r["members"][0]["log_density"]) for r in records)
    assert all(r["identity"]["states"] == 300 and r["step"] == 40 for r in records)

    out = grid.parent / "reports" / "knobs" / "smoke"
    report = (out / "report.md").read_text()
    assert "## Measured constraint strength" in report and "walker2d-medium" not in report
    row = next(line for line in report.splitlines()
               if line.startswith("| hopper-medium") and f"{records[0]['data_log_density']:.2f}"
               in line)
    assert f"{records[2]['members'][0]['log_density']:.2f}" in row
    assert (out / "figure.png").is_file() and (out / "support.png").is_file()

    # measured again only when missing: a rerun trains and measures nothing ...
    assert main(["reproduce", str(grid), "--profile", "smoke"]) == 0
    assert "support: measuring" not in capsys.readouterr().err
    # ... and a run whose checkpoint is gone (a fresh clone) without its file says so
    (cells[0].run_dir / "support.json").unlink()
    (cells[0].run_dir / "checkpoint.pt").unlink()
    assert main(["reproduce", str(grid), "--profile", "smoke"]) == 0
    assert f"{cells[0].run_dir.name}: not measured (no checkpoint here)" in (
        capsys.readouterr().err)
    assert "| not measured" in (out / "report.md").read_text()


def test_a_run_is_measured_as_it_ends_not_only_when_the_grid_does(grid, monkeypatch,
                                                                   capsys):
    """A grid stopped after its first run (Ctrl-C at the second): the first run's support.json
    is written already, from its checkpoint, which a fresh clone would not have."""
    from spot import executors
    from spot.sweep import expand

    trained, real = [], executors.train_cell

    def first_then_stop(*arguments):
        if trained:
            raise KeyboardInterrupt
        trained.append(arguments[1])
        return real(*arguments)

    monkeypatch.setattr(executors, "train_cell", first_then_stop)
    assert main(["reproduce", str(grid), "--profile", "smoke"]) == 130
    spec = load_spec(str(grid))
    measured = [c.run_dir for c in expand(spec, spec.profile("smoke"))
                if (c.run_dir / "support.json").is_file()]
    assert [str(path) for path in measured] == trained
    assert capsys.readouterr().err.count("support: measuring") == 1


def test_the_policy_of_the_data_scores_the_data_level(grid, monkeypatch):
    """A policy that acts exactly as the data does gets the data's own log-density: the
    policy and the data are scored by one model on the same states."""
    from baselines.td3_bc import TD3BC
    from spot import data
    from spot.normalization import StateNormalizer
    from spot.support import measure_run, settings_for
    from spot.sweep import expand

    assert main(["reproduce", str(grid), "--profile", "smoke"]) == 0
    spec = load_spec(str(grid))
    cell = next(c for c in expand(spec, spec.profile("smoke")) if c.method.algo == "td3_bc")
    dataset = data.load(cell.config["train"]["dataset"], size=600)
    state = torch.load(cell.run_dir / "checkpoint.pt", weights_only=False)
    normalized = StateNormalizer.from_state_dict(state["normalizer"])(dataset.observations)
    data_action = {row.tobytes(): action
                   for row, action in zip(normalized, dataset.actions, strict=True)}
    monkeypatch.setattr(TD3BC, "act", lambda self, obs: torch.stack([torch.as_tensor(
        np.stack([data_action[row.numpy().tobytes()] for row in member])) for member in obs]))
    record = measure_run(cell.run_dir, settings_for(spec.support, spec.profile("smoke")))
    assert record["members"][0]["log_density"] == pytest.approx(record["data_log_density"])


@pytest.mark.parametrize("change, message", [
    (("support: {states: 300, samples: 4}", "support: {states: 0}"),
     "support: key 'states' must be at least 1"),
    (("support: {states: 300, samples: 4}", "support: {stats: 3}"), "unknown key 'stats'"),
    (("    datasets: [hopper-medium]", "    datasets: [hopper-expert]"),
     "datasets names 'hopper-expert', not a dataset of the spec"),
    (("    datasets: [hopper-medium]", "    datasets: []"), "datasets is empty"),
    (("figure: constraint", "figure: knobs"), "unknown figure 'knobs'"),
])
def test_bad_support_and_profile_rows_are_refused(grid, change, message):
    grid.write_text(GRID.replace(*change))
    with pytest.raises(SpotError, match=message):
        load_spec(str(grid))


def test_knob_groups_take_each_algorithm_s_one_config_key():
    from spot.report.constraint import knob_groups

    groups = knob_groups(load_spec("table8"))
    assert [(name, knob, [v for _, v in members]) for name, knob, members in groups] == [
        ("BCQ", "phi", [0.02, 0.05, 0.1]), ("BEAR", "eps", [0.02, 0.05, 0.1]),
        ("PLAS", "max_latent_action", [1.0, 2.0, 3.0]), ("TD3+BC", "alpha", [1.0, 2.5, 4.0]),
        ("SPOT", "lam", [0.05, 0.1, 0.2, 0.5])]


def test_table8_and_figure7_share_the_runs_of_the_default_knob():
    """The quick profiles' default-knob cells are the baselines' and Table 7's run
    directories, so they are trained once."""
    from spot.sweep import expand

    def dirs(name, key, rows):
        spec = load_spec(name)
        return {c.run_dir for c in expand(spec, spec.profile("quick"))
                if c.method.key == key and c.dataset in rows and c.seed == 0}

    rows = {"hopper-medium"}
    assert dirs("table8", "bcq_005", rows) == dirs("baselines", "bcq", rows)
    assert dirs("table8", "td3_bc_25", rows) == dirs("baselines", "td3_bc", rows)
    assert dirs("figure7", "spot_l1", rows) == dirs("table7", "spot", rows)


def test_the_baselines_measure_their_runs_as_table8_does():
    """A shared run's support.json, written by whichever spec trained it, serves both: the
    baselines spec measures with Table 8's settings in each profile (a checkpoint stays on
    the machine that trained the run, so the measurement happens there)."""
    from spot.support import settings_for

    table8, baselines = load_spec("table8"), load_spec("baselines")
    for profile in ("quick", "paper"):
        assert (settings_for(baselines.support, baselines.profile(profile)).identity()
                == settings_for(table8.support, table8.profile(profile)).identity())


def test_a_method_s_trainer_settings_reach_its_runs_alone(grid):
    from spot.sweep import expand

    spec = load_spec("precision")
    precision = {c.method.key: c.config["train"]["precision"]
                 for c in expand(spec, spec.profile("quick"))}
    assert precision == {"spot": "fp32", "spot_bf16": "bf16"}
    grid.write_text(GRID.replace("config: {alpha: 1.0}}", "config: {alpha: 1.0}, "
                                 "train: {device: cuda}}"))
    with pytest.raises(SpotError, match=r"methods\[0\]: train: unknown key 'device'"):
        load_spec(str(grid))
    grid.write_text(GRID.replace("config: {alpha: 1.0}}", "config: {alpha: 1.0}, "
                                 "train: {precision: fp8}}"))
    with pytest.raises(SpotError, match="unknown precision 'fp8'"):
        load_spec(str(grid))
