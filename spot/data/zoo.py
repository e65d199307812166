"""The local dataset zoo: D4RL-style datasets generated on gymnasium MuJoCo v5.

Ids are ``zoo/<env>-<level>`` (``zoo/hopper-random``). A dataset is generated on first use and
cached as a D4RL-layout HDF5 file under ``$SPOT_DATA_DIR`` (default ``~/.cache/spot/datasets``).
Collection follows D4RL's ``collect_data.py``: complete episodes only, then truncated to the
requested size; a step that hits the 1000-step limit is a timeout, never a terminal; ``infos/*``
hold the MuJoCo state before the step and the behaviour policy's log-probability.

Levels that need trained SAC behaviour policies (medium, expert, ...) arrive with the zoo issue;
``random`` (a uniform random policy) is available now.
"""
from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from tqdm import tqdm

from spot.data.d4rl import write_d4rl_hdf5
from spot.data.dataset import episode_returns
from spot.envs import ENVS, env_info
from spot.errors import DatasetError

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")
AVAILABLE_LEVELS = ("random",)
FULL_SIZE = 1_000_000
RECIPE_VERSION = 1
_ZOO_ID = re.compile(r"^zoo/([a-z0-9]+)-([a-z-]+)$")

# policy(observation, rng) -> (action, log_probability)
Policy = Callable[[np.ndarray, np.random.Generator], tuple[np.ndarray, float]]


def zoo_dir() -> Path:
    if os.environ.get("SPOT_DATA_DIR"):
        return Path(os.environ["SPOT_DATA_DIR"])
    return Path.home() / ".cache" / "spot" / "datasets"


def parse_zoo_id(dataset_id: str) -> tuple[str, str]:
    match = _ZOO_ID.match(dataset_id)
    if not match or match.group(1) not in ENVS or match.group(2) not in LEVELS:
        ids = ", ".join(f"zoo/{env}-{level}" for env in ENVS for level in LEVELS)
        raise DatasetError(f"unknown zoo dataset {dataset_id!r}; zoo ids are: {ids}")
    return match.group(1), match.group(2)


def zoo_path(dataset_id: str, size: int | None = None) -> Path:
    family, level = parse_zoo_id(dataset_id)
    suffix = "" if size in (None, FULL_SIZE) else f"-{size}"
    return zoo_dir() / "zoo" / f"{family}-{level}{suffix}.hdf5"


def ensure_zoo(dataset_id: str, size: int | None = None, progress: bool = True) -> Path:
    """The cached file of a zoo dataset, generated first if it is not there yet."""
    path = zoo_path(dataset_id, size)
    if not path.is_file():
        generate(dataset_id, size, progress=progress)
    return path


# The SAC run behind each environment's medium, medium-replay and expert datasets: checkpoint,
# deterministic and stochastic evaluation (5 episodes) and a policy snapshot every 10k steps.
BEHAVIOR_STEPS = {"hopper": 1_000_000, "walker2d": 1_000_000, "halfcheetah": 3_000_000}
BEHAVIOR_SEED = 0


def behavior_run_config(family: str) -> dict:
    from spot.train import TrainConfig, resolve_config

    steps = BEHAVIOR_STEPS[family]
    return resolve_config(TrainConfig(
        algo="sac", env=family, online=True, steps=steps, random_steps=10_000,
        buffer_capacity=steps, seed=BEHAVIOR_SEED, eval_every=10_000, eval_episodes=5,
        eval_stochastic=True, snapshot_every=10_000, checkpoint_every=50_000, log_every=10_000))


def behavior_run_dir(family: str) -> Path:
    return zoo_dir() / "behavior" / family


def train_behavior(family: str, progress: bool = True) -> dict:
    """Run (or resume) the SAC run of ``family``; its snapshots feed the zoo's datasets."""
    from spot.train import Trainer

    env_info(family)
    return Trainer(behavior_run_config(family), behavior_run_dir(family), progress).fit()


def uniform_random_policy(act_dim: int, max_action: float) -> Policy:
    log_prob = -act_dim * float(np.log(2 * max_action))

    def act(observation: np.ndarray, rng: np.random.Generator):
        return rng.uniform(-max_action, max_action, act_dim).astype(np.float32), log_prob

    return act


def rollout(env: gym.Env, policy: Policy, size: int, seed: int,
            progress: bool = True, description: str = "") -> dict[str, np.ndarray]:
    """``size`` rows of complete episodes in D4RL's layout (the last episode cut at ``size``).

    Episode i is reset with seed ``seed + i`` (Minari's convention); actions draw from
    ``numpy.random.default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    data = env.unwrapped.data
    columns: dict[str, list] = {key: [] for key in (
        "observations", "next_observations", "actions", "rewards", "terminals", "timeouts",
        "infos/qpos", "infos/qvel", "infos/action_log_probs")}
    rows = 0
    episode = 0
    with tqdm(total=size, desc=description, unit="step", disable=not progress,
              mininterval=1.0) as bar:
        while rows < size:
            observation, _ = env.reset(seed=seed + episode)
            episode_rows: dict[str, list] = {key: [] for key in columns}
            done = False
            while not done:
                action, log_prob = policy(observation, rng)
                qpos, qvel = data.qpos.copy(), data.qvel.copy()
                next_observation, reward, terminated, truncated, _ = env.step(action)
                # D4RL's collect_data: hitting the time limit is a timeout, not a terminal.
                values = (observation, next_observation, action, reward,
                          terminated and not truncated, truncated, qpos, qvel, log_prob)
                for key, value in zip(columns, values, strict=True):
                    episode_rows[key].append(value)
                observation = next_observation
                done = terminated or truncated
            for key in columns:
                columns[key].extend(episode_rows[key])
            added = len(episode_rows["rewards"])
            bar.update(min(added, size - rows))
            rows += added
            episode += 1
    dtypes = {"terminals": bool, "timeouts": bool}
    return {key: np.asarray(values[:size], dtype=dtypes.get(key, np.float32))
            for key, values in columns.items()}


def generate(dataset_id: str, size: int | None = None, seed: int = 0,
             progress: bool = True) -> Path:
    """Generate zoo dataset ``dataset_id`` with ``size`` rows (1M by default) into the cache."""
    family, level = parse_zoo_id(dataset_id)
    if level not in AVAILABLE_LEVELS:
        raise DatasetError(f"{dataset_id}: level '{level}' needs the zoo's SAC behaviour "
                           f"policies, not available yet; available levels: "
                           f"{', '.join(AVAILABLE_LEVELS)}")
    size = FULL_SIZE if size is None else size
    if size < 2:
        raise DatasetError(f"{dataset_id}: size must be at least 2, got {size}")
    info = env_info(family)
    env = gym.make(info.gym_id)
    policy = uniform_random_policy(info.act_dim, info.max_action)
    arrays = rollout(env, policy, size, seed, progress, description=dataset_id)
    env.close()
    returns = episode_returns(arrays)
    metadata = {
        "source": "zoo",
        "dataset_id": dataset_id,
        "env_id": info.gym_id,
        "level": level,
        "recipe": f"D4RL recipe v{RECIPE_VERSION}: uniform random policy",
        "recipe_version": RECIPE_VERSION,
        "size": size,
        "seed": seed,
        "gymnasium_version": gym.__version__,
        "mujoco_version": mujoco.__version__,
        "numpy_version": np.__version__,
        "behavior_return_mean": float(returns.mean()) if returns.size else float("nan"),
        "behavior_episodes": int(returns.size),
    }
    path = zoo_path(dataset_id, size)
    write_d4rl_hdf5(path, arrays, metadata)
    return path
