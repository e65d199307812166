"""Evaluation: N seeded episodes per member, every member's episodes stepped in one batch.

All K x N environments advance together so that the policy is called once per time step for all
of them (batched inference); an environment whose episode ended is no longer stepped. Episode
``e`` of a member trained with seed ``s`` resets with seed ``10_000 * (s + 100) + e``, so an
evaluation is the same set of start states every time, as in TD3+BC's ``eval_policy``.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from spot.envs import env_info, make_env

# policy(observations (K, N, obs_dim)) -> actions (K, N, act_dim), deterministic
BatchPolicy = Callable[[np.ndarray], np.ndarray]


def episode_seed(seed: int, episode: int) -> int:
    return 10_000 * (seed + 100) + episode


class Evaluator:
    def __init__(self, env: str, episodes: int, seeds: Sequence[int],
                 model: str | None = None):
        """``model``: the MuJoCo model the data was recorded on (`spot.envs.recorded_model`),
        if not the env's own."""
        self.info = env_info(env)  # a family, or an AntMaze maze's env
        self.seeds = list(seeds)
        self.episodes = episodes
        self.envs = [[make_env(env, model) for _ in range(episodes)] for _ in self.seeds]

    def __call__(self, policy: BatchPolicy) -> np.ndarray:
        """Undiscounted returns, shape (members, episodes)."""
        members, episodes = len(self.seeds), self.episodes
        observations = np.zeros((members, episodes, self.info.obs_dim), dtype=np.float32)
        for k, seed in enumerate(self.seeds):
            for e, env in enumerate(self.envs[k]):
                observations[k, e] = env.reset(seed=episode_seed(seed, e))[0]
        returns = np.zeros((members, episodes))
        active = np.ones((members, episodes), dtype=bool)
        while active.any():
            # A diverged member's NaN actions must not reach the simulator.
            actions = np.nan_to_num(policy(observations))
            for k, e in zip(*np.nonzero(active), strict=True):
                observation, reward, terminated, truncated, _ = self.envs[k][e].step(actions[k, e])
                observations[k, e] = observation
                returns[k, e] += reward
                active[k, e] = not (terminated or truncated)
        return returns

    def close(self) -> None:
        for row in self.envs:
            for env in row:
                env.close()
