"""pytest-benchmark suite over the functions behind ``spot bench`` (run: ``tox -e bench``).

Each benchmark round is one gradient step of the whole K-member learner (``train_step``) or one
deterministic action at batch 1 (``inference``). With ``SPOT_REFERENCE_STEP`` pointing at a
``reference_step.py`` (the conventional implementation the speed goals are measured against),
the reference's steps are benchmarked in the same session, so the saved JSON holds both sides
of every ratio.
"""
from __future__ import annotations

import importlib.util
import itertools
import os

import numpy as np
import pytest
import torch

from spot import bench

ROUNDS = int(os.environ.get("SPOT_BENCH_ROUNDS", "200"))


def _run(benchmark, step, warmup: int = 20):
    for iteration in range(warmup):
        step(iteration)
    counter = itertools.count(warmup)
    benchmark.pedantic(lambda: step(next(counter)), rounds=ROUNDS, iterations=1,
                       warmup_rounds=0)


@pytest.mark.parametrize("members", [1, 4])
@pytest.mark.parametrize("algo", ["spot", "td3_bc", "sac", "vae", "bcq", "emaq", "plas", "bear",
                                  "cql", "bc"])
def test_train_step(benchmark, algo, members):
    setup = bench.make_step(algo, "halfcheetah", members)
    benchmark.extra_info |= {"algo": algo, "members": members, "threads": torch.get_num_threads()}
    _run(benchmark, setup.step)


@pytest.mark.parametrize("algo", ["spot", "td3_bc", "bcq", "emaq", "plas", "bear", "cql", "bc"])
def test_inference(benchmark, algo):
    select_action = bench.acting_policy(algo, "halfcheetah", torch.device("cpu"))
    state = np.zeros(17, dtype=np.float32)
    benchmark.extra_info |= {"algo": algo, "batch": 1}
    benchmark.pedantic(select_action, args=(state,), rounds=20 * ROUNDS, warmup_rounds=100)


def _reference():
    path = os.environ.get("SPOT_REFERENCE_STEP")
    if not path:
        pytest.skip("set SPOT_REFERENCE_STEP to reference_step.py to benchmark it alongside")
    spec = importlib.util.spec_from_file_location("reference_step", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("algo", ["spot", "td3_bc", "vae"])
def test_reference_step(benchmark, algo):
    reference = _reference()
    torch.manual_seed(0)
    obs_dim, act_dim = reference.SHAPES["halfcheetah"]
    data = reference.make_data(1_000_000, obs_dim, act_dim, "cpu")
    models = reference.build(algo, obs_dim, act_dim, "cpu")
    benchmark.extra_info |= {"algo": algo, "members": 1, "reference": True}
    _run(benchmark, lambda it: reference.step(algo, models, data, it, 256))


@pytest.mark.parametrize("algo", ["bcq", "emaq", "plas", "bear", "cql", "bc"])
def test_conventional_step(benchmark, algo):
    """BCQ, EMaQ, PLAS, BEAR, CQL and BC written the conventional way
    (benchmarks/conventional_step.py), in the same session as the suite's steps."""
    path = os.path.join(os.path.dirname(__file__), "conventional_step.py")
    spec = importlib.util.spec_from_file_location("conventional_step", path)
    conventional = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(conventional)
    torch.manual_seed(0)
    np.random.seed(0)
    obs_dim, act_dim = conventional.SHAPES["halfcheetah"]
    data = conventional.make_data(1_000_000, obs_dim, act_dim)
    models = conventional.build(algo, obs_dim, act_dim, "cpu")
    benchmark.extra_info |= {"algo": algo, "members": 1, "conventional": True}
    _run(benchmark, lambda it: conventional.step(algo, models, data, conventional.BATCH[algo],
                                                 "cpu"))
