"""Specs, the grid engine and reports: validation, skipping, failures, kill and rerun."""
from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import pytest

from spot import executors
from spot.cli import main
from spot.errors import SpotError
from spot.spec import load_spec
from spot.sweep import expand

TINY = """
name: tiny
title: "Tiny grid"
description: two methods on random Hopper data, and an AntMaze row with no data
methods:
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
  - {key: td3_bc_loose, algo: td3_bc, label: "TD3+BC (alpha 10)", config: {alpha: 10.0}}
datasets: [hopper-random, antmaze-umaze]
figure: bars
profiles:
  smoke:
    description: tiny
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0, 1]
    eval_every: 100
    eval_episodes: 2
"""


@pytest.fixture
def tiny_spec(tmp_path, monkeypatch):
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


FAMILIES_AT = "    eval_episodes: 2\n"
FIRST = "methods:\n  - {key: td3_bc, algo: td3_bc, label: TD3+BC}"
TABLE8 = "table8_constraint_strength.csv"


def with_paper(file: str, paper: str) -> str:
    """The tiny spec's first method compared with ``paper`` in the paper file ``file``."""
    return (f"paper: {{file: paper/{file}, suffix: '-v2'}}\n"
            + FIRST.replace("TD3+BC}", f"TD3+BC, paper: {paper}}}"))


@pytest.mark.parametrize("old, new, message", [
    ("title:", "titel:", "unknown key 'titel'"),
    ("    steps: 200", "    steps: many", "key 'steps' must be a int"),
    ("{alpha: 10.0}", "{alhpa: 10.0}", "unknown key 'alhpa'"),
    ("figure: bars", "figures: bars", "unknown key 'figures'"),
    ("config: {alpha: 10.0}", "per_dataset: {walker2d-medium: {alpha: 10.0}}",
     "per_dataset names 'walker2d-medium', not a dataset"),
    ("config: {alpha: 10.0}", "per_dataset: {hopper-random: {alhpa: 1.0}}",
     "unknown key 'alhpa'"),
    (FAMILIES_AT, FAMILIES_AT + "    families: {ant: {eval_every: 5}}\n",
     "unknown family 'ant'"),
    (FAMILIES_AT, FAMILIES_AT + "    families: {hopper: {seeds: [3]}}\n",
     "families.hopper: unknown key 'seeds'"),
    ("key: td3_bc_loose", "key: td3_bc", "method key 'td3_bc' is used twice"),
    ("figure: bars", "figure: pie", "unknown figure 'pie'; allowed: bars"),
    ("seeds: [0, 1]", "seeds: []", "seeds must be a non-empty list of integers"),
    ("seeds: [0, 1]", "seeds: [0, one]", "seeds must be a non-empty list of integers"),
    ("seeds: [0, 1]", "seeds: [1, 1]", "seeds repeat a seed"),
    ("    steps: 200", "    steps: 0", "key 'steps' must be at least 1"),
    ('"zoo/{env}-random"', '"zoo/{envv}-random"', r"names \{envv\}; a data pattern may name"),
    ('"zoo/{env}-random"', '"zoo/{}-random"', r"names \{\}; a data pattern may name"),
    ('"zoo/{env}-random"', '"zoo/{env-random"', "is not a valid pattern"),
    (FAMILIES_AT, FAMILIES_AT + "    families: {hopper: {eval_every: 0}}\n",
     "families.hopper: key 'eval_every' must be at least 1"),
    (FAMILIES_AT, FAMILIES_AT + "    families: {hopper: {methods: [td3bc]}}\n",
     "families.hopper: methods names 'td3bc', not a method key of the spec; known: td3_bc, "
     "td3_bc_loose"),
    (FAMILIES_AT, FAMILIES_AT + "    families: {hopper: {methods: []}}\n",
     "families.hopper: methods is empty"),
    ("label: TD3+BC}", "label: TD3+BC, paper: spot}", "names paper 'spot', but the spec has no "
     "paper file"),
    ("figure: bars", "figure: bars\npaper: {file: paper/nope.csv}",
     "file 'paper/nope.csv' not found"),
    (FIRST, with_paper("table7_ablation.csv", "spott"),
     "names paper 'spott', but paper/table7_ablation.csv has no column 'spott_mean'"),
    (FIRST, with_paper(TABLE8, "{method: BCQ, knob: phi, value: 0.3}"),
     "has no row with those values"),
    (FIRST, with_paper(TABLE8, "{method: BCQ}"),
     "more than one row with those values for halfcheetah-medium-v2"),
    ("label: TD3+BC}", "label: TD3+BC, paper: [spot]}", "key 'paper' must be a str or dict"),
    ('label: "TD3+BC (alpha 10)"', "label: TD3+BC", r"label 'TD3\+BC' is used twice"),
    ("[hopper-random, antmaze-umaze]", "[hopper-random, 5]", "datasets names 5, not a dataset"),
    ("[hopper-random, antmaze-umaze]", "[hopper-random, ant-umaze]",
     "dataset row 'ant-umaze' is not <env>-<level>"),
    ("[hopper-random, antmaze-umaze]", "[hopper-random, hopper-random]",
     "datasets names 'hopper-random' twice"),
    ("[hopper-random, antmaze-umaze]", "[]", "datasets is empty"),
    (TINY[TINY.index("methods:"):TINY.index("datasets:")], "methods: []\n",
     "methods is empty"),
    (TINY[TINY.index("  smoke:"):], "  smoke:\n", r"profiles.smoke must be a mapping, got None"),
])
def test_bad_specs_are_refused_with_one_line(tmp_path, old, new, message):
    path = tmp_path / "bad.yaml"
    path.write_text(TINY.replace(old, new))
    with pytest.raises(SpotError, match=message):
        load_spec(str(path))


def test_a_long_paper_table_gives_each_method_its_rows(tmp_path):
    """Table 8's layout (one row per method, knob value and dataset): a method's ``paper``
    names the values of its key columns."""
    from spot.report import paper_scores

    path = tmp_path / "long.yaml"
    path.write_text(TINY.replace(FIRST, with_paper(TABLE8, "{method: BCQ, knob: phi, "
                                                          "value: 0.05}")))
    scores = paper_scores(load_spec(str(path))).set_index(["dataset", "method"])
    assert scores.loc[("hopper-medium", "td3_bc"), "paper_mean"] == 59.5
    assert scores.loc[("walker2d-medium", "td3_bc"), "paper_std"] == 11.1
    assert "td3_bc_loose" not in scores.index.get_level_values("method")


def test_expand_skips_antmaze_without_data(tiny_spec):
    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))
    assert len(cells) == 8
    skipped = [c for c in cells if c.skipped]
    assert len(skipped) == 4 and {c.skipped for c in skipped} == {
        "not run: the zoo has no zoo/antmaze-random"}
    runnable = [c for c in cells if not c.skipped]
    assert len({c.run_dir for c in runnable}) == 4
    assert {c.config["agent"]["alpha"] for c in runnable} == {2.5, 10.0}


def test_zoo_rows_whose_data_cannot_be_made_here_are_skipped_until_they_ran(
        tiny_spec, monkeypatch, capsys):
    monkeypatch.setenv("SPOT_DATA_DIR", str(tiny_spec.parent / "cache"))
    monkeypatch.setenv("SPOT_ZOO_ASSETS", str(tiny_spec.parent / "no-policies"))
    path = tiny_spec.parent / "unavailable.yaml"
    path.write_text(TINY.replace("[hopper-random, antmaze-umaze]",
                                 "[hopper-medium-expert, hopper-medium-replay]")
                    .replace('"zoo/{env}-random"', '"zoo/{env}-{level}"'))
    spec = load_spec(str(path))
    profile = spec.profile("smoke")
    cells = expand(spec, profile)
    assert {c.dataset: c.skipped for c in cells} == {
        "hopper-medium-expert": "not run: no medium and expert policy for hopper in the zoo "
        "yet (spot datasets train-behavior hopper, then spot datasets select hopper)",
        "hopper-medium-replay": "not run: no medium snapshot for hopper in the zoo yet (spot "
        "datasets train-behavior hopper, then spot datasets select hopper)"}
    # The report says why; nothing was trained.
    assert main(["reproduce", str(path), "--profile", "smoke"]) == 0
    markdown = (tiny_spec.parent / "reports" / "tiny" / "smoke" / "report.md").read_text()
    assert "no medium and expert policy for hopper" in markdown
    assert not (tiny_spec.parent / "runs").exists()
    # A run that started (here: one that logged metrics) keeps its place in the grid; an
    # empty directory (a run whose data failed to load) does not.
    cells[0].run_dir.mkdir(parents=True)
    assert all(c.skipped for c in expand(spec, profile))
    (cells[0].run_dir / "metrics.csv").write_text("step\n")
    assert [c.skipped is None for c in expand(spec, profile)] == [True] + [False] * 7


def test_reproduce_can_train_part_of_the_grid(tiny_spec, capsys):
    assert main(["reproduce", str(tiny_spec), "--profile", "smoke", "--methods", "td3_bc",
                 "--seeds", "1"]) == 0
    assert "1/1 done" in capsys.readouterr().err.splitlines()[-1]
    runs = sorted(p.name.split("-")[-2] for p in (tiny_spec.parent / "runs").iterdir())
    assert runs == ["s1"]
    assert main(["reproduce", str(tiny_spec), "--profile", "smoke", "--datasets",
                 "hopper-radnom"]) == 2
    assert "unknown dataset 'hopper-radnom'" in capsys.readouterr().err


def test_table7_spec_expands_every_profile():
    spec = load_spec("table7")
    for profile in ("smoke", "quick", "paper"):
        cells = expand(spec, spec.profile(profile))
        assert len(cells) == 15 * 5 * len(spec.profile(profile).seeds)
    smoke = [c for c in expand(spec, spec.profile("smoke")) if not c.skipped]
    lams = {(c.dataset, c.config["agent"]["lam"]) for c in smoke if c.method.key == "spot"}
    assert ("halfcheetah-medium-expert", 1.0) in lams and ("hopper-medium", 0.1) in lams


def test_each_tox_reproduce_env_runs_its_specs_quick_profile_with_the_extras_it_needs():
    """CI runs the smoke profiles with `spot reproduce` in its own venv, not through tox (a tox
    env reinstalls torch): this is what keeps `tox -e reproduce-<name>` the same command."""
    import configparser

    root = Path(__file__).resolve().parents[1]
    tox = configparser.ConfigParser(interpolation=None)
    tox.read(root / "tox.ini")
    envs = {section.removeprefix("testenv:reproduce-"): tox[section]
            for section in tox.sections() if section.startswith("testenv:reproduce-")}
    specs = {p.stem for p in (root / "reproductions").glob("*.yaml")}
    assert {"table7", "baselines", "table8", "table9", "figure3", "figure7"} <= set(envs)
    for name, env in envs.items():
        assert name in specs, f"tox env reproduce-{name} has no reproductions/{name}.yaml"
        assert env["commands"] == f"spot reproduce {name} --profile quick {{posargs}}", name
        assert "SPOT_RUNS_DIR" in env["pass_env"], name
        assert "extras" not in env, f"reproduce-{name} must keep [testenv]'s extras"
        load_spec(name).profile("smoke")
    assert {"test", "antmaze"} <= {e.strip() for e in tox["testenv"]["extras"].split(",")}
    ci = (root / ".ci" / "run").read_text()
    for name in envs:
        assert re.search(rf"^spot reproduce {name} --profile smoke\b", ci, re.M), name


def test_table7_paper_profile_evaluates_antmaze_as_the_authors_code(tmp_path, monkeypatch):
    monkeypatch.setenv("SPOT_RUNS_DIR", str(tmp_path / "runs"))
    spec = load_spec("table7")
    profile = spec.profile("paper")
    cells = expand(spec, profile)
    schedule = {(c.dataset.split("-")[0], c.config["train"]["eval_every"],
                 c.config["train"]["eval_episodes"]) for c in cells}
    assert schedule == {("halfcheetah", 5000, 10), ("hopper", 5000, 10),
                        ("walker2d", 5000, 10), ("antmaze", 50_000, 100)}
    assert {c.config["train"]["steps"] for c in cells} == {1_000_000}
    assert "antmaze rows: 1,000,000 per run, evaluation every 50,000 steps over 100" in (
        profile.schedule())


def test_a_familys_agent_settings_merge_with_the_profiles(tiny_spec):
    spec_text = tiny_spec.read_text().replace(
        "    eval_episodes: 2\n",
        "    eval_episodes: 2\n    agent: {alpha: 5.0, policy_noise: 0.1}\n"
        "    families: {hopper: {steps: 100, agent: {alpha: 7.0}}}\n")
    tiny_spec.write_text(spec_text.replace("td3_bc_loose, algo: td3_bc, label: \"TD3+BC (alpha "
                                           "10)\", config: {alpha: 10.0}",
                                           "td3_bc_b, algo: td3_bc, label: B"))
    spec = load_spec(str(tiny_spec))
    hopper = [c for c in expand(spec, spec.profile("smoke")) if c.dataset == "hopper-random"]
    assert {(c.config["train"]["steps"], c.config["agent"]["alpha"],
             c.config["agent"]["policy_noise"]) for c in hopper} == {(100, 7.0, 0.1)}
    assert spec.profile("smoke").families == {"hopper": {"steps": 100, "agent": {"alpha": 7.0}}}
    assert "hopper rows: 100 per run, evaluation every 100 steps" in (
        spec.profile("smoke").schedule())


def test_a_familys_methods_leave_the_others_out_of_its_rows(tiny_spec, capsys):
    tiny_spec.write_text(tiny_spec.read_text().replace(
        "    eval_episodes: 2\n",
        "    eval_episodes: 2\n    families: {hopper: {methods: [td3_bc]}}\n"))
    spec = load_spec(str(tiny_spec))
    hopper = [c for c in expand(spec, spec.profile("smoke")) if c.dataset == "hopper-random"]
    status = {(c.method.key, c.seed): (c.status, c.skipped) for c in hopper}
    assert status == {("td3_bc", 0): ("pending", None), ("td3_bc", 1): ("pending", None),
                      ("td3_bc_loose", 0): ("skipped", "not in the smoke profile"),
                      ("td3_bc_loose", 1): ("skipped", "not in the smoke profile")}
    assert main(["reproduce", str(tiny_spec), "--profile", "smoke", "--plan"]) == 0
    assert "2 cells not in the smoke profile" in capsys.readouterr().out
    assert main(["reproduce", str(tiny_spec), "--profile", "smoke", "--plan",
                 "--methods", "td3_bc_loose", "--datasets", "hopper-random"]) == 0
    out = capsys.readouterr().out
    assert "0 runs" in out and out.rstrip().endswith("nothing to train")


def test_spot_td3bc_spec_expands_every_profile():
    spec = load_spec("spot_td3bc")
    for profile in ("smoke", "quick", "paper"):
        cells = expand(spec, spec.profile(profile))
        assert len(cells) == 3 * 4 * len(spec.profile(profile).seeds)
    quick = expand(spec, spec.profile("quick"))
    variants = {c.config["agent"].get("variant") for c in quick if c.method.algo == "spot"}
    assert variants == {"spot", "no_qnorm"}
    assert {c.config["train"]["steps"] for c in quick} == {100_000}


def test_a_methods_per_dataset_config_applies_to_its_row_only():
    spec, lam = load_spec("spot_td3bc"), load_spec("spot_lambda")
    quick = expand(spec, spec.profile("quick"))
    runs = {(c.dataset, c.method.key, c.seed): c.run_dir for c in quick}
    lams = {(c.dataset, c.method.key): c.config["agent"]["lam"] for c in quick
            if c.method.algo == "spot"}
    assert lams[("hopper-medium", "spot_lam_1")] == lams[("walker2d-medium", "spot_lam_1")] == 1.0
    assert lams[("hopper-medium", "spot")] == 0.1
    # The released lambda where per_dataset is silent: the very runs of the SPOT method.
    for seed in (0, 1):
        assert (runs[("halfcheetah-medium-replay", "spot_lam_1", seed)]
                == runs[("halfcheetah-medium-replay", "spot", seed)])
    # lambda 1.0 on the medium rows is spot_lambda's lam_1 cells, not a run of its own.
    shared = {c.run_dir for c in expand(lam, lam.profile("quick")) if c.method.key == "lam_1"}
    assert {c.run_dir for c in quick
            if c.method.key == "spot_lam_1" and c.dataset != "halfcheetah-medium-replay"} == shared


def test_spot_lambda_spec_shares_its_released_lambda_runs_with_spot_td3bc():
    spec, other = load_spec("spot_lambda"), load_spec("spot_td3bc")
    for profile in ("smoke", "quick", "paper"):
        cells = expand(spec, spec.profile(profile))
        assert len(cells) == 3 * 2 * len(spec.profile(profile).seeds)
    quick = expand(spec, spec.profile("quick"))
    lams = {(c.dataset, c.method.key): c.config["agent"]["lam"] for c in quick}
    assert lams[("walker2d-medium", "released")] == 0.2  # the released walker2d-medium lambda
    assert lams[("hopper-medium", "released")] == 0.1
    assert {lams[(d, "lam_1")] for d in spec.datasets} == {1.0}
    shared = {c.run_dir for c in expand(other, other.profile("quick"))
              if c.method.key == "spot" and c.dataset in spec.datasets}
    assert {c.run_dir for c in quick if c.method.key == "released"} == shared


def test_reproduce_writes_markdown_png_and_pdf(tiny_spec, capsys):
    assert main(["reproduce", str(tiny_spec), "--profile", "smoke"]) == 0
    out = tiny_spec.parent / "reports" / "tiny" / "smoke"
    markdown = (out / "report.md").read_text()
    for expected in ("Tiny grid", "`smoke`", "0, 1", "zoo (gymnasium v5, D4RL recipe)",
                     "not run: the zoo has no zoo/antmaze-random",
                     "| 4 finished; 4 not run: the zoo has no zoo/antmaze-random |",
                     "± ", "commit",
                     "mean of all 2 of its evaluations (the whole run)"):
        assert expected in markdown, expected
    assert "paper" not in markdown  # the tiny spec has no paper values to compare with
    # What produced it, from the runs themselves: not the template's own row labels.
    for row in (r"\| evaluated on \| (HalfCheetah|Hopper|Walker2d)-v5",
                r"\| commit \| [0-9a-f]{12}", r"\| machine \| [^|]*\d+ threads?, torch 2\.",
                r"\| runs finished \| 20\d\d-\d\d-\d\dT[^|]* to 20\d\d-"):
        assert re.search(row, markdown), row
    assert (out / "figure.png").stat().st_size > 1000
    assert (out / "curves.png").stat().st_size > 1000 and "(curves.png)" in markdown
    assert (out / "report.pdf").read_bytes().startswith(b"%PDF")
    # Reports are pure: rebuilding from the run directories gives the same Markdown.
    assert main(["report", str(tiny_spec), "--profile", "smoke"]) == 0
    assert (out / "report.md").read_text() == markdown


def test_report_without_runs_is_refused_and_writes_nothing(tiny_spec, capsys):
    assert main(["report", str(tiny_spec), "--profile", "smoke"]) == 2
    assert "no runs of tiny's smoke profile in " in capsys.readouterr().err
    assert not (tiny_spec.parent / "reports").exists()


def test_failed_run_is_reported_and_the_grid_goes_on(tiny_spec, monkeypatch):
    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))
    real = executors.train_cell

    def flaky(config, run_dir, threads):
        if config["agent"]["alpha"] == 10.0 and config["train"]["seed"] == 1:
            raise_in = config | {"train": config["train"] | {"dataset": "zoo/nowhere-random"}}
            return real(raise_in, run_dir, threads)
        return real(config, run_dir, threads)

    monkeypatch.setattr(executors, "train_cell", flaky)
    counts = sweep.run_grid(cells)
    assert counts == {"done": 3, "running": 0, "failed": 1, "elsewhere": 0}
    from spot.report import build_report

    markdown = (build_report(spec, "smoke") / "report.md").read_text()
    assert "failed (SpotError: train config" in markdown or "unknown zoo dataset" in markdown
    assert "(1/2 seeds)" in markdown


def _die_or_wait(config, run_dir, threads):
    """A stand-in for training in a worker process: the second run's worker dies (the one a
    pool would start on demand, unwatched for a while); the other runs wait until it has died
    (a worker process can start late), then take a moment and finish, so the pool is known
    to break while the first two runs train."""
    died = Path(run_dir).parent / "worker-died"
    if config["agent"]["alpha"] == 2.5 and config["train"]["seed"] == 1:
        died.parent.mkdir(parents=True, exist_ok=True)
        died.touch()
        os._exit(1)
    deadline = time.monotonic() + 120
    while not died.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(3)
    return {"status": "finished", "normalized_score": 1.0}


def test_a_dead_worker_fails_its_runs_and_the_grid_goes_on(tiny_spec, monkeypatch):
    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = [c for c in expand(spec, spec.profile("smoke")) if not c.skipped]
    monkeypatch.setattr(executors, "train_cell", _die_or_wait)
    pools, start_workers = [], executors._start_workers
    monkeypatch.setattr(executors, "_start_workers",
                        lambda pool, n: pools.append(n) or start_workers(pool, n))
    counts = sweep.run_grid(cells, executor="process", jobs=2, heartbeat_s=60)
    assert pools == [2, 2]  # each pool started its workers before its runs
    # The pool of the first two runs broke with the first; the next pool trained the rest.
    assert counts == {"done": 2, "running": 0, "failed": 2, "elsewhere": 0}
    failed = [c for c in cells if c.status == "failed"]
    assert [(c.method.key, c.seed) for c in failed] == [("td3_bc", 0), ("td3_bc", 1)]
    assert "a worker process died" in sweep.RunDir(failed[0].run_dir).failure()


def test_the_process_executor_starts_every_worker_before_the_first_run():

    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        assert len(executors._start_workers(pool, 2)) == 2


def test_workers_that_die_as_they_start_stop_the_grid_after_three_pools(tiny_spec,
                                                                        monkeypatch):
    from concurrent.futures.process import BrokenProcessPool

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))[:2]
    pools = []

    def die(pool, workers):
        pools.append(workers)
        raise BrokenProcessPool("a worker died")

    monkeypatch.setattr(executors, "_start_workers", die)
    with pytest.raises(SpotError, match="died as they started, 3 times"):
        sweep.run_grid(cells, executor="process", jobs=2)
    assert pools == [2, 2, 2] and [c.status for c in cells] == ["pending", "pending"]


def test_killing_the_engine_loses_nothing_and_recomputes_nothing(tiny_spec):
    command = [sys.executable, "-m", "spot.cli", "reproduce", str(tiny_spec), "--profile",
               "smoke"]
    env = os.environ | {"SPOT_RUNS_DIR": str(tiny_spec.parent / "runs")}
    process = subprocess.Popen(command, cwd=tiny_spec.parent, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs = tiny_spec.parent / "runs"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and len(list(runs.glob("*/result.json"))) < 1:
        time.sleep(0.1)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    finished = {p: p.stat().st_mtime_ns for p in runs.glob("*/result.json")}
    assert 1 <= len(finished) < 4
    subprocess.run(command, cwd=tiny_spec.parent, env=env, check=True, capture_output=True)
    assert len(list(runs.glob("*/result.json"))) == 4
    for path, mtime in finished.items():
        assert path.stat().st_mtime_ns == mtime, f"{path} was recomputed"
    assert all(json.loads(p.read_text())["status"] == "finished"
               for p in runs.glob("*/result.json"))


def test_sigterm_to_the_engine_checkpoints_each_run_in_training_and_fails_none(tiny_spec):
    """`kill ENGINE` (a scheduler's time limit): the engine stops its workers, each run in
    training checkpoints the step it was at, the engine exits with 143, no run is recorded
    as failed, and the same command trains the rest."""
    tiny_spec.write_text(TINY.replace("steps: 200", "steps: 4000").replace(
        "eval_every: 100", "eval_every: 500"))
    command = [sys.executable, "-m", "spot.cli", "reproduce", str(tiny_spec), "--profile",
               "smoke", "--executor", "process", "--jobs", "2"]
    env = os.environ | {"SPOT_RUNS_DIR": str(tiny_spec.parent / "runs")}
    process = subprocess.Popen(command, cwd=tiny_spec.parent, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    runs = tiny_spec.parent / "runs"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not list(runs.glob("*/checkpoint.pt")):
        time.sleep(0.05)
    time.sleep(0.5)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signal.SIGTERM
    stops = re.findall(r"spot: (\S+): SIGTERM at step (\d+): checkpointed there", err)
    assert stops, err
    # every run that held the signal checkpointed on it (both workers, where both trained)
    assert len(stops) == err.count("SIGTERM: stopping once the step in progress ends"), err
    for run_dir, step in stops:
        assert not Path(run_dir, "result.json").exists()
        assert torch_step(Path(run_dir, "checkpoint.pt")) == int(step)
    assert not list(runs.glob("*/failed.json"))
    assert err.strip().splitlines()[-1] == (
        "spot: stopped by SIGTERM; rerun the same command to resume")
    assert "Traceback" not in err and "leaked" not in err  # the workers left cleanly
    subprocess.run(command, cwd=tiny_spec.parent, env=env, check=True, capture_output=True)
    assert len(list(runs.glob("*/result.json"))) == 4


def torch_step(path: Path) -> int:
    import torch

    return torch.load(path, weights_only=False)["step"]


def test_a_spec_that_gives_only_the_papers_seeds_claims_no_paper_values(tiny_spec):
    """Figure 7's spec: `paper: {seeds: 3}` and no paper file. Its report names the paper's
    seeds and promises no paper value, difference or tick it does not have."""
    from spot.report import build_report

    tiny_spec.write_text(TINY.replace("figure: bars", "figure: bars\npaper: {seeds: 3}"))
    spec = load_spec(str(tiny_spec))
    report = (build_report(spec, "smoke") / "report.md").read_text()
    assert "the paper used 3" in report
    assert "paper's value" not in report and "black ticks" not in report
    assert "differences from the paper" not in report


def test_an_unfinished_run_shows_its_progress_but_no_score(tiny_spec):
    from spot.report import build_report, collect

    spec = load_spec(str(tiny_spec))
    cell = expand(spec, spec.profile("smoke"))[0]
    cell.run_dir.mkdir(parents=True)
    (cell.run_dir / "metrics.csv").write_text(
        "step,member,critic_loss,eval_score\n50,0,1.0,\n100,0,0.9,12.5\n")
    frame = collect(spec, "smoke")
    row = frame[frame["run_dir"] == str(cell.run_dir)].iloc[0]
    assert row["reason"] == "unfinished: step 100 of 200, last evaluation 12.5"
    assert row["score"] != row["score"]  # NaN: progress is never counted as a result
    assert "unfinished: step 100 of 200" in (build_report(spec, "smoke") / "report.md").read_text()


def test_a_run_trained_now_is_reported_as_training_not_interrupted(tiny_spec):
    from spot.report import collect
    from spot.runs import exclusive_lock

    spec = load_spec(str(tiny_spec))
    cell = expand(spec, spec.profile("smoke"))[0]
    cell.run_dir.mkdir(parents=True)
    (cell.run_dir / "metrics.csv").write_text("step,member,eval_score\n100,0,12.5\n")
    (cell.run_dir / "checkpoint.pt").write_bytes(b"")

    def row():
        frame = collect(spec, "smoke")
        return frame[frame["run_dir"] == str(cell.run_dir)].iloc[0]

    with exclusive_lock(cell.run_dir / "train.lock"):  # as `RunDir.training` holds it
        assert (row()["status"], row()["reason"]) == (
            "training", "training now: step 100 of 200, last evaluation 12.5")
    assert (row()["status"], row()["reason"]) == (
        "interrupted", "unfinished: step 100 of 200, last evaluation 12.5")


def test_a_diverged_run_is_reported_as_diverged_not_scored(tiny_spec):
    from spot.report import build_report, collect

    spec = load_spec(str(tiny_spec))
    cell = expand(spec, spec.profile("smoke"))[0]
    cell.run_dir.mkdir(parents=True)
    member = {"member": 0, "seed": 0, "diverged": True, "diverged_at": 1500,
              "final_score": 0.5, "last10_score": 0.9}
    (cell.run_dir / "result.json").write_text(json.dumps({
        "status": "diverged", "members": [member], "normalized_score": None,
        "behavior_score": 2.0, "data_source": "zoo (gymnasium v5, D4RL recipe)",
        "commit": "bbb", "segments": [{"from_step": 0, "commit": "aaa"},
                                      {"from_step": 1000, "commit": "bbb"}]}))
    frame = collect(spec, "smoke")
    row = frame[frame["run_dir"] == str(cell.run_dir)].iloc[0]
    assert row["reason"] == "diverged at step 1,500"
    assert row["commit"] == "aaa + bbb"  # resumed at another commit: both are its code
    assert row["score"] != row["score"]  # NaN: a diverged run has no final score
    markdown = (build_report(spec, "smoke") / "report.md").read_text()
    assert "diverged at step 1,500" in markdown
    # Its evaluations before the divergence are not its score in the late table either.
    assert "diverged (1 seed)" in markdown and "0.9" not in markdown


def fake_result(run_dir, score: float, **fields) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    member = {"member": 0, "seed": 0, "diverged": False, "diverged_at": None,
              "final_score": score, "last10_score": score}
    (run_dir / "result.json").write_text(json.dumps({
        "status": "finished", "members": [member], "normalized_score": score,
        "behavior_score": 2.0, "data_source": "zoo (gymnasium v5, D4RL recipe)",
        "commit": "aaa"} | fields))


def test_runs_on_another_file_of_their_dataset_are_named_in_the_report(tiny_spec):
    from spot.data.zoo import read_manifest
    from spot.report import _other_data, build_report, collect

    spec = load_spec(str(tiny_spec))
    first, second = expand(spec, spec.profile("smoke"))[:2]  # hopper-random, seeds 0 and 1
    fake_result(first.run_dir, 1.0, data_checksum="a" * 64)
    fake_result(second.run_dir, 1.5, data_checksum="b" * 64)
    markdown = (build_report(spec, "smoke") / "report.md").read_text()
    assert "hopper-random: its runs trained on 2 different files" in markdown
    # Full-size zoo data: each run against the manifest's file (a run from before runs
    # recorded the checksum: by its data's behaviour level).
    spec = load_spec("spot_td3bc")
    cells = [c for c in expand(spec, spec.profile("quick")) if c.dataset == "hopper-medium"]
    current = read_manifest()["datasets"]["zoo/hopper-medium"]["checksum"]
    fake_result(cells[0].run_dir, 50.0, data_checksum=current)
    fake_result(cells[1].run_dir, 50.0, data_checksum="c" * 64)
    level = read_manifest()["datasets"]["zoo/hopper-medium"]["normalized_score"]
    fake_result(cells[2].run_dir, 50.0, behavior_score=level)  # from before checksums
    lines = _other_data(collect(spec, "quick"))
    assert len(lines) == 1 and f"seed {cells[1].seed}: trained on another file" in lines[0]
    assert f"the zoo manifest's is {current[:12]}" in lines[0]
    # ... where its data's behaviour level tells the file
    fake_result(cells[2].run_dir, 50.0, behavior_score=level + 1.0)
    lines = _other_data(collect(spec, "quick"))
    assert len(lines) == 2 and f"behaviour level {level + 1.0:.2f}" in lines[1]


def test_rows_without_finished_runs_show_the_zoo_datasets_behaviour_level(tiny_spec):
    from spot.data.zoo import read_manifest
    from spot.report import collect

    frame = collect(load_spec("spot_td3bc"), "quick")  # no runs in this test's runs dir
    assert frame["score"].isna().all()
    levels = frame.groupby("dataset")["behavior_score"].first()
    assert levels["hopper-medium"] == read_manifest()["datasets"]["zoo/hopper-medium"][
        "normalized_score"]
    small = collect(load_spec(str(tiny_spec)), "smoke")  # 2000-row data: not the manifest's
    assert small["behavior_score"].isna().all()
    from spot.report import _behavior_steps

    assert _behavior_steps(frame) == "20,000 per model"  # SPOT's VAE; TD3+BC has none
    assert _behavior_steps(small) is None


def test_grid_eta_extrapolates_the_steps_trained_since_the_start(tiny_spec):
    from spot.sweep import _eta, _steps_logged

    assert _eta(left=900, trained=0, elapsed_s=30) == "?"
    assert _eta(left=700, trained=200, elapsed_s=60) == "4 min"  # 700 at 200/min
    assert _eta(left=10_000_000, trained=1000, elapsed_s=60) == "166.7 h"
    spec = load_spec(str(tiny_spec))
    cell = expand(spec, spec.profile("smoke"))[0]
    assert _steps_logged(cell) == 0
    cell.run_dir.mkdir(parents=True)
    (cell.run_dir / "metrics.csv").write_text("step,member,critic_loss\n50,0,1.0\n100,0,0.9\n")
    assert _steps_logged(cell) == 100


def test_process_executor_trains_the_grid_in_parallel_and_reports_as_it_goes(tiny_spec):
    import io

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    stream = io.StringIO()
    counts = sweep.run_grid(expand(spec, spec.profile("smoke")), executor="process", jobs=2,
                            stream=stream, threads=1, heartbeat_s=0.5)
    assert counts == {"done": 4, "running": 0, "failed": 0, "elsewhere": 0}
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("[grid] 0/4 done")
    assert sum(": finished, score" in line for line in lines) == 4
    assert lines[-1].startswith("[grid] 4/4 done, 0 running") and "ETA 0 min" in lines[-1]
    assert any(" | " not in line for line in lines[1:])  # heartbeats between the events


def test_a_run_another_engine_trains_is_skipped_not_failed(tiny_spec, capsys):
    """Two engines on one runs directory split the grid: a run whose training guard another
    process holds is left to it, neither failed nor counted done, and out of this one's ETA."""
    fcntl = pytest.importorskip("fcntl")

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))[:2]
    assert [(c.method.key, c.seed) for c in cells] == [("td3_bc", 0), ("td3_bc", 1)]
    busy = cells[0].run_dir
    busy.mkdir(parents=True)
    reproduce = ["reproduce", str(tiny_spec), "--profile", "smoke", "--methods", "td3_bc"]
    with open(busy / "train.lock", "a") as other:  # the other engine's worker holds it
        fcntl.flock(other.fileno(), fcntl.LOCK_EX)
        assert main(reproduce) == 0
    assert cells[0].status == "pending" and not sweep.RunDir(busy).failed_path.exists()
    assert cells[1].status == "finished"
    lines = capsys.readouterr().err.splitlines()
    assert any(line.endswith(f"{cells[0].run_label}: skipped, another process is training it")
               for line in lines)
    grid = [line for line in lines if line.startswith("[grid]")]
    assert grid[-1].startswith("[grid] 1/2 done, 0 running, 0 failed, 1 elsewhere, ETA 0 min")
    assert lines[-1] == ("1 run was being trained by another process: the report shows it "
                         "pending; `spot report` rebuilds it once it finishes")
    # Once that process is gone (the OS drops its lock), the next engine trains the run.
    assert main(reproduce) == 0
    assert "[grid] 2/2 done" in capsys.readouterr().err and cells[0].status == "finished"


def test_a_run_another_engine_finished_meanwhile_is_done_and_not_trained_here(tiny_spec):

    spec = load_spec(str(tiny_spec))
    cell = expand(spec, spec.profile("smoke"))[0]
    fake_result(cell.run_dir, 42.0)  # finished after this engine listed it as to do
    (cell.run_dir / "failed.json").write_text('{"reason": "an earlier attempt"}')
    result = executors.train_cell(cell.config, str(cell.run_dir), threads=1)
    assert result["normalized_score"] == 42.0 and result["trained_here"] is False
    assert (cell.run_dir / "failed.json").exists()  # not this attempt's to clear


def test_a_run_another_engine_finishes_is_counted_done_at_once(tiny_spec, monkeypatch):
    """The progress line counts a run another engine finished before this one reached it,
    and leaves it out of the ETA; this engine does not start it (nor show it running)."""
    import io

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))[:2]
    trained = []

    def train(config, run_dir, threads):
        trained.append(Path(run_dir))
        fake_result(cells[1].run_dir, 7.0)  # the other engine, meanwhile
        return {"status": "finished", "normalized_score": 1.0}

    monkeypatch.setattr(executors, "train_cell", train)
    clock = itertools.count(step=600)  # ten minutes a reading: a run left in shows in the ETA
    monkeypatch.setattr(sweep.time, "monotonic", lambda: next(clock))
    stream = io.StringIO()
    counts = sweep.run_grid(cells, stream=stream, threads=1, heartbeat_s=3600)
    assert trained == [cells[0].run_dir]
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    lines = stream.getvalue().splitlines()
    first = next(line for line in lines if line.endswith(f"{cells[0].run_label}: finished, "
                                                           "score 1.0"))
    assert first.startswith("[grid] 2/2 done, 0 running, 0 failed, ETA 0 min")
    assert sum(line.endswith(": started") for line in lines) == 1
    assert lines[-1].startswith("[grid] 2/2 done, 0 running, 0 failed, ETA 0 min")
    assert lines[-1].endswith(f"{cells[1].run_label}: finished by another process")


def test_a_run_another_engine_finishes_as_this_one_starts_it_is_counted_once(tiny_spec,
                                                                             monkeypatch):
    """A run another engine finishes after this one's turn check, before its guard (the
    trainer then returns that engine's result, not trained here), counts as done once."""
    import io

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))[:2]

    def train(config, run_dir, threads):
        if Path(run_dir) == cells[0].run_dir:
            return {"status": "finished", "normalized_score": 1.0}
        fake_result(cells[1].run_dir, 7.0)  # the other engine, between the check and the guard
        return {**sweep.RunDir(run_dir).result(), "trained_here": False}

    monkeypatch.setattr(executors, "train_cell", train)
    stream = io.StringIO()
    counts = sweep.run_grid(cells, stream=stream, threads=1, heartbeat_s=3600)
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    lines = stream.getvalue().splitlines()
    assert lines[-1].startswith("[grid] 2/2 done, 0 running, 0 failed, ETA 0 min")


def test_a_run_found_training_elsewhere_is_counted_done_once_it_finishes(tiny_spec,
                                                                         monkeypatch):
    """A run this engine skipped because another was training it moves from elsewhere to
    done when that engine finishes it, on the progress line and in the counts returned."""
    import io

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    cells = expand(spec, spec.profile("smoke"))[:2]

    def train(config, run_dir, threads):
        if Path(run_dir) == cells[0].run_dir:
            return {"status": "elsewhere", "reason": "another process holds its lock"}
        fake_result(cells[0].run_dir, 7.0)  # the other engine finishes it meanwhile
        return {"status": "finished", "normalized_score": 1.0}

    monkeypatch.setattr(executors, "train_cell", train)
    stream = io.StringIO()
    counts = sweep.run_grid(cells, stream=stream, threads=1, heartbeat_s=3600)
    assert counts == {"done": 2, "running": 0, "failed": 0, "elsewhere": 0}
    lines = stream.getvalue().splitlines()
    skipped = next(line for line in lines if line.endswith("another process is training it"))
    assert skipped.startswith("[grid] 0/2 done, 0 running, 0 failed, 1 elsewhere")
    assert lines[-1].startswith("[grid] 2/2 done, 0 running, 0 failed, ETA")


def test_the_local_executor_reports_while_a_run_trains(tiny_spec):
    import io

    from spot import sweep

    spec = load_spec(str(tiny_spec))
    stream = io.StringIO()
    cells = expand(spec, spec.profile("smoke"))[:1]
    assert sweep.run_grid(cells, stream=stream, threads=1, heartbeat_s=0.2)["done"] == 1
    lines = stream.getvalue().splitlines()
    finished = next(i for i, line in enumerate(lines) if ": finished, score" in line)
    assert lines[1].endswith(": started") and finished > 2
    assert all(" | " not in line for line in lines[2:finished])  # heartbeats while it trained


def test_a_report_with_paper_values_names_the_papers_seeds_and_file(tiny_spec):
    from spot.report import build_report

    markdown = (build_report(load_spec("spot_td3bc"), "quick") / "report.md").read_text()
    assert "| seeds | 0, 1 (2; the paper used 5) |" in markdown
    assert "below it the paper's value and the difference" in markdown
    assert "and\n`reproductions/paper/table7_ablation.csv`." in markdown


def test_packed_seeds_train_as_one_run_and_are_reported_seed_by_seed(tiny_spec, capsys):
    from spot.report import build_report, collect

    assert main(["reproduce", str(tiny_spec), "--profile", "smoke", "--methods", "td3_bc",
                 "--members", "2"]) == 0
    progress = capsys.readouterr().err
    assert "td3_bc hopper-random s0-1: finished" in progress and "1/1 done" in progress
    runs = [p.name for p in (tiny_spec.parent / "runs").iterdir()]
    assert len(runs) == 1 and runs[0].startswith("td3_bc-hopper-random-s0-1-")
    result = json.loads((tiny_spec.parent / "runs" / runs[0] / "result.json").read_text())
    assert [m["seed"] for m in result["members"]] == [0, 1]

    spec = load_spec(str(tiny_spec))
    frame = collect(spec, "smoke", members=2)
    rows = frame[(frame["method"] == "td3_bc") & (frame["dataset"] == "hopper-random")]
    assert list(rows["seed"]) == [0, 1] and list(rows["status"]) == ["finished"] * 2
    assert list(rows["score"]) == [m["final_score"] for m in result["members"]]
    assert rows["score"].iloc[0] != rows["score"].iloc[1]  # two learners, not one copied
    # Unpacked, the same grid has no finished td3_bc runs: packed runs are other runs.
    assert collect(spec, "smoke")["status"].eq("pending").sum() == 4
    markdown = (build_report(spec, "smoke", members=2) / "report.md").read_text()
    assert "| seeds | 0, 1 (2; trained 2 to a run on the member axis) |" in markdown
    assert "Built by `spot report tiny --profile smoke --members 2`" in markdown
    # Without the --members it trained with, `spot report` finds none of the grid's runs: it
    # says so and leaves the report as it was.
    capsys.readouterr()
    assert main(["report", str(tiny_spec), "--profile", "smoke"]) == 2
    assert "its one run directory is another config's" in capsys.readouterr().err
    assert (tiny_spec.parent / "reports" / "tiny" / "smoke" / "report.md").read_text() == markdown


def test_packed_seeds_must_be_consecutive(tiny_spec):
    tiny_spec.write_text(TINY.replace("seeds: [0, 1]", "seeds: [0, 2]\n    members: 2"))
    with pytest.raises(SpotError, match=r"must be consecutive .*got \[0, 2\]"):
        load_spec(str(tiny_spec))


def test_the_device_is_not_part_of_a_runs_identity(tiny_spec, capsys):
    import torch

    spec = load_spec(str(tiny_spec))
    on_cpu = expand(spec, spec.profile("smoke"))
    on_gpu = expand(spec, spec.profile("smoke"), device="cuda")
    assert [c.run_dir for c in on_cpu] == [c.run_dir for c in on_gpu]
    assert on_gpu[0].config["train"]["device"] == "cuda"
    if not torch.cuda.is_available():
        assert main(["reproduce", str(tiny_spec), "--profile", "smoke", "--device",
                     "cuda"]) == 2
        assert "no CUDA GPU is available here" in capsys.readouterr().err


def _fake_regression_grid(monkeypatch, tmp_path, scores: dict[str, float]) -> list[dict]:
    """check_regression with its grid replaced by ``scores`` (key -> score) and its expected
    file under ``tmp_path``; returns the environment each grid run saw."""
    import pandas as pd

    from spot import regression, report

    seen = []

    def run_grid(cells, **kwargs):
        seen.append({k: os.environ.get(k) for k in ("SPOT_RUNS_DIR", "SPOT_DATA_DIR")})

    def collect(spec, profile):
        rows = [dict(zip(("method", "dataset", "seed"), key.split("/"), strict=True), score=score)
                for key, score in scores.items()]
        return pd.DataFrame([r | {"seed": int(r["seed"].removeprefix("seed"))} for r in rows])

    monkeypatch.setattr(regression, "run_grid", run_grid)
    monkeypatch.setattr(report, "collect", collect)
    monkeypatch.setattr(regression, "REPRODUCTIONS", tmp_path)
    return seen


def test_check_regression_fails_a_score_out_of_band_missing_or_unscored(
        monkeypatch, tmp_path, capsys):
    from spot.regression import check_regression

    expected = {"spot/hopper-medium/seed0": 40.0, "td3_bc/hopper-medium/seed0": 30.0}
    (tmp_path / "regression_expected.json").write_text(json.dumps(expected))
    tolerance = load_spec("regression").regression["tolerance"]
    seen = _fake_regression_grid(monkeypatch, tmp_path, {
        "spot/hopper-medium/seed0": 40.0 + tolerance - 0.5,
        "td3_bc/hopper-medium/seed0": 30.0 - tolerance + 0.5})
    assert check_regression() == 0
    # The grid trains and finds its data and behaviour models in fresh directories, never the
    # user's cache, where a dataset or model from older code could make it pass.
    assert seen[0]["SPOT_DATA_DIR"] != os.environ.get("SPOT_DATA_DIR")
    assert Path(seen[0]["SPOT_DATA_DIR"]).parent == Path(seen[0]["SPOT_RUNS_DIR"]).parent
    assert not Path(seen[0]["SPOT_DATA_DIR"]).parent.exists()  # removed afterwards
    assert "passed (2/2 in band)" in capsys.readouterr().err

    for scores, why in [
            ({"spot/hopper-medium/seed0": 40.0 + tolerance + 0.5,
              "td3_bc/hopper-medium/seed0": 30.0}, "OUT OF BAND"),
            ({"spot/hopper-medium/seed0": float("nan"),
              "td3_bc/hopper-medium/seed0": 30.0}, "OUT OF BAND"),
            ({"spot/hopper-medium/seed0": 40.0}, "the grid no longer has this cell"),
            ({"spot/hopper-medium/seed0": 40.0, "td3_bc/hopper-medium/seed0": 30.0,
              "spot/hopper-medium/seed1": 40.0}, "no expected score")]:
        _fake_regression_grid(monkeypatch, tmp_path, scores)
        assert check_regression() == 1, why
        captured = capsys.readouterr()
        assert why in captured.out and "FAILED" in captured.err


def test_check_regression_update_refuses_to_record_a_missing_score(monkeypatch, tmp_path):
    from spot.regression import check_regression

    path = tmp_path / "regression_expected.json"
    _fake_regression_grid(monkeypatch, tmp_path, {"spot/hopper-medium/seed0": float("nan"),
                                                  "td3_bc/hopper-medium/seed0": 31.23456})
    with pytest.raises(SpotError, match="no score for spot/hopper-medium/seed0"):
        check_regression(update=True)
    assert not path.exists()
    _fake_regression_grid(monkeypatch, tmp_path, {"spot/hopper-medium/seed0": 41.0,
                                                  "td3_bc/hopper-medium/seed0": 31.23456})
    assert check_regression(update=True) == 0
    assert json.loads(path.read_text()) == {"spot/hopper-medium/seed0": 41.0,
                                            "td3_bc/hopper-medium/seed0": 31.2346}


def test_late_scores_say_when_they_are_the_whole_run():
    import dataclasses

    spec = load_spec("table7")
    quick = spec.profile("quick")
    assert quick.late_span() == "all 10 of its evaluations (the whole run)"
    # Its AntMaze rows have other data and fewer episodes, and the same evaluations.
    assert spec.profile("smoke").late_span() == "all 2 of its evaluations (the whole run)"
    assert spec.profile("paper").late_span() == (
        "its last 10 evaluations (its last 50,000 steps); on antmaze rows its last 10 "
        "evaluations (its last 500,000 steps)")
    assert dataclasses.replace(quick, eval_every=60_000).late_span() == (
        "its only evaluation (the whole run)")
    # Evaluations at 4k, 8k, ..., 48k and at the end, 50k: the last 10 start after 12k.
    assert dataclasses.replace(quick, eval_every=4_000).late_span() == (
        "its last 10 evaluations (its last 38,000 steps)")


def test_a_run_resumed_on_another_machine_names_both():
    from spot.report import _machines

    xeon = {"platform": "Linux", "processor": "Intel(R) Xeon(R)", "cpu_capability": "AVX512",
            "threads": 1, "torch": "2.13.0+cpu"}
    epyc = xeon | {"processor": "AMD EPYC", "cpu_capability": "AVX2"}
    line = _machines({"segments": [xeon, epyc], "machine": epyc})
    assert line.count(" + ") == 1 and "Xeon" in line.split(" + ")[0] and "EPYC" in line
    assert _machines({"segments": [epyc], "machine": epyc}) == line.split(" + ")[1]


def test_a_profile_on_substituted_data_shows_the_paper_without_a_difference():
    """Smoke trains every row on random data: a difference from the paper would mean nothing."""
    import pandas as pd

    from spot.report import summarize

    spec = load_spec("table7")
    frame = pd.DataFrame([{"dataset": "hopper-medium", "method": "spot", "seed": seed,
                           "status": "finished", "score": 10.0 + seed} for seed in (0, 1)])
    compared = summarize(spec, frame).set_index("method").loc["spot"]
    assert compared["paper_mean"] == 86.0 and compared["difference"] == 10.5 - 86.0
    assert compared["std"] == 0.5  # the population std
    reference = summarize(spec, frame, compare=False).set_index("method").loc["spot"]
    assert reference["paper_mean"] == 86.0 and pd.isna(reference["difference"])


def test_the_smoke_report_gives_no_difference_from_the_paper(tiny_spec, monkeypatch):

    from spot import report

    spec = load_spec("table7")
    smoke, quick = spec.profile("smoke"), spec.profile("quick")
    assert not smoke.trains_rows_on_their_own_data() and quick.trains_rows_on_their_own_data()
    collect = report.collect

    def scored(spec, profile_name, members=None):  # every locomotion cell finished at 10.0
        frame = collect(spec, profile_name, members)
        locomotion = frame["status"] != "skipped"
        frame.loc[locomotion, ["status", "score"]] = ["finished", 10.0]
        return frame

    monkeypatch.setattr(report, "collect", scored)
    for profile, compared in ((smoke, False), (quick, True)):
        markdown = (report.build_report(spec, profile.name) / "report.md").read_text()
        # SPOT on hopper-medium, beside the paper's
        assert re.search(r"\| 10\.0[^|<]*<br>paper 86\.0", markdown)
        assert ("Δ -76.0" in markdown) is compared
        assert ("on the same rows" in markdown) is compared
        assert ("no difference is given" in markdown) is not compared
        assert ("differences from the paper mix" in markdown) is compared


def test_building_a_report_never_imports_the_trainer(tiny_spec):
    """Reports read run directories: the machine and commit they print come from
    `spot.machine`, a run's config from `spot.config`, never from the trainer."""
    spec = load_spec(str(tiny_spec))
    fake_result(expand(spec, spec.profile("smoke"))[0].run_dir, 5.0)
    code = ("import sys\nfrom spot.report import build_report\nfrom spot.spec import load_spec\n"
            f"build_report(load_spec({str(tiny_spec)!r}), 'smoke')\n"
            "print(sorted(m for m in sys.modules if m.startswith('spot.train')))")
    done = subprocess.run([sys.executable, "-c", code], cwd=tiny_spec.parent, check=True,
                          capture_output=True, text=True)
    assert done.stdout.strip() == "[]"
    assert (tiny_spec.parent / "reports" / "tiny" / "smoke" / "report.md").is_file()


def test_the_aggregates_figure_goes_once_the_report_no_longer_shows_it(tiny_spec):
    from spot.report import build_report

    spec = load_spec(str(tiny_spec))
    cells = [c for c in expand(spec, spec.profile("smoke")) if not c.skipped]
    for i, cell in enumerate(cells):
        fake_result(cell.run_dir, 10.0 + i, members=[
            {"member": 0, "seed": cell.seed, "diverged": False, "diverged_at": None,
             "final_score": 10.0 + i, "last10_score": 10.0 + i}])
    out = build_report(spec, "smoke")
    assert "aggregates.png" in (out / "report.md").read_text()
    assert (out / "aggregates.png").stat().st_size > 1000
    (cells[0].run_dir / "result.json").unlink()  # a row with an unfinished run: no statistics
    build_report(spec, "smoke")
    assert "aggregates.png" not in (out / "report.md").read_text()
    assert not (out / "aggregates.png").exists()


def test_a_profiles_findings_are_in_its_report_and_bad_ones_refused(tiny_spec):
    from spot.report import build_report

    findings = ('findings:\n  smoke:\n    - "TD3+BC on hopper-random: checked the\n'
                '      actor loss, found it flat."\n')
    tiny_spec.write_text(TINY + findings)
    out = build_report(load_spec(str(tiny_spec)), "smoke")
    markdown = (out / "report.md").read_text()
    assert ("## What was checked and found\n\n- TD3+BC on hopper-random: checked the actor "
            "loss, found it flat.") in markdown
    assert (out / "report.pdf").stat().st_size > 0  # built (its compressed text not read)
    for bad, message in (('findings:\n  quick: ["x"]\n', "findings for 'quick', not a profile"),
                         ('findings:\n  smoke: "x"\n', "findings.smoke must be a list")):
        tiny_spec.write_text(TINY + bad)
        with pytest.raises(SpotError, match=message):
            load_spec(str(tiny_spec))


def test_a_lock_held_by_another_process_is_seen_without_taking_it(tmp_path):
    import subprocess
    import sys

    from spot.runs import exclusive_lock, lock_held

    path = tmp_path / "train.lock"
    assert lock_held(path) is False  # no file: nothing holds it, and none is created
    assert not path.exists()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, sys, time; handle = open(sys.argv[1], 'a'); "
         "fcntl.flock(handle, fcntl.LOCK_EX); print(flush=True); time.sleep(60)", str(path)],
        stdout=subprocess.PIPE, text=True)
    try:
        holder.stdout.readline()  # it holds the lock
        assert lock_held(path) is True
        with exclusive_lock(path, wait=False) as got:
            assert not got  # held indeed; the probe above took nothing
    finally:
        holder.kill()
        holder.wait()
    assert lock_held(path) is False
    with exclusive_lock(path, wait=False) as got:
        assert got
