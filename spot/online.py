"""Online data: a member-axis replay buffer on the device, fed by one environment per member.

The trainer's online mode (SAC for the zoo's behaviour policies, online fine-tuning) steps every
member's environment once per training step and samples minibatches from the buffer instead of
from a fixed dataset. Everything here checkpoints exactly: the buffer's contents, and each
environment's full MuJoCo state, time-limit counter and episode count, so an online run resumes
mid-episode where it stopped.
"""
from __future__ import annotations

import pickle

import gymnasium as gym
import mujoco
import numpy as np
import torch

from spot.agents import Batch
from spot.envs import env_info, make_env

BUFFER_FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals",
                 "timeouts")


class ReplayBuffer:
    """Transitions per member, (members, capacity, ...) tensors; a ring once it is full."""

    def __init__(self, members: int, capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device):
        shapes = {"observations": (obs_dim,), "actions": (act_dim,), "rewards": (),
                  "next_observations": (obs_dim,), "terminals": (), "timeouts": ()}
        self.data = {key: torch.zeros((members, capacity, *shape), device=device)
                     for key, shape in shapes.items()}
        self.members, self.capacity = members, capacity
        self.size = self.pointer = 0
        self._member_index = torch.arange(members, device=device).unsqueeze(1)

    def add(self, **transition: torch.Tensor) -> None:
        """One transition per member: each field (members, ...)."""
        for key, value in transition.items():
            self.data[key][:, self.pointer] = value
        self.pointer = (self.pointer + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def extend(self, **rows: torch.Tensor) -> None:
        """The same rows (N, ...) for every member, e.g. a dataset that starts fine-tuning."""
        n = len(rows["observations"])
        if self.size + n > self.capacity:
            raise ValueError(f"{n} rows do not fit a buffer of {self.capacity}")
        for key, value in rows.items():
            self.data[key][:, self.size:self.size + n] = value
        self.size += n
        self.pointer = self.size % self.capacity

    def sample(self, batch_size: int) -> Batch:
        indices = torch.randint(self.size, (self.members, batch_size),
                                device=self._member_index.device)
        picked = {key: value[self._member_index, indices] for key, value in self.data.items()}
        return Batch(picked["observations"], picked["actions"], picked["rewards"],
                     picked["next_observations"], 1.0 - picked["terminals"])

    def rows(self, member: int, stop: int) -> dict[str, np.ndarray]:
        """The first ``stop`` transitions member ``member`` collected, as numpy arrays."""
        return {key: value[member, :stop].cpu().numpy() for key, value in self.data.items()}

    def state_dict(self) -> dict:
        return {"size": self.size, "pointer": self.pointer,
                "data": {key: value[:, :self.size].clone() for key, value in self.data.items()}}

    def load_state_dict(self, state: dict) -> None:
        """Load a saved buffer, also into a larger capacity (an extended run): the rows fill
        the front and new rows go after them, whatever ring position the saved buffer had."""
        if state["size"] > self.capacity:
            raise ValueError(f"a buffer of {state['size']} rows does not fit {self.capacity}")
        self.size = state["size"]
        self.pointer = state["pointer"] if self.size == self.capacity else self.size
        for key, value in state["data"].items():
            self.data[key][:, :self.size] = value


def training_episode_seed(seed: int, episode: int) -> int:
    """Reset seed of training episode ``episode``; disjoint from evaluation's seeds."""
    return 10_000 * (seed + 200) + episode


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit:
    """The time limit among an env's wrappers (outermost for gym.make's envs, inside the
    AntMaze wrapper for AntMaze's)."""
    while not isinstance(env, gym.wrappers.TimeLimit):
        env = env.env
    return env


def _episode_state(env: gym.Env):
    """An env's own state of the running episode beyond the simulator, if it has any."""
    try:
        return env.get_wrapper_attr("episode_state")()
    except AttributeError:
        return None


class EnvironmentFeed:
    """One environment per member, stepped once per training step into a `ReplayBuffer`.

    A step that hits the time limit is stored as a timeout with terminal 0 (bootstrapped), as
    in D4RL; the observation after the last step is the true next observation.
    """

    def __init__(self, env: str, seeds: list[int], buffer: ReplayBuffer, normalizer,
                 model: str | None = None):
        self.info = env_info(env)  # a family, or an AntMaze maze's env
        self.seeds = seeds
        self.buffer = buffer
        self.normalizer = normalizer
        self.envs = [make_env(env, model) for _ in seeds]
        self.episodes = [0] * len(seeds)
        self.running_returns = np.zeros(len(seeds))
        self.observations = np.stack([self._reset(k) for k in range(len(seeds))])

    def _reset(self, k: int) -> np.ndarray:
        observation, _ = self.envs[k].reset(seed=training_episode_seed(self.seeds[k],
                                                                       self.episodes[k]))
        return observation.astype(np.float32)

    def step(self, actions: np.ndarray) -> list[float]:
        """Step every member's env with its action; returns the returns of finished episodes."""
        finished = []
        next_observations = np.empty_like(self.observations)
        rewards = np.empty(len(self.envs), dtype=np.float32)
        terminals = np.zeros(len(self.envs), dtype=np.float32)
        timeouts = np.zeros(len(self.envs), dtype=np.float32)
        for k, env in enumerate(self.envs):
            observation, reward, terminated, truncated, _ = env.step(actions[k])
            next_observations[k], rewards[k] = observation, reward
            terminals[k], timeouts[k] = terminated and not truncated, truncated
            self.running_returns[k] += reward
        columns = {"observations": self.normalizer(self.observations),
                   "actions": actions.astype(np.float32), "rewards": rewards,
                   "next_observations": self.normalizer(next_observations),
                   "terminals": terminals, "timeouts": timeouts}
        device = self.buffer.data["observations"].device
        self.buffer.add(**{key: torch.as_tensor(value, device=device)
                           for key, value in columns.items()})
        self.observations = next_observations
        for k in np.flatnonzero(terminals + timeouts):
            finished.append(float(self.running_returns[k]))
            self.running_returns[k] = 0.0
            self.episodes[k] += 1
            self.observations[k] = self._reset(k)
        return finished

    def state_dict(self) -> dict:
        return {"observations": self.observations.copy(), "episodes": list(self.episodes),
                "running_returns": self.running_returns.copy(),
                "mujoco": [pickle.dumps(env.unwrapped.data) for env in self.envs],
                "elapsed_steps": [_time_limit(env)._elapsed_steps for env in self.envs],
                # what an env keeps beyond the simulator (AntMaze's goal and its generator)
                "episode_state": [_episode_state(env) for env in self.envs]}

    def load_state_dict(self, state: dict) -> None:
        self.observations = state["observations"].copy()
        self.episodes = list(state["episodes"])
        self.running_returns = state["running_returns"].copy()
        for k, (env, data, elapsed) in enumerate(zip(self.envs, state["mujoco"],
                                                     state["elapsed_steps"], strict=True)):
            mujoco.mj_copyData(env.unwrapped.data, env.unwrapped.model, pickle.loads(data))
            _time_limit(env)._elapsed_steps = elapsed
            episode = state.get("episode_state", [None] * len(self.envs))[k]
            if episode is not None:
                env.get_wrapper_attr("load_episode_state")(episode)

    def close(self) -> None:
        for env in self.envs:
            env.close()
