"""AntMaze evaluation with D4RL's semantics on gymnasium-robotics' AntMaze (`spot.antmaze`)."""
from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from spot.antmaze import GOAL_RADIUS, MAZES, make_antmaze, maze_of  # noqa: E402
from spot.envs import env_info, env_of, make_env  # noqa: E402
from spot.errors import SpotError  # noqa: E402


@pytest.mark.parametrize("name, maze", [
    ("antmaze-umaze-v2", "umaze"), ("antmaze-umaze-diverse-v0", "umaze"),
    ("zoo/antmaze-medium-play", "medium"), ("minari:D4RL/antmaze/large-diverse-v1", "large"),
    ("Ant_maze_big-maze_noisy_multistart_True_multigoal_False_sparse_fixed.hdf5", "medium"),
    ("Ant_maze_hardest-maze_noisy_multistart_True_multigoal_True_sparse.hdf5", "large"),
    ("Ant_maze_u-maze_noisy_multistart_False_multigoal_False_sparse.hdf5", "umaze"),
    ("antmaze-ultra-play-v0", None)])
def test_the_maze_of_a_dataset_name(name, maze):
    assert maze_of(name) == maze
    assert env_of("antmaze", name) == (f"antmaze-{maze}" if maze else None)


@pytest.mark.parametrize("env_id, maze", [
    ("AntMaze_UMaze-v4", "umaze"), ("AntMaze_Medium_Diverse_GR-v4", "medium"),
    ("AntMaze_Large-v5", "large")])
def test_the_maze_of_a_recorded_env_where_the_name_does_not_say(env_id, maze):
    assert env_of("antmaze", "minari:my-antmaze-v0", env_id) == f"antmaze-{maze}"


def test_an_antmaze_name_without_its_maze_is_refused_in_one_line():
    with pytest.raises(SpotError, match="does not say its maze") as error:
        env_info(env_of("antmaze", "antmaze-ultra-play-v0") or "antmaze")
    assert "\n" not in str(error.value)
    with pytest.raises(SpotError, match="unknown AntMaze maze 'tiny'"):
        make_antmaze("tiny")


def place(env, xy) -> None:
    """Put the ant's torso at ``xy`` (the observation's frame), at rest."""
    inner = env.unwrapped
    qpos, qvel = inner.data.qpos.copy(), inner.data.qvel.copy()
    qpos[:2] = np.asarray(xy) + env.origin
    inner.ant_env.set_state(qpos, np.zeros_like(qvel))


@pytest.mark.parametrize("maze", list(MAZES))
def test_d4rl_observation_start_goal_and_time_limit(maze):
    env = make_env(f"antmaze-{maze}")
    spec = MAZES[maze]
    observation, info = env.reset(seed=3)
    assert observation.shape == (29,) and env_info(f"antmaze-{maze}").obs_dim == 29
    # D4RL's layout: the torso's x, y, then qpos[2:15] and qvel[:14]
    data = env.unwrapped.data
    np.testing.assert_allclose(observation[2:15], data.qpos[2:15])
    np.testing.assert_allclose(observation[15:], data.qvel[:14])
    # the origin at the start cell's centre; gymnasium-robotics' start noise is +-1 m
    assert np.all(np.abs(observation[:2]) <= 1.0)
    rows = spec.goal[0] - spec.start[0]
    cols = spec.goal[1] - spec.start[1]
    # D4RL's goal noise: 0 to 1.5 m toward increasing columns and rows (this frame's y is
    # against rows)
    offset = info["goal"] - [4.0 * cols, -4.0 * rows]
    assert 0.0 <= offset[0] < 1.5 and -1.5 < offset[1] <= 0.0
    np.testing.assert_allclose(env.unwrapped.goal - env.unwrapped.data.qpos[:2]
                               + observation[:2], info["goal"])
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        observation, reward, terminated, truncated, info = env.step(np.zeros(8))
        steps += 1
    assert (steps, terminated, reward) == (spec.max_episode_steps, False, 0.0)
    env.close()


@pytest.mark.parametrize("maze", list(MAZES))
def test_the_world_origin_is_where_gymnasium_robotics_puts_the_start_cell(maze):
    env = make_antmaze(maze)
    start = env.unwrapped.maze.cell_rowcol_to_xy(np.array(MAZES[maze].start))
    np.testing.assert_allclose(MAZES[maze].world_origin(), start)
    env.close()


@pytest.mark.parametrize("maze", list(MAZES))
def test_a_minari_antmaze_dataset_loads_in_the_evaluation_envs_frame(tmp_path, maze):
    """A Minari AntMaze dataset records gymnasium-robotics' Dict observations, x, y in the
    world frame: loaded, its rows are what the evaluation env observes in the same states."""
    import json

    import h5py

    from spot import data

    env = make_env(f"antmaze-{maze}")
    observation, _ = env.reset(seed=0)
    world, flat = [], [observation]
    for action in np.random.default_rng(0).uniform(-1, 1, size=(5, 8)):
        world.append(env.unwrapped.data.qpos[:2].copy())  # achieved_goal
        observation, *_ = env.step(action)
        flat.append(observation)
    world.append(env.unwrapped.data.qpos[:2].copy())
    env.close()
    flat, world = np.array(flat), np.array(world)
    dataset_id = {"umaze": "D4RL/antmaze/umaze-v1", "medium": "D4RL/antmaze/medium-play-v1",
                  "large": "D4RL/antmaze/large-play-v1"}[maze]
    directory = tmp_path / dataset_id
    (directory / "data").mkdir(parents=True)
    with h5py.File(directory / "data" / "main_data.hdf5", "w") as handle:
        episode = handle.create_group("episode_0")
        episode["observations/achieved_goal"] = world
        episode["observations/desired_goal"] = np.zeros_like(world)
        episode["observations/observation"] = flat[:, 2:]
        episode["actions"] = np.zeros((5, 8), np.float32)
        episode["rewards"] = np.zeros(5)
        episode["terminations"] = np.zeros(5, bool)
        episode["truncations"] = np.arange(5) == 4
    env_id = MAZES[maze].gym_id.replace("-v5", "-v4")
    (directory / "data" / "metadata.json").write_text(json.dumps({
        "dataset_id": dataset_id, "total_episodes": 1, "total_steps": 5, "data_format": "hdf5",
        "env_spec": json.dumps({"id": env_id, "max_episode_steps": 1000})}))
    dataset = data.load(str(directory), view="transitions")
    assert dataset.env == f"antmaze-{maze}"
    np.testing.assert_allclose(dataset.observations, flat[:-1], atol=1e-5)
    np.testing.assert_allclose(dataset.next_observations, flat[1:], atol=1e-5)


def test_the_episode_ends_at_the_goal_within_d4rls_half_metre():
    env = make_antmaze("umaze")
    env.reset(seed=0)
    goal = env.goal()
    place(env, goal + [0.6, 0.0])  # outside the radius
    _, reward, terminated, _, info = env.step(np.zeros(8))
    assert (reward, terminated, info["success"]) == (0.0, False, False)
    place(env, goal + [0.47, 0.0])  # inside D4RL's 0.5, outside gymnasium-robotics' 0.45
    _, reward, terminated, _, info = env.step(np.zeros(8))
    assert info["distance"] <= GOAL_RADIUS
    assert (reward, terminated, info["success"]) == (1.0, True, True)
    env.close()


def test_the_evaluator_scores_antmaze_episodes_as_success_or_failure():
    from spot.evaluate import Evaluator

    evaluator = Evaluator("antmaze-umaze", episodes=2, seeds=[0])
    returns = evaluator(lambda observations: np.zeros((*observations.shape[:-1], 8)))
    assert returns.shape == (1, 2) and set(np.unique(returns)) <= {0.0, 1.0}
    evaluator.close()


def test_the_goal_reaching_ant_is_paid_for_progress_toward_its_goal():
    """Reward = 10 x the metres per second gained on the goal + Ant-v5's healthy reward and
    costs; the observation ends with the goal's direction scaled to length 10, in the torso's
    heading frame."""
    from spot.antmaze import PROGRESS_SCALE, make_ant_goal

    env = make_ant_goal()
    observation, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        data = env.unwrapped.data
        xy = data.qpos[:2].copy()
        before = np.linalg.norm(env.goal - xy)
        goal = env.goal.copy()
        heading = np.zeros(3)  # the torso's x axis, in the world
        mujoco.mju_rotVecQuat(heading, np.array([1.0, 0.0, 0.0]), data.qpos[3:7])
        yaw = np.arctan2(heading[1], heading[0])
        ahead = np.array([np.cos(yaw), np.sin(yaw)])
        left = np.array([-np.sin(yaw), np.cos(yaw)])
        np.testing.assert_allclose(observation[27:], [(goal - xy) @ ahead * 10 / before,
                                                      (goal - xy) @ left * 10 / before])
        observation, reward, _, _, info = env.step(rng.uniform(-1, 1, 8))
        after = np.linalg.norm(goal - env.unwrapped.data.qpos[:2])
        assert info["goal_distance"] == pytest.approx(after)
        costs = info["reward_survive"] + info["reward_ctrl"] + info["reward_contact"]
        assert reward == pytest.approx(PROGRESS_SCALE * (before - after) / 0.05 + costs)
    assert PROGRESS_SCALE == 10.0
    env.close()


def test_the_goal_reaching_ant_walks_under_the_collections_action_noise(monkeypatch):
    """The body gets the action plus N(0, 0.2) from the env's generator, clipped to [-1, 1]:
    the noise the datasets are collected with (`spot.zoo.antmaze.MazeDriver`)."""
    from spot.antmaze import ACTION_NOISE, make_ant_goal

    env = make_ant_goal()
    env.reset(seed=3)
    applied = []
    inner_step = env.env.step
    monkeypatch.setattr(env.env, "step", lambda a: applied.append(np.copy(a)) or inner_step(a))
    actions = [np.zeros(8)] * 200 + [np.full(8, 0.9)] * 20
    expected = []
    for action in actions:
        generator = copy.deepcopy(env.np_random)
        expected.append(np.clip(action + ACTION_NOISE * generator.standard_normal(8), -1, 1))
        env.step(action)
    np.testing.assert_allclose(applied, expected)
    assert np.std(applied[:200]) == pytest.approx(0.2, abs=0.02)
    assert np.max(applied[200:]) == 1.0  # clipped
    assert ACTION_NOISE == 0.2
    env.close()



def test_the_controllers_input_does_not_change_when_the_ant_is_turned_about_the_vertical():
    """The same ant turned by 2.5 rad (position, goal, orientation and velocity with it) gets
    the same controller input, and with the same actions stays on the same input for steps:
    the heading frame holds; and its tilt is a unit quaternion with no yaw left."""
    from spot.antmaze import controller_input, make_ant_goal

    env = make_ant_goal()
    env.reset(seed=1)
    model, data = env.unwrapped.model, env.unwrapped.data
    rng = np.random.default_rng(0)
    for _ in range(30):  # a tumbled, moving ant
        env.step(rng.uniform(-1, 1, 8))
    qpos, qvel = data.qpos.copy(), data.qvel.copy()
    goal = qpos[:2] + [3.0, -4.0]
    angle = 2.5
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    turned_qpos, turned_qvel = qpos.copy(), qvel.copy()
    turned_qpos[:2] = turn @ qpos[:2]
    mujoco.mju_mulQuat(turned_qpos[3:7], [np.cos(angle / 2), 0, 0, np.sin(angle / 2)], qpos[3:7])
    turned_qvel[:2] = turn @ qvel[:2]  # the angular velocity (qvel[3:6]) is the torso's own
    actions = rng.uniform(-1, 1, (10, 8))

    def inputs(qpos, qvel, goal):
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        seen = []
        for action in actions:
            seen.append(controller_input(np.concatenate([data.qpos[2:], data.qvel]),
                                         data.qpos[:2], goal))
            env.unwrapped.do_simulation(action, env.unwrapped.frame_skip)
        return np.array(seen)

    plain, turned = inputs(qpos, qvel, goal), inputs(turned_qpos, turned_qvel, turn @ goal)
    np.testing.assert_allclose(turned, plain, atol=1e-8)
    assert not np.allclose(plain[0], plain[-1])  # it moved
    tilt = plain[:, 1:5]
    np.testing.assert_allclose(np.linalg.norm(tilt, axis=1), 1.0)
    assert (tilt[:, 0] >= 0).all()
    np.testing.assert_allclose(2 * (tilt[:, 0] * tilt[:, 3] + tilt[:, 1] * tilt[:, 2]), 0.0,
                               atol=1e-12)  # the x axis's y component: heading 0
    env.close()


# The AntMaze recipe (spot.zoo.antmaze)

def test_cells_and_points_agree_with_gymnasium_robotics():
    for name, maze in MAZES.items():
        env = make_antmaze(name)
        inner = env.unwrapped.maze
        for cell in maze.free_cells():
            xy = inner.cell_rowcol_to_xy(np.array(cell)) - env.origin
            np.testing.assert_allclose(maze.cell_xy(cell), xy)
            assert maze.xy_cell(xy + [1.9, -1.9]) == cell  # anywhere inside the cell
        env.close()


def test_the_planner_leads_round_the_umaze_wall_to_the_goal():
    from spot.zoo.antmaze import WaypointPlanner

    maze = MAZES["umaze"]
    planner = WaypointPlanner(maze)
    rng = np.random.default_rng(0)
    goal = maze.cell_xy(maze.goal) + [0.3, -0.2]
    planner.reset(goal)
    cell, path = maze.start, [maze.start]
    while cell != maze.goal:
        cell = maze.xy_cell(planner.waypoint(maze.cell_xy(cell), rng))
        path.append(cell)
    assert path == [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)]
    np.testing.assert_array_equal(planner.waypoint(maze.cell_xy(maze.goal), rng), goal)
    with pytest.raises(Exception, match="lies in no free cell"):
        planner.reset(maze.cell_xy((2, 1)))  # a wall


def test_the_planner_places_the_ant_in_cells_as_d4rls_xy_to_rowcol():
    """A cell's region runs from its centre to the next centre along increasing rows and
    columns (D4RL: int(1 + v / 4)), so the ant heading along row 1 is sent round the UMaze's
    first corner only past the corner cell's centre; waypoints carry D4RL's U[0, 1) m noise
    along increasing columns and rows (this frame's y runs against the rows); a goal just
    off its cell's centre toward the wall (gymnasium-robotics' noise) is still the goal's
    cell, and the goal is the waypoint from the cell before it."""
    from spot.zoo.antmaze import WaypointPlanner

    maze = MAZES["umaze"]
    planner = WaypointPlanner(maze)
    rng = np.random.default_rng(0)
    planner.reset(maze.cell_xy(maze.goal) + [-0.5, 0.5])  # toward the wall of cells (2, *)
    corner = maze.cell_xy((1, 3))
    assert planner.cell(corner + [-0.1, 0.0]) == (1, 2)
    assert planner.cell(corner + [0.1, -3.9]) == (1, 3)
    assert planner.cell(corner + [0.1, 0.5]) == (1, 3)  # below 0 along the rows counts as 0
    before = np.array([planner.waypoint(corner + [-0.5, 0.0], rng) for _ in range(200)])
    past = np.array([planner.waypoint(corner + [0.5, 0.0], rng) for _ in range(200)])
    for waypoints, cell in ((before, (1, 3)), (past, (2, 3))):
        offset = waypoints - maze.cell_xy(cell)
        assert (offset[:, 0] >= 0).all() and (offset[:, 0] < 1).all()
        assert (offset[:, 1] <= 0).all() and (offset[:, 1] > -1).all()
        assert offset.std(axis=0).min() > 0.2  # drawn anew each time
    # from (3, 2) the next cell is the goal's: the goal itself
    goal_side = maze.cell_xy((3, 2)) + [0.5, -0.5]
    np.testing.assert_array_equal(planner.waypoint(goal_side, rng), planner.goal)


def test_goals_are_drawn_with_d4rls_noise_at_every_reset():
    """D4RL's goal_sampler: the cell's centre plus U[0, 1) + U[0, 0.5) metres toward
    increasing columns and rows, anew at each reset (its v2 environments); the episode is
    scored against that goal."""
    from spot.antmaze import d4rl_goal

    maze = MAZES["umaze"]
    offsets = np.array([d4rl_goal(maze, maze.goal, np.random.default_rng(seed))
                        for seed in range(2000)]) - maze.cell_xy(maze.goal)
    assert offsets[:, 0].min() >= 0.0 and offsets[:, 0].max() < 1.5
    assert offsets[:, 1].max() <= 0.0 and offsets[:, 1].min() > -1.5
    np.testing.assert_allclose(offsets.mean(axis=0), [0.75, -0.75], atol=0.03)
    np.testing.assert_allclose(offsets.std(axis=0), np.sqrt(1 / 12 + 0.25 / 12), atol=0.02)
    env = make_antmaze("umaze")
    goals = [env.reset(seed=seed)[1]["goal"] for seed in (0, 0, 1)]
    np.testing.assert_array_equal(goals[0], goals[1])
    assert not np.array_equal(goals[0], goals[2])
    # the generator's goal cell, through gymnasium-robotics' options, gets the same noise
    _, info = env.reset(seed=5, options={"goal_cell": np.array([1, 3]),
                                         "reset_cell": np.array([1, 1])})
    offset = info["goal"] - maze.cell_xy((1, 3))
    assert 0.0 <= offset[0] < 1.5 and -1.5 < offset[1] <= 0.0
    env.close()


def test_rewards_and_terminals_are_relabelled_against_the_evaluation_goal():
    from spot.zoo.antmaze import relabel

    maze = MAZES["medium"]
    goal = maze.cell_xy(maze.goal) + [0.8, -0.3]
    next_observations = np.zeros((4, 29), dtype=np.float32)
    next_observations[:, :2] = [goal + [0.49, 0.0], goal + [0.0, -0.51], [0.0, 0.0], goal]
    rewards, terminals = relabel(next_observations, goal)
    assert terminals.tolist() == [True, False, False, True]
    assert rewards.tolist() == [1.0, 0.0, 0.0, 1.0]


@pytest.fixture
def controller(tmp_path, monkeypatch):
    """An untrained goal-reaching ant shipped as the zoo's AntMaze controller."""
    import torch

    from spot.sac import TanhGaussianActor
    from spot.zoo import antmaze as recipe

    monkeypatch.setenv("SPOT_ZOO_ASSETS", str(tmp_path / "assets"))
    torch.manual_seed(0)
    path = recipe.controller_path()
    path.parent.mkdir(parents=True)
    torch.save(TanhGaussianActor(1, 29, 8, 1.0).state_dict(), path)
    _ship_controller(path, list(MAZES))
    return path


def _ship_controller(path, mazes, step=950_000):
    """The manifest's record of a controller that passed the gate on ``mazes`` (``step``
    None: a record without it)."""
    from spot.data.zoo import assets_dir, read_manifest
    from spot.zoo.manifest import file_sha, write_manifest

    manifest = read_manifest()
    manifest["envs"].setdefault("antmaze", {})["policies"] = {"controller": {
        "file": str(path.relative_to(assets_dir())), "sha256": file_sha(path), "mazes": mazes,
        "gate": {maze: 0.9 if maze in mazes else 0.4 for maze in MAZES}}}
    if step is not None:
        manifest["envs"]["antmaze"]["policies"]["controller"]["step"] = step
    write_manifest(manifest)


def test_a_controller_that_failed_the_gate_on_a_maze_makes_no_datasets_of_it(controller):
    from spot import zoo
    from spot.errors import DatasetError

    _ship_controller(controller, ["umaze", "medium"])
    assert zoo.unavailable("zoo/antmaze-medium-play", 2000) is None
    why = zoo.unavailable("zoo/antmaze-large-diverse", 2000)
    assert why == ("the zoo's AntMaze controller failed the gate on the large maze (reached its "
                   "goal in 40% of the gate's episodes; the gate is 80%): train on and select "
                   "again")
    with pytest.raises(DatasetError, match="failed the gate on the large maze"):
        zoo.ensure("zoo/antmaze-large-play", 2000, progress=False)


def test_a_generated_antmaze_file_is_d4rls_layout_and_recipe(controller):
    import h5py

    from spot import data, zoo
    from spot.zoo.antmaze import PLAY_GOALS

    assert zoo.unavailable("zoo/antmaze-medium-play", 2500) is None
    zoo.ensure("zoo/antmaze-medium-play", 2500, progress=False)
    dataset = data.load("zoo/antmaze-medium-play", size=2500, view="transitions")
    assert (dataset.family, dataset.env, dataset.obs_dim, dataset.act_dim) == (
        "antmaze", "antmaze-medium", 29, 8)
    assert dataset.source == "zoo" and (dataset.ref_min_score, dataset.ref_max_score) == (0, 1)
    with h5py.File(dataset.path) as handle:
        timeouts = handle["timeouts"][()]
        goals = handle["infos/goal"][()]
        assert handle["infos/qpos"].shape == (2500, 15) and handle["infos/qvel"].shape == (
            2500, 14)
        np.testing.assert_allclose(handle["observations"][:, 2:15], handle["infos/qpos"][:, 2:],
                                   atol=1e-6)
        assert handle["metadata/env_id"][()] == b"AntMaze_Medium-v5"
        evaluation_goal = handle["metadata/evaluation_goal"][()]
        rewards = handle["rewards"][()]
        next_positions = handle["next_observations"][:, :2]
        rows = slice(0, 2500, 61)
        replay = [handle[key][rows] for key in ("infos/qpos", "infos/qvel", "actions",
                                                "observations", "next_observations")]
    assert np.flatnonzero(timeouts).tolist() == [999, 1999]  # 1000-step episodes
    # The evaluation env, set to a row's recorded state, sees the row's observation, and one
    # step with its action gives its next observation: the file is the env the agents meet.
    env = make_antmaze("medium")
    env.reset(seed=0)
    ant = env.unwrapped.ant_env
    for qpos, qvel, action, observation, next_observation in zip(*replay, strict=True):
        ant.set_state(qpos.astype(np.float64), qvel.astype(np.float64))
        seen = np.concatenate([ant.data.qpos[:2] - env.origin, ant.data.qpos[2:15],
                               ant.data.qvel[:14]])
        np.testing.assert_allclose(seen, observation, atol=1e-5)
        np.testing.assert_allclose(env.step(action)[0], next_observation, atol=1e-4)
    env.close()
    # play: every commanded goal a hand-picked cell's plus D4RL's goal noise (0 to 1.5 m toward
    # increasing columns and rows)
    maze = MAZES["medium"]
    centres = np.array([maze.cell_xy(cell) for cell in PLAY_GOALS["medium"]])
    offsets = (goals[:, None, :] - centres[None]) * [1.0, -1.0]
    assert np.all(((offsets >= 0) & (offsets < 1.5)).all(axis=2).any(axis=1))
    # rewarded where the next position lies within 0.5 m of the file's one evaluation goal,
    # a draw of the same noise in the evaluation goal's cell, recorded with the file
    offset = evaluation_goal - maze.cell_xy(maze.goal)
    assert 0.0 <= offset[0] < 1.5 and -1.5 < offset[1] <= 0.0
    near = np.linalg.norm(next_positions - evaluation_goal, axis=1) <= GOAL_RADIUS
    np.testing.assert_array_equal(rewards, near.astype(np.float32))
    # the qlearning view drops each timeout row and the last row, as D4RL's
    assert len(data.load("zoo/antmaze-medium-play", size=2500)) == 2500 - 2 - 1


def _controller_run(controller, tmp_path, monkeypatch, steps, env_version=None) -> None:
    """A controller SAC run in a temporary cache: ``controller`` as its snapshot at each of
    ``steps``, ranked by step in its metrics (and a checkpoint recording ``env_version``)."""
    import csv
    import shutil

    from spot.zoo.locomotion import behavior_run_dir

    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / "cache"))
    snapshots = behavior_run_dir("ant-goal") / "snapshots"
    snapshots.mkdir(parents=True)
    with open(snapshots.parent / "metrics.csv", "w") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "member", "eval_return", "eval_stochastic_return"])
        for step in steps:
            shutil.copy(controller, snapshots / f"step_{step:08d}.pt")
            writer.writerow([step, 0, step / 1000, step / 1000])
    if env_version is not None:
        import torch

        torch.save({"env_version": env_version}, snapshots.parent / "checkpoint.pt")


def test_the_gate_refuses_a_controller_that_does_not_reach_the_goals(controller, tmp_path,
                                                                      monkeypatch):
    from spot.data.zoo import read_manifest
    from spot.zoo import antmaze as recipe

    _controller_run(controller, tmp_path, monkeypatch, (10_000, 20_000))
    controller.unlink()
    assert "no AntMaze controller" in recipe.unavailable("zoo/antmaze-umaze")
    entry = recipe.select_controller(episodes=1, candidates=2)
    assert entry["gate"]["passed"] is False and not controller.exists()
    assert set(entry["gate"]["candidates"]) == {"10000", "20000"}
    assert entry["gate"]["candidates"]["20000"] == {"umaze": 0.0, "medium": 0.0, "large": 0.0}
    assert read_manifest()["envs"]["antmaze"]["gate"]["passed"] is False
    failures = entry["gate"]["failures"]
    assert set(failures) == {"umaze", "medium", "large"}
    assert all(count["failed"] == 1 and count["on_its_back"] in (0, 1)
               for count in failures.values())


def test_an_ant_on_its_back_is_told_from_a_tilted_one():
    from spot.zoo.antmaze import upside_down

    def turned(angle):  # the torso turned by ``angle`` about the x axis
        qpos = np.zeros(15)
        qpos[3:5] = np.cos(angle / 2), np.sin(angle / 2)
        return qpos

    assert not upside_down(turned(0.0)) and not upside_down(turned(1.4))
    assert upside_down(turned(1.8)) and upside_down(turned(np.pi))


def test_the_gate_ships_a_controller_for_the_mazes_it_passed(controller, tmp_path,
                                                             monkeypatch):
    """The snapshot passing on the most mazes is shipped, for those mazes; the card says which
    maze failed and at what rate."""

    from spot import zoo
    from spot.zoo import antmaze as recipe
    from spot.zoo.card import _antmaze

    _controller_run(controller, tmp_path, monkeypatch, (10_000, 20_000, 30_000))
    controller.unlink()
    rates = iter([{"umaze": 0.7, "medium": 0.7, "large": 0.7},  # 30k: the best return first
                  {"umaze": 0.9, "medium": 0.85, "large": 0.4},  # 20k
                  {"umaze": 0.95, "medium": 0.5, "large": 0.6},  # 10k
                  {"umaze": 0.9, "medium": 0.8, "large": 0.4}])  # 20k again, fresh episodes
    seeds = []

    def gate(policy, episodes, seed=0):  # of 20 episodes, a failed one in two ends on its back
        seeds.append(seed)
        return {maze: recipe.GateResult(rate, round(20 * (1 - rate)), round(10 * (1 - rate)))
                for maze, rate in next(rates).items()}

    monkeypatch.setattr(recipe, "gate", gate)
    entry = recipe.select_controller(episodes=2, candidates=3)
    assert entry["gate"]["chosen"] == 20_000 and entry["gate"]["passed"] is False
    assert entry["gate"]["mazes_passed"] == ["umaze", "medium"]
    assert seeds == [0, 0, 0, recipe.CONFIRMATION_SEED]
    assert entry["gate"]["confirmed"] == {"umaze": 0.9, "medium": 0.8, "large": 0.4}
    assert entry["policies"]["controller"]["mazes"] == ["umaze", "medium"] and controller.exists()
    assert zoo.unavailable("zoo/antmaze-medium-diverse", 2000) is None
    assert "40%" in zoo.unavailable("zoo/antmaze-large-play", 2000)
    assert ("passed on umaze, medium, shipped as `policies/antmaze-controller.pt`; below the "
            "gate on large (6 of its 12 failed episodes ended with the ant on its back), whose "
            "datasets are not made.") in _antmaze({"envs": {
                "antmaze": entry}, "datasets": {}})


def test_the_fresh_episodes_decide_the_gate_not_the_ones_a_snapshot_was_chosen_on(
        controller, tmp_path, monkeypatch):
    from spot.zoo import antmaze as recipe

    _controller_run(controller, tmp_path, monkeypatch, (10_000,))
    controller.unlink()
    rates = iter([{"umaze": 0.9, "medium": 0.85, "large": 0.9},
                  {"umaze": 0.9, "medium": 0.75, "large": 0.8}])
    monkeypatch.setattr(recipe, "gate", lambda policy, episodes, seed=0: {
        maze: recipe.GateResult(rate, 0, 0) for maze, rate in next(rates).items()})
    entry = recipe.select_controller(episodes=2, candidates=1)
    assert entry["gate"]["mazes_passed"] == ["umaze", "large"]
    assert entry["policies"]["controller"]["gate"]["medium"] == 0.75


def test_a_shipped_controller_is_replaced_only_by_one_passing_on_more_mazes(
        controller, tmp_path, monkeypatch, capsys):
    """The shipped controller's datasets go with it: a selection passing on no superset of its
    mazes is recorded, not shipped; one passing on more replaces it, and the manifest's records
    of the AntMaze files the old one made go; a cached file it made is refused by name."""
    import json

    import torch

    from spot.cli import main
    from spot.data.d4rl import write_d4rl_hdf5
    from spot.data.zoo import read_manifest, zoo_path
    from spot.sac import TanhGaussianActor
    from spot.zoo import antmaze as recipe
    from spot.zoo.card import _antmaze
    from spot.zoo.manifest import file_sha, write_manifest

    _ship_controller(controller, ["umaze", "medium"], step=None)  # a record without its step
    manifest = read_manifest()
    manifest["datasets"]["zoo/antmaze-umaze"] = {"rows": 10}
    manifest["datasets"]["zoo/hopper-medium"] = {"rows": 10}
    write_manifest(manifest)
    shipped = read_manifest()["envs"]["antmaze"]["policies"]["controller"]
    torch.manual_seed(1)
    snapshot = tmp_path / "snapshot.pt"  # another actor than the shipped one
    torch.save(TanhGaussianActor(1, 29, 8, 1.0).state_dict(), snapshot)
    _controller_run(snapshot, tmp_path, monkeypatch, (10_000,), env_version=3)
    made = zoo_path("zoo/antmaze-umaze", 2000)
    write_d4rl_hdf5(made, {"observations": np.zeros((2, 29))},
                    {"controller_sha256": shipped["sha256"],
                     "antmaze_recipe_version": recipe.ANTMAZE_RECIPE_VERSION})
    assert recipe.unavailable("zoo/antmaze-umaze", 2000) is None
    rates = {"umaze": 0.9, "medium": 0.5, "large": 0.9}
    monkeypatch.setattr(recipe, "gate", lambda policy, episodes, seed=0: {
        maze: recipe.GateResult(rates[maze], 0, 0) for maze in rates})

    entry = recipe.select_controller(episodes=2, candidates=1)
    assert entry["policies"]["controller"] == shipped and file_sha(controller) == shipped["sha256"]
    assert entry["not_shipped"]["mazes_passed"] == ["umaze", "large"]
    assert entry["not_shipped"]["env_version"] == 3 and "gate" not in entry
    assert read_manifest()["envs"]["antmaze"] == entry
    assert ("A later selection, step 10,000 of 10,000, goal-reaching ant version 3 (on fresh "
            "episodes umaze 90%, medium 50%, large 90%), was not shipped: it passed on umaze, "
            "large; the shipped controller (umaze, medium) is kept.") in _antmaze(
                {"envs": json.loads(json.dumps(read_manifest()["envs"], sort_keys=True)),
                 "datasets": {}})
    assert main(["datasets", "select-controller", "--episodes", "2"]) == 0  # says so
    out, err = capsys.readouterr()
    assert json.loads(out)["mazes_passed"] == ["umaze", "large"]
    assert "spot: not shipped: it passed on umaze, large; the shipped controller" in err

    rates["medium"] = 0.8
    entry = recipe.select_controller(episodes=2, candidates=1)
    assert entry["policies"]["controller"]["mazes"] == ["umaze", "medium", "large"]
    assert entry["policies"]["controller"]["env_version"] == 3
    assert file_sha(controller) == file_sha(snapshot) == entry["policies"]["controller"]["sha256"]
    assert entry["gate"]["passed"] is True and "not_shipped" not in entry
    assert list(read_manifest()["datasets"]) == ["zoo/hopper-medium"]
    assert "made with another AntMaze controller" in recipe.unavailable("zoo/antmaze-umaze", 2000)


def test_a_cached_antmaze_file_of_another_recipe_version_is_refused(controller):
    import h5py

    from spot import zoo
    from spot.data.zoo import zoo_path
    from spot.zoo import antmaze as recipe

    zoo.ensure("zoo/antmaze-umaze", 2000, progress=False)
    assert recipe.unavailable("zoo/antmaze-umaze", 2000) is None
    with h5py.File(zoo_path("zoo/antmaze-umaze", 2000), "a") as handle:
        del handle["metadata/antmaze_recipe_version"]  # as the first version's files
    why = recipe.unavailable("zoo/antmaze-umaze", 2000)
    assert why.endswith("was made by version 1 of the AntMaze recipe, this is version 2; "
                        "delete it to generate it again")


def test_spot_trains_and_fine_tunes_on_zoo_antmaze_with_the_authors_settings(
        controller, tmp_path, monkeypatch):
    import json

    from spot.cli import main

    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / "cache"))
    run = tmp_path / "offline"
    assert main(["train", "--algo", "spot", "--dataset", "zoo/antmaze-large-play", "--size",
                 "1500", "--steps", "20", "--eval-every", "20", "--eval-episodes", "1",
                 "--set", "behavior_steps=10", "--out", str(run), "--quiet"]) == 0
    config = json.loads((run / "config.json").read_text())["agent"]
    assert {key: config[key] for key in ("lam", "reward_shift", "actor_lr", "actor_dropout",
                                         "actor_init_w", "critic_init_w", "normalize_states",
                                         "discount")} == {
        "lam": 0.025, "reward_shift": -1.0, "actor_lr": 1e-4, "actor_dropout": 0.0,
        "actor_init_w": 1e-3, "critic_init_w": 3e-3, "normalize_states": False,
        "discount": 0.99}
    result = json.loads((run / "result.json").read_text())
    assert result["env"] == "AntMaze_Large-v5" and result["normalized_score"] in (0.0, 100.0)
    online = tmp_path / "online"
    assert main(["finetune", "--from", str(run), "--steps", "20", "--eval-every", "20",
                 "--eval-episodes", "1", "--out", str(online), "--quiet"]) == 0
    assert json.loads((online / "config.json").read_text())["agent"]["discount"] == 0.995


def test_the_goal_reaching_ants_sac_run_resumes_as_if_never_stopped(tmp_path):
    """The controller trains online through the trainer; a run stopped mid-episode resumes
    with the episode's goal (`AntGoal.episode_state`) and logs what an unbroken run logs."""
    from spot.train import TrainConfig, Trainer, resolve_config

    config = resolve_config(TrainConfig(
        algo="sac", env="ant-goal", online=True, steps=800, random_steps=200, eval_every=400,
        eval_episodes=1, eval_stochastic=True, checkpoint_every=200, log_every=200),
        {"hidden": [32, 32], "batch_size": 64})
    Trainer(config, tmp_path / "whole", progress=False).fit()
    assert Trainer(config, tmp_path / "paused", progress=False, stop_at=400).fit()[
        "status"] == "paused"
    Trainer(config, tmp_path / "paused", progress=False).fit()
    whole = (tmp_path / "whole" / "metrics.csv").read_text()
    assert (tmp_path / "paused" / "metrics.csv").read_text() == whole
    assert "eval_stochastic_return" in whole.splitlines()[0]


def test_a_controller_run_is_not_resumed_on_a_changed_goal_reaching_ant(tmp_path, monkeypatch):
    """A checkpoint records the env's version (`ANT_GOAL_VERSION`); after a change to the
    ant's dynamics, reward or observation, resuming names both versions instead of training
    on."""
    import dataclasses

    import spot.envs
    from spot.train import TrainConfig, Trainer, resolve_config

    config = resolve_config(TrainConfig(
        algo="sac", env="ant-goal", online=True, steps=400, random_steps=100, eval_every=200,
        eval_episodes=1, checkpoint_every=100, log_every=100),
        {"hidden": [16, 16], "batch_size": 32})
    assert Trainer(config, tmp_path, progress=False, stop_at=200).fit()["status"] == "paused"
    info = spot.envs.ANTMAZE_ENVS["ant-goal"]
    monkeypatch.setitem(spot.envs.ANTMAZE_ENVS, "ant-goal",
                        dataclasses.replace(info, version=info.version + 1))
    with pytest.raises(SpotError, match=f"version {info.version} of env ant-goal, which is now "
                                        f"version {info.version + 1}"):
        Trainer(config, tmp_path, progress=False).fit()
    monkeypatch.undo()
    assert Trainer(config, tmp_path, progress=False).fit()["env_version"] == info.version


@pytest.mark.parametrize("env", ["ant-goal", "antmaze-umaze"])
def test_an_online_feeds_checkpoint_keeps_the_episodes_goal(env):
    import torch

    from spot.normalization import StateNormalizer
    from spot.online import EnvironmentFeed, ReplayBuffer

    def feed():
        buffer = ReplayBuffer(1, 200, 29, 8, torch.device("cpu"))
        identity = StateNormalizer.from_observations(np.zeros((1, 29), np.float32),
                                                     enabled=False)
        return EnvironmentFeed(env, [0], buffer, identity)

    actions = np.random.default_rng(0).uniform(-1, 1, (40, 1, 8)).astype(np.float32)
    first = feed()
    for action in actions[:20]:
        first.step(action)
    wrapper = first.envs[0]
    if env == "ant-goal":  # as if a goal had been reached and another drawn
        wrapper.goal = wrapper.goal + 3.0
    else:  # a goal under the ant: the next step ends the episode with reward 1
        wrapper.unwrapped.goal = wrapper.unwrapped.data.qpos[:2].copy()
    state = first.state_dict()
    expected = []
    for action in actions[20:]:
        first.step(action)
        expected.append(first.observations.copy())
    rows = first.buffer.rows(0, 40)
    assert env == "ant-goal" or rows["terminals"][20] == rows["rewards"][20] == 1.0
    second = feed()
    second.load_state_dict(state)
    for action, observation in zip(actions[20:], expected, strict=True):
        second.step(action)
        np.testing.assert_array_equal(second.observations, observation)
    for key, value in second.buffer.rows(0, 20).items():
        np.testing.assert_array_equal(value, rows[key][20:], err_msg=key)


def test_an_antmaze_file_is_recorded_verified_and_on_the_card(controller, tmp_path,
                                                               monkeypatch):
    import shutil

    import spot.data.zoo as files
    from spot import zoo
    from spot.paths import REPRODUCTIONS
    from spot.zoo.card import card_markdown
    from spot.zoo.manifest import verify

    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(files, "FULL_SIZE", 1200)
    shutil.copy(REPRODUCTIONS / "zoo" / "d4rl_v2_reference.csv", files.assets_dir())
    zoo.generate("zoo/antmaze-umaze", progress=False)
    entry = zoo.record("zoo/antmaze-umaze")
    assert entry["rows"] == 1200 and entry["episodes"] == 1 and entry["timeouts"] == 1
    assert entry["normalized_score"] in (0.0, 100.0) and 0.0 <= entry[
        "commanded_success_rate"] <= 1.0
    assert verify() == []
    card = card_markdown()
    assert "## AntMaze" in card and "| zoo/antmaze-umaze " in card
    assert "Shipped: `policies/antmaze-controller.pt`, for umaze, medium, large." in card


def test_gating_mazes_in_worker_processes_gives_the_rates_of_one_process(controller, capsys):
    from spot.zoo import antmaze as recipe

    one = recipe.gate_snapshots({10_000: controller}, episodes=1, seed=5)
    two = recipe.gate_snapshots({10_000: controller}, episodes=1, seed=5, jobs=2)
    assert one == two and set(two[10_000]) == set(MAZES)
    assert "gate: step 10,000, large: " in capsys.readouterr().err
