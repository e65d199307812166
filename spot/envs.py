"""Dataset family -> gymnasium MuJoCo v5 environment (AntMaze: gymnasium-robotics', `spot.antmaze`).

D4RL's Gym-MuJoCo v2 data was recorded on gym's mujoco-py v2 envs; those no longer install, so
every dataset of a family is evaluated on the maintained v5 env of the same body (for D4RL's
walker2d files with v2's model, `recorded_model`). Observation layouts, reset noise, frame skip
and step limits match (see the suite's data notes); scores on v5 are D4RL-style, not
numerically identical to published v2 numbers.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import gymnasium as gym
import mujoco

from spot import antmaze
from spot.errors import SpotError


def _mujoco_warning(message: str) -> None:
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


# MuJoCo prints its warnings straight to the terminal, so gymnasium's HalfCheetah model (its
# deprecated 'settotalmass') would print one into the progress output at every environment
# made; as Python warnings they show once per process and can be filtered.
mujoco.set_mju_user_warning(_mujoco_warning)


@dataclass(frozen=True)
class EnvInfo:
    family: str
    gym_id: str
    obs_dim: int
    act_dim: int
    max_action: float = 1.0
    max_episode_steps: int = 1000
    # The suite's version of an env whose dynamics, reward or observation are its own
    # (``ant-goal``): an online run records it and refuses to resume on another (`spot.train`).
    version: int = 0


ENVS = {
    "halfcheetah": EnvInfo("halfcheetah", "HalfCheetah-v5", 17, 6),
    "hopper": EnvInfo("hopper", "Hopper-v5", 11, 3),
    "walker2d": EnvInfo("walker2d", "Walker2d-v5", 17, 6),
}
# AntMaze's evaluation envs, one per maze (a dataset's family is "antmaze", its env the maze's).
ANTMAZE_ENVS = {f"antmaze-{maze.name}": EnvInfo(f"antmaze-{maze.name}", maze.gym_id,
                                                antmaze.OBS_DIM, antmaze.ACT_DIM,
                                                max_episode_steps=maze.max_episode_steps)
                for maze in antmaze.MAZES.values()}
# The goal-reaching ant behind the local AntMaze datasets (trained online, `spot.zoo.antmaze`).
ANTMAZE_ENVS["ant-goal"] = EnvInfo("ant-goal", "Ant-v5", antmaze.OBS_DIM, antmaze.ACT_DIM,
                                   version=antmaze.ANT_GOAL_VERSION)

# "Ant_maze_..." is how D4RL names AntMaze files, also those not in its list (antmaze-ultra).
# A family is a word of the name, delimited by - or _: hopper_medium-v2,
# d4rl_hopper_medium_v2, not "grasshopper".
_FAMILY_PATTERN = re.compile(
    r"(?:^|[-_])(halfcheetah|hopper|walker2d|ant[-_]?maze|ant)(?=[-_]|$)", re.IGNORECASE)


def family_of(name: str) -> str | None:
    """The body a dataset or env name is about: 'hopper' for 'hopper_medium-v2', 'Hopper-v5',
    'zoo/hopper-medium', 'd4rl_hopper_medium_v2' or 'minari:mujoco/hopper/medium-v0' (a Minari
    id names it in the middle); the first such word of the name."""
    parts = name.removeprefix("minari:").split("/")
    candidates = parts[::-1] if name.startswith("minari:") else parts[-1:]
    for part in candidates:
        match = _FAMILY_PATTERN.search(part.lower())
        if match:
            return re.sub(r"[-_]", "", match.group(1))
    return None


def env_of(family: str | None, name: str, env_id: str | None = None) -> str | None:
    """The evaluation env (a key of `env_info`) of a dataset of ``family`` named ``name``,
    recorded on ``env_id`` if its metadata says: the family itself for locomotion,
    ``antmaze-<maze>`` for AntMaze (None when neither says which maze)."""
    if family != "antmaze":
        return family
    maze = antmaze.maze_of(name) or (antmaze.maze_of(env_id) if env_id else None)
    return f"antmaze-{maze}" if maze else None


def env_info(env: str | None) -> EnvInfo:
    """``env``: a locomotion family (hopper) or an AntMaze maze's env (antmaze-umaze)."""
    if env in ENVS:
        return ENVS[env]
    if env in ANTMAZE_ENVS:
        return ANTMAZE_ENVS[env]
    if env == "antmaze":
        raise SpotError("'antmaze' does not say its maze: an environment is antmaze-umaze, "
                        "antmaze-medium or antmaze-large, and an AntMaze file whose name does "
                        "not say its maze has no evaluation env (name it after its D4RL id, "
                        "antmaze-umaze-v2.hdf5)")
    known = ", ".join([*ENVS, *ANTMAZE_ENVS])
    raise SpotError(f"no evaluation environment for {env!r}; known: {known}")


# D4RL recorded its walker2d files on gym's Walker2d-v2, whose right foot has friction 0.9;
# Walker2d-v5's own model gives both feet 1.9. gymnasium ships the older model as
# walker2d.xml, so a D4RL file is evaluated (and fine-tuned) on the body it was recorded on.
# Zoo and Minari data are recorded on the v5 model.
D4RL_MODELS = {"walker2d": "walker2d.xml"}
_V4_OR_LATER = re.compile(r"-v([4-9]|\d\d+)$")


def recorded_model(family: str | None, kind: str, env_id: str | None = None) -> str | None:
    """The MuJoCo model file a dataset of ``kind`` ('d4rl', 'zoo', 'minari') was recorded on,
    where it is not the v5 env's own: D4RL's for a D4RL-layout file whose metadata names no
    env of v4 or later. None for the v5 env's own."""
    if kind != "d4rl" or (env_id and _V4_OR_LATER.search(env_id)):
        return None
    return D4RL_MODELS.get(family)


def make_env(env: str, model: str | None = None) -> gym.Env:
    """The evaluation environment ``env`` (`env_info`), on ``model`` (an XML file gymnasium
    ships, `recorded_model`) instead of its own if given."""
    if env == "ant-goal":
        return antmaze.make_ant_goal()
    if env in ANTMAZE_ENVS:
        return antmaze.make_antmaze(env.removeprefix("antmaze-"))
    return gym.make(env_info(env).gym_id, **({"xml_file": model} if model else {}))
