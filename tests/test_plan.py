"""``spot reproduce --plan``: the grid's runs and the cost of what is left, training nothing."""
from __future__ import annotations

import re

import pytest

from spot.cli import main
from spot.runs import exclusive_lock

PLAN = """
name: plangrid
title: "Plan grid"
methods:
  - {key: spot, algo: spot, label: SPOT}
  - {key: spot_strong, algo: spot, label: "SPOT (lambda 1)", config: {lam: 1.0}}
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
datasets: [hopper-random, antmaze-umaze]
profiles:
  smoke:
    data: "zoo/{env}-random"
    size: 2000
    steps: 300
    seeds: [0, 1]
    eval_every: 100
    eval_episodes: 2
    agent: {behavior_steps: 50, behavior_hidden: [32, 32]}
"""


@pytest.fixture
def plan_spec(tmp_path, monkeypatch):
    from spot import plan

    monkeypatch.setattr(plan, "BENCH_SECONDS", 0.2)
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "plangrid.yaml"
    path.write_text(PLAN)
    return path


def _rows(out: str) -> dict[str, list[str]]:
    return {line.split()[0]: line.split()[1:] for line in out.splitlines()
            if re.match(r"  (spot|spot_strong|td3_bc|total) ", line)}


def test_plan_counts_the_runs_prices_what_is_left_and_trains_nothing(plan_spec, capsys):
    from test_sweep import fake_result

    from spot.spec import load_spec
    from spot.sweep import expand

    spec = load_spec(str(plan_spec))
    cells = expand(spec, spec.profile("smoke"))
    td3_bc = [c for c in cells if c.method.key == "td3_bc" and not c.skipped]
    fake_result(td3_bc[0].run_dir, 3.0)
    td3_bc[1].run_dir.mkdir(parents=True)  # interrupted at step 100
    (td3_bc[1].run_dir / "metrics.csv").write_text("step,member,critic_loss\n100,0,1.0\n")
    (td3_bc[1].run_dir / "checkpoint.pt").write_bytes(b"")

    assert main(["reproduce", str(plan_spec), "--profile", "smoke", "--plan"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("plangrid, profile smoke: 6 runs (one seed a run); 1 finished, "
                          "1 interrupted, 0 failed, 4 not started")
    assert "6 cells not run: the zoo has no zoo/antmaze-random" in out
    rows = _rows(out)
    # method, env, runs, steps left, steps/s, fits, fit steps/s, core-hours
    assert rows["td3_bc"][:2] == ["hopper", "1"] and rows["td3_bc"][2] == "200"
    assert rows["td3_bc"][4:6] == ["-", "-"]  # no behaviour model
    assert rows["spot"][:3] == ["hopper", "2", "600"] and rows["spot"][4] == "2"
    # lambda does not change the VAE: the second SPOT method fits none of its own
    assert rows["spot_strong"][:3] == ["hopper", "2", "600"] and rows["spot_strong"][4] == "-"
    assert rows["total"][:3] == ["5", "1,400", "2"]
    # Nothing trained, nothing written into the run directories.
    assert sorted(p.name for p in td3_bc[1].run_dir.iterdir()) == ["checkpoint.pt",
                                                                    "metrics.csv"]
    assert len(list((plan_spec.parent / "runs").iterdir())) == 2

    with exclusive_lock(td3_bc[1].run_dir / "train.lock"):  # a process trains it now
        assert main(["reproduce", str(plan_spec), "--profile", "smoke", "--plan"]) == 0
    assert capsys.readouterr().out.startswith(
        "plangrid, profile smoke: 6 runs (one seed a run); 1 finished, 0 interrupted, "
        "1 training now, 0 failed, 4 not started")
    spot = next(c for c in cells if c.method.key == "spot" and not c.skipped)
    with exclusive_lock(spot.run_dir / "train.lock"):  # started, no checkpoint yet
        assert main(["reproduce", str(plan_spec), "--profile", "smoke", "--plan"]) == 0
    assert capsys.readouterr().out.startswith(
        "plangrid, profile smoke: 6 runs (one seed a run); 1 finished, 1 interrupted, "
        "1 training now, 0 failed, 3 not started")


def test_the_time_left_is_the_steps_at_the_measured_rates(plan_spec):
    from spot import plan
    from spot.spec import load_spec
    from spot.sweep import expand

    spec = load_spec(str(plan_spec))
    _, _, _, groups = plan.tally(expand(spec, spec.profile("smoke")))
    rates = {}
    for group in groups.values():
        if group.env == "hopper":
            group.price("cpu", rates)
    spot, strong, td3_bc = (groups[key, "hopper"] for key in ("spot", "spot_strong", "td3_bc"))
    assert len(spot.fits) == 2 and not strong.fits and not td3_bc.fits
    assert spot.seconds == pytest.approx(600 / spot.rate + 2 * 50 / spot.fit_rate)
    assert td3_bc.seconds == pytest.approx(600 / td3_bc.rate)
    # one measurement per kind of learner: SPOT's two methods are two, their VAE one
    assert sorted(key[:2] for key in rates) == [("fit", "hopper"), ("step", "spot"),
                                                ("step", "spot_strong"), ("step", "td3_bc")]
    assert ("spot", "antmaze") not in groups  # cells that cannot run are not priced


def test_antmaze_rows_are_priced_on_their_mazes_shapes(tmp_path, monkeypatch):
    """An AntMaze row is grouped and priced by its maze's env (29 inputs, 8 actions), not left
    "not estimated" under its family."""
    from spot import plan
    from spot.spec import load_spec
    from spot.sweep import expand

    monkeypatch.setattr(plan, "BENCH_SECONDS", 0.2)
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    path = tmp_path / "mazes.yaml"
    path.write_text(PLAN.replace("[hopper-random, antmaze-umaze]",
                                 "[antmaze-umaze-diverse, antmaze-large-play]")
                    .replace('"zoo/{env}-random"', '"{env}-{level}-v2"'))
    spec = load_spec(str(path))
    _, _, _, groups = plan.tally(expand(spec, spec.profile("smoke")))
    assert {env for _, env in groups} == {"antmaze-umaze", "antmaze-large"}
    group = groups["td3_bc", "antmaze-large"]
    group.price("cpu", {})
    assert group.runs == 2 and group.rate > 0
    assert group.seconds == pytest.approx(600 / group.rate)
