"""One trainer for every algorithm: gradient steps, evaluation, metrics, checkpoints, resume.

A run is a directory (see `spot.runs`). Training state is checkpointed at every evaluation (and
every ``checkpoint_every`` steps) together with the metric rows written so far and every RNG
state, so a run killed at any point and restarted with the same config continues from its last
checkpoint and ends with the same metrics, bit for bit, as a run that was never interrupted.
Metrics are averaged on the device over ``log_every`` steps; nothing synchronises with the host
in between.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import platform
import random
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from spot import data
from spot.agents import Batch, algorithm
from spot.config import config_from_dict
from spot.envs import env_info
from spot.errors import SpotError
from spot.evaluate import Evaluator
from spot.normalization import StateNormalizer
from spot.runs import RunDir, atomic_torch_save, atomic_write_text

EVAL_COLUMNS = ("eval_return", "eval_return_std", "eval_score", "eval_score_std")


@dataclass
class TrainConfig:
    algo: str
    dataset: str
    dataset_size: int | None = None
    view: str = "qlearning"
    steps: int = 1_000_000
    seed: int = 0
    members: int = 1
    eval_every: int = 5000
    eval_episodes: int = 10
    log_every: int = 1000
    checkpoint_every: int | None = None
    device: str = "cpu"
    divergence_threshold: float = 1e6

    def __post_init__(self):
        for name in ("steps", "members", "eval_every", "eval_episodes", "log_every"):
            if getattr(self, name) < 1:
                raise SpotError(f"{name} must be at least 1, got {getattr(self, name)}")

    @property
    def member_seeds(self) -> list[int]:
        return [self.seed + k for k in range(self.members)]


def resolve_config(train: TrainConfig, agent_overrides: dict | None = None) -> dict:
    """The full config of a run: trainer settings and the algorithm's config with defaults."""
    agent_cls = algorithm(train.algo)
    agent_config = config_from_dict(agent_cls.Config, agent_overrides or {}, f"{train.algo} config")
    return {"train": dataclasses.asdict(train), "agent": dataclasses.asdict(agent_config)}


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state:
        torch.cuda.set_rng_state_all(state["cuda"])


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def _metrics_csv(rows: list[dict]) -> str:
    columns = ["step", "member"]
    for row in rows:
        columns += [key for key in row if key not in columns]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or None,
            "python": platform.python_version(), "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


class Trainer:
    """Trains one run (K members) into a run directory."""

    def __init__(self, config: dict, run_dir: str | Path, progress: bool = True):
        self.config = config
        self.train = config_from_dict(TrainConfig, config["train"], "train config")
        self.run = RunDir(run_dir)
        self.progress = progress

    def fit(self) -> dict:
        """Train to the end (or resume and finish); returns the contents of ``result.json``."""
        digest = self.run.claim(self.config)
        finished = self.run.result()
        if finished is not None:
            return finished
        t = self.train
        device = torch.device(t.device)
        _seed_everything(t.seed)
        dataset = data.load(t.dataset, view=t.view, size=t.dataset_size, progress=self.progress)
        info = env_info(dataset.family)
        agent_cls = algorithm(t.algo)
        agent_config = config_from_dict(agent_cls.Config, self.config["agent"])
        agent = agent_cls(agent_config, dataset.obs_dim, dataset.act_dim, info.max_action,
                          t.members, device)
        normalizer = StateNormalizer.from_observations(
            dataset.observations, enabled=agent_config.normalize_states)
        if hasattr(agent, "pretrain"):
            agent.pretrain(dataset, normalizer)

        tensors = self._to_device(dataset, normalizer, device)
        evaluator = Evaluator(dataset.family, t.eval_episodes, t.member_seeds)

        def policy(observations: np.ndarray) -> np.ndarray:
            obs = torch.as_tensor(normalizer(observations), device=device)
            return agent.act(obs).cpu().numpy()

        step, rows, elapsed = 0, [], 0.0
        diverged_at = [None] * t.members
        if self.run.checkpoint_path.is_file():
            state = torch.load(self.run.checkpoint_path, map_location=device, weights_only=False)
            if state["hash"] != digest:
                raise SpotError(f"{self.run.checkpoint_path}: checkpoint of another config")
            agent.load_state_dict(state["agent"])
            step, rows, elapsed = state["step"], state["rows"], state["elapsed_s"]
            diverged_at = state["diverged_at"]
            _set_rng_state(state["rng"])
            # metrics.csv may be ahead of the checkpoint if the run died between the two writes.
            atomic_write_text(self.run.metrics_path, _metrics_csv(rows))

        sums: dict[str, torch.Tensor] = {}
        counts: dict[str, int] = {}
        checkpoint_every = t.checkpoint_every or t.eval_every
        bar = tqdm(total=t.steps, initial=step, disable=not self.progress, unit="step",
                   desc=f"{t.algo} {dataset.name}", mininterval=1.0, dynamic_ncols=True)
        started = time.perf_counter() - elapsed
        batch_size = agent_config.batch_size
        while step < t.steps and not all(d is not None for d in diverged_at):
            indices = torch.randint(len(dataset), (t.members, batch_size), device=device)
            batch = Batch(*(tensor[indices] for tensor in tensors))
            for key, value in agent.update(batch, step).items():
                sums[key] = sums[key] + value if key in sums else value.clone()
                counts[key] = counts.get(key, 0) + 1
            step += 1
            bar.update(1)
            evaluate = step % t.eval_every == 0 or step == t.steps
            checkpoint = evaluate or step % checkpoint_every == 0
            if not (checkpoint or step % t.log_every == 0):
                continue
            means = {key: (sums[key] / counts[key]).cpu().numpy() for key in sums}
            sums.clear()
            counts.clear()
            new_rows = [{"step": step, "member": k} | {key: float(v[k]) for key, v in means.items()}
                        for k in range(t.members)]
            for k, row in enumerate(new_rows):
                values = np.array([v for key, v in row.items() if key not in ("step", "member")])
                if diverged_at[k] is None and (not np.isfinite(values).all()
                                               or abs(row.get("q_mean", 0.0))
                                               > t.divergence_threshold):
                    diverged_at[k] = step
            if evaluate:
                returns = evaluator(policy)
                scores = data.normalized_score(dataset, returns)
                for k, row in enumerate(new_rows):
                    row |= dict(zip(EVAL_COLUMNS, (returns[k].mean(), returns[k].std(),
                                                   scores[k].mean(), scores[k].std()),
                                    strict=True))
                bar.set_postfix(score=f"{np.nanmean(scores):.1f}")
            rows += new_rows
            if checkpoint or any(d is not None for d in diverged_at):
                atomic_torch_save(self.run.checkpoint_path, {
                    "hash": digest, "step": step, "agent": agent.state_dict(), "rows": rows,
                    "normalizer": normalizer.state_dict(), "diverged_at": diverged_at,
                    "elapsed_s": time.perf_counter() - started, "rng": _rng_state()})
                atomic_write_text(self.run.metrics_path, _metrics_csv(rows))
        bar.close()
        evaluator.close()
        result = self._result(dataset, rows, step, diverged_at,
                              time.perf_counter() - started)
        self.run.write_result(result)
        return result

    @staticmethod
    def _to_device(dataset: data.Dataset, normalizer: StateNormalizer, device: torch.device):
        """The dataset as float32 tensors on the device, states normalised once, in Batch order."""
        fields = (normalizer(dataset.observations), dataset.actions, dataset.rewards,
                  normalizer(dataset.next_observations), 1.0 - dataset.terminals)
        return tuple(torch.as_tensor(np.ascontiguousarray(f), device=device) for f in fields)

    def _result(self, dataset: data.Dataset, rows: list[dict], step: int,
                diverged_at: list, wall_time: float) -> dict:
        t = self.train
        members = []
        for k, seed in enumerate(t.member_seeds):
            evals = [row for row in rows if row["member"] == k and "eval_score" in row]
            last = evals[-1] if evals else {}
            members.append({
                "member": k, "seed": seed,
                "diverged": diverged_at[k] is not None, "diverged_at": diverged_at[k],
                "final_return": last.get("eval_return"), "final_score": last.get("eval_score"),
                "final_score_std": last.get("eval_score_std"),
                "last10_score": float(np.mean([r["eval_score"] for r in evals[-10:]]))
                if evals else None,
            })
        healthy = [m["final_score"] for m in members if not m["diverged"]]
        behavior = data.normalized_score(dataset, dataset.episode_returns)
        return {
            "status": "diverged" if any(m["diverged"] for m in members) else "finished",
            "algo": t.algo, "dataset": dataset.name, "data_source": dataset.describe_source(),
            "steps": step, "seed": t.seed, "members": members,
            "normalized_score": float(np.mean(healthy)) if healthy else None,
            "behavior_score": float(behavior.mean()) if behavior.size else None,
            "wall_time_s": round(wall_time, 1), "steps_per_s": round(step / wall_time, 1),
            "machine": machine(),
        }
