"""TD3+BC written the conventional way, as the yardstick of `spot check-fidelity`.

The structure of the authors' code (sfujim/TD3_BC's ``TD3_BC.py``, ``utils.py`` and ``main.py``),
written here afresh: one ``nn.Linear`` stack per network, a critic module holding Q1 and Q2 as
two stacks, deep-copied targets, plain (unfused) Adam, a Python loop for the soft update, a
float64 numpy replay buffer holding the ``qlearning`` view with states normalised in place
(mean and std + 1e-3 over its states), numpy minibatch indices, and evaluation as the authors'
``eval_policy``: one environment, reset with ``seed + 100`` at the start of every evaluation and
then left to draw its own start states, episodes one after another, one action per call.

None of the suite's training machinery is used (no member axis, no batched critics, no fused
optimiser or target update, no trainer loop, no batched evaluator): what the two share is the
dataset file, its ``qlearning`` view, the evaluation environment and the score normalisation,
so a difference between them is a difference in how the suite trains. Runs are directories
like the suite's (``config.json``, ``metrics.csv``, ``checkpoint.pt``, ``result.json``), and a
killed run resumes from its last checkpoint.
"""
from __future__ import annotations

import copy
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from spot import data, zoo
from spot.data.scores import normalize
from spot.envs import env_info, make_env
from spot.errors import SpotError
from spot.machine import LOADED_COMMIT, machine
from spot.runs import RunDir, atomic_torch_save, atomic_write_text
from spot.train import metrics_csv, probe_indices


@dataclass
class ConventionalConfig:
    """The authors' defaults (``main.py``), and how the run is logged and evaluated."""

    dataset: str
    seed: int = 0
    steps: int = 1_000_000
    eval_every: int = 5000
    eval_episodes: int = 10
    log_every: int = 1000
    probe_size: int = 10_000
    dataset_size: int | None = None
    alpha: float = 2.5
    discount: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_freq: int = 2
    batch_size: int = 256
    lr: float = 3e-4


class Actor(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, max_action: float):
        super().__init__()
        self.l1 = nn.Linear(state_dim, 256)
        self.l2 = nn.Linear(256, 256)
        self.l3 = nn.Linear(256, action_dim)
        self.max_action = max_action

    def forward(self, state):
        a = F.relu(self.l1(state))
        a = F.relu(self.l2(a))
        return self.max_action * torch.tanh(self.l3(a))


class Critic(nn.Module):
    def __init__(self, state_dim: int, action_dim: int):
        super().__init__()
        self.l1 = nn.Linear(state_dim + action_dim, 256)
        self.l2 = nn.Linear(256, 256)
        self.l3 = nn.Linear(256, 1)
        self.l4 = nn.Linear(state_dim + action_dim, 256)
        self.l5 = nn.Linear(256, 256)
        self.l6 = nn.Linear(256, 1)

    def forward(self, state, action):
        sa = torch.cat([state, action], 1)
        q1 = self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))
        q2 = self.l6(F.relu(self.l5(F.relu(self.l4(sa)))))
        return q1, q2

    def Q1(self, state, action):  # noqa: N802 (the authors' name)
        sa = torch.cat([state, action], 1)
        return self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))


class ReplayBuffer:
    """The dataset's transitions in float64 arrays, states normalised in place."""

    def __init__(self, view: dict[str, np.ndarray]):
        self.state = view["observations"].astype(np.float64)
        self.action = view["actions"].astype(np.float64)
        self.next_state = view["next_observations"].astype(np.float64)
        self.reward = view["rewards"].astype(np.float64).reshape(-1, 1)
        self.not_done = 1.0 - view["terminals"].astype(np.float64).reshape(-1, 1)
        self.size = len(self.state)

    def normalize_states(self, eps: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        mean = self.state.mean(0, keepdims=True)
        std = self.state.std(0, keepdims=True) + eps
        self.state = (self.state - mean) / std
        self.next_state = (self.next_state - mean) / std
        return mean, std

    def sample(self, batch_size: int):
        ind = np.random.randint(0, self.size, size=batch_size)
        return tuple(torch.FloatTensor(x[ind]) for x in (
            self.state, self.action, self.next_state, self.reward, self.not_done))


class TD3BC:
    def __init__(self, state_dim: int, action_dim: int, max_action: float,
                 c: ConventionalConfig):
        self.actor = Actor(state_dim, action_dim, max_action)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=c.lr)
        self.critic = Critic(state_dim, action_dim)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=c.lr)
        self.max_action = max_action
        self.c = c
        self.total_it = 0

    def select_action(self, state: np.ndarray) -> np.ndarray:
        state = torch.FloatTensor(state.reshape(1, -1))
        return self.actor(state).cpu().data.numpy().flatten()

    def train(self, batch) -> dict[str, float]:
        """One iteration on ``batch`` = `ReplayBuffer.sample`'s (state, action, next_state,
        reward, not_done)."""
        c = self.c
        self.total_it += 1
        state, action, next_state, reward, not_done = batch
        with torch.no_grad():
            noise = (torch.randn_like(action) * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)
            next_action = (self.actor_target(next_state) + noise).clamp(
                -self.max_action, self.max_action)
            target_q1, target_q2 = self.critic_target(next_state, next_action)
            target_q = reward + not_done * c.discount * torch.min(target_q1, target_q2)
        current_q1, current_q2 = self.critic(state, action)
        critic_loss = F.mse_loss(current_q1, target_q) + F.mse_loss(current_q2, target_q)
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()
        logged = {"critic_loss": critic_loss.item(), "q_mean": current_q1.mean().item()}

        if self.total_it % c.policy_freq == 0:
            pi = self.actor(state)
            q = self.critic.Q1(state, pi)
            lmbda = c.alpha / q.abs().mean().detach()
            bc = F.mse_loss(pi, action)
            actor_loss = -lmbda * q.mean() + bc
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.actor_optimizer.step()
            for net, target in ((self.critic, self.critic_target),
                                (self.actor, self.actor_target)):
                for param, target_param in zip(net.parameters(), target.parameters(),
                                               strict=True):
                    target_param.data.copy_(c.tau * param.data + (1 - c.tau) * target_param.data)
            logged |= {"actor_loss": actor_loss.item(), "bc_loss": bc.item()}
        return logged

    STATE = ("actor", "actor_target", "actor_optimizer", "critic", "critic_target",
             "critic_optimizer")

    def state_dict(self) -> dict:
        return {name: getattr(self, name).state_dict() for name in self.STATE} | {
            "total_it": self.total_it}

    def load_state_dict(self, state: dict) -> None:
        for name in self.STATE:
            getattr(self, name).load_state_dict(state[name])
        self.total_it = state["total_it"]


def eval_policy(policy: TD3BC, family: str, model: str | None, seed: int, mean: np.ndarray,
                std: np.ndarray, episodes: int) -> np.ndarray:
    """Undiscounted returns of ``episodes`` episodes, as the authors' ``eval_policy``."""
    env = make_env(family, model)
    returns = np.zeros(episodes)
    for episode in range(episodes):
        state, _ = env.reset(seed=seed + 100) if episode == 0 else env.reset()
        done = False
        while not done:
            state = (np.array(state).reshape(1, -1) - mean) / std
            action = policy.select_action(state)
            state, reward, terminated, truncated, _ = env.step(action)
            returns[episode] += reward
            done = terminated or truncated
    env.close()
    return returns


def run_config(c: ConventionalConfig) -> dict:
    return {"implementation": "conventional td3_bc", "config": asdict(c)}


def train(c: ConventionalConfig, run_dir: str | Path, progress: bool = True,
          stop_at: int | None = None) -> dict:
    """Train (or resume, or read the finished) conventional run in ``run_dir``; ``stop_at``
    (a multiple of ``eval_every``) pauses it there, checkpointed, as the suite's trainer."""
    run = RunDir(run_dir)
    config = run_config(c)
    digest = run.claim(config)
    if (finished := run.result()) is not None:
        return finished
    with run.training():
        return _train(c, run, digest, progress, min(c.steps, stop_at or c.steps))


def _train(c: ConventionalConfig, run: RunDir, digest: str, progress: bool, stop: int) -> dict:
    zoo.ensure(c.dataset, c.dataset_size, progress=progress)
    dataset = data.load(c.dataset, view="qlearning", size=c.dataset_size)
    checksum = data.data_checksum(dataset)
    info = env_info(dataset.family)
    view = {"observations": dataset.observations, "actions": dataset.actions,
            "rewards": dataset.rewards, "next_observations": dataset.next_observations,
            "terminals": dataset.terminals}
    buffer = ReplayBuffer(view)
    mean, std = buffer.normalize_states()
    probe = probe_indices(buffer.size, c.probe_size)
    probe_states = torch.FloatTensor(buffer.state[probe])
    probe_actions = torch.FloatTensor(buffer.action[probe])

    torch.manual_seed(c.seed)
    np.random.seed(c.seed)
    random.seed(c.seed)
    policy = TD3BC(dataset.obs_dim, dataset.act_dim, info.max_action, c)
    rows: list[dict] = []
    elapsed = 0.0
    if run.checkpoint_path.is_file():
        state = torch.load(run.checkpoint_path, weights_only=False)
        if state["hash"] != digest or state["data_checksum"] != checksum:
            raise SpotError(f"{run.checkpoint_path}: a checkpoint of another config "
                                    "or data file; delete the run directory to start over")
        policy.load_state_dict(state["policy"])
        rows, elapsed = state["rows"], state["elapsed_s"]
        torch.set_rng_state(state["rng"]["torch"])
        np.random.set_state(state["rng"]["numpy"])
        random.setstate(state["rng"]["python"])
    run.record_segment(policy.total_it, LOADED_COMMIT, machine())
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    bar = tqdm(total=c.steps, initial=policy.total_it, disable=not progress, unit="step",
               desc=f"conventional td3_bc {dataset.name} s{c.seed}", mininterval=1.0)
    started = time.perf_counter() - elapsed
    while policy.total_it < stop:
        for key, value in policy.train(buffer.sample(c.batch_size)).items():
            sums[key] = sums.get(key, 0.0) + value
            counts[key] = counts.get(key, 0) + 1
        step = policy.total_it
        bar.update(1)
        if step % c.log_every and step % c.eval_every and step != c.steps:
            continue
        row = {"step": step, "member": 0} | {key: sums[key] / counts[key] for key in sums}
        sums.clear()
        counts.clear()
        if step % c.eval_every == 0 or step == c.steps:
            returns = eval_policy(policy, dataset.family, dataset.env_model, c.seed, mean, std,
                                  c.eval_episodes)
            scores = normalize(returns, dataset.ref_min_score, dataset.ref_max_score)
            with torch.no_grad():
                pi = policy.actor(probe_states)
                row |= {"probe_q": policy.critic.Q1(probe_states, probe_actions).mean().item(),
                        "probe_action_mse": (pi - probe_actions).pow(2).mean().item()}
            row |= {"eval_return": returns.mean(), "eval_return_std": returns.std(),
                    "eval_score": scores.mean(), "eval_score_std": scores.std()}
            bar.set_postfix(score=f"{scores.mean():.1f}")
            rows.append(row)
            state = {"hash": digest, "policy": policy.state_dict(), "rows": rows,
                     "elapsed_s": time.perf_counter() - started, "data_checksum": checksum,
                     "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
                             "python": random.getstate()}}
            atomic_torch_save(run.checkpoint_path, state)
            atomic_write_text(run.metrics_path, metrics_csv(rows))
        else:
            rows.append(row)
    bar.close()
    if policy.total_it < c.steps:
        return {"status": "paused", "steps": policy.total_it}
    evals = [r for r in rows if "eval_score" in r]
    wall = time.perf_counter() - started
    result = {"status": "finished", "implementation": "conventional td3_bc",
              "dataset": dataset.name, "data_checksum": checksum, "seed": c.seed,
              "steps": policy.total_it, "final_score": evals[-1]["eval_score"],
              "last10_score": float(np.mean([r["eval_score"] for r in evals[-10:]])),
              "wall_time_s": round(wall, 1), "steps_per_s": round(policy.total_it / wall, 1),
              "machine": machine(), "commit": LOADED_COMMIT, "segments": run.segments()}
    run.write_result(result)
    return result

