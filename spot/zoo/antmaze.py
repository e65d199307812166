"""The AntMaze recipe: D4RL's ``generate_ant_maze_datasets`` on gymnasium-robotics' mazes.

Ids are ``zoo/antmaze-<dataset>`` for D4RL's six (umaze, umaze-diverse, medium-play,
medium-diverse, large-play, large-diverse). As D4RL made them (specs/data.md section 7.2):

- a **goal-reaching ant** (`spot.antmaze.AntGoal`: SAC on the AntMaze body in open ground,
  goals in a disk of radius 10, the goal's direction scaled to length 10, its state and the
  goal's direction in its heading frame: `spot.antmaze.controller_input`), trained by the
  trainer like the locomotion recipe's SAC runs (`train_controller`, snapshots every 10k
  steps, resumable);
- a **waypoint planner** over the maze's cells (`WaypointPlanner`: D4RL's, a breadth-first
  search to the goal's cell; the next cell's centre plus D4RL's noise is the waypoint, the goal
  itself from the cell before the goal's; cells placed as D4RL's ``_xy_to_rowcol`` places
  them), whose waypoint's direction the ant is fed;
- the ant's deterministic action plus Gaussian noise of std 0.2, clipped to [-1, 1];
- episodes of 1000 steps (D4RL's ran 1001) that never end at the goal, a new start and
  commanded goal each: umaze from cell (1, 1) to (3, 1); play from any free cell to one of
  D4RL's hand-picked goal cells (medium 3, large 7); diverse from any free cell to any free
  cell; 1M steps a dataset;
- rewards and terminals **relabelled against the evaluation goal** (1 where the next
  position lies within 0.5 m of one evaluation goal, drawn once for the file with D4RL's goal
  noise as D4RL's relabelling script drew its env's target), so terminals mark goal rows
  inside episodes and do not end them; ``infos/goal`` holds the commanded goal (D4RL's goal
  noise too, drawn at each episode's reset).

**Quality gate**: a maze's datasets are made only with a controller snapshot whose planner
plus controller, with the collection's noise, reach the goal in at least 80% of the evaluation
episodes on that maze (D4RL's evaluation start and goal, its time limit); `select_controller`
records each maze's measured rate in the manifest, shipped or not, and each file records its
episodes' success rate against their commanded goals.

What differs from D4RL's data (the body, its control rate and noise: `spot.antmaze`) makes
these files the suite's own benchmark, never D4RL's: reports name them zoo data.
"""
from __future__ import annotations

import math
import shutil
import sys
from collections import deque
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import gymnasium as gym
import h5py
import mujoco
import numpy as np
import torch
from tqdm import tqdm

from spot.antmaze import (
    ACTION_NOISE,
    CELL_SIZE,
    GOAL_RADIUS,
    MAZES,
    Maze,
    controller_input,
    d4rl_goal,
    make_antmaze,
    noisy_action,
)
from spot.data import zoo as files
from spot.data.d4rl import metadata_scalar, write_d4rl_hdf5
from spot.data.zoo import (
    RECIPE_VERSION,
    assets_dir,
    parse_zoo_id,
    policy_path,
    read_manifest,
    zoo_path,
)
from spot.errors import DatasetError
from spot.zoo.collect import SnapshotPolicy
from spot.zoo.manifest import dataset_stats, file_sha, record_file, write_manifest

CONTROLLER = "ant-goal"  # the controller's env, and its SAC run's name under the zoo's cache
EPISODE_STEPS = 1000
GATE = 0.8  # success rate on every maze a shipped controller reaches
GATE_EPISODES = 50
GATE_CANDIDATES = 5
CONFIRMATION_SEED = 10_000  # the chosen snapshot's fresh gate episodes (the candidates': 0, 1, ...)
COLLECTION_SEED = 3
RELABEL_SEED = 1_000_003  # added to the collection's seed: the file's evaluation goal's draw
# Raised with every change to what an AntMaze file holds for the same controller; a cached file
# of another version is refused. 2: D4RL's goal noise, rewards against one drawn goal (1:
# gymnasium-robotics' goal noise, rewards against the goal cell's centre; no version recorded).
ANTMAZE_RECIPE_VERSION = 2


@dataclass(frozen=True)
class Recipe:
    maze: str
    starts: str  # "fixed" (the evaluation's start cell) or "any" free cell
    goals: str  # "fixed" (the evaluation's goal cell), "play" (D4RL's hand-picked), "any"


RECIPES = {
    "umaze": Recipe("umaze", "fixed", "fixed"),
    "umaze-diverse": Recipe("umaze", "any", "any"),
    "medium-play": Recipe("medium", "any", "play"),
    "medium-diverse": Recipe("medium", "any", "any"),
    "large-play": Recipe("large", "any", "play"),
    "large-diverse": Recipe("large", "any", "any"),
}
# D4RL's hand-picked goal cells of its play datasets (gymnasium-robotics' _Diverse_G maps).
PLAY_GOALS = {"medium": ((2, 6), (5, 1), (6, 5)),
              "large": ((1, 6), (3, 5), (3, 10), (5, 2), (7, 4), (7, 6), (7, 9))}


class WaypointPlanner:
    """D4RL's navigation policy (``create_navigation_policy`` of its ``maze_env.py``) on the
    maze's cells.

    - The cell a point lies in is D4RL's ``_xy_to_rowcol``, ``int(1 + v / 4)`` along rows and
      columns from the start cell's centre (coordinates below it counted as 0): a cell's region
      runs from its centre to the next cell's centre along increasing rows and columns, half a
      cell off the walls' grid. So heading along increasing rows or columns the ant turns at a
      corner cell's centre, not as it enters the cell (which steers it across the wall's
      corner: the first planner here did that, and the ant caught on the UMaze's corners).
    - A breadth-first search from the goal's cell gives the next cell on a shortest path
      (through free cells; the ant's own cell may lie in a wall's region). The goal's cell is
      the one it lies in on the walls' grid: D4RL's goals (`spot.antmaze.d4rl_goal`) lie
      within 1.5 m of their cell's centre toward increasing rows and columns, where its
      lookup and the walls' grid agree; a goal of gymnasium-robotics' own noise (+-1 m around
      the centre), which the first datasets had, would lie in the wall beside it by D4RL's.
    - The waypoint is that cell's centre plus U[0, 1) m along increasing columns and rows
      (D4RL's ``add_random_noise``, drawn anew at every step), or the goal itself once the next
      cell is the goal's.
    """

    def __init__(self, maze: Maze):
        self.maze = maze
        self.free = set(maze.free_cells())
        self.goal = None
        self.target: tuple[int, int] | None = None
        self.distance: dict[tuple[int, int], int] = {}

    def cell(self, xy: np.ndarray) -> tuple[int, int]:
        """D4RL's cell of point ``xy`` (`Maze.xy_cell` is the walls' grid); this frame's y
        runs against the rows, D4RL's along them."""
        rows, columns = max(-float(xy[1]), 0.0), max(float(xy[0]), 0.0)
        return (self.maze.start[0] + int(rows // CELL_SIZE),
                self.maze.start[1] + int(columns // CELL_SIZE))

    def reset(self, goal: np.ndarray) -> None:
        """Plan to ``goal`` (a point of the observation's frame)."""
        self.goal = np.asarray(goal, dtype=np.float64)
        self.target = self.maze.xy_cell(self.goal)
        if self.target not in self.free:
            raise DatasetError(f"{self.maze.name}: goal {self.goal} lies in no free cell")
        self.distance = {self.target: 0}
        queue = deque([self.target])
        while queue:
            cell = queue.popleft()
            for near in _neighbours(cell):
                if near in self.free and near not in self.distance:
                    self.distance[near] = self.distance[cell] + 1
                    queue.append(near)

    def waypoint(self, xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Where the ant at ``xy`` is sent: the next cell's centre with D4RL's noise (from
        ``rng``), or the goal (from the goal's cell and the one before it, or from a point
        with no path known)."""
        here = self.cell(xy)
        if here == self.target:
            return self.goal
        near = min(_neighbours(here), key=lambda c: self.distance.get(c, math.inf))
        if near == self.target or near not in self.distance:
            return self.goal
        columns, rows = rng.uniform(0.0, 0.25 * CELL_SIZE, 2)
        return self.maze.cell_xy(near) + np.array([columns, -rows])


def _neighbours(cell: tuple[int, int]) -> list[tuple[int, int]]:
    return [(cell[0] + a, cell[1] + b) for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))]


class MazeDriver:
    """D4RL's data-collection policy: the planner's waypoint fed to the goal-reaching ant."""

    def __init__(self, controller: SnapshotPolicy, maze: Maze, noise: float = ACTION_NOISE):
        self.controller = controller
        self.planner = WaypointPlanner(maze)
        self.noise = noise

    def reset(self, goal: np.ndarray) -> None:
        self.planner.reset(goal)

    def __call__(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        xy = np.asarray(observation[:2], dtype=np.float64)
        inputs = controller_input(observation[2:], xy, self.planner.waypoint(xy, rng))
        return noisy_action(self.controller.mode(inputs), rng, self.noise).astype(np.float32)


def controller_path() -> Path:
    return policy_path("antmaze", "controller")


def _start_and_goal(recipe: Recipe, maze: Maze, rng: np.random.Generator):
    free = maze.free_cells()
    start = maze.start if recipe.starts == "fixed" else free[rng.integers(len(free))]
    goals = {"fixed": [maze.goal], "play": list(PLAY_GOALS.get(recipe.maze, ())),
             "any": free}[recipe.goals]
    return start, goals[rng.integers(len(goals))]


def collect(level: str, controller: SnapshotPolicy, size: int, seed: int = COLLECTION_SEED,
            progress: bool = True, description: str = "") -> tuple[dict, dict]:
    """``size`` rows of D4RL-layout AntMaze data of ``level`` and the episodes' statistics.

    Episode i resets with seed ``seed + i``; starts and goals, and the action noise, draw from
    ``numpy.random.default_rng(seed)``.
    """
    recipe = RECIPES[level]
    maze = MAZES[recipe.maze]
    env = make_antmaze(recipe.maze, maze_map=[list(row) for row in maze.layout],
                       max_episode_steps=EPISODE_STEPS, end_at_goal=False)
    driver = MazeDriver(controller, maze)
    rng = np.random.default_rng(seed)
    keys = ("observations", "next_observations", "actions", "infos/goal", "infos/qpos",
            "infos/qvel", "timeouts", "reached")
    columns: dict[str, list] = {key: [] for key in keys}
    rows, episode = 0, 0
    data = env.unwrapped.data
    try:
        with tqdm(total=size, desc=description, unit="step", disable=not progress,
                  mininterval=1.0) as bar:
            while rows < size:
                start, goal = _start_and_goal(recipe, maze, rng)
                observation, info = env.reset(seed=seed + episode,
                                              options={"reset_cell": np.array(start),
                                                       "goal_cell": np.array(goal)})
                driver.reset(info["goal"])
                for step in range(min(EPISODE_STEPS, size - rows)):
                    action = driver(observation, rng)
                    qpos, qvel = data.qpos.copy(), data.qvel.copy()
                    next_observation, _, _, truncated, info = env.step(action)
                    values = (observation, next_observation, action, info["goal"], qpos, qvel,
                              step == EPISODE_STEPS - 1, info["success"])
                    for key, value in zip(keys, values, strict=True):
                        columns[key].append(value)
                    observation = next_observation
                added = min(EPISODE_STEPS, size - rows)
                bar.update(added)
                rows += added
                episode += 1
    finally:
        env.close()
    arrays = {key: np.asarray(value, dtype=bool if key in ("timeouts", "reached")
                              else np.float32) for key, value in columns.items()}
    reached = arrays.pop("reached")
    evaluation_goal = d4rl_goal(maze, maze.goal, np.random.default_rng(seed + RELABEL_SEED))
    arrays["rewards"], arrays["terminals"] = relabel(arrays["next_observations"],
                                                     evaluation_goal)
    starts = np.concatenate([[0], np.flatnonzero(arrays["timeouts"]) + 1])
    complete = [slice(a, b) for a, b in zip(starts[:-1], starts[1:], strict=True)]
    episodes = {"episodes": len(complete), "evaluation_goal": evaluation_goal.tolist(),
                "commanded_success_rate": float(np.mean([reached[s].any() for s in complete]))
                if complete else float("nan")}
    return arrays, episodes


def relabel(next_observations: np.ndarray,
            evaluation_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D4RL's relabelling: (rewards, terminals), 1 and True where the next position lies
    within 0.5 m of ``evaluation_goal`` (a point of the observation's frame), whatever goal the
    episode was given."""
    near = np.linalg.norm(next_observations[:, :2] - evaluation_goal, axis=1) <= GOAL_RADIUS
    return near.astype(np.float32), near


@dataclass(frozen=True)
class GateResult:
    """One maze's gate episodes: the fraction reaching the goal, and of those that did not,
    how many ended with the ant on its back (the torso's up axis below the horizon), the
    failure an ant cannot recover from."""

    rate: float
    failed: int
    on_its_back: int


def upside_down(qpos: np.ndarray) -> bool:
    """Whether the torso's up axis points below the horizon (quaternion w, x, y, z at
    qpos[3:7]: the up axis's height is 1 - 2 (x^2 + y^2))."""
    return bool(1.0 - 2.0 * (qpos[4] ** 2 + qpos[5] ** 2) < 0.0)


def _gate_episodes(maze_name: str, controller: SnapshotPolicy, episodes: int,
                   seed: int) -> GateResult:
    """Planner plus controller, with the collection's noise, from D4RL's evaluation start to its
    goal, under its time limit: the episodes that reach the goal, and how the others ended."""
    env = make_antmaze(maze_name)
    driver = MazeDriver(controller, MAZES[maze_name])
    rng = np.random.default_rng(seed)
    successes = on_its_back = 0
    try:
        for episode in range(episodes):
            observation, info = env.reset(seed=seed + episode)
            driver.reset(info["goal"])
            terminated = truncated = False
            while not (terminated or truncated):
                observation, _, terminated, truncated, info = env.step(driver(observation, rng))
            successes += bool(terminated)
            on_its_back += not terminated and upside_down(env.unwrapped.data.qpos)
    finally:
        env.close()
    return GateResult(successes / episodes, episodes - successes, on_its_back)


def gate(controller: SnapshotPolicy, episodes: int = GATE_EPISODES, seed: int = 0,
         mazes: tuple[str, ...] = tuple(MAZES)) -> dict[str, GateResult]:
    """Each maze's gate episodes with planner plus ``controller`` (`_gate_episodes`)."""
    return {maze: _gate_episodes(maze, controller, episodes, seed) for maze in mazes}


def train_controller(steps: int | None = None, progress: bool = True, seed: int = 0) -> dict:
    """Run (or resume, or extend) the goal-reaching ant's SAC run (the locomotion recipe's
    `train_behavior` on the ``ant-goal`` env: snapshots and stochastic evaluations every 10k
    steps, a checkpoint at each)."""
    from spot.zoo.locomotion import train_behavior

    return train_behavior(CONTROLLER, steps, progress, seed)


def _gate_one_maze(path: str, episodes: int, seed: int, maze: str) -> GateResult:
    """One maze's gate of the snapshot at ``path``, in a worker process."""
    torch.set_num_threads(1)
    return gate(SnapshotPolicy(Path(path), CONTROLLER), episodes, seed, (maze,))[maze]


def gate_snapshots(paths: dict[int, Path], episodes: int, seed: int = 0,
                   jobs: int = 1) -> dict[int, dict[str, GateResult]]:
    """Each snapshot's `gate` (``paths``: step -> file), ``jobs`` mazes at a time in worker
    processes, with a line on stderr as each is done. The results do not depend on ``jobs``:
    a maze's episodes are drawn from their seeds alone."""
    if jobs == 1:
        results = {}
        for step, path in paths.items():
            results[step] = gate(SnapshotPolicy(path, CONTROLLER), episodes, seed)
            rates = ", ".join(f"{maze} {r.rate:.0%}" for maze, r in results[step].items())
            print(f"gate: step {step:,}: {rates}", file=sys.stderr, flush=True)
        return results
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_gate_one_maze, str(path), episodes, seed, maze): (step, maze)
                   for step, path in paths.items() for maze in MAZES}
        done: dict[tuple[int, str], GateResult] = {}
        for future in as_completed(futures):
            step, maze = futures[future]
            done[step, maze] = future.result()
            print(f"gate: step {step:,}, {maze}: {done[step, maze].rate:.0%} ({len(done)} of "
                  f"{len(futures)})", file=sys.stderr, flush=True)
    return {step: {maze: done[step, maze] for maze in MAZES} for step in paths}


def select_controller(episodes: int = GATE_EPISODES, candidates: int = GATE_CANDIDATES,
                      jobs: int = 1) -> dict:
    """Gate the controller run's best snapshots (by their 5-episode training return) on every
    maze, choose the best (the one passing, at least `GATE`, on the most mazes, then the one
    with the highest lowest rate), and gate it again on fresh episodes: the best of several
    candidates on the same episodes is flattered by its luck, the fresh rates are not, and they
    decide. It is shipped if it passes on any maze, and makes the datasets of those mazes only
    (`unavailable`); the manifest records every candidate's rates, shipped or not. A controller
    already shipped is replaced only by one that passes on a superset of its mazes (the
    manifest's records of the AntMaze files it made go with it); a selection that does not is
    recorded under ``not_shipped``. ``jobs``: mazes gated at a time (`gate_snapshots`)."""
    from spot.zoo.locomotion import _behavior_metrics, behavior_run_dir, best_snapshots

    rows = _behavior_metrics(CONTROLLER)
    snapshots = behavior_run_dir(CONTROLLER) / "snapshots"
    steps = best_snapshots(rows, snapshots, candidates)
    if not steps:
        raise DatasetError(f"no controller snapshots in {snapshots} (spot datasets "
                           f"train-behavior {CONTROLLER})")

    def path(step: int) -> Path:
        return snapshots / f"step_{step:08d}.pt"

    gated = gate_snapshots({step: path(step) for step in steps}, episodes, jobs=jobs)
    rates = {step: {maze: result.rate for maze, result in gated[step].items()}
             for step in steps}

    def passed(step: int) -> int:
        return sum(rate >= GATE for rate in rates[step].values())

    best = max(rates, key=lambda step: (passed(step), min(rates[step].values())))
    confirmed = gate_snapshots({best: path(best)}, episodes, CONFIRMATION_SEED, jobs)[best]
    mazes = [maze for maze, result in confirmed.items() if result.rate >= GATE]
    manifest = read_manifest()
    entry = manifest["envs"].setdefault("antmaze", {})
    selection = {
        "rule": f"planner plus controller (action noise {ACTION_NOISE}) from D4RL's evaluation "
                f"start to its goal, {episodes} episodes a maze, at least {GATE:.0%} on a maze "
                "for its datasets, measured on fresh episodes for the best candidate",
        "env_version": _run_env_version(),
        "candidates": {str(step): rate for step, rate in rates.items()},
        "chosen": best,
        "confirmed": {maze: result.rate for maze, result in confirmed.items()},
        "passed": len(mazes) == len(MAZES), "mazes_passed": mazes,
        "failures": {maze: {"failed": result.failed, "on_its_back": result.on_its_back}
                     for maze, result in confirmed.items()},
        "steps_trained": int(rows[-1]["step"])}
    shipped = shipped_controller(manifest)
    if shipped and not controller_path().is_file():  # a record of nothing: not shipped
        del entry["policies"]["controller"]
        shipped = {}
    kept = shipped.get("mazes", [])
    if shipped and not set(mazes) > set(kept):
        # Its datasets were made with the shipped one: replacing it unmakes them, worth it only
        # for a superset of its mazes.
        step = f"step {shipped['step']:,}: " if "step" in shipped else ""
        entry["not_shipped"] = selection | {
            "why": f"passed on {', '.join(mazes) or 'no maze'}; the shipped controller "
                   f"({step}{', '.join(kept) or 'no maze'}) is kept"}
        write_manifest(manifest)
        return entry
    if shipped:  # the files recorded were made with the one replaced
        for dataset_id in [d for d in manifest["datasets"] if d.startswith("zoo/antmaze-")]:
            del manifest["datasets"][dataset_id]
    entry.pop("not_shipped", None)
    entry["gate"] = selection
    if mazes:
        target = controller_path()
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(snapshots / f"step_{best:08d}.pt", target)
        entry.setdefault("policies", {})["controller"] = {
            "file": str(target.relative_to(assets_dir())), "step": best,
            "env_version": selection["env_version"], "sha256": file_sha(target),
            "gate": selection["confirmed"], "mazes": mazes}
    write_manifest(manifest)
    return entry


def _run_env_version() -> int | None:
    """The goal-reaching ant's version the controller run trained on (its checkpoint's record;
    None without one)."""
    from spot.zoo.locomotion import behavior_run_dir

    checkpoint = behavior_run_dir(CONTROLLER) / "checkpoint.pt"
    if not checkpoint.is_file():
        return None
    return torch.load(checkpoint, map_location="cpu", weights_only=False,
                      mmap=True).get("env_version")


def record(dataset_id: str, progress: bool = False) -> dict:
    """Record a generated full-size AntMaze file in the manifest, with its episodes' success
    rate against their commanded goals."""
    with h5py.File(zoo_path(dataset_id), "r") as handle:
        commanded = float(handle["metadata/commanded_success_rate"][()])
    return record_file(dataset_id, extra={"commanded_success_rate": commanded})


def shipped_controller(manifest: dict | None = None) -> dict:
    """The entry of the shipped controller in ``manifest`` (the zoo's own by default; {} if
    none)."""
    manifest = read_manifest() if manifest is None else manifest
    return manifest["envs"].get("antmaze", {}).get("policies", {}).get("controller", {})


def unavailable(dataset_id: str, size: int | None = None) -> str | None:
    """Why ``dataset_id`` cannot be made here (None: it is cached, or the shipped controller
    passed the gate on its maze)."""
    path = zoo_path(dataset_id, size)
    if path.is_file():
        return _made_with_another_recipe(path) or _made_with_another_controller(path)
    if not controller_path().is_file():
        return (f"no AntMaze controller in the zoo yet (spot datasets train-behavior "
                f"{CONTROLLER}, then spot datasets select-controller)")
    maze = RECIPES[parse_zoo_id(dataset_id)[1]].maze
    shipped = shipped_controller()
    if maze in shipped.get("mazes", ()):
        return None
    rate = shipped.get("gate", {}).get(maze)
    measured = f"reached its goal in {rate:.0%} of the gate's episodes" if rate is not None else (
        "has no gate result for it in the manifest")
    return (f"the zoo's AntMaze controller failed the gate on the {maze} maze ({measured}; "
            f"the gate is {GATE:.0%}): train on and select again")


def _file_metadata(path: Path, name: str):
    """The scalar ``metadata/<name>`` of the HDF5 file at ``path`` (None if it has none)."""
    with h5py.File(path, "r") as handle:
        value = handle.get(f"metadata/{name}")
        return metadata_scalar(value[()]) if value is not None else None


def _made_with_another_recipe(path: Path) -> str | None:
    """Why a cached file is not this recipe's (None: it is)."""
    version = int(_file_metadata(path, "antmaze_recipe_version") or 1)  # 1 recorded none
    if version == ANTMAZE_RECIPE_VERSION:
        return None
    return (f"{path} was made by version {version} of the AntMaze recipe, this is version "
            f"{ANTMAZE_RECIPE_VERSION}; delete it to generate it again")


def _made_with_another_controller(path: Path) -> str | None:
    """Why a cached file is not the shipped controller's (None: it is, or none is shipped)."""
    shipped = shipped_controller()
    if "sha256" not in shipped:
        return None
    if _file_metadata(path, "controller_sha256") == shipped["sha256"]:
        return None
    return (f"{path} was made with another AntMaze controller than the one shipped; delete it "
            "to generate it again")


def generate(dataset_id: str, size: int | None = None, progress: bool = True) -> Path:
    """Collect zoo AntMaze dataset ``dataset_id`` (``size`` rows; 1M by default)."""
    _, level = parse_zoo_id(dataset_id)
    if size is not None and size < 2:
        raise DatasetError(f"{dataset_id}: size must be at least 2, got {size}")
    path = controller_path()
    why = unavailable(dataset_id, size)
    if why is not None:
        raise DatasetError(f"{dataset_id}: {why}")
    shipped = shipped_controller()
    recipe = RECIPES[level]
    arrays, episodes = collect(level, SnapshotPolicy(path, CONTROLLER),
                               files.FULL_SIZE if size is None else size,
                               progress=progress, description=dataset_id)
    stats = dataset_stats(arrays, "antmaze")
    maze = MAZES[recipe.maze]
    metadata = {
        "source": "zoo", "dataset_id": dataset_id, "env_id": maze.gym_id, "level": level,
        "recipe": f"D4RL's AntMaze recipe v{RECIPE_VERSION}: waypoint planner and "
                  f"goal-reaching ant, action noise {ACTION_NOISE}, starts {recipe.starts}, "
                  f"goals {recipe.goals}, rewards relabelled against the evaluation goal",
        "recipe_version": RECIPE_VERSION, "antmaze_recipe_version": ANTMAZE_RECIPE_VERSION,
        "size": stats["rows"], "seed": COLLECTION_SEED,
        "evaluation_goal_cell": list(maze.goal), "evaluation_start_cell": list(maze.start),
        "evaluation_goal": episodes["evaluation_goal"],
        "gymnasium_version": gym.__version__, "mujoco_version": mujoco.__version__,
        "numpy_version": np.__version__, "torch_version": torch.__version__,
        "controller_sha256": file_sha(path), "controller_step": shipped.get("step", -1),
        "behavior_episodes": episodes["episodes"],
        "commanded_success_rate": episodes["commanded_success_rate"],
        "behavior_return_mean": stats.get("return_mean", float("nan"))}
    out = zoo_path(dataset_id, size)
    write_d4rl_hdf5(out, arrays, metadata)
    return out
