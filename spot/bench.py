"""Benchmarks: gradient steps per second and inference latency, as users and ``tox -e bench``
run them.

``train_step`` times exactly what the trainer runs per offline step: a minibatch drawn on the
device (independent indices per member) and the agent's ``update``, with the metrics left on
the device (the trainer reduces them every ``log_every`` steps). ``vae`` times one step of the
behaviour model's fit. Data are synthetic, of the environment's shapes and a D4RL file's size
(1M rows), so no dataset is needed. ``inference`` times the deterministic action at batch 1,
numpy state in and numpy action out as an environment loop calls it, and one full 1000-step
trajectory in the simulator (the measurement behind the paper's Figure 3).

Compare rates only as ratios measured on one machine in one run; these machines are shared.
"""
from __future__ import annotations

import platform
import time
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch

from spot.agents import algorithm
from spot.behavior import BehaviorConfig, make_behavior_model
from spot.config import PRECISIONS, config_from_dict
from spot.envs import env_info, make_env
from spot.errors import SpotError
from spot.machine import timing_context
from spot.nets import adam
from spot.train import Trainer, autocast, update_context


@dataclass
class StepSetup:
    """A learner, its sampler and the step function the benchmark times."""

    step: callable
    members: int
    device: torch.device
    batch: int


def synthetic_tensors(rows: int, obs_dim: int, act_dim: int, max_action: float,
                      device: torch.device, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random data in the trainer's on-device layout (``spot.online.BUFFER_FIELDS`` order)."""
    generator = torch.Generator().manual_seed(seed)
    fields = (torch.randn(rows, obs_dim, generator=generator),
              (torch.rand(rows, act_dim, generator=generator) * 2 - 1) * max_action,
              torch.randn(rows, generator=generator),
              torch.randn(rows, obs_dim, generator=generator),
              torch.zeros(rows), torch.zeros(rows))
    return tuple(f.to(device) for f in fields)


def make_step(algo: str, env: str = "halfcheetah", members: int = 1, device: str = "cpu",
              precision: str = "fp32", compile: bool = False, dataset_size: int = 1_000_000,
              overrides: dict | None = None, compile_mode: str = "default") -> StepSetup:
    """The step function of ``algo`` (an algorithm name, or ``vae`` for the behaviour model)."""
    if precision not in PRECISIONS:
        raise SpotError(f"unknown precision {precision!r}; known: {', '.join(PRECISIONS)}")
    info = env_info(env)
    device = torch.device(device)
    tensors = synthetic_tensors(dataset_size, info.obs_dim, info.act_dim, info.max_action,
                                device)
    if algo == "vae":
        config = config_from_dict(BehaviorConfig, overrides or {}, "vae config")
        model = make_behavior_model(members, info.obs_dim, info.act_dim, info.max_action,
                                    config).to(device)
        optimizer = adam(model.parameters(), lr=config.lr)
        observations, actions = tensors[0], tensors[1]

        def step(iteration: int):
            indices = torch.randint(dataset_size, (members, config.batch_size), device=device)
            with autocast(device, precision):
                loss = model.loss(observations[indices], actions[indices])
            optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            optimizer.step()
            return {"loss": loss.detach()}

        return StepSetup(step, members, device, config.batch_size)
    agent_cls = algorithm(algo)
    agent_config = config_from_dict(agent_cls.Config, (overrides or {}) | (
        {"compile": True, "compile_mode": compile_mode} if compile else {}), f"{algo} config")
    agent = agent_cls(agent_config, info.obs_dim, info.act_dim, info.max_action, members,
                      device)
    sample = partial(Trainer._sample, tensors, members, agent_config.batch_size)

    def step(iteration: int):
        with update_context(device, precision, agent_config):  # as the trainer runs it
            return agent.update(sample(), iteration)

    return StepSetup(step, members, device, agent_config.batch_size)


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_steps(setup: StepSetup, steps: int, warmup: int = 50,
               min_seconds: float = 0.0) -> float:
    """Gradient steps per second of the whole K-member learner, over ``steps`` steps after the
    warm-up, or more until ``min_seconds`` have passed (a steady reading of a slow learner
    and a fast one alike)."""
    for iteration in range(warmup):
        setup.step(iteration)
    _synchronize(setup.device)
    started, timed = time.perf_counter(), 0
    while timed < steps or time.perf_counter() - started < min_seconds:
        setup.step(warmup + timed)
        timed += 1
    _synchronize(setup.device)
    return timed / (time.perf_counter() - started)


def _context(device: str) -> dict:
    context = timing_context(device)
    context["machine"] = context.pop("processor") or platform.machine()
    return context


def train_step(algo: str, env: str = "halfcheetah", members: int = 1, steps: int = 1000,
               warmup: int = 50, device: str = "cpu", precision: str = "fp32",
               compile: bool = False, compile_mode: str = "default",
               overrides: dict | None = None) -> dict:
    setup = make_step(algo, env, members, device, precision, compile,
                      overrides=overrides, compile_mode=compile_mode)
    rate = time_steps(setup, steps, warmup)
    return {"benchmark": "train-step", "algo": algo, "env": env, "members": members,
            "precision": precision, "compile": compile and compile_mode, "batch": setup.batch,
            "steps": steps, "settings": overrides or {},
            "it_per_s": round(rate, 2)} | _context(device)


def acting_policy(algo: str, env: str, device: torch.device, overrides: dict | None = None):
    """The deterministic acting path of a fresh ``algo`` agent, numpy state in and numpy action
    out as an environment loop calls it (weights do not change its timing)."""
    info = env_info(env)
    agent_cls = algorithm(algo)
    config = config_from_dict(agent_cls.Config, overrides or {}, f"{algo} config")
    agent = agent_cls(config, info.obs_dim, info.act_dim, info.max_action, 1, device)

    def select_action(observation: np.ndarray) -> np.ndarray:
        obs = torch.as_tensor(observation, dtype=torch.float32, device=device).view(1, 1, -1)
        return agent.act(obs).cpu().numpy().reshape(-1)

    return select_action


def inference(algo: str, env: str = "halfcheetah", calls: int = 2000, warmup: int = 100,
              device: str = "cpu", seed: int = 0) -> dict:
    """Per-action latency at batch 1, and the wall time of one 1000-step trajectory."""
    device_ = torch.device(device)
    select_action = acting_policy(algo, env, device_)
    state = np.random.default_rng(seed).standard_normal(env_info(env).obs_dim).astype(
        np.float32)
    for _ in range(warmup):
        select_action(state)
    started = time.perf_counter()
    for _ in range(calls):
        select_action(state)
    latency = (time.perf_counter() - started) / calls
    simulator = make_env(env)
    try:
        observation, _ = simulator.reset(seed=seed)
        started = time.perf_counter()
        length = 0
        for length in range(1, env_info(env).max_episode_steps + 1):  # noqa: B007
            observation, _, terminated, truncated, _ = simulator.step(select_action(observation))
            if terminated or truncated:
                break
        trajectory = time.perf_counter() - started
    finally:
        simulator.close()
    return {"benchmark": "inference", "algo": algo, "env": env, "batch": 1, "calls": calls,
            "us_per_action": round(latency * 1e6, 2), "trajectory_steps": length,
            "trajectory_s": round(trajectory, 4)} | _context(device)


def _run_json(command: list[str]) -> dict:
    import json
    import subprocess

    completed = subprocess.run(command, capture_output=True, text=True)
    if completed.returncode != 0:
        raise SpotError(f"{' '.join(command[:3])}: failed: {completed.stderr.strip()[-300:]}")
    return json.loads(completed.stdout.strip().splitlines()[-1])


def compare_with_reference(reference: str, algos: list[str], env: str = "halfcheetah",
                           steps: int = 500, rounds: int = 3, threads: int | None = None,
                           precision: str = "fp32", compile: bool = False) -> list[dict]:
    """Suite and reference steps per second, each in its own process, alternating ``rounds``
    times per algorithm; the ratio is of the medians."""
    import sys
    from pathlib import Path

    if not Path(reference).is_file():
        raise SpotError(f"{reference}: no such reference script")
    thread_args = ["--threads", str(threads)] if threads else []
    rows = []
    for algo in algos:
        suite, ref = [], []
        for _ in range(rounds):
            ref.append(_run_json([sys.executable, reference, "--algo", algo, "--env", env,
                                  "--steps", str(steps), "--json", *thread_args])["it_per_s"])
            suite.append(_run_json([
                sys.executable, "-m", "spot.cli", "bench", "train-step", "--algo", algo,
                "--env", env, "--steps", str(steps), "--precision", precision, "--json",
                *(["--compile"] if compile else []), *thread_args])["it_per_s"])
        rows.append({"algo": algo, "env": env, "precision": precision, "compile": compile,
                     "suite_it_per_s": float(np.median(suite)),
                     "reference_it_per_s": float(np.median(ref)),
                     "ratio": round(float(np.median(suite) / np.median(ref)), 3),
                     "suite_runs": suite, "reference_runs": ref} | _context("cpu"))
    return rows
