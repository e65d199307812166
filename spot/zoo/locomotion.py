"""The locomotion recipe: D4RL-style HalfCheetah, Hopper and Walker2d datasets on gymnasium v5.

Ids are ``zoo/<env>-<level>`` (``zoo/hopper-random``). A dataset is generated on first use
(`spot.zoo.ensure`) and cached as a D4RL-layout HDF5 file under ``$SPOT_DATA_DIR`` (default
``~/.cache/spot/datasets``). The SAC behaviour runs here train the AntMaze recipe's
goal-reaching ant too (``ant-goal``).
Collection follows D4RL's ``collect_data.py``: complete episodes only, then truncated to the
requested size; a step that hits the 1000-step limit is a timeout, never a terminal; ``infos/*``
hold the MuJoCo state before the step and the behaviour policy's log-probability.

The recipe (specs/data.md section 8): one SAC run per environment (`train_behavior`), a policy
snapshot and a stochastic evaluation every 10k steps; ``medium`` is 1M stochastic steps of the
first snapshot whose stochastic return is in D4RL's medium band, ``medium-replay`` the run's
replay buffer up to that snapshot (shipped as its actions, which replay into the buffer on
any machine), ``expert`` 1M stochastic steps of the best snapshot
(re-evaluated over 50 episodes, and only at D4RL's expert level: normalised 90 or more; a run
short of it is extended with more steps), ``medium-expert`` medium cut at its last episode end
followed by expert, and ``random`` 1M uniform-random steps. The chosen snapshots are shipped
in ``reproductions/zoo/policies`` with a manifest, so medium, expert, medium-expert and random
regenerate anywhere in minutes.
"""
from __future__ import annotations

import csv
import gzip
import io
import json
import shutil
from pathlib import Path

import gymnasium as gym
import h5py
import mujoco
import numpy as np
import torch
from tqdm import tqdm

from spot.data import zoo as files
from spot.data.d4rl import ROW_KEYS, write_d4rl_hdf5
from spot.data.scores import D4RL_REF_SCORES, normalize
from spot.data.zoo import (
    BEHAVIOR_SEED,
    RECIPE_VERSION,
    action_log_path,
    assets_dir,
    parse_variant,
    parse_zoo_id,
    policy_path,
    read_manifest,
    split_variant,
    variant_sac_seed,
    zoo_dir,
    zoo_path,
)
from spot.envs import env_info
from spot.errors import DatasetError
from spot.runs import atomic_write_bytes, atomic_write_text, make_once
from spot.zoo.collect import INFO_KEYS, Policy, SnapshotPolicy, rollout, uniform_random_policy
from spot.zoo.manifest import (
    dataset_stats,
    file_sha,
    record_file,
    write_manifest,
)

LEVEL_SEEDS = {"random": 0, "medium": 1, "expert": 2}


# D4RL's medium datasets average about these stochastic returns (specs/data.md, +-15%).
MEDIUM_BAND = {"halfcheetah": (4000.0, 5000.0), "hopper": (1200.0, 1800.0),
               "walker2d": (2500.0, 3300.0)}


def unavailable(dataset_id: str, size: int | None = None) -> str | None:
    """Why zoo dataset ``dataset_id`` cannot be made here, or None when it is cached or can be
    generated: random always; medium and expert from shipped policies; medium-expert from
    those or the cached halves; medium-replay from its shipped actions, or from the SAC run's
    buffer once it holds the medium snapshot's step."""
    family, level = parse_zoo_id(split_variant(dataset_id)[0])
    if zoo_path(dataset_id, size).is_file() or level == "random":
        return None
    if (seed := variant_sac_seed(dataset_id)) is not None:
        try:
            other_run_medium_snapshot(family, seed)
        except DatasetError as error:
            return str(error)
        return None
    train = (f"spot datasets train-behavior {family}, then spot datasets select {family}")
    if level == "medium-replay":
        stop = _medium_replay_rows(family)
        if stop is None:
            return f"no medium snapshot for {family} in the zoo yet ({train})"
        if _action_log(family) is None and _behavior_steps_done(family) < stop:
            return (f"{dataset_id} is not cached and needs the SAC run's buffer up to step "
                    f"{stop:,} (spot datasets train-behavior {family})")
        return None
    halves = ["medium", "expert"] if level == "medium-expert" else [level]
    missing = [half for half in halves if not policy_path(family, half).is_file()
               and not zoo_path(f"zoo/{family}-{half}", size).is_file()]
    if missing:
        return f"no {' and '.join(missing)} policy for {family} in the zoo yet ({train})"
    return None


def _behavior_steps_done(family: str) -> int:
    """How far the SAC behaviour run's saved checkpoint got (0 without one)."""
    run = behavior_run_dir(family)
    if not (run / "checkpoint.pt").is_file():
        return 0
    if (run / "result.json").is_file():
        return _recorded_steps(family)
    # mmap: the step without reading the replay buffer
    return int(torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False,
                          mmap=True)["step"])


# The SAC run behind each environment's medium, medium-replay and expert datasets: checkpoint,
# deterministic and stochastic evaluation (5 episodes) and a policy snapshot every 10k steps.
BEHAVIOR_STEPS = {"hopper": 1_000_000, "walker2d": 1_000_000, "halfcheetah": 3_000_000,
                  # the AntMaze recipe's goal-reaching ant (`spot.zoo.antmaze`), trained alike
                  "ant-goal": 1_000_000}


SNAPSHOT_EVERY = 10_000


def behavior_run_config(family: str, steps: int | None = None,
                        seed: int = BEHAVIOR_SEED) -> dict:
    """The SAC run's config: ``steps`` (default: the recorded run's, else BEHAVIOR_STEPS) is a
    budget, the buffer holds all of it, so a run extended to more steps is the same run.
    ``seed``: the recipe's run is BEHAVIOR_SEED's; another seed's is another run of it."""
    from spot.train import TrainConfig, resolve_config

    steps = steps or _recorded_steps(family, seed) or BEHAVIOR_STEPS[family]
    return resolve_config(TrainConfig(
        algo="sac", env=family, online=True, steps=steps, random_steps=10_000,
        buffer_capacity=steps, seed=seed, eval_every=SNAPSHOT_EVERY, eval_episodes=5,
        eval_stochastic=True, snapshot_every=SNAPSHOT_EVERY, checkpoint_every=50_000,
        log_every=SNAPSHOT_EVERY))


def behavior_run_dir(family: str, seed: int = BEHAVIOR_SEED) -> Path:
    return zoo_dir() / "behavior" / (family if seed == BEHAVIOR_SEED else f"{family}-s{seed}")


def _recorded_steps(family: str, seed: int = BEHAVIOR_SEED) -> int | None:
    path = behavior_run_dir(family, seed) / "config.json"
    return json.loads(path.read_text())["train"]["steps"] if path.is_file() else None


def train_behavior(family: str, steps: int | None = None, progress: bool = True,
                   seed: int = BEHAVIOR_SEED) -> dict:
    """Run (or resume) the SAC run of ``family``; its snapshots feed the zoo's datasets.

    ``steps`` more than the run was started with extends it (a finished run goes on from its
    last checkpoint): SAC has no schedule tied to the total, and the buffer never wraps, so
    the extended run is the run that would have been trained to ``steps`` at once. One
    process at a time trains a run; a second is refused.
    """
    from spot.runs import RunDir
    from spot.train import Trainer

    env_info(family)
    run = RunDir(behavior_run_dir(family, seed))
    with run.training():  # around the extension too: it rewrites the run's config
        recorded = _recorded_steps(family, seed)
        config = behavior_run_config(family, steps or recorded, seed)
        if recorded is not None and config["train"]["steps"] != recorded:
            _extend(run, family, config, recorded)
        # A resume checkpoint at every snapshot (the config's 50k names the runs made before):
        # a kill loses at most 10k steps.
        return Trainer(config, run.path, progress, checkpoint_every=SNAPSHOT_EVERY).fit()


def _extend(run, family: str, config: dict, recorded: int) -> None:
    """Re-point run ``run`` (trained for ``recorded`` steps) at the budget of ``config``:
    config.json and the checkpoint take the new config's hash, result.json goes."""
    from spot.runs import atomic_torch_save, run_hash

    steps = config["train"]["steps"]
    old = {k: v for k, v in json.loads(run.config_path.read_text()).items() if k != "hash"}
    extended = old | {"train": old["train"] | {"steps": steps, "buffer_capacity": steps}}
    digest = run_hash(config)
    if run_hash(extended) != digest:  # by hash: settings added later keep old runs' names
        raise DatasetError(f"{run.path} holds a SAC run of another config; move it away first")
    if steps < recorded:
        raise DatasetError(f"{run.path}: the run's budget is {recorded:,} steps; it can be "
                           f"extended, not shortened (asked for {steps:,})")
    # result.json first: a run killed in between must not look finished at the new budget
    # (rerunning the same command completes the extension).
    run.result_path.unlink(missing_ok=True)
    if run.checkpoint_path.is_file():
        state = torch.load(run.checkpoint_path, map_location="cpu", weights_only=False)
        state["hash"] = digest
        atomic_torch_save(run.checkpoint_path, state)
    atomic_write_text(run.config_path,
                      json.dumps({"hash": digest, **config}, indent=2, sort_keys=True) + "\n")
    print(f"{family}: SAC run extended from {recorded:,} to {steps:,} steps")


def _behavior_metrics(family: str, seed: int = BEHAVIOR_SEED) -> list[dict]:
    path = behavior_run_dir(family, seed) / "metrics.csv"
    if not path.is_file():
        option = "" if seed == BEHAVIOR_SEED else f" --seed {seed}"
        raise DatasetError(f"{family}: no SAC behaviour run at {path.parent} "
                           f"(run: spot datasets train-behavior {family}{option})")
    with open(path) as handle:
        return [row for row in csv.DictReader(handle) if row.get("eval_stochastic_return")]


def other_run_medium_snapshot(family: str, seed: int) -> tuple[int, Path]:
    """(step, path) of the first snapshot of SAC run ``seed`` whose 5-episode stochastic return
    lies in the medium band: the recipe's medium selection, on another run."""
    low, high = MEDIUM_BAND[family]
    rows = _behavior_metrics(family, seed)
    in_band = next((r for r in rows if low <= float(r["eval_stochastic_return"]) <= high), None)
    if in_band is None:
        done = int(rows[-1]["step"]) if rows else 0
        raise DatasetError(f"zoo/{family}-medium-sac{seed}: SAC run {seed} has no snapshot in "
                           f"the medium band {low:g}-{high:g} in its {done:,} steps yet (train "
                           f"on: spot datasets train-behavior {family} --seed {seed} --steps N)")
    step = int(in_band["step"])
    return step, behavior_run_dir(family, seed) / "snapshots" / f"step_{step:08d}.pt"


# The expert snapshot: the best few by their 5-episode training evaluation, evaluated again
# over more episodes (the maximum of hundreds of noisy 5-episode scores flatters its winner),
# and shipped only at D4RL's expert level.
EXPERT_CANDIDATES = 10


EXPERT_EPISODES = 50


EXPERT_MIN_SCORE = 90.0


def snapshot_return(family: str, path: Path, episodes: int) -> float:
    """Mean stochastic return of a snapshot over ``episodes`` seeded episodes (other seeds
    than the training run's evaluations)."""
    from spot.evaluate import Evaluator

    policy = SnapshotPolicy(path, family)
    evaluator = Evaluator(family, episodes, seeds=[1])
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(1)
            return float(evaluator(policy.batch_sample).mean())
    finally:
        evaluator.close()


# How a manifest's medium policy says the run in the cache is not the run that made it.
OTHER_RUN = "differs from the run that made it"


def medium_from_other_run(entry: dict) -> bool:
    """Whether an env's shipped medium policy came from another SAC run than the cached one."""
    return entry.get("policies", {}).get("medium", {}).get("this_run", "").startswith(OTHER_RUN)


def select_policies(family: str, expert_now: bool = False) -> dict:
    """Pick the medium and expert snapshots of ``family``'s SAC run and ship them.

    medium: the first snapshot whose stochastic return (5 episodes) lies in the D4RL medium
    band. A medium policy shipped already (from an earlier run whose snapshot differs from
    this one's) is kept, as are the datasets made from it; this run's own first in-band
    snapshot then marks where its buffer becomes medium-replay. expert, once the run has
    finished: of the EXPERT_CANDIDATES snapshots with the best 5-episode return, the best over
    EXPERT_EPISODES episodes, shipped only if its D4RL-normalised score reaches
    EXPERT_MIN_SCORE (otherwise the entry says so, and how to train on). ``expert_now``
    chooses the expert among the snapshots so far, before the run has finished (a run that
    reached the expert level early need not train to its budget).
    """
    rows = _behavior_metrics(family)
    low, high = MEDIUM_BAND[family]
    snapshots = behavior_run_dir(family) / "snapshots"
    manifest = read_manifest()
    entry = manifest["envs"].setdefault(family, {})
    shipped = entry.get("policies", {})
    chosen = {}
    # whether the medium-replay on record came from the run that made the shipped medium policy
    # (entries written before they named their run's snapshot)
    made_it_before = shipped.get("medium", {}).get("this_run") == "made it"
    in_band = next((r for r in rows if low <= float(r["eval_stochastic_return"]) <= high), None)
    medium_step = int(in_band["step"]) if in_band else None
    if "medium" in shipped and policy_path(family, "medium").is_file():
        own = snapshots / f"step_{shipped['medium']['step']:08d}.pt"
        if not own.is_file():  # cannot tell yet whether this run is the one that made it
            medium_step = None
            shipped["medium"]["this_run"] = (f"has not reached step "
                                             f"{shipped['medium']['step']:,} yet")
        elif file_sha(own) == shipped["medium"]["sha256"]:
            medium_step = shipped["medium"]["step"]
            shipped["medium"]["this_run"] = "made it"
        else:
            shipped["medium"]["this_run"] = (
                f"{OTHER_RUN} (its snapshot at step "
                f"{shipped['medium']['step']:,} has another checksum); the shipped policy and "
                f"its datasets are kept, and medium-replay ends at this run's own first "
                f"in-band snapshot")
            if medium_step is None:  # this run is not at the medium level yet
                entry.pop("medium_replay", None)
                _forget_dataset(manifest, f"zoo/{family}-medium-replay")
    elif in_band is not None:
        chosen["medium"] = in_band
    finished = (behavior_run_dir(family) / "result.json").is_file()
    if "expert" in shipped and policy_path(family, "expert").is_file():
        shipped["expert"]["kept"] = (f"a shipped expert is kept; delete "
                                     f"{policy_path(family, 'expert')} to choose again")
    elif rows and (finished or expert_now):
        expert = _choose_expert(family, rows, snapshots)
        entry["expert_selection"] = expert
        if (expert["normalized_score"] or -np.inf) >= EXPERT_MIN_SCORE:
            chosen["expert"] = next(r for r in rows if int(r["step"]) == expert["step"])
            chosen["expert"]["reevaluated"] = expert
    from spot.runs import RunDir

    segments = RunDir(behavior_run_dir(family)).segments()
    previous = entry.get("behavior_run", {}).get("segments")
    if previous and previous[:1] != segments[:1]:  # another run (known by its first sitting)
        entry.setdefault("earlier_runs", []).append(entry["behavior_run"])
    entry["behavior_run"] = {
        "config": behavior_run_config(family), "steps_trained": int(rows[-1]["step"]) if rows
        else 0, "medium_band": [low, high],
        # The code and machine of each sitting: a rerun repeats the run bit for bit only with
        # the same code, library versions and thread count, segment by segment.
        "segments": segments,
        "selection": f"medium: first snapshot whose 5-episode stochastic return is in the "
                     f"band; expert: of the {EXPERT_CANDIDATES} snapshots with the best "
                     f"5-episode stochastic return, the best over {EXPERT_EPISODES} episodes, "
                     f"if its D4RL-normalised score is at least {EXPERT_MIN_SCORE:g}"}
    checkpoint = behavior_run_dir(family) / "checkpoint.pt"
    if medium_step is not None and checkpoint.is_file():
        # The medium-replay on record is this run's buffer only if it ends at this run's
        # medium step and the run's snapshot there is the one it was recorded with.
        own = snapshots / f"step_{medium_step:08d}.pt"
        own_sha = file_sha(own) if own.is_file() else None
        recorded = entry.get("medium_replay", {})
        recorded_sha = recorded.get("snapshot_sha256") or (
            shipped["medium"]["sha256"] if made_it_before
            and recorded.get("rows") == shipped["medium"]["step"] else None)
        if recorded and (recorded.get("rows") != medium_step
                         or None not in (recorded_sha, own_sha) and recorded_sha != own_sha):
            _forget_dataset(manifest, f"zoo/{family}-medium-replay")  # another run's buffer
        shipped_actions = entry.get("medium_replay", {}).get("actions")
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
        rate = state["step"] / max(state["elapsed_s"], 1e-9)
        entry["medium_replay"] = {
            "rows": medium_step, "snapshot_sha256": own_sha,
            "behavior_steps_per_s": round(rate, 1),
            "how": f"the buffer's first {medium_step} rows are the dataset; once recorded "
                   f"(spot datasets generate zoo/{family}-medium-replay --record), its actions "
                   f"are shipped and replay into those rows anywhere. A SAC rerun repeats the "
                   f"buffer bit for bit only with the same code (behavior_run.segments), "
                   f"library versions, thread count and CPU kind (torch picks kernels by the "
                   f"CPU's vector instructions): otherwise it is another run of the recipe, "
                   f"whose own file replaces the recorded one",
            "estimated_hours": round(medium_step / rate / 3600, 2)}
        if shipped_actions is not None:
            entry["medium_replay"]["actions"] = shipped_actions
    for level, row in chosen.items():
        step = int(row["step"])
        target = policy_path(family, level)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(snapshots / f"step_{step:08d}.pt", target)
        entry.setdefault("policies", {})[level] = {
            "file": str(target.relative_to(assets_dir())), "step": step, "sha256": file_sha(target),
            "stochastic_return_5ep": float(row["eval_stochastic_return"]),
            "deterministic_return_5ep": float(row["eval_return"]),
            "stochastic_score_5ep": float(row["eval_stochastic_score"])} | (
            {"stochastic_return_reevaluated": row["reevaluated"]["return"],
             "episodes_reevaluated": EXPERT_EPISODES} if "reevaluated" in row else {})
    write_manifest(manifest)
    return entry


def _forget_dataset(manifest: dict, dataset_id: str) -> None:
    """Drop a dataset whose recipe input changed: its manifest entry, its cached file and
    (medium-replay) its shipped actions."""
    family, level = parse_zoo_id(dataset_id)
    actions = None
    if level == "medium-replay":
        actions = manifest["envs"].get(family, {}).get("medium_replay", {}).pop("actions", None)
        action_log_path(family).unlink(missing_ok=True)
    if (manifest["datasets"].pop(dataset_id, None) is not None or actions is not None
            or zoo_path(dataset_id).is_file()):
        print(f"{dataset_id}: its source changed; the cached file, shipped actions and "
              f"manifest entry are dropped (regenerate it)")
    zoo_path(dataset_id).unlink(missing_ok=True)


def best_snapshots(rows: list[dict], snapshots: Path, count: int) -> list[int]:
    """The steps of the ``count`` snapshots on disk with the best 5-episode stochastic return
    in a behaviour run's metrics ``rows``, best first."""
    ranked = sorted(rows, key=lambda r: float(r["eval_stochastic_return"]), reverse=True)
    return [int(r["step"]) for r in ranked
            if (snapshots / f"step_{int(r['step']):08d}.pt").is_file()][:count]


def _choose_expert(family: str, rows: list[dict], snapshots: Path) -> dict:
    candidates = best_snapshots(rows, snapshots, EXPERT_CANDIDATES)
    if not candidates:
        return {"step": None, "normalized_score": None,
                "verdict": f"not shipped: no snapshots in {snapshots}"}
    returns = {step: snapshot_return(family, snapshots / f"step_{step:08d}.pt",
                                     EXPERT_EPISODES) for step in candidates}
    best = max(returns, key=returns.get)
    ref_min, ref_max = D4RL_REF_SCORES[family]
    score = float(normalize(returns[best], ref_min, ref_max))
    verdict = ("shipped" if score >= EXPERT_MIN_SCORE else
               f"not shipped: below {EXPERT_MIN_SCORE:g}; train on with spot datasets "
               f"train-behavior {family} --steps N (N above {int(rows[-1]['step']):,})")
    return {"step": best, "return": returns[best], "normalized_score": score,
            "candidates": {str(k): v for k, v in returns.items()}, "verdict": verdict}


def _require_policy(dataset_id: str, family: str, level: str) -> Path:
    path = policy_path(family, level)
    if not path.is_file():
        raise DatasetError(f"{dataset_id}: no shipped {level} policy for {family} at {path} "
                           f"(train it: spot datasets train-behavior {family}, then "
                           f"spot datasets select {family})")
    return path


def _collect(family: str, policy: Policy, size: int, seed: int, progress: bool,
             description: str) -> dict[str, np.ndarray]:
    env = gym.make(env_info(family).gym_id)
    try:
        return rollout(env, policy, size, seed, progress, description)
    finally:
        env.close()


def _medium_replay(dataset_id: str, family: str, size: int | None,
                   progress: bool) -> tuple[dict, dict]:
    """The SAC run's replay buffer up to the medium snapshot (the last ``size`` rows of it):
    replayed from the shipped actions, or, before they are shipped, read from the run."""
    stop = _medium_replay_rows(family)
    start = 0 if size is None or stop is None else max(0, stop - size)
    extra = {"behavior_step": stop, "buffer_rows": [start, stop]}
    if _action_log(family) is not None:
        actions = read_action_log(family)
        if len(actions) != stop:
            raise DatasetError(f"{dataset_id}: the shipped actions hold {len(actions):,} rows, "
                               f"the manifest's medium-replay {stop:,}")
        rows = replay_actions(family, actions, progress, dataset_id)
        return {key: value[start:] for key, value in rows.items()}, extra
    checkpoint = behavior_run_dir(family) / "checkpoint.pt"
    if stop is None or not checkpoint.is_file():
        raise DatasetError(f"{dataset_id}: needs the SAC behaviour run's replay buffer "
                           f"({checkpoint}); regenerate it with: spot datasets train-behavior "
                           f"{family} (it resumes; medium-replay ends at step "
                           f"{stop if stop else '?'})")
    buffer = torch.load(checkpoint, map_location="cpu", weights_only=False)["buffer"]
    if buffer["size"] < stop:
        raise DatasetError(f"{dataset_id}: the behaviour run holds {buffer['size']} steps, "
                           f"the medium snapshot is at step {stop}")
    arrays = {key: value[0, start:stop].numpy() for key, value in buffer["data"].items()}
    return _as_dataset_rows(arrays), extra


def _as_dataset_rows(buffer_rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A replay buffer's float columns with D4RL's boolean terminals and timeouts."""
    return buffer_rows | {key: buffer_rows[key] > 0.5 for key in ("terminals", "timeouts")}


def _action_log(family: str) -> dict | None:
    """The manifest's entry for ``family``'s shipped medium-replay actions, if any."""
    return read_manifest()["envs"].get(family, {}).get("medium_replay", {}).get("actions")


def read_action_log(family: str) -> np.ndarray:
    entry, path = _action_log(family), action_log_path(family)
    if not path.is_file():
        raise DatasetError(f"zoo/{family}-medium-replay: its shipped actions {path} are missing")
    if file_sha(path) != entry["sha256"]:
        raise DatasetError(f"zoo/{family}-medium-replay: {path} has another sha256 than the "
                           f"manifest's")
    with gzip.open(path, "rb") as handle:
        return np.load(io.BytesIO(handle.read()), allow_pickle=False)


def write_action_log(family: str, actions: np.ndarray) -> dict:
    """Ship ``actions`` as ``family``'s medium-replay: the same bytes for the same actions."""
    raw = io.BytesIO()
    np.save(raw, np.ascontiguousarray(actions, dtype=np.float32), allow_pickle=False)
    packed = io.BytesIO()
    with gzip.GzipFile(fileobj=packed, mode="wb", compresslevel=9, mtime=0) as handle:
        handle.write(raw.getvalue())
    path = action_log_path(family)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, packed.getvalue())
    return {"file": str(path.relative_to(assets_dir())), "sha256": file_sha(path),
            "rows": int(len(actions))}


def replay_actions(family: str, actions: np.ndarray, progress: bool = True,
                   description: str = "") -> dict[str, np.ndarray]:
    """The rows the SAC behaviour run's environment gave for its ``actions``: the trainer's
    `EnvironmentFeed` (the same reset seeds, time limit and float32 casts) stepped with them,
    into a buffer like the run's."""
    from spot.normalization import StateNormalizer
    from spot.online import EnvironmentFeed, ReplayBuffer

    info = env_info(family)
    buffer = ReplayBuffer(1, len(actions), info.obs_dim, info.act_dim, torch.device("cpu"))
    identity = StateNormalizer.from_observations(np.zeros((1, info.obs_dim), np.float32),
                                                 enabled=False)  # as the SAC run's
    feed = EnvironmentFeed(family, [BEHAVIOR_SEED], buffer, identity)
    try:
        for action in tqdm(actions, desc=description, unit="step", disable=not progress,
                           mininterval=1.0):
            feed.step(action[None])
    finally:
        feed.close()
    return _as_dataset_rows(buffer.rows(0, len(actions)))


def _medium_replay_rows(family: str) -> int | None:
    """Where the behaviour run's buffer ends as medium-replay: its first in-band snapshot
    (the shipped medium policy's step when this run made it)."""
    entry = read_manifest()["envs"].get(family, {})
    if "medium_replay" in entry:
        return entry["medium_replay"]["rows"]
    medium = entry.get("policies", {}).get("medium")
    return medium["step"] if medium else None


def _medium_expert(family: str, size: int | None, progress: bool) -> tuple[dict, dict]:
    """D4RL's stitch_dataset: medium cut after its last episode end, then expert, <= 2x size."""
    parts = []
    for level in ("medium", "expert"):
        half = f"zoo/{family}-{level}"
        path = make_once(zoo_path(half, size), lambda half=half: generate(half, size, progress))
        with h5py.File(path, "r") as handle:  # rows and D4RL's infos/*, as stitch_dataset
            parts.append({key: handle[key][()] for key in (*ROW_KEYS, *INFO_KEYS)
                          if key in handle})
    medium, expert = parts
    ends = np.flatnonzero(medium["terminals"] | medium["timeouts"])
    cut = int(ends[-1]) + 1 if ends.size else 0
    cap = 2 * (size or files.FULL_SIZE)
    arrays = {key: np.concatenate([medium[key][:cut], expert[key]])[:cap] for key in medium}
    policies = read_manifest()["envs"].get(family, {}).get("policies", {})
    steps = {f"{level}_behavior_step": policies[level]["step"] for level in ("medium", "expert")
             if level in policies}
    return arrays, {"medium_rows": cut, **steps}


def generate(dataset_id: str, size: int | None = None, progress: bool = True) -> Path:
    """Generate zoo dataset ``dataset_id`` (``size`` rows; 1M by default) into the cache;
    a variant id (`split_variant`) collects with the policy's std scaled."""
    recipe_id, std_scale, sac_seed = parse_variant(dataset_id)
    family, level = parse_zoo_id(recipe_id)
    if size is not None and size < 2:
        raise DatasetError(f"{dataset_id}: size must be at least 2, got {size}")
    rows = files.FULL_SIZE if size is None else size
    info = env_info(family)
    extra: dict = {}
    if level == "random":
        arrays = _collect(family, uniform_random_policy(info.act_dim, info.max_action), rows,
                          LEVEL_SEEDS[level], progress, dataset_id)
        recipe = "uniform random policy"
    elif level in ("medium", "expert"):
        if sac_seed is None:
            path = _require_policy(dataset_id, family, level)
            step = read_manifest()["envs"][family]["policies"][level]["step"]
        else:
            step, path = other_run_medium_snapshot(family, sac_seed)
        arrays = _collect(family, SnapshotPolicy(path, family, std_scale), rows,
                          LEVEL_SEEDS[level], progress, dataset_id)
        recipe = f"stochastic rollouts of the SAC {level} snapshot"
        if sac_seed is not None:
            recipe += f" of SAC run {sac_seed} (another run of the recipe), at step {step:,}"
            extra = {"sac_seed": sac_seed}
        if std_scale != 1.0:
            recipe += f", its std multiplied by {std_scale:g}"
            extra |= {"std_scale": std_scale}
        extra |= {"behavior_step": step, "policy_sha256": file_sha(path)}
    elif level == "medium-replay":
        arrays, extra = _medium_replay(dataset_id, family, size, progress)
        recipe = "replay buffer of the SAC run up to the medium snapshot"
    else:
        arrays, extra = _medium_expert(family, size, progress)
        recipe = "medium cut at its last episode end, then expert, capped at 2x size"
    stats = dataset_stats(arrays, family)
    metadata = {
        "source": "zoo", "dataset_id": dataset_id, "env_id": info.gym_id, "level": level,
        "recipe": f"D4RL recipe v{RECIPE_VERSION}: {recipe}", "recipe_version": RECIPE_VERSION,
        "size": stats["rows"], **_seeds(level),
        "gymnasium_version": gym.__version__, "mujoco_version": mujoco.__version__,
        "numpy_version": np.__version__, "torch_version": torch.__version__,
        "behavior_return_mean": stats.get("return_mean", float("nan")),
        "behavior_episodes": stats["episodes"], **extra}
    path = zoo_path(dataset_id, size)
    write_d4rl_hdf5(path, arrays, metadata)
    return path


def _seeds(level: str) -> dict:
    """The seeds a level's file comes from: its rollouts' (random, medium, expert), the SAC
    run's (medium-replay, the run's own buffer), or both halves' (medium-expert)."""
    if level in LEVEL_SEEDS:
        return {"seed": LEVEL_SEEDS[level]}
    if level == "medium-replay":
        return {"seed": BEHAVIOR_SEED, "seed_of": "the SAC behaviour run"}
    return {"medium_seed": LEVEL_SEEDS["medium"], "expert_seed": LEVEL_SEEDS["expert"]}


def record(dataset_id: str, progress: bool = False) -> dict:
    """Add a generated full-size dataset's statistics and checksum to the manifest; a
    medium-replay file's actions are shipped too, once replaying them gives the file."""
    family, level = parse_zoo_id(dataset_id)
    actions = _ship_actions(dataset_id, family, progress) if level == "medium-replay" else None
    return record_file(dataset_id, assets={family: {"medium_replay": {"actions": actions}}}
                       if actions is not None else None)


def _ship_actions(dataset_id: str, family: str, progress: bool) -> dict:
    """Write the actions of cached ``dataset_id`` (a medium-replay file) as its shipped
    actions, after checking that replaying them gives every array of the file."""
    with h5py.File(zoo_path(dataset_id), "r") as handle:
        arrays = {key: handle[key][()] for key in ROW_KEYS}
    stop = _medium_replay_rows(family)
    if len(arrays["actions"]) != stop:
        raise DatasetError(f"{dataset_id}: the cached file holds {len(arrays['actions']):,} "
                           f"rows, the manifest's medium-replay {stop:,}")
    replayed = replay_actions(family, arrays["actions"], progress, f"{dataset_id} (replay)")
    differ = [key for key in ROW_KEYS if not np.array_equal(replayed[key], arrays[key])]
    if differ:
        raise DatasetError(f"{dataset_id}: replaying the file's actions does not give its "
                           f"{', '.join(differ)}; its actions are not shipped")
    return write_action_log(family, arrays["actions"])


REFERENCE_EPISODES = 100


def reference_returns(family: str, episodes: int = REFERENCE_EPISODES) -> dict:
    """The zoo's own v5 reference returns: a uniform random policy and the expert snapshot
    (deterministic and stochastic), ``episodes`` seeded episodes each."""
    from spot.evaluate import Evaluator

    info = env_info(family)
    evaluator = Evaluator(family, episodes, seeds=[0])
    rng = np.random.default_rng(0)
    references = {"episodes": episodes, "random": float(evaluator(
        lambda obs: rng.uniform(-info.max_action, info.max_action,
                                (*obs.shape[:-1], info.act_dim))).mean())}
    expert_path = policy_path(family, "expert")
    if expert_path.is_file():
        expert = SnapshotPolicy(expert_path, family)
        torch.manual_seed(0)
        references["expert_deterministic"] = float(evaluator(expert.batch_mode).mean())
        references["expert_stochastic"] = float(evaluator(expert.batch_sample).mean())
    evaluator.close()
    return references


def record_references(family: str) -> dict:
    manifest = read_manifest()
    references = reference_returns(family)
    manifest["envs"].setdefault(family, {})["references"] = references
    write_manifest(manifest)
    return references
