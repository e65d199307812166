"""The reports' statistics across rows (spot.report.stats): rliable's estimators, a complete
(seeds x rows) matrix per method, and results that a rebuilt report repeats exactly."""
import itertools

import numpy as np
import pandas as pd
import pytest
from rliable import library, metrics

from spot.report import stats


def _frame(scores: dict[tuple[str, str], list[float | None]]) -> pd.DataFrame:
    """Cells of a report: (dataset, method) -> one score per seed (None: diverged)."""
    rows = []
    for (dataset, method), values in scores.items():
        for seed, score in enumerate(values):
            rows.append({"dataset": dataset, "method": method, "seed": seed,
                         "status": "finished" if score is not None else "diverged",
                         "score": np.nan if score is None else score, "reason": None})
    return pd.DataFrame(rows)


def test_the_vectorised_estimators_are_rliables():
    rng = np.random.default_rng(3)
    # rounded, so that runs tie within and across methods
    x, y = rng.normal(50, 10, (3, 7)).round(-1), rng.normal(45, 10, (4, 7)).round(-1)
    assert stats.probability_of_improvement(x, y) == pytest.approx(
        metrics.probability_of_improvement(x, y), abs=1e-12)
    assert stats.probability_of_improvement(x, x) == pytest.approx(0.5)
    taus = np.linspace(0, 100, 41)
    np.testing.assert_allclose(stats.score_profile(x, taus),
                               library.score_distributions(x, taus))


def test_a_row_with_a_diverged_run_is_left_out_and_named():
    frame = _frame({("a", "m1"): [10, 20], ("a", "m2"): [30, 40],
                    ("b", "m1"): [50, None], ("b", "m2"): [60, 70],
                    ("c", "m1"): [1, 2], ("c", "m2"): [3, 4]})
    matrices, rows, left_out = stats.score_matrices(frame, [("m1", "M1"), ("m2", "M2")],
                                                    ["a", "b", "c"])
    assert rows == ["a", "c"]
    assert left_out == ["b (M1: 1 diverged)"]
    np.testing.assert_array_equal(matrices["M1"], [[10, 1], [20, 2]])
    np.testing.assert_array_equal(matrices["M2"], [[30, 3], [40, 4]])


def test_a_row_no_method_ran_is_named_once():
    frame = _frame({("a", "m1"): [1, 2], ("a", "m2"): [3, 4]})
    frame = pd.concat([frame, pd.DataFrame(
        [{"dataset": "z", "method": m, "seed": s, "status": "skipped", "score": np.nan,
          "reason": "not run: no AntMaze data"} for m in ("m1", "m2") for s in (0, 1)])])
    _, rows, left_out = stats.score_matrices(frame, [("m1", "M1"), ("m2", "M2")], ["a", "z"])
    assert rows == ["a"]
    assert left_out == ["z (every method: 2 not run: no AntMaze data)"]


def test_methods_missing_the_same_on_a_row_are_named_together():
    frame = _frame({("a", "m1"): [1, 2], ("a", "m2"): [3, 4], ("a", "m3"): [5, 6]})
    frame = pd.concat([frame, pd.DataFrame(
        [{"dataset": "z", "method": m, "seed": s, "status": "skipped", "score": np.nan,
          "reason": "not in the quick profile"} for m in ("m1", "m2") for s in (0, 1)]
        + [{"dataset": "z", "method": "m3", "seed": s, "status": status, "score": score,
            "reason": None}
           for s, status, score in ((0, "finished", 0.0), (1, "pending", np.nan))])])
    methods = [("m1", "M1"), ("m2", "M2"), ("m3", "M3")]
    _, rows, left_out = stats.score_matrices(frame, methods, ["a", "z"])
    assert rows == ["a"]
    assert left_out == ["z (M1, M2: 2 not in the quick profile; M3: 1 pending)"]


def test_aggregates_repeat_exactly_and_leave_numpys_generator_alone():
    rng = np.random.default_rng(0)
    frame = _frame({(d, m): list(rng.normal(50 if m == "m1" else 40, 5, 3))
                    for d, m in itertools.product("abcd", ("m1", "m2"))})
    methods = [("m1", "M1"), ("m2", "M2")]
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = stats.aggregate(frame, methods, list("abcd"), reps=200)
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    second = stats.aggregate(frame, methods, list("abcd"), reps=200)
    pd.testing.assert_frame_equal(first.estimates, second.estimates)
    pd.testing.assert_frame_equal(first.improvement, second.improvement)
    iqm = first.estimates.set_index(["method", "statistic"])
    assert iqm.loc[("M1", "IQM"), "point"] == pytest.approx(
        metrics.aggregate_iqm(stats.score_matrices(frame, methods, list("abcd"))[0]["M1"]))
    for r in first.estimates.itertuples():
        assert r.low <= r.point <= r.high
    poi = first.improvement.set_index(["x", "y"])
    assert poi.loc[("M1", "M2"), "point"] + poi.loc[("M2", "M1"), "point"] == pytest.approx(1)
    # M1 is 10 points better on every row with a spread of 5: the interval says so
    assert poi.loc[("M1", "M2"), "low"] > 0.5
    assert "M1 over M2" in stats.conclusion(first)
    assert "no difference between methods is established" in stats.conclusion(first)


def test_one_seed_allows_no_comparison():
    frame = _frame({("a", "m1"): [10], ("a", "m2"): [20], ("b", "m1"): [5], ("b", "m2"): [9]})
    result = stats.aggregate(frame, [("m1", "M1"), ("m2", "M2")], ["a", "b"], reps=50)
    assert result.seeds == 1
    assert "cannot say whether any two methods differ" in stats.conclusion(result)


def test_one_run_per_row_gives_rliable_s_own_degenerate_interval_without_resampling():
    from rliable import library, metrics

    rng = np.random.default_rng(3)
    scores = {"M1": rng.normal(50, 10, (1, 4)), "M2": rng.normal(40, 10, (1, 4))}
    pairs = {"M1\tM2": (scores["M1"], scores["M2"])}
    taus = np.linspace(0, 100, 11)
    for entries, function in ((scores, lambda s: np.array([metrics.aggregate_iqm(s)])),
                              (scores, lambda s: stats.score_profile(s, taus)),
                              (pairs, stats.probability_of_improvement)):
        ours = stats.interval_estimates(entries, function, reps=50)
        theirs = library.get_interval_estimates(entries, function, reps=50)
        for key in entries:
            np.testing.assert_allclose(np.ravel(ours[0][key]), np.ravel(theirs[0][key]))
            np.testing.assert_allclose(np.ravel(ours[1][key]), np.ravel(theirs[1][key]))


def test_no_complete_row_gives_no_statistics():
    frame = _frame({("a", "m1"): [None, 1.0], ("a", "m2"): [2.0, 3.0]})
    result = stats.aggregate(frame, [("m1", "M1"), ("m2", "M2")], ["a"])
    assert result.empty and result.left_out == ["a (M1: 1 diverged)"]


def test_five_seeds_name_the_pairs_that_differ():
    rng = np.random.default_rng(1)
    frame = _frame({(d, m): list(rng.normal(60 if m == "m1" else 40, 5, 5))
                    for d, m in itertools.product("abc", ("m1", "m2"))})
    result = stats.aggregate(frame, [("m1", "M1"), ("m2", "M2")], list("abc"), reps=200)
    assert result.seeds == 5
    assert stats.conclusion(result).endswith(
        "differs at about the 95% level where its probability-of-improvement interval "
        "excludes 0.5: M1 over M2.")
