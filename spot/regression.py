"""`spot check-regression`: rerun a small fixed-seed grid and compare scores with committed ones.

The grid trains in a fresh temporary runs directory and makes its data and behaviour models in
a fresh temporary data directory every time, so a finished run, a dataset or a fitted
behaviour model left over from older code can never make the check pass (the cost: 10k rows
from the shipped policy and a small behaviour model, seconds). It trains on one thread: the
float sums of a multi-threaded matrix multiply depend on the thread count, and the scores
should not depend on the machine's core count, only (within the band) on its CPU's
arithmetic.
"""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from unittest import mock

from spot.errors import SpotError
from spot.paths import REPRODUCTIONS
from spot.runs import atomic_write_text
from spot.spec import Spec, load_spec
from spot.sweep import expand, run_grid


def check_regression(name: str = "regression", profile: str = "smoke", executor: str = "local",
                     jobs: int = 1, update: bool = False) -> int:
    from spot.report import collect

    spec = load_spec(name)
    if not isinstance(spec, Spec):
        raise SpotError(f"{spec.name} is a measurement spec ({spec.kind}); check-regression "
                        "takes a grid of training runs with a 'regression' block")
    settings = spec.regression
    if "expected_file" not in settings or "tolerance" not in settings:
        raise SpotError(f"{spec.path}: 'regression' needs tolerance and expected_file")
    expected_path = REPRODUCTIONS / settings["expected_file"]
    expected = json.loads(expected_path.read_text()) if expected_path.is_file() else {}
    with (tempfile.TemporaryDirectory(prefix="spot-regression-") as fresh,
          mock.patch.dict(os.environ, {"SPOT_RUNS_DIR": f"{fresh}/runs",
                                       "SPOT_DATA_DIR": f"{fresh}/data"})):
        run_grid(expand(spec, spec.profile(profile)), executor=executor, jobs=jobs, threads=1)
        frame = collect(spec, profile)
    actual = {f"{r.method}/{r.dataset}/seed{r.seed}": r.score for r in frame.itertuples()}
    if update:
        unscored = sorted(key for key, value in actual.items() if math.isnan(value))
        if unscored:
            raise SpotError(f"not writing {expected_path.name}: no score for "
                            f"{', '.join(unscored)} (failed, diverged or not run)")
        atomic_write_text(expected_path, json.dumps(
            {key: round(float(value), 4) for key, value in actual.items()}, indent=2,
            sort_keys=True) + "\n")
        print(f"wrote {len(actual)} expected scores to {expected_path}")
        return 0
    tolerance = settings["tolerance"]
    failures = 0
    for key, value in sorted(actual.items()):
        want = expected.get(key)
        if want is None:
            verdict, failures = "no expected score (run with --update)", failures + 1
        elif not abs(value - want) <= tolerance:
            verdict, failures = f"OUT OF BAND (expected {want:.2f} ± {tolerance})", failures + 1
        else:
            verdict = f"ok (expected {want:.2f} ± {tolerance})"
        print(f"{key:<40} {value:8.2f}  {verdict}")
    for key in sorted(set(expected) - set(actual)):
        print(f"{key:<40} {'missing':>8}  the grid no longer has this cell")
        failures += 1
    print(f"regression check: {'FAILED' if failures else 'passed'} "
          f"({len(actual) - failures}/{len(actual)} in band)", file=sys.stderr)
    return 1 if failures else 0
