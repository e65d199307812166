"""AntMaze evaluation environments with D4RL's semantics, on gymnasium-robotics' AntMaze.

D4RL's ``antmaze-*-v2`` evaluation, as SPOT's authors ran it: the ant starts in cell (1, 1),
the goal is one fixed cell of the maze (UMaze (3, 1), Medium (6, 6), Large (7, 9)), the
episode ends when the torso is within 0.5 m of the goal (reward 1, else 0) or at the time
limit (700 steps on UMaze, 1000 on Medium and Large), so a return is 0 or 1 and the score is
100 x the success rate. The observation is D4RL's 29 values: the torso's x, y followed by the
ant's 27-dimensional state (``qpos[:15]`` and ``qvel[:14]``), with the origin at the start
cell's centre as in D4RL.

The goal is D4RL's: the goal cell's centre plus U[0, 1) + U[0, 0.5) metres toward
increasing columns and rows (`d4rl_goal`), drawn anew at every reset as in D4RL's v2
environments, in place of gymnasium-robotics' U(-1, 1) on each axis. What is
gymnasium-robotics' own and not D4RL's (docs/datasets.md says what it does to a score): its
ant (Ant-v5 at 20 Hz with gear 150, not D4RL's 10 Hz, ctrlrange +-30 ant), its start noise
(+-1 m uniform around the start cell's centre, where D4RL adds +-0.1 to the joints and the
position), and its y axis, which points along decreasing rows (D4RL's along increasing
rows). The maze maps are D4RL's (4 m cells, 0.5 m high walls
scaled by 4: gymnasium-robotics' U_MAZE, MEDIUM_MAZE and LARGE_MAZE are D4RL's U_MAZE,
BIG_MAZE and HARDEST_MAZE). A policy trained on D4RL's own files meets another body here;
the suite's locally generated AntMaze datasets are recorded on this one.
"""
from __future__ import annotations

import contextlib
import io
import re
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from spot.errors import SpotError

GOAL_RADIUS = 0.5  # D4RL's (gymnasium-robotics' own test is 0.45)
CELL_SIZE = 4.0  # metres: D4RL's and gymnasium-robotics' maze_size_scaling
OBS_DIM = 29
ACT_DIM = 8


@dataclass(frozen=True)
class Maze:
    name: str  # umaze, medium, large
    gym_id: str
    layout: tuple[tuple[int, ...], ...]  # 1 wall, 0 free: D4RL's map
    start: tuple[int, int]  # (row, column) of the evaluation's start cell
    goal: tuple[int, int]  # and of its goal cell
    max_episode_steps: int

    def eval_map(self) -> list[list]:
        """The layout with D4RL's evaluation start ('r') and goal ('g') marked."""
        rows = [list(row) for row in self.layout]
        rows[self.start[0]][self.start[1]] = "r"
        rows[self.goal[0]][self.goal[1]] = "g"
        return rows

    def free_cells(self) -> list[tuple[int, int]]:
        return [(i, j) for i, row in enumerate(self.layout) for j, cell in enumerate(row)
                if cell == 0]

    def cell_xy(self, cell: tuple[int, int]) -> np.ndarray:
        """The centre of cell (row, column) in the observation's frame (origin at the start
        cell's centre; gymnasium-robotics' axes: x along columns, y against rows)."""
        return CELL_SIZE * np.array([cell[1] - self.start[1], self.start[0] - cell[0]],
                                    dtype=np.float64)

    def world_origin(self) -> np.ndarray:
        """The observation frame's origin, the start cell's centre, in gymnasium-robotics'
        world frame (origin at the map's centre, its ``cell_rowcol_to_xy``), as Minari's
        AntMaze datasets record x, y: (-4, 4) on UMaze, (-10, 10) on Medium, (-18, 12) on
        Large."""
        rows, columns = len(self.layout), len(self.layout[0])
        return CELL_SIZE * np.array([self.start[1] + 0.5 - columns / 2,
                                     rows / 2 - (self.start[0] + 0.5)])

    def xy_cell(self, xy: np.ndarray) -> tuple[int, int]:
        """The cell (row, column) a point of the observation's frame lies in."""
        return (self.start[0] - int(np.floor(xy[1] / CELL_SIZE + 0.5)),
                self.start[1] + int(np.floor(xy[0] / CELL_SIZE + 0.5)))


_U_MAZE = ((1, 1, 1, 1, 1),
           (1, 0, 0, 0, 1),
           (1, 1, 1, 0, 1),
           (1, 0, 0, 0, 1),
           (1, 1, 1, 1, 1))
_MEDIUM_MAZE = ((1, 1, 1, 1, 1, 1, 1, 1),
                (1, 0, 0, 1, 1, 0, 0, 1),
                (1, 0, 0, 1, 0, 0, 0, 1),
                (1, 1, 0, 0, 0, 1, 1, 1),
                (1, 0, 0, 1, 0, 0, 0, 1),
                (1, 0, 1, 0, 0, 1, 0, 1),
                (1, 0, 0, 0, 1, 0, 0, 1),
                (1, 1, 1, 1, 1, 1, 1, 1))
_LARGE_MAZE = ((1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1),
               (1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1),
               (1, 0, 1, 1, 0, 1, 0, 1, 0, 1, 0, 1),
               (1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1),
               (1, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 1),
               (1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 1),
               (1, 1, 0, 1, 0, 1, 0, 1, 0, 1, 1, 1),
               (1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1),
               (1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1))

MAZES = {
    "umaze": Maze("umaze", "AntMaze_UMaze-v5", _U_MAZE, (1, 1), (3, 1), 700),
    "medium": Maze("medium", "AntMaze_Medium-v5", _MEDIUM_MAZE, (1, 1), (6, 6), 1000),
    "large": Maze("large", "AntMaze_Large-v5", _LARGE_MAZE, (1, 1), (7, 9), 1000),
}
# How D4RL's names (antmaze-medium-play-v2, its files' big-maze) and Minari's name a maze.
_MAZE_NAMES = {"umaze": "umaze", "u-maze": "umaze", "medium": "medium", "big-maze": "medium",
               "large": "large", "hardest-maze": "large"}
_MAZE_PATTERN = re.compile(r"(?:^|[-_/])(umaze|u-maze|medium|big-maze|large|hardest-maze)"
                           r"(?=[-_/]|$)", re.IGNORECASE)


def maze_of(name: str) -> str | None:
    """The maze an AntMaze dataset's name is about: 'medium' for 'antmaze-medium-play-v2',
    'zoo/antmaze-medium-play', 'minari:D4RL/antmaze/medium-play-v1' and D4RL's
    'Ant_maze_big-maze_noisy_multistart_True_multigoal_False_sparse_fixed.hdf5'."""
    match = _MAZE_PATTERN.search(name.lower())
    return _MAZE_NAMES[match.group(1)] if match else None


def _register() -> None:
    try:
        # its import prints a notice about Adroit's rewards into every command's output
        with contextlib.redirect_stderr(io.StringIO()):
            import gymnasium_robotics
    except ImportError as error:
        raise SpotError("AntMaze needs gymnasium-robotics: pip install "
                        "'spot-suite[antmaze]'") from error
    gym.register_envs(gymnasium_robotics)


class D4RLAntMaze(gym.Wrapper):
    """gymnasium-robotics' AntMaze with D4RL's observation, goal radius and episode end.

    The inner env is a continuing task that never moves its goal; this wrapper ends the
    episode at the goal (``terminated``; not with ``end_at_goal=False``, as D4RL collected its
    data), the time limit truncates it. ``info`` carries the
    torso's distance to the goal, the goal (in this frame) and ``success``.
    """

    def __init__(self, env: gym.Env, maze: Maze, end_at_goal: bool = True):
        super().__init__(env)
        self.maze = maze
        self.end_at_goal = end_at_goal
        inner = env.unwrapped
        self.origin = np.asarray(inner.maze.cell_rowcol_to_xy(np.array(maze.start)),
                                 dtype=np.float64)
        high = np.full(OBS_DIM, np.inf, dtype=np.float64)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float64)

    def _observation(self, observation: dict) -> np.ndarray:
        return np.concatenate([observation["achieved_goal"] - self.origin,
                               observation["observation"]])

    def _distance(self, observation: dict) -> float:
        return float(np.linalg.norm(observation["achieved_goal"] - observation["desired_goal"]))

    def goal(self) -> np.ndarray:
        """The episode's goal in the observation's frame."""
        return self.env.unwrapped.goal - self.origin

    def reset(self, *, seed=None, options=None):
        """gymnasium-robotics' reset (``options``: its ``reset_cell`` and ``goal_cell``) with
        D4RL's goal noise in place of its own, drawn from the env's seeded generator."""
        observation, info = self.env.reset(seed=seed, options=options)
        inner = self.env.unwrapped
        cell = (options or {}).get("goal_cell")
        cell = self.maze.goal if cell is None else (int(cell[0]), int(cell[1]))
        inner.goal = self.origin + d4rl_goal(self.maze, cell, inner.np_random)
        inner.update_target_site_pos()
        observation = {**observation, "desired_goal": inner.goal.copy()}
        return self._observation(observation), self._info(observation, info)

    def step(self, action):
        observation, _, _, truncated, info = self.env.step(action)
        info = self._info(observation, info)
        reached = info["success"]
        return (self._observation(observation), float(reached), reached and self.end_at_goal,
                truncated, info)

    def episode_state(self) -> dict:
        """What a checkpoint of online training keeps beyond the simulator: the goal."""
        inner = self.env.unwrapped
        return {"goal": inner.goal.copy(), "rng": inner.np_random.bit_generator.state}

    def load_episode_state(self, state: dict) -> None:
        inner = self.env.unwrapped
        inner.goal = state["goal"].copy()
        inner.update_target_site_pos()
        inner.np_random.bit_generator.state = state["rng"]

    def _info(self, observation: dict, info: dict) -> dict:
        distance = self._distance(observation)
        return {**info, "distance": distance, "success": distance <= GOAL_RADIUS,
                "goal": observation["desired_goal"] - self.origin}


def d4rl_goal(maze: Maze, cell: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A goal in ``cell`` as D4RL draws one (its ``maze_env``'s ``goal_sampler``): the cell's
    centre plus U[0, 1) + U[0, 0.5) metres toward increasing columns and rows, in the
    observation's frame (whose y axis points against rows)."""
    along_columns, along_rows = (rng.uniform(0.0, CELL_SIZE / 4, size=2)
                                 + rng.uniform(0.0, CELL_SIZE / 8, size=2))
    return maze.cell_xy(cell) + np.array([along_columns, -along_rows])


def make_antmaze(maze: str, maze_map: list[list] | None = None,
                 max_episode_steps: int | None = None, end_at_goal: bool = True) -> D4RLAntMaze:
    """The evaluation env of ``maze`` (umaze, medium, large); ``maze_map`` instead of D4RL's
    evaluation map, ``max_episode_steps`` instead of its time limit and ``end_at_goal=False``
    for the dataset generator (which picks start and goal cells at each reset)."""
    if maze not in MAZES:
        raise SpotError(f"unknown AntMaze maze {maze!r}; known: {', '.join(MAZES)}")
    _register()
    spec = MAZES[maze]
    env = gym.make(spec.gym_id, maze_map=maze_map or spec.eval_map(), continuing_task=True,
                   reset_target=False, include_cfrc_ext_in_observation=False,
                   max_episode_steps=max_episode_steps or spec.max_episode_steps)
    return D4RLAntMaze(env, spec, end_at_goal)


# The goal-reaching ant that steers through the mazes when the local AntMaze datasets are
# collected (`spot.zoo.antmaze`), as D4RL's: trained on open ground with goals drawn in a disk
# of radius 10 around it, seeing the goal's direction scaled to length 10 (the planner feeds it
# the next waypoint's direction so scaled).
GOAL_DISK = 10.0
GOAL_INPUT_LENGTH = 10.0
# The weight of the progress toward the goal against Ant-v5's healthy reward (1 a step). At 1,
# as Ant-v5 weighs its forward reward, the first run learned to stand: at 160k and 210k SAC
# steps its deterministic policy reached no goal in 3 episodes of 1000 steps and no UMaze goal
# in 5 episodes. Minari's goal-reaching ant weighs progress by 10 (its training script's
# forward_reward_scale).
PROGRESS_SCALE = 10.0
# D4RL's collection noise: N(0, 0.2) added to the controller's action, clipped to [-1, 1]. The
# goal-reaching ant trains under it too (`AntGoal`): on gymnasium's ant (gear 150) it is five
# times D4RL's in torque (gear 1, ctrlrange +-30), and the controller of version 3, trained
# without it, fell on its back in most of the maze episodes it failed.
ACTION_NOISE = 0.2
# Raised with every change to `AntGoal`'s dynamics, reward or observation, so that a SAC run
# started on the old one is not resumed on the new (`spot.envs.EnvInfo.version`): 1 progress
# weighted 1, 2 weighted 10, 3 the input in the ant's heading frame, 4 the collection's action
# noise applied by the env.
ANT_GOAL_VERSION = 4


def noisy_action(action: np.ndarray, rng: np.random.Generator,
                 noise: float = ACTION_NOISE) -> np.ndarray:
    """``action`` plus N(0, ``noise``) from ``rng``, clipped to [-1, 1]: D4RL's collection."""
    return np.clip(action + noise * rng.standard_normal(np.shape(action)), -1.0, 1.0)


def goal_input(xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The direction from ``xy`` to ``goal``, scaled to length 10."""
    offset = np.asarray(goal, dtype=np.float64) - xy
    distance = float(np.linalg.norm(offset))
    return offset * (GOAL_INPUT_LENGTH / distance) if distance > 1e-8 else np.zeros(2)


def controller_input(state: np.ndarray, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """What the goal-reaching ant sees (29 values): its 27-value state (``qpos[2:15]``,
    ``qvel[:14]``) and `goal_input`, both in its heading frame.

    The torso's yaw is taken out of its orientation (the quaternion left is its tilt, sign
    fixed to w >= 0) and the horizontal vectors, its velocity and the goal's direction, are
    turned by minus the yaw; the free joint's angular velocity is already in the torso's
    frame. On flat ground the dynamics do not change when the ant is turned about the
    vertical, so neither does this input: one heading learned is every heading learned. (D4RL's
    and Minari's goal-reaching ants saw the world frame; that does not reach the datasets,
    which hold the maze env's own observations.)
    """
    state = np.asarray(state, dtype=np.float64)
    w, x, y, z = state[1:5]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    cos, sin = np.cos(yaw), np.sin(yaw)

    def unturn(v):  # a horizontal world vector in the heading frame
        return np.array([cos * v[0] + sin * v[1], cos * v[1] - sin * v[0]])

    c, s = np.cos(yaw / 2), np.sin(yaw / 2)  # tilt = (c, 0, 0, -s) * q
    tilt = np.array([c * w + s * z, c * x + s * y, c * y - s * x, c * z - s * w])
    if tilt[0] < 0:
        tilt = -tilt
    velocity = np.concatenate([unturn(state[13:15]), state[15:16]])
    return np.concatenate([state[:1], tilt, state[5:13], velocity, state[16:],
                           unturn(goal_input(xy, goal))])


class AntGoal(gym.Wrapper):
    """Ant-v5 (the AntMaze ant's body, contact forces not observed) reaching goals.

    Observation: `controller_input` (29 values). Reward: the progress toward the
    goal per second times `PROGRESS_SCALE`, plus Ant-v5's own healthy reward, control and
    contact costs; Ant-v5 ends an episode when the ant is unhealthy, the time limit (1000)
    otherwise. A goal reached (within 0.5 m) is replaced by a new one in the disk around the
    ant, so one episode teaches many headings. The action is applied with the datasets'
    collection noise (`ACTION_NOISE`, drawn from the env's generator), so that the controller
    learns to walk under the noise it collects with.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        high = np.full(OBS_DIM, np.inf, dtype=np.float64)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float64)
        self.goal = np.zeros(2)

    def _xy(self) -> np.ndarray:
        return self.env.unwrapped.data.qpos[:2].copy()

    def _new_goal(self, around: np.ndarray) -> None:
        radius = GOAL_DISK * np.sqrt(self.np_random.uniform())
        angle = self.np_random.uniform(0.0, 2 * np.pi)
        self.goal = around + radius * np.array([np.cos(angle), np.sin(angle)])

    def reset(self, *, seed=None, options=None):
        observation, info = self.env.reset(seed=seed, options=options)  # seeds np_random too
        self._new_goal(self._xy())
        return controller_input(observation, self._xy(), self.goal), info

    def episode_state(self) -> dict:
        """What a checkpoint of online training keeps beyond the simulator: the goal, and the
        generator that draws the next goal and the action noise."""
        return {"goal": self.goal.copy(), "rng": self.np_random.bit_generator.state}

    def load_episode_state(self, state: dict) -> None:
        self.goal = state["goal"].copy()
        self.np_random.bit_generator.state = state["rng"]

    def step(self, action):
        before = float(np.linalg.norm(self.goal - self._xy()))
        observation, _, terminated, truncated, info = self.env.step(
            noisy_action(action, self.np_random))
        after = float(np.linalg.norm(self.goal - self._xy()))
        progress = (before - after) / self.env.unwrapped.dt
        reward = (PROGRESS_SCALE * progress + info["reward_survive"] + info["reward_ctrl"]
                  + info["reward_contact"])
        info = {**info, "goal_distance": after, "goals_reached": 0}
        if after <= GOAL_RADIUS:
            info["goals_reached"] = 1
            self._new_goal(self._xy())
        return (controller_input(observation, self._xy(), self.goal), reward, terminated,
                truncated, info)


def make_ant_goal() -> AntGoal:
    return AntGoal(gym.make("Ant-v5", include_cfrc_ext_in_observation=False,
                            max_episode_steps=1000))
